"""One run's graph session: its node processes, the orchestrator's own ROS node, commands.

GraphSession starts the nodes on the run's DDS domain (or waits for those started
elsewhere), serves the orchestrator's subscriptions, sends the commands and waits for
their acknowledgements, and stops everything at the end. Both LiveRun and ReplayRun drive
one; the signal deferral is here because it guards the session's child processes, and so
are the checks of the options that shape a session (--out's default, --external,
--dds-profile), which both runs use. It imports neither the runs nor the command line.
"""

from __future__ import annotations

import os
import signal
import struct
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from aist_selfdiag.runtime import external, graph
from aist_selfdiag.runtime.config import ConfigError, num, write_params_file
from aist_selfdiag.runtime.knowledge import PLANT_NODES, nominal_params
from aist_selfdiag.runtime.processes import DomainLease, NodeProcess, wait_all
from aist_selfdiag.runtime.stamps import from_msg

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
        # /diagnostics by stamp (ns) as CDR, decoded only when read (diagnostic()): a replay
        # receives one every 10 s of bag, and decoding them all took most of this process's
        # CPU while the calibrator and the player wanted the cores
        self._diagnostics: dict[int, bytes] = {}
        self.turns: dict[int, Any] = {}  # /calibration/turn by stamp, ns
        self.results: list[Any] = []
        self.progress_time = 0.0
        self.progress_node = 'dynamics'
        self.last_progress_wall = time.monotonic()
        self.seq = 0
        self.node = None
        self.stopping = False
        self._rss_sampled = 0.0


    @classmethod
    def from_args(cls, params: dict[str, Any], out: Path, nodes: tuple[str, ...],
                  args) -> GraphSession:
        """A session shaped by run_all.py's options: --single-process, --external,
        --dds-profile and --external-wait."""
        return cls(params, out, nodes, single_process=args.single_process,
                   external_names=external_nodes(args.external, nodes),
                   profile=dds_profile(args.dds_profile), external_wait_s=args.external_wait)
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
        self._diagnostic_type = DiagnosticArray
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      graph.DATA_QOS, raw=True)
        self.node.create_subscription(CalibrationResult, '/calibration/result',
                                      self.results.append, graph.DATA_QOS)
        self.node.create_subscription(TurnDecision, '/calibration/turn', self._on_turn,
                                      graph.DATA_QOS)
        # rclpy's executor costs about 0.5 ms of Python per status message at a fast run's
        # rate; the nodes' lean loop serves these subscriptions (all made above) as well
        self.executor = LeanExecutor(self.node)

    def _on_turn(self, msg) -> None:
        self.turns[from_msg(msg.header.stamp)] = msg

    def _on_diagnostics(self, data: bytes) -> None:
        sec, nanosec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
        self._diagnostics[sec * 1_000_000_000 + nanosec] = data

    def has_diagnostic(self, t_ns: int) -> bool:
        """Whether /diagnostics stamped t_ns has arrived."""
        return t_ns in self._diagnostics

    def diagnostic(self, t_ns: int) -> Any | None:
        """The /diagnostics message stamped t_ns (diagnostic_msgs/DiagnosticArray), or None."""
        from rclpy.serialization import deserialize_message

        data = self._diagnostics.get(t_ns)
        return None if data is None else deserialize_message(data, self._diagnostic_type)

    def all_diagnostics(self) -> list[Any]:
        """Every /diagnostics message received, in stamp order."""
        return [self.diagnostic(t) for t in sorted(self._diagnostics)]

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
