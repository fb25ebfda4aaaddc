"""Gyro noise estimation and removal: the paper's recursive moments (formula 11) and a
Kalman filter on the body rate driven by Euler's equations, which estimates what the
flight software does not know (unmodelled torque, inertia and wheel errors) and takes its
measurement noise from formula (11) on its residuals.

Rates are rad/s in the body frame, torques N m, momenta N m s, inertia kg m^2, time s.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from aist_selfdiag.common.copying import copy_object
from aist_selfdiag.common.orbit import CircularOrbit

_F64 = np.dtype(np.float64)


def _floats3(v: np.ndarray) -> list[float]:
    """A 3-vector (array or sequence) as 3 Python floats."""
    if type(v) is np.ndarray and v.dtype == _F64 and v.shape == (3,):
        return v.tolist()
    if type(v) in (tuple, list) and len(v) == 3:
        a, b, c = v
        if type(a) is float and type(b) is float and type(c) is float:
            return [a, b, c]
    return np.asarray(v, dtype=float).reshape(3).tolist()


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
        # Per-axis values as lists of 3 floats: update() works on Python floats, with the
        # operations, and so the results, of the elementwise numpy form.
        self.n = 0
        self._m = [0.0, 0.0, 0.0]  # paper's M_n, rad/s
        self._dbar = [0.0, 0.0, 0.0]  # paper's Dbar_n, rad^2/s^2
        self._first = [0.0, 0.0, 0.0]  # w_1, needed for M_2
        self._wm = [0.0, 0.0, 0.0]  # exact running mean, rad/s
        self._ws = [0.0, 0.0, 0.0]  # sum of squared deviations from the running mean

    __deepcopy__ = copy_object  # the fault guard's copies, cheaper than deepcopy's own way

    def update(self, sample: np.ndarray) -> None:
        """Add one sample (3,), rad/s: formula (11) literally, and Welford's update."""
        self.add(*_floats3(sample))

    def add(self, x0: float, x1: float, x2: float) -> None:
        """update() with the sample as 3 floats, rad/s."""
        self.n += 1
        n = self.n
        if n == 1:
            self._first = [x0, x1, x2]
            self._m = [0.0, 0.0, 0.0]
            self._dbar = [0.0, 0.0, 0.0]
        elif n == 2:
            f0, f1, f2 = self._first
            m0, m1, m2 = 0.5 * (f0 + x0), 0.5 * (f1 + x1), 0.5 * (f2 + x2)
            self._m = [m0, m1, m2]
            self._dbar = [(x0 - m0) * (x0 - m0), (x1 - m1) * (x1 - m1), (x2 - m2) * (x2 - m2)]
        else:
            a = (n - 1) / n
            m0, m1, m2 = self._m
            m0, m1, m2 = a * m0 + x0 / n, a * m1 + x1 / n, a * m2 + x2 / n
            self._m = [m0, m1, m2]
            d0, d1, d2 = self._dbar
            self._dbar = [a * d0 + (x0 - m0) * (x0 - m0) / n, a * d1 + (x1 - m1) * (x1 - m1) / n,
                          a * d2 + (x2 - m2) * (x2 - m2) / n]
        w0, w1, w2 = self._wm
        s0, s1, s2 = self._ws
        e0, e1, e2 = x0 - w0, x1 - w1, x2 - w2  # delta
        w0, w1, w2 = w0 + e0 / n, w1 + e1 / n, w2 + e2 / n
        self._wm = [w0, w1, w2]
        self._ws = [s0 + e0 * (x0 - w0), s1 + e1 * (x1 - w1), s2 + e2 * (x2 - w2)]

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
            c = np.array(self._m)
        elif n0 == 1:
            c = np.array(self._first)
        else:
            c = x[0].copy()
        m_k = c + np.cumsum(x - c, axis=0) / k
        d_k = (x - m_k) ** 2
        if n0 >= 2:
            total = n0 * np.array(self._dbar) + d_k.sum(axis=0)
        else:
            d_k[k[:, 0] < 2.0] = 0.0  # D_1 = 0
            total = d_k.sum(axis=0)
            if n >= 2:
                total = total + d_k[1 - n0]  # n Dbar_n = D_2 + sum_(k>=2) D_k
        if n0 == 0:
            self._first = x[0].tolist()
        self._m = m_k[-1].tolist() if n >= 2 else [0.0, 0.0, 0.0]
        self._dbar = (total / n).tolist() if n >= 2 else [0.0, 0.0, 0.0]
        # Welford's moments, merged with the batch's (Chan et al.).
        shift = x[0]
        mb = shift + (x - shift).mean(axis=0)
        s_b = ((x - mb) ** 2).sum(axis=0)
        wm = np.array(self._wm)
        delta = mb - wm
        self._wm = (wm + delta * (count / n)).tolist()
        self._ws = (np.array(self._ws) + s_b + delta**2 * (n0 * count / n)).tolist()
        self.n = n

    @property
    def mean(self) -> np.ndarray:
        """Paper's M_n (3,), rad/s (0 for n <= 1)."""
        return np.array(self._m)

    @property
    def variance(self) -> np.ndarray:
        """Paper's Dbar_n (3,), rad^2/s^2 (0 for n <= 1)."""
        return np.array(self._dbar)

    @property
    def sigma(self) -> np.ndarray:
        """Paper's noise estimate sqrt(Dbar_n) (3,), rad/s."""
        return np.sqrt(self._dbar)

    @property
    def welford_mean(self) -> np.ndarray:
        """Exact running mean (3,), rad/s (= np.mean; 0 for n = 0)."""
        return np.array(self._wm)

    @property
    def welford_variance(self) -> np.ndarray:
        """Exact running variance, ddof = 0 (= np.var), (3,), rad^2/s^2 (0 for n = 0)."""
        return np.array(self._ws) / self.n if self.n > 0 else np.zeros(3)

    @property
    def welford_sample_variance(self) -> np.ndarray:
        """Exact running variance, ddof = 1 (3,), rad^2/s^2 (nan for n < 2)."""
        return np.array(self._ws) / (self.n - 1) if self.n > 1 else np.full(3, np.nan)

    @property
    def welford_sigma(self) -> np.ndarray:
        """sqrt(welford_variance) (3,), rad/s."""
        return np.sqrt(self.welford_variance)


