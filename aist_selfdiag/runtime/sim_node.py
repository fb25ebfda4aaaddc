"""Common shell of the simulation nodes: parameters, counted publishers, readiness, commands.

A node is ready when every publisher and subscription it has on the graph's topics is
matched with the peers the graph table expects; it then says so on /sim/node_report. On a
"report" command it publishes how many messages it sent per topic, so the orchestrator
can check that the bag holds all of them. Nodes composed in one process with in-process
delivery (``run_nodes`` with a ``LocalDelivery``, see ``inproc``) hand each other the
graph topics directly; the shell below ``publisher()`` and ``subscribe()`` does that.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Sequence
from typing import Any, Callable

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from aist_selfdiag.runtime import graph, profiling, wire
from aist_selfdiag.runtime.config import ConfigError
from aist_selfdiag.runtime.inproc import LocalDelivery
from aist_selfdiag.runtime.knowledge import is_truth_key
from aist_selfdiag.runtime.lean_executor import LeanExecutor
from aist_selfdiag_msgs.msg import NodeReport, SimCommand, SimStatus

IDLE_WAIT_S = 0.5  # longest wait for a message; also how late a stop signal is seen

# The in-process delivery of the nodes being made in this process (set by run_nodes).
_local: LocalDelivery | None = None


class SimNode(Node):
    """Base of every node in the graph; subclasses create topics, then call ``start()``.

    ``side`` says which side of the knowledge boundary a node is on (DESIGN 4a): 'plant'
    (may read the drawn truth), 'onboard' (flight software: refuses to start with any
    truth parameter) or 'ground' (recorder, player).
    """

    side = 'ground'

    def __init__(self, name: str):
        super().__init__(
            name,
            automatically_declare_parameters_from_overrides=True,
            allow_undeclared_parameters=True,
            start_parameter_services=False,
        )
        if not self.get_parameter('use_sim_time').value:
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.params: dict[str, Any] = {
            k: p.value for k, p in self.get_parameters_by_prefix('').items()
        }
        if self.side == 'onboard':
            leaked = sorted(k for k in self.params if is_truth_key(k))
            if leaked:
                raise ConfigError(f'on-board node {name} was given the truth parameter '
                                  f'{leaked[0]} ({len(leaked)} in all); it may see only '
                                  'nominal parameters')
        nodes = self.params.get('graph.nodes') or list(graph.LIVE_NODES)
        self.graph_nodes: tuple[str, ...] = tuple(nodes)
        self.counts: dict[str, int] = {}
        self._pubs: dict[str, Any] = {}
        self._subs: dict[str, Any] = {}
        self._local = _local
        self._last_seq = 0
        self.finished = False
        self._ready_sent = False
        self._status_pub = None
        self._report_pub = self.create_publisher(NodeReport, graph.REPORT_TOPIC,
                                                 graph.CONTROL_QOS)
        self.create_subscription(SimCommand, graph.COMMAND_TOPIC, self._on_command,
                                 graph.CONTROL_QOS)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._ready_timer = self.create_timer(0.05, self._check_ready, clock=wall)

    # --- topics -----------------------------------------------------------------------
    def publisher(self, name: str) -> Callable[[Any], None]:
        """A publish function for a graph topic that counts what it sends.

        It takes a rosbags message (see ``wire``) and publishes its canonical CDR bytes
        (or takes such bytes, made by the node, as they are). On
        a topic served in the process (``inproc``) the bytes are queued for the process's
        subscribers, and go out on DDS only while a reader is matched there.
        """
        pub = self.create_publisher(ros_class(graph.topic(name).msgtype), name,
                                    graph.DATA_QOS)
        self._pubs[name] = pub
        self.counts[name] = 0
        publish = pub.publish
        to_bytes = wire.to_bytes
        counts = self.counts
        local = self._local
        if local is None or not local.serves(name):
            def send(msg: Any) -> None:
                publish(msg if type(msg) is bytes else to_bytes(msg))
                counts[name] += 1

            return send

        handlers, outside = local.add_publisher(name, pub)
        put = local.queue.append

        def send_local(msg: Any) -> None:
            data = msg if type(msg) is bytes else to_bytes(msg)
            if handlers:
                put((handlers, data))
            if outside[0]:
                publish(data)
            counts[name] += 1

        return send_local

    def subscribe(self, name: str, msg_class: type, callback: Callable[[Any], None],
                  raw: bool = False) -> None:
        """Subscribe to a graph topic with the graph's QoS.

        Messages are taken as CDR bytes and decoded into rosbags messages (``wire.decoder``;
        about three times faster than rclpy's conversion here); with raw=True the callback
        gets the bytes. A topic
        served in the process (``inproc``) is taken from there, with no DDS subscription.
        """
        if raw:
            handler = callback
        else:
            decode = wire.decoder(_msgtype(msg_class))

            def handler(data: bytes) -> None:
                callback(decode(data))

        if self._local is not None and self._local.serves(name):
            self._subs[name] = self._local.add_subscriber(name, handler)
            return
        self._subs[name] = self.create_subscription(msg_class, name, handler,
                                                    graph.DATA_QOS, raw=True)

    # --- readiness and reports ---------------------------------------------------------
    def expected_publishers(self, name: str) -> int:
        """Publishers a subscription must see before the run starts."""
        return 1

    def _matched(self) -> bool:
        local = self._local
        for name, pub in self._pubs.items():
            n = pub.get_subscription_count()
            if local is not None and local.serves(name):
                n += local.subscriber_count(name)
            if n < graph.expected_subscribers(name, self.graph_nodes):
                return False
        return all(sub.get_publisher_count() >= self.expected_publishers(name)
                   for name, sub in self._subs.items())

    def _check_ready(self) -> None:
        if self._ready_sent or not self._matched():
            return
        self._ready_sent = True
        self._ready_timer.cancel()
        self._report('ready')

    def _report(self, state: str) -> None:
        msg = NodeReport(node=self.get_name(), state=state)
        msg.topics = list(self.counts)
        msg.counts = [self.counts[t] for t in msg.topics]
        self._report_pub.publish(msg)

    def send_status(self, state: str, seq: int, t_ns: int, steps: int = 0) -> None:
        """Progress on /sim/status: followers report how far they have processed."""
        if self._status_pub is None:
            self._status_pub = self.create_publisher(SimStatus, graph.STATUS_TOPIC,
                                                     graph.CONTROL_QOS)
        self._status_pub.publish(SimStatus(node=self.get_name(), seq=seq,
                                           sim_time=t_ns * 1e-9, state=state, steps=steps))

    def _on_command(self, cmd: SimCommand) -> None:
        if cmd.seq <= self._last_seq:
            return
        self._last_seq = cmd.seq
        if cmd.command == 'report':
            self.on_report()
            self._report('report')
        elif cmd.command == 'shutdown':
            self.finished = True
        else:
            self.on_command(cmd)

    def on_command(self, cmd: SimCommand) -> None:
        """Commands other than report/shutdown; subclasses override."""

    def has_work(self) -> bool:
        """True while the node has work to do between messages (see ``work``)."""
        return False

    def work(self) -> None:
        """A slice of work between spins, for nodes that produce without input (player)."""

    def on_report(self) -> None:
        """Called before the counts are reported (e.g. to flush)."""

    def on_shutdown(self) -> None:
        """Called once after spinning ends (close files)."""


def _msgtype(msg_class: type) -> str:
    """'pkg/msg/Name' of an rclpy message class."""
    pkg = msg_class.__module__.split('.')[0]
    return f'{pkg}/msg/{msg_class.__name__}'


def ros_class(msgtype: str) -> type:
    """The rclpy message class of 'pkg/msg/Name'."""
    pkg, _, name = msgtype.split('/')
    return getattr(__import__(f'{pkg}.msg', fromlist=[name]), name)


def follower_settings(node: SimNode) -> float:
    """Batch wake-ups and lower the CPU priority of a live run's followers.

    The recorder, calibrator and noise estimator are not on the lockstep chain
    (dynamics -> sensors -> controller -> dynamics): taking their queued messages at most
    every ``sim.follower_batch_ms`` wall ms, at nice ``sim.follower_nice`` under
    SCHED_BATCH, leaves the chain's processes the cores when they are woken. Results do
    not depend on it: followers process by stamp, and the dynamics waits for them.
    Returns the executor's batching interval in seconds (0 for every other node).
    """
    if node.get_name() not in graph.FOLLOWERS or 'dynamics' not in node.graph_nodes:
        return 0.0
    nice = int(node.params.get('sim.follower_nice', 0))
    try:
        if nice > 0:
            os.nice(nice)
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (OSError, AttributeError):
        pass  # a scheduling hint only
    return float(node.params.get('sim.follower_batch_ms', 0.0)) / 1000.0


def run_node(factory: Callable[[], SimNode]) -> None:
    """Entry point of a node process."""
    run_nodes([factory])


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def run_nodes(factories: Sequence[Callable[[], SimNode]],
              local: LocalDelivery | None = None) -> None:
    """Entry point of a process with one node, or several composed in one wait set.

    With ``local``, the nodes hand each other the topics it serves directly (``inproc``).

    Spins until every node has been told to shut down; one-line errors, no traceback.
    SIGINT and SIGTERM (a terminal's Ctrl-C reaches every process of the run) only set a
    flag: no exception is raised inside a callback, so the message in hand is finished
    (the recorder never closes its bag in the middle of a write), the loop ends, every
    node's on_shutdown runs and the process exits with 128 + the signal's number.
    """
    stop: list[int] = []

    def on_signal(signum: int, _frame) -> None:
        stop.append(signum)

    # Before rclpy.init, and without rclpy's own handlers (they would raise
    # KeyboardInterrupt wherever the signal lands): a signal during start-up also ends
    # the process cleanly, once the nodes exist.
    for sig in STOP_SIGNALS:
        signal.signal(sig, on_signal)
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    global _local
    nodes: list[SimNode] = []
    code = 0
    _local = local
    profile = None
    try:
        for factory in factories:
            if stop:
                break
            nodes.append(factory())
        # Bursts and a lower priority only for a follower alone in its process.
        coalesce_s = follower_settings(nodes[0]) if len(nodes) == 1 else 0.0
        _local = None
        executor = LeanExecutor(nodes, coalesce_s, local) if nodes else None
        profile = profiling.start('-'.join(n.get_name() for n in nodes))  # only if asked
        while executor and not stop and rclpy.ok() and not all(n.finished for n in nodes):
            busy = any(n.has_work() for n in nodes)
            executor.spin_once(timeout_sec=0.0 if busy else IDLE_WAIT_S)
            for n in nodes:
                if stop:
                    break
                n.work()
    except KeyboardInterrupt:  # only if a handler above was replaced
        code = 130
    except ConfigError as exc:
        print(f'{sys.argv[0]}: {exc}', file=sys.stderr)
        code = 2
    finally:
        _local = None
        profiling.stop(profile)
        for n in nodes:
            try:
                n.on_shutdown()
            finally:
                n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    if stop and code == 0:
        code = 128 + stop[0]
    sys.exit(code)
