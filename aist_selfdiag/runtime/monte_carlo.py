"""Monte Carlo over seeds: the spread of each estimate against the sigma it reports.

Each seed is a live run under the realistic knowledge profile by default, so every run
draws its own truth (inertia, wheels, disturbances, instrument noise); errors are taken
against each run's own drawn truth.
"""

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
        truth = np.array([np.asarray(r['truth'][key], float).reshape(-1) for r in reports])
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


def normalised_errors(reports: list[dict[str, Any]], method: str) -> dict[str, np.ndarray]:
    """Per parameter name: error / reported sigma over the runs (NaN where not estimated)."""
    out: dict[str, np.ndarray] = {}
    for key, _unit, _k in PARAMETERS:
        est = np.array([np.asarray(_nan(r['calibration'][method][key]), float).reshape(-1)
                        for r in reports])
        sig = np.array([np.asarray(_nan(r['calibration'][method]['sigma'][key]), float)
                        .reshape(-1) for r in reports])
        truth = np.array([np.asarray(r['truth'][key], float).reshape(-1) for r in reports])
        for j, name in enumerate(_names(key)):
            out[name] = (est[:, j] - truth[:, j]) / sig[:, j]
    return out


def write_figures(reports: list[dict[str, Any]], rows: dict[str, list[dict]],
                  out: Path) -> list[Path]:
    """normalised_errors.png (histogram against N(0, 1)) and spread_over_sigma.png."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    fig = Figure(figsize=(8.0, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x = np.linspace(-4, 4, 400)
    ax.plot(x, np.exp(-0.5 * x * x) / np.sqrt(2 * np.pi), 'k-', label='N(0, 1)')
    for method, color in (('lsq', 'tab:blue'), ('paper', 'tab:orange')):
        if method not in rows:
            continue
        z = np.concatenate(list(normalised_errors(reports, method).values()))
        z = z[np.isfinite(z)]
        ax.hist(np.clip(z, -5, 5), bins=40, range=(-5, 5), density=True, alpha=0.45,
                color=color, label=f'{method}: {len(z)} errors / sigma')
    ax.set_xlabel('error / reported 1-sigma')
    ax.set_ylabel('density')
    ax.set_title(f'{len(reports)} runs: normalised errors of all twelve parameters')
    ax.legend()
    paths.append(out / 'normalised_errors.png')
    fig.savefig(paths[-1], dpi=110)
    fig = Figure(figsize=(8.0, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    names = [r['parameter'] for r in next(iter(rows.values()))]
    xi = np.arange(len(names))
    for k, (method, color) in enumerate((('lsq', 'tab:blue'), ('paper', 'tab:orange'))):
        if method in rows:
            ax.bar(xi + (k - 0.5) * 0.4, [r['std_over_sigma'] for r in rows[method]], 0.4,
                   color=color, label=method)
    ax.axhline(1.0, color='k', lw=1)
    ax.axhspan(0.7, 1.3, color='0.9', zorder=0, label='0.7-1.3')
    ax.set_xticks(xi, names, rotation=45)
    ax.set_ylabel('spread / rms reported sigma')
    ax.set_title(f'{len(reports)} runs: is each reported sigma honest?')
    ax.legend()
    fig.tight_layout()
    paths.append(out / 'spread_over_sigma.png')
    fig.savefig(paths[-1], dpi=110)
    return paths


def run_seed(scenario: str, seed: int, out: Path, params: str | None,
             knowledge: str = 'realistic') -> dict[str, Any]:
    """One live run; its report."""
    cmd = [sys.executable, str(RUN_ALL), '--scenario', scenario, '--seed', str(seed),
           '--out', str(out / f'seed{seed}'), '--no-progress', '--knowledge', knowledge]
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
    ap.add_argument('--knowledge', choices=('realistic', 'ideal'), default='realistic')
    ap.add_argument('--figures', type=Path, default=None,
                    help='also write the honesty figures into this folder')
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
            futures = [pool.submit(run_seed, args.scenario, s, args.out, args.params,
                                   args.knowledge) for s in seeds]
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
        {'scenario': args.scenario, 'knowledge': args.knowledge, 'seeds': list(seeds),
         'spread': summary}, indent=2))
    print(f'written: {args.out / "monte_carlo.json"}')
    if args.figures is not None:
        for path in write_figures(reports, summary, args.figures):
            print(f'written: {path}')
    return 0
