"""The run's report: report.json's content from the bag and the parameters, and the table."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from aist_selfdiag.bag_streams import read_streams
from aist_selfdiag.config import truth_summary, vec
from aist_selfdiag.mismatch import align, mismatch_stats, turn_intervals


def build_report(bag: Path, params: dict[str, Any], scenario, wall_time_s: float,
                 counts: dict[str, Any], phases: list[dict]) -> dict[str, Any]:
    """Everything report.json holds for a live run."""
    streams = read_streams(bag, {'/fog/imu': 'imu', '/truth/angular_velocity': 'vector3'})
    t_fog, reading = streams.get('/fog/imu')
    t_true, w_true = streams.get('/truth/angular_velocity')
    ia, ib = align(t_fog, t_true)
    nominal = vec(params, 'fog.nominal_axes', 9).reshape(3, 3)
    raw_body = np.linalg.solve(nominal, reading[ia].T).T
    err = raw_body - w_true[ib]
    window = (0.0, scenario.duration_s)
    raw = mismatch_stats(t_fog[ia], err, window,
                         turn_intervals(streams.phases, *window))
    sim_time = scenario.duration_s
    return {
        'scenario': scenario.name,
        'seed': int(params['sim.seed']),
        'sim_time_s': sim_time,
        'wall_time_s': wall_time_s,
        'real_time_factor': sim_time / wall_time_s if wall_time_s > 0 else math.inf,
        'truth': truth_summary(params),
        'mismatch_deg_s': {'raw': raw},
        'phases': phases,
        'segments': streams.phases,
        'messages': streams.counts,
        'published': counts.get('published', {}),
    }


def print_table(report: dict[str, Any], out: Path) -> None:
    """The short end-of-run table."""
    lines = [
        f"scenario {report['scenario']}, seed {report['seed']}: "
        f"{report['sim_time_s']:.0f} sim s in {report['wall_time_s']:.1f} wall s, "
        f"real-time factor {report['real_time_factor']:.0f}x",
        '',
        f"{'mismatch (deg/s)':<24}{'X':>12}{'Y':>12}{'Z':>12}",
    ]
    for stage, st in report['mismatch_deg_s'].items():
        lines.append(f"{stage + ' rms':<24}" + ''.join(f'{v:12.2e}' for v in st['rms']))
        lines.append(f"{stage + ' max |.|':<24}" + ''.join(f'{v:12.2e}' for v in st['max_abs']))
    total = sum(report['messages'].values())
    lines += ['', f"messages recorded: {total} on {len(report['messages'])} topics",
              f'output: {out}/ (bag/, report.json)']
    print('\n'.join(lines))
