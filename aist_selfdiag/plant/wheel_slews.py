"""Inputs for the on-board rate filter without the node graph: a spacecraft slewing on its
wheels about changing axes.

The truth follows Euler's equations, J w' = -w x (J w + h) - tau_a + M + d, h' = tau_a, by
RK4 over each sample interval, with an inertia 3 % off the nominal one, wheels applying
(1 + scale error) x the command plus Coulomb friction (smoothed over +-5e-3 N m s), a
constant-plus-slow disturbance d and a slowly varying external torque M. Slews of about
0.6 deg/s: 30 s accelerating on a random axis, 30 s coasting, 30 s braking, 30 s at rest;
the command changes every control period (10 samples: the slew profile plus control
jitter), when a wheel-momentum report is taken (noise 2e-4 N m s, quantum 1e-3 N m s) and
extrapolated with the command to each sample's start, as the noise estimator node gives
it. Rates rad/s, torques N m, momenta N m s, time s; quaternions (x, y, z, w), body in ECI.
"""

from __future__ import annotations

import math

import numpy as np

from aist_selfdiag.common.quaternion import qexp, qmul

CONTROL_SAMPLES = 10  # samples per control period (command and momentum report)
SLEW_SAMPLES = 1200  # one slew: accelerate, coast, brake, rest, 300 samples each


def wheel_slew_inputs(n: int, seed: int, inertia: np.ndarray, dt: float = 0.1,
                      sigma: float = 2.76e-6) -> dict[str, np.ndarray]:
    """n samples at dt s: per sample the gyro mean rate z (white noise sigma rad/s), the
    wheel command tau, the momentum input h, the modelled external torque ext (N m), each
    (n, 3), and the attitude q (n, 4) at the sample's end. inertia (3, 3) kg m^2 is the
    nominal tensor (the truth's is 3 % larger)."""
    rng = np.random.default_rng(seed)
    j_true = np.asarray(inertia, dtype=float) * 1.03
    ji_true = np.linalg.inv(j_true)
    scale = 1.0 + np.array([0.02, -0.015, 0.01])
    w = np.radians([0.01, -0.02, 0.015])
    h = np.array([0.01, -0.02, 0.004])
    q = [0.1, -0.2, 0.3, 0.9]
    norm = math.sqrt(sum(v * v for v in q))
    q = [v / norm for v in q]
    out = {k: np.zeros((n, 3)) for k in ("z", "tau", "h", "ext")}
    out["q"] = np.zeros((n, 4))
    report = h.copy()
    tau_slew = np.zeros(3)
    tau = np.zeros(3)
    quarter = SLEW_SAMPLES // 4
    for k in range(n):
        phase = k % SLEW_SAMPLES
        if phase == 0:
            axis = rng.standard_normal(3)
            tau_slew = 0.15 * axis / np.linalg.norm(axis)  # ~0.02 deg/s^2
        if k % CONTROL_SAMPLES == 0:
            slew = (tau_slew if phase < quarter
                    else -tau_slew if 2 * quarter <= phase < 3 * quarter else 0.0)
            tau = slew + 2e-4 * rng.standard_normal(3)
            report = 1e-3 * np.round((h + 2e-4 * rng.standard_normal(3)) / 1e-3)
        out["tau"][k] = tau
        out["h"][k] = report + tau * ((k % CONTROL_SAMPLES) * dt)
        t = k * dt
        ext = 2e-6 * np.array([math.sin(1e-3 * t), math.cos(1.3e-3 * t), 0.5])
        out["ext"][k] = ext
        dist = 1e-5 * np.array([0.4, -0.3, 0.5 * math.sin(2e-3 * t)])

        def deriv(w_: np.ndarray, h_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            tau_a = scale * tau + 5e-4 * np.tanh(h_ / 5e-3)
            acc = ji_true @ (-np.cross(w_, j_true @ w_ + h_) - tau_a + ext + dist)
            return acc, tau_a

        a1, t1 = deriv(w, h)
        a2, t2 = deriv(w + 0.5 * dt * a1, h + 0.5 * dt * t1)
        a3, t3 = deriv(w + 0.5 * dt * a2, h + 0.5 * dt * t2)
        a4, t4 = deriv(w + dt * a3, h + dt * t3)
        mean = w + dt / 6.0 * (a1 + a2 + a3)  # RK4's integral of w over the step, / dt
        q = qmul(q, qexp(*(dt * mean).tolist()))
        out["q"][k] = q
        w = w + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        h = h + dt / 6.0 * (t1 + 2 * t2 + 2 * t3 + t4)
        out["z"][k] = mean + sigma * rng.standard_normal(3)
    return out
