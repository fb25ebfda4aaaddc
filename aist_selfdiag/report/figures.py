"""The run's figures (the paper's Figures 1, 3-7, 9-14 and an Allan-deviation plot) as PNGs.

Input is the report dict of ``report.build_report`` (its ``_streams`` holds the recorded
series). Times are simulation seconds, rates deg/s, scale-factor errors ppm. A figure
whose data is missing is skipped.
"""

from __future__ import annotations

import gc
from pathlib import Path
from typing import Any, Callable

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

RAD2DEG = 180.0 / np.pi
PPM = 1e6
AXES = 'xyz'
COLORS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red')
SIZE_IN = (8.0, 4.5)  # in, single-panel figures
SIZE_3_IN = (8.0, 6.5)  # in, three stacked panels
DPI = 110
MAX_POINTS = 4000  # per line; longer series are drawn as min/max envelopes
PHASE_SHADES = ('#f6f6f6', '#eaf0f8')
SLEW_SHADE = '#fbe9d0'
METHOD_STYLE = {'paper': ('tab:orange', 'paper (formulas 4-10)'),
                'lsq': ('tab:blue', 'least squares')}

Series = tuple[np.ndarray, np.ndarray]


# --- data helpers ------------------------------------------------------------------------
def _series(report: dict[str, Any], topic: str) -> Series | None:
    """(t s, values) of a recorded topic, or None when it is absent or empty."""
    streams = report.get('_streams')
    if streams is None:
        return None
    t_ns, v = streams.get(topic)
    if t_ns.size == 0:
        return None
    return np.asarray(t_ns, dtype=np.int64) * 1e-9, np.asarray(v, dtype=float)


def _nominal(report: dict[str, Any]) -> np.ndarray:
    """Nominal sensitive axes as rows (3, 3); identity unless the report names them."""
    raw = report.get('nominal_axes')
    if raw is None:
        raw = report.get('params', {}).get('fog.nominal_axes')
    return np.eye(3) if raw is None else np.asarray(raw, dtype=float).reshape(3, 3)


def _body_rate(report: dict[str, Any], topic: str) -> Series | None:
    """A stage's body rate (t s, (N, 3) rad/s); /fog/imu is mapped through the nominal axes."""
    s = _series(report, topic)
    if s is None:
        return None
    t, v = s
    if topic == '/fog/imu':
        v = np.linalg.solve(_nominal(report), v.T).T
    return t, v


def _mismatch(report: dict[str, Any], topic: str) -> Series | None:
    """A stage's body rate minus the true body rate at shared stamps, (t s, (N, 3) deg/s)."""
    stage = _body_rate(report, topic)
    truth = _series(report, '/truth/angular_velocity')
    if stage is None or truth is None:
        return None
    streams = report['_streams']
    _, ia, ib = np.intersect1d(streams.get(topic)[0],
                               streams.get('/truth/angular_velocity')[0],
                               assume_unique=True, return_indices=True)
    if ia.size == 0:
        return None
    return stage[0][ia], (stage[1][ia] - truth[1][ib]) * RAD2DEG


def _window(s: Series, t0: float, t1: float) -> Series | None:
    """The part of a series inside [t0, t1] s, or None when empty."""
    sel = (s[0] >= t0) & (s[0] <= t1)
    return (s[0][sel], s[1][sel]) if sel.any() else None


def _segments(report: dict[str, Any]) -> list[dict]:
    """Hold/slew segments: report['segments'] or the streams' phases."""
    segs = report.get('segments')
    if not segs and report.get('_streams') is not None:
        segs = report['_streams'].phases
    return list(segs or [])


