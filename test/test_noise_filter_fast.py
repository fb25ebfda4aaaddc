"""The rate filter's fast form against the per-sample form it replaced, without ROS.

ReferenceRateKalmanFilter below is RateKalmanFilter as of commit 2860211, verbatim (with
the RecursiveMoments and helpers it used then): 21^3 products for F P F^T, the Joseph
form with dense (21, 21) matrices, numpy calls per 3-vector. The fast form
(onboard/noise.py) computes the same model and equations: F P F^T on the six rows and
columns F changes, the Joseph form expanded with P H^T, the output's mean rate and sigma
through H K = (S - R) S^-1, the 3-vector arithmetic in Python floats, S^-1 by its
adjugate. Both are driven with the same synthetic inputs over thousands of samples: slews
about changing axes with the wheel command changing every control period, momentum
reports every 10 samples (which trigger update_momentum), restarts (restart_rate with and
without torque, restart_noise, reset), a rate remapped as the noise estimator does after
a calibration refresh, R adapting by formula (11), set_measurement_variance, the external
torque given (and sometimes None), inputs as lists and arrays.

Tolerance, 1e-9 relative, from a floating-point argument: each step of both forms is the
same algebra summed in another order or grouping (matrix products of at most 21 terms,
the Joseph form (I - K H) P (I - K H)^T + K R K^T = P - K H P - P H^T K^T + K S K^T with P
symmetric, H P+ H^T = R - R S^-1 R for the gain K = P H^T S^-1), so one step differs by
O(21 eps) ~ 5e-15 relative to the magnitude of the terms, times the cancellation in
P+ = P- - (what the sample teaches): P+ is 1/10 to 1/100 of P- for the rate after a
restart, H P+ H^T 1/25 to 1/50 of R, so ~ 5e-13 at worst in one step. The filter does not
amplify such differences: the error of the state is propagated by (I - K H) F, contracting
for what the filter observes, and a covariance difference by the Riccati recursion, which
forgets it the same way; on what it does not observe (the constant states before the
slews excite them) rounding only accumulates, as a random walk, sqrt(10^4) x 5e-15. That
puts the expected differences at the order of 1e-12 (measured: 4e-12 for x, 3e-12 for P,
2e-13 for the rate and its sigma); 1e-9 leaves two to three orders of margin and still
catches any slip in the equations (one wrong term is a difference of order 1).
"Relative" is per quantity against its own scale: the rate against |rate| + its sigma, a
state x_i against |x_i| + sqrt(P_ii), a covariance P_ij against sqrt(P_ii P_jj) (which
bounds |P_ij|), a sigma against itself.
"""

from __future__ import annotations

import functools
import math
from collections import deque

import numpy as np
import pytest

from aist_selfdiag.common.orbit import (
    CircularOrbit,
    body_from_eci,
    gravity_gradient_torque,
    skew,
)
from aist_selfdiag.onboard.noise import RateKalmanFilter, gravity_gradient_model
from aist_selfdiag.onboard.noise import RecursiveMoments as FastMoments
from aist_selfdiag.plant.wheel_slews import wheel_slew_inputs

RTOL = 1e-9  # the module doc's floating-point argument
DT = 0.1  # s, 10 Hz
SIGMA = 2.76e-6  # rad/s, datasheet gyro noise per sample
J_DESIGN = np.array([[420.0, 2.0, -3.0], [2.0, 470.0, 1.5], [-3.0, 1.5, 330.0]])  # kg m^2


# --- the reference: onboard/noise.py at 2860211 --------------------------------------------


