"""Gyro noise estimation and removal: the paper's recursive moments (formula 11), a Kalman
filter on the body rate driven by Euler's equations, and an Allan-deviation summary.

Rates are rad/s in the body frame, torques N m, momenta N m s, time s.
"""

from __future__ import annotations

import math

import allantools
import numpy as np

RAD_TO_DEG = 180.0 / math.pi
ADEV_TO_BIAS_INSTABILITY = 0.664  # min ADEV / 0.664 for flicker (bias-instability) noise

# Tuned defaults of RateKalmanFilter (see its docstring for how they were chosen).
DEFAULT_TORQUE_PSD = 1.0e-12  # N^2 m^2 / s, random-walk spectral density of tau_d
DEFAULT_RATE_PSD = 1.0e-16  # rad^2 / s^3, unmodelled white angular acceleration on omega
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
        # Running exact mean M_k = c + sum(w - c) / k, shifted by c against cancellation.
        if n0 >= 2:
            c = self._m
        elif n0 == 1:
            c = self._first
        else:
            c = x[0].copy()
        m_k = c + (np.cumsum(x - c, axis=0) + n0 * (self._wm - c if n0 == 1 else 0.0)) / k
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


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (cheaper than np.cross for one pair)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class RateKalmanFilter:
    """Kalman filter removing gyro noise from the calibrated body rate.

    State x = [w (3) rad/s, tau_d (3) N m]: the body rate and an unknown disturbance torque
    (gravity gradient and the like) modelled as a random walk. Process model, Euler's
    equations with the known inertia J, wheel torque tau_w (applied to the wheels, body
    frame) and wheel momentum h_w (body frame):
        J w' = -w x (J w + h_w) - tau_w + tau_d,   h_w' = tau_w,   tau_d' = white.
    Each sample is propagated by Heun's method (RK2), the covariance by the second-order
    transition matrix of the model linearised at mid-interval.

    Measurement: the calibrated gyro sample z is the MEAN rate over (t - dt, t],
        z = (1/dt) int w dt + v,  v ~ N(0, diag(meas_var)),
    predicted to second order in dt from the state at t - dt, with its Jacobian on the state
    at t, H = I - F dt / 2 + F^2 dt^2 / 6 (rate rows; F the model Jacobian). The output is
    the filtered estimate of that same mean rate and its 1-sigma.

    Noise densities: torque_psd (N^2 m^2 / s) drives tau_d, rate_psd (rad^2 / s^3) is white
    unmodelled angular acceleration on w; scalars or (3,) per axis.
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
        self.torque_psd = np.broadcast_to(np.asarray(torque_psd, dtype=float), (3,)).copy()
        self.rate_psd = np.broadcast_to(np.asarray(rate_psd, dtype=float), (3,)).copy()
        self.torque0_sigma = float(torque0_sigma)
        self.set_measurement_variance(meas_var)
        self._q_dt = -1.0
        self._qc_tau = self.inertia_inv @ np.diag(self.torque_psd) @ self.inertia_inv.T
        self.reset()

    def set_measurement_variance(self, var: np.ndarray) -> None:
        """Measurement noise variance per axis (3,), rad^2/s^2, e.g. formula (11)'s Dbar."""
        v = np.broadcast_to(np.asarray(var, dtype=float), (3,)).copy()
        if np.any(v <= 0.0) or not np.all(np.isfinite(v)):
            raise ValueError("measurement variance must be positive and finite")
        self.meas_var = v
        self._r = np.diag(v)

    def reset(self, omega0: np.ndarray | None = None, torque0: np.ndarray | None = None) -> None:
        """Restart: from omega0 (3,) rad/s if given (its 1-sigma sqrt(meas_var)), otherwise
        from the next sample; tau_d starts at torque0 (3,) N m (default 0), 1-sigma
        torque0_sigma."""
        self.x = np.zeros(6)
        self.p = np.zeros((6, 6))
        self.p[3:, 3:] = np.eye(3) * self.torque0_sigma**2
        if torque0 is not None:
            self.x[3:] = np.asarray(torque0, dtype=float)
        self.initialised = omega0 is not None
        if omega0 is not None:
            self.x[:3] = np.asarray(omega0, dtype=float)
            self.p[:3, :3] = self._r.copy()

    @property
    def omega(self) -> np.ndarray:
        """Estimated body rate at the last sample's time (3,), rad/s."""
        return self.x[:3].copy()

    @property
    def disturbance_torque(self) -> np.ndarray:
        """Estimated disturbance torque tau_d (3,), N m."""
        return self.x[3:].copy()

    def _process_noise(self, dt: float) -> np.ndarray:
        """Discrete process noise (6, 6) for a step dt (s), cached by dt."""
        if dt != self._q_dt:
            q = np.zeros((6, 6))
            jq = self._qc_tau  # J^-1 Q_tau J^-T
            q[:3, :3] = np.diag(self.rate_psd) * dt + self._qc_tau * (dt**3 / 3.0)
            q[:3, 3:] = self.inertia_inv @ np.diag(self.torque_psd) * (dt**2 / 2.0)
            q[3:, :3] = q[:3, 3:].T
            q[3:, 3:] = np.diag(self.torque_psd) * dt
            del jq
            self._q = q
            self._q_dt = dt
        return self._q

    def step(
        self, z: np.ndarray, dt: float, wheel_torque: np.ndarray, wheel_momentum: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Filter one sample; return (mean rate over (t - dt, t] (3,) rad/s, its 1-sigma (3,)).

        z: calibrated gyro mean rate over (t - dt, t], rad/s; wheel_torque: torque applied to
        the wheels over the interval, body frame, N m; wheel_momentum: wheel momentum at the
        START of the interval, t - dt, body frame, N m s.
        """
        z = np.asarray(z, dtype=float)
        if not self.initialised:
            self.x[:3] = z
            self.p[:3, :3] = self._r.copy()
            self.initialised = True
            return z.copy(), np.sqrt(self.meas_var)
        tau = np.asarray(wheel_torque, dtype=float)
        h0 = np.asarray(wheel_momentum, dtype=float)
        j, ji = self.inertia, self.inertia_inv
        w0 = self.x[:3]
        drive = self.x[3:] - tau
        # Heun's method on w; h is linear in time over the interval.
        h1 = h0 + dt * tau
        k1 = ji @ (drive - _cross(w0, j @ w0 + h0))
        we = w0 + dt * k1
        k2 = ji @ (drive - _cross(we, j @ we + h1))
        w1 = w0 + (0.5 * dt) * (k1 + k2)
        z_pred = w0 + dt * (k1 / 3.0 + k2 / 6.0)  # mean of w over the interval
        # Linearised model at mid-interval: F = [[A, J^-1], [0, 0]].
        wm = 0.5 * (w0 + w1)
        a = ji @ (_skew(j @ wm + 0.5 * (h0 + h1)) - _skew(wm) @ j)
        adt = a * dt
        phi_ww = np.eye(3) + adt + 0.5 * (adt @ adt)
        phi_wd = (ji + 0.5 * (adt @ ji)) * dt
        p = self.p
        pww, pwd, pdd = p[:3, :3], p[:3, 3:], p[3:, 3:]
        # P <- Phi P Phi^T + Q, Phi = [[phi_ww, phi_wd], [0, I]].
        t1 = phi_ww @ pww + phi_wd @ pwd.T
        t2 = phi_ww @ pwd + phi_wd @ pdd
        q = self._process_noise(dt)
        pn = np.empty((6, 6))
        pn[:3, :3] = t1 @ phi_ww.T + t2 @ phi_wd.T
        pn[:3, 3:] = t2
        pn[3:, :3] = t2.T
        pn[3:, 3:] = pdd
        pn += q
        # Measurement Jacobian on the end state (rate rows).
        h_w = np.eye(3) - 0.5 * adt + (adt @ adt) / 6.0
        h_d = (-0.5 * ji + (adt @ ji) / 6.0) * dt
        ph = pn[:, :3] @ h_w.T + pn[:, 3:] @ h_d.T  # P H^T (6, 3)
        c = h_w @ ph[:3] + h_d @ ph[3:]  # H P H^T (3, 3)
        s = c + self._r
        s_inv = np.linalg.inv(s)
        gain = ph @ s_inv
        nu = z - z_pred
        x = np.concatenate((w1, self.x[3:]))
        self.x = x + gain @ nu
        pn -= gain @ ph.T
        self.p = 0.5 * (pn + pn.T)
        # Posterior mean rate and its covariance H P+ H^T = C S^-1 R.
        rate = z_pred + c @ (s_inv @ nu)
        cov = c @ s_inv @ self._r
        return rate, np.sqrt(np.diag(cov))


def allan_summary(rate_samples: np.ndarray, rate_hz: float) -> dict:
    """Overlapping Allan deviation per axis and the ARW and bias instability read from it.

    rate_samples (N, 3) rad/s at rate_hz (Hz). ARW: the white-noise (-1/2 slope) line
    sigma(tau) = N / sqrt(tau) fitted (in log, weighted by the ADEV's own error bars) over
    the leading octaves whose local slope is within 0.25 of -1/2, read at tau = 1 s.
    Bias instability: min ADEV / 0.664 (an upper bound if the flicker floor is not reached).
    Returns taus_s (M,), adev and adev_err (3, M) rad/s, arw_deg_rt_h (3,),
    bias_instability_deg_h (3,), white_slope (3,) (free log-log slope fitted over the
    white-noise octaves) and white_tau_max_s (3,) (the longest tau used for the ARW fit).
    """
    data = np.asarray(rate_samples, dtype=float).reshape(-1, 3)
    taus_out = None
    adevs, errs, arw, bi, slopes, tau_max = [], [], [], [], [], []
    for axis in range(3):
        taus, adev, err, _ = allantools.oadev(
            data[:, axis], rate=float(rate_hz), data_type="freq", taus="octave"
        )
        taus, adev, err = np.asarray(taus), np.asarray(adev), np.asarray(err)
        if taus_out is None:
            taus_out = taus
        lt, la = np.log(taus), np.log(adev)
        local = np.diff(la) / np.diff(lt)
        bad = np.nonzero(np.abs(local + 0.5) > 0.25)[0]
        last = int(bad[0]) if bad.size else len(taus) - 1  # last point of the leading run
        last = max(last, 1)
        sel = slice(0, last + 1)
        w = (adev[sel] / np.maximum(err[sel], 1e-300)) ** 2
        log_n = np.sum(w * (la[sel] + 0.5 * lt[sel])) / np.sum(w)
        arw.append(math.exp(log_n) * RAD_TO_DEG * 60.0)
        slopes.append(float(np.polyfit(lt[sel], la[sel], 1, w=np.sqrt(w))[0]))
        tau_max.append(float(taus[last]))
        bi.append(float(adev.min()) / ADEV_TO_BIAS_INSTABILITY * RAD_TO_DEG * 3600.0)
        adevs.append(adev)
        errs.append(err)
    return {
        "taus_s": taus_out,
        "adev": np.array(adevs),
        "adev_err": np.array(errs),
        "arw_deg_rt_h": np.array(arw),
        "bias_instability_deg_h": np.array(bi),
        "white_slope": np.array(slopes),
        "white_tau_max_s": np.array(tau_max),
    }
