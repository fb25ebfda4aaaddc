#!/usr/bin/env python3
"""Interrupt runs at random moments and check every bag the way an indexed reader reads it.

Each trial starts `run_all.py --scenario SCENARIO` (its own output directory and, through
the orchestrator's DomainLease, its own ROS_DOMAIN_ID), waits until the recorder has
opened the bag, then a random time (up to --max-delay wall s), and sends
SIGINT or SIGTERM, either to every process of the run at once, as a terminal's Ctrl-C
does (the orchestrator and each node, by PID), or to the orchestrator alone, as `kill`
does. Then it checks: the exit code (130/143, or 0 if the run had finished), one line on
stderr and no traceback, no process of the run left, and the bag: every MCAP file passes
aist_selfdiag.bag.index_check (each chunk's message index against the chunk, counts
against the statistics), and rosbags reads every message the summary counts. Seeded: the
same --seed gives the same moments, signals and targets. Prints one line per trial and a
summary; exit 0 if every trial passed. Not a test: it takes minutes.

    python scripts/interrupt_check.py --trials 20 --seed 1 --scenario quick
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from aist_selfdiag.bag.index_check import check_bag  # noqa: E402
from aist_selfdiag.runtime.orchestrator import OneLineParser  # noqa: E402

RUN_ALL = ROOT / 'scripts' / 'run_all.py'
SIGNALS = {signal.SIGINT: 130, signal.SIGTERM: 143}


def children(pid: int) -> list[int]:
    """PIDs whose parent is pid (from /proc)."""
    out = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                stat = (d / 'stat').read_text()
            except OSError:
                continue
            if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def readable(bag: Path) -> tuple[int, int]:
    """(messages the bag's summary counts, messages rosbags reads)."""
    from rosbags.highlevel import AnyReader

    from aist_selfdiag.bag.types import typestore

    with AnyReader([bag], default_typestore=typestore()) as reader:
        counted = sum(c.msgcount for c in reader.connections)
        return counted, sum(1 for _ in reader.messages())


def trial(i: int, rng: random.Random, scenario: str, max_delay_s: float,
          tmp: Path, from_start: bool = False) -> tuple[bool, str]:
    """One interrupted run; (passed, one line)."""
    sig = rng.choice(list(SIGNALS))
    to_all = rng.random() < 0.75
    delay = rng.uniform(0.0, max_delay_s)
    out = tmp / f'trial{i:02d}'
    proc = subprocess.Popen([sys.executable, str(RUN_ALL), '--no-progress', '--scenario',
                             scenario, '--seed', str(i + 1), '--out', str(out)], cwd=ROOT,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    kids: set[int] = set()
    t_start = time.monotonic() + 120.0  # give up waiting for the recording after this
    while not from_start and time.monotonic() < t_start and proc.poll() is None \
            and not list((out / 'bag').glob('*.mcap')):
        kids.update(children(proc.pid))
        time.sleep(0.05)
    t_end = time.monotonic() + delay
    while time.monotonic() < t_end and proc.poll() is None:
        kids.update(children(proc.pid))
        time.sleep(0.05)
    what = f'trial {i + 1:2d}: {signal.Signals(sig).name} {delay:5.1f} s into the ' + \
        ('run' if from_start else 'recording') + ' to ' + \
        ('every process' if to_all else 'the orchestrator')
    if proc.poll() is None:
        kids.update(children(proc.pid))
        targets = [proc.pid] + (sorted(kids) if to_all else [])
        for pid in targets:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return False, f'{what}: the run did not end within 120 s'
    problems = []
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if proc.returncode not in (0, SIGNALS[sig]):
        problems.append(f'exit {proc.returncode} ({lines[-1] if lines else "no message"})')
    if proc.returncode != 0 and len(lines) != 1 or 'Traceback' in err:
        problems.append(f'stderr: {lines[-1] if lines else "(empty)"} ({len(lines)} lines)')
    time.sleep(0.5)
    left = [k for k in kids if alive(k)]
    if left:
        problems.append(f'processes left: {left}')
    bag = out / 'bag'
    counts = 'no bag'
    if bag.exists():
        reports = check_bag(bag)
        for r in reports:
            if not r.ok:
                problems.append(r.line())
        try:
            counted, read = readable(bag)
            counts = f'{read} messages'
            if counted != read:
                problems.append(f'summary counts {counted} messages, {read} can be read')
        except Exception as exc:  # noqa: BLE001 - any reader failure is a finding
            problems.append(f'rosbags cannot read it: {str(exc).splitlines()[0]}')
    state = 'finished' if proc.returncode == 0 else f'exit {proc.returncode}'
    if problems:
        return False, f'{what}: {state}, {counts}: FAILED: ' + '; '.join(problems)
    return True, f'{what}: {state}, {counts}, bag indexed and readable'


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(prog='interrupt_check.py', description=__doc__.split('\n')[0])
    ap.add_argument('--trials', type=int, default=20)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--scenario', default='quick', help='quick or paper')
    ap.add_argument('--max-delay', type=float, default=15.0,
                    help='latest moment of the signal, wall s after the recording began')
    ap.add_argument('--from-start', action='store_true',
                    help='count the moment from the launch (start-up included), not from '
                         'the recording\'s start')
    ap.add_argument('--keep', type=Path, default=None, help='keep the runs here')
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    passed = 0
    with tempfile.TemporaryDirectory(prefix='aist_interrupt_') as tmp:
        where = args.keep or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        for i in range(args.trials):
            ok, line = trial(i, rng, args.scenario, args.max_delay, where, args.from_start)
            passed += ok
            print(line, flush=True)
    print(f'{passed} of {args.trials} trials passed')
    return 0 if passed == args.trials else 1


if __name__ == '__main__':
    sys.exit(main())