class RecursiveMoments:
    """Per-axis running mean and variance of 3-axis samples: the paper's formula (11) and,
    beside it, the exact running moments (Welford's algorithm).

    Formula (11) as written in the paper, n = 3, 4, ...:
        M_1 = D_1 = 0,  M_2 = (w_1 + w_2) / 2,  D_2 = (w_2 - M_2)^2,
        M_n = ((n-1)/n) M_(n-1) + w_n / n,
        D_n = (w_n - M_n)^2,  Dbar_n = ((n-1)/n) Dbar_(n-1) + D_n / n.
    The paper gives Dbar's recursion only from n = 3; Dbar_2 is taken as D_2, which is the
    exact variance of two samples, just as M_2 is their exact mean. So:
      - M_1 = 0 (not w_1: the paper's start value); from n = 2 on M_n is the exact mean.
      - n Dbar_n = D_2 + sum_(k=2..n) D_k: squared deviations from the running mean M_k,
        not from the final mean. With Welford's sum S_n = n var_n (ddof = 0),
            Dbar_n = var_n - (1/n) sum_(k=3..n) D_k / (k - 1),
        so Dbar_n <= var_n; for white noise of variance s^2,
        E[Dbar_n] = s^2 (n + 1/2 - H_n) / n (H_n the harmonic number), a relative deficit
        (H_n - 3/2) / (n - 1) against E[var_n] (2e-4 at n = 50,000).
    The exact moments: welford_mean = np.mean, welford_variance = np.var(ddof=0),
    welford_sample_variance = np.var(ddof=1).
    """

    def __init__(self) -> None:
        self.n = 0
        self._m = np.zeros(3)  # paper's M_n, rad/s
        self._dbar = np.zeros(3)  # paper's Dbar_n, rad^2/s^2
        self._first = np.zeros(3)  # w_1, needed for M_2
        self._wm = np.zeros(3)  # exact running mean, rad/s
        self._ws = np.zeros(3)  # sum of squared deviations from the running mean, rad^2/s^2

    def update(self, sample: np.ndarray) -> None:
        """Add one sample (3,), rad/s: formula (11) literally, and Welford's update."""
        x = np.asarray(sample, dtype=float).reshape(3)
        self.n += 1
        n = self.n
        if n == 1:
            self._first = x.copy()
            self._m = np.zeros(3)
            self._dbar = np.zeros(3)
        elif n == 2:
            self._m = 0.5 * (self._first + x)
            self._dbar = (x - self._m) ** 2
        else:
            a = (n - 1) / n
            self._m = a * self._m + x / n
            self._dbar = a * self._dbar + (x - self._m) ** 2 / n
        delta = x - self._wm
        self._wm = self._wm + delta / n
        self._ws = self._ws + delta * (x - self._wm)

    def update_many(self, samples: np.ndarray) -> None:
        """Add N samples (N, 3), rad/s, at once; equal to N update() calls up to rounding."""
        x = np.asarray(samples, dtype=float).reshape(-1, 3)
        count = x.shape[0]
        if count == 0:
            return
        n0 = self.n
        n = n0 + count
        k = np.arange(n0 + 1, n + 1, dtype=float)[:, None]  # global sample index
        # Running exact mean M_k = c + sum(w - c) / k with c the mean so far (or w_1),
        # shifted by c against cancellation.
        if n0 >= 2:
            c = self._m
        elif n0 == 1:
            c = self._first
        else:
            c = x[0].copy()
        m_k = c + np.cumsum(x - c, axis=0) / k
        d_k = (x - m_k) ** 2
        if n0 >= 2:
            total = n0 * self._dbar + d_k.sum(axis=0)
        else:
            d_k[k[:, 0] < 2.0] = 0.0  # D_1 = 0
            total = d_k.sum(axis=0)
            if n >= 2:
                total = total + d_k[1 - n0]  # n Dbar_n = D_2 + sum_(k>=2) D_k
        if n0 == 0:
            self._first = x[0].copy()
        self._m = m_k[-1].copy() if n >= 2 else np.zeros(3)
        self._dbar = total / n if n >= 2 else np.zeros(3)
        # Welford's moments, merged with the batch's (Chan et al.).
        shift = x[0]
        mb = shift + (x - shift).mean(axis=0)
        s_b = ((x - mb) ** 2).sum(axis=0)
        delta = mb - self._wm
        self._wm = self._wm + delta * (count / n)
        self._ws = self._ws + s_b + delta**2 * (n0 * count / n)
        self.n = n

    @property
    def mean(self) -> np.ndarray:
        """Paper's M_n (3,), rad/s (0 for n <= 1)."""
        return self._m.copy()

    @property
    def variance(self) -> np.ndarray:
        """Paper's Dbar_n (3,), rad^2/s^2 (0 for n <= 1)."""
        return self._dbar.copy()

    @property
    def sigma(self) -> np.ndarray:
        """Paper's noise estimate sqrt(Dbar_n) (3,), rad/s."""
        return np.sqrt(self._dbar)

    @property
    def welford_mean(self) -> np.ndarray:
        """Exact running mean (3,), rad/s (= np.mean; 0 for n = 0)."""
        return self._wm.copy()

    @property
    def welford_variance(self) -> np.ndarray:
        """Exact running variance, ddof = 0 (= np.var), (3,), rad^2/s^2 (0 for n = 0)."""
        return self._ws / self.n if self.n > 0 else np.zeros(3)

    @property
    def welford_sample_variance(self) -> np.ndarray:
        """Exact running variance, ddof = 1 (3,), rad^2/s^2 (nan for n < 2)."""
        return self._ws / (self.n - 1) if self.n > 1 else np.full(3, np.nan)

    @property
    def welford_sigma(self) -> np.ndarray:
        """sqrt(welford_variance) (3,), rad/s."""
        return np.sqrt(self.welford_variance)



