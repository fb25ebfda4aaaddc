"""The orchestrator: starts the graph, sequences it, and reports.

It holds no model. Live, it starts every node in its own process on a private DDS domain,
waits until each node says its topics are matched, then for each scenario phase sends the
maneuver plan and lets the simulation run up to the phase's end; at the end it checks that
the bag holds every message the nodes published, stops the nodes and writes the report.
In replay it checks the bag, starts the player and the calibrator alone, lets the player
run to the end of the bag and writes calibration.json.

This module is the command line (parse_args, main, the partial report of a failed run);
the runs are in live_run and replay_run, their graph session in session, progress in progress.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any, NoReturn

from aist_selfdiag.runtime.config import ConfigError
from aist_selfdiag.runtime.knowledge import PROFILES
from aist_selfdiag.runtime.live_run import LiveRun
from aist_selfdiag.runtime.processes import DomainLease
from aist_selfdiag.runtime.replay_run import ReplayRun
from aist_selfdiag.runtime.session import EXTERNAL_WAIT_S, Interrupted, RunFailed, _Deferral

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors (unknown option, bad value, missing argument)
    are one line on stderr, 'PROG: what', and exit 2; the usage block only with --help."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f'{self.prog}: {" ".join(message.split())}\n')


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = OneLineParser(
        prog='run_all.py',
        description='Simulate AIST-2D attitude motion as a ROS 2 graph and record it, or '
                    'replay a recorded bag through the calibrator.')
    ap.add_argument('--scenario', default='paper',
                    help='packaged scenario (paper, quick) or a scenario YAML file')
    ap.add_argument('--seed', type=int, default=None, help='master seed (default: params)')
    ap.add_argument('--out', type=Path, default=None,
                    help='output directory (default: runs/<UTC timestamp>)')
    ap.add_argument('--params', type=Path, default=None,
                    help='parameters file overlaid on the defaults (ROS params format)')
    ap.add_argument('--replay', type=Path, default=None, metavar='BAG',
                    help='replay a bag (directory or .mcap) through the calibrator alone')
    ap.add_argument('--imu-topic', default='/fog/imu',
                    help='replay: the gyro topic (sensor_msgs/Imu, readings along each '
                         "FOG's axis)")
    ap.add_argument('--attitude-topic', default='/star_tracker/attitude',
                    help='replay: the star-tracker topic (geometry_msgs/QuaternionStamped)')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID to use (default: a free one)')
    ap.add_argument('--knowledge', choices=PROFILES, default=None,
                    help='realistic (default): the truth drawn per seed around the nominal '
                         'values; ideal: the on-board software knows the plant exactly')
    ap.add_argument('--single-process', action='store_true',
                    help='run every node in one process (same topics, bag and results)')
    ap.add_argument('--external', default=None, metavar='NODE[,NODE...]',
                    help='nodes started elsewhere (another host) with OUT/params.yaml: '
                         'waited for instead of started; one that leaves the graph ends '
                         'the run')
    ap.add_argument('--external-wait', type=float, default=EXTERNAL_WAIT_S, metavar='S',
                    help=f'how long to wait for the external nodes (default '
                         f'{EXTERNAL_WAIT_S:g} s)')
    ap.add_argument('--dds-profile', default=None, metavar='PROFILE',
                    help='peers, tls or a Fast DDS XML file: transports and discovery for '
                         'a graph across hosts (default: this host only)')
    ap.add_argument('--no-progress', action='store_true', help='no progress display')
    ap.add_argument('--no-figures', action='store_true',
                    help='write report.json, report.md and the table but no figures '
                         '(campaign runs: their campaign draws its own)')
    ap.add_argument('--no-report', action='store_true',
                    help='live runs: stop after the bag and logs/run_context.json; the '
                         'caller builds report.json (python -m aist_selfdiag.report.job '
                         'OUT; campaign workers, in their own process)')
    ap.add_argument('--environment-cache', type=Path, default=None, metavar='DIR',
                    help='keep the environment table here and reuse it for runs with the '
                         'same orbit, epoch and duration (campaigns)')
    args = ap.parse_args(argv)
    if args.replay is not None:
        for flag, value in (('--no-report', args.no_report),
                            ('--environment-cache', args.environment_cache)):
            if value:
                ap.error(f'{flag} is for live runs, not --replay')
    return args


def main(argv: list[str] | None = None) -> int:
    from aist_selfdiag.bag.input import BagError

    args = parse_args(argv)
    try:
        run = ReplayRun(args) if args.replay is not None else LiveRun(args)
    except (ConfigError, BagError) as exc:
        print(f'run_all.py: {exc}', file=sys.stderr)
        return EXIT_USAGE

    def on_signal(signum, _frame):
        if _Deferral.depth:
            _Deferral.pending = signum
            return
        raise Interrupted(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    lease = None
    code, message = EXIT_OK, ''
    result: dict[str, Any] = {}
    try:
        lease = DomainLease(args.domain_id)
        result = run.execute(lease)
    except Interrupted as exc:
        code, message = exc.exit_code, f'interrupted by {exc}'
    except (RunFailed, RuntimeError) as exc:
        code, message = EXIT_FAILED, str(exc)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        run.session.shutdown()
        if lease is not None:
            lease.release()
        for s, h in old.items():
            signal.signal(s, h)
    if code == EXIT_OK:
        try:
            run.write_outputs(result)
        except RunFailed as exc:
            code, message = EXIT_FAILED, str(exc)
        except KeyboardInterrupt:
            code, message = 130, 'interrupted while writing the outputs'
    if code != EXIT_OK:
        if not getattr(run, 'wrote_outputs', False):
            write_partial_report(run, code, message)
        print(f'run_all.py: {message}', file=sys.stderr)
    return code


def write_partial_report(run: LiveRun | ReplayRun, code: int, message: str) -> None:
    """What is known of a run that did not finish: why, how far, and what the bag holds."""
    out = run.session.out
    if not out.exists():
        return
    doc: dict[str, Any] = {
        'status': 'interrupted' if code >= 128 else 'failed', 'exit_code': code,
        'message': message, 'sim_time_s': run.session.progress_time,
        'processes': run.session.usage(),
    }
    bag = getattr(run, 'bag', None)
    if isinstance(bag, Path) and bag.exists():
        try:
            from rosbags.highlevel import AnyReader

            from aist_selfdiag.bag.types import typestore

            with AnyReader([bag], default_typestore=typestore()) as reader:
                counts: dict[str, int] = {}
                for c in reader.connections:
                    counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
                doc['messages'] = counts
                doc['bag_end_s'] = reader.end_time * 1e-9 if counts else None
        except Exception as exc:  # noqa: BLE001 - report what can be reported
            doc['bag_error'] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    name = 'report.json' if isinstance(run, LiveRun) else 'calibration.json'
    (out / name).write_text(json.dumps(doc, indent=2))