def _phase_spans(report: dict[str, Any]) -> list[tuple[str, float, float]]:
    """(name, start s, end s) of every scenario phase."""
    phases = report.get('phases') or []
    if phases and all('start_s' in p for p in phases):
        return [(p['name'], float(p['start_s']), float(p['end_s'])) for p in phases]
    spans: dict[str, list[float]] = {}
    for s in _segments(report):
        a = spans.setdefault(s['phase'], [s['t_start'], s['t_end']])
        a[0], a[1] = min(a[0], s['t_start']), max(a[1], s['t_end'])
    return sorted(((n, a, b) for n, (a, b) in spans.items()), key=lambda p: p[1])


def _acquisition(report: dict[str, Any]) -> tuple[float, float] | None:
    """(start, end) s of the acquisition phase: the 'acquire' phase, else the first."""
    spans = _phase_spans(report)
    for name, a, b in spans:
        if name == 'acquire':
            return a, b
    return (spans[0][1], spans[0][2]) if spans else None


def _post_window(report: dict[str, Any], stage: str) -> tuple[float, float] | None:
    """The post-calibration window (s) of a stage: its window_s, else the 'apply' phase on."""
    w = report.get('mismatch_deg_s', {}).get(stage, {}).get('window_s')
    if w is not None:
        return float(w[0]), float(w[1])
    spans = _phase_spans(report)
    starts = [a for name, a, _ in spans if name == 'apply']
    return (starts[0], max(b for _, _, b in spans)) if starts else None


def _measurement_window(report: dict[str, Any]) -> tuple[float, float] | None:
    """(start, end) s of the phases holding the measurement turns (before calibration)."""
    post = _post_window(report, 'calibrated')
    cut = post[0] if post else np.inf
    slews = [s for s in _segments(report) if s['segment'] == 'slew' and s['t_end'] <= cut]
    if not slews:
        return None
    names = {s['phase'] for s in slews}
    spans = [(a, b) for name, a, b in _phase_spans(report) if name in names]
    if not spans:
        return min(s['t_start'] for s in slews), max(s['t_end'] for s in slews)
    return min(a for a, _ in spans), max(b for _, b in spans)


