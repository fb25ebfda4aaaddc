"""Monte Carlo over seeds: the spread of each estimate against the sigma it reports."""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from aist_selfdiag.runtime.orchestrator import OneLineParser

RUN_ALL = Path(__file__).resolve().parents[2] / 'scripts' / 'run_all.py'
PARAMETERS = (
    ('scale_factor_error', 'ppm', 1e6),
    ('bias_rad_s', 'deg/h', 180.0 / np.pi * 3600.0),
    ('misalignment_rad', 'arcsec', 180.0 / np.pi * 3600.0),
)


def spread(reports: list[dict[str, Any]], method: str) -> list[dict[str, Any]]:
    """Per parameter: mean error, std of the estimates, rms reported sigma, within-3-sigma."""
    rows = []
    for key, unit, k in PARAMETERS:
        est = np.array([np.asarray(r['calibration'][method][key], float).reshape(-1)
                        for r in reports], dtype=float)
        sig = np.array([np.asarray(_nan(r['calibration'][method]['sigma'][key]), float)
                        .reshape(-1) for r in reports], dtype=float)
        truth = np.asarray(reports[0]['truth'][key], float).reshape(-1)
        err = est - truth
        names = _names(key)
        for j, name in enumerate(names):
            e, s = err[:, j], sig[:, j]
            rows.append({
                'parameter': name, 'unit': unit,
                'mean_error': float(np.mean(e) * k),
                'std': float(np.std(e, ddof=1) * k) if len(e) > 1 else float('nan'),
                'rms_sigma': float(np.sqrt(np.nanmean(s ** 2)) * k),
                'std_over_sigma': float(np.std(e, ddof=1) / np.sqrt(np.nanmean(s ** 2)))
                if len(e) > 1 else float('nan'),
                'within_3_sigma': float(np.mean(np.abs(e) <= 3 * s)),
            })
    return rows


def _nan(a):
    if isinstance(a, list):
        return [_nan(x) for x in a]
    return np.nan if a is None else a


def _names(key: str) -> list[str]:
    if key == 'misalignment_rad':
        return [f'{a}_{i}' for i in (1, 2, 3) for a in ('alpha', 'beta')]
    short = {'scale_factor_error': 'dk', 'bias_rad_s': 'b'}[key]
    return [f'{short}_{i}' for i in (1, 2, 3)]


def format_table(rows: list[dict[str, Any]], method: str, n: int) -> str:
    """The spread table of one method."""
    head = (f'{method}, {n} seeds\n'
            f"{'parameter':<10}{'unit':>8}{'mean err':>11}{'std':>10}{'rms σ':>10}"
            f"{'std/σ':>8}{'≤3σ':>7}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['parameter']:<10}{r['unit']:>8}{r['mean_error']:11.3f}"
                     f"{r['std']:10.3f}{r['rms_sigma']:10.3f}{r['std_over_sigma']:8.2f}"
                     f"{r['within_3_sigma']:7.0%}")
    return '\n'.join(lines)


def run_seed(scenario: str, seed: int, out: Path, params: str | None) -> dict[str, Any]:
    """One live run; its report."""
    cmd = [sys.executable, str(RUN_ALL), '--scenario', scenario, '--seed', str(seed),
           '--out', str(out / f'seed{seed}'), '--no-progress']
    if params:
        cmd += ['--params', params]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f'seed {seed}: {proc.stderr.strip().splitlines()[-1:]}')
    return json.loads((out / f'seed{seed}' / 'report.json').read_text())


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(prog='monte_carlo.py', description=__doc__)
    ap.add_argument('--scenario', default='quick')
    ap.add_argument('--seeds', type=int, default=10, help='number of seeds')
    ap.add_argument('--first-seed', type=int, default=1)
    ap.add_argument('--jobs', type=int, default=1, help='runs at once')
    ap.add_argument('--params', default=None)
    ap.add_argument('--out', type=Path, default=Path('runs/monte_carlo'))
    args = ap.parse_args(argv)
    if args.seeds < 2:
        print('monte_carlo.py: --seeds must be at least 2', file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    reports = []
    try:
        from tqdm import tqdm

        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = [pool.submit(run_seed, args.scenario, s, args.out, args.params)
                       for s in seeds]
            for f in tqdm(futures, desc='seeds', file=sys.stderr):
                reports.append(f.result())
    except RuntimeError as exc:
        print(f'monte_carlo.py: {exc}', file=sys.stderr)
        return 1
    summary = {}
    for method in ('lsq', 'paper'):
        if all(method in r.get('calibration', {}) for r in reports):
            rows = spread(reports, method)
            summary[method] = rows
            print(format_table(rows, method, len(reports)) + '\n')
    (args.out / 'monte_carlo.json').write_text(json.dumps(
        {'scenario': args.scenario, 'seeds': list(seeds), 'spread': summary}, indent=2))
    print(f'written: {args.out / "monte_carlo.json"}')
    return 0