def _sym_columns(v: np.ndarray) -> np.ndarray:
    """(3, 6) matrix whose column m is E_m v, E_m the symmetric basis xx, yy, zz, xy, xz, yz
    (E_xy = e_x e_y^T + e_y e_x^T): dJ v = _sym_columns(v) @ (dJ_xx, ..., dJ_yz)."""
    x, y, z = v.tolist()
    return np.array(
        [[x, 0.0, 0.0, y, z, 0.0], [0.0, y, 0.0, x, 0.0, z], [0.0, 0.0, z, 0.0, x, y]]
    )


def harmonic_number(n: int) -> float:
    """H_n = sum_(k=1..n) 1/k (the sum up to n = 1000, its asymptotic series beyond)."""
    if n <= 1000:
        return math.fsum(1.0 / k for k in range(1, n + 1))
    return math.log(n) + 0.5772156649015329 + 1.0 / (2 * n) - 1.0 / (12 * n * n)


def paper_variance_factor(n: int) -> float:
    """E[Dbar_n] / s^2 = (n + 1/2 - H_n) / n for white noise of variance s^2 (n >= 2): the
    factor by which formula (11)'s Dbar_n falls short (RecursiveMoments)."""
    return (n + 0.5 - harmonic_number(n)) / n


# Layout of RateKalmanFilter.x: rate, unmodelled torque, inertia error, wheel-torque scale
# error, other wheel-torque error (friction), wheel-momentum error.
W, D, DJ, DS, FW, MU = (slice(0, 3), slice(3, 6), slice(6, 12), slice(12, 15),
                        slice(15, 18), slice(18, 21))
N_STATE = 21
_STEPPING = np.r_[3:6, 15:18]  # d and f: the states with process noise
NEW_REPORT_NMS = 1e-9  # a momentum input this far from its extrapolation is a new report


