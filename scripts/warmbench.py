#!/usr/bin/env python3
"""What a run costs outside its loop, started warm (a fork of a process that has its modules
loaded, as a campaign's runs are: runtime/campaign/warm.py) and cold (run_all.py, two new
interpreters), alternated seed by seed. Each run is a quick scenario with the environment
table cached and no report, as in a campaign. Prints figures; nothing here is a test.

    .venv/bin/python scripts/warmbench.py [--seeds 3,4,5,6] [--scenario quick]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from aist_selfdiag.runtime.campaign import warm  # noqa: E402


def one(mode: str, args: list[str], out: Path) -> tuple[float, float]:
    """(wall s, loop wall s) of one run."""
    t = time.monotonic()
    if mode == 'warm':
        p = warm.start_run(args, out, out / 'stdout.txt', out / 'stderr.txt', dict(os.environ))
        p.join()
        code = p.exitcode
    else:
        code = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_all.py'), *args],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    wall = time.monotonic() - t
    if code != 0:
        raise SystemExit(f'warmbench.py: the {mode} run in {out} exited with {code}')
    return wall, json.loads((out / 'logs' / 'run_context.json').read_text())['wall_time_s']


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', default='3,4,5,6')
    ap.add_argument('--scenario', default='quick')
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(',')]
    outside: dict[str, list[float]] = {'warm': [], 'cold': []}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        for k, seed in enumerate(seeds):
            for mode in ('warm', 'cold'):
                out = base / f'{mode}{seed}'
                out.mkdir()
                args = ['--scenario', a.scenario, '--seed', str(seed), '--out', str(out),
                        '--single-process', '--no-figures', '--no-progress', '--no-report',
                        '--environment-cache', str(base / 'environment_cache')]
                wall, loop = one(mode, args, out)
                first = ' (starts the forkserver: not counted)' if mode == 'warm' and k == 0 \
                    else ''
                if not first:
                    outside[mode].append(wall - loop)
                print(f'seed {seed} {mode}: wall {wall:.2f} s, loop {loop:.2f} s, outside the '
                      f'loop {wall - loop:.2f} s{first}', flush=True)
                shutil.rmtree(out / 'bag', ignore_errors=True)
    for mode, v in outside.items():
        print(f'{mode}: median outside the loop {median(v):.2f} s ({len(v)} runs)')


if __name__ == '__main__':
    main()
