#!/usr/bin/env python3
"""The least-squares estimates against the truth with the states beyond the twelve on and off.

Runs the scenario three times with the same seed (the same truth):
- 'on': the defaults (the time offset and the asymmetric scale factors estimated);
- 'off': calibrator.estimate_time_offset and calibrator.estimate_asymmetric_scale_factor
  false: the time offset held at the datasheet latency, the asymmetric factors at zero;
- 'none': off, and calibrator.time_offset_prior_from_datasheet false: the time offset held
  at zero, i.e. neither effect modelled (the twelve alone);
then prints a Markdown table per parameter: truth, each run's estimate +- 1 sigma and its
error over its own sigma (signed). From runs already made, give LABEL=DIR pairs instead
(each DIR a run's output with report.json).

    python scripts/new_states_table.py --run /tmp/states --scenario paper --seed 1
    python scripts/new_states_table.py on=/tmp/states/on off=/tmp/states/off
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUN_ALL = ROOT / 'scripts' / 'run_all.py'
DEG_H = math.pi / 180.0 / 3600.0
ARCSEC = math.pi / 180.0 / 3600.0
OFF = """\
/**:
  ros__parameters:
    calibrator.estimate_time_offset: false
    calibrator.estimate_asymmetric_scale_factor: false
"""
VARIANTS = {'on': None, 'off': OFF,
            'none': OFF + '    calibrator.time_offset_prior_from_datasheet: false\n'}
# (row label, CAL key, index path, unit divisor, truth key)
ROWS = (
    [(f'scale factor error {i + 1} (ppm)', 'scale_factor_error', (i,), 1e-6,
      'scale_factor_error') for i in range(3)]
    + [(f'bias {i + 1} (deg/h)', 'bias_rad_s', (i,), DEG_H, 'bias_rad_s') for i in range(3)]
    + [(f'{name} {i + 1} (arcsec)', 'misalignment_rad', (i, j), ARCSEC, 'misalignment_rad')
       for i in range(3) for j, name in enumerate(('alpha', 'beta'))]
    + [('time offset (ms)', 'time_offset_s', (), 1e-3, 'star_tracker_latency_s')]
    + [(f'asym SF {i + 1} (ppm)', 'asymmetric_scale_factor', (i,), 1e-6,
        'asymmetric_scale_factor') for i in range(3)]
)
TWELVE = 12


def _pick(value, index):
    for i in index:
        if value is None:
            return None
        value = value[i]
    return value


def table(runs: dict[str, dict]) -> str:
    """Markdown table of the lsq estimates of each run (label -> report) against truth."""
    first = next(iter(runs.values()))
    truth = first['truth']
    labels = list(runs)
    head = ['parameter', 'truth'] + [f'{k} estimate ±1σ' for k in labels] \
        + [f'{k} error/σ' for k in labels]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + ' --- |' * len(head)]
    worst = {k: 0.0 for k in labels}
    for n, (label, key, index, unit, true_key) in enumerate(ROWS):
        t = _pick(truth.get(true_key), index)
        d = 3 if key == 'bias_rad_s' else 2  # decimals
        cells = [label, '-' if t is None else f'{t / unit:.{d}f}']
        ratios = []
        for k in labels:
            cal = runs[k]['calibration']['lsq']
            e = _pick(cal.get(key), index)
            s = _pick(cal.get('sigma', {}).get(key), index)
            if e is None:
                cells.append('not estimated' if key in cal else '-')
                ratios.append('-')
                continue
            if s == 0.0:
                cells.append(f'{e / unit:.{d}f} (fixed)')
                ratios.append('-')
                continue
            cells.append(f'{e / unit:.{d}f} ± {s / unit:.{d}f}')
            if t is None or s is None:
                ratios.append('-')
                continue
            z = (e - t) / s
            ratios.append(f'{z:+.2f}')
            if n < TWELVE:
                worst[k] = max(worst[k], abs(z))
        lines.append('| ' + ' | '.join(cells + ratios) + ' |')
    lines.append('')
    lines.append('Largest |error|/σ of the twelve: ' + ', '.join(
        f'{k} {v:.2f}' for k, v in worst.items()) + '.')
    return '\n'.join(lines)


def effects(runs: dict[str, dict]) -> str:
    """Markdown table of what the runs flew on: the calibrated rate's largest per-turn mean
    mismatch after apply (deg/s, per axis) and the star-tracker noise the calibrator
    measured (formula (11) on its innovations) against the drawn truth."""
    labels = list(runs)
    truth = next(iter(runs.values()))['truth']
    head = ['quantity', 'truth'] + labels
    lines = ['| ' + ' | '.join(head) + ' |', '|' + ' --- |' * len(head)]
    for i, axis in enumerate('XYZ'):
        cells = [f'calibrated turn \\|mean\\| max {axis} (deg/s)', '-']
        for k in labels:
            v = runs[k].get('mismatch_deg_s', {}).get('calibrated', {}).get('turn_mean_abs_max')
            cells.append('-' if not v or v[i] is None else f'{v[i]:.2e}')
        lines.append('| ' + ' | '.join(cells) + ' |')
    for name, key in (('across', 'cross'), ('about', 'about')):
        true = truth.get(f'star_tracker_sigma_{key}_rad')
        cells = [f'star-tracker σ {name} boresight in use (arcsec)',
                 '-' if true is None else f'{true / ARCSEC:.3f}']
        for k in labels:
            v = runs[k].get('diagnostics', {}).get('star_tracker_values', {}).get(
                f'sigma_{key}_in_use_arcsec')
            cells.append('-' if v in (None, '') else f'{float(v):.3f}')
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def run_variants(out: Path, scenario: str, seed: int, knowledge: str) -> dict[str, Path]:
    """The runs of VARIANTS into out/LABEL."""
    out.mkdir(parents=True, exist_ok=True)
    dirs = {}
    for label, text in VARIANTS.items():
        dirs[label] = out / label
        extra = []
        if text is not None:
            params = out / f'states_{label}.yaml'
            params.write_text(text)
            extra = ['--params', str(params)]
        cmd = [sys.executable, str(RUN_ALL), '--scenario', scenario, '--seed', str(seed),
               '--knowledge', knowledge, '--out', str(dirs[label]), '--no-progress', *extra]
        print(f'new_states_table.py: {" ".join(cmd[1:])}', file=sys.stderr)
        proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
        if proc.returncode != 0:
            raise SystemExit(f'new_states_table.py: the {label} run failed '
                             f'(exit {proc.returncode})')
    return dirs


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('runs', nargs='*', help='LABEL=DIR of finished runs (report.json)')
    ap.add_argument('--run', type=Path, help='make the on, off and none runs into this folder')
    ap.add_argument('--scenario', default='paper')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--knowledge', default='realistic', choices=('realistic', 'ideal'))
    args = ap.parse_args(argv)
    if args.run is not None:
        dirs = run_variants(args.run, args.scenario, args.seed, args.knowledge)
    elif args.runs:
        dirs = {}
        for item in args.runs:
            label, sep, path = item.partition('=')
            if not sep:
                ap.error(f'{item}: give LABEL=DIR')
            dirs[label] = Path(path)
    else:
        ap.error('give --run DIR or LABEL=DIR pairs')
    runs = {}
    for label, d in dirs.items():
        report = d / 'report.json'
        if not report.exists():
            ap.error(f'{report}: no such file')
        runs[label] = json.loads(report.read_text())
    r = next(iter(runs.values()))
    print(f"scenario {r['scenario']}, seed {r['seed']}, knowledge {r.get('knowledge')}; "
          'least-squares estimates\n')
    print(table(runs))
    print()
    print(effects(runs))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
