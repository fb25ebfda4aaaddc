"""Quaternion helpers on plain (x, y, z, w) sequences for the per-sample paths.

A scipy ``Rotation`` costs ~10 us per operation there, and importing
``scipy.spatial.transform`` adds about 30 MB to a node process (it loads scipy.sparse and
scipy.linalg), so the node processes use these instead; they are checked against
``Rotation`` in the tests. Hamilton convention, scalar last, as ROS and scipy use.
"""

from __future__ import annotations

import math

import numpy as np

QUAT_NORM_TOL = 1e-3  # |q| must be within this of 1 (else the sample is skipped)


def check_quaternion(q) -> tuple[list[float] | None, str]:
    """(unit quaternion or None, skip reason).

    All zeros (no solution) -> 'st_invalid'; |q| off 1 by more than QUAT_NORM_TOL ->
    'st_bad_norm'; wrong length or non-finite -> 'st_bad_value'; otherwise q / |q|.
    """
    v = q.tolist() if isinstance(q, np.ndarray) else [float(c) for c in q]
    if len(v) != 4:
        return None, "st_bad_value"
    n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3]
    if not math.isfinite(n2):
        return None, "st_bad_value"
    if n2 == 0.0:
        return None, "st_invalid"
    n = math.sqrt(n2)
    if abs(n - 1.0) > QUAT_NORM_TOL:
        return None, "st_bad_norm"
    return [v[0] / n, v[1] / n, v[2] / n, v[3] / n], ""


def qmul(a, b) -> list[float]:
    """Hamilton product a (x) b of (x, y, z, w) quaternions (Rotation(a) * Rotation(b))."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz]


def qexp(rx: float, ry: float, rz: float) -> list[float]:
    """Unit quaternion of the rotation vector (rx, ry, rz), rad."""
    h2 = 0.25 * (rx * rx + ry * ry + rz * rz)
    if h2 == 0.0:
        return [0.0, 0.0, 0.0, 1.0]
    h = math.sqrt(h2)
    s = 0.5 * math.sin(h) / h
    return [s * rx, s * ry, s * rz, math.cos(h)]


def qlog(q) -> tuple[float, float, float]:
    """Rotation vector (rad, angle in [0, pi]) of the unit quaternion q."""
    x, y, z, w = q
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    f = 2.0 * math.atan2(s, w) / s if s > 1e-300 else 2.0 / w
    return f * x, f * y, f * z


def qconj(q) -> list[float]:
    """Inverse of a unit quaternion."""
    return [-q[0], -q[1], -q[2], q[3]]


def qmatrix(q) -> tuple[float, ...]:
    """Rotation matrix (row-major 9-tuple) of the unit quaternion q: v_out = R v_in."""
    x, y, z, w = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, xw, yw, zw = x * y, x * z, y * z, x * w, y * w, z * w
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - zw), 2.0 * (xz + yw),
            2.0 * (xy + zw), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - xw),
            2.0 * (xz - yw), 2.0 * (yz + xw), 1.0 - 2.0 * (xx + yy))


def qnormalize(q) -> list[float]:
    """q / |q| as floats (what Rotation.from_quat stores)."""
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return [x / n, y / n, z / n, w / n]


def qrotate(q, v) -> np.ndarray:
    """R(q) v (3,): the vector v of the rotated frame in the reference frame
    (Rotation.from_quat(q).apply(v))."""
    return np.array(qmatrix(qnormalize(q))).reshape(3, 3) @ np.asarray(v, dtype=float)


def qexp_many(rotvecs: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) of the rotation vectors (N, 3), rad (Rotation.from_rotvec)."""
    r = np.asarray(rotvecs, dtype=float).reshape(-1, 3)
    h = 0.5 * np.sqrt(np.einsum('ij,ij->i', r, r))
    # sin(h) / (2 h), its series below 1e-4 rad (error < 1e-17)
    s = np.where(h > 1e-4, 0.5 * np.sin(h) / np.where(h > 1e-4, h, 1.0), 0.5 - h * h / 12.0)
    return np.column_stack([r * s[:, None], np.cos(h)])


def qmul_many(a, b: np.ndarray) -> np.ndarray:
    """Hamilton products a (x) b, (N, 4): a (4,) or (N, 4), b (N, 4)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)
