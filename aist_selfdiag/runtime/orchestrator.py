"""The orchestrator: starts the graph, sequences it, and reports.

It holds no model. Live, it starts every node in its own process on a private DDS domain,
waits until each node says its topics are matched, then for each scenario phase sends the
maneuver plan and lets the simulation run up to the phase's end; at the end it checks that
the bag holds every message the nodes published, stops the nodes and writes the report.
In replay it checks the bag, starts the player and the calibrator alone, lets the player
run to the end of the bag and writes calibration.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, NoReturn

from aist_selfdiag.onboard.nominal import nominal_fog
from aist_selfdiag.plant.dispersions import draw_truth
from aist_selfdiag.runtime import external, graph
from aist_selfdiag.runtime.config import (
    DEG,
    ConfigError,
    Timing,
    load_params,
    num,
    write_params_file,
)
from aist_selfdiag.runtime.knowledge import (
    IDEAL_STATEMENT,
    PLANT_NODES,
    PROFILES,
    nominal_params,
)
from aist_selfdiag.runtime.processes import DomainLease, NodeProcess, wait_all
from aist_selfdiag.runtime.scenario import Scenario, load_scenario, resolve_axis
from aist_selfdiag.runtime.stamps import from_msg
from aist_selfdiag.runtime.validation import validate_params

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
STARTUP_TIMEOUT_S = 60.0
EXTERNAL_WAIT_S = 300.0  # default wait for nodes started elsewhere (--external-wait)
GRAPH_POLL_S = 0.5  # how often the graph's node names are read (external nodes' liveness)


class RunFailed(Exception):
    """The run cannot go on (a node died, a deadline passed); the message says which."""


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


class _Deferral:
    """While depth > 0, main()'s signal handler records the signal instead of raising."""

    depth = 0
    pending: int | None = None


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM's Interrupted until the block is done (raised at its end): a
    child process started inside it is always in the session's list, so it is stopped."""
    _Deferral.depth += 1
    try:
        yield
    finally:
        _Deferral.depth -= 1
        if _Deferral.depth == 0 and _Deferral.pending is not None:
            signum, _Deferral.pending = _Deferral.pending, None
            raise Interrupted(signum)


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


def default_out() -> Path:
    return Path('runs') / datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')


def external_nodes(spec: str | None, nodes: tuple[str, ...]) -> tuple[str, ...]:
    """The nodes named by --external, checked against the run's nodes."""
    names = tuple(dict.fromkeys(n.strip() for n in (spec or '').split(',') if n.strip()))
    unknown = [n for n in names if n not in nodes]
    if unknown:
        raise ConfigError(f'--external: {unknown[0]} is not a node of this run '
                          f'({", ".join(nodes)})')
    return names


def dds_profile(spec: str | None) -> Path | None:
    """The --dds-profile file, checked against this environment (ConfigError)."""
    if spec is None:
        return None
    path = external.resolve_profile(spec)
    external.check_profile(path, {**os.environ, **external.dds_environment(path, os.environ)})
    return path


