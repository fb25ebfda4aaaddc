"""A lean spin loop for one node: one wait set, and every ready subscription drained.

rclpy's SingleThreadedExecutor rebuilds its wait set and runs a coroutine per message,
which costs more than the work of the simulation's nodes. This loop waits on the node's
subscriptions and timers only (the nodes start no parameter services) and, once woken,
takes every queued message of each ready subscription before waiting again. Nodes composed
with in-process delivery (``inproc``) get their queued messages from it after that, first
in first out, up to DRAIN_LIMIT per spin, so that DDS (the orchestrator's commands, the
followers' progress) is looked at again between bursts.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from aist_selfdiag.runtime.inproc import LocalDelivery

DRAIN_LIMIT = 2048  # in-process deliveries per spin at most


class LeanExecutor:
    """Spins one node, or several in one process, whose entities all exist before the
    first spin.

    With coalesce_s > 0 a wake-up by a message is followed by a sleep of that many
    seconds before everything queued is taken, so a burst costs one wake-up, not one
    per message. With local, the in-process deliveries queued are handed over after the
    DDS messages, and the wait does not block while any are left; each spin starts with
    ``local.refresh()`` (which served topics have a reader outside the process).
    """

    def __init__(self, node: Node | Sequence[Node], coalesce_s: float = 0.0,
                 local: LocalDelivery | None = None):
        nodes = [node] if isinstance(node, Node) else list(node)
        self.nodes = nodes
        self.coalesce_s = coalesce_s
        self.local = local
        self.subs = [s for n in nodes for s in n.subscriptions]
        self.timers = [t for n in nodes for t in n.timers]
        self._context = nodes[0].context

    def spin_once(self, timeout_sec: float) -> int:
        """Wait up to timeout_sec, then handle everything ready; returns messages taken."""
        subs, timers, local = self.subs, self.timers, self.local
        if local is not None:
            local.refresh()
            if local.queue:
                timeout_sec = 0.0
        ws = _rclpy.WaitSet(len(subs), 0, len(timers), 0, 0, 0, self._context.handle)
        ws.clear_entities()
        for s in subs:
            ws.add_subscription(s.handle)
        for t in timers:
            ws.add_timer(t.handle)
        ws.wait(int(timeout_sec * 1e9))
        taken = 0
        if timers:
            ready_t = ws.get_ready_entities('timer')
            for t in timers:
                if t.handle.pointer in ready_t and t.handle.is_timer_ready():
                    t.handle.call_timer()
                    t.callback()
        ready = ws.get_ready_entities('subscription')
        if ready and self.coalesce_s > 0.0:
            time.sleep(self.coalesce_s)
            ready = None
        for s in subs:
            if ready is not None and s.handle.pointer not in ready:
                continue
            take, msg_type, raw, callback = s.handle.take_message, s.msg_type, s.raw, s.callback
            while True:
                info = take(msg_type, raw)
                if info is None:
                    break
                callback(info[0])
                taken += 1
        if local is not None:
            taken += local.drain(DRAIN_LIMIT)
        return taken
