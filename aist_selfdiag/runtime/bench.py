"""Benchmarks: simulated s, wall s, real-time factor, messages/s, CPU and peak RSS per node.

Each scenario runs several times in a row (the machine is shared and noisy); the table
quotes medians. With ``--against CHECKOUT`` each run alternates with one of another
checkout of the project (its own scripts/run_all.py and .venv), back to back, so that the
ratio of the two holds even when the load on the machine changes. Nothing here is a test:
it prints figures.
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from aist_selfdiag.runtime.orchestrator import OneLineParser
from aist_selfdiag.runtime.profiling import PROFILE_ENV, shares

ROOT = Path(__file__).resolve().parents[2]
RUN_ALL = ROOT / 'scripts' / 'run_all.py'
HIGH_RATE_TOPICS = ('--imu-topic', '/imu/data', '--attitude-topic', '/st/attitude')


def checkout_command(root: Path | None) -> tuple[list[str], dict[str, str] | None, Path]:
    """The command that starts run_all.py of a checkout (None: this one), its environment
    and its working directory: another checkout runs with its own .venv, in its own folder
    (the node processes, ``python -m aist_selfdiag...``, import from there)."""
    if root is None:
        return [sys.executable, str(RUN_ALL)], None, ROOT
    python = root / '.venv' / 'bin' / 'python'
    if not python.exists():
        raise RuntimeError(f'{root}: no .venv (run make venv there)')
    # Its venv bootstraps the ROS libraries itself, once per process tree (see Makefile),
    # and must not find this venv's (its messages may differ) on the library path.
    env = {k: v for k, v in os.environ.items()
           if k not in ('_ROS_WHEELS_BOOTSTRAP_COMPLETE', PROFILE_ENV)}
    ours = os.path.realpath(sys.prefix) + os.sep
    keep = [d for d in env.get('LD_LIBRARY_PATH', '').split(os.pathsep)
            if d and not os.path.realpath(d).startswith(ours)]
    env['LD_LIBRARY_PATH'] = os.pathsep.join(keep)
    return [str(python), str(root / 'scripts' / 'run_all.py')], env, root


def run_once(scenario: str, seed: int, out: Path, extra: tuple[str, ...] = (),
             root: Path | None = None) -> dict[str, Any]:
    """One live run (of the checkout at root, default this one); the figures bench
    reports, from its report.json."""
    cmd, env, cwd = checkout_command(root)
    proc = subprocess.run([*cmd, '--scenario', scenario, '--seed',
                           str(seed), '--out', str(out), '--no-progress', *extra],
                          capture_output=True, text=True, env=env, cwd=cwd)
    if proc.returncode != 0:
        raise RuntimeError(f'{scenario}: {proc.stderr.strip().splitlines()[-1:]}')
    r = json.loads((out / 'report.json').read_text())
    msgs = sum(r['messages'].values())
    return {
        'sim_s': r['sim_time_s'], 'wall_s': r['wall_time_s'],
        'rtf': r['real_time_factor'], 'messages': msgs,
        'messages_per_s': msgs / r['wall_time_s'],
        'processes': r.get('processes', {}),
    }


def write_high_rate_bag(path: Path, seed: int) -> Path:
    """The high-rate replay case: 3,200 s of a 100 Hz gyro and a 2 Hz star tracker with
    three 40 s star-tracker gaps and five NaN samples, written with rosbags as another
    tool would (topics HIGH_RATE_TOPICS), by the test suite's bag factory."""
    sys.path.insert(0, str(ROOT / 'test'))
    import bag_factory

    bag_factory.write_high_rate_bag(path, seed=seed)
    return path


def replay_once(bag: Path, out: Path, extra: tuple[str, ...] = (),
                root: Path | None = None) -> dict[str, Any]:
    """One replay of a bag (by the checkout at root, default this one); its figures, from
    calibration.json."""
    cmd, env, cwd = checkout_command(root)
    proc = subprocess.run([*cmd, '--replay', str(bag), '--out',
                           str(out), '--no-progress', *extra], capture_output=True, text=True,
                          env=env, cwd=cwd)
    if proc.returncode != 0:
        raise RuntimeError(f'replay: {proc.stderr.strip().splitlines()[-1:]}')
    doc = json.loads((out / 'calibration.json').read_text())
    msgs = sum(doc['bag']['samples'].values())
    span = doc['real_time_factor'] * doc['wall_time_s']
    return {'sim_s': span, 'wall_s': doc['wall_time_s'], 'rtf': doc['real_time_factor'],
            'messages': msgs, 'messages_per_s': msgs / doc['wall_time_s'],
            'processes': doc.get('processes', {})}


