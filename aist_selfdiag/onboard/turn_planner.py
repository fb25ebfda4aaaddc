"""The next calibration turn, chosen by what it teaches the least-squares calibrator.

In the linearised (Kalman-form) calibrator the covariance after a stretch of data depends
on the body rates flown and the sample times, not on the measured values. So the
covariance a candidate turn would leave is predicted by feeding a copy of the calibrator
(copy.deepcopy of an LsqCalibrator) the noise-free data its own estimate expects along
that turn: the gyro readings reading = G_est w + b_est + a_est |e0.w| of the nominal slew
(common.slew.SlewProfile: rate- and acceleration-limited, then a dwell), one per
prediction step, and the star-tracker attitudes the estimate predicts, at the star
tracker's nominal rate, none above its rate limit. Turns about one axis that differ only
in their angle share their data up to the shorter one's deceleration (predict_all: one copy
forked there), which about halves the cost of five angles from 60 to 360 deg.

Candidates are axis x sense x angle (candidate_turns). Each is scored by its ratios
sigma_k / threshold_k over the parameters (sigma_ratios). Criterion 'per_second' (the
default): the candidate whose turn (slew and dwell, Turn.duration_s) lowers the measure
sum_k log(max(ratio_k / goal, 1)) the most per second of its duration; candidates within
TIE_FRACTION of the best rate, or all when none lowers it, go to the leximax of the ratios
after the turn. Criterion 'leximax': the candidate whose largest ratio after the turn is
smallest (candidates within TIE_FRACTION of that go to the second largest, and so on),
whatever its duration. The planner stops when the largest ratio is below the goal or the
next turn no longer fits the phase's budget.

On-board code: it knows only the calibrator's state and the nominal parameters.
Conventions: times ns (t_ns) or s (*_s); rates rad/s; angles rad; quaternions (x, y, z, w),
body in ECI; axes unit vectors in the body frame.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from aist_selfdiag.common.quaternion import qexp_many, qmul_many, qnormalize
from aist_selfdiag.common.slew import SlewProfile
from aist_selfdiag.onboard.calibration.estimate import CalibrationEstimate
from aist_selfdiag.onboard.calibration.lsq import LsqCalibrator

TIE_FRACTION = 0.01  # ratios (or rates of the measure) this close (relative) count as equal
CRITERIA = ('per_second', 'leximax')
_BOX = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
_DIAGONALS = ((1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, 1, 1))


@dataclass(frozen=True)
class Thresholds:
    """The 1-sigma each parameter should reach; None: the group is no criterion."""

    scale_factor_error: float          # dimensionless (1e-6 = 1 ppm)
    bias_rad_s: float                  # rad/s
    misalignment_rad: float            # rad
    time_offset_s: float | None = None  # s
    asymmetric_scale_factor: float | None = None  # dimensionless


def sigma_ratios(est: CalibrationEstimate, thr: Thresholds) -> dict[str, float]:
    """sigma / threshold of every parameter with a threshold, by name, e.g.
    'scale_factor_error[2]', 'misalignment_rad[0][1]', 'time_offset_s'. A group the
    estimate holds fixed (not estimated by choice) is left out."""
    out: dict[str, float] = {}

    def put(name: str, sigma: np.ndarray, limit: float | None) -> None:
        if limit is None or name in est.fixed:
            return
        s = np.asarray(sigma, dtype=float)
        if s.ndim == 0:
            out[name] = float(s) / limit
            return
        for idx in np.ndindex(s.shape):
            out[name + ''.join(f'[{i}]' for i in idx)] = float(s[idx]) / limit

    put('scale_factor_error', est.sigma_scale_factor_error, thr.scale_factor_error)
    put('bias_rad_s', est.sigma_bias_rad_s, thr.bias_rad_s)
    put('misalignment_rad', est.sigma_misalignment_rad, thr.misalignment_rad)
    if 'time_offset_s' in est.states:
        put('time_offset_s', np.float64(est.sigma_time_offset_s), thr.time_offset_s)
    if 'asymmetric_scale_factor' in est.states:
        put('asymmetric_scale_factor', est.sigma_asymmetric_scale_factor,
            thr.asymmetric_scale_factor)
    return out


def largest(ratios: dict[str, float]) -> tuple[str, float]:
    """(name, value) of the largest ratio (NaN counts as infinite)."""
    name = max(ratios, key=lambda k: _finite(ratios[k]))
    return name, ratios[name]


def _finite(v: float) -> float:
    return math.inf if math.isnan(v) else v


def measure(ratios: dict[str, float], goal: float = 1.0) -> float:
    """sum over the parameters of log(max(ratio / goal, 1)): zero once every ratio is at or
    below goal (NaN and infinite ratios count as 1e300)."""
    out = 0.0
    for v in ratios.values():
        v = _finite(v)
        out += math.log(max(min(v, 1e300) / goal, 1.0))
    return out


@dataclass(frozen=True)
class Turn:
    """A candidate: a slew of angle_rad about axis_body at rate_rad_s, then dwell_s."""

    name: str                # e.g. '+X', '-Y', '+(1,-1,1)'; several angles: '+X@120'
    axis_body: tuple[float, float, float]  # unit, body frame
    angle_rad: float         # > 0: the sense is in the axis
    rate_rad_s: float
    dwell_s: float

    def duration_s(self, accel_rad_s2: float) -> float:
        """Slew plus dwell, s, at the acceleration limit accel_rad_s2."""
        return _profile([0.0, 0.0, 0.0, 1.0], self, accel_rad_s2, 0.0).duration + self.dwell_s


def candidate_turns(angle_rad: float | Sequence[float], rate_rad_s: float, dwell_s: float,
                    diagonals: bool = False) -> list[Turn]:
    """The turns about +-X, +-Y, +-Z (and with diagonals the eight (+-1, +-1, +-1) / sqrt 3)
    of the body, each of every angle in angle_rad (one or a sequence, rad, > 0) at
    rate_rad_s followed by dwell_s. With one angle the names are the axes ('+X'); with
    several, axis@degrees ('+X@120')."""
    angles = [abs(float(a)) for a in np.atleast_1d(np.asarray(angle_rad, dtype=float))]
    if not angles or any(not (a > 0.0 and math.isfinite(a)) for a in angles):
        raise ValueError(f'turn angles must be positive and finite, has {angles}')
    axes = [(np.array(a, dtype=float), ('+' if s > 0 else '-') + 'XYZ'[i])
            for i, a in enumerate(_BOX) for s in (1.0, -1.0)]
    if diagonals:
        axes += [(np.array(a, dtype=float) / math.sqrt(3.0),
                  ('+' if s > 0 else '-') + '(' + ','.join(str(c) for c in a) + ')')
                 for a in _DIAGONALS for s in (1.0, -1.0)]
    out = []
    for a, name in axes:
        sign = -1.0 if name[0] == '-' else 1.0
        for ang in angles:
            label = name if len(angles) == 1 else f'{name}@{math.degrees(ang):g}'
            out.append(Turn(label, tuple((sign * a).tolist()), ang, abs(float(rate_rad_s)),
                            float(dwell_s)))
    return out


def _profile(q: np.ndarray, turn: Turn, accel: float, t0_s: float) -> SlewProfile:
    return SlewProfile(q, np.asarray(turn.axis_body), turn.angle_rad, turn.rate_rad_s, accel,
                       t0_s)


@dataclass(frozen=True)
class PlannerSettings:
    """What the planner knows of the maneuver and the star tracker (nominal values)."""

    accel_rad_s2: float       # slew acceleration limit
    st_period_s: float        # star-tracker sample period (its nominal rate's inverse)
    st_max_rate_rad_s: float  # no star-tracker attitude above this body rate
    step_s: float = 0.0       # prediction step of the gyro readings; 0: st_period_s


@dataclass
class Decision:
    """One choice: the ratios now, the predicted largest ratio after each candidate and the
    turn chosen (None: stop, see reason)."""

    t_s: float                          # state time of the calibrator, s
    largest_now: tuple[str, float]      # (name, sigma / threshold) before the turn
    predicted: dict[str, tuple[str, float]] = field(default_factory=dict)  # turn -> largest
    rate_per_s: dict[str, float] = field(default_factory=dict)  # turn -> measure drop / s
    turn: Turn | None = None
    reason: str = ''                    # 'chosen' | 'thresholds_met' | 'budget' | 'max_turns'
    cpu_s: float = 0.0                  # process CPU time the decision took

    def to_dict(self) -> dict:
        """A JSON-ready record (report.json)."""
        return {
            't_s': self.t_s, 'reason': self.reason, 'cpu_s': self.cpu_s,
            'largest_now': {'name': self.largest_now[0], 'ratio': self.largest_now[1]},
            'turn': None if self.turn is None else {
                'name': self.turn.name, 'axis_body': list(self.turn.axis_body),
                'angle_rad': self.turn.angle_rad, 'rate_rad_s': self.turn.rate_rad_s,
                'dwell_s': self.turn.dwell_s},
            'predicted': {k: {'name': n, 'ratio': r} for k, (n, r) in self.predicted.items()},
            'rate_per_s': dict(self.rate_per_s),
        }


class TurnPlanner:
    """Predicts what each candidate turn leaves of the calibrator's covariance and picks one.

    Example (cal an LsqCalibrator fed so far, thresholds and settings from the nominal
    parameters):
        planner = TurnPlanner(thresholds, settings)
        d = planner.decide(cal, candidate_turns(math.radians(60), math.radians(1), 15.0),
                           remaining_s=400.0)
        d.turn  # the turn to fly next, or None with d.reason
    """

    def __init__(self, thresholds: Thresholds, settings: PlannerSettings,
                 criterion: str = 'per_second') -> None:
        if criterion not in CRITERIA:
            raise ValueError(f'criterion must be one of {CRITERIA}, not {criterion!r}')
        self.thresholds = thresholds
        self.settings = settings
        self.criterion = criterion

    def ratios(self, cal: LsqCalibrator) -> dict[str, float]:
        """sigma / threshold of the calibrator's current estimate."""
        return sigma_ratios(cal.estimate(), self.thresholds)

    def predict(self, cal: LsqCalibrator, turn: Turn) -> CalibrationEstimate:
        """The estimate (its sigmas) a copy of cal reaches on the noise-free data its own
        estimate expects along turn, started at cal's state time and attitude; cal itself
        is not changed."""
        cal = copy.deepcopy(cal)
        self.fly(cal, turn)
        return cal.estimate()

    def predicted_all(self, cal: LsqCalibrator, turns: list[Turn]) -> dict[str, dict]:
        """sigma / threshold of the estimate each turn leaves (predict_all), by turn name."""
        return {n: sigma_ratios(e, self.thresholds)
                for n, e in self.predict_all(cal, turns).items()}

    def fly(self, cal: LsqCalibrator, turn: Turn) -> None:
        """Feeds cal (changed) the predicted data of turn (see predict)."""
        _feed(cal, self._stream(cal, turn), -1, None)

    def predict_all(self, cal: LsqCalibrator,
                    turns: list[Turn]) -> dict[str, CalibrationEstimate]:
        """predict(cal, t) for every turn, by name, at less cost: the turns about one axis at
        one rate differ only from the shorter one's deceleration on (the same acceleration
        and cruise before), so one copy of cal is fed the longest turn's data and forked
        shortly before each shorter turn's deceleration, where the shorter turn's own data
        take over. The same data as predict's, in the same order (to rounding)."""
        out: dict[str, CalibrationEstimate] = {}
        groups: dict[tuple, list[Turn]] = {}
        for t in turns:
            groups.setdefault((t.axis_body, t.rate_rad_s, t.dwell_s), []).append(t)
        accel = self.settings.accel_rad_s2
        for group in groups.values():
            group = sorted(group, key=lambda t: t.angle_rad)
            run = copy.deepcopy(cal)
            t0_ns = run.time_ns
            longest = self._stream(run, group[-1])
            fed = -1
            for t in group[:-1]:
                slew_s = _profile([0.0, 0.0, 0.0, 1.0], t, accel, 0.0).duration
                ramp_s = min(t.rate_rad_s / accel, 0.5 * slew_s)  # one ramp (triangle: half)
                # both streams are the same before the shorter turn's deceleration
                fork_ns = t0_ns + int(math.floor((slew_s - ramp_s - _FORK_MARGIN_S) * 1e9))
                if fork_ns <= max(fed, t0_ns):
                    out[t.name] = self.predict(cal, t)
                    continue
                _feed(run, longest, fed, fork_ns)
                fed = fork_ns
                branch = copy.deepcopy(run)
                _feed(branch, self._stream(cal, t), fork_ns, None)
                out[t.name] = branch.estimate()
            _feed(run, longest, fed, None)
            out[group[-1].name] = run.estimate()
        return out

    def _stream(self, cal: LsqCalibrator, turn: Turn) -> dict:
        """The predicted data of turn from cal's state time and attitude: gyro stamps ns,
        readings rad/s, row length s, star-tracker stamps ns and attitudes."""
        t0_ns, q0 = cal.time_ns, cal.attitude
        if t0_ns is None or q0 is None:
            raise ValueError('the calibrator has no attitude yet (no star-tracker fix)')
        s = self.settings
        st_ns = round(s.st_period_s * 1e9)
        step_ns = round((s.step_s or s.st_period_s) * 1e9)
        prof = _profile(q0, turn, s.accel_rad_s2, t0_ns * 1e-9)
        t_end_ns = t0_ns + round((prof.duration + turn.dwell_s) * 1e9)
        # gyro stamps on the step grid after t0, the last at the end; star tracker on its grid
        tg = np.arange((t0_ns // step_ns + 1) * step_ns, t_end_ns, step_ns, dtype=np.int64)
        tg = np.append(tg, t_end_ns) if (len(tg) == 0 or tg[-1] < t_end_ns) else tg
        edges = np.concatenate(([t0_ns], tg)) * 1e-9
        theta = prof.angles(edges)
        dt = np.diff(edges)
        w = np.outer(np.diff(theta) / dt, prof.axis)  # mean body rate of each sample
        est = cal.estimate()
        y = w @ est.measurement_matrix.T + est.bias_now_rad_s \
            + est.asymmetric_correction() * np.abs(w @ cal.nominal_axes.T)
        ts = np.arange((t0_ns // st_ns + 1) * st_ns, t_end_ns + 1, st_ns, dtype=np.int64)
        tau = est.time_offset_s if math.isfinite(est.time_offset_s) else 0.0
        t_exp = ts * 1e-9 - tau
        rate = np.abs(_rate(prof, t_exp))
        keep = rate <= s.st_max_rate_rad_s
        q_st = qmul_many(qnormalize(q0),
                         qexp_many(np.outer(prof.angles(t_exp[keep]), prof.axis)))
        return {'tg': tg, 'y': y, 'dt': step_ns * 1e-9, 'ts': ts[keep], 'q': q_st}

    def decide(self, cal: LsqCalibrator, turns: list[Turn], remaining_s: float = math.inf,
               turns_left: int | None = None, goal: float = 1.0) -> Decision:
        """The next turn among turns, or None: the largest ratio is below goal (1: every
        sigma below its threshold; 'thresholds_met'), no turn fits remaining_s s ('budget')
        or turns_left is 0 ('max_turns')."""
        c0 = time.process_time()
        now = self.ratios(cal)
        d = Decision(t_s=(cal.time_ns or 0) * 1e-9, largest_now=largest(now))
        fits = [t for t in turns if t.duration_s(self.settings.accel_rad_s2) <= remaining_s]
        if d.largest_now[1] < goal:
            d.reason = 'thresholds_met'
        elif turns_left is not None and turns_left <= 0:
            d.reason = 'max_turns'
        elif not fits:
            d.reason = 'budget'
        else:
            keys = {}
            m_now = measure(now, goal)
            predicted = self.predicted_all(cal, fits)
            for t in fits:
                r = predicted[t.name]
                d.predicted[t.name] = largest(r)
                keys[t.name] = sorted((_finite(v) for v in r.values()), reverse=True)
                d.rate_per_s[t.name] = ((m_now - measure(r, goal))
                                        / t.duration_s(self.settings.accel_rad_s2))
            if self.criterion == 'per_second':
                best = max(d.rate_per_s.values())
                if best > 0.0:
                    keys = {n: v for n, v in keys.items()
                            if d.rate_per_s[n] >= best * (1.0 - TIE_FRACTION)}
            d.turn = next(t for t in fits if t.name == _leximin(keys))
            d.reason = 'chosen'
        d.cpu_s = time.process_time() - c0
        return d


def _leximin(keys: dict[str, list[float]]) -> str:
    """The name whose descending ratio list is smallest, entries within TIE_FRACTION equal."""
    names = list(keys)
    for pos in range(max(len(v) for v in keys.values())):
        best = min(keys[n][pos] for n in names)
        names = [n for n in names if keys[n][pos] <= best * (1.0 + TIE_FRACTION)]
        if len(names) == 1:
            break
    return names[0]


_FORK_MARGIN_S = 1.0  # forks this far before the deceleration: past the time offset
                     # (tens of ms), the rate's difference step (1 ms) and a gyro row


def _feed(cal: LsqCalibrator, data: dict, lo_ns: int, hi_ns: int | None) -> None:
    """Feeds cal the stream's samples stamped in (lo_ns, hi_ns] (hi None: to its end), the
    gyro rows up to each star-tracker stamp before it (one row: add_gyro, more: a block)."""
    tg, y, dt, ts, q_st = data['tg'], data['y'], data['dt'], data['ts'], data['q']
    i = int(np.searchsorted(tg, lo_ns, side='right'))
    n = len(tg) if hi_ns is None else int(np.searchsorted(tg, hi_ns, side='right'))
    j0 = int(np.searchsorted(ts, lo_ns, side='right'))
    j1 = len(ts) if hi_ns is None else int(np.searchsorted(ts, hi_ns, side='right'))
    for t_st, q in zip(ts[j0:j1].tolist(), q_st[j0:j1]):
        k = min(int(np.searchsorted(tg, t_st, side='right')), n)
        if k == i + 1:  # one gyro row per star-tracker sample: the per-sample form
            cal.add_gyro(int(tg[i]), y[i], dt)
        elif k > i:  # the gyro rows up to this star-tracker stamp, as one block
            cal.add_gyros(tg[i:k], y[i:k], dt)
        i = max(i, k)
        cal.add_star_tracker(t_st, q)
    if i < n:
        cal.add_gyros(tg[i:n], y[i:n], dt)


def _rate(prof: SlewProfile, t: np.ndarray) -> np.ndarray:
    """Rate magnitude (rad/s) of the slew at times t (s), from its angle profile."""
    h = 1e-3
    return (prof.angles(t + h) - prof.angles(t - h)) / (2.0 * h)


class AdaptivePhase:
    """One adaptive calibration phase: its candidates, turn count and time budget, and the
    decisions made so far (the on-board side of the phase, without ROS).

    next(cal, t_s) at each turn's end (and at the phase's start) gives the next Decision;
    the phase is over once a decision has no turn.
    """

    def __init__(self, planner: TurnPlanner, turns: list[Turn], max_turns: int,
                 budget_s: float, t_start_s: float, goal: float = 1.0) -> None:
        self.planner = planner
        self.turns = list(turns)
        self.max_turns = int(max_turns)
        self.budget_s = float(budget_s)
        self.t_start_s = float(t_start_s)  # when the budget starts, s
        self.goal = float(goal)
        self.decisions: list[Decision] = []

    @property
    def done(self) -> bool:
        return bool(self.decisions) and self.decisions[-1].turn is None

    def next(self, cal: LsqCalibrator, t_s: float) -> Decision:
        """The decision at simulated time t_s (s) from the calibrator's state then."""
        flown = sum(1 for d in self.decisions if d.turn is not None)
        d = self.planner.decide(cal, self.turns,
                                remaining_s=self.budget_s - (t_s - self.t_start_s),
                                turns_left=self.max_turns - flown, goal=self.goal)
        self.decisions.append(d)
        return d
