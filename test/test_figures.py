"""Figures: every PNG from a synthetic report, and graceful skipping of missing data."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest
from matplotlib.image import imread

from aist_selfdiag.bag.streams import Streams
from aist_selfdiag.report.figures import make_figures

DEG = math.pi / 180.0
RATE_HZ = 10.0
DURATION_S = 1500.0
SCALE_ERROR = np.array([1.5e-3, -1.0e-3, 2.5e-3])
BIAS = np.array([2.0, -3.0, 4.0]) * DEG / 3600.0  # rad/s
SIGMA = 2.8e-6  # rad/s, gyro noise per sample

ALL = [
    'fig01_rate_acquisition.png', 'fig03_mismatch_acquisition.png',
    'fig04_fog_x.png', 'fig05_fog_y.png', 'fig06_fog_z.png', 'fig07_quaternions.png',
    'fig09_scale_factor_x.png', 'fig10_scale_factor_y.png', 'fig11_scale_factor_z.png',
    'fig12_rate_scenario.png', 'fig13_mismatch_calibrated.png',
    'fig14_mismatch_denoised.png', 'allan_deviation.png',
]

PHASES = [('acquire', 0.0, 200.0), ('turns', 200.0, 700.0), ('stabilise', 700.0, 800.0),
          ('calibrate', 800.0, 1200.0), ('apply', 1200.0, DURATION_S)]
# (phase, start s, end s, slew axis index or None, sign)
SLEWS = [('turns', 220.0, 280.0, 0, 1), ('turns', 300.0, 360.0, 0, -1),
         ('turns', 380.0, 440.0, 1, 1), ('turns', 460.0, 520.0, 1, -1),
         ('turns', 540.0, 600.0, 2, 1), ('turns', 620.0, 680.0, 2, -1),
         ('calibrate', 820.0, 880.0, 2, 1), ('calibrate', 900.0, 960.0, 2, -1),
         ('apply', 1220.0, 1280.0, 2, 1)]


def _segments() -> list[dict]:
    """Hold and slew segments of the synthetic scenario, as bag.streams builds them."""
    segs = []
    for p_index, (name, a, b) in enumerate(PHASES):
        cursor, k = a, 0
        for phase, s0, s1, axis, sign in SLEWS:
            if phase != name:
                continue
            for kind, t0, t1 in (('hold', cursor, s0), ('slew', s0, s1)):
                e = np.zeros(3)
                if kind == 'slew':
                    e[axis] = 1.0
                segs.append({'t_start': t0, 't_end': t1, 'phase': name,
                             'phase_index': p_index, 'segment': kind, 'segment_index': k,
                             'axis_body': e.tolist(),
                             'angle_rad': sign * 60 * DEG if kind == 'slew' else 0.0,
                             'rate_rad_s': DEG if kind == 'slew' else 0.0})
                k += 1
            cursor = s1
        segs.append({'t_start': cursor, 't_end': b, 'phase': name, 'phase_index': p_index,
                     'segment': 'hold', 'segment_index': k, 'axis_body': [0.0, 0.0, 0.0],
                     'angle_rad': 0.0, 'rate_rad_s': 0.0})
    return segs


def _true_rate(t: np.ndarray) -> np.ndarray:
    """Body rate (N, 3) rad/s: a decaying acquisition transient, then 1 deg/s slews."""
    w = np.outer(np.exp(-t / 20.0), [0.05, -0.04, 0.03]) * DEG
    for _, s0, s1, axis, sign in SLEWS:
        ramp = np.clip(np.minimum(t - s0, s1 - t) / 10.0, 0.0, 1.0)
        w[:, axis] += sign * DEG * ramp
    return w


def _attitude(w: np.ndarray, dt: float) -> np.ndarray:
    """Body-to-inertial quaternions (N, 4), x y z w, integrated from the body rate."""
    q = np.array([0.0, 0.0, 0.0, 1.0])
    out = np.empty((w.shape[0], 4))
    for k, wk in enumerate(w):
        ang = np.linalg.norm(wk) * dt
        v = wk / np.linalg.norm(wk) * math.sin(ang / 2) if ang > 0 else np.zeros(3)
        dq = np.array([*v, math.cos(ang / 2)])
        x1, y1, z1, w1 = q
        x2, y2, z2, w2 = dq
        q = np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                      w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                      w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])
        out[k] = q
    return out


def _cal_messages() -> list:
    """Both methods' estimates every 50 s: none before the turns, then converging."""
    msgs = []
    rng = np.random.default_rng(3)
    for ts in np.arange(50.0, DURATION_S + 1.0, 50.0):
        for method in ('paper', 'lsq'):
            if ts < 250.0:
                est = sig = np.full(3, np.nan)
            else:
                sig = np.full(3, 2e-3 * 50.0 / (ts - 200.0))
                est = SCALE_ERROR + rng.standard_normal(3) * sig
            msgs.append(NS(header=NS(stamp=NS(sec=int(ts), nanosec=0)), method=method,
                           scale_factor_error=est, scale_factor_k=1.0 / (1.0 + est),
                           sigma_scale_factor_error=sig,
                           applied=method == 'lsq' and ts >= 1200.0))
    return msgs


