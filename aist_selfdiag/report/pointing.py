"""Pointing: the true attitude against the controller's reference, in degrees.

The angle of the rotation between /attitude/reference (the controller's reference at each
control instant) and /truth/attitude at the same stamps: 2 acos |q_ref . q_true| for unit
quaternions (x, y, z, w).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from aist_selfdiag.report.mismatch import RAD2DEG, align


def attitude_error_deg(t_ref_ns: np.ndarray, q_ref: np.ndarray, t_true_ns: np.ndarray,
                       q_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(stamps s, error angle deg) at the stamps both series share."""
    ia, ib = align(t_ref_ns, t_true_ns)
    a = q_ref[ia] / np.linalg.norm(q_ref[ia], axis=1, keepdims=True)
    b = q_true[ib] / np.linalg.norm(q_true[ib], axis=1, keepdims=True)
    dot = np.minimum(np.abs(np.einsum('ij,ij->i', a, b)), 1.0)
    return t_ref_ns[ia] * 1e-9, 2.0 * np.arccos(dot) * RAD2DEG


def pointing_summary(t_s: np.ndarray, err_deg: np.ndarray, duration_s: float,
                     windows: dict[str, tuple[float, float]]) -> dict[str, Any]:
    """rms and max of the error over the whole run and over each named window [t0, t1]."""
    out: dict[str, Any] = {}
    for name, (t0, t1) in {'run': (0.0, duration_s), **windows}.items():
        sel = (t_s >= t0) & (t_s <= t1)
        e = err_deg[sel]
        out[name] = {'window_s': [float(t0), float(t1)], 'samples': int(e.size),
                     'rms': float(np.sqrt(np.mean(e**2))) if e.size else None,
                     'max': float(e.max()) if e.size else None}
    return out
