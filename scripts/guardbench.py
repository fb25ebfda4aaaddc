#!/usr/bin/env python3
"""Both estimators behind the fault guard, fed a recorded bag's samples in stamp order, as
the calibrator node feeds them (no ROS, no fault checks, no outputs): the wall time of the
feed, best of --repeat.

On a shared machine the wall time varies by tens of per cent from one hour to the next;
the instruction count does not. Under callgrind, with --repeat 1, the count of the feed is
that of N samples less that of 0 (the start-up):

    _ROS_WHEELS_BOOTSTRAP_COMPLETE=1 valgrind --tool=callgrind \\
        .venv/bin/python scripts/guardbench.py BAG --samples N --repeat 1

(the variable keeps the venv's interpreter from starting itself again, which valgrind would
not follow). Nothing here is a test: it prints figures.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from aist_selfdiag.bag.input import (  # noqa: E402
    DEFAULT_ATTITUDE_TOPIC,
    DEFAULT_IMU_TOPIC,
    open_bag,
)
from aist_selfdiag.onboard.calibration import LsqCalibrator, PaperCalibrator  # noqa: E402
from aist_selfdiag.onboard.faults import EstimatorGuard  # noqa: E402
from aist_selfdiag.onboard.nominal import (  # noqa: E402
    lsq_options,
    nominal_fog,
    nominal_star_tracker,
)
from aist_selfdiag.runtime.config import load_params  # noqa: E402


def guarded(p: dict) -> EstimatorGuard:
    """The calibrator's two estimators behind its guard, on the nominal parameters."""
    fog, st = nominal_fog(p), nominal_star_tracker(p)
    lsq = LsqCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                        fog.bias_correlation_time_s, st.sigma_cross_rad, st.sigma_about_rad,
                        st.boresight_body, **lsq_options(p))
    paper = PaperCalibrator(fog.nominal_axes, fog.arw_rad_rt_s, fog.bias_instability_rad_s,
                            st.sigma_cross_rad, st.sigma_about_rad, st.boresight_body)
    return EstimatorGuard({'lsq': lsq, 'paper': paper}, 60.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', type=Path)
    ap.add_argument('--samples', type=int, default=None, help='the first N (default all)')
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--imu-topic', default=DEFAULT_IMU_TOPIC)
    ap.add_argument('--attitude-topic', default=DEFAULT_ATTITUDE_TOPIC)
    args = ap.parse_args()
    bag = open_bag(args.bag)
    events = [ev[:3] for ev in bag.samples(args.imu_topic, args.attitude_topic, None)]
    events = events[:args.samples] if args.samples is not None else events
    dt = bag.periods_ns()[0] * 1e-9
    p = load_params()
    best = float('inf')
    for _ in range(args.repeat):
        guard = guarded(p)
        t0 = time.perf_counter()
        for kind, t, x in events:
            if kind == 'gyro':
                guard.call(t, 'add_gyro', t, x, dt)
            else:
                guard.call(t, 'add_star_tracker', t, x)
        best = min(best, time.perf_counter() - t0)
    est = guard['lsq'].estimate()
    print(f'{len(events)} samples of {args.bag}: best of {args.repeat} feeds {best:.3f} s '
          f'({best / max(len(events), 1) * 1e6:.2f} us a sample); least squares '
          f'{est.intervals} updates, scale factor errors {est.scale_factor_error}')


if __name__ == '__main__':
    main()