def _allan() -> dict:
    """flight_allan's output shape: the readings' ADEV and the gyro - star-tracker MDEV."""
    n = 0.003 * DEG / 60.0  # rad/sqrt(s)
    taus = 0.1 * 2.0 ** np.arange(12)
    adev = np.vstack([n / np.sqrt(taus) + 1e-7 * k for k in (1.0, 1.2, 1.4)])
    taus_p = 0.2 * 2.0 ** np.arange(12)
    mdev = np.vstack([np.sqrt(3.0) * 2.4e-5 / taus_p ** 1.5 + n / np.sqrt(2.0 * taus_p)
                      + 1e-8 * k for k in (1.0, 1.2, 1.4)])
    return {'readings': {'taus_s': taus, 'adev': adev, 'adev_err': adev * 0.05},
            'phase': {'taus_s': taus_p, 'mdev': mdev, 'mdev_lo': mdev * 0.8,
                      'mdev_hi': mdev * 1.3, 'model': mdev},
            'arw_deg_rt_h': np.full(3, 0.003),
            'arw_interval_deg_rt_h': np.array([[0.00297, 0.00303]] * 3),
            'bias_instability_deg_h': np.array([0.02, 0.0, np.nan]),
            'bias_instability_interval_deg_h': np.array([[0.01, 0.05], [0.0, 0.03],
                                                         [np.nan, np.nan]]),
            'tau_bias_s': 409.6, 'ci': 0.95}


@pytest.fixture(scope='module')
def report() -> dict:
    """A synthetic 1,500 s report at 10 Hz with every stream figures.py reads."""
    rng = np.random.default_rng(1)
    dt = 1.0 / RATE_HZ
    t = np.arange(1, int(DURATION_S * RATE_HZ) + 1) * dt
    t_ns = np.round(t * 1e9).astype(np.int64)
    w = _true_rate(t)
    q = _attitude(w, dt)
    reading = w * (1.0 + SCALE_ERROR) + BIAS + rng.standard_normal(w.shape) * SIGMA
    st_q = q[1::2].copy()
    st_q[100:110] = 0.0  # no solution
    streams = Streams()
    streams.series = {
        '/fog/imu': (t_ns, reading),
        '/truth/angular_velocity': (t_ns, w),
        '/truth/attitude': (t_ns, q),
        '/fog/imu_calibrated': (t_ns, w + rng.standard_normal(w.shape) * SIGMA),
        '/fog/rate_filtered': (t_ns, w + rng.standard_normal(w.shape) * SIGMA * 0.1),
        '/star_tracker/attitude': (t_ns[1::2], st_q),
    }
    streams.phases = _segments()
    streams.messages = {'/calibration/result': _cal_messages()}
    post = [1200.0, DURATION_S]
    return {
        'scenario': 'synthetic', 'sim_time_s': DURATION_S,
        'truth': {'scale_factor_error': SCALE_ERROR.tolist(), 'bias_rad_s': BIAS.tolist()},
        'phases': [{'name': n, 'start_s': a, 'end_s': b} for n, a, b in PHASES],
        'segments': streams.phases,
        'mismatch_deg_s': {'raw': {'rms': [1e-3] * 3, 'window_s': [0.0, DURATION_S]},
                           'calibrated': {'rms': [1.6e-4] * 3, 'window_s': post},
                           'denoised': {'rms': [1.6e-5] * 3, 'window_s': post}},
        'noise': {'_allan': _allan(), 'allan_window_s': [0.0, 200.0]},
        '_streams': streams,
    }


def _check_pngs(paths: list[Path]) -> None:
    for p in paths:
        assert p.stat().st_size > 1000, p
        img = imread(p)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 400, (p, img.shape)


def test_every_figure_written(report, tmp_path):
    paths = make_figures(report, tmp_path / 'figures')
    assert [p.name for p in paths] == ALL
    assert sorted(p.name for p in (tmp_path / 'figures').iterdir()) == sorted(ALL)
    _check_pngs(paths)


def test_missing_data_skips_figures(report, tmp_path):
    streams = report['_streams']
    partial = Streams(series={k: v for k, v in streams.series.items()
                              if k in ('/fog/imu', '/truth/angular_velocity')},
                      phases=streams.phases)
    lean = {k: v for k, v in report.items() if k not in ('noise', 'mismatch_deg_s')}
    lean['_streams'] = partial
    paths = make_figures(lean, tmp_path / 'partial')
    assert [p.name for p in paths] == ['fig01_rate_acquisition.png',
                                       'fig03_mismatch_acquisition.png', 'fig04_fog_x.png',
                                       'fig05_fog_y.png', 'fig06_fog_z.png',
                                       'fig12_rate_scenario.png']
    _check_pngs(paths)
    assert sorted(p.name for p in (tmp_path / 'partial').iterdir()) == sorted(
        p.name for p in paths)


def test_without_phases_or_truth_of_scale(report, tmp_path):
    streams = report['_streams']
    bare = Streams(series=dict(streams.series), messages=dict(streams.messages))
    paths = make_figures({'_streams': bare, 'noise': {}}, tmp_path / 'bare')
    names = [p.name for p in paths]
    assert 'allan_deviation.png' not in names
    assert {'fig01_rate_acquisition.png', 'fig07_quaternions.png',
            'fig09_scale_factor_x.png', 'fig13_mismatch_calibrated.png'} <= set(names)
    _check_pngs(paths)


def test_empty_report_writes_nothing(tmp_path):
    assert make_figures({}, tmp_path / 'none') == []
    assert make_figures({'_streams': Streams()}, tmp_path / 'none') == []
    nan_cal = NS(header=NS(stamp=NS(sec=50, nanosec=0)), method='lsq',
                 scale_factor_error=np.full(3, np.nan),
                 sigma_scale_factor_error=np.full(3, np.nan), applied=False)
    only_nan = Streams(messages={'/calibration/result': [nan_cal]})
    assert make_figures({'_streams': only_nan}, tmp_path / 'none') == []
