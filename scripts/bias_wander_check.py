#!/usr/bin/env python3
"""The FOG bias wander of each run of a campaign, re-drawn, beside the bias errors.

For every run's report.json (CAMPAIGN/runs/run*/ or an older FOLDER/seed*/), optionally
only the seeds FIRST-LAST: the run's FOG model (its drawn truth and random stream, plant
side) is run again over the run's length, and the Gauss-Markov part of its bias, averaged
over the run and at the end, is printed beside the least-squares error of the constant
bias. The constant is fixed only to the wander's mean over the run (its standard
deviation about sigma_bi sqrt(2 tau / (T + 2 tau))), so the two spreads say whether a bias
spread/sigma far from 1 comes from the estimator or from the wander these seeds drew.

    python scripts/bias_wander_check.py runs/quick100 [FIRST-LAST]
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
    if len(argv) not in (1, 2):
        print('usage: bias_wander_check.py RUN_FOLDER [FIRST-LAST]', file=sys.stderr)
        return 2
    lo, hi = (int(x) for x in argv[1].split('-')) if len(argv) == 2 else (0, 1 << 62)
    ends, means, errs = [], [], []
    folder = Path(argv[0])
    paths = sorted(folder.glob('seed*/report.json')) + sorted(folder.glob('runs/run*/report.json'))
    for path in paths:
        report = json.loads(path.read_text())
        if not lo <= int(report['seed']) <= hi or 'calibration_errors' not in report:
            continue
        p = load_params(sim__seed=int(report['seed']))
        p.update(draw_truth(p, report.get('knowledge')))
        fog = fog_truth(p)
        model = FogModel(fog, np.random.default_rng(seed_sequence(p, RandomStream.FOG)))
        dt = 1.0 / fog.rate_hz
        total = np.zeros(3)
        n = int(round(report['sim_time_s'] / dt))
        for _ in range(n):
            model.sample(np.zeros(3), dt)
            total += model.bias_now
        ends.append((model.bias_now - fog.bias_rad_s) / DEG_H)
        means.append((total / n - fog.bias_rad_s) / DEG_H)
        errs.append(np.asarray(report['calibration_errors']['lsq']['bias_rad_s']['error']) / DEG_H)
    if not ends:
        print(f'bias_wander_check.py: no run reports in {argv[0]}', file=sys.stderr)
        return 2
    ends, means, errs = np.array(ends), np.array(means), np.array(errs)
    print(f'{len(ends)} runs; deg/h, per FOG')
    print('std of the wander at the end     ', np.round(ends.std(0, ddof=1), 4))
    print('std of its mean over the run     ', np.round(means.std(0, ddof=1), 4))
    print('std of the lsq bias error        ', np.round(errs.std(0, ddof=1), 4))
    print('correlation: error, mean wander  ', np.round(
        [np.corrcoef(means[:, i], errs[:, i])[0, 1] for i in range(3)], 2))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