def harmonic_number(n: int) -> float:
    """H_n = sum_(k=1..n) 1/k (the sum up to n = 1000, its asymptotic series beyond)."""
    if n <= 1000:
        return _harmonic_sum(n)
    return math.log(n) + 0.5772156649015329 + 1.0 / (2 * n) - 1.0 / (12 * n * n)


@functools.lru_cache(maxsize=1024)
def _harmonic_sum(n: int) -> float:
    """math.fsum of 1/k, k = 1..n (kept: the rate filter asks for the same n after every
    restart of formula (11))."""
    return math.fsum(1.0 / k for k in range(1, n + 1))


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
_R6 = np.r_[0:3, 18:21]  # w and mu: the rows of F that are not the identity's
_R6_BLOCK = np.ix_(_R6, _R6)
_EYE3 = np.eye(3)
_EYE_W = np.eye(3, N_STATE)  # [I, 0] (3, 21)
# Flat indices into the (3, 21) bracket of [A | B] = J^-1 [[L x] - [w x] J, I, G_J,
# -diag(tau), -I, -[w x]] of the entries that change: the first block, G_J, -diag(tau) and
# -[w x]'s off-diagonal ones (0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1).
_N_VARIABLE = np.array(
    [21 * i + j for i in range(3) for j in range(3)]
    + [21 * i + 6 + j for i in range(3) for j in range(6)]
    + [21 * i + 12 + i for i in range(3)]
    + [21 * i + 18 + j for i, j in ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))])
# Flat indices into F's rows w, mu (6, 21) of dmu/dds = diag(tau) dt and dmu/df = I dt.
_F6_VARIABLE = np.array([21 * (3 + i) + 12 + i for i in range(3)]
                        + [21 * (3 + i) + 15 + i for i in range(3)])


def _inverse3(s: np.ndarray) -> tuple[float, ...]:
    """Inverse of a (3, 3) matrix by its adjugate, row-major as 9 floats (for the filter's
    innovation covariances: symmetric positive definite, well conditioned)."""
    (a, b, c), (d, e, f), (g, h, i) = s.tolist()
    c0, c1, c2 = e * i - f * h, f * g - d * i, d * h - e * g
    r = 1.0 / (a * c0 + b * c1 + c * c2)
    return (c0 * r, (c * h - b * i) * r, (b * f - c * e) * r,
            c1 * r, (a * i - c * g) * r, (c * d - a * f) * r,
            c2 * r, (b * g - a * h) * r, (a * e - b * d) * r)


