"""Nominal geometry shared by the plant and the on-board software: FOG mountings and
sensitive axes, the star tracker's boresight frame.

Body-frame vectors; angles in rad. A FOG's sensitive axis is e_i = C_i [cos b cos a,
cos b sin a, sin b]^T (a = alpha_i, b = beta_i), C_i the nominal mounting (instrument
x-axis -> nominal axis e0_i).
"""

from __future__ import annotations

import functools

import numpy as np


def mounting_matrices(nominal_axes: np.ndarray) -> np.ndarray:
    """Nominal mountings C_i (3, 3, 3): columns = instrument x, y, z axes in the body frame.

    Rule: x = e0_i; y = e0_{i+1 mod 3} with its x-component removed, normalised (if that is
    degenerate, e0_{i+2}, then the body axis least aligned with x); z = x cross y. For the
    identity nominal this is the cyclic choice FOG1 (X, Y, Z), FOG2 (Y, Z, X), FOG3 (Z, X, Y).
    Read-only: the result is kept per nominal triad (every estimate asks for it).
    """
    e0 = np.ascontiguousarray(nominal_axes, dtype=float)
    return _mounting_of(e0.tobytes(), e0.shape)


@functools.lru_cache(maxsize=64)
def _mounting_of(e0_bytes: bytes, shape: tuple[int, ...]) -> np.ndarray:
    e0 = np.frombuffer(e0_bytes).reshape(shape)
    out = np.empty((3, 3, 3))
    for i in range(3):
        x = e0[i] / np.linalg.norm(e0[i])
        candidates = [e0[(i + 1) % 3], e0[(i + 2) % 3], np.eye(3)[np.argmin(np.abs(x))]]
        for c in candidates:
            y = c - (c @ x) * x
            ny = np.linalg.norm(y)
            if ny > 1e-6 * np.linalg.norm(c):
                break
        y = y / ny
        out[i] = np.column_stack([x, y, np.cross(x, y)])
    out.flags.writeable = False
    return out


def _instrument_axes(misalignment_rad: np.ndarray) -> tuple[np.ndarray, ...]:
    """Unit axis and its alpha/beta derivatives in each instrument frame, rows per channel."""
    m = np.asarray(misalignment_rad, dtype=float).reshape(3, 2)
    ca, sa = np.cos(m[:, 0]), np.sin(m[:, 0])
    cb, sb = np.cos(m[:, 1]), np.sin(m[:, 1])
    zero = np.zeros(3)
    u = np.column_stack([cb * ca, cb * sa, sb])
    du_da = np.column_stack([-cb * sa, cb * ca, zero])
    du_db = np.column_stack([-sb * ca, -sb * sa, cb])
    return u, du_da, du_db


def sensitive_axes(nominal_axes: np.ndarray, misalignment_rad: np.ndarray) -> np.ndarray:
    """Actual sensitive axes e_i (rows, body frame, unit) for misalignments (3x2, rad)."""
    c = mounting_matrices(nominal_axes)
    u, _, _ = _instrument_axes(misalignment_rad)
    return np.einsum("ijk,ik->ij", c, u)


def axis_partials(
    nominal_axes: np.ndarray, misalignment_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic derivatives (de/dalpha, de/dbeta), each (3, 3) with rows per channel, 1/rad."""
    c = mounting_matrices(nominal_axes)
    _, du_da, du_db = _instrument_axes(misalignment_rad)
    return np.einsum("ijk,ik->ij", c, du_da), np.einsum("ijk,ik->ij", c, du_db)


def boresight_frame(boresight_body: np.ndarray) -> np.ndarray:
    """Rows u1, u2, b: an orthonormal right-handed frame with b the unit boresight.

    u1 = b x (body axis least aligned with b), normalised; u2 = b x u1. Read-only: the
    result is kept per boresight (the noise levels' updates ask for it again and again).
    """
    b = np.ascontiguousarray(boresight_body, dtype=float)
    return _boresight_frame_of(b.tobytes())


@functools.lru_cache(maxsize=64)
def _boresight_frame_of(b_bytes: bytes) -> np.ndarray:
    b = np.frombuffer(b_bytes)
    b = b / np.linalg.norm(b)
    u1 = np.cross(b, np.eye(3)[np.argmin(np.abs(b))])
    u1 = u1 / np.linalg.norm(u1)
    out = np.vstack([u1, np.cross(b, u1), b])
    out.flags.writeable = False
    return out
