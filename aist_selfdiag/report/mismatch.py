"""Mismatch statistics: a stage's body rate minus the true body rate, per axis, deg/s."""

from __future__ import annotations

import numpy as np

RAD2DEG = 180.0 / np.pi


def align(t_a: np.ndarray, t_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices into a and b of the stamps the two series share."""
    _, ia, ib = np.intersect1d(t_a, t_b, assume_unique=True, return_indices=True)
    return ia, ib


def turn_intervals(phases: list[dict], t0: float, t1: float) -> list[tuple[float, float]]:
    """(start, end) in s of every slew segment that lies inside [t0, t1]."""
    return [(p['t_start'], p['t_end']) for p in phases
            if p['segment'] == 'slew' and p['t_start'] >= t0 and p['t_end'] <= t1]


def mismatch_stats(t_ns: np.ndarray, err_rad_s: np.ndarray, window_s: tuple[float, float],
                   turns: list[tuple[float, float]]) -> dict:
    """rms, max |.|, and the largest |mean| over any single turn, per axis, deg/s."""
    t = t_ns * 1e-9
    sel = (t > window_s[0]) & (t <= window_s[1])  # sample k covers (t_k - dt, t_k]
    e = err_rad_s[sel] * RAD2DEG
    ts = t[sel]
    turn_max = np.zeros(3)
    for a, b in turns:
        m = (ts > a) & (ts <= b)
        if m.any():
            turn_max = np.maximum(turn_max, np.abs(e[m].mean(axis=0)))
    if e.size == 0:
        nan = [float('nan')] * 3
        return {'rms': nan, 'max_abs': nan, 'turn_mean_abs_max': nan,
                'window_s': list(window_s), 'samples': 0}
    return {
        'rms': np.sqrt(np.mean(e ** 2, axis=0)).tolist(),
        'max_abs': np.max(np.abs(e), axis=0).tolist(),
        'turn_mean_abs_max': turn_max.tolist(),
        'window_s': [float(window_s[0]), float(window_s[1])],
        'samples': int(e.shape[0]),
    }
