"""The quaternion helpers the node processes use instead of scipy's Rotation, checked
against Rotation; and that no node module loads scipy (about 30 MB per process)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aist_selfdiag.common.quaternion import (
    qexp_many,
    qmul_many,
    qnormalize,
    qrotate,
)
from aist_selfdiag.common.slew import SlewProfile, rotation_to

RNG = np.random.default_rng(20261222)


def _random_quats(n: int) -> np.ndarray:
    return RNG.normal(size=(n, 4)) * RNG.uniform(0.5, 2.0, size=(n, 1))


def test_normalize_and_rotate_match_rotation():
    for q in _random_quats(50):
        np.testing.assert_allclose(qnormalize(q), Rotation.from_quat(q).as_quat(), atol=1e-15)
        v = RNG.normal(size=3)
        np.testing.assert_allclose(qrotate(q, v), Rotation.from_quat(q).apply(v),
                                   rtol=0, atol=1e-14 * np.linalg.norm(v))


@pytest.mark.parametrize("scale", [1e-12, 1e-6, 1e-4, 1e-3, 1.0, 3.0])
def test_exp_many_matches_from_rotvec(scale):
    r = RNG.normal(size=(40, 3)) * scale
    r[0] = 0.0
    want = Rotation.from_rotvec(r).as_quat()
    np.testing.assert_allclose(qexp_many(r), want, rtol=0, atol=1e-15)  # a few ulp of 1


def test_mul_many_matches_composition():
    a, b = _random_quats(30), _random_quats(30)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    want = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
    got = qmul_many(a, b)
    # the same rotation: equal up to the sign of the quaternion
    sign = np.sign(np.einsum('ij,ij->i', got, want))
    np.testing.assert_allclose(got * sign[:, None], want, atol=1e-15)
    one = qmul_many(a[0], b)
    np.testing.assert_allclose(one, qmul_many(np.repeat(a[:1], 30, axis=0), b), atol=0)


def test_rotation_to_and_slew_end_match_rotation():
    for q0, q1 in zip(_random_quats(20), _random_quats(20)):
        axis, angle = rotation_to(q0, q1)
        rv = (Rotation.from_quat(q0).inv() * Rotation.from_quat(q1)).as_rotvec()
        np.testing.assert_allclose(axis * angle, rv, atol=1e-13)
        prof = SlewProfile(q0, axis, angle, 0.01, 1e-3, 0.0)
        end = Rotation.from_quat(q0) * Rotation.from_rotvec(axis * angle)
        assert (Rotation.from_quat(prof.q_end) * end.inv()).magnitude() < 1e-13
        assert (Rotation.from_quat(prof.q_end) * Rotation.from_quat(q1).inv()).magnitude() < 1e-12


NODE_MODULES = ["dynamics", "fog", "star_tracker", "attitude_controller", "calibrator",
                "noise_estimator", "recorder", "player"]


def test_no_node_process_loads_scipy():
    """The node processes, the one-process graph and the orchestrator import no scipy."""
    mods = [f"aist_selfdiag.nodes.{m}" for m in NODE_MODULES]
    mods += ["aist_selfdiag.runtime.composed", "aist_selfdiag.runtime.orchestrator"]
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n"
            "    importlib.import_module(m)\n"
            "print(sorted(k for k in sys.modules if k == 'scipy' or k.startswith('scipy.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout
