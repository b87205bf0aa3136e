"""Record a graph run as a rosbag2 bag (MCAP storage, format version 9) with rosbags.

:class:`Recorder` is an rclpy node that keeps every message of the graph, serialized:

* the lock-step topics it is given up front (the graph's nodes wait until it is matched, see
  ``avc_bringup.graph_params``, so no frame is missed), with the recorder QoS (reliable, keep
  last 1000; transient local for the estimate);
* every other topic that appears while it runs (``/clock``, ``/diagnostics``, ``monitor/*``,
  ...), found by polling the ROS graph, with a QoS compatible with its publishers.

Callbacks only append ``(receive time, bytes)``: nothing is decoded while the graph runs.
:func:`write_bag` then writes the bag with log time = the message's ``header.stamp`` (simulated
time in lock-step; for messages without a header, the last ``/clock`` received before it), and
the run parameters as the bag's custom metadata (``avc/<key>``: JSON)::

    rec = Recorder(context, topics={'plant/error': 'avc_interfaces/msg/SignalFrame'})
    ...spin...
    write_bag(Path('run1/bag'), rec.messages, rec.topics, metadata={'run': {...}})

``ros2 bag info run1/bag`` and ``rosbags``/``mcap`` readers open it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Depth of the recorder's subscriptions (DESIGN.md §8: nothing lost at 10 kHz).
DEPTH = 1000
#: Interface packages whose .msg files are registered in the bag's type store.
OWN_INTERFACES = ('avc_interfaces',)


class Recorder:
    """An rclpy node keeping every message of the given and the discovered topics (serialized).

    :param context: the rclpy context of the node.
    :param topics: topic -> type name ('pkg/msg/Type') subscribed at once.
    :param discover: also subscribe every other topic seen in the graph (polled).
    :param name: node name.
    """

    def __init__(self, context: Any, topics: Mapping[str, str] | None = None,
                 discover: bool = True, name: str = 'recorder',
                 discover_period: float = 0.2) -> None:
        from rclpy.node import Node
        self.node = Node(name, context=context, start_parameter_services=False)
        self._namespace = self.node.get_namespace()
        self.topics: dict[str, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self.qos: dict[str, Any] = {}
        self._subs: dict[str, Any] = {}
        for topic, type_name in (topics or {}).items():
            self.add_topic(topic, type_name)
        self._timer = (self.node.create_timer(discover_period, self.discover) if discover
                       else None)

    def _resolve(self, topic: str) -> str:
        """The absolute name of a topic (relative names are under the node's namespace)."""
        if topic.startswith('/'):
            return topic
        return self._namespace.rstrip('/') + '/' + topic

    def add_topic(self, topic: str, type_name: str, qos: Any = None) -> None:
        """Subscribe ``topic`` (serialized); no-op if it is recorded already."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        full = self._resolve(topic)
        if full in self._subs:
            return
        if qos is None:
            durable = type_name.endswith('/SecondaryPath')
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if durable
                             else DurabilityPolicy.VOLATILE)
        store: list[tuple[int, bytes]] = []
        self.topics[full] = type_name
        self.messages[full] = store
        self.qos[full] = qos
        self._subs[full] = self.node.create_subscription(
            get_message(type_name), full, lambda raw: store.append((time.time_ns(), raw)), qos,
            raw=True)

    def discover(self) -> None:
        """Subscribe the topics that appeared in the graph since the last call."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._subs or not types:
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos or all(i.node_name == self.node.get_name() for i in infos):
                continue
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                              for i in infos)
            durable = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for i in infos)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                             reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                             else ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if durable
                             else DurabilityPolicy.VOLATILE)
            try:
                self.add_topic(topic, types[0], qos)
            except (ValueError, ImportError, AttributeError):
                continue  # a type this process cannot import: not recorded

    def count(self, topic: str) -> int:
        """Messages received on ``topic`` so far."""
        return len(self.messages.get(self._resolve(topic), ()))

    def raw(self, topic: str) -> list[tuple[int, bytes]]:
        """(receive time [ns], serialized message) of ``topic`` in arrival order."""
        return self.messages.get(self._resolve(topic), [])

    def decoded(self, topic: str) -> list[Any]:
        """The messages of ``topic`` as rclpy message objects, in arrival order."""
        from rclpy.serialization import deserialize_message
        cls = get_message(self.topics[self._resolve(topic)])
        return [deserialize_message(raw, cls) for _, raw in self.raw(topic)]

    def stop_discovery(self) -> None:
        """Stop polling the graph for new topics."""
        if self._timer is not None:
            self._timer.cancel()

    def destroy(self) -> None:
        """Stop discovering and destroy the node (the messages stay)."""
        self.stop_discovery()
        self.node.destroy_node()


