"""Independent expectations for live runs, built from the bag's truth topics and the
report's drawn truth with the FOG measurement model written out here (not the project's
code): reading = (1 + dk_i) e_i . w + a_i |e_i . w| + b_i + noise (a_i the asymmetric
scale factor), so the raw mismatch through the nominal axes is E0^-1 (G w + a |E w| + b) - w
plus noise.
"""

from __future__ import annotations

import math

import numpy as np

from aist_selfdiag.bag.streams import read_streams

RAD2DEG = 180.0 / math.pi


def predicted_raw_turn_means(bag, truth: dict, nominal_axes=np.eye(3)) -> dict:
    """Per slew segment: the noise-free mean raw mismatch (3,) deg/s and its samples."""
    s = read_streams(bag, {'/truth/angular_velocity': 'vector3'})
    t_ns, w = s.get('/truth/angular_velocity')
    t = t_ns * 1e-9
    k = np.asarray(truth['scale_factor_error'], dtype=float)
    axes = np.asarray(truth['axes_body'], dtype=float)
    g = (1.0 + k)[:, None] * axes
    b = np.asarray(truth['bias_rad_s'], dtype=float)
    a = np.asarray(truth.get('asymmetric_scale_factor', np.zeros(3)), dtype=float)
    e0_inv = np.linalg.inv(np.asarray(nominal_axes, dtype=float))
    err = (w @ g.T + a * np.abs(w @ axes.T) + b) @ e0_inv.T - w
    out = {}
    for seg in s.phases:
        if seg['segment'] != 'slew':
            continue
        sel = (t > seg['t_start']) & (t <= seg['t_end'])
        if sel.any():
            out[(seg['t_start'], seg['t_end'])] = (err[sel].mean(axis=0) * RAD2DEG,
                                                   int(sel.sum()))
    return out


def raw_turn_tolerance_deg_s(truth: dict, samples: int) -> np.ndarray:
    """4 sigma of a turn's mean raw mismatch about its noise-free value: the white noise
    averaged over the turn's samples, plus 3 sigma of the bias's Gauss-Markov wander."""
    sigma = np.asarray(truth['noise_sigma_rad_s'], dtype=float) * RAD2DEG
    bi = np.asarray(truth['bias_instability_rad_s'], dtype=float) * RAD2DEG
    return 4.0 * sigma / math.sqrt(samples) + 3.0 * bi
