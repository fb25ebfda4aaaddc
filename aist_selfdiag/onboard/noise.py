"""Gyro noise estimation and removal: the paper's recursive moments (formula 11) and a
Kalman filter on the body rate driven by Euler's equations.

Rates are rad/s in the body frame, torques N m, momenta N m s, time s.
"""

from __future__ import annotations

import math

import numpy as np

from aist_selfdiag.common.orbit import CircularOrbit, body_from_eci, gravity_gradient_torque

RAD_TO_DEG = 180.0 / math.pi

# Tuned defaults of RateKalmanFilter. In steady state (per axis, J the axis inertia,
# r = meas_var dt the noise density of the gyro, rad^2/s) the filter's bandwidth is
# w0 = (torque_psd / (J^2 r))^(1/4) and its rate error 1-sigma sqrt(sqrt(2) r w0): with
# ARW 0.003 deg/sqrt(h) (r = 7.6e-13 rad^2/s) and J ~ 400 kg m^2, 1e-15 gives w0 ~ 0.01 rad/s
# and 5.7e-6 deg/s. That holds only while tau_d really is near-constant: gravity gradient
# must be supplied as external_torque (its variation during 1 deg/s turns, ~4e-6 N m/s,
# is far beyond what this density lets tau_d follow); without it use ~1e-11 (rate error
# then ~2.5e-5 deg/s in turns).
DEFAULT_TORQUE_PSD = 1.0e-15  # N^2 m^2 / s, random-walk spectral density of tau_d
DEFAULT_RATE_PSD = 1.0e-18  # rad^2 / s^3, unmodelled white angular acceleration on omega
DEFAULT_TORQUE0_SIGMA = 1.0e-3  # N m, prior 1-sigma of tau_d at (re)initialisation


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


Vec = tuple[float, float, float]


def _mat_vec(m: tuple[float, ...], v: Vec) -> Vec:
    """m v for a row-major 3x3 m given as 9 floats."""
    x, y, z = v
    return (
        m[0] * x + m[1] * y + m[2] * z,
        m[3] * x + m[4] * y + m[5] * z,
        m[6] * x + m[7] * y + m[8] * z,
    )


def _rate_derivative(
    j: tuple[float, ...], ji: tuple[float, ...], w: Vec, h: Vec, drive: Vec
) -> Vec:
    """w' = J^-1 (drive - w x (J w + h)), rad/s^2; drive = tau_d - tau_w + M_ext, N m."""
    lx, ly, lz = _mat_vec(j, w)
    lx, ly, lz = lx + h[0], ly + h[1], lz + h[2]
    wx, wy, wz = w
    return _mat_vec(
        ji,
        (
            drive[0] - (wy * lz - wz * ly),
            drive[1] - (wz * lx - wx * lz),
            drive[2] - (wx * ly - wy * lx),
        ),
    )


