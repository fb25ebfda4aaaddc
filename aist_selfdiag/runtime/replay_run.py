"""A recorded bag replayed through the player and the calibrator alone.

ReplayRun checks the bag, starts the two nodes through a GraphSession, lets the player run
to the bag's end and writes calibration.json and the summary table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from aist_selfdiag.onboard.nominal import nominal_fog
from aist_selfdiag.runtime import graph
from aist_selfdiag.runtime.config import load_params, num
from aist_selfdiag.runtime.processes import DomainLease
from aist_selfdiag.runtime.progress import Progress
from aist_selfdiag.runtime.session import (
    GraphSession,
    RunFailed,
    default_out,
)
from aist_selfdiag.runtime.validation import validate_params


class ReplayRun:
    """A recorded bag through the player and the calibrator alone."""

    def __init__(self, args: argparse.Namespace):
        from aist_selfdiag.bag.input import open_bag

        self.params = load_params(args.params)
        validate_params(self.params)
        nominal_fog(self.params)
        self.bag_path = args.replay
        self.imu_topic, self.attitude_topic = args.imu_topic, args.attitude_topic
        self.bag = open_bag(args.replay)
        self.bag.check(self.imu_topic, self.attitude_topic)
        self.has_phases = self.bag.topics.get('/maneuver/phase') == \
            'aist_selfdiag_msgs/msg/ManeuverPhase'
        stamps = [ev[1] for ev in self.bag.samples(
            self.imu_topic, self.attitude_topic,
            '/maneuver/phase' if self.has_phases else None)]
        self.t_first = stamps[0] * 1e-9 if stamps else 0.0
        self.t_last = stamps[-1] * 1e-9 if stamps else 0.0
        self.rates = self.bag.rates()
        self.gyro_period_ns = self.bag.periods_ns()[0]
        self.bag_summary = self.bag.summary()
        self.bag = None  # the player reads it again; the nodes fork from a small process
        self.out = args.out or default_out()
        self.session = GraphSession.from_args(self.params, self.out, graph.REPLAY_NODES, args)
        self.session.progress_node = 'calibrator'
        self.show_progress = not args.no_progress

    def execute(self, lease: DomainLease) -> dict[str, Any]:
        s = self.session
        s.start(lease, {
            'replay.bag': str(Path(self.bag_path).resolve()),
            'replay.imu_topic': self.imu_topic,
            'replay.attitude_topic': self.attitude_topic,
            'replay.use_phases': self.has_phases,
            'calibrator.replay': True,
            'calibrator.use_markers': self.has_phases,
            'calibrator.gyro_period_ns': int(self.gyro_period_ns),
        })
        s.wait_ready()
        progress = Progress(max(self.t_last - self.t_first, 1.0), self.show_progress,
                            self.t_first)
        wall0 = time.monotonic()
        deadline_s = num(self.params, 'sim.lockstep_deadline_s')
        try:
            s.command('run_until', math.inf)
            s.last_progress_wall = time.monotonic()
            while not (s.status.get('player') and s.status['player'].state == 'done'):
                s.spin(0.05)
                progress.update(s.progress_time, 'replay')
                if time.monotonic() - s.last_progress_wall > deadline_s:
                    raise RunFailed(f'replay made no progress for {deadline_s:g} s')
            t_end = s.status['player'].sim_time
            sent = int(s.status['player'].steps)
            s.sync('finish', t_end, ('calibrator',))
            progress.update(t_end, 'replay')
        finally:
            progress.close()
        wall = time.monotonic() - wall0
        counts = s.collect_counts({})
        deadline = time.monotonic() + 5.0
        while len({m.method for m in s.results if _stamp_s(m) >= t_end}) < 2 \
                and time.monotonic() < deadline:
            s.spin(0.05)
        return {'wall_s': wall, 'counts': counts, 't_end': t_end, 'sent': sent}

    def write_outputs(self, result: dict[str, Any]) -> None:
        from aist_selfdiag.report.faults import detections, noise_levels, warning_line, warnings
        from aist_selfdiag.report.run_report import calibration_dict

        final: dict[str, Any] = {}
        for msg in self.session.results:
            final[msg.method] = msg
        if not final:
            raise RunFailed('the calibrator published no result')
        summary = self.bag_summary
        span = self.t_last - self.t_first
        diags = self.session.all_diagnostics()
        doc = {
            'source': str(self.bag_path),
            'imu_topic': self.imu_topic, 'attitude_topic': self.attitude_topic,
            'gyro_hz': self.rates[0], 'attitude_hz': self.rates[1],
            'segments_from': 'maneuver_phase' if self.has_phases else 'data',
            'bag': summary,
            # the player's count; the calibrator finishes only once it has them all
            'messages_sent': result['sent'],
            'wall_time_s': result['wall_s'],
            'real_time_factor': span / result['wall_s'] if result['wall_s'] > 0 else None,
            'calibration': {m: calibration_dict(msg) for m, msg in final.items()},
            'faults': detections(diags),
            'warnings': warnings(diags),
            'noise_levels': noise_levels(diags),
            'processes': self.session.usage(),
        }
        for cal in doc['calibration'].values():
            cal['source'] = str(self.bag_path)
        why = nothing_estimated(doc)
        if why:
            doc['status'], doc['message'] = 'failed', f'nothing could be estimated: {why}'
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / 'calibration.json').write_text(json.dumps(doc, indent=2))
        self.wrote_outputs = True
        for w in doc['warnings']:
            print(f'run_all.py: {warning_line(w)}', file=sys.stderr)
        try:
            print(replay_table(doc, self.out))
        except BrokenPipeError:  # the reader of the table has gone (| head): the file stands
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        if why:
            raise RunFailed(doc['message'])


def nothing_estimated(doc: dict[str, Any]) -> str:
    """Why no parameter of either method came out of a replay ('' when some did)."""
    cals = doc['calibration'].values()
    twelve = ('scale_factor_error[', 'bias_rad_s[', 'misalignment_rad[')
    if any(sum(n.startswith(twelve) for n in c['not_estimated']) < 12 for c in cals):
        return ''
    withdrawn = sorted({f['channel'] for f in doc['faults'] if f['channel'] is not None})
    if withdrawn == [1, 2, 3]:
        first = ', '.join(f"FOG {f['channel']} {f['kind']} at {f['detected_s']:g} s"
                          for f in doc['faults'] if f['channel'] is not None)
        return f'every FOG channel was withdrawn ({first})'
    if all(c['intervals'] == 0 for c in cals):
        return 'no valid star-tracker attitude within the gyro data'
    return 'the data hold no turns or holds that observe any parameter'


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def replay_table(doc: dict[str, Any], out: Path) -> str:
    """The replay's summary on the terminal."""
    from aist_selfdiag.report.run_report import estimate_rows

    lines = [f"replay of {doc['source']}: gyro {doc['gyro_hz']:.3g} Hz, star tracker "
             f"{doc['attitude_hz']:.3g} Hz, segments from {doc['segments_from']}"]
    rtf = doc.get('real_time_factor')
    if rtf:
        lines.append(f"{doc['wall_time_s']:.1f} wall s, real-time factor {rtf:.0f}x")
    skipped = {k: v for k, v in {**doc['bag'].get('skipped', {}),
                                 **doc['bag'].get('flagged', {})}.items() if v}
    if skipped:
        lines.append('skipped or flagged: ' + ', '.join(f'{k} {v}' for k, v in skipped.items()))
    lines += ['', *estimate_rows(doc['calibration'], ('1', '2', '3'))]
    lines.append(f'\noutput: {out}/calibration.json')
    return '\n'.join(lines)
