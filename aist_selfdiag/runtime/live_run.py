"""A scenario run live: the phases in order, the self-diagnosis verdict, apply, the report.

LiveRun draws the run's truth, starts the whole graph through a GraphSession, sends each
phase's maneuver plan (adaptive phases turn by turn, as the calibrator decides), checks
that the bag holds every message and has the report built in a child process.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from aist_selfdiag.onboard.nominal import nominal_fog
from aist_selfdiag.plant.dispersions import draw_truth
from aist_selfdiag.runtime import graph
from aist_selfdiag.runtime.config import (
    DEG,
    ConfigError,
    Timing,
    load_params,
    num,
    write_params_file,
)
from aist_selfdiag.runtime.knowledge import IDEAL_STATEMENT
from aist_selfdiag.runtime.processes import DomainLease
from aist_selfdiag.runtime.progress import Progress
from aist_selfdiag.runtime.scenario import Scenario, load_scenario, resolve_axis
from aist_selfdiag.runtime.session import (
    GraphSession,
    RunFailed,
    default_out,
)
from aist_selfdiag.runtime.stamps import from_msg
from aist_selfdiag.runtime.validation import validate_params

ADAPTIVE_INDEX = 1000  # plans of adaptive phase i: indices 1000 (i + 1) + k
TURN_WAIT_S = 60.0  # wall s the calibrator may take for a turn decision (tens of
                   # candidates when it chooses the angle too, on a loaded machine)


class LiveRun:
    """A scenario run live: phases, the self-diagnosis verdict, apply, the report."""

    def __init__(self, args: argparse.Namespace):
        overrides = {} if args.seed is None else {'sim__seed': int(args.seed)}
        self.params = load_params(args.params, **overrides)
        validate_params(self.params)
        self.timing = Timing(self.params)
        self.scenario_spec = args.scenario
        self.scenario: Scenario = load_scenario(
            args.scenario, num(self.params, 'controller.default_rate_deg_s'))
        nominal_fog(self.params)  # validates the FOG block before anything starts
        self.profile = (getattr(args, 'knowledge', None) or self.scenario.knowledge
                        or str(self.params['knowledge.profile']))
        self.truth = draw_truth(self.params, self.profile)
        if self.profile == 'ideal':  # the on-board software is told the model is exact
            self.params.update(IDEAL_STATEMENT)
        self.out = args.out or default_out()
        self.bag = self.out / 'bag'
        if self.bag.exists():
            raise ConfigError(f'output {self.bag} exists; choose another --out')
        self.session = GraphSession.from_args(self.params, self.out, graph.LIVE_NODES, args)
        self.plans_sent = 0
        self.worst_channel: int | None = None
        self.verdicts: list[dict[str, Any]] = []
        self.phase_log: list[dict[str, Any]] = []
        self.show_progress = not args.no_progress
        self.figures = not args.no_figures
        self.environment_cache = args.environment_cache
        self.report = not args.no_report

    def execute(self, lease: DomainLease) -> dict[str, Any]:
        from aist_selfdiag.plant.faults import PARAM, to_param

        s = self.session
        extra: dict[str, Any] = {'recorder.bag_path': str(self.bag.resolve())}
        extra.update(adaptive_params(self.scenario))
        truth = dict(self.truth)
        if self.scenario.faults:
            truth[PARAM] = to_param(self.scenario.faults)
        if truth['truth.disturbances.enabled']:
            truth['truth.environment.table'] = str(self.tabulate_environment())
        s.start(lease, extra, truth)
        s.wait_ready()
        progress = Progress(self.scenario.duration_s, self.show_progress)
        wall0 = time.monotonic()
        try:
            self.run_phases(progress)
            s.sync('finish', self.scenario.duration_s, ('calibrator', 'noise_estimator'))
        finally:
            progress.close()
        wall = time.monotonic() - wall0
        counts = s.collect_counts({'/maneuver/plan': self.plans_sent})
        return {'wall_s': wall, 'counts': counts}

    def tabulate_environment(self) -> Path:
        """OUT/environment.npz: the environment along the orbit (plant.environment), built
        in a child process (its libraries load pandas, which no node needs), or copied
        from --environment-cache when a run with the same inputs built it."""
        from aist_selfdiag.plant.environment import table_key

        out = self.out / 'environment.npz'
        inputs = self.out / 'logs' / 'environment_inputs.yaml'
        inputs.parent.mkdir(parents=True, exist_ok=True)
        every = {**self.params, **self.truth}
        write_params_file(every, inputs)
        cached = None
        if self.environment_cache is not None:
            key = table_key(every, self.scenario.duration_s)
            cached = self.environment_cache / f'environment-{key}.npz'
            if cached.is_file():
                shutil.copyfile(cached, out)
                return out.resolve()
        proc = subprocess.run(
            [sys.executable, '-m', 'aist_selfdiag.plant.environment', str(inputs),
             repr(float(self.scenario.duration_s)), str(out)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            text=True)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            raise RunFailed('environment table: ' + (lines[-1] if lines else
                                                     f'exit {proc.returncode}'))
        if cached is not None:  # whole or not at all, whichever run of a campaign is first
            cached.parent.mkdir(parents=True, exist_ok=True)
            part = cached.with_name(f'.{cached.name}.{os.getpid()}')
            shutil.copyfile(out, part)
            os.replace(part, cached)
        return out.resolve()

    def send_plan(self, index: int) -> None:
        from aist_selfdiag.runtime import wire

        ph = self.scenario.phases[index]
        nominal = nominal_fog(self.params).nominal_axes
        axes_used = []
        slews = []
        for sl in ph.slews:
            ax = resolve_axis(sl, self.worst_channel, ph.fallback_axis, nominal)
            axes_used.append(list(ax))
            slews.append(wire.make('aist_selfdiag_msgs/msg/Slew', kind=sl.kind,
                                   axis=wire.vector3(ax), angle_rad=sl.angle_deg * DEG,
                                   rate_rad_s=sl.rate_deg_s * DEG, dwell_s=sl.dwell_s))
        self.publish_plan(ph.name, index, ph.start_s, ph.end_s, ph.start_delay_s, slews,
                          bool(ph.apply_calibration))
        self.phase_log.append({'name': ph.name, 'start_s': ph.start_s, 'end_s': ph.end_s,
                               'slew_axes_body': axes_used})

    def publish_plan(self, name: str, index: int, t_start: float, t_end: float,
                     delay_s: float, slews: list, apply: bool = False) -> None:
        from aist_selfdiag.runtime import wire

        plan = wire.make(
            'aist_selfdiag_msgs/msg/ManeuverPlan',
            header=wire.Header(stamp=wire.stamp(int(round(t_start * 1e9))), frame_id='body'),
            phase=name, phase_index=index, t_start=t_start, t_end=t_end,
            start_delay_s=delay_s, slews=slews, apply_calibration=apply)
        self.session.plan_pub.publish(wire.to_bytes(plan))
        self.plans_sent += 1

    def run_until(self, t_end: float, phase: str, progress: Progress) -> None:
        """Let the simulation run to t_end (s) and wait until the dynamics has reached it."""
        s = self.session
        deadline_s = num(self.params, 'sim.lockstep_deadline_s')
        seq = s.command('run_until', t_end)
        s.last_progress_wall = time.monotonic()
        while True:
            st = s.status.get('dynamics')
            if st is not None and st.seq == seq and st.state == 'reached':
                break
            s.spin(0.1)
            progress.update(s.progress_time, phase)
            if time.monotonic() - s.last_progress_wall > deadline_s:
                raise RunFailed(f'no progress for {deadline_s:g} s at sim time '
                                f'{s.progress_time:.1f} s (phase {phase})')
        progress.update(t_end, phase)

    def run_adaptive(self, index: int, progress: Progress) -> None:
        """An adaptive phase: the start delay's hold, then at each turn's end the calibrator
        is asked for the next turn (it decides on board) and the turn is flown as a plan of
        its own, until it says the phase is over; then a hold to the phase's end. Each plan
        of the phase has its own index, ADAPTIVE_INDEX x (phase index + 1) + k."""
        from aist_selfdiag.runtime import wire

        s = self.session
        ph = self.scenario.phases[index]
        log = {'name': ph.name, 'start_s': ph.start_s, 'end_s': ph.end_s,
               'slew_axes_body': [], 'adaptive': []}
        self.phase_log.append(log)
        base = ADAPTIVE_INDEX * (index + 1)
        k = 0
        t = ph.start_s + ph.start_delay_s
        if ph.start_delay_s > 0.0:
            self.publish_plan(ph.name, base, ph.start_s, t, 0.0, [])
            k += 1
            self.run_until(t, ph.name, progress)
        while 'calibrator' in s.nodes:
            msg = self.ask_turn(t)
            log['adaptive'].append(turn_record(msg))
            if not msg.turn:
                break
            a = msg.axis_body
            log['slew_axes_body'].append([a.x, a.y, a.z])
            slew = wire.make('aist_selfdiag_msgs/msg/Slew', kind='axis', axis=a,
                             angle_rad=msg.angle_rad, rate_rad_s=msg.rate_rad_s,
                             dwell_s=msg.dwell_s)
            # the turn's end on the control grid (the plans change at control instants)
            ctrl_s = self.timing.control_ns * 1e-9
            t_end = min(math.ceil((t + msg.duration_s) / ctrl_s - 1e-9) * ctrl_s, ph.end_s)
            self.publish_plan(ph.name, base + k, t, t_end, 0.0, [slew])
            k += 1
            self.run_until(t_end, ph.name, progress)
            t = t_end
        if t < ph.end_s:
            self.publish_plan(ph.name, base + k, t, ph.end_s, 0.0, [])
            self.run_until(ph.end_s, ph.name, progress)

    def ask_turn(self, t: float):
        """The calibrator's next turn for simulated time t (its /calibration/turn)."""
        s = self.session
        s.sync('plan_turn', t, ('calibrator',))
        t_ns = int(round(t * 1e9))
        deadline = time.monotonic() + TURN_WAIT_S
        while t_ns not in s.turns:
            if time.monotonic() > deadline:
                raise RunFailed(f'the calibrator chose no turn at sim time {t:g} s')
            s.spin(0.05)
        return s.turns[t_ns]

    def run_phases(self, progress: Progress) -> None:
        s = self.session
        for i, ph in enumerate(self.scenario.phases):
            if ph.adaptive is not None:
                if ph.apply_calibration:
                    s.sync('apply_calibration', ph.start_s, ('calibrator',))
                self.run_adaptive(i, progress)
                continue
            if ph.needs_verdict:
                self.worst_channel = self.decide_worst_channel(ph.start_s)
            if ph.apply_calibration:
                s.sync('apply_calibration', ph.start_s, ('calibrator',))
            self.send_plan(i)
            self.run_until(ph.end_s, ph.name, progress)

    def decide_worst_channel(self, t: float) -> int | None:
        """The channel the self-diagnosis reports worst at simulated time t."""
        s = self.session
        if 'calibrator' not in s.nodes:
            return None
        s.sync('sync', t, ('calibrator',))
        t_ns = int(round(t * 1e9))
        deadline = time.monotonic() + 5.0
        while not s.has_diagnostic(t_ns) and time.monotonic() < deadline:
            s.spin(0.05)
        msg = s.diagnostic(t_ns)
        if msg is None:
            return None
        levels, mismatch, healthy = [], [], []
        for st in msg.status:
            if not st.name.startswith('fog/'):
                continue
            values = {kv.key: kv.value for kv in st.values}
            levels.append(int.from_bytes(st.level, 'little') if isinstance(st.level, bytes)
                          else int(st.level))
            mismatch.append(abs(float(values.get('mismatch_deg_s', 'nan'))))
            healthy.append(values.get('fault', 'none') == 'none')  # no turns about a faulty FOG
        if not all(math.isfinite(m) for m in mismatch) or not any(mismatch):
            return None
        worst = max(range(len(mismatch)), key=lambda i: (healthy[i], levels[i], mismatch[i]))
        self.verdicts.append({'t_s': t, 'levels': levels, 'mismatch_deg_s': mismatch,
                              'worst_channel': worst})
        return worst

    def write_outputs(self, result: dict[str, Any]) -> None:
        """report.json, figures, report.md and the table, built by a child process."""
        from aist_selfdiag.report.job import write_context
        from aist_selfdiag.runtime.scenario import scenario_path

        write_context(self.out, {
            'params': self.params, 'truth': self.truth,
            'scenario': str(scenario_path(self.scenario_spec).resolve()),
            'wall_time_s': result['wall_s'], 'counts': result['counts'],
            'phases': self.phase_log, 'verdicts': self.verdicts,
            'processes': self.session.usage(), 'figures': self.figures,
        })
        if not self.report:
            return
        proc = subprocess.run([sys.executable, '-m', 'aist_selfdiag.report.job',
                               str(self.out)], stdin=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            raise RunFailed(lines[-1] if lines else f'report exited with {proc.returncode}')


def adaptive_params(scenario: Scenario) -> dict[str, Any]:
    """The calibrator's view of the scenario's adaptive phases (nodes.calibrator
    adaptive_phases); nothing when it has none."""
    flat: list[float] = []
    names: list[str] = []
    for ph in scenario.phases:
        a = ph.adaptive
        if a is None:
            continue
        flat += [ph.start_s + ph.start_delay_s, a.budget_s, float(a.max_turns), a.angle_deg,
                 a.rate_deg_s, a.dwell_s, 1.0 if a.diagonals else 0.0]
        names.append(ph.name)
    if not flat:
        return {}
    return {'calibrator.adaptive_phases': flat, 'calibrator.adaptive_phase_names': names}


def turn_record(msg) -> dict[str, Any]:
    """One /calibration/turn decision as report.json keeps it."""
    a = msg.axis_body
    return {
        't_s': from_msg(msg.header.stamp) * 1e-9, 'reason': msg.reason,
        'turn': msg.turn or None, 'axis_body': [a.x, a.y, a.z] if msg.turn else None,
        'angle_rad': msg.angle_rad, 'rate_rad_s': msg.rate_rad_s, 'dwell_s': msg.dwell_s,
        'duration_s': msg.duration_s,
        'largest_now': {'name': msg.largest_name, 'ratio': msg.largest_ratio},
        'predicted': {c: {'name': n, 'ratio': float(r)} for c, n, r in
                      zip(msg.candidates, msg.predicted_name, msg.predicted_ratio)},
        'cpu_s': msg.cpu_s,
    }