def get_message(type_name: str) -> type:
    """The Python message class of 'pkg/msg/Type' (rosidl_runtime_py is not in the venv).

    :raises ValueError: for a malformed name; ImportError/AttributeError if it is not there.
    """
    import importlib
    parts = type_name.split('/')
    if len(parts) != 3:
        raise ValueError(f'message type {type_name!r} is not pkg/msg/Type')
    return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])


def typestore_for(type_names: set[str]) -> Any:
    """A rosbags type store (ROS 2 Jazzy) with the project's own interfaces registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    missing = sorted(t for t in type_names if t not in store.types)
    if missing:
        from ament_index_python.packages import get_package_share_directory
        types: dict = {}
        for pkg in OWN_INTERFACES:
            share = Path(get_package_share_directory(pkg)) / 'msg'
            for f in sorted(share.glob('*.msg')):
                types.update(get_types_from_msg(f.read_text(), f'{pkg}/msg/{f.stem}'))
        store.register(types)
    return store


def _qos_of(profile: Any) -> Any:
    """A rosbags Qos record of an rclpy QoSProfile (offered_qos_profiles of the bag)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    never = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)), deadline=never,
               lifespan=never, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=never, avoid_ros_namespace_conventions=False)


def write_bag(path: str | Path, messages: Mapping[str, list[tuple[int, bytes]]],
              topics: Mapping[str, str], metadata: Mapping[str, Any] | None = None,
              qos: Mapping[str, Any] | None = None) -> Path:
    """Write recorded messages as a rosbag2 bag: MCAP storage, format version 9.

    :param path: the bag directory (must not exist).
    :param messages: topic -> [(receive time [ns], serialized CDR message)].
    :param topics: topic -> type name.
    :param metadata: JSON-ready values stored as custom data ``avc/<key>`` (e.g. the run).
    :param qos: topic -> the rclpy QoSProfile it was recorded with (offered QoS of the bag).
    :return: the bag directory.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    used = {t: n for t, n in topics.items() if messages.get(t)}
    store = typestore_for(set(used.values()))
    # every message with its log time: header.stamp, else the last /clock before it
    stamped: list[tuple[int, int, str, bytes]] = []
    merged = sorted((recv, topic, raw) for topic in used for recv, raw in messages[topic])
    last_clock = 0
    with_header = {t: 'header' in store.types[n].__dataclass_fields__ for t, n in used.items()}
    for recv, topic, raw in merged:
        msgtype = used[topic]
        if with_header[topic]:
            st = store.deserialize_cdr(raw, msgtype).header.stamp
            log_time = st.sec * 1_000_000_000 + st.nanosec
        elif msgtype == 'rosgraph_msgs/msg/Clock':
            st = store.deserialize_cdr(raw, msgtype).clock
            log_time = last_clock = st.sec * 1_000_000_000 + st.nanosec
        else:
            log_time = last_clock
        stamped.append((log_time, recv, topic, raw))
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    for key, value in (metadata or {}).items():
        writer.set_custom_data(f'avc/{key}', json.dumps(value, default=str))
    writer.open()
    try:
        conns = {}
        for topic, msgtype in used.items():
            offered = [_qos_of(qos[topic])] if qos and topic in qos else []
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store,
                                                 offered_qos_profiles=offered)
        for log_time, _recv, topic, raw in sorted(stamped, key=lambda s: (s[0], s[1])):
            writer.write(conns[topic], log_time, raw)
    finally:
        writer.close()
    return path


def bag_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic of a bag, read with rosbags."""
    from rosbags.rosbag2 import Reader
    with Reader(Path(path)) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


__all__ = ['DEPTH', 'Recorder', 'bag_counts', 'typestore_for', 'write_bag']