class ReferenceRateKalmanFilter:
    """RateKalmanFilter as of commit 2860211, verbatim but for its class docstring
    (the model and equations are those of the class doc of onboard/noise.py)."""

    def __init__(
        self,
        inertia: np.ndarray,
        meas_var: np.ndarray,
        inertia_rel_sigma: float = 0.02,
        inertia_product_sigma: float = 3.0,
        wheel_scale_sigma: float = 0.02,
        friction_sigma: float = 1.0e-3,
        friction_band_nms: float = 5.0e-3,
        viscous_sigma: float = 1.0e-3,
        momentum_sigma: float = 3.5e-4,
        disturbance_sigma: float = 1.0e-4,
        disturbance_time_s: float = 600.0,
        disturbance_angle_rad: float = 1.0,
        adapt_noise: bool = True,
        noise_min_samples: int = 100,
        noise_every: int = 10,
    ) -> None:
        """inertia (3, 3) kg m^2: the nominal (design) tensor, body frame. meas_var (3,)
        rad^2/s^2: the datasheet variance of one gyro sample (ARW^2 x sample rate). Then
        the stated uncertainties (class doc): relative 1-sigma of each moment of inertia,
        1-sigma of each product of inertia (kg m^2), relative 1-sigma of each wheel's
        torque scale, 1-sigma of the Coulomb friction (N m) and of the viscous friction's
        change per momentum change (N m per N m s), 1-sigma of one momentum report
        (N m s), 1-sigma of the unmodelled torque (N m) with its correlation time (s) and
        angle (rad). adapt_noise: R follows formula (11) once noise_min_samples residuals
        are in, every noise_every samples."""
        self.inertia = np.asarray(inertia, dtype=float).reshape(3, 3)
        self.inertia_inv = np.linalg.inv(self.inertia)
        sig = np.zeros(N_STATE)
        sig[D] = disturbance_sigma
        sig[DJ] = np.concatenate((abs(inertia_rel_sigma) * np.abs(np.diagonal(self.inertia)),
                                  np.full(3, abs(inertia_product_sigma))))
        sig[DS] = abs(wheel_scale_sigma)
        sig[FW] = abs(friction_sigma)
        sig[MU] = abs(momentum_sigma)
        self.prior_sigma = sig  # (21,) 1-sigma of x at (re)start; the rate's comes from R
        self.friction_sigma = abs(float(friction_sigma))
        self.friction_band_nms = float(friction_band_nms)
        if self.friction_band_nms <= 0.0:
            raise ValueError("friction band must be positive")
        self.viscous_sigma = abs(float(viscous_sigma))
        self.momentum_sigma = abs(float(momentum_sigma))
        if self.momentum_sigma == 0.0:
            raise ValueError("momentum_sigma must be positive (a report is never exact)")
        self.disturbance_sigma = abs(float(disturbance_sigma))
        self.disturbance_time_s = float(disturbance_time_s)
        self.disturbance_angle_rad = float(disturbance_angle_rad)
        if self.disturbance_time_s <= 0.0 or self.disturbance_angle_rad <= 0.0:
            raise ValueError("disturbance correlation time and angle must be positive")
        self.adapt_noise = bool(adapt_noise)
        self.noise_min_samples = max(2, int(noise_min_samples))
        self.noise_every = max(1, int(noise_every))
        self.datasheet_var = self._checked_var(meas_var)
        self.R = np.diag(self.datasheet_var)
        self.reset()

    @staticmethod
    def _checked_var(var: np.ndarray) -> np.ndarray:
        v = np.broadcast_to(np.asarray(var, dtype=float), (3,)).copy()
        if np.any(v <= 0.0) or not np.all(np.isfinite(v)):
            raise ValueError("measurement variance must be positive and finite")
        return v

    def reset(self) -> None:
        """Forget everything but R: x = 0 with P the prior of the stated uncertainties; the
        next sample initialises the rate (1-sigma sqrt(R)) and the momentum integral;
        formula (11) restarts."""
        self.x = np.zeros(N_STATE)
        self.P = np.diag(self.prior_sigma**2)
        self.Q = np.zeros((N_STATE, N_STATE))
        self.F = np.eye(N_STATE)
        self.H = np.zeros((3, N_STATE))
        self.y = np.zeros(3)
        self.S = self.R.copy()
        self.K = np.zeros((N_STATE, 3))
        self.rate = np.zeros(3)
        self.rate_sigma = np.sqrt(np.diagonal(self.R)).copy()
        self.initialised = False
        self.h_int: np.ndarray | None = None  # N m s, the command's integral (class doc)
        self._h_next: np.ndarray | None = None  # the momentum input's extrapolation
        self._inputs: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None
        self.restart_noise()

    def restart_rate(self, torque: bool = False) -> None:
        """Re-initialise the rate from the next sample (e.g. after a new calibration is
        applied to the input), keeping what is known of the torques and the wheels. With
        torque=True, d, dJ, ds and f keep their estimates but take back their prior
        covariance: learned on the old input (e.g. an uncalibrated gyro's scale error
        looks like an inertia error), they may be off by more than their P says, by less
        than the prior. R and formula (11)'s moments are kept (restart_noise)."""
        keep = np.ones(N_STATE, dtype=bool)
        keep[W] = False
        if torque:
            keep[D] = keep[DJ] = keep[DS] = keep[FW] = False
        p = np.diag(self.prior_sigma**2)
        p[np.ix_(keep, keep)] = self.P[np.ix_(keep, keep)]
        self.P = p
        self.initialised = False

    def restart_noise(self) -> None:
        """Restart formula (11) on the residuals (R keeps its value until it next adapts)."""
        self.residual_moments = RecursiveMoments()
        self._hph_sum = np.zeros(3)

    @property
    def omega(self) -> np.ndarray:
        """Estimated body rate at the end of the last sample interval (3,), rad/s."""
        return self.x[W].copy()

    @property
    def disturbance_torque(self) -> np.ndarray:
        """Estimated unmodelled external torque d (3,), N m."""
        return self.x[D].copy()

    @property
    def inertia_error(self) -> np.ndarray:
        """Estimated dJ = J_true - J (3, 3), kg m^2."""
        xx, yy, zz, xy, xz, yz = self.x[DJ].tolist()
        return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])

    @property
    def wheel_scale_error(self) -> np.ndarray:
        """Estimated wheel-torque scale error ds (3,): applied = (1 + ds) x command + f."""
        return self.x[DS].copy()

    @property
    def wheel_friction(self) -> np.ndarray:
        """Estimated wheel-torque error besides the scale, f (3,), N m (on the wheels)."""
        return self.x[FW].copy()

    @property
    def noise_variance(self) -> np.ndarray:
        """Gyro noise variance per sample (3,), rad^2/s^2: formula (11) on the residuals,
        corrected (class doc); the datasheet's until noise_min_samples residuals are in."""
        n = self.residual_moments.n
        if n < self.noise_min_samples:
            return self.datasheet_var.copy()
        return self.residual_moments.variance / paper_variance_factor(n) + self._hph_sum / n

    def set_measurement_variance(self, var: np.ndarray) -> None:
        """Set R = diag(var), var (3,) rad^2/s^2 (with adapt_noise it adapts again)."""
        self.R = np.diag(self._checked_var(var))

    def _acceleration(self, w: np.ndarray, h: np.ndarray, drive: np.ndarray) -> np.ndarray:
        """w' = J^-1 (drive - w x (J w + h)), rad/s^2; drive = the body's torque but the
        gyroscopic one, N m."""
        wx, wy, wz = w.tolist()
        lx, ly, lz = (self.inertia @ w + h).tolist()
        gyro = np.array((wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx))
        return self.inertia_inv @ (drive - gyro)

    def update_momentum(self, h_report: np.ndarray) -> None:
        """Correct with a wheel-momentum report (3,), N m s, taken now (the start of the
        next interval): z_h = h_int + mu + v_h. h_int then takes the estimate of mu, so mu
        stays small (the same state, re-referenced)."""
        hm = np.zeros((3, N_STATE))
        hm[:, MU] = np.eye(3)  # H_h
        y = np.asarray(h_report, dtype=float) - self.h_int - self.x[MU]  # y_h = z_h - H_h x
        ph = self.P[:, MU]
        s = self.P[MU, MU] + np.eye(3) * self.momentum_sigma**2  # S_h
        k = ph @ np.linalg.inv(s)  # K_h
        self.x = self.x + k @ y
        ikh = np.eye(N_STATE) - k @ hm
        p = ikh @ self.P @ ikh.T + (k * self.momentum_sigma**2) @ k.T  # Joseph form
        self.P = 0.5 * (p + p.T)
        self.h_int = self.h_int + self.x[MU]
        self.x[MU] = 0.0

    def predict(
        self,
        dt: float,
        wheel_torque: np.ndarray,
        wheel_momentum: np.ndarray,
        external_torque: np.ndarray | None = None,
    ) -> None:
        """Propagate x and P over the next sample interval (t - dt, t], after using the
        momentum input if it is a new report.

        dt s; wheel_torque: commanded torque on the wheels over the interval (3,), N m;
        wheel_momentum: the last wheel-momentum report, extrapolated with the command to
        the interval start t - dt (3,), N m s; external_torque: modelled external torque
        over the interval (3,), N m, or None (zero). Body frame. Before the first sample
        the inputs are only kept.
        """
        tau = np.asarray(wheel_torque, dtype=float).reshape(3)
        h_in = np.asarray(wheel_momentum, dtype=float).reshape(3)
        m = np.zeros(3) if external_torque is None else np.asarray(external_torque, float)
        dt = float(dt)
        self._inputs = (tau, h_in, m, dt)
        if self.h_int is None:
            self.h_int = h_in.copy()
        elif self._h_next is not None and np.any(np.abs(h_in - self._h_next) > NEW_REPORT_NMS):
            self.update_momentum(h_in)
        self._h_next = h_in + dt * tau
        if not self.initialised:
            self.h_int = self.h_int + dt * tau
            return
        ji, x = self.inertia_inv, self.x
        # Process noise of d and f, added before the interval they drive.
        w0 = x[W]
        h0 = self.h_int + x[MU]  # estimated true momentum at the interval start
        tau_a = tau * (1.0 + x[DS]) + x[FW]  # applied wheel torque
        spread = dt / self.disturbance_time_s + float(np.linalg.norm(w0)) * dt \
            / self.disturbance_angle_rad
        q_d = 2.0 * self.disturbance_sigma**2 * spread  # Q_d = 2 s_d^2 (dt/T_d + |w| dt/phi_d)
        dh = dt * tau_a  # the wheels' motion over the interval
        band = self.friction_band_nms
        reversal = np.abs(np.clip((h0 + dh) / band, -1.0, 1.0) - np.clip(h0 / band, -1.0, 1.0))
        q_f = 2.0 * self.friction_sigma**2 * reversal + (self.viscous_sigma * dh) ** 2  # Q_f
        q_diag = np.concatenate((np.full(3, q_d), q_f))
        idx = _STEPPING
        self.P[idx, idx] += q_diag
        # Mean: w by Heun, with h = h0 + tau_a s.
        k0 = self._acceleration(w0, h0 + 0.5 * dt * tau_a, x[D] - tau_a + m)
        w_m = w0 + 0.5 * dt * k0
        g_j = -(_sym_columns(k0) + skew(w_m) @ _sym_columns(w_m))  # G_J
        drive = x[D] + g_j @ x[DJ] - tau_a + m
        k1 = self._acceleration(w0, h0, drive)
        k2 = self._acceleration(w0 + dt * k1, h0 + dt * tau_a, drive)
        w1 = w0 + 0.5 * dt * (k1 + k2)  # rate at t
        self._z_pred = w0 + dt * (k1 / 3.0 + k2 / 6.0)  # mean rate over the interval
        w_mid = 0.5 * (w0 + w1)
        a_mat = ji @ (skew(self.inertia @ w_mid + h0 + 0.5 * dt * tau_a)
                      - skew(w_mid) @ self.inertia)  # A at mid-interval
        b = np.hstack((ji, ji @ g_j, -ji * tau, -ji, -ji @ skew(w_mid)))  # B (3, 18)
        f = self.F
        f[W, W] = np.eye(3) + a_mat * dt
        f[W, 3:] = b * dt
        f[MU, DS] = np.diag(tau) * dt
        f[MU, FW] = np.eye(3) * dt
        hm = self.H
        hm[:, W] = np.eye(3) - 0.5 * dt * a_mat  # H = [I - A dt / 2, -B dt / 2]
        hm[:, 3:] = -0.5 * dt * b
        fg = f[:, idx]
        self.Q = (fg * q_diag) @ fg.T  # Q = F G Q_df G^T F^T (already in P above)
        x[W] = w1  # x- = f(x)
        x[MU] = x[MU] + dt * (tau * x[DS] + x[FW])
        self.h_int = self.h_int + dt * tau
        self.P = f @ self.P @ f.T  # P- = F (P + G Q_df G^T) F^T = F P F^T + Q

    def update(self, z: np.ndarray) -> None:
        """Correct with the gyro mean rate z (3,) rad/s over the interval just predicted;
        the first sample after a (re)start initialises the rate instead."""
        z = np.asarray(z, dtype=float).reshape(3)
        if not self.initialised:
            self._initialise(z)
            return
        hm, r = self.H, self.R
        self.y = z - self._z_pred  # y = z - h(x-)
        ph = self.P @ hm.T
        self.S = hm @ ph + r  # S = H P- H^T + R
        self.K = ph @ np.linalg.inv(self.S)  # K = P- H^T S^-1
        self.x = self.x + self.K @ self.y  # x+ = x- + K y
        ikh = np.eye(N_STATE) - self.K @ hm
        p = ikh @ self.P @ ikh.T + self.K @ r @ self.K.T  # P+ = (I-KH) P- (I-KH)^T + K R K^T
        self.P = 0.5 * (p + p.T)
        self.rate = self._z_pred + hm @ (self.K @ self.y)  # mean rate, first order in x+ - x-
        hph = np.einsum("ij,jk,ik->i", hm, self.P, hm)  # diag(H P+ H^T)
        self.rate_sigma = np.sqrt(hph)
        self._learn_noise(z - self.rate, hph)

    def _initialise(self, z: np.ndarray) -> None:
        """Rate from the first sample, 1-sigma sqrt(R), uncorrelated with the rest."""
        if self._inputs is None:
            raise ValueError("predict() must give the inputs of the first sample")
        self.x[W] = z
        self.P[W, :] = 0.0
        self.P[:, W] = 0.0
        self.P[W, W] = self.R
        self.rate = z.copy()
        self.rate_sigma = np.sqrt(np.diagonal(self.R)).copy()
        self.initialised = True

    def _learn_noise(self, residual: np.ndarray, hph: np.ndarray) -> None:
        """Formula (11) on the posterior residual; R from it every noise_every samples."""
        self.residual_moments.update(residual)
        self._hph_sum += hph
        n = self.residual_moments.n
        if self.adapt_noise and n >= self.noise_min_samples and n % self.noise_every == 0:
            var = self.noise_variance
            if np.all(var > 0.0) and np.all(np.isfinite(var)):
                self.R = np.diag(var)

    def step(
        self,
        z: np.ndarray,
        dt: float,
        wheel_torque: np.ndarray,
        wheel_momentum: np.ndarray,
        external_torque: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Filter one sample: predict(dt, wheel_torque, wheel_momentum, external_torque),
        then update(z); return (filtered mean rate over (t - dt, t] (3,) rad/s, its 1-sigma
        (3,) rad/s).

        z: calibrated gyro mean rate over (t - dt, t], rad/s, body frame; dt s;
        wheel_torque: commanded torque on the wheels over the interval, N m;
        wheel_momentum: the last momentum report extrapolated with the command to the
        interval start t - dt, N m s; external_torque: modelled external torque over the
        interval, N m (None: zero).
        """
        self.predict(dt, wheel_torque, wheel_momentum, external_torque)
        self.update(z)
        return self.rate.copy(), self.rate_sigma.copy()


def reference_gravity_gradient_model(
    inertia: np.ndarray, q_body_eci: np.ndarray, orbit: CircularOrbit, t: float
) -> np.ndarray:
    """Modelled gravity-gradient torque (3,), N m, body frame, at time t (s) for a measured
    attitude q (x, y, z, w), body in ECI, e.g. the star tracker's: external_torque input."""
    r_body = body_from_eci(np.asarray(q_body_eci, dtype=float), orbit.unit_position_eci(t))
    return gravity_gradient_torque(np.asarray(inertia, dtype=float), r_body, orbit.mean_motion)


# --- the inputs ----------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def inputs(n: int = 6000, seed: int = 11) -> dict:
    """Slews on the wheels (plant.wheel_slews), the gyro noise 1.2 x the datasheet's."""
    return wheel_slew_inputs(n, seed, J_DESIGN, DT, 1.2 * SIGMA)


def events(kf, k: int) -> None:
    """What happens to a filter before sample k besides predict and update: the noise
    estimator's calibration switches and other restarts (the same for both forms)."""
    if k == 1500:  # the first switch: rate and torque priors back, formula (11) anew
        kf.restart_rate(torque=True)
        kf.restart_noise()
    elif k == 2500:  # a later refresh: the rate estimate mapped through the change
        kf.x[:3] = kf.x[:3] * (1.0 + 2e-4) + 1e-8
    elif k == 3300:
        kf.restart_rate()
    elif k == 3900:
        kf.set_measurement_variance(np.full(3, (0.9 * SIGMA) ** 2))
    elif k == 4600:
        kf.reset()


def drive(kf, data: dict, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample k into the filter (inputs sometimes lists, the external torque sometimes
    None, as the node gives it before the first attitude)."""
    ext = None if k % 97 < 5 else data["ext"][k]
    if k % 13 == 0:
        return kf.step(data["z"][k].tolist(), DT, data["tau"][k].tolist(),
                       data["h"][k].tolist(), None if ext is None else ext.tolist())
    return kf.step(data["z"][k], DT, data["tau"][k], data["h"][k], ext)


def scaled_difference(new, ref) -> dict[str, float]:
    """Largest difference of each quantity against its scale (module doc)."""
    p_scale = np.sqrt(np.outer(np.diagonal(ref.P), np.diagonal(ref.P)))
    return dict(
        x=float(np.max(np.abs(new.x - ref.x) / (np.abs(ref.x) + np.sqrt(np.diagonal(ref.P))))),
        P=float(np.max(np.abs(new.P - ref.P) / p_scale)),
        R=float(np.max(np.abs(new.R - ref.R)) / np.max(np.diagonal(ref.R))),
    )


@pytest.fixture(scope="module")
def runs() -> dict:
    """Both forms over the inputs: per sample outputs, the largest scaled differences of
    the state and covariance over all samples, and the filters at the end."""
    data = inputs()
    n = len(data["z"])
    ref = ReferenceRateKalmanFilter(J_DESIGN, np.full(3, SIGMA**2), noise_min_samples=100)
    new = RateKalmanFilter(J_DESIGN, np.full(3, SIGMA**2), noise_min_samples=100)
    out = {k: np.zeros((n, 3)) for k in ("rate", "sigma", "rate_ref", "sigma_ref")}
    worst = dict(x=0.0, P=0.0, R=0.0)
    reports = []
    used = ref.update_momentum

    def counted(h_report):
        reports.append(1)
        used(h_report)

    ref.update_momentum = counted
    for k in range(n):
        events(ref, k)
        events(new, k)
        out["rate_ref"][k], out["sigma_ref"][k] = drive(ref, data, k)
        out["rate"][k], out["sigma"][k] = drive(new, data, k)
        for key, value in scaled_difference(new, ref).items():
            worst[key] = max(worst[key], value)
    reports = len(reports)
    return dict(out=out, worst=worst, ref=ref, new=new, reports=reports,
                adapted=ref.residual_moments.n)


def test_the_inputs_exercise_what_the_fast_form_changes(runs):
    """Momentum reports were used (update_momentum), R adapted, the slews moved."""
    assert runs["reports"] > 300
    assert runs["adapted"] > 1000 and np.all(np.diagonal(runs["ref"].R) > 1.2 * SIGMA**2)
    assert np.max(np.abs(runs["out"]["rate_ref"])) > math.radians(0.5)


def test_rate_and_sigma_equal_the_per_sample_form(runs):
    out = runs["out"]
    scale = np.abs(out["rate_ref"]) + out["sigma_ref"]
    assert np.max(np.abs(out["rate"] - out["rate_ref"]) / scale) <= RTOL
    np.testing.assert_allclose(out["sigma"], out["sigma_ref"], rtol=RTOL, atol=0.0)


def test_state_and_covariance_equal_the_per_sample_form(runs):
    worst = runs["worst"]
    assert worst["x"] <= RTOL, worst
    assert worst["P"] <= RTOL, worst
    assert worst["R"] <= RTOL, worst


def test_attributes_equal_the_per_sample_form(runs):
    """F, H, Q, K, S, y and h_int of the last sample, and P exactly symmetric."""
    ref, new = runs["ref"], runs["new"]
    for name in ("F", "H", "Q", "K", "S", "y", "h_int"):
        a, b = getattr(new, name), getattr(ref, name)
        scale = np.max(np.abs(b))
        assert np.max(np.abs(a - b)) <= RTOL * scale, name
    np.testing.assert_array_equal(new.P, new.P.T)


def test_noise_moments_equal_the_per_sample_form(runs):
    """Formula (11) on the residuals: the same moments (they take the same residuals)."""
    a, b = runs["new"].residual_moments, runs["ref"].residual_moments
    assert a.n == b.n
    np.testing.assert_allclose(a.variance, b.variance, rtol=RTOL)
    np.testing.assert_allclose(runs["new"].noise_variance, runs["ref"].noise_variance,
                               rtol=RTOL)


def test_recursive_moments_are_bitwise_the_numpy_form():
    """RecursiveMoments in Python floats does the numpy form's IEEE operations in the same
    order (x * x for numpy's square), so its moments are equal to the bit, one by one and
    in batches."""
    rng = np.random.default_rng(5)
    a, b = RecursiveMoments(), FastMoments()
    for sample in 1e-3 * rng.standard_normal((300, 3)) + 0.01:
        a.update(sample)
        b.update(sample)
        for name in ("mean", "variance", "welford_mean", "welford_variance"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    batch = 1e-3 * rng.standard_normal((40, 3))
    a.update_many(batch)
    b.update_many(batch)
    a.update(batch[0].tolist())
    b.update(batch[0].tolist())
    for name in ("mean", "variance", "welford_mean", "welford_sample_variance"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    assert b.n == a.n == 341


def test_gravity_gradient_model_equals_the_rotation_form():
    """The modelled torque from a quaternion in Python floats against the old form, over
    attitudes (also unnormalised quaternions) and times; relative to |torque|."""
    rng = np.random.default_rng(3)
    orbit = CircularOrbit(550e3, math.radians(97.6), math.radians(30.0), math.radians(10.0))
    worst = 0.0
    for _ in range(500):
        q = rng.standard_normal(4) * rng.uniform(0.5, 2.0)
        t = rng.uniform(0.0, 6000.0)
        a = gravity_gradient_model(J_DESIGN, q, orbit, t)
        b = reference_gravity_gradient_model(J_DESIGN, q, orbit, t)
        worst = max(worst, float(np.max(np.abs(a - b)) / np.linalg.norm(b)))
    assert worst <= RTOL


def test_noise_estimator_reads_its_inputs_as_decoding_does():
    """The node reads the calibrated rate (Imu) and the wheel command and momentum
    (Vector3Stamped) in place from their CDR bytes; the stamps and values are those of the
    decoded messages, to the bit, for little-endian bytes (read in place) and big-endian
    ones (decoded), with and without an attitude."""
    from aist_selfdiag.nodes.noise_estimator import NoiseEstimatorNode
    from aist_selfdiag.runtime import wire

    node = NoiseEstimatorNode.__new__(NoiseEstimatorNode)  # no ROS: only the readers
    node.samples, node.torque, node.momentum = deque(), {}, {}
    node.process = lambda: None
    rng = np.random.default_rng(8)
    expected = []
    for k in range(12):
        t = 1_000_000_000 * (k + 3) + 123_456 * k
        imu = wire.make('sensor_msgs/msg/Imu')
        imu.header = wire.Header(stamp=wire.stamp(t), frame_id='body')
        imu.angular_velocity = wire.vector3(1e-3 * rng.standard_normal(3))
        imu.orientation = wire.quaternion(rng.standard_normal(4))
        imu.orientation_covariance[0] = -1.0 if k % 3 == 0 else 1e-9
        vec = wire.make('geometry_msgs/msg/Vector3Stamped',
                        header=wire.Header(stamp=wire.stamp(t), frame_id='body'),
                        vector=wire.vector3(rng.standard_normal(3)))
        little = k % 2 == 0
        for msg, handler in ((imu, node.on_rate), (vec, node.on_torque),
                             (vec, node.on_momentum)):
            data = wire.to_bytes(msg) if little else bytes(
                wire.serialize(msg, msg.__msgtype__, little_endian=False))
            handler(data)
        w, q = imu.angular_velocity, imu.orientation
        expected.append((t, (w.x, w.y, w.z),
                         None if k % 3 == 0 else (q.x, q.y, q.z, q.w),
                         (vec.vector.x, vec.vector.y, vec.vector.z)))
    assert len(node.samples) == len(expected)
    for (t, w, att), (t_e, w_e, att_e, v_e) in zip(node.samples, expected, strict=True):
        assert t == t_e and w.tolist() == list(w_e)
        assert (att is None) == (att_e is None)
        assert att is None or att.tolist() == list(att_e)
        assert list(node.torque[t]) == list(v_e) == list(node.momentum[t])
