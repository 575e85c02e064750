"""Who may publish on the topics of a live evaluation, and whether every message the evaluator
took can only have come from them.

Without DDS Security any participant on the domain may publish on any topic, and rclpy on
Jazzy gives a callback no publisher gid (its MessageInfo has timestamps and sequence numbers
only). :class:`GraphTrust` therefore combines what is observable: the ROS graph (who publishes
on each topic, by node name and endpoint gid), the subscription's matched-publisher count
(DDS matching, which sees a writer the graph may not list yet), each message's publication
sequence number (one writer's are strictly increasing, two writers' interleave), and, with
Fast DDS, the process id and host id in every gid's GUID prefix. Any sign that a second writer
reached a topic it reads, or that the node named as the predictor is not the process the
launcher started, is a *violation*; the evaluator then writes no metrics and exits 1.
What this can and cannot guarantee: docs/ROS_INTERFACE.md, "Trust".
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from rclpy.node import Node

#: eProsima's RTPS vendor id: the first two bytes of a Fast DDS GUID prefix (and rmw gid).
FASTDDS_VENDOR = (0x01, 0x0F)
#: Shortest time between two graph scans unless forced, seconds.
SCAN_PERIOD_S = 0.2


def gid_text(gid: bytes | list[int]) -> str:
    """An endpoint gid as dotted hex, as logged."""
    return '.'.join(f'{b:02x}' for b in gid)


def gid_process(gid: bytes | list[int]) -> tuple[int, int] | None:
    """``(host id, low 16 bits of the process id)`` of a Fast DDS endpoint gid, else None.

    Fast DDS builds a participant's GUID prefix from the vendor id (bytes 0-1), a host id
    (bytes 2-3) and the process id (bytes 4-5, little endian); rmw_fastrtps's gid starts with
    that prefix. A participant configured with an explicit ``<prefix>`` can claim any value:
    this identifies honest processes, it does not authenticate.
    """
    data = bytes(gid)
    if len(data) < 6 or tuple(data[:2]) != FASTDDS_VENDOR:
        return None
    return int.from_bytes(data[2:4], 'little'), int.from_bytes(data[4:6], 'little')


def _participant(gid: bytes | list[int]) -> bytes:
    """The GUID prefix (participant) part of an endpoint gid."""
    return bytes(gid)[:12]


@dataclass
class _Topic:
    """One watched topic: who may publish (``'self'`` or ``'predictor'``) and what was seen."""

    name: str
    allowed: str
    subscription: Any = None
    last_sequence: int | None = None
    publishers: dict[str, str] = field(default_factory=dict)  # gid -> node, last scan
    held: Any = None  # the last message taken before its publisher was identified


class GraphTrust:
    """Watches the evaluation's topics for publishers other than the evaluator (on what it
    publishes) and the predictor (on what it reads).

    Args:
        node: The evaluator node (its graph queries and its own name).
        predictor_node: Fully qualified name of the predictor; empty = whichever single node
            first publishes on an output topic.
        predictor_pid: The predictor's process id as its launcher knows it (0 = not checked):
            its publishers must carry that process (and this host) in their gids.

    Attributes:
        violations: What was seen that the metrics cannot be defended against, in order.
        trusted: ``gid -> node`` of the predictor's publishers identified so far.
    """

    def __init__(self, node: Node, predictor_node: str, predictor_pid: int = 0) -> None:
        self._node = node
        self.predictor_node = predictor_node
        self.predictor_pid = predictor_pid
        self._own_name = node.get_fully_qualified_name()
        self._own_pid = os.getpid() & 0xFFFF
        self._topics: dict[str, _Topic] = {}
        self.violations: list[str] = []
        self.trusted: dict[str, str] = {}
        self._participants: set[bytes] = set()
        self._host: int | None = None
        self._next_scan = 0.0

    # --- what is watched ------------------------------------------------------------------

    def watch_inputs(self, topics: Iterable[str]) -> None:
        """Topics the evaluator publishes and the predictor reads: no one else may publish."""
        for topic in topics:
            self._topics[topic] = _Topic(topic, 'self')

    def watch_output(self, topic: str, subscription: Any = None) -> None:
        """A topic the evaluator reads (``subscription`` its reader): only the predictor may
        publish there."""
        self._topics[topic] = _Topic(topic, 'predictor', subscription)

    # --- checks ---------------------------------------------------------------------------

    def violate(self, reason: str) -> None:
        """Record a violation (each distinct one once) and log it."""
        if reason not in self.violations:
            self.violations.append(reason)
            self._node.get_logger().error(f'untrusted evaluation: {reason}')

    def message(self, topic: str, info: Mapping[str, Any] | None) -> bool:
        """Check one message taken from the output ``topic``: True if it can only have come
        from the predictor; else the violation is recorded and False returned."""
        watched = self._topics[topic]
        sequence = None if info is None else info.get('publication_sequence_number')
        if sequence is not None and sequence > 0:
            if watched.last_sequence is not None and sequence <= watched.last_sequence:
                self.violate(f'messages on {topic} come from more than one writer '
                             f'(publication sequence number {sequence} after '
                             f'{watched.last_sequence})')
            watched.last_sequence = max(sequence, watched.last_sequence or 0)
        if watched.subscription is not None:
            matched = watched.subscription.get_publisher_count()
            if matched > len(watched.publishers):
                self.scan(force=True)
                if matched > len(watched.publishers):
                    self.violate(f'{matched} publishers are matched on {topic}, but the ROS '
                                 f'graph lists {len(watched.publishers)}: an unidentified '
                                 'writer may have sent this message')
        if not any(gid in self.trusted for gid in watched.publishers):
            self.scan(force=True)  # its publisher may have been discovered since the last scan
        return not self.violations and any(g in self.trusted for g in watched.publishers)

    def hold(self, topic: str, item: Any) -> None:
        """Keep ``item``, taken from ``topic`` while :meth:`message` could not attribute it
        yet (a latched message arrives once, possibly before discovery names its writer),
        for :meth:`released`."""
        self._topics[topic].held = item

    def released(self, topic: str) -> Any:
        """The item :meth:`hold` kept, once the predictor is identified as the only
        publisher of ``topic`` and nothing foreign was seen; else None."""
        watched = self._topics[topic]
        if watched.held is None or self.violations or not self.ready(topic):
            return None
        if not all(gid in self.trusted for gid in watched.publishers):
            return None
        if (watched.subscription is not None
                and watched.subscription.get_publisher_count() > len(watched.publishers)):
            return None
        item, watched.held = watched.held, None
        return item

    def ready(self, topic: str) -> bool:
        """True once the predictor is identified as a publisher of ``topic``."""
        self.scan(force=True)
        return any(gid in self.trusted for gid in self._topics[topic].publishers)

    def scan(self, force: bool = False) -> None:
        """Sort the publishers of every watched topic (at most every :data:`SCAN_PERIOD_S`
        unless ``force``); a foreign one is a violation."""
        now = time.monotonic()
        if not force and now < self._next_scan:
            return
        self._next_scan = now + SCAN_PERIOD_S
        self._check_duplicate_predictor()
        for watched in self._topics.values():
            watched.publishers = {}
            for info in self._node.get_publishers_info_by_topic(watched.name):
                gid = gid_text(info.endpoint_gid)
                if info.node_name.startswith('_NODE_NAME_UNKNOWN_'):
                    watched.publishers[gid] = ''  # not discovered yet: judged next scan
                    continue
                name = info.node_namespace.rstrip('/') + '/' + info.node_name
                watched.publishers[gid] = name
                self._judge(watched, gid, name, info.endpoint_gid)

    def unidentified(self) -> list[str]:
        """Topics on which a publisher's node was never identified (for the final check)."""
        return sorted(t.name for t in self._topics.values() if '' in t.publishers.values())

    # --- internals ------------------------------------------------------------------------

    def _predictor_name(self) -> str:
        return self.predictor_node or next(iter(self.trusted.values()), '')

    def _judge(self, watched: _Topic, gid: str, name: str, raw_gid: Any) -> None:
        process = gid_process(raw_gid)
        if watched.allowed == 'self':
            if name != self._own_name or (process is not None and process[1] != self._own_pid):
                self.violate(f'foreign publisher on {watched.name}, which only the evaluator '
                             f'publishes: node {name} (gid {gid})')
            elif process is not None:
                self._host = process[0]
            return
        if gid in self.trusted:
            return
        if name != self._predictor_name() and self._predictor_name():
            self.violate(f'foreign publisher on {watched.name}: node {name} (gid {gid}); only '
                         f'{self._predictor_name()} may publish there')
            return
        if self.predictor_pid:
            pid16 = self.predictor_pid & 0xFFFF
            if process is None:
                self.violate(f'cannot check predictor_pid {self.predictor_pid}: the gids of '
                             f'{name} carry no process id (not Fast DDS)')
                return
            if process[1] != pid16 or (self._host is not None and process[0] != self._host):
                self.violate(f'{name} publishes {watched.name} from another process than '
                             f'predictor_pid {self.predictor_pid} (gid {gid}): not the '
                             'predictor that was started')
                return
        self._participants.add(_participant(raw_gid))
        if len(self._participants) > 1:
            self.violate(f'more than one participant publishes as {name}: two nodes share '
                         'the name (one of them is not the predictor that was checked)')
            return
        self.trusted[gid] = name

    def _check_duplicate_predictor(self) -> None:
        name = self._predictor_name()
        if not name:
            return
        count = sum(1 for node, namespace in self._node.get_node_names_and_namespaces()
                    if namespace.rstrip('/') + '/' + node == name)
        if count > 1:
            self.violate(f'{count} nodes are named {name}: the predictor cannot be told from '
                         'a namesake')
