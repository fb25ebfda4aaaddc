"""Where a run's time goes: each node process profiles its spin loop when asked.

With the environment variable ``AIST_SELFDIAG_PROFILE`` naming a folder, every node
process (separate or composed) runs its loop under ``cProfile``, timed by the CPU time of
the loop's thread (a wait for messages costs nothing), and writes
``FOLDER/<nodes>-<pid>.prof`` when it ends. ``shares`` reads such files and says which
source file the time was spent in. A built-in (a numpy call, a struct pack, a lock) has no
file of its own: its time goes to the files that called it, in proportion to their calls'
time, so that "the filter's numpy calls" count as the filter's; what numpy runs in
Python files of its own (np.concatenate, an array's .sum()) counts as numpy. cProfile slows
Python-heavy code by about half as much again, unevenly, so the shares are a guide and the
real-time factors of a profiled run are not figures (scripts/bench.py --profile).
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import cProfile

PROFILE_ENV = 'AIST_SELFDIAG_PROFILE'


def start(label: str) -> tuple[cProfile.Profile, Path] | None:
    """A running profile of this process and where it will go, or None when not asked."""
    folder = os.environ.get(PROFILE_ENV)
    if not folder:
        return None
    import cProfile  # here: a node that is not profiled does not load it

    path = Path(folder) / f'{label}-{os.getpid()}.prof'
    path.parent.mkdir(parents=True, exist_ok=True)
    prof = cProfile.Profile(time.thread_time)  # CPU of the loop's thread, not its waits
    prof.enable()
    return prof, path


def stop(running: tuple[cProfile.Profile, Path] | None) -> None:
    """Ends a profile from start() and writes it."""
    if running is not None:
        prof, path = running
        prof.disable()
        prof.dump_stats(str(path))


def source_group(filename: str) -> str:
    """The short name of a source file: aist_selfdiag/onboard/noise.py, rclpy, numpy, ...;
    '~' for a built-in."""
    if filename == '~' or filename.startswith('<'):
        return '~'
    name = filename.replace(os.sep, '/')
    if 'aist_selfdiag/' in name:
        return 'aist_selfdiag/' + name.rsplit('aist_selfdiag/', 1)[1]
    for marker in ('site-packages/', 'dist-packages/'):
        if marker in name:
            return name.rsplit(marker, 1)[1].split('/', 1)[0].removesuffix('.py')
    if '/lib/python3' in name:
        return 'python: ' + name.rsplit('/', 1)[1]
    return name.rsplit('/', 1)[-1]


def shares(paths: list[Path]) -> list[tuple[str, float, float]]:
    """(source file, seconds, share of the total) of the own time in the given profiles,
    largest first; built-ins' time goes to their callers' files."""
    import pstats

    stats = pstats.Stats(*[str(p) for p in paths]).stats  # type: ignore[attr-defined]
    seconds: dict[str, float] = defaultdict(float)
    for (filename, _line, _name), (_cc, _nc, tt, _ct, callers) in stats.items():
        group = source_group(filename)
        if group != '~':
            seconds[group] += tt
            continue
        by_caller = {c: v[2] for c, v in callers.items()}  # the built-in's time per caller
        total = sum(by_caller.values())
        if total <= 0.0:
            seconds['~'] += tt
            continue
        for caller, t in by_caller.items():
            seconds[source_group(caller[0])] += tt * t / total
    grand = sum(seconds.values()) or 1.0
    return sorted(((g, s, s / grand) for g, s in seconds.items()), key=lambda r: -r[1])
