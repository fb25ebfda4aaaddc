"""The report of a finished live run, built in its own process.

The orchestrator holds a ROS node and its DDS participant; reading the bag, building the
report and drawing the figures after the nodes have stopped would add their memory on
top of that. It writes the run's context to ``OUT/logs/run_context.json`` and starts

    python -m aist_selfdiag.report.job OUT

which writes ``report.json``, the figures and ``report.md`` and prints the result table.
Exit 0 on success; 1 with one line on stderr if the report cannot be built. With
``run_all.py --no-report`` the orchestrator stops after the context, and the caller builds
the report: a campaign worker calls ``build_outputs`` in its own process, which keeps the
report's libraries (scipy.stats, allantools, rosbags: about a second of imports) loaded
from one run to the next.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

CONTEXT = Path('logs') / 'run_context.json'


def write_context(out: Path, context: dict[str, Any]) -> Path:
    """Store what the report needs besides the bag: params, scenario, counts, phases."""
    path = out / CONTEXT
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(context, indent=1))
    return path


def own_usage(cpu0: float) -> dict[str, float]:
    """CPU seconds since cpu0 and peak RSS (MB) of this process."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {'cpu_s': ru.ru_utime + ru.ru_stime - cpu0, 'max_rss_mb': ru.ru_maxrss / 1024.0}


def build_outputs(out: Path, process: str = 'report') -> None:
    """report.json, figures/, report.md and the table, from the bag and the run context.
    process: the name under which report.json's ``processes`` lists the CPU and peak
    memory of the process that built it."""
    from aist_selfdiag.report.run_report import (
        build_report,
        markdown,
        print_table,
        public,
    )
    from aist_selfdiag.runtime.config import num
    from aist_selfdiag.runtime.scenario import load_scenario

    cpu0 = time.process_time()
    ctx = json.loads((out / CONTEXT).read_text())
    params = ctx['params']
    scenario = load_scenario(ctx['scenario'], num(params, 'controller.default_rate_deg_s'))
    report = build_report(out / 'bag', params, ctx.get('truth', {}), scenario,
                          wall_time_s=ctx['wall_time_s'],
                          counts=ctx['counts'], phases=ctx['phases'],
                          verdicts=ctx['verdicts'])
    report['processes'] = {**ctx['processes'], process: own_usage(cpu0)}
    (out / 'report.json').write_text(json.dumps(public(report), indent=2))
    drawn = bool(ctx.get('figures', True))
    figures: list = []
    if drawn:  # matplotlib only then (half a second of imports a campaign run skips)
        from aist_selfdiag.report.figures import make_figures

        figures = make_figures(report, out / 'figures')
    (out / 'report.md').write_text(markdown(report, figures, out))
    report['processes'][process] = own_usage(cpu0)
    (out / 'report.json').write_text(json.dumps(public(report), indent=2))
    try:
        print_table(report, out, drawn)
    except BrokenPipeError:  # the reader of the table has gone (| head): the files stand
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def failure_line(exc: BaseException) -> str:
    """Why the report could not be built, in one line."""
    text = str(exc).splitlines()[0] if str(exc) else ''
    return f'report: {type(exc).__name__}: {text}'


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print('usage: python -m aist_selfdiag.report.job OUT', file=sys.stderr)
        return 2
    try:
        build_outputs(Path(args[0]))
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - one line, the run's outputs stay as they are
        print(failure_line(exc), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
