"""A node's start-up trace (``AVC_TRACE=1``): what it matched, sent and received, per topic.

A development aid, no part of the data path: :class:`avc_common.node_base.AvcNode` wraps its
publishers and subscriptions with it when the environment asks (``./avc launch`` passes the
variable on). It is what showed the cause of the rig's start-up hang (docs/ARCHITECTURE.md,
"Start-up of a free-running rig").
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

from rclpy.node import Node

#: Environment variable that turns the start-up trace on (``AVC_TRACE=1``; see TopicTrace).
TRACE_ENV = 'AVC_TRACE'


def first_sample_of(msg: Any) -> int | None:
    """first_sample (SignalFrame) or valid_from (SecondaryPath) of a message or its CDR bytes."""
    for name in ('first_sample', 'valid_from'):
        if hasattr(msg, name):
            return int(getattr(msg, name))
    if isinstance(msg, bytes):
        from avc_common.frames import _frame_fields_le
        fields = _frame_fields_le(msg)
        return None if fields is None else int(fields.first_sample)
    return None


class TopicTrace:
    """What a node sent, received and matched, per topic (a development aid: ``AVC_TRACE=1``).

    Logs each publisher's and subscription's matched events (both sides of a DDS match are
    separate: the writer may count a reader that has not matched the writer yet), the first
    message out and in on each topic with the matched count at that moment, and on demand
    (:meth:`summary`: the bridge's handshake failure, the end of :func:`run_node`) every
    topic's count, last first_sample and matched count. Times are wall clock [s], comparable
    across the processes of a graph.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.pubs: dict[str, tuple[Any, list[Any]]] = {}  # topic -> (publisher, [n, last])
        self.subs: dict[str, tuple[Any, list[Any]]] = {}

    def log(self, text: str) -> None:
        print(f'[trace {time.time():.6f}] [{self.node.get_name()}] {text}', file=sys.stderr,
              flush=True)

    def publisher_events(self, topic: str) -> Any:
        from rclpy.event_handler import PublisherEventCallbacks
        return PublisherEventCallbacks(matched=lambda info: self.log(
            f'pub {topic}: matched, {info.current_count} subscriptions '
            f'(change {info.current_count_change:+d})'))

    def subscription_events(self, topic: str) -> Any:
        from rclpy.event_handler import SubscriptionEventCallbacks
        return SubscriptionEventCallbacks(matched=lambda info: self.log(
            f'sub {topic}: matched, {info.current_count} publishers '
            f'(change {info.current_count_change:+d})'))

    def wrap_publisher(self, pub: Any) -> None:
        topic, seen = pub.topic_name, [0, None]
        self.pubs[topic] = (pub, seen)
        publish = pub.publish

        def traced(msg: Any) -> None:
            seen[0] += 1
            seen[1] = first_sample_of(msg)
            if seen[0] == 1:
                self.log(f'pub {topic}: first message out ({seen[1]}), '
                         f'{pub.get_subscription_count()} subscriptions matched')
            publish(msg)

        pub.publish = traced

    def wrap_callback(self, topic: str, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        seen = [0, None]
        self.subs[topic] = (None, seen)

        def traced(msg: Any) -> None:
            seen[0] += 1
            seen[1] = first_sample_of(msg)
            if seen[0] == 1:
                sub = self.subs[topic][0]
                self.log(f'sub {topic}: first message in ({seen[1]}), '
                         f'{sub.get_publisher_count() if sub else "?"} publishers matched')
            callback(msg)

        return traced

    @staticmethod
    def _count(count: Callable[[], int] | None) -> int | str:
        try:
            return count() if count is not None else '?'
        except Exception:  # the context is gone (SIGINT): unknown
            return '?'

    def summary(self, why: str) -> None:
        """Log every topic's count, last first_sample and matched count."""
        parts = [f'out {t}: {n} (last {last}), {self._count(p.get_subscription_count)} subs'
                 for t, (p, (n, last)) in self.pubs.items()]
        parts += [f'in {t}: {n} (last {last}), '
                  f'{self._count(s.get_publisher_count if s else None)} pubs'
                  for t, (s, (n, last)) in self.subs.items()]
        self.log(f'summary ({why}): ' + '; '.join(parts))



__all__ = ['TRACE_ENV', 'TopicTrace', 'first_sample_of']
