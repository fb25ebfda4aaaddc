"""In-process delivery between the nodes composed in one process (``--single-process``).

Like rclcpp's intra-process communication: a message that a node of the process publishes
on a graph topic is handed to the process's own subscribers of that topic directly, as the
same canonical CDR bytes that DDS would carry (``wire.to_bytes``). A subscriber with
``raw=True`` gets those bytes, any other a message decoded from them, as over DDS. Only the
shell beneath ``SimNode.publisher()`` and ``SimNode.subscribe()`` changes; the node classes
do not know which way a message came.

The rules:
- **Which topics.** A graph topic (``graph.TOPICS``) is served in the process when the node
  that publishes it in the graph table is one of the process's nodes. Its subscribers in
  the process take it from here and have no DDS subscription of their own, so nothing
  reaches them twice and a publisher outside the process (there is none in a run) is not
  heard. In a replay the player stands in for the publishers of the topics it replays
  (``graph.REPLAYED_TOPICS``), so those are served too when it is in the process. Every
  other topic (``/maneuver/plan`` from the orchestrator, the control topics ``/sim/*``,
  ``/clock`` in a replay) goes over DDS as before.
- **DDS publication.** The DDS publisher of a served topic still exists, so that a reader
  outside the process (the orchestrator on ``/diagnostics`` and ``/calibration/result``, a
  user's ``ros2 topic echo``, a recorder in another process) finds and matches it. A
  message goes out on it only while it has a matched subscription: since the process's
  own subscribers of the topic have none, every matched one is a reader this delivery does
  not serve (another process, or an rclpy-internal reader such as each node's time source
  on ``/clock``). The counts are asked at the start of every spin of the executor's loop
  (``refresh``), not at every publication (rclcpp asks there, but here the question costs
  more than the rest of a publication). The readers a run waits for are matched before the
  nodes say they are ready, so they get every message; a reader that joins later gets the
  messages from the next spin on (at most ``LeanExecutor``'s DRAIN_LIMIT deliveries
  later), as it would from a volatile DDS topic once matched.
- **Order.** A publication queues one entry (the topic's subscribers, the bytes); the
  executor's loop (``LeanExecutor.spin_once``) takes the entries first in, first out and
  hands each to its subscribers in the order they subscribed. So every subscriber gets
  each topic's messages in publication order, as a DDS writer delivers them, and a
  callback that publishes while it is called only adds to the queue: nothing recurses.
  Across topics the order may differ from DDS's, which the nodes do not depend on (each
  processes by stamp); the recorder writes the messages sorted by stamp and topic
  (``bag.writer``), so the bag is the same file, byte for byte, as a separate-process
  run's.
- **Readiness.** A node's counts of matched peers (``SimNode._matched``) add the process's
  own publishers and subscribers of a served topic to DDS's.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from aist_selfdiag.runtime import graph

Handler = Callable[[bytes], None]


class LocalDelivery:
    """The in-process subscribers of the served topics and the queue of their deliveries."""

    def __init__(self, nodes: Iterable[str]):
        self.nodes = frozenset(nodes)
        self.subscribers: dict[str, list[Handler]] = {}
        self.publishers: dict[str, int] = {}
        self.queue: deque[tuple[list[Handler], bytes]] = deque()
        self._dds: list[tuple[Any, list[bool]]] = []  # (DDS publisher, [reader outside?])

    def serves(self, topic: str) -> bool:
        """Whether the topic's publisher in the graph table is one of this process's nodes
        (in a replay the player stands in for the publishers of the replayed topics)."""
        if 'player' in self.nodes and topic in graph.REPLAYED_TOPICS:
            return True
        try:
            return graph.topic(topic).publisher in self.nodes
        except KeyError:
            return False

    def add_publisher(self, topic: str, dds_publisher: Any) -> tuple[list[Handler], list[bool]]:
        """Count a publisher of a served topic. Returns the topic's subscriber list (it
        grows as nodes subscribe) and a one-element list that says whether the DDS
        publisher has a reader (kept up to date by ``refresh``)."""
        self.publishers[topic] = self.publishers.get(topic, 0) + 1
        outside = [dds_publisher.get_subscription_count() > 0]
        self._dds.append((dds_publisher, outside))
        return self.subscribers.setdefault(topic, []), outside

    def refresh(self) -> None:
        """Ask every served topic's DDS publisher whether a reader is matched."""
        for pub, outside in self._dds:
            outside[0] = pub.get_subscription_count() > 0

    def add_subscriber(self, topic: str, handler: Handler) -> LocalSubscription:
        """A subscriber of a served topic; handler takes the CDR bytes."""
        self.subscribers.setdefault(topic, []).append(handler)
        return LocalSubscription(self, topic)

    def subscriber_count(self, topic: str) -> int:
        return len(self.subscribers.get(topic, ()))

    @property
    def pending(self) -> bool:
        return bool(self.queue)

    def drain(self, limit: int) -> int:
        """Hand over up to ``limit`` queued messages, first in first out, including those
        the callbacks publish meanwhile; returns how many were handed over."""
        queue = self.queue
        popleft = queue.popleft
        n = 0
        while queue and n < limit:
            handlers, data = popleft()
            for handler in handlers:
                handler(data)
            n += 1
        return n


class LocalSubscription:
    """Stands for a subscription served in the process where the node shell counts peers."""

    def __init__(self, delivery: LocalDelivery, topic: str):
        self._delivery = delivery
        self.topic = topic

    def get_publisher_count(self) -> int:
        """The process's own publishers of the topic (a served topic has no other)."""
        return self._delivery.publishers.get(self.topic, 0)