class RateKalmanFilter:
    """Kalman filter removing gyro noise from the calibrated body rate. It estimates what
    the flight software cannot know, with its prior and process noise derived from the
    stated uncertainties of the on-board model, never from the truth.

    Body frame throughout; rates rad/s, torques N m, momenta N m s, inertia kg m^2, time s.
    The flight software knows the nominal inertia J, the commanded wheel torque tau (on
    the wheels; the body feels minus the applied torque), the wheel-momentum reports and a
    modelled external torque M (gravity gradient from nominal J and the estimated
    attitude). What it does not know, the state ``x`` (21,) holds:
      w    (3) rad/s, the body rate at the end of the last sample interval;
      d    (3) N m, the torques the model lacks (residual magnetic, solar pressure, drag,
           gravity-gradient model error);
      dJ   (6) kg m^2, the inertia error J_true - J, entries xx, yy, zz, xy, xz, yz;
      ds   (3), the wheel-torque scale error per body axis;
      f    (3) N m, the rest of the wheel-torque error: friction, Coulomb (reversing with
           a wheel's spin) and viscous (growing with it);
      mu   (3) N m s, the momentum error: the true momentum is h = h_int + mu, h_int the
           filter's integral of the command from the first report.
    With the applied wheel torque tau_a = tau + diag(tau) ds + f, to first order in dJ,
        J w' = -w x (J w + h) - tau_a + M + d + G_J dJ,   mu' = diag(tau) ds + f,
        G_J = -(Gamma(w') + [w x] Gamma(w)),   Gamma(v) dJ = dJ v,
    from (J + dJ) w' = -w x ((J + dJ) w + h) - tau_a + M + d.

    Why dJ and ds are states: an inertia or scale error turns each change of the command
    into a step of the unknown torque, (dS - dJ J^-1) dtau, and the gyroscopic term into a
    ramp while accelerating (-[w x] Gamma(w) dJ, ~1e-4 N m/s at 1 deg/s and 0.02 deg/s^2
    with a 2-sigma error). These share one fixed error; a random-walk torque given that
    much process noise at each change (sigma_rel x |change of J^-1 tau|) lags the ramps
    and reported a sigma 1.6-1.8x too small on such a tensor. As constant states, learned
    in the first slew, they are predicted instead.

    Stated uncertainties (constructor) give the prior P0 and the process noise:
      - dJ: each moment 1-sigma ``inertia_rel_sigma`` x J_ii, each product
        ``inertia_product_sigma``; ds: ``wheel_scale_sigma``; constants, no process noise.
      - d: a Gauss-Markov process of 1-sigma ``disturbance_sigma``, correlated over
        ``disturbance_time_s`` in time and over ``disturbance_angle_rad`` of rotation
        (solar pressure, drag and a residual dipole in the geomagnetic field depend on the
        attitude: a turn of about a radian changes them by their whole size). Prior
        sigma_d^2; over spans short against both its increments are a random walk's:
            Q_d = 2 sigma_d^2 (dt / T_d + |w| dt / phi_d) per sample and axis.
      - f: prior ``friction_sigma`` (the Coulomb level f_c). Coulomb friction reverses as
        a wheel's momentum crosses the band +-``friction_band_nms``, following
        s(h) = clip(h / band, -1, 1); over a sample the wheels move by dh = tau_a dt, so
            Q_f = 2 f_c^2 |s(h + dh) - s(h)| + (``viscous_sigma`` dh)^2 per axis,
        which totals (2 f_c)^2, a full reversal, however slowly the band is crossed (a
        variance linear in |ds|: the change is coherent); viscous_sigma is the 1-sigma
        friction change per N m s of momentum.
      - mu: prior ``momentum_sigma`` (the first report's error).
    d and f are constant over a sample interval and step at its start:
    P- = F (P + G Q_df G^T) F^T = F P F^T + ``Q``, G the columns of d and f.

    Propagation: w by Heun's method (RK2); ``F`` the Jacobian at mid-interval,
    dw/dw = I + A dt, A = J^-1 ([L x] - [w x] J), L = J w + h;
    dw/d(d, dJ, ds, f, mu) = B dt, B = J^-1 [I, G_J, -diag(tau), -I, -[w x]];
    dmu/d(ds, f) = [diag(tau), I] dt.

    How it is computed (the same equations, in fewer numpy calls; equal to the dense
    per-sample form within rounding, test/test_noise_filter_fast.py): F is the identity
    but in its six rows of w and mu (R6), so F P F^T changes only P's rows and columns R6:
    they become F[R6] P (P symmetric), their crossing F[R6] P F[R6]^T, symmetrised. The
    3-vector arithmetic (Heun's stages, G_J, the process noise) is done in Python floats;
    [A | B] is one product J^-1 [[L x] - [w x] J, I, G_J, -diag(tau), -I, -[w x]].

    Measurements:
      - gyro: z is the MEAN rate over the interval, z = (1/dt) int w dt + v,
        v ~ N(0, ``R``), predicted to second order by the Heun stages; Jacobian on the
        state at the interval end ``H`` = [I - A dt / 2, -B dt / 2]. The output is the
        posterior of that mean rate, its prediction + H (x+ - x-), with 1-sigma
        sqrt(diag(H P+ H^T)). Gain K = P- H^T S^-1, S = H P- H^T + R (S^-1 by its
        adjugate), P+ by the Joseph form (I - K H) P- (I - K H)^T + K R K^T, which for a
        symmetric P- is P- + X + X^T, X = K (K S / 2 - P- H^T)^T (computed so: exactly
        symmetric, no (21, 21) products; K, K y and K S / 2 - P- H^T in one product
        P- H^T [S^-1, S^-1 y, S^-1 S / 2 - I]). With that K, H K = (S - R) S^-1, so the output
        is z - R S^-1 y and diag(H P+ H^T) = diag(R - R S^-1 R), R being diagonal.
      - wheel momentum: a momentum input its extrapolation h + tau dt does not explain is
        a new report, z_h = h_int + mu + v_h, v_h ~ N(0, momentum_sigma^2 I), used before
        the interval is propagated (``update_momentum``). It sees ds and f apart from the
        inertia and the external torques.

    Measurement noise: ``R`` starts from the datasheet (``meas_var``) and follows formula
    (11) on the posterior residual e = z - (output). For a consistent filter
    E[e e^T] = R - H P+ H^T, so
        R_hat = Dbar_n(e) / ((n + 1/2 - H_n) / n) + mean(H P+ H^T)
    (diagonals; the factor undoes formula (11)'s own shortfall, see RecursiveMoments).
    The innovation would serve as well in expectation (E[y y^T] - H P- H^T = R), but after
    a command step or a restart H P- H^T and y^2 are large and noisy while e stays of the
    order of R. Either is unbiased only as far as P is right; with the default statement
    H P+ H^T is 2-4 % of R, so an error of P matters little.

    Attributes (filterpy names): x, P (21, 21), Q, F, H (3, 21), R (3, 3) rad^2/s^2 (always
    diagonal), the gyro's last innovation y (3,) rad/s, its covariance S (3, 3), gain K
    (21, 3); ``rate`` and ``rate_sigma`` (3,) rad/s, the last output; ``h_int`` (3,) N m s.
    F, Q and h_int are made on access from what predict keeps; x and P are updated in
    place (H is overwritten by each predict).

    Example, a spacecraft at rest, gyro at 10 Hz with 2.76e-6 rad/s (1.58e-4 deg/s) noise:

    >>> import numpy as np
    >>> kf = RateKalmanFilter(np.diag([420.0, 470.0, 330.0]), np.full(3, 2.76e-6**2))
    >>> rng = np.random.default_rng(0)
    >>> for _ in range(600):
    ...     rate, sigma = kf.step(2.76e-6 * rng.standard_normal(3), 0.1, np.zeros(3),
    ...                           np.full(3, 1.0))
    >>> bool(np.all(sigma < 0.5 * 2.76e-6))
    True
    """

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
        self._j = tuple(self.inertia.reshape(-1).tolist())  # J and J^-1 as 9 floats each
        self._ji = tuple(self.inertia_inv.reshape(-1).tolist())
        self._n = np.zeros((3, N_STATE))  # the bracket of [A | B] (predict), its constants:
        self._n[:, D] = np.eye(3)
        self._n[:, FW] = -np.eye(3)
        self._n_flat = self._n.reshape(-1)
        self._ab = np.zeros((3, N_STATE))  # [A | B]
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
        # One buffer for H (rows 0-2) and the rows of F that are not the identity's, w and
        # mu (3-8, ``F``): H and F's rows w are both [A | B] scaled, plus [I, 0], in one
        # operation. _q6: the variances of d and f in the last interval's ``Q``.
        self._hf = np.zeros((9, N_STATE))
        self._hf[3:] = np.eye(N_STATE)[_R6]
        self._hf_pair = self._hf[:6].reshape(2, 3, N_STATE)
        self._hf_scale = np.zeros((2, 1, 1))  # -dt / 2, dt
        self._hf_dt = 0.0
        self._f6 = self._hf[3:]
        self._f6_flat = self._f6.reshape(-1)
        self._f6_key: tuple | None = None  # (tau, dt) of F's rows mu
        self._q6 = (0.0,) * 6
        self.H = self._hf[:3]
        self.y = np.zeros(3)
        self.S = self.R.copy()
        self.K = np.zeros((N_STATE, 3))
        self.rate = np.zeros(3)
        self.rate_sigma = np.sqrt(np.diagonal(self.R)).copy()
        self.initialised = False
        self._h_int: Sequence[float] | None = None  # N m s, the command's integral
        self._h_next: Sequence[float] | None = None  # the momentum input's extrapolation
        self._inputs: tuple | None = None  # the last inputs of predict()
        self._z_pred = (0.0, 0.0, 0.0)  # the predicted mean rate over the interval
        self.restart_noise()

    @property
    def F(self) -> np.ndarray:  # noqa: N802 (filterpy's name)
        """The last interval's Jacobian (21, 21): the identity but the rows of w and mu."""
        f = np.eye(N_STATE)
        f[_R6] = self._f6
        return f

    @property
    def Q(self) -> np.ndarray:  # noqa: N802 (filterpy's name)
        """The last interval's process noise F G Q_df G^T F^T (21, 21), already in P."""
        fg = self.F[:, _STEPPING]
        return (fg * np.array(self._q6)) @ fg.T

    @property
    def h_int(self) -> np.ndarray | None:
        """The command's integral from the first momentum report (3,), N m s (class doc);
        None before the first sample."""
        return None if self._h_int is None else np.array(self._h_int)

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
        self._hph_sum = (0.0, 0.0, 0.0)  # sum of diag(H P+ H^T)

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
        return (self.residual_moments.variance / paper_variance_factor(n)
                + np.array(self._hph_sum) / n)

    def set_measurement_variance(self, var: np.ndarray) -> None:
        """Set R = diag(var), var (3,) rad^2/s^2 (with adapt_noise it adapts again)."""
        self.R = np.diag(self._checked_var(var))

    def _acceleration(self, w: tuple[float, float, float], h: tuple[float, float, float],
                      drive: tuple[float, float, float]) -> tuple[float, float, float]:
        """w' = J^-1 (drive - w x (J w + h)), rad/s^2, as 3 floats; drive = the body's torque
        but the gyroscopic one, N m."""
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self._j
        wx, wy, wz = w
        lx = j00 * wx + j01 * wy + j02 * wz + h[0]
        ly = j10 * wx + j11 * wy + j12 * wz + h[1]
        lz = j20 * wx + j21 * wy + j22 * wz + h[2]
        ux = drive[0] - (wy * lz - wz * ly)
        uy = drive[1] - (wz * lx - wx * lz)
        uz = drive[2] - (wx * ly - wy * lx)
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = self._ji
        return (i00 * ux + i01 * uy + i02 * uz, i10 * ux + i11 * uy + i12 * uz,
                i20 * ux + i21 * uy + i22 * uz)

    def _correct(self, ph: np.ndarray, s: np.ndarray, y: Sequence[float]
                 ) -> tuple[np.ndarray, tuple[float, ...]]:
        """The Kalman correction with P H^T = ph (21, 3), S (3, 3) and innovation y (3
        floats): x += K y, and P to the Joseph form as P + X + X^T (class doc); returns K
        (21, 3) and S^-1 (3, 3) as 9 floats."""
        s_inv = a, b, c, d, e, f, g, h, i = _inverse3(s)
        y0, y1, y2 = y
        (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = s.tolist()
        # M = [S^-1, S^-1 y, S^-1 S / 2 - I], so P H^T M = [K, K y, K S / 2 - P H^T].
        m = np.array((
            (a, b, c, a * y0 + b * y1 + c * y2, 0.5 * (a * s00 + b * s10 + c * s20) - 1.0,
             0.5 * (a * s01 + b * s11 + c * s21), 0.5 * (a * s02 + b * s12 + c * s22)),
            (d, e, f, d * y0 + e * y1 + f * y2, 0.5 * (d * s00 + e * s10 + f * s20),
             0.5 * (d * s01 + e * s11 + f * s21) - 1.0, 0.5 * (d * s02 + e * s12 + f * s22)),
            (g, h, i, g * y0 + h * y1 + i * y2, 0.5 * (g * s00 + h * s10 + i * s20),
             0.5 * (g * s01 + h * s11 + i * s21), 0.5 * (g * s02 + h * s12 + i * s22) - 1.0)))
        k_m = ph @ m
        k = k_m[:, :3]  # K = P H^T S^-1
        self.x += k_m[:, 3]  # x+ = x- + K y
        x_k = k @ k_m[:, 4:].T  # X = K (K S / 2 - P H^T)^T
        self.P += x_k + x_k.T  # + X + X^T = K S K^T - K H P - P H^T K^T
        return k, s_inv

    def update_momentum(self, h_report: np.ndarray) -> None:
        """Correct with a wheel-momentum report (3,), N m s, taken now (the start of the
        next interval): z_h = h_int + mu + v_h. h_int then takes the estimate of mu, so mu
        stays small (the same state, re-referenced)."""
        r0, r1, r2 = _floats3(h_report)
        i0, i1, i2 = self._h_int
        m0, m1, m2 = self.x[MU].tolist()
        y = (r0 - i0 - m0, r1 - i1 - m1, r2 - i2 - m2)  # y_h = z_h - H_h x
        ph = self.P[:, MU]  # P H_h^T, H_h = [0, I]
        s = ph[MU] + _EYE3 * self.momentum_sigma**2  # S_h
        self._correct(ph, s, y)
        m0, m1, m2 = self.x[MU].tolist()
        self._h_int = (i0 + m0, i1 + m1, i2 + m2)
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
        tau = tx, ty, tz = _floats3(wheel_torque)
        h_in = _floats3(wheel_momentum)
        mx, my, mz = (0.0, 0.0, 0.0) if external_torque is None else _floats3(external_torque)
        dt = float(dt)
        self._inputs = (tau, h_in, (mx, my, mz), dt)
        hx, hy, hz = h_in
        if self._h_int is None:
            self._h_int = h_in
        elif self._h_next is not None:
            nx, ny, nz = self._h_next
            if (abs(hx - nx) > NEW_REPORT_NMS or abs(hy - ny) > NEW_REPORT_NMS
                    or abs(hz - nz) > NEW_REPORT_NMS):
                self.update_momentum(h_in)
        self._h_next = (hx + dt * tx, hy + dt * ty, hz + dt * tz)
        i0, i1, i2 = self._h_int
        self._h_int = (i0 + dt * tx, i1 + dt * ty, i2 + dt * tz)
        if not self.initialised:
            return
        (w0x, w0y, w0z, d0, d1, d2, j0, j1, j2, j3, j4, j5, s0, s1, s2, f0, f1, f2,
         mu0, mu1, mu2) = self.x.tolist()
        h0x, h0y, h0z = i0 + mu0, i1 + mu1, i2 + mu2  # estimated true momentum at the start
        ax, ay, az = tx * (1.0 + s0) + f0, ty * (1.0 + s1) + f1, tz * (1.0 + s2) + f2  # tau_a
        # Process noise of d and f, added before the interval they drive.
        spread = dt / self.disturbance_time_s + math.sqrt(
            w0x * w0x + w0y * w0y + w0z * w0z) * dt / self.disturbance_angle_rad
        q_d = 2.0 * self.disturbance_sigma**2 * spread  # Q_d = 2 s_d^2 (dt/T_d + |w| dt/phi_d)
        b = self.friction_band_nms
        c_f = 2.0 * self.friction_sigma**2
        v_f = self.viscous_sigma
        dx, dy, dz = dt * ax, dt * ay, dt * az  # the wheels' motion over the interval
        rx = abs(min(max((h0x + dx) / b, -1.0), 1.0) - min(max(h0x / b, -1.0), 1.0))
        ry = abs(min(max((h0y + dy) / b, -1.0), 1.0) - min(max(h0y / b, -1.0), 1.0))
        rz = abs(min(max((h0z + dz) / b, -1.0), 1.0) - min(max(h0z / b, -1.0), 1.0))
        vx, vy, vz = v_f * dx, v_f * dy, v_f * dz
        q_fx, q_fy, q_fz = c_f * rx + vx * vx, c_f * ry + vy * vy, c_f * rz + vz * vz  # Q_f
        self._q6 = (q_d, q_d, q_d, q_fx, q_fy, q_fz)
        p = self.P
        if not (p.flags.c_contiguous and p.flags.writeable and p.dtype == _F64):
            p = self.P = np.array(p, dtype=float)
        p[3, 3] += q_d  # the diagonal of d and f (_STEPPING)
        p[4, 4] += q_d
        p[5, 5] += q_d
        p[15, 15] += q_fx
        p[16, 16] += q_fy
        p[17, 17] += q_fz
        # Mean: w by Heun, with h = h0 + tau_a s.
        half = 0.5 * dt
        kx, ky, kz = self._acceleration(
            (w0x, w0y, w0z), (h0x + half * ax, h0y + half * ay, h0z + half * az),
            (d0 - ax + mx, d1 - ay + my, d2 - az + mz))
        wx, wy, wz = w0x + half * kx, w0y + half * ky, w0z + half * kz  # mid-interval, Euler
        g = (  # G_J = -(Gamma(k0) + [w x] Gamma(w)), row-major (3, 6)
            -kx, wz * wy, -(wy * wz), -(ky - wz * wx), -(kz + wy * wx), -(wy * wy - wz * wz),
            -(wz * wx), -ky, wx * wz, -(kx + wz * wy), -(wz * wz - wx * wx), -(kz - wx * wy),
            wy * wx, -(wx * wy), -kz, -(wx * wx - wy * wy), -(kx - wy * wz), -(ky + wx * wz))
        drive = (
            d0 + (g[0] * j0 + g[1] * j1 + g[2] * j2 + g[3] * j3 + g[4] * j4 + g[5] * j5)
            - ax + mx,
            d1 + (g[6] * j0 + g[7] * j1 + g[8] * j2 + g[9] * j3 + g[10] * j4 + g[11] * j5)
            - ay + my,
            d2 + (g[12] * j0 + g[13] * j1 + g[14] * j2 + g[15] * j3 + g[16] * j4
                  + g[17] * j5) - az + mz)
        k1x, k1y, k1z = self._acceleration((w0x, w0y, w0z), (h0x, h0y, h0z), drive)
        k2x, k2y, k2z = self._acceleration(
            (w0x + dt * k1x, w0y + dt * k1y, w0z + dt * k1z),
            (h0x + dt * ax, h0y + dt * ay, h0z + dt * az), drive)
        w1 = (w0x + half * (k1x + k2x), w0y + half * (k1y + k2y),
              w0z + half * (k1z + k2z))  # rate at t
        self._z_pred = (w0x + dt * (k1x / 3.0 + k2x / 6.0), w0y + dt * (k1y / 3.0 + k2y / 6.0),
                        w0z + dt * (k1z / 3.0 + k2z / 6.0))  # mean rate over the interval
        # [A | B] = J^-1 [[L x] - [w x] J, I, G_J, -diag(tau), -I, -[w x]] at mid-interval.
        wx, wy, wz = 0.5 * (w0x + w1[0]), 0.5 * (w0y + w1[1]), 0.5 * (w0z + w1[2])
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = self._j
        lx = j00 * wx + j01 * wy + j02 * wz + h0x + half * ax
        ly = j10 * wx + j11 * wy + j12 * wz + h0y + half * ay
        lz = j20 * wx + j21 * wy + j22 * wz + h0z + half * az
        self._n_flat[_N_VARIABLE] = (  # the entries of the bracket that change
            -(wy * j20 - wz * j10), -lz - (wy * j21 - wz * j11), ly - (wy * j22 - wz * j12),
            lz - (wz * j00 - wx * j20), -(wz * j01 - wx * j21), -lx - (wz * j02 - wx * j22),
            -ly - (wx * j10 - wy * j00), lx - (wx * j11 - wy * j01), -(wx * j12 - wy * j02),
            *g, -tx, -ty, -tz, wz, -wy, -wz, wx, wy, -wx)
        ab = np.matmul(self.inertia_inv, self._n, out=self._ab)
        if self._hf_dt != dt:
            self._hf_dt = dt
            self._hf_scale[:, 0, 0] = (-half, dt)
        pair = np.multiply(ab, self._hf_scale, out=self._hf_pair)
        pair += _EYE_W  # H = [I - A dt / 2, -B dt / 2]; F's rows w [I + A dt, B dt]
        if self._f6_key != (tx, ty, tz, dt):
            self._f6_key = (tx, ty, tz, dt)
            self._f6_flat[_F6_VARIABLE] = (tx * dt, ty * dt, tz * dt, dt, dt, dt)  # rows mu
        # P- = F (P + G Q_df G^T) F^T = F P F^T + Q: F is the identity but in its rows
        # w and mu (R6), so only P's rows and columns R6 change.
        f6 = self._f6
        fp = f6 @ p  # rows R6 of F P, = columns R6 of P F^T (P symmetric)
        corner = fp @ f6.T
        p[_R6] = fp
        p[:, _R6] = fp.T
        corner = corner + corner.T
        corner *= 0.5
        p[_R6_BLOCK] = corner
        x = self.x  # x- = f(x)
        x[0], x[1], x[2] = w1
        x[18] = mu0 + dt * (tx * s0 + f0)
        x[19] = mu1 + dt * (ty * s1 + f1)
        x[20] = mu2 + dt * (tz * s2 + f2)

    def update(self, z: np.ndarray) -> None:
        """Correct with the gyro mean rate z (3,) rad/s over the interval just predicted;
        the first sample after a (re)start initialises the rate instead."""
        zx, zy, zz = _floats3(z)
        if not self.initialised:
            self._initialise(np.array((zx, zy, zz)))
            return
        hm = self.H
        px, py, pz = self._z_pred
        yx, yy, yz = zx - px, zy - py, zz - pz
        self.y = np.array((yx, yy, yz))  # y = z - h(x-)
        ph = self.P @ hm.T
        self.S = hm @ ph
        self.S += self.R  # S = H P- H^T + R
        self.K, (a, b, c, d, e, f, g, h, i) = self._correct(ph, self.S, (yx, yy, yz))
        # H K = (S - R) S^-1, so the mean rate z_pred + H K y = z - R S^-1 y and
        # H P+ H^T = H P- H^T - H K H P- H^T = R - R S^-1 R (R diagonal).
        r0, r1, r2 = self.R.item(0), self.R.item(4), self.R.item(8)
        rate = (zx - r0 * (a * yx + b * yy + c * yz), zy - r1 * (d * yx + e * yy + f * yz),
                zz - r2 * (g * yx + h * yy + i * yz))  # mean rate, first order in x+ - x-
        self.rate = np.array(rate)
        hph = (r0 - r0 * a * r0, r1 - r1 * e * r1, r2 - r2 * i * r2)  # diag(H P+ H^T)
        self.rate_sigma = np.array([math.sqrt(v) if v >= 0.0 else math.nan for v in hph])
        self._learn_noise((zx - rate[0], zy - rate[1], zz - rate[2]), hph)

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

    def _learn_noise(self, residual: tuple[float, float, float],
                     hph: tuple[float, float, float]) -> None:
        """Formula (11) on the posterior residual; R from it every noise_every samples."""
        self.residual_moments.add(*residual)
        a, b, c = self._hph_sum
        self._hph_sum = (a + hph[0], b + hph[1], c + hph[2])
        n = self.residual_moments.n
        if self.adapt_noise and n >= self.noise_min_samples and n % self.noise_every == 0:
            factor = paper_variance_factor(n)  # noise_variance, in floats
            d0, d1, d2 = self.residual_moments._dbar
            h0, h1, h2 = self._hph_sum
            v0, v1, v2 = d0 / factor + h0 / n, d1 / factor + h1 / n, d2 / factor + h2 / n
            if (0.0 < v0 < math.inf and 0.0 < v1 < math.inf and 0.0 < v2 < math.inf):
                self.R = np.array(((v0, 0.0, 0.0), (0.0, v1, 0.0), (0.0, 0.0, v2)))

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


def gravity_gradient_model(
    inertia: np.ndarray, q_body_eci: np.ndarray, orbit: CircularOrbit, t: float
) -> np.ndarray:
    """Modelled gravity-gradient torque (3,), N m, body frame, at time t (s) for a measured
    attitude q (x, y, z, w), body in ECI, e.g. the star tracker's: external_torque input.

    3 n^2 r x (J r) with r = R(q)^T r_eci (common.orbit's gravity_gradient_torque and
    body_from_eci, q scaled by 1/|q|^2 alike), in Python floats."""
    x, y, z, w = np.asarray(q_body_eci, dtype=float).reshape(4).tolist()
    ex, ey, ez = orbit.unit_position_eci_floats(t)
    s = 2.0 / (x * x + y * y + z * z + w * w)
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz, wx, wy, wz = s * x * y, s * x * z, s * y * z, s * w * x, s * w * y, s * w * z
    rx = (1.0 - yy - zz) * ex + (xy + wz) * ey + (xz - wy) * ez
    ry = (xy - wz) * ex + (1.0 - xx - zz) * ey + (yz + wx) * ez
    rz = (xz + wy) * ex + (yz - wx) * ey + (1.0 - xx - yy) * ez
    j00, j01, j02, j10, j11, j12, j20, j21, j22 = (
        np.asarray(inertia, dtype=float).reshape(9).tolist())
    jx = j00 * rx + j01 * ry + j02 * rz
    jy = j10 * rx + j11 * ry + j12 * rz
    jz = j20 * rx + j21 * ry + j22 * rz
    c = 3.0 * orbit.mean_motion**2
    return np.array((c * (ry * jz - rz * jy), c * (rz * jx - rx * jz), c * (rx * jy - ry * jx)))