def _decimate(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> Series:
    """A min/max envelope of a 1-D series with at most max_points points, in time order."""
    n = t.size
    if n <= max_points:
        return t, y
    bins = max_points // 2
    per = -(-n // bins)
    pad = bins * per - n
    yy = np.concatenate([y, np.full(pad, y[-1])]).reshape(bins, per)
    base = np.arange(bins) * per
    i_min = base + np.argmin(yy, axis=1)
    i_max = base + np.argmax(yy, axis=1)
    idx = np.minimum(np.stack([np.minimum(i_min, i_max), np.maximum(i_min, i_max)], 1)
                     .ravel(), n - 1)
    return t[idx], y[idx]


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples (shorter at the ends), per column."""
    m = y.shape[0]
    n = int(max(1, min(n, m)))
    c = np.concatenate([np.zeros((1,) + y.shape[1:]), np.cumsum(y, axis=0)])
    i = np.arange(m)
    lo = np.clip(i - n // 2, 0, m)
    hi = np.clip(i - n // 2 + n, 0, m)
    return (c[hi] - c[lo]) / (hi - lo).reshape((-1,) + (1,) * (y.ndim - 1))


def _samples_per(t: np.ndarray, seconds: float) -> int:
    """How many samples of a series span the given seconds."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    return max(1, int(round(seconds / max(dt, 1e-9))))


def _stamp_s(msg: Any) -> float:
    st = msg.header.stamp
    return float(st.sec) + float(st.nanosec) * 1e-9


# --- drawing helpers ---------------------------------------------------------------------
def _figure(size: tuple[float, float] = SIZE_IN, rows: int = 1) -> tuple[Figure, list]:
    fig = Figure(figsize=size, dpi=DPI, layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _finish(fig: Figure, axes: list, title: str, extra: list | None = None,
            ncol: int = 4) -> None:
    """Title the figure and gather the panels' legend entries below it, once each."""
    fig.suptitle(title)
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if not lab.startswith('_'):
                seen.setdefault(lab, h)
    for h in extra or []:
        seen.setdefault(h.get_label(), h)
    if seen:
        fig.legend(list(seen.values()), list(seen.keys()), loc='outside lower center',
                   ncol=min(ncol, len(seen)), fontsize=8, frameon=False)


def _line(ax, t: np.ndarray, y: np.ndarray, **kw) -> None:
    """Plot a 1-D series, as a min/max envelope when long."""
    td, yd = _decimate(t, y)
    ax.plot(td, yd, **kw)


def _mark_phases(ax, spans: list[tuple[str, float, float]], t0: float, t1: float,
                 label: bool = True, shade: bool = True) -> None:
    """Mark the phases inside [t0, t1] s (alternate shading, boundaries), named at the top
    when more than one is in view."""
    label = label and sum(min(b, t1) > max(a, t0) for _, a, b in spans) > 1
    for k, (name, a, b) in enumerate(spans):
        a, b = max(a, t0), min(b, t1)
        if b <= a:
            continue
        if shade:
            ax.axvspan(a, b, color=PHASE_SHADES[k % 2], zorder=0, lw=0)
        if a > t0:
            ax.axvline(a, color='0.45', lw=0.7, ls=':', zorder=1)
        if label:
            ax.text((a + b) / 2, 0.98, name, transform=ax.get_xaxis_transform(),
                    ha='center', va='top', fontsize=8, color='0.3', clip_on=True)


def _mark_slews(ax, segments: list[dict], t0: float, t1: float) -> None:
    """Shade the slew segments inside [t0, t1] s."""
    for s in segments:
        a, b = max(s['t_start'], t0), min(s['t_end'], t1)
        if s['segment'] == 'slew' and b > a:
            ax.axvspan(a, b, color=SLEW_SHADE, zorder=0, lw=0)


def _slew_handles(segments: list[dict], t0: float, t1: float) -> list:
    """A legend patch for the slew shading when a slew lies inside [t0, t1] s."""
    from matplotlib.patches import Patch

    if any(s['segment'] == 'slew' and s['t_end'] > t0 and s['t_start'] < t1
           for s in segments):
        return [Patch(color=SLEW_SHADE, label='slew')]
    return []


def _limits(t: np.ndarray) -> tuple[float, float]:
    return float(t[0]), float(t[-1])


def _sci(ax) -> None:
    ax.ticklabel_format(axis='y', style='sci', scilimits=(-2, 3), useMathText=True)


# --- the figures -------------------------------------------------------------------------
def _settle_time(t: np.ndarray, w: np.ndarray, fraction: float = 0.05) -> float:
    """The last time (s) the rate norm exceeds fraction of its peak."""
    norm = np.linalg.norm(w, axis=1)
    above = np.nonzero(norm > fraction * norm.max())[0]
    return float(t[above[-1]]) if above.size else float(t[0])


def _fig01(report: dict[str, Any], path: Path) -> Path | None:
    """Body rate during acquisition, deg/s: the transient, and the hold after it (zoomed)."""
    truth = _series(report, '/truth/angular_velocity')
    fog = _body_rate(report, '/fog/imu')
    src = truth if truth is not None else fog
    if src is None:
        return None
    win = _acquisition(report) or _limits(src[0])
    truth = _window(truth, *win) if truth is not None else None
    fog = _window(fog, *win) if fog is not None else None
    ref = truth if truth is not None else fog
    if ref is None:
        return None
    t0, t1 = _limits(ref[0])
    settle = _settle_time(*ref)
    cut = min(t1, max(t0 + 3.0 * (settle - t0), t0 + 60.0))
    parts = [(t0, cut, 'transient')]
    if settle < t1 and t1 - settle > 0.1 * (cut - t0):
        parts.append((settle, t1, 'after settling (zoomed)'))
    fig = Figure(figsize=SIZE_3_IN if len(parts) == 2 else SIZE_IN, dpi=DPI,
                 layout='constrained')
    FigureCanvasAgg(fig)
    axes = list(fig.subplots(len(parts), 1, squeeze=False)[:, 0])
    for ax, (a, b, name) in zip(axes, parts):
        for i in range(3):
            if fog is not None:
                s = _window(fog, a, b)
                if s is not None:
                    _line(ax, s[0], s[1][:, i] * RAD2DEG, color=COLORS[i], lw=0.8,
                          label=f'FOG ω{AXES[i]} (nominal axes)')
        if truth is not None:
            s = _window(truth, a, b)
            for i in range(3 if s is not None else 0):
                _line(ax, s[0], s[1][:, i] * RAD2DEG, color='k', lw=0.7, ls='--',
                      label='true ω')
        ax.axhline(0.0, color='0.5', lw=0.5)
        ax.set(xlim=(a, b), xlabel='time (s)', ylabel='angular rate (deg/s)')
        ax.set_title(name, fontsize=9, loc='left')
        _sci(ax)
        ax.grid(alpha=0.3)
    _finish(fig, axes, 'Fig. 1 — Body angular rate during three-axis acquisition')
    return _save(fig, path)


def _mismatch_panels(report: dict[str, Any], err: Series, title: str, path: Path,
                     smooth_s: float, stats: dict | None = None,
                     before: tuple[str, dict] | None = None) -> Path:
    """Three stacked panels of a mismatch (deg/s) with its moving mean and the slews."""
    t, e = err
    t0, t1 = _limits(t)
    fig, axes = _figure(SIZE_3_IN, rows=3)
    mean = _smooth(e, _samples_per(t, smooth_s))
    segs = _segments(report)
    spans = _phase_spans(report)
    for i, ax in enumerate(axes):
        _mark_slews(ax, segs, t0, t1)
        _mark_phases(ax, spans, t0, t1, label=i == 0, shade=False)
        _line(ax, t, e[:, i], color=COLORS[i], lw=0.6, label=f'Δω{AXES[i]}')
        _line(ax, t, mean[:, i], color='k', lw=1.0,
              label=f'{smooth_s:.0f} s moving mean' if i == 2 else None)
        ax.axhline(0.0, color='0.5', lw=0.5)
        rms = stats['rms'][i] if stats and stats.get('rms') else float(
            np.sqrt(np.mean(e[:, i] ** 2)))
        text = f'rms {rms:.2e} deg/s'
        if before is not None and before[1].get('rms'):
            text += f'  ({before[0]}: {before[1]["rms"][i]:.2e})'
        ax.text(0.01, 0.04, text, transform=ax.transAxes, ha='left', va='bottom',
                fontsize=8, bbox={'facecolor': 'white', 'alpha': 0.8, 'lw': 0})
        ax.set_ylabel(f'Δω{AXES[i]} (deg/s)')
        # Scale to the bulk of the data (a start-up transient would flatten the rest).
        lo, hi = np.percentile(e[:, i], [0.1, 99.9]) if len(e) else (0.0, 0.0)
        pad = 0.25 * max(hi - lo, 1e-12)
        ax.set_ylim(lo - pad, hi + pad)
        _sci(ax)
        ax.grid(alpha=0.3)
    axes[-1].set(xlabel='time (s)', xlim=(t0, t1))
    _finish(fig, axes, title, _slew_handles(segs, t0, t1), ncol=5)
    return _save(fig, path)


def _fig03(report: dict[str, Any], path: Path) -> Path | None:
    """Raw mismatch (FOG through nominal axes minus truth) during acquisition, deg/s."""
    err = _mismatch(report, '/fog/imu')
    if err is None:
        return None
    win = _acquisition(report) or _limits(err[0])
    err = _window(err, *win)
    if err is None:
        return None
    smooth = max(10.0, (win[1] - win[0]) / 200.0)
    return _mismatch_panels(report, err, 'Fig. 3 — Rate mismatch (FOG − true) during '
                            'three-axis acquisition', path, smooth)


def _fig_fog(report: dict[str, Any], axis: int, path: Path) -> Path | None:
    """One FOG's readings over the measurement phases: raw, smoothed and segment means."""
    s = _series(report, '/fog/imu')
    if s is None:
        return None
    win = _measurement_window(report) or _limits(s[0])
    s = _window(s, *win)
    if s is None:
        return None
    t, y = s[0], s[1][:, axis] * RAD2DEG
    fig, (ax,) = _figure()
    segs = _segments(report)
    _mark_slews(ax, segs, *win)
    _mark_phases(ax, _phase_spans(report), *win, shade=False)
    _line(ax, t, y, color='0.55', lw=0.5, label=f'FOG {AXES[axis]} reading')
    _line(ax, t, _smooth(y, _samples_per(t, 10.0)), color=COLORS[axis], lw=1.4,
          label='smoothed (10 s moving mean)')
    first = True
    for seg in segs:
        a, b = max(seg['t_start'], win[0]), min(seg['t_end'], win[1])
        sel = (t > a) & (t <= b)
        if b <= a or not sel.any():
            continue
        ax.hlines(y[sel].mean(), a, b, color='k', lw=1.2, ls='--',
                  label='segment mean' if first else None)
        first = False
    ax.set(xlabel='time (s)', ylabel=f'FOG {AXES[axis]} reading (deg/s)', xlim=win)
    ax.margins(y=0.1)
    ax.grid(alpha=0.3)
    _finish(fig, [ax], f'Fig. {4 + axis} — FOG {AXES[axis]} measurements: smoothed '
            'approximation and mean', _slew_handles(segs, *win))
    return _save(fig, path)


def _continuous(q: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) with signs flipped so consecutive ones lie in one hemisphere."""
    if q.shape[0] < 2:
        return q
    d = np.einsum('ij,ij->i', q[1:], q[:-1])
    sign = np.concatenate([[1.0], np.cumprod(np.where(d < 0, -1.0, 1.0))])
    return q * sign[:, None]


def _fig07(report: dict[str, Any], path: Path) -> Path | None:
    """Star-tracker quaternion components over the measurement phases (truth dashed)."""
    st = _series(report, '/star_tracker/attitude')
    truth = _series(report, '/truth/attitude')
    if st is not None:
        ok = np.linalg.norm(st[1], axis=1) > 0.5  # all-zero rows: no solution
        st = (st[0][ok], st[1][ok]) if ok.any() else None
    src = st if st is not None else truth
    if src is None:
        return None
    win = _measurement_window(report) or _limits(src[0])
    st = _window(st, *win) if st is not None else None
    truth = _window(truth, *win) if truth is not None else None
    if st is None and truth is None:
        return None
    fig, (ax,) = _figure()
    segs = _segments(report)
    _mark_slews(ax, segs, *win)
    _mark_phases(ax, _phase_spans(report), *win, shade=False)
    ref = None
    if st is not None:
        q = _continuous(st[1])
        ref = q[0]
        t = st[0]
        gap = np.diff(t) > 5.0 * float(np.median(np.diff(t))) if t.size > 1 else None
        for k, name in enumerate('xyzw'):
            y = q[:, k].copy()
            if gap is not None and gap.any():
                y[1:][gap] = np.nan  # no line across missing solutions
            _line(ax, t, y, color=COLORS[k], lw=1.3, label=f'q{name} star tracker', zorder=2)
    if truth is not None:
        qt = _continuous(truth[1])
        if ref is not None and np.dot(qt[0], ref) < 0:
            qt = -qt
        for k in range(4):
            _line(ax, truth[0], qt[:, k], color='k', lw=0.7, ls='--', label='true', zorder=3)
    ax.set(xlabel='time (s)', ylabel='quaternion component (-)', xlim=win)
    lo, hi = ax.get_ylim()
    ax.set_ylim(max(lo, -1.05), min(hi + 0.1 * (hi - lo), 1.1))
    ax.grid(alpha=0.3)
    _finish(fig, [ax], 'Fig. 7 — Attitude quaternion (x, y, z, w) over the measurement '
            'phases', _slew_handles(segs, *win), ncol=6)
    return _save(fig, path)


def _cal_series(msgs: list, method: str, axis: int) -> tuple[np.ndarray, ...] | None:
    """(t s, δk ppm, σ ppm) of one method's estimates for one axis, finite ones only."""
    rows = [(_stamp_s(m), float(np.asarray(m.scale_factor_error, float)[axis]),
             float(np.asarray(m.sigma_scale_factor_error, float)[axis]))
            for m in msgs if m.method == method]
    if not rows:
        return None
    a = np.array(rows)
    a = a[np.argsort(a[:, 0], kind='stable')]
    a = a[np.isfinite(a[:, 1])]
    if a.size == 0:
        return None
    return a[:, 0], a[:, 1] * PPM, a[:, 2] * PPM


def _ppm_to_k_ppm(x):
    """δk (ppm) to K − 1 (ppm) with K = 1 / (1 + δk); the map is its own inverse."""
    x = np.asarray(x, dtype=float)
    return (1.0 / (1.0 + x * 1e-6) - 1.0) * 1e6


def _fig_scale(report: dict[str, Any], axis: int, path: Path) -> Path | None:
    """Scale-factor error estimates of one axis over time, both methods, ±1σ and truth."""
    streams = report.get('_streams')
    msgs = streams.messages.get('/calibration/result', []) if streams is not None else []
    data = {m: _cal_series(msgs, m, axis) for m in METHOD_STYLE}
    data = {m: d for m, d in data.items() if d is not None}
    if not data:
        return None
    truth = report.get('truth', {}).get('scale_factor_error')
    true_ppm = float(truth[axis]) * PPM if truth is not None else None
    t_all = np.concatenate([d[0] for d in data.values()])
    spans = _phase_spans(report)
    t0 = min(0.0, float(t_all.min()))
    t1 = max(float(t_all.max()), max((b for _, _, b in spans), default=0.0))
    fig, (ax,) = _figure()
    _mark_phases(ax, spans, t0, t1)
    focus = [] if true_ppm is None else [true_ppm]
    for method, (t, est, sig) in data.items():
        color, label = METHOD_STYLE[method]
        ok = np.isfinite(sig)
        if ok.any():
            ax.fill_between(t, np.where(ok, est - sig, np.nan), np.where(ok, est + sig, np.nan),
                            color=color, alpha=0.25, lw=0, label=f'{method} ±1σ')
            near = ok & (sig <= 10.0 * np.min(sig[ok]))
            focus += list(est[near] - sig[near]) + list(est[near] + sig[near])
        else:
            focus += list(est[-max(1, est.size // 2):])
        ax.plot(t, est, color=color, lw=1.3, marker='.', ms=3, label=label)
    if true_ppm is not None:
        ax.axhline(true_ppm, color='k', lw=1.0, ls='--', label=f'truth {true_ppm:.0f} ppm')
    applied = [_stamp_s(m) for m in msgs if getattr(m, 'applied', False)]
    if applied:
        ax.axvline(min(applied), color='tab:red', lw=1.0, ls='-.', label='calibration applied')
    lo, hi = float(np.min(focus)), float(np.max(focus))
    half = max((hi - lo) / 2 * 1.3, 50.0)
    mid = (hi + lo) / 2
    ax.set(xlabel='time (s)', ylabel=f'δk{AXES[axis]} (ppm)', xlim=(t0, t1),
           ylim=(mid - half, mid + half * 1.15))
    sec = ax.secondary_yaxis('right', functions=(_ppm_to_k_ppm, _ppm_to_k_ppm))
    sec.set_ylabel(f'K{AXES[axis]} − 1 (ppm), K = 1/(1 + δk)')
    ax.grid(alpha=0.3)
    _finish(fig, [ax], f'Fig. {9 + axis} — Scale factor for ω{AXES[axis]}: estimates vs. '
            'time', ncol=3)
    return _save(fig, path)


def _fig12(report: dict[str, Any], path: Path) -> Path | None:
    """Body rate over the whole scenario with the phases shaded and named, deg/s."""
    s = _series(report, '/truth/angular_velocity')
    label = 'true ω'
    if s is None:
        s, label = _body_rate(report, '/fog/imu'), 'FOG ω'
    if s is None:
        return None
    t, w = s
    fig, (ax,) = _figure()
    lim = _limits(t)
    _mark_phases(ax, _phase_spans(report), *lim)
    for i in range(3):
        _line(ax, t, w[:, i] * RAD2DEG, color=COLORS[i], lw=0.9, label=f'{label}{AXES[i]}')
    ax.set(xlabel='time (s)', ylabel='angular rate (deg/s)', xlim=lim)
    ax.margins(y=0.12)
    ax.grid(alpha=0.3)
    _finish(fig, [ax], 'Fig. 12 — Body angular rate over the calibration scenario')
    return _save(fig, path)


def _fig_post(report: dict[str, Any], stage: str, topic: str, prev: str, number: int,
              title: str, path: Path) -> Path | None:
    """A stage's mismatch over the post-calibration window, deg/s."""
    err = _mismatch(report, topic)
    if err is None:
        return None
    win = _post_window(report, stage) or _limits(err[0])
    err = _window(err, *win)
    if err is None:
        return None
    stats = report.get('mismatch_deg_s', {})
    before = (prev, stats[prev]) if prev in stats else None
    return _mismatch_panels(report, err, f'Fig. {number} — {title}', path, 10.0,
                            stats.get(stage), before)


def _fig_allan(report: dict[str, Any], path: Path) -> Path | None:
    """Allan curves of the flight estimate (deg/h): readings alone and gyro minus star tracker.

    The readings' Allan deviation (the body's motion lifts it above ~0.4 s), the ARW line
    N/sqrt(tau) read off its shortest taus, the modified Allan deviation of gyro angle minus
    star-tracker angle with its intervals, the fitted model (star tracker + ARW +
    Gauss-Markov bias) and the tau at which the bias instability is read.
    """
    from matplotlib.lines import Line2D

    noise = report.get('noise', {})
    allan = noise.get('_allan')
    if not allan or not allan.get('readings'):
        return None
    k = RAD2DEG * 3600.0
    rd, ph = allan['readings'], allan.get('phase')
    taus_r = np.asarray(rd['taus_s'], dtype=float)
    if taus_r.size == 0:
        return None
    adev_r = np.asarray(rd['adev'], dtype=float).reshape(3, -1) * k
    arw = np.asarray(allan['arw_deg_rt_h'], dtype=float)
    bi = np.asarray(allan['bias_instability_deg_h'], dtype=float)
    arw_iv = np.asarray(allan['arw_interval_deg_rt_h'], dtype=float).reshape(3, 2)
    bi_iv = np.asarray(allan['bias_instability_interval_deg_h'], dtype=float).reshape(3, 2)
    fig, (ax,) = _figure()
    for i in range(3):
        c = COLORS[i]
        ax.plot(taus_r, adev_r[i], color=c, lw=0.8, ls='-', marker='x', ms=3, alpha=0.6)
        if np.isfinite(arw[i]):
            ax.plot(taus_r, 60.0 * arw[i] / np.sqrt(taus_r), color=c, lw=0.7, ls=':')
        label = (f'FOG {AXES[i]}: ARW {arw[i]:.3g} [{arw_iv[i, 0]:.3g}, {arw_iv[i, 1]:.3g}]'
                 ' deg/√h')
        if np.isfinite(bi[i]):
            label += f', BI {bi[i]:.2g} [{bi_iv[i, 0]:.2g}, {bi_iv[i, 1]:.2g}] deg/h'
        if ph is not None:
            taus_p = np.asarray(ph['taus_s'], dtype=float)
            md = np.asarray(ph['mdev'], dtype=float).reshape(3, -1)[i] * k
            lo = np.asarray(ph['mdev_lo'], dtype=float).reshape(3, -1)[i] * k
            hi = np.asarray(ph['mdev_hi'], dtype=float).reshape(3, -1)[i] * k
            ax.errorbar(taus_p, md, yerr=[md - lo, hi - md], color=c, lw=1.2, marker='o',
                        ms=3, capsize=2, label=label)
            model = np.asarray(ph['model'], dtype=float).reshape(3, -1)[i] * k
            ax.plot(taus_p, model, color=c, lw=0.8, ls='--')
        else:
            ax.plot([], [], color=c, marker='o', label=label)
    if allan.get('tau_bias_s'):
        ax.axvline(float(allan['tau_bias_s']), color='0.4', lw=0.8, ls='-.')
    ax.set(xscale='log', yscale='log', xlabel='averaging time τ (s)',
           ylabel='Allan deviation (deg/h)')
    window = noise.get('allan_window_s')
    level = allan.get('ci')
    if window:
        ax.text(0.99, 0.98, f'flight data only, hold {window[0]:.0f}–{window[1]:.0f} s'
                + (f', {100 * level:.0f} % intervals' if level else ''),
                transform=ax.transAxes, ha='right', va='top', fontsize=8)
    ax.grid(alpha=0.3, which='both')
    styles = [
        Line2D([], [], color='0.3', lw=0.8, marker='x', ms=3,
               label='readings alone: Allan dev. (motion above ~0.4 s)'),
        Line2D([], [], color='0.3', lw=0.7, ls=':', label='ARW line N/√τ'),
        Line2D([], [], color='0.3', lw=1.2, marker='o', ms=3,
               label='gyro − star tracker: modified Allan dev.'),
        Line2D([], [], color='0.3', lw=0.8, ls='--',
               label='fit: star tracker + ARW + Gauss-Markov bias'),
        Line2D([], [], color='0.4', lw=0.8, ls='-.', label='τ of the bias instability'),
    ]
    _finish(fig, [ax], 'Allan deviation of the FOGs from flight data', extra=styles, ncol=1)
    return _save(fig, path)


def _plan() -> list[tuple[str, Callable[[dict[str, Any], Path], Path | None]]]:
    """(file name, drawing function) of every figure, in order."""
    plan: list[tuple[str, Callable[[dict[str, Any], Path], Path | None]]] = [
        ('fig01_rate_acquisition.png', _fig01),
        ('fig03_mismatch_acquisition.png', _fig03),
    ]
    for i in range(3):
        plan.append((f'fig{4 + i:02d}_fog_{AXES[i]}.png',
                     lambda r, p, i=i: _fig_fog(r, i, p)))
    plan.append(('fig07_quaternions.png', _fig07))
    for i in range(3):
        plan.append((f'fig{9 + i:02d}_scale_factor_{AXES[i]}.png',
                     lambda r, p, i=i: _fig_scale(r, i, p)))
    plan += [
        ('fig12_rate_scenario.png', _fig12),
        ('fig13_mismatch_calibrated.png',
         lambda r, p: _fig_post(r, 'calibrated', '/fog/imu_calibrated', 'raw', 13,
                                'Rate mismatch (FOG − true) after calibration', p)),
        ('fig14_mismatch_denoised.png',
         lambda r, p: _fig_post(r, 'denoised', '/fog/rate_filtered', 'calibrated', 14,
                                'Rate mismatch after calibration and noise removal', p)),
        ('allan_deviation.png', _fig_allan),
    ]
    return plan


def make_figures(report: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write every figure whose data the report holds into out_dir; the PNGs written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, draw in _plan():
        path = draw(report, out_dir / name)
        if path is not None:
            written.append(path)
        gc.collect()  # a drawn figure is a reference cycle; free it before the next one
    return written
