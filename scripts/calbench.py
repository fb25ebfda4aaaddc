#!/usr/bin/env python3
"""The calibrator's estimator pipeline without ROS: CPU per gyro sample, one by one and in
blocks.

Runs the fault checks, the noise meter, both estimators behind the fault guard, the channel
monitor and the segment detector over a synthetic 100 Hz gyro / 2 Hz star-tracker run, as
the calibrator node feeds them: each gyro sample in turn (live), or the samples between
two star-tracker samples as blocks (replay, with every diagnostics, result or status time
and every segment opening or closing taken alone, as the node does). Prints the process
CPU time per gyro sample of each and the largest relative difference of the estimates.
Nothing here is a test: it prints figures.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.onboard.calibration import (  # noqa: E402
    LsqCalibrator,
    PaperCalibrator,
    SegmentDetector,
)
from aist_selfdiag.onboard.diagnosis import ChannelMonitor  # noqa: E402
from aist_selfdiag.onboard.faults import EstimatorGuard, FaultDetector  # noqa: E402
from aist_selfdiag.onboard.noise_levels import GyroNoiseMeter  # noqa: E402
from aist_selfdiag.plant.fog import datasheet_defaults  # noqa: E402
from aist_selfdiag.plant.star_tracker import StarTrackerParams  # noqa: E402
from aist_selfdiag.plant.synthetic import interleave, out_and_back_plan, synthetic_run  # noqa: E402

DUE_NS = 5_000_000_000  # the node's status period: a row taken alone this often


class Pipeline:
    """What the calibrator node runs per sample, without the node."""

    def __init__(self, fog, st, dt: float) -> None:
        self.dt = dt
        lsq = LsqCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                            fog.bias_correlation_time_s, st.sigma_cross_rad,
                            st.sigma_about_rad, st.boresight_body)
        paper = PaperCalibrator(fog.nominal_axes, fog.arw_rad_rt_s,
                                fog.bias_instability_rad_s, st.sigma_cross_rad,
                                st.sigma_about_rad, st.boresight_body)
        self.guard = EstimatorGuard({'lsq': lsq, 'paper': paper}, 60.0)
        sigma = fog.arw_rad_rt_s / np.sqrt(dt)
        self.faults = FaultDetector(fog.nominal_axes, sigma, dt)
        self.monitor = ChannelMonitor(fog.nominal_axes, sigma)
        self.meter = GyroNoiseMeter(dt)
        self.now = 0
        self.detector = SegmentDetector(
            fog.nominal_axes,
            on_open=lambda k, t0: self.guard.call(self.now, 'open_segment', k, t0),
            on_segment=lambda *a: self.guard.call(self.now, 'add_segment', *a))
        self.g_inv = np.eye(3)
        self.bias = np.zeros(3)
        self.next_due = 0

    def gyro(self, t: int, y: np.ndarray) -> None:
        self.now = t
        self.faults.add_gyro(t, y)
        self.meter.add(y)
        self.guard.call(t, 'add_gyro', t, y, self.dt)
        self.monitor.add_gyro(t, self.g_inv @ (y - self.bias), self.dt)
        self.detector.add_gyro(t, y, self.dt)
        if t >= self.next_due:
            self.next_due = (t // DUE_NS + 1) * DUE_NS

    def gyros(self, ts: np.ndarray, ys: np.ndarray) -> None:
        i, n = 0, len(ts)
        while i < n:
            k = max(i, int(np.searchsorted(ts, self.next_due)))
            if k > i:
                k = i + self.detector.quiet_rows(ts[i:k], ys[i:k])
            if k == i:
                self.gyro(int(ts[i]), ys[i])
                i += 1
                continue
            taken, _ = self.faults.add_gyros(ts[i:k], ys[i:k])
            t, y = ts[i:i + taken], ys[i:i + taken]
            self.now = int(t[-1])
            self.meter.add_many(y)
            self.guard.call(int(t[0]), 'add_gyros', t, y, self.dt)
            body = np.matmul(self.g_inv, (y - self.bias)[:, :, None])[:, :, 0]
            self.monitor.add_gyros(t, body, self.dt)
            self.detector.take_quiet(t, y, self.dt)
            i += taken

    def star(self, t: int, q: np.ndarray) -> None:
        self.now = t
        self.faults.add_star_tracker(t, q)
        self.guard.call(t, 'add_star_tracker', t, q)
        self.detector.add_star_tracker(t, q)
        self.monitor.add_star_tracker(t, q)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=3, help='runs of each form (median)')
    ap.add_argument('--profile', choices=('rows', 'blocks'), help='cProfile one form')
    args = ap.parse_args()
    fog = replace(datasheet_defaults(), rate_hz=100.0)
    st = StarTrackerParams()
    run = synthetic_run(1, fog, st, gyro_hz=100.0, st_hz=2.0,
                        plan=out_and_back_plan(60, 1.0, 0.5, 20.0), hold0_s=60)
    items = list(interleave(run))
    dt = run['dt_s']
    n_gyro = sum(1 for it in items if it[0] == 'gyro')

    def rows() -> Pipeline:
        p = Pipeline(fog, st, dt)
        for it in items:
            if it[0] == 'gyro':
                p.gyro(it[1], it[2])
            else:
                p.star(it[1], it[2])
        return p

    def blocks() -> Pipeline:
        p = Pipeline(fog, st, dt)
        buf: list = []
        for it in items:
            if it[0] == 'gyro':
                buf.append(it)
                continue
            if buf:
                p.gyros(np.array([b[1] for b in buf]), np.array([b[2] for b in buf]))
                buf = []
            p.star(it[1], it[2])
        if buf:
            p.gyros(np.array([b[1] for b in buf]), np.array([b[2] for b in buf]))
        return p

    if args.profile:
        import cProfile
        import pstats
        cProfile.runctx(f'{args.profile}()', globals(), locals(), '/tmp/calbench.prof')
        pstats.Stats('/tmp/calbench.prof').sort_stats('tottime').print_stats(20)
        return 0
    out = {}
    for name, fn in (('one by one', rows), ('blocks', blocks)):
        times = []
        for _ in range(args.repeat):
            t0 = time.process_time()
            p = fn()
            times.append(time.process_time() - t0)
        out[name] = p
        print(f'{name:>10}: {np.median(times) / n_gyro * 1e6:6.2f} us per gyro sample '
              f'({n_gyro} samples, median of {args.repeat})')
    worst = 0.0
    for method in ('lsq', 'paper'):
        a, b = out['one by one'].guard[method].estimate(), out['blocks'].guard[method].estimate()
        for key in ('scale_factor_error', 'bias_rad_s', 'misalignment_rad',
                    'sigma_scale_factor_error', 'sigma_bias_rad_s', 'sigma_misalignment_rad'):
            x, y = np.asarray(getattr(a, key), float), np.asarray(getattr(b, key), float)
            ok = np.isfinite(x)
            rel = np.abs(x[ok] - y[ok]) / np.maximum(np.abs(x[ok]), 1e-300)
            worst = max(worst, float(rel.max(initial=0.0)))
    print(f'largest relative difference of the estimates: {worst:.3g}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