def campaign_throughput(scenario: str, runs: int, first_seed: int, jobs: int | None,
                        tmp: Path) -> dict[str, Any]:
    """The same seeds back to back (run_all.py --single-process --no-figures, as a campaign
    runs them, one after the other) and
    as one campaign (scripts/monte_carlo.py on its local cluster, start-up and products
    included): simulated seconds per wall second of each, and their ratio."""
    seeds = range(first_seed, first_seed + runs)
    t0 = time.monotonic()
    sim = sum(run_once(scenario, s, tmp / f'back_to_back{s}',
                       ('--single-process', '--knowledge', 'realistic', '--no-figures'))['sim_s']
              for s in seeds)
    wall_b2b = time.monotonic() - t0
    cmd = [sys.executable, str(ROOT / 'scripts' / 'monte_carlo.py'), '--scenario', scenario,
           '--seeds', str(runs), '--first-seed', str(first_seed), '--out', str(tmp / 'campaign'),
           '--no-progress'] + (['--jobs', str(jobs)] if jobs else [])
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall_c = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f'campaign: {proc.stderr.strip().splitlines()[-1:]}')
    doc = json.loads((tmp / 'campaign' / 'campaign.json').read_text())
    sim_c = sum(r['sim_s'] for r in doc['runs'])
    return {'scenario': scenario, 'runs': runs, 'workers': jobs or len(os.sched_getaffinity(0)),
            'back_to_back': {'sim_s': sim, 'wall_s': wall_b2b, 'sim_per_wall': sim / wall_b2b},
            'campaign': {'sim_s': sim_c, 'wall_s': wall_c, 'sim_per_wall': sim_c / wall_c},
            'ratio': (sim_c / wall_c) / (sim / wall_b2b)}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over runs, per quantity and per node."""
    med = {k: statistics.median(r[k] for r in runs)
           for k in ('sim_s', 'wall_s', 'rtf', 'messages', 'messages_per_s')}
    nodes = sorted({n for r in runs for n in r['processes']})
    med['nodes'] = {}
    for n in nodes:
        per = [r['processes'][n] for r in runs if r['processes'].get(n)]
        med['nodes'][n] = {q: statistics.median(p[q] for p in per)
                           for q in ('cpu_s', 'max_rss_mb')}
        if all('start_cpu_s' in p for p in per):
            med['nodes'][n]['loop_cpu_s'] = statistics.median(p['cpu_s'] - p['start_cpu_s']
                                                              for p in per)
    med['loop_cpu_s'] = sum(v.get('loop_cpu_s', 0.0) for v in med['nodes'].values())
    med['runs'] = len(runs)
    med['rtf_all'] = [r['rtf'] for r in runs]
    return med


def comparison(name: str, ours: list[dict[str, Any]], theirs: list[dict[str, Any]],
               against: Path) -> dict[str, Any]:
    """Medians of runs alternated with another checkout's, and their ratios: of the
    medians, and the median of the ratios of the runs made back to back."""
    def loop_cpu(r: dict[str, Any]) -> float | None:
        parts = [p['cpu_s'] - p['start_cpu_s'] for p in r['processes'].values()
                 if p and 'start_cpu_s' in p]
        return sum(parts) if parts else None

    out: dict[str, Any] = {'against': str(against), 'runs': len(ours)}
    for key, fn in (('rtf', lambda r: r['rtf']),
                    ('rtf_per_loop_cpu', lambda r: r['sim_s'] / loop_cpu(r)
                     if loop_cpu(r) else None)):
        a = [fn(r) for r in ours]
        b = [fn(r) for r in theirs]
        if None in a or None in b:
            continue
        out[key] = {'this': a, 'against': b, 'median_this': statistics.median(a),
                    'median_against': statistics.median(b),
                    'ratio_of_medians': statistics.median(a) / statistics.median(b),
                    'median_ratio': statistics.median(x / y for x, y in zip(a, b))}
    lines = [f'{name}: this checkout against {against}, {len(ours)} runs each, alternated']
    for key, label in (('rtf', 'real-time factor'),
                       ('rtf_per_loop_cpu', 'sim s per node-loop CPU s')):
        if key in out:
            c = out[key]
            lines.append(f"  {label:<27} this {c['median_this']:7.0f} "
                         f"(runs {', '.join(f'{x:.0f}' for x in c['this'])}), against "
                         f"{c['median_against']:7.0f} "
                         f"(runs {', '.join(f'{x:.0f}' for x in c['against'])}); ratio of "
                         f"medians {c['ratio_of_medians']:.2f}, median ratio "
                         f"{c['median_ratio']:.2f}")
    out['text'] = '\n'.join(lines)
    return out


def table(name: str, s: dict[str, Any]) -> str:
    lines = [f"{name}: median of {s['runs']} runs — {s['sim_s']:.0f} sim s in "
             f"{s['wall_s']:.1f} wall s, real-time factor {s['rtf']:.0f}x "
             f"(runs: {', '.join(f'{x:.0f}' for x in s['rtf_all'])}), "
             f"{s['messages_per_s']:.0f} recorded messages/s",
             f"  {'process':<22}{'CPU s':>9}{'of it start-up':>16}"
             f"{'loop CPU s per 1000 sim s':>27}{'peak RSS MB':>13}"]
    for n, v in s['nodes'].items():
        loop = v.get('loop_cpu_s')
        start = f"{v['cpu_s'] - loop:16.1f}" if loop is not None else f"{'-':>16}"
        per = f'{loop / s["sim_s"] * 1000:27.2f}' if loop is not None else f"{'-':>27}"
        lines.append(f"  {n:<22}{v['cpu_s']:9.1f}{start}{per}{v['max_rss_mb']:13.0f}")
    if s['loop_cpu_s']:
        lines.append(f"  {'all nodes':<22}{'':>25}"
                     f"{s['loop_cpu_s'] / s['sim_s'] * 1000:27.2f}")
    return '\n'.join(lines)


def profiled(root: Path, name: str, single_process: bool) -> Path:
    """The folder of one scenario's (or the replay's) profiles under bench --profile DIR."""
    return root / (name + ('_single_process' if single_process else ''))


@contextlib.contextmanager
def profiling_to(root: Path | None, name: str, single_process: bool):
    """Within: this checkout's node processes profile their loops (nothing if root is None)."""
    if root is None:
        yield
        return
    os.environ[PROFILE_ENV] = str(profiled(root, name, single_process))
    try:
        yield
    finally:
        os.environ.pop(PROFILE_ENV, None)


