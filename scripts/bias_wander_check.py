#!/usr/bin/env python3
"""The FOG bias wander at the end of each run of a Monte Carlo folder, re-drawn.

For every RUN/seed*/report.json: the run's FOG model (its drawn truth and random stream,
plant side) is run again over the scenario's length, and the Gauss-Markov part of the
bias at the end is printed beside the least-squares bias error. Their spreads say whether
a bias spread/sigma far from 1 comes from the estimator or from the wander these seeds
happened to draw.

    python scripts/bias_wander_check.py runs/mc20
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from aist_selfdiag.common.units import DEG_H  # noqa: E402
from aist_selfdiag.plant.dispersions import draw_truth  # noqa: E402
from aist_selfdiag.plant.fog import FogModel  # noqa: E402
from aist_selfdiag.plant.truth import fog_truth  # noqa: E402
from aist_selfdiag.runtime.config import RandomStream, load_params, seed_sequence  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print('usage: bias_wander_check.py RUN_FOLDER', file=sys.stderr)
        return 2
    ends, errs = [], []
    for path in sorted(Path(argv[0]).glob('seed*/report.json')):
        report = json.loads(path.read_text())
        p = load_params(sim__seed=int(report['seed']))
        p.update(draw_truth(p, report.get('knowledge')))
        fog = fog_truth(p)
        model = FogModel(fog, np.random.default_rng(seed_sequence(p, RandomStream.FOG)))
        dt = 1.0 / fog.rate_hz
        for _ in range(int(round(report['sim_time_s'] / dt))):
            model.sample(np.zeros(3), dt)
        ends.append((model.bias_now - fog.bias_rad_s) / DEG_H)
        errs.append(np.asarray(report['calibration_errors']['lsq']['bias_rad_s']['error']) / DEG_H)
    if not ends:
        print(f'bias_wander_check.py: no seed*/report.json in {argv[0]}', file=sys.stderr)
        return 2
    ends, errs = np.array(ends), np.array(errs)
    print(f'{len(ends)} runs; deg/h, per FOG')
    print('std of the wander at the end   ', np.round(ends.std(0, ddof=1), 4))
    print('std of the lsq bias error      ', np.round(errs.std(0, ddof=1), 4))
    print('correlation of the two         ', np.round([np.corrcoef(ends[:, i], errs[:, i])[0, 1]
                                                    for i in range(3)], 2))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