class GraphSession:
    """The processes of one run, the orchestrator's own ROS node, and the commands."""

    def __init__(self, params: dict[str, Any], out: Path, nodes: tuple[str, ...],
                 single_process: bool = False, external_names: tuple[str, ...] = (),
                 profile: Path | None = None, external_wait_s: float = EXTERNAL_WAIT_S):
        self.params = params
        self.out = out
        self.nodes = nodes
        self.single_process = single_process
        self.external = external_names  # started elsewhere: waited for and watched
        self.watch = external.ExternalWatch(external_names)
        self.external_wait_s = external_wait_s
        self.profile = profile  # DDS profile of a graph across hosts (None: localhost)
        self.server: external.DiscoveryServer | None = None
        self.domain_id: int | None = None
        self._graph_polled = 0.0
        self.procs: list[NodeProcess] = []
        self.reports: dict[str, dict[str, int]] = {}
        self.ready: set[str] = set()
        self.status: dict[str, Any] = {}
        self.acks: dict[tuple[str, int], Any] = {}
        self.diagnostics: dict[int, Any] = {}
        self.turns: dict[int, Any] = {}  # /calibration/turn by stamp, ns
        self.results: list[Any] = []
        self.progress_time = 0.0
        self.progress_node = 'dynamics'
        self.last_progress_wall = time.monotonic()
        self.seq = 0
        self.node = None
        self.stopping = False
        self._rss_sampled = 0.0

    def start(self, lease: DomainLease, extra: dict[str, Any],
              truth: dict[str, Any] | None = None) -> None:
        """Write OUT/params.yaml (nominal: every node) and OUT/truth.yaml (the drawn truth, in
        sections for the plant nodes only), then start the node processes."""
        import rclpy

        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / 'logs').mkdir(exist_ok=True)
        p = nominal_params(self.params)
        p.update(extra)
        p['use_sim_time'] = True
        p['graph.nodes'] = list(self.nodes)
        params_file = self.out / 'params.yaml'
        write_params_file(p, params_file)
        files = {name: [params_file] for name in self.nodes}
        every = [params_file]
        if truth:
            truth_file = self.out / 'truth.yaml'
            plant = tuple(n for n in self.nodes if n in PLANT_NODES)
            write_params_file(truth, truth_file, sections=tuple(f'/{n}' for n in plant))
            for n in plant:
                files[n].append(truth_file)
            every.append(truth_file)
        env = lease.env()
        self.domain_id = lease.domain_id
        if self.profile is not None:
            env.update(external.dds_environment(self.profile, env))
            if external.serves_discovery(external.read_profile(self.profile), env):
                with signals_deferred():
                    self.server = external.DiscoveryServer(self.profile, self.out / 'logs',
                                                           env)
        local = tuple(n for n in self.nodes if n not in self.external)
        if self.single_process and local:
            with signals_deferred():
                self.procs.append(NodeProcess('graph', every, self.out / 'logs', env,
                                              composed=local))
        elif not self.single_process:
            for name in local:
                with signals_deferred():
                    self.procs.append(NodeProcess(name, files[name], self.out / 'logs', env))
        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION',
                                                *external.DDS_ENV_KEYS) if k in env})
        # Without rclpy's own signal handlers: they would shut the context down at once,
        # so a SIGTERM during start-up surfaced as a failed node creation (exit 1) instead
        # of the Interrupted that main()'s handler raises (exit 143).
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(args=['--ros-args', '--disable-stdout-logs'],
                   signal_handler_options=SignalHandlerOptions.NO)
        self._make_node()

    def _make_node(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        from aist_selfdiag.runtime.lean_executor import LeanExecutor
        from aist_selfdiag_msgs.msg import (
            CalibrationResult,
            ManeuverPlan,
            NodeReport,
            SimCommand,
            SimStatus,
            TurnDecision,
        )

        self.node = Node('orchestrator', start_parameter_services=False)
        self.cmd_pub = self.node.create_publisher(SimCommand, graph.COMMAND_TOPIC,
                                                  graph.CONTROL_QOS)
        self.plan_pub = self.node.create_publisher(ManeuverPlan, '/maneuver/plan',
                                                   graph.DATA_QOS)
        self.node.create_subscription(SimStatus, graph.STATUS_TOPIC, self._on_status,
                                      graph.CONTROL_QOS)
        self.node.create_subscription(NodeReport, graph.REPORT_TOPIC, self._on_report,
                                      graph.CONTROL_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      graph.DATA_QOS)
        self.node.create_subscription(CalibrationResult, '/calibration/result',
                                      self.results.append, graph.DATA_QOS)
        self.node.create_subscription(TurnDecision, '/calibration/turn', self._on_turn,
                                      graph.DATA_QOS)
        # rclpy's executor costs about 0.5 ms of Python per status message at a fast run's
        # rate; the nodes' lean loop serves these subscriptions (all made above) as well
        self.executor = LeanExecutor(self.node)

    def _on_turn(self, msg) -> None:
        self.turns[from_msg(msg.header.stamp)] = msg

    def _on_diagnostics(self, msg) -> None:
        self.diagnostics[from_msg(msg.header.stamp)] = msg

    def _on_status(self, msg) -> None:
        self.status[msg.node] = msg
        if msg.state in ('synced', 'applied', 'finished'):
            self.acks[(msg.node, msg.seq)] = msg
        if msg.node == self.progress_node:
            self.progress_time = msg.sim_time
            self.last_progress_wall = time.monotonic()

    def _on_report(self, msg) -> None:
        if msg.state == 'ready':
            self.ready.add(msg.node)
        else:
            self.reports[msg.node] = dict(zip(msg.topics, msg.counts))

    def spin(self, seconds: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=seconds)
        self.check_children()
        now = time.monotonic()
        if self.external and now - self._graph_polled > GRAPH_POLL_S:
            self._graph_polled = now
            self.check_external()
        if now - self._rss_sampled > 1.0:
            self._rss_sampled = now
            for p in self.procs:
                p.sample_peak_rss()

    def check_children(self) -> None:
        for p in self.procs:
            code = p.poll()
            if code is not None and not self.stopping:
                detail = p.last_error()
                raise RunFailed(f'node {p.name} exited with code {code}'
                                + (f': {detail}' if detail else ''))
        if self.server is not None and not self.stopping:
            code = self.server.poll()
            if code is not None:
                detail = self.server.last_error()
                raise RunFailed(f'the discovery server exited with code {code}'
                                + (f': {detail}' if detail else ''))

    def check_external(self) -> None:
        """An external node that has left the graph (or is on it twice) ends the run."""
        if self.stopping or self.node is None:
            return
        problem = self.watch.update(n for n, _ in self.node.get_node_names_and_namespaces())
        if problem:
            raise RunFailed(problem)

    def wait_ready(self) -> None:
        """Until every node has said it is ready. External nodes get --external-wait to
        appear; the nodes started here get STARTUP_TIMEOUT_S from when they have."""
        t0 = time.monotonic()
        deadline = t0 + STARTUP_TIMEOUT_S
        wanted = set(self.nodes)
        n_plan = graph.expected_subscribers('/maneuver/plan', self.nodes) \
            if 'attitude_controller' in self.nodes else 0
        if self.external:
            self.announce_external()
        while not (wanted <= self.ready and self.plan_pub.get_subscription_count() >= n_plan):
            now = time.monotonic()
            waiting = [n for n in self.external if n not in self.ready]
            if waiting:
                if now - t0 > self.external_wait_s:
                    raise RunFailed(f'external nodes not ready after '
                                    f'{self.external_wait_s:g} s: {", ".join(waiting)}')
                deadline = max(deadline, now + STARTUP_TIMEOUT_S)
            elif now > deadline:
                missing = sorted(wanted - self.ready) or ['orchestrator /maneuver/plan']
                raise RunFailed(f'nodes not ready after {STARTUP_TIMEOUT_S:g} s: '
                                + ', '.join(missing))
            self.spin(0.05)
        for p in self.procs:
            p.sample_start_cpu()

    def announce_external(self) -> None:
        """One line on stderr: what to start where (the run waits for it)."""
        files = f'{self.out.resolve()}/params.yaml'
        plant = [n for n in self.external if n in PLANT_NODES]
        how = f'--ros-args --params-file {files}'
        if plant:
            how += f' (and --params-file {self.out.resolve()}/truth.yaml for ' \
                   f'{", ".join(plant)})'
        over = f', DDS profile {self.profile}' if self.profile else ''
        print(f'run_all.py: waiting up to {self.external_wait_s:g} s for '
              f'{", ".join(self.external)} on ROS_DOMAIN_ID {self.domain_id}{over}: start '
              f'each with {how}', file=sys.stderr, flush=True)

    def command(self, command: str, t_end: float = 0.0) -> int:
        from aist_selfdiag_msgs.msg import SimCommand

        self.seq += 1
        self.cmd_pub.publish(SimCommand(seq=self.seq, command=command, t_end=float(t_end)))
        return self.seq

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

    def collect_counts(self, published_here: dict[str, int],
                       timeout: float = 60.0) -> dict[str, Any]:
        """Ask every node for its counts until the recorder has recorded all of them."""
        deadline = time.monotonic() + timeout
        while True:
            self.reports.clear()
            self.command('report')
            t_ask = time.monotonic()
            wanted = set(self.nodes)
            while not wanted <= set(self.reports) and time.monotonic() - t_ask < 5.0:
                self.spin(0.05)
            published = dict(published_here)
            for n in self.nodes:
                if n != 'recorder':
                    published.update(self.reports.get(n, {}))
            recorded = self.reports.get('recorder', {})
            if wanted <= set(self.reports) and ('recorder' not in self.nodes or all(
                    recorded.get(t, -1) == c for t, c in published.items())):
                return {'published': published, 'recorded': recorded}
            if time.monotonic() > deadline:
                missing = {t: (c, recorded.get(t)) for t, c in published.items()
                           if recorded.get(t) != c}
                raise RunFailed(f'recorder did not record every message: {missing}')
            self.spin(0.2)

    def usage(self) -> dict[str, Any]:
        """CPU seconds, peak RSS and the parameter files of every process of the run."""
        import resource

        own = resource.getrusage(resource.RUSAGE_SELF)
        out = {p.name: {**(p.usage or {}), 'max_rss_mb': p.peak_rss_mb,
                        'params_files': [f.name for f in p.params_files]} for p in self.procs}
        out.update({n: {'external': True} for n in self.external})
        for p in self.procs:
            if p.start_cpu_s is not None:
                out[p.name]['start_cpu_s'] = p.start_cpu_s
        out['orchestrator'] = {'cpu_s': own.ru_utime + own.ru_stime,
                               'max_rss_mb': own.ru_maxrss / 1024.0}
        return out

    def shutdown(self) -> None:
        for p in self.procs:
            p.sample_peak_rss()
        self.stopping = True
        if self.node is not None:
            try:
                self.command('shutdown')
                for _ in range(5):
                    self.executor.spin_once(timeout_sec=0.02)
            except Exception:  # noqa: BLE001 - context may already be gone
                pass
        wait_all(self.procs, 10.0)
        for p in self.procs:
            p.stop()
        if self.server is not None:
            self.server.stop()
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
        if 'rclpy' in sys.modules:  # also when a signal came between init and the node
            import rclpy

            if rclpy.ok():
                rclpy.shutdown()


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
        self.session = GraphSession(self.params, self.out, graph.LIVE_NODES,
                                    single_process=args.single_process,
                                    external_names=external_nodes(args.external,
                                                                  graph.LIVE_NODES),
                                    profile=dds_profile(args.dds_profile),
                                    external_wait_s=args.external_wait)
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
        while t_ns not in s.diagnostics and time.monotonic() < deadline:
            s.spin(0.05)
        msg = s.diagnostics.get(t_ns)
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
        self.session = GraphSession(self.params, self.out, graph.REPLAY_NODES,
                                    single_process=args.single_process,
                                    external_names=external_nodes(args.external,
                                                                  graph.REPLAY_NODES),
                                    profile=dds_profile(args.dds_profile),
                                    external_wait_s=args.external_wait)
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
        diags = [self.session.diagnostics[k] for k in sorted(self.session.diagnostics)]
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


ADAPTIVE_INDEX = 1000  # plans of adaptive phase i: indices 1000 (i + 1) + k
TURN_WAIT_S = 60.0  # wall s the calibrator may take for a turn decision (tens of
                   # candidates when it chooses the angle too, on a loaded machine)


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


class Progress:
    """Progress over simulated time with the phase and the real-time factor.

    On a terminal a tqdm bar; otherwise (a log file, a pipe) one plain line each time the
    run passes another tenth of its simulated time, e.g.
    'run_all.py: 30% 3600/12000 sim s, phase hold, RTF 117x, 30.8 wall s'.
    """

    def __init__(self, total_s: float, enabled: bool, t0_s: float = 0.0, stream=None):
        self.t0 = time.monotonic()
        self.offset = t0_s
        self.total = max(float(total_s), 1e-9)
        self.stream = sys.stderr if stream is None else stream
        self.bar = None
        self.plain = False
        self.tenths = 0  # tenths of the total already written (plain lines)
        if enabled and _is_terminal(self.stream):
            from tqdm import tqdm

            self.bar = tqdm(total=round(total_s), unit='sim s', dynamic_ncols=True,
                            file=self.stream, bar_format='{l_bar}{bar}| {n:.0f}/{total:.0f} '
                            'sim s [{elapsed}<{remaining}{postfix}]')
        else:
            self.plain = enabled
        self.last = 0.0

    def update(self, sim_time: float, phase: str) -> None:
        done = sim_time - self.offset
        if not (self.bar or self.plain) or done <= self.last:
            return
        wall = time.monotonic() - self.t0
        rtf = done / max(wall, 1e-9)
        if self.bar is not None:
            self.bar.update(done - self.last)
            self.bar.set_postfix_str(f'{phase}, RTF {rtf:.0f}x', refresh=False)
        else:
            tenths = min(10, int(done / self.total * 10 * (1 + 1e-12)))
            if tenths > self.tenths:
                self.tenths = tenths
                self.stream.write(f'run_all.py: {tenths * 10}% {done:.0f}/{self.total:.0f} '
                                  f'sim s, phase {phase}, RTF {rtf:.0f}x, {wall:.1f} wall s\n')
                self.stream.flush()
        self.last = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.plain = False


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or closed
        return False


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