class RateKalmanFilter:
    """Kalman filter removing gyro noise from the calibrated body rate.

    State x = [w (3) rad/s, tau_d (3) N m]: the body rate and an unknown disturbance torque
    modelled as a random walk. Process model, Euler's equations with the known inertia J,
    wheel torque tau_w (applied to the wheels, body frame), wheel momentum h_w (body frame)
    and an optional modelled external torque M_ext (e.g. gravity gradient computed from the
    star-tracker attitude and the orbit; zero if not given):
        J w' = -w x (J w + h_w) - tau_w + M_ext + tau_d,   h_w' = tau_w,   tau_d' = white.
    Each sample is propagated by Heun's method (RK2); the covariance by the transition
    matrix Phi = I + F dt of the model linearised at mid-interval, F = [[A, J^-1], [0, 0]],
    A = J^-1 ([(J w + h_w) x] - [w x] J).

    Measurement: the calibrated gyro sample z is the MEAN rate over (t - dt, t],
        z = (1/dt) int w dt + v,  v ~ N(0, diag(meas_var)),
    predicted to second order in dt, with Jacobian on the state at t H = [I - A dt/2,
    -J^-1 dt/2] (first order; the process noise inside one interval is neglected in the
    correlation of z with the end state). The output is the filtered estimate of that same
    mean rate, H x+ to first order, and its 1-sigma sqrt(diag(H P+ H^T)).

    Noise densities, scalars or (3,) per axis: torque_psd (N^2 m^2 / s) drives tau_d,
    rate_psd (rad^2 / s^3) is white unmodelled angular acceleration on w. The defaults
    assume the gravity gradient is given as external_torque (see DEFAULT_TORQUE_PSD), and
    like the whole filter they rely on J and the wheel torque being known accurately: a
    torque error of 1e-4 N m is seen as a disturbance this density follows only slowly.
    """

    def __init__(
        self,
        inertia: np.ndarray,
        meas_var: np.ndarray,
        torque_psd: float | np.ndarray = DEFAULT_TORQUE_PSD,
        rate_psd: float | np.ndarray = DEFAULT_RATE_PSD,
        torque0_sigma: float = DEFAULT_TORQUE0_SIGMA,
    ) -> None:
        self.inertia = np.asarray(inertia, dtype=float).reshape(3, 3)
        self.inertia_inv = np.linalg.inv(self.inertia)
        self._j = tuple(self.inertia.ravel().tolist())
        self._ji = tuple(self.inertia_inv.ravel().tolist())
        self.torque_psd = np.broadcast_to(np.asarray(torque_psd, dtype=float), (3,)).copy()
        self.rate_psd = np.broadcast_to(np.asarray(rate_psd, dtype=float), (3,)).copy()
        self.torque0_sigma = float(torque0_sigma)
        self._eye3 = np.eye(3)
        self._dt = -1.0
        self.set_measurement_variance(meas_var)
        self.reset()

    def set_measurement_variance(self, var: np.ndarray) -> None:
        """Measurement noise variance per axis (3,), rad^2/s^2, e.g. formula (11)'s Dbar."""
        v = np.broadcast_to(np.asarray(var, dtype=float), (3,)).copy()
        if np.any(v <= 0.0) or not np.all(np.isfinite(v)):
            raise ValueError("measurement variance must be positive and finite")
        self.meas_var = v
        self._r = np.diag(v)

    def reset(self, omega0: np.ndarray | None = None, torque0: np.ndarray | None = None) -> None:
        """Restart from omega0 (3,) rad/s (1-sigma sqrt(meas_var)), or, if None, from the
        next sample; tau_d starts at torque0 (3,) N m (default 0) with 1-sigma
        torque0_sigma."""
        self.x = np.zeros(6)
        self.p = np.zeros((6, 6))
        self.p[3:, 3:] = self._eye3 * self.torque0_sigma**2
        if torque0 is not None:
            self.x[3:] = np.asarray(torque0, dtype=float).reshape(3)
        self.initialised = omega0 is not None
        if omega0 is not None:
            self.x[:3] = np.asarray(omega0, dtype=float).reshape(3)
            self.p[:3, :3] = self._r

    def restart_rate(self) -> None:
        """Re-initialise the rate from the next sample (e.g. after a new calibration is
        applied to the input), keeping the disturbance-torque estimate and its covariance."""
        self.p[:3, :] = 0.0
        self.p[:, :3] = 0.0
        self.initialised = False

    @property
    def omega(self) -> np.ndarray:
        """Estimated body rate at the last sample's time (3,), rad/s."""
        return self.x[:3].copy()

    @property
    def disturbance_torque(self) -> np.ndarray:
        """Estimated disturbance torque tau_d (3,), N m."""
        return self.x[3:].copy()

    @property
    def covariance(self) -> np.ndarray:
        """State covariance (6, 6), rad^2/s^2, rad N m / s, N^2 m^2."""
        return self.p.copy()

    def _set_dt(self, dt: float) -> None:
        """Blocks of Phi, H and the discrete process noise that depend on dt (s) only."""
        ji = self.inertia_inv
        qt = np.diag(self.torque_psd)
        self._phi = np.eye(6)
        self._phi[:3, 3:] = ji * dt
        self._h = np.zeros((3, 6))
        self._h[:, 3:] = -0.5 * dt * ji
        q = np.empty((6, 6))
        q[:3, :3] = np.diag(self.rate_psd) * dt + ji @ qt @ ji.T * (dt**3 / 3.0)
        q[:3, 3:] = ji @ qt * (dt**2 / 2.0)
        q[3:, :3] = q[:3, 3:].T
        q[3:, 3:] = qt * dt
        self._q = q
        self._ji_dt = ji * dt
        self._dt = dt

    def step(
        self,
        z: np.ndarray,
        dt: float,
        wheel_torque: np.ndarray,
        wheel_momentum: np.ndarray,
        external_torque: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Filter one sample; return (mean rate over (t - dt, t] (3,) rad/s, its 1-sigma (3,)).

        z: calibrated gyro mean rate over (t - dt, t], rad/s, body frame. wheel_torque:
        torque applied to the wheels over the interval (the body feels minus it), N m.
        wheel_momentum: wheel momentum at the START of the interval, t - dt, N m s.
        external_torque: modelled external torque over the interval, N m (None: zero).
        All vectors (3,), body frame.
        """
        z = np.asarray(z, dtype=float)
        if not self.initialised:
            self.x[:3] = z
            self.p[:3, :3] = self._r
            self.initialised = True
            return z.copy(), np.sqrt(self.meas_var)
        if dt != self._dt:
            self._set_dt(dt)
        j, ji = self._j, self._ji
        tx, ty, tz = np.asarray(wheel_torque, dtype=float).tolist()
        hx, hy, hz = np.asarray(wheel_momentum, dtype=float).tolist()
        xs = self.x.tolist()
        dx, dy, dz = xs[3] - tx, xs[4] - ty, xs[5] - tz
        if external_torque is not None:
            ex, ey, ez = np.asarray(external_torque, dtype=float).tolist()
            dx, dy, dz = dx + ex, dy + ey, dz + ez
        drive = (dx, dy, dz)
        # Heun's method on w; h is linear in time over the interval.
        w0 = (xs[0], xs[1], xs[2])
        h1 = (hx + dt * tx, hy + dt * ty, hz + dt * tz)
        k1 = _rate_derivative(j, ji, w0, (hx, hy, hz), drive)
        we = (w0[0] + dt * k1[0], w0[1] + dt * k1[1], w0[2] + dt * k1[2])
        k2 = _rate_derivative(j, ji, we, h1, drive)
        hd, c1, c2 = 0.5 * dt, dt / 3.0, dt / 6.0
        w1 = [w0[i] + hd * (k1[i] + k2[i]) for i in range(3)]
        z_pred = [w0[i] + c1 * k1[i] + c2 * k2[i] for i in range(3)]  # mean w, interval
        # A dt at mid-interval: A = J^-1 ([L x] - [w x] J), L = J w + h.
        wx, wy, wz = (0.5 * (w0[i] + w1[i]) for i in range(3))
        lx, ly, lz = _mat_vec(j, (wx, wy, wz))
        lx, ly, lz = lx + h1[0] - hd * tx, ly + h1[1] - hd * ty, lz + h1[2] - hd * tz
        j0, j1, j2, j3, j4, j5, j6, j7, j8 = j
        m = np.array(
            [
                [wz * j3 - wy * j6, -lz + wz * j4 - wy * j7, ly + wz * j5 - wy * j8],
                [lz - wz * j0 + wx * j6, -wz * j1 + wx * j7, -lx - wz * j2 + wx * j8],
                [-ly + wy * j0 - wx * j3, lx + wy * j1 - wx * j4, wy * j2 - wx * j5],
            ]
        )
        adt = self._ji_dt @ m
        phi, hm = self._phi, self._h
        phi[:3, :3] = self._eye3 + adt
        hm[:, :3] = self._eye3 - 0.5 * adt
        pn = phi @ self.p @ phi.T + self._q
        ph = pn @ hm.T  # P H^T (6, 3)
        c = hm @ ph  # H P H^T (3, 3)
        s_inv = np.linalg.inv(c + self._r)
        nu = z - z_pred
        self.x[:3] = w1
        self.x += ph @ (s_inv @ nu)
        pn -= ph @ s_inv @ ph.T
        self.p = 0.5 * (pn + pn.T)
        # Posterior mean rate and the diagonal of H P+ H^T = C S^-1 R.
        w_gain = c @ s_inv
        return z_pred + w_gain @ nu, np.sqrt(np.diagonal(w_gain) * self.meas_var)


def gravity_gradient_model(
    inertia: np.ndarray, q_body_eci: np.ndarray, orbit: CircularOrbit, t: float
) -> np.ndarray:
    """Modelled gravity-gradient torque (3,), N m, body frame, at time t (s) for a measured
    attitude q (x, y, z, w), body in ECI, e.g. the star tracker's: external_torque input."""
    r_body = body_from_eci(np.asarray(q_body_eci, dtype=float), orbit.unit_position_eci(t))
    return gravity_gradient_torque(np.asarray(inertia, dtype=float), r_body, orbit.mean_motion)


