"""The orchestrator: starts the graph, sequences the scenario's phases, and reports.

It holds no model: it starts every node in its own process on a private DDS domain, waits
until each node says its topics are matched, then for each phase sends the maneuver plan
and lets the simulation run up to the phase's end; at the end it checks that the bag holds
every message the nodes published, stops the nodes and writes the report.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from aist_selfdiag import graph
from aist_selfdiag.config import (
    DEG,
    ConfigError,
    Timing,
    fog_params,
    load_params,
    num,
    write_params_file,
)
from aist_selfdiag.processes import DomainLease, NodeProcess, wait_all
from aist_selfdiag.scenario import Scenario, load_scenario, resolve_axis

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
STARTUP_TIMEOUT_S = 60.0


class RunFailed(Exception):
    """The run cannot go on (a node died, a deadline passed); the message says which."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog='run_all.py',
        description='Simulate AIST-2D attitude motion as a ROS 2 graph and record it.')
    ap.add_argument('--scenario', default='paper',
                    help='packaged scenario (paper, quick) or a scenario YAML file')
    ap.add_argument('--seed', type=int, default=None, help='master seed (default: params)')
    ap.add_argument('--out', type=Path, default=None,
                    help='output directory (default: runs/<UTC timestamp>)')
    ap.add_argument('--params', type=Path, default=None,
                    help='parameters file overlaid on the defaults (ROS params format)')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID to use (default: a free one)')
    ap.add_argument('--no-progress', action='store_true', help='no progress display')
    return ap.parse_args(argv)