def profile_table(folder: Path, top: int = 12) -> str:
    """Where each process's loop spent its time (the profiles bench --profile asked the
    node processes for, runtime/profiling.py): its largest source files."""
    by_process: dict[str, list[Path]] = {}
    for path in sorted(folder.glob('*.prof')):
        by_process.setdefault(path.stem.rsplit('-', 1)[0], []).append(path)
    lines = [f'profile ({folder}): share of each process\'s loop time by source file; '
             'built-ins count for their callers']
    for process, paths in by_process.items():
        rows = shares(paths)
        total = sum(r[1] for r in rows)
        lines.append(f'  {process} ({len(paths)} run(s), {total:.1f} s profiled)')
        lines += [f'    {share:6.1%}  {group}' for group, _s, share in rows[:top]]
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(prog='bench.py', description=__doc__)
    ap.add_argument('--scenarios', default='quick,paper', help='comma-separated')
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--json', type=Path, default=None, help='also write the figures here')
    ap.add_argument('--replay', action='store_true',
                    help='replay the paper scenario\'s bag (recorded first unless --bag)')
    ap.add_argument('--bag', type=Path, default=None, help='with --replay: the bag to replay')
    ap.add_argument('--high-rate', action='store_true',
                    help='with --replay: write and replay a 3,200 s bag with a 100 Hz gyro, a '
                         '2 Hz star tracker, three 40 s star-tracker gaps and NaN samples')
    ap.add_argument('--single-process', action='store_true',
                    help='run the nodes in one process (run_all.py --single-process)')
    ap.add_argument('--against', type=Path, default=None, metavar='CHECKOUT',
                    help='alternate every run with one of this other checkout of the project '
                         '(e.g. the previous main) and print the ratios')
    ap.add_argument('--campaign', type=int, default=None, metavar='N',
                    help='campaign throughput: N seeds of the first scenario back to back, '
                         'then as one campaign (monte_carlo.py, one worker per core)')
    ap.add_argument('--profile', type=Path, default=None, metavar='DIR',
                    help='profile the loop of every node process of this checkout\'s runs '
                         '(cProfile, into DIR) and print where the time went; the '
                         'profiled runs\' figures are slower and are not figures')
    args = ap.parse_args(argv)
    if args.profile is not None:
        args.profile = args.profile.resolve()
    if args.against is not None:
        args.against = args.against.resolve()
    if args.campaign is not None:
        name = args.scenarios.split(',')[0]
        with tempfile.TemporaryDirectory(prefix='aist_bench_') as tmp:
            r = campaign_throughput(name, args.campaign, args.seed, None, Path(tmp))
        b, c = r['back_to_back'], r['campaign']
        print(f"campaign throughput, {name} x {r['runs']}: back to back {b['sim_per_wall']:.1f} "
              f"sim s per wall s ({b['wall_s']:.1f} wall s), campaign on {r['workers']} "
              f"workers {c['sim_per_wall']:.1f} ({c['wall_s']:.1f} wall s): "
              f"{r['ratio']:.2f}x", flush=True)
        print(json.dumps(r, indent=2))
        if args.json:
            args.json.write_text(json.dumps(r, indent=2))
        return 0
    extra = ('--single-process',) if args.single_process else ()
    mode = ' (single process)' if args.single_process else ''
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix='aist_bench_') as tmp:
        if args.replay:
            bag = args.bag.resolve() if args.bag else None  # the runs start in their checkout
            topics: tuple[str, ...] = ()
            if args.high_rate:
                print('writing the high-rate bag for the replay ...', file=sys.stderr)
                bag = write_high_rate_bag(Path(tmp) / 'high_rate', args.seed)
                topics = HIGH_RATE_TOPICS
            elif bag is None:
                print('recording the paper scenario for the replay ...', file=sys.stderr)
                run_once('paper', args.seed, Path(tmp) / 'paper_for_replay')
                bag = Path(tmp) / 'paper_for_replay' / 'bag'
            runs, other = [], []
            for i in range(args.runs):
                if args.against:
                    other.append(replay_once(bag, Path(tmp) / f'against_replay{i}',
                                             extra + topics, args.against))
                    print(f'replay run {i + 1} against: RTF {other[-1]["rtf"]:.0f}x',
                          file=sys.stderr)
                with profiling_to(args.profile, 'replay', args.single_process):
                    runs.append(replay_once(bag, Path(tmp) / f'replay{i}', extra + topics))
                print(f'replay run {i + 1}: RTF {runs[-1]["rtf"]:.0f}x', file=sys.stderr)
            results['replay'] = summarise(runs)
            print(table(f'replay of {bag}{mode}', results['replay']), flush=True)
            if args.profile:
                print(profile_table(profiled(args.profile, 'replay', args.single_process)),
                      flush=True)
            if args.against:
                results['replay']['comparison'] = comparison('replay' + mode, runs, other,
                                                             args.against)
                print(results['replay']['comparison']['text'], flush=True)
            args.scenarios = ''
        for name in filter(None, args.scenarios.split(',')):
            runs, other = [], []
            for i in range(args.runs):
                if args.against:
                    other.append(run_once(name, args.seed, Path(tmp) / f'against_{name}{i}',
                                          extra, args.against))
                    print(f'{name} run {i + 1} against: RTF {other[-1]["rtf"]:.0f}x',
                          file=sys.stderr)
                with profiling_to(args.profile, name, args.single_process):
                    runs.append(run_once(name, args.seed, Path(tmp) / f'{name}{i}', extra))
                print(f'{name} run {i + 1}: RTF {runs[-1]["rtf"]:.0f}x', file=sys.stderr)
            results[name] = summarise(runs)
            print(table(name + mode, results[name]), flush=True)
            if args.profile:
                print(profile_table(profiled(args.profile, name, args.single_process)),
                      flush=True)
            if args.against:
                results[name]['comparison'] = comparison(name + mode, runs, other,
                                                         args.against)
                print(results[name]['comparison']['text'], flush=True)
    if len(results) >= 2:
        names = list(results)
        a, b = results[names[0]], results[names[-1]]
        print(f'\ngrowth with length, {names[0]} -> {names[-1]} '
              '(per 1000 sim s; linear growth gives a ratio of 1):')
        for what in ('wall_s', 'loop_cpu_s'):
            if a.get(what) and b.get(what):
                pa, pb = a[what] / a['sim_s'] * 1000, b[what] / b['sim_s'] * 1000
                label = 'wall s' if what == 'wall_s' else 'node CPU s (loop)'
                print(f'  {label:<20}{pa:8.2f} {pb:8.2f}   ratio {pb / pa:.2f}')
    print(json.dumps(results, indent=2))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0
