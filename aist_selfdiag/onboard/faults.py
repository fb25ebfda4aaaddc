"""Fast sensor-fault checks, and estimators that can forget a faulty channel's data.

FaultDetector streams the raw FOG readings and every star-tracker sample (valid or not) in
stamp order and reports, once per channel (a faulty channel stays faulty), with the time
it decided and the earliest time the fault can have begun (its onset bound):
- stuck: a channel's reading unchanged (within stuck_tolerance x its datasheet sigma) over
  stuck_s; onset = the first of the unchanged samples. Latency: stuck_s.
- noise: the robust sigma (1.4826 MAD of second differences / sqrt 6, as ChannelMonitor)
  of the last noise_window_s of samples at least noise_ratio x the reference sigma,
  checked every noise_check_s of samples (a cost per simulated second that does not grow
  with the gyro rate); onset = the window's start. Latency: at most the
  window (plus one check period) for an increase by a factor of 5 or more (the median
  crosses once about 71 % of the window is noisy at x5, 57 % at x10). The reference is
  the datasheet sigma at the data's own rate, unless the first full window already
  measures mismatch_ratio x that or more: a configuration mismatch, not a fault. It is
  then a NoiseMismatch warning (measured and configured sigma), and the measured level
  becomes the channel's reference. No fault's onset lies before the first sample.
- bias_jump: the channel's mean mismatch against the star tracker, from a straight-line
  fit of (integrated reading - star-tracker angle about the nominal axis) over every
  valid sample of consecutive jump_window_s windows on the time grid, changed between
  window k and window k - 2 by more than jump_rad_s + jump_rate_allowance x |change of the
  body rate| (the allowance covers the uncalibrated scale-factor and axis errors during
  accelerations); onset = start of window k - 2. Latency: at most two windows for a
  jump above that threshold. A window needs at least half of it covered by valid
  attitudes, so the check is blind during star-tracker dropouts.
- dropout (the star tracker): no valid attitude for more than st_dropout_s (from the last
  valid one, or from the first sample of any stream); it ends at the next valid one.
  Latency: st_dropout_s after the last valid attitude.
Readings are rad/s along each FOG's axis, attitudes (x, y, z, w) body in ECI, times ns.

EstimatorGuard sits in front of the calibration estimators: it records the calls made on
them and keeps restore points every snapshot_s over the last history_s, so that a fault
found late can be withdrawn: exclude(channel, onset) goes back to the latest restore point
at or before the onset, tells the estimators to stop using the channel at the onset and
replays the recorded calls from there. Without a fault it changes nothing.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from aist_selfdiag.common.quaternion import check_quaternion, qconj, qlog, qmul

DEG_H = math.pi / 180.0 / 3600.0
STUCK, BIAS_JUMP, NOISE, DROPOUT = 'stuck', 'bias_jump', 'noise', 'dropout'
DESCRIPTION = {STUCK: 'stuck reading', BIAS_JUMP: 'bias jump', NOISE: 'noise increase',
               DROPOUT: 'no valid attitude'}


def column_median(a: np.ndarray) -> np.ndarray:
    """np.median(a, axis=0) of a finite (n, k) array, the same values, by one partition."""
    h = len(a) // 2
    if len(a) % 2:
        return np.partition(a, h, axis=0)[h]
    part = np.partition(a, (h - 1, h), axis=0)
    return (part[h - 1] + part[h]) / 2.0


@dataclass(frozen=True)
class FaultThresholds:
    """When a fault is declared (see the module doc); rates rad/s, times s."""

    stuck_s: float = 1.0
    stuck_tolerance: float = 1e-3          # x datasheet sigma
    noise_window_s: float = 10.0
    noise_ratio: float = 3.0
    mismatch_ratio: float = 1.5            # first window above the datasheet by this: a warning
    noise_check_s: float = 0.5
    jump_window_s: float = 10.0
    jump_rad_s: float = 20.0 * DEG_H
    jump_rate_allowance: float = 0.01
    st_dropout_s: float = 5.0


@dataclass(frozen=True)
class Fault:
    """A fault found: kind, FOG channel (0-2, None for the star tracker), times in ns."""

    kind: str
    channel: int | None
    onset_ns: int        # the earliest time the fault can have begun
    detected_ns: int     # the stamp of the sample that decided it
    statistic: float     # stuck: samples; noise: sigma ratio; jump: rad/s; dropout: s
    end_ns: int | None = None  # a dropout's end (next valid attitude)


@dataclass(frozen=True)
class NoiseMismatch:
    """A channel noisier than configured from its first window: a configuration mismatch.

    Not a fault: the noise check then judges the channel against its measured level.
    """

    channel: int
    t_ns: int                  # the sample that decided it (end of the first window)
    ratio: float               # measured / configured sigma
    measured_sigma_rad_s: float
    configured_sigma_rad_s: float
    kind: str = 'noise_mismatch'


@dataclass
class _Window:
    """Mismatch fit of one jump window: sums of 1, t, t^2 and, per channel, d and t d."""

    k: int
    q_anchor_inv: list[float] | None = None
    theta_anchor: list[float] | None = None
    t_anchor: int = 0
    t_last: int = 0
    q_last: list[float] | None = None
    n: int = 0
    st: float = 0.0
    stt: float = 0.0
    sd: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    std: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


class FaultDetector:
    """The checks of the module doc over the raw readings and the star-tracker samples."""

    def __init__(self, nominal_axes: np.ndarray, datasheet_sigma_rad_s: np.ndarray,
                 dt_s: float, thresholds: FaultThresholds | None = None):
        e0 = np.asarray(nominal_axes, dtype=float)
        self.e0 = e0 / np.linalg.norm(e0, axis=1, keepdims=True)
        self._e0 = self.e0.tolist()
        self.sigma = np.asarray(datasheet_sigma_rad_s, dtype=float) * np.ones(3)
        self.th = th = thresholds or FaultThresholds()
        self.dt = float(dt_s)
        self.n_stuck = max(2, int(round(th.stuck_s / self.dt)))
        self.n_noise = max(10, int(round(th.noise_window_s / self.dt)))
        self.n_check = max(1, int(round(th.noise_check_s / self.dt)))
        self.window_ns = int(round(th.jump_window_s * 1e9))
        self.dropout_ns = int(round(th.st_dropout_s * 1e9))
        self.faults: dict[int, Fault] = {}      # per channel, latched
        self.warnings: list[NoiseMismatch] = []  # configuration mismatches found
        self.reference = self.sigma.copy()      # what the noise check compares with
        self._baseline_done = False
        self._t_first: int | None = None        # first sample of any stream
        self.dropouts: list[Fault] = []         # star tracker, in order
        self.dropout: Fault | None = None       # the one in progress
        self._tol = (th.stuck_tolerance * self.sigma).tolist()
        self._tol_array = th.stuck_tolerance * self.sigma
        self._noise_scale = (1.4826 / math.sqrt(6.0)) / np.where(self.sigma > 0.0, self.sigma,
                                                                  np.inf)
        self._last: list[float] | None = None
        self._same = [0, 0, 0]
        self._run_start = [0, 0, 0]
        self._t_prev = 0
        self._w1: list[float] | None = None
        self._w2: list[float] | None = None
        self._d2 = np.zeros((self.n_noise, 3))
        self._dn = 0
        self._theta = [0.0, 0.0, 0.0]
        self._t_gyro: int | None = None
        self._reading = [0.0, 0.0, 0.0]
        self._win: _Window | None = None
        self._fits: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # k -> (slope, rate)
        self._t_valid: int | None = None   # last valid attitude (or first sample)
        self._has_valid = False

    # --- helpers ---------------------------------------------------------------------------
    def healthy(self, channel: int) -> bool:
        return channel not in self.faults

    @property
    def last_valid_ns(self) -> int | None:
        """Stamp of the last valid attitude (None before any)."""
        return self._t_valid if self._has_valid else None

    def _declare(self, kind: str, ch: int, onset: int, t: int, stat: float) -> Fault:
        # A fault cannot have begun before the data did.
        onset = max(int(onset), self._t_first if self._t_first is not None else int(onset))
        f = Fault(kind=kind, channel=ch, onset_ns=int(onset), detected_ns=int(t),
                  statistic=float(stat))
        self.faults[ch] = f
        return f

    def _check_dropout(self, t: int) -> list[Fault]:
        if self._t_valid is None:
            self._t_valid = t
        if self.dropout is None and t - self._t_valid > self.dropout_ns:
            self.dropout = Fault(kind=DROPOUT, channel=None, onset_ns=self._t_valid,
                                 detected_ns=t, statistic=(t - self._t_valid) * 1e-9)
            self.dropouts.append(self.dropout)
            return [self.dropout]
        return []

    # --- gyro ------------------------------------------------------------------------------
    def add_gyro(self, t_ns: int, reading: np.ndarray) -> list[Fault]:
        """One raw sample (3,) rad/s, the mean over the sample interval ending at t_ns."""
        t = int(t_ns)
        if self._t_first is None:
            self._t_first = t
        y = reading.tolist() if isinstance(reading, np.ndarray) else [float(v) for v in reading]
        found = self._check_dropout(t)
        if not (math.isfinite(y[0]) and math.isfinite(y[1]) and math.isfinite(y[2])):
            return found
        last = self._last
        if last is not None:  # stuck
            same, tol = self._same, self._tol
            for i in range(3):
                if abs(y[i] - last[i]) > tol[i]:
                    same[i] = 0
                    continue
                if same[i] == 0:
                    self._run_start[i] = self._t_prev
                same[i] += 1
                if same[i] + 1 >= self.n_stuck and i not in self.faults:
                    found.append(self._declare(STUCK, i, self._run_start[i], t, same[i] + 1))
        self._last = y
        w1, w2 = self._w1, self._w2
        if w2 is not None:  # noise
            self._d2[self._dn % self.n_noise] = (y[0] - 2.0 * w1[0] + w2[0],
                                                 y[1] - 2.0 * w1[1] + w2[1],
                                                 y[2] - 2.0 * w1[2] + w2[2])
            self._dn += 1
            if self._dn >= self.n_noise and self._dn % self.n_check == 0:
                ratio = column_median(np.abs(self._d2)) * self._noise_scale
                if not self._baseline_done:
                    ratio = self._baseline(ratio, t)
                for i in range(3):
                    if ratio[i] >= self.th.noise_ratio and i not in self.faults:
                        onset = t - int(round((self.n_noise + 2) * self.dt * 1e9))
                        found.append(self._declare(NOISE, i, onset, t, ratio[i]))
        self._w2, self._w1 = w1, y
        f = self.dt if self._t_gyro is None else (t - self._t_gyro) * 1e-9
        th = self._theta  # integrated reading for the mismatch fits
        self._theta = [th[0] + y[0] * f, th[1] + y[1] * f, th[2] + y[2] * f]
        self._t_gyro = t
        self._reading = y
        self._t_prev = t
        return found

    def add_gyros(self, t_ns: np.ndarray, readings: np.ndarray) -> tuple[int, list[Fault]]:
        """Rows (N,) ns, (N, 3) rad/s of add_gyro in turn, up to the first row that finds a
        fault or adds a warning: returns (rows taken, what the last row found).

        The rows between two decisions (a noise check, a stuck run reaching stuck_s, a
        dropout, a non-finite reading) are taken as one block with the same sums; each
        decision row goes through add_gyro.
        """
        t = np.asarray(t_ns, dtype=np.int64)
        y = np.asarray(readings, dtype=float)
        n, i = len(t), 0
        while i < n:
            i += self._take_plain(t[i:], y[i:])
            if i == n:
                break
            n_warnings = len(self.warnings)
            found = self.add_gyro(int(t[i]), y[i])
            i += 1
            if found or len(self.warnings) > n_warnings:
                return i, found
        return n, []

    def _take_plain(self, t: np.ndarray, y: np.ndarray) -> int:
        """add_gyro on the leading rows that decide nothing (no noise check, stuck run
        reaching stuck_s, dropout or non-finite reading), as one block; returns how many."""
        if self._w2 is None or self._t_valid is None:
            return 0
        # The next noise check: the row after which _dn is a multiple of n_check, >= n_noise.
        check = -(-max(self.n_noise, self._dn + 1) // self.n_check) * self.n_check
        m = min(len(t), self.n_noise, check - self._dn - 1)
        if self.dropout is None and m > 0 and t[:m].max() - self._t_valid > self.dropout_ns:
            m = int(np.flatnonzero(t[:m] - self._t_valid > self.dropout_ns)[0])
        if m > 0 and not np.isfinite(y[:m]).all():
            m = int(np.flatnonzero(~np.isfinite(y[:m]).all(axis=1))[0])
        if m == 0:
            return 0
        t, y = t[:m], y[:m]
        w = np.empty((m + 2, 3))  # the readings with the two before
        w[0], w[1] = self._w2, self._w1
        w[2:] = y
        same = np.abs(w[2:] - w[1:-1]) <= self._tol_array
        if same.any():  # stuck-run counters, as add_gyro keeps them
            rows = np.arange(m)[:, None]
            last_change = np.maximum.accumulate(np.where(same, -1, rows), axis=0)
            count = np.where(last_change < 0, np.array(self._same) + rows + 1,
                             rows - last_change)
            for i in range(3):
                if i not in self.faults:
                    reach = np.flatnonzero(count[:, i] + 1 >= self.n_stuck)
                    if reach.size and reach[0] < m:
                        m = int(reach[0])
            if m == 0:
                return 0
            t_before = np.concatenate(([self._t_prev], t[:m - 1]))
            for i in range(3):
                starts = np.flatnonzero(count[:m, i] == 1)
                if starts.size:
                    self._run_start[i] = int(t_before[starts[-1]])
            self._same = count[m - 1].tolist()
            t, y, w = t[:m], y[:m], w[:m + 2]
        else:
            self._same = [0, 0, 0]
        if self._t_first is None:
            self._t_first = int(t[0])
        d2 = w[2:] - 2.0 * w[1:-1] + w[:-2]
        at = self._dn % self.n_noise
        first = min(m, self.n_noise - at)
        self._d2[at:at + first] = d2[:first]
        self._d2[:m - first] = d2[first:]
        self._dn += m
        self._w2, self._w1 = w[-2].tolist(), w[-1].tolist()
        f = np.empty(m)
        f[0] = (int(t[0]) - self._t_gyro) * 1e-9
        f[1:] = (t[1:] - t[:-1]) * 1e-9
        terms = np.empty((m + 1, 3))
        terms[0] = self._theta
        np.multiply(y, f[:, None], out=terms[1:])
        self._theta = np.cumsum(terms, axis=0)[-1].tolist()
        self._last = self._reading = self._w1
        self._t_gyro = self._t_prev = int(t[-1])
        return m

    def _baseline(self, ratio: np.ndarray, t: int) -> np.ndarray:
        """The first full window: a channel already noisier than configured is a
        configuration mismatch (a warning), and its measured level becomes the reference."""
        self._baseline_done = True
        measured = ratio * self.sigma
        for i in range(3):
            if ratio[i] >= self.th.mismatch_ratio:
                self.warnings.append(NoiseMismatch(
                    channel=i, t_ns=t, ratio=float(ratio[i]),
                    measured_sigma_rad_s=float(measured[i]),
                    configured_sigma_rad_s=float(self.sigma[i])))
                self.reference[i] = measured[i]
        self._noise_scale = (1.4826 / math.sqrt(6.0)) / np.where(self.reference > 0.0,
                                                                  self.reference, np.inf)
        return ratio * self.sigma / np.where(self.reference > 0.0, self.reference, np.inf)

    # --- star tracker ----------------------------------------------------------------------
    def add_star_tracker(self, t_ns: int, q: np.ndarray) -> list[Fault]:
        """One star-tracker sample (all zeros or non-unit: no valid attitude)."""
        t = int(t_ns)
        if self._t_first is None:
            self._t_first = t
        found: list[Fault] = []
        k = t // self.window_ns
        w = self._win
        if w is None or k != w.k:
            if w is not None:
                found += self._close(w, t)
            self._win = w = _Window(k=k)
        qn, _ = check_quaternion(q)
        if qn is None:
            return found + self._check_dropout(t)
        if self.dropout is not None:
            self.dropouts[-1] = replace(self.dropout, end_ns=t)
            self.dropout = None
        self._t_valid = t
        self._has_valid = True
        if self._t_gyro is None:
            return found
        f = (t - self._t_gyro) * 1e-9
        th, r = self._theta, self._reading
        theta = [th[0] + r[0] * f, th[1] + r[1] * f, th[2] + r[2] * f]
        if w.q_anchor_inv is None:
            w.q_anchor_inv, w.theta_anchor, w.t_anchor = qconj(qn), theta, t
        else:
            rx, ry, rz = qlog(qmul(w.q_anchor_inv, qn))
            tau = (t - w.t_anchor) * 1e-9
            w.n += 1
            w.st += tau
            w.stt += tau * tau
            for i, (ex, ey, ez) in enumerate(self._e0):
                d = theta[i] - w.theta_anchor[i] - (ex * rx + ey * ry + ez * rz)
                w.sd[i] += d
                w.std[i] += tau * d
        w.t_last, w.q_last = t, qn
        return found

    def _close(self, w: _Window, t: int) -> list[Fault]:
        """Fit a finished window and compare it with the one two windows back."""
        self._fits = {k: v for k, v in self._fits.items() if k >= w.k - 2}
        span = (w.t_last - w.t_anchor) * 1e-9
        if w.n < 5 or span < 0.5 * self.window_ns * 1e-9:
            return []
        den = w.stt - w.st * w.st / w.n
        if den <= 0.0:
            return []
        slope = np.array([(w.std[i] - w.st * w.sd[i] / w.n) / den for i in range(3)])
        rate = np.array(qlog(qmul(w.q_anchor_inv, w.q_last))) / span
        self._fits[w.k] = (slope, rate)
        ref = self._fits.get(w.k - 2)
        if ref is None:
            return []
        allowance = self.th.jump_rate_allowance * float(np.linalg.norm(rate - ref[1]))
        step = np.abs(slope - ref[0])
        found = []
        for i in range(3):
            if step[i] > self.th.jump_rad_s + allowance and i not in self.faults:
                found.append(self._declare(BIAS_JUMP, i, (w.k - 2) * self.window_ns, t,
                                           step[i]))
        return found


class EstimatorGuard:
    """Estimators behind a record of their calls, so a fault's data can be withdrawn.

    estimators: name -> object; call(t_ns, method, *args) calls that method on each
    estimator that has it (add_gyro, add_star_tracker, add_segment, open_segment,
    exclude_channel), in stamp order. A restore point is marked at the first call at or
    after each multiple of snapshot_s; those older than history_s (except the newest of
    them) are dropped. exclude(channel, onset_ns) is described in the module doc; an onset
    older than the oldest restore point excludes the channel from that point on.

    Only every copy_every-th restore point (in time: copy_every x snapshot_s apart) holds
    copies of the estimators; going back to another one restores the copy before it and
    replays the recorded calls up to it, which gives the same state (the estimators are
    deterministic). The calls are kept from the copy before the oldest restore point on.
    So the results are those of a copy at every restore point, at a fraction of the
    copies' cost.

    A block call (a method of BLOCK_CALLS, e.g. add_gyros(t_ns (N,), rows (N, ...), ...))
    is made at its first stamp and stands for its rows' calls in turn. A block that reaches
    the next restore point's stamp is split there, and exclude splits one at the onset, so
    restore points and the channel's exclusion fall at the same rows as with calls one by
    one.
    """

    BLOCK_CALLS = frozenset({'add_gyros'})

    def __init__(self, estimators: dict[str, Any], history_s: float = 60.0,
                 snapshot_s: float = 10.0, copy_every: int = 6):
        self.estimators = dict(estimators)
        self.history_ns = int(round(history_s * 1e9))
        self.snapshot_ns = max(1, int(round(snapshot_s * 1e9)))
        self.copy_ns = max(1, int(copy_every)) * self.snapshot_ns
        self._calls: list[tuple[int, str, tuple]] = []
        self._base = 0  # absolute index of _calls[0]
        self._snaps: deque[tuple[int, int]] = deque()  # restore points (t, call index)
        self._copies: deque[tuple[int, int, dict[str, Any]]] = deque()  # (t, index, copies)
        self._next_ns: int | None = None
        self.excluded: dict[int, int] = {}  # channel -> onset used
        self.rollbacks = 0
        self._methods: dict[str, list] = {}

    def __getitem__(self, name: str) -> Any:
        return self.estimators[name]

    def _bound(self, method: str) -> list:
        """The estimators' bound methods of that name (cached until the copies change)."""
        fns = self._methods.get(method)
        if fns is None:
            fns = [getattr(e, method) for e in self.estimators.values() if hasattr(e, method)]
            self._methods[method] = fns
        return fns

    def call(self, t_ns: int, method: str, *args: Any) -> None:
        t = int(t_ns)
        if self._next_ns is None or t >= self._next_ns:
            self._snapshot(t)
        if method in self.BLOCK_CALLS and args[0][-1] >= self._next_ns:
            # Rows past the next restore point: it is marked where the row calls would.
            first, rest = self._split((t, method, args), self._next_ns)
            self.call(first[0], method, *first[2])
            self.call(rest[0], method, *rest[2])
            return
        self._calls.append((t, method, args))
        for fn in self._bound(method):
            fn(*args)

    def _snapshot(self, t: int) -> None:
        index = self._base + len(self._calls)
        self._snaps.append((t, index))
        if not self._copies or t - self._copies[-1][0] >= self.copy_ns:
            self._copies.append((t, index, copy.deepcopy(self.estimators)))
        self._next_ns = (t // self.snapshot_ns + 1) * self.snapshot_ns
        while len(self._snaps) >= 2 and self._snaps[1][0] <= t - self.history_ns:
            self._snaps.popleft()
        oldest = self._snaps[0][1]
        while len(self._copies) >= 2 and self._copies[1][1] <= oldest:
            self._copies.popleft()
        drop = self._copies[0][1] - self._base
        if drop > 0:
            del self._calls[:drop]
            self._base += drop

    def _restore(self, index: int) -> int:
        """The estimators as they were at the call index of a restore point: the newest
        copy at or before it, then the recorded calls from there; returns that copy's
        position in _copies."""
        k = 0
        for j, c in enumerate(self._copies):
            if c[1] <= index:
                k = j
        _, at, copies = self._copies[k]
        self.estimators = copy.deepcopy(copies)
        self._methods = {}
        for _, method, args in self._calls[at - self._base:index - self._base]:
            for fn in self._bound(method):
                fn(*args)
        return k

    def _split(self, call: tuple[int, str, tuple], onset: int) -> list[tuple[int, str, tuple]]:
        """A block call with rows before and at or after onset as two calls (else itself)."""
        t, method, args = call
        if method not in self.BLOCK_CALLS:
            return [call]
        stamps = args[0]
        cut = int(np.searchsorted(stamps, onset))
        if cut == 0 or cut == len(stamps):
            return [call]
        rest = args[2:]
        return [(t, method, (stamps[:cut], args[1][:cut], *rest)),
                (int(stamps[cut]), method, (stamps[cut:], args[1][cut:], *rest))]

    def exclude(self, channel: int, onset_ns: int) -> None:
        """Stop using a channel from onset_ns on, withdrawing what it gave since then."""
        ch, onset = int(channel), int(onset_ns)
        if ch in self.excluded:
            return
        if not self._snaps:
            self.excluded[ch] = onset
            self.call(onset, 'exclude_channel', ch)
            return
        i = 0
        for j, snap in enumerate(self._snaps):
            if snap[0] <= onset:
                i = j
        t_snap, index = self._snaps[i]
        kept = self._restore(index)
        calls = self._calls[index - self._base:]
        while len(self._snaps) > i + 1:
            self._snaps.pop()
        while len(self._copies) > kept + 1:
            self._copies.pop()
        del self._calls[index - self._base:]
        self._next_ns = (t_snap // self.snapshot_ns + 1) * self.snapshot_ns
        onset = max(onset, t_snap)
        calls = [part for c in calls for part in self._split(c, onset)]
        pos = next((k for k, c in enumerate(calls) if c[0] >= onset), len(calls))
        calls.insert(pos, (onset, 'exclude_channel', (ch,)))
        self.excluded[ch] = onset
        self.rollbacks += 1
        for t, method, args in calls:
            self.call(t, method, *args)