class Run:
    """One live run: its configuration, processes, ROS node, and bookkeeping."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        overrides = {} if args.seed is None else {'sim__seed': int(args.seed)}
        self.params = load_params(args.params, **overrides)
        self.timing = Timing(self.params)
        self.scenario: Scenario = load_scenario(
            args.scenario, num(self.params, 'controller.default_rate_deg_s'))
        fog_params(self.params)  # validates the FOG block before anything starts
        self.out = args.out or Path('runs') / datetime.now(timezone.utc).strftime(
            '%Y%m%dT%H%M%SZ')
        self.bag = self.out / 'bag'
        if self.bag.exists():
            raise ConfigError(f'output {self.bag} exists; choose another --out')
        self.nodes = graph.LIVE_NODES
        self.procs: list[NodeProcess] = []
        self.reports: dict[str, dict[str, int]] = {}
        self.ready: set[str] = set()
        self.status: dict[str, Any] = {}
        self.acks: dict[tuple[str, int], Any] = {}
        self.verdicts: list[dict[str, Any]] = []
        self.sim_time = 0.0
        self.last_progress_wall = time.monotonic()
        self.seq = 0
        self.worst_channel: int | None = None
        self.phase_log: list[dict[str, Any]] = []

    # --- set-up -----------------------------------------------------------------------
    def write_params(self) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / 'logs').mkdir(exist_ok=True)
        p = dict(self.params)
        p['use_sim_time'] = True
        p['graph.nodes'] = list(self.nodes)
        p['recorder.bag_path'] = str(self.bag.resolve())
        path = self.out / 'params.yaml'
        write_params_file(p, path)
        return path

    def start(self, lease: DomainLease) -> None:
        import rclpy

        params_file = self.write_params()
        env = lease.env()
        for name in ('recorder', *self.nodes):
            self.procs.append(NodeProcess(name, params_file, self.out / 'logs', env))
        import os

        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID',
                                                'ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                'RMW_IMPLEMENTATION')})
        rclpy.init(args=['--ros-args', '--disable-stdout-logs'])
        self._make_node()

    def _make_node(self) -> None:
        from rclpy.node import Node

        from aist_selfdiag_msgs.msg import ManeuverPlan, NodeReport, SimCommand, SimStatus

        self.node = Node('orchestrator')
        self.cmd_pub = self.node.create_publisher(SimCommand, graph.COMMAND_TOPIC,
                                                  graph.CONTROL_QOS)
        self.plan_pub = self.node.create_publisher(ManeuverPlan, '/maneuver/plan',
                                                   graph.DATA_QOS)
        self.plans_sent = 0
        self.node.create_subscription(SimStatus, graph.STATUS_TOPIC, self._on_status,
                                      graph.CONTROL_QOS)
        self.node.create_subscription(NodeReport, graph.REPORT_TOPIC, self._on_report,
                                      graph.CONTROL_QOS)
        from diagnostic_msgs.msg import DiagnosticArray

        self.diagnostics: dict[int, Any] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      graph.DATA_QOS)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def _on_diagnostics(self, msg) -> None:
        t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.diagnostics[t] = msg

    def _on_status(self, msg) -> None:
        self.status[msg.node] = msg
        if msg.state in ('synced', 'applied'):
            self.acks[(msg.node, msg.seq)] = msg
        if msg.node == 'dynamics':
            self.sim_time = msg.sim_time
            self.last_progress_wall = time.monotonic()

    def _on_report(self, msg) -> None:
        if msg.state == 'ready':
            self.ready.add(msg.node)
        else:
            self.reports[msg.node] = dict(zip(msg.topics, msg.counts))

    def spin(self, seconds: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=seconds)
        self.check_children()

    def check_children(self) -> None:
        for p in self.procs:
            code = p.poll()
            if code is not None and not getattr(self, 'stopping', False):
                detail = p.last_error()
                raise RunFailed(f'node {p.name} exited with code {code}'
                                + (f': {detail}' if detail else ''))

    def wait_ready(self) -> None:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        wanted = {'recorder', *self.nodes}
        n_plan = graph.expected_subscribers('/maneuver/plan', self.nodes)
        while not (wanted <= self.ready and self.plan_pub.get_subscription_count() >= n_plan):
            if time.monotonic() > deadline:
                missing = sorted(wanted - self.ready) or ['orchestrator /maneuver/plan']
                raise RunFailed(f'nodes not ready after {STARTUP_TIMEOUT_S:g} s: '
                                + ', '.join(missing))
            self.spin(0.05)

    # --- commands ---------------------------------------------------------------------
    def command(self, command: str, t_end: float = 0.0) -> int:
        from aist_selfdiag_msgs.msg import SimCommand

        self.seq += 1
        self.cmd_pub.publish(SimCommand(seq=self.seq, command=command, t_end=float(t_end)))
        return self.seq

    def send_plan(self, index: int) -> None:
        from aist_selfdiag import wire

        ph = self.scenario.phases[index]
        nominal = fog_params(self.params).nominal_axes
        axes_used = []
        slews = []
        for s in ph.slews:
            ax = resolve_axis(s, self.worst_channel, ph.fallback_axis, nominal)
            axes_used.append(list(ax))
            slews.append(wire.make('aist_selfdiag_msgs/msg/Slew', kind=s.kind,
                                   axis=wire.vector3(ax), angle_rad=s.angle_deg * DEG,
                                   rate_rad_s=s.rate_deg_s * DEG, dwell_s=s.dwell_s))
        plan = wire.make(
            'aist_selfdiag_msgs/msg/ManeuverPlan',
            header=wire.Header(stamp=wire.stamp(int(round(ph.start_s * 1e9))),
                               frame_id='body'),
            phase=ph.name, phase_index=index, t_start=ph.start_s, t_end=ph.end_s,
            start_delay_s=ph.start_delay_s, slews=slews)
        self.plan_pub.publish(wire.to_bytes(plan))
        self.plans_sent += 1
        self.phase_log.append({'name': ph.name, 'start_s': ph.start_s, 'end_s': ph.end_s,
                               'slew_axes_body': axes_used})

    def run_phases(self, progress) -> None:
        deadline_s = num(self.params, 'sim.lockstep_deadline_s')
        for i, ph in enumerate(self.scenario.phases):
            if ph.needs_verdict:
                self.worst_channel = self.decide_worst_channel(ph.start_s)
            if ph.apply_calibration:
                self.sync('apply_calibration', ph.start_s, ('calibrator',))
            self.send_plan(i)
            seq = self.command('run_until', ph.end_s)
            self.last_progress_wall = time.monotonic()
            while True:
                st = self.status.get('dynamics')
                if st is not None and st.seq == seq and st.state == 'reached':
                    break
                self.spin(0.1)
                progress.update(self.sim_time, ph.name)
                if time.monotonic() - self.last_progress_wall > deadline_s:
                    raise RunFailed(f'no progress for {deadline_s:g} s at sim time '
                                    f'{self.sim_time:.1f} s (phase {ph.name})')
            progress.update(ph.end_s, ph.name)

    def sync(self, command: str, t: float, nodes: tuple[str, ...]) -> None:
        """Send a command for simulated time t and wait until the nodes have acted on it."""
        nodes = tuple(n for n in nodes if n in self.nodes)
        seq = self.command(command, t)
        deadline_s = num(self.params, 'sim.lockstep_deadline_s')
        t0 = time.monotonic()
        while not all((n, seq) in self.acks for n in nodes):
            if time.monotonic() - t0 > deadline_s:
                late = [n for n in nodes if (n, seq) not in self.acks]
                raise RunFailed(f'{", ".join(late)} did not finish "{command}" at sim time '
                                f'{t:g} s within {deadline_s:g} s')
            self.spin(0.05)

    def decide_worst_channel(self, t: float) -> int | None:
        """The channel the self-diagnosis reports worst at simulated time t."""
        if 'calibrator' not in self.nodes:
            return None
        self.sync('sync', t, ('calibrator',))
        t_ns = int(round(t * 1e9))
        deadline = time.monotonic() + 5.0
        while t_ns not in self.diagnostics and time.monotonic() < deadline:
            self.spin(0.05)
        msg = self.diagnostics.get(t_ns)
        if msg is None:
            return None
        levels, mismatch = [], []
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            levels.append(int.from_bytes(st.level, 'little') if isinstance(st.level, bytes)
                          else int(st.level))
            mismatch.append(abs(float(values.get('mismatch_deg_s', 'nan'))))
        if not all(math.isfinite(m) for m in mismatch) or not any(mismatch):
            return None
        worst = max(range(len(mismatch)), key=lambda i: (levels[i], mismatch[i]))
        self.verdicts.append({'t_s': t, 'levels': levels, 'mismatch_deg_s': mismatch,
                              'worst_channel': worst})
        return worst

    def collect_counts(self, timeout: float = 60.0) -> dict[str, Any]:
        """Ask every node for its counts until the recorder has recorded all of them."""
        deadline = time.monotonic() + timeout
        while True:
            self.reports.clear()
            self.command('report')
            t_ask = time.monotonic()
            wanted = {'recorder', *self.nodes}
            while not wanted <= set(self.reports) and time.monotonic() - t_ask < 5.0:
                self.spin(0.05)
            published = {'/maneuver/plan': self.plans_sent}
            for n in self.nodes:
                published.update(self.reports.get(n, {}))
            recorded = self.reports.get('recorder', {})
            if wanted <= set(self.reports) and all(
                    recorded.get(t, -1) == c for t, c in published.items()):
                return {'published': published, 'recorded': recorded}
            if time.monotonic() > deadline:
                missing = {t: (c, recorded.get(t)) for t, c in published.items()
                           if recorded.get(t) != c}
                raise RunFailed(f'recorder did not record every message: {missing}')
            self.spin(0.2)

    def shutdown(self) -> None:
        self.stopping = True
        if getattr(self, 'node', None) is not None:
            try:
                self.command('shutdown')
                for _ in range(5):
                    self.executor.spin_once(timeout_sec=0.02)
            except Exception:  # noqa: BLE001 - context may already be gone
                pass
        wait_all(self.procs, 10.0)
        for p in self.procs:
            p.stop()
        if getattr(self, 'node', None) is not None:
            import rclpy

            self.node.destroy_node()
            if rclpy.ok():
                rclpy.shutdown()
            self.node = None


class Progress:
    """A progress bar over simulated time with phase and real-time factor."""

    def __init__(self, total_s: float, enabled: bool):
        self.t0 = time.monotonic()
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=round(total_s), unit='sim s', dynamic_ncols=True,
                            file=sys.stderr, bar_format='{l_bar}{bar}| {n:.0f}/{total:.0f} '
                            'sim s [{elapsed}<{remaining}{postfix}]')
        self.last = 0.0

    def update(self, sim_time: float, phase: str) -> None:
        if self.bar is None or sim_time <= self.last:
            return
        wall = time.monotonic() - self.t0
        self.bar.update(sim_time - self.last)
        self.last = sim_time
        self.bar.set_postfix_str(f'{phase}, RTF {sim_time / max(wall, 1e-9):.0f}x',
                                 refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        run = Run(args)
    except ConfigError as exc:
        print(f'run_all.py: {exc}', file=sys.stderr)
        return EXIT_USAGE

    def on_signal(signum, _frame):
        raise Interrupted(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    lease = None
    progress = None
    code = EXIT_OK
    message = ''
    wall0 = time.monotonic()
    counts: dict[str, Any] = {}
    try:
        lease = DomainLease(args.domain_id)
        run.start(lease)
        run.wait_ready()
        progress = Progress(run.scenario.duration_s, not args.no_progress)
        wall0 = time.monotonic()
        run.run_phases(progress)
        run.sync('sync', run.scenario.duration_s, ('calibrator', 'noise_estimator'))
        wall = time.monotonic() - wall0
        progress.close()
        counts = run.collect_counts()
    except Interrupted as exc:
        code, message = exc.exit_code, f'interrupted by {exc}'
    except RunFailed as exc:
        code, message = EXIT_FAILED, str(exc)
    except RuntimeError as exc:
        code, message = EXIT_FAILED, str(exc)
    finally:
        if progress is not None:
            progress.close()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        run.shutdown()
        if lease is not None:
            lease.release()
        for s, h in old.items():
            signal.signal(s, h)
    if code != EXIT_OK:
        print(f'run_all.py: {message}', file=sys.stderr)
        return code
    from aist_selfdiag.figures import make_figures
    from aist_selfdiag.report import build_report, markdown, print_table, public

    report = build_report(run.bag, run.params, run.scenario, wall_time_s=wall,
                          counts=counts, phases=run.phase_log, verdicts=run.verdicts)
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    report['processes'] = {p.name: p.usage for p in run.procs}
    report['processes']['orchestrator'] = {'cpu_s': own.ru_utime + own.ru_stime,
                                           'max_rss_mb': own.ru_maxrss / 1024.0}
    (run.out / 'report.json').write_text(json.dumps(public(report), indent=2))
    figures = make_figures(report, run.out / 'figures')
    (run.out / 'report.md').write_text(markdown(report, figures, run.out))
    print_table(report, run.out)
    return EXIT_OK


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
