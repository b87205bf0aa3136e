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

Streaming (``./avc launch GRAPH --record``, ``./avc bag record``): with ``stream=BagStream(...)``
every message is written to the bag as it arrives (log time = the header stamp of the
project's frames and estimates, parsed from the CDR bytes; a Clock's time; for every other
message, /diagnostics and /rosout included, whose stamps are the nodes' wall clocks, the last
/clock), in MCAP chunks of at most :data:`CHUNK_BYTES` that are closed and flushed to
the file at once (and at least every :data:`CHUNK_SECONDS` of wall time), so a recorder killed
with SIGKILL leaves every complete chunk readable (:func:`recover_bag` rewrites such a bag);
``keep=False`` then keeps nothing in memory. The run parameters are also written at the start,
as ``avc_metadata.json`` next to the MCAP file (they survive a SIGKILL).

Every chunk carries the CRC-32 of its records (rosbags' writer leaves it 0; :func:`open_writer`
writes it), so that a damaged chunk is found (avc_bringup.bag_check). ``ros2 bag info
run1/bag`` and ``rosbags``/``mcap`` readers open it.
"""

from __future__ import annotations

import json
import math
import struct
import time
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from avc_bringup.bag_check import CHUNK_CRC_OFFSET, scan_mcap

#: Depth of the recorder's subscriptions (DESIGN.md §8: nothing lost at 10 kHz).
DEPTH = 1000
#: Interface packages whose .msg files are registered in the bag's type store.
OWN_INTERFACES = ('avc_interfaces',)
#: Streaming: an MCAP chunk is closed (and flushed to the file) once it holds this many bytes.
CHUNK_BYTES = 64 * 1024
#: Streaming: ... or once it is this old [s of wall time] (a slow stream is not held back).
CHUNK_SECONDS = 0.5
#: Topics of every graph that a discovering recorder subscribes from the start (reliable, as
#: their publishers in avc_common.node_base and the plant node).
GRAPH_TOPICS = {'/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
                '/clock': 'rosgraph_msgs/msg/Clock'}
#: Sidecar file of a streamed bag with the run parameters (written at the start).
SIDECAR = 'avc_metadata.json'


class Recorder:
    """An rclpy node keeping every message of the given and the discovered topics (serialized).

    :param context: the rclpy context of the node.
    :param topics: topic -> type name ('pkg/msg/Type') subscribed at once.
    :param discover: also subscribe every other topic seen in the graph (polled).
    :param name: node name.
    """

    def __init__(self, context: Any, topics: Mapping[str, str] | None = None,
                 discover: bool = True, name: str = 'recorder',
                 discover_period: float = 0.2, stream: BagStream | None = None,
                 keep: bool = True) -> None:
        """:param stream: also write every message to this bag as it arrives.
        :param keep: keep the messages in memory (``messages``); only counted if False."""
        from rclpy.node import Node
        self.node = Node(name, context=context, start_parameter_services=False)
        self.stream = stream
        self.keep = keep
        self.counts: dict[str, int] = {}
        self._namespace = self.node.get_namespace()
        self.topics: dict[str, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self.qos: dict[str, Any] = {}
        self._subs: dict[str, Any] = {}
        for topic, type_name in (topics or {}).items():
            self.add_topic(topic, type_name)
        if discover:
            # Every graph has these; subscribed now rather than when polling finds them, so that
            # the first /diagnostics (once a second, and at a node's end) are not missed.
            for topic, type_name in GRAPH_TOPICS.items():
                self.add_topic(topic, type_name)
        # With an executor: these timers. Polled (:meth:`poll`, no executor): the same work.
        self._discover_period = discover_period
        self._next_discover = 0.0 if discover else math.inf
        self._timer = (self.node.create_timer(discover_period, self.discover) if discover
                       else None)
        from avc_common.node_base import DRAIN_PERIOD_S
        self._drain_timer = self.node.create_timer(DRAIN_PERIOD_S, self.drain)

    def poll(self) -> int:
        """Take every queued message (and discover new topics when due); return how many.

        For a recorder whose node is in no executor. An executor wakes its thread for every
        message (a DDS listener event, then the callback): on 2 cores those wake-ups of a
        recorder taking 9 messages per frame preempt the lock-step graph. Polled every few ms,
        the messages wait in the readers' queues (depth :data:`DEPTH`) and are taken in a batch,
        written in the order they were published.
        """
        now = time.monotonic()
        if now >= self._next_discover:
            self._next_discover = now + self._discover_period
            self.discover()
        return self.drain()

    def drain(self) -> int:
        """Take the messages an executor left queued (avc_common.node_base.drain_subscriptions)."""
        from avc_common.node_base import drain_subscriptions
        return drain_subscriptions(self._subs.values(), in_order=True)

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
            # transient local: frames and estimates sent before this reader's side of the
            # match completed still arrive (the writers keep them, avc_common.qos.LOCKSTEP_PUB)
            durable = type_name.endswith(('/SecondaryPath', '/SignalFrame'))
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if durable
                             else DurabilityPolicy.VOLATILE)
        store: list[tuple[int, bytes]] = []
        cls = get_message(type_name)
        self.topics[full] = type_name
        self.messages[full] = store
        self.qos[full] = qos
        self.counts[full] = 0
        stream, keep, counts = self.stream, self.keep, self.counts
        if stream is not None:
            stream.add_topic(full, type_name, qos)

        def on_message(raw: bytes) -> None:
            counts[full] += 1
            if keep:
                store.append((time.time_ns(), raw))
            if stream is not None:
                stream.write(full, raw)

        self._subs[full] = self.node.create_subscription(cls, full, on_message, qos, raw=True)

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
        return self.counts.get(self._resolve(topic), 0)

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
        self._next_discover = math.inf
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
              qos: Mapping[str, Any] | None = None, chunk_bytes: int | None = None) -> Path:
    """Write recorded messages as a rosbag2 bag: MCAP storage, format version 9.

    :param path: the bag directory (must not exist).
    :param messages: topic -> [(receive time [ns], serialized CDR message)].
    :param topics: topic -> type name.
    :param metadata: JSON-ready values stored as custom data ``avc/<key>`` (e.g. the run).
    :param qos: topic -> the rclpy QoSProfile it was recorded with (offered QoS of the bag).
    :param chunk_bytes: close a chunk once it holds this many bytes (default: rosbags' 1 MiB).
    :return: the bag directory.
    """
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
    ordered = [(log_time, topic, raw)
               for log_time, _recv, topic, raw in sorted(stamped, key=lambda s: (s[0], s[1]))]
    _write_logged(path, ordered, used, metadata or {}, qos=qos, chunk_bytes=chunk_bytes)
    return path


def stamp_kind(store: Any, type_name: str) -> str:
    """How the log time of a ``type_name`` message is found: 'header' (its first field is a
    std_msgs/Header), 'time' (first field a builtin_interfaces/Time, e.g. Clock) or 'clock'
    (neither: the last /clock)."""
    fields = store.types[type_name].__dataclass_fields__
    first = next(iter(fields.values()), None)
    if first is None:
        return 'clock'
    kind = str(getattr(first, 'type', ''))
    if first.name == 'header' or 'Header' in kind:
        return 'header'
    if 'builtin_interfaces__msg__Time' in kind or kind.endswith('Time'):
        return 'time'
    return 'clock'


def cdr_stamp_ns(raw: bytes | memoryview) -> int:
    """The leading builtin_interfaces/Time of a CDR message (after the 4-byte encapsulation
    header) in ns: a Header's stamp, a Clock's clock."""
    little = raw[1] == 1  # encapsulation id 0x0001: CDR little endian
    sec, nanosec = struct.unpack_from('<iI' if little else '>iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


class BagStream:
    """A rosbag2 bag (MCAP, format 9) written message by message, crash-tolerant.

    Every message is written when it arrives (log time: header stamp, a Clock's time or the
    last /clock); chunks are closed and flushed every :data:`CHUNK_BYTES` or
    :data:`CHUNK_SECONDS` (checked on each write and by :meth:`tick`). ``metadata`` goes to
    the bag's custom data (``avc/<key>``: JSON) at :meth:`close` and to ``avc_metadata.json``
    at once.

    Relies on rosbags 0.11.9's McapWriter (``chunk``, ``close_chunk``, ``bio``) to close chunks
    early; rosbags' own chunk size is 1 MiB.
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, Any] | None = None,
                 chunk_bytes: int = CHUNK_BYTES, chunk_seconds: float = CHUNK_SECONDS) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'bag {self.path} exists already (choose another name)')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.metadata = dict(metadata or {})
        self.chunk_bytes, self.chunk_seconds = int(chunk_bytes), float(chunk_seconds)
        self.writer = open_writer(self.path)
        self._write_sidecar()
        # every type the graph uses, registered now: nothing slow in a subscription callback
        self.store = typestore_for({'avc_interfaces/msg/SignalFrame'})
        self.conns: dict[str, Any] = {}
        self.kind: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.last_clock = 0
        self._chunk_t0: float | None = None
        self.closed = False

    def _write_sidecar(self) -> None:
        (self.path / SIDECAR).write_text(json.dumps(self.metadata, default=str, indent=1))

    def add_topic(self, topic: str, type_name: str, qos: Any = None) -> None:
        """Add a connection (its schema and channel go into the current chunk)."""
        if topic in self.conns:
            return
        if type_name not in self.store.types:
            self.store = typestore_for({type_name})
        offered = [_qos_of(qos)] if qos is not None else []
        self.conns[topic] = self.writer.add_connection(topic, type_name, typestore=self.store,
                                                       offered_qos_profiles=offered)
        self.kind[topic] = stamp_kind(self.store, type_name)
        self.counts[topic] = 0

    def write(self, topic: str, raw: bytes) -> None:
        """Write one serialized message of an added topic."""
        kind = self.kind[topic]
        msgtype = self.conns[topic].msgtype
        if not (msgtype.startswith('avc_interfaces/') or msgtype == 'rosgraph_msgs/msg/Clock'):
            kind = 'clock'  # /diagnostics, /rosout, ...: stamped with the nodes' wall clocks
        if kind == 'clock':
            log_time = self.last_clock
        else:
            try:
                log_time = max(cdr_stamp_ns(raw), 0)
            except (struct.error, IndexError):
                log_time = self.last_clock
            if self.conns[topic].msgtype == 'rosgraph_msgs/msg/Clock':
                self.last_clock = log_time
        self.writer.write(self.conns[topic], log_time, raw)
        self.counts[topic] += 1
        if self._chunk_t0 is None:
            self._chunk_t0 = time.monotonic()
        self.tick()

    def tick(self) -> None:
        """Close and flush the pending chunk if it is big or old enough."""
        storage = self.writer.storage
        if storage is None or self._chunk_t0 is None:
            return
        size = storage.chunk.bio.tell()
        if size and (size >= self.chunk_bytes
                     or time.monotonic() - self._chunk_t0 >= self.chunk_seconds):
            self.flush()

    def flush(self) -> None:
        """Close the pending chunk and flush the file (what is written survives a SIGKILL)."""
        storage = self.writer.storage
        if storage is not None and storage.chunk.bio.tell():
            storage.close_chunk()
            storage.bio.flush()
        self._chunk_t0 = None

    def close(self, metadata: Mapping[str, Any] | None = None) -> Path:
        """Finish the bag (summary, metadata.yaml) with ``metadata`` added to the custom data."""
        if self.closed:
            return self.path
        self.metadata.update(metadata or {})
        for key, value in self.metadata.items():
            self.writer.set_custom_data(f'avc/{key}', json.dumps(value, default=str))
        self._write_sidecar()
        self.writer.close()
        self.closed = True
        return self.path


def recover_bag(path: str | Path, out: str | Path | None = None) -> tuple[Path, dict[str, int]]:
    """Rewrite the intact part of a bag: one whose recorder was killed (no metadata.yaml, an
    MCAP file without its summary), or a damaged one (avc_bringup.bag_check).

    Every message of every intact chunk is kept (:func:`avc_bringup.bag_check.scan_mcap`);
    the run parameters come from metadata.yaml's custom data, else from ``avc_metadata.json``.

    :param path: the bag's directory.
    :param out: the new bag (default: ``<path>-recovered``).
    :return: (new bag, messages per topic).
    :raises BagError: when there is no MCAP file or nothing could be read.
    """
    path = Path(path)
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path}: no .mcap file to recover')
    out = Path(out) if out is not None else path.with_name(path.name + '-recovered')
    scan = scan_mcap(files[0])
    topics, by_topic = scan.by_topic()
    if not any(by_topic.values()):
        raise BagError(f'{path}: no complete MCAP chunk could be read')
    meta = _stored_metadata(path)
    meta['recovered_from'] = str(path)
    if not scan.ok:
        meta['recovered_damage'] = scan.verdict()
    ordered = sorted((t_ns, i, topic, raw) for topic, msgs in by_topic.items()
                     for i, (t_ns, raw) in enumerate(msgs))
    out_path = _write_logged(out, [(t, topic, raw) for t, _i, topic, raw in ordered],
                             {t: topics[t] for t in by_topic}, meta)
    return out_path, {t: len(v) for t, v in by_topic.items()}


def _stored_metadata(path: Path) -> dict[str, Any]:
    """The run parameters stored with a bag: metadata.yaml's ``avc/`` custom data (JSON
    values), else the recorder's ``avc_metadata.json``; {} if neither can be read."""
    yml = path / 'metadata.yaml'
    if yml.is_file():
        import yaml
        try:
            info = yaml.safe_load(yml.read_text())['rosbag2_bagfile_information']
            custom = info.get('custom_data') or {}
            meta = {}
            for key, value in custom.items():
                if key.startswith('avc/'):
                    try:
                        meta[key[4:]] = json.loads(value)
                    except ValueError:
                        meta[key[4:]] = value
            if meta:
                return meta
        except (OSError, ValueError, KeyError, TypeError, yaml.YAMLError):
            pass
    sidecar = path / SIDECAR
    if sidecar.is_file():
        try:
            return dict(json.loads(sidecar.read_text()))
        except (OSError, ValueError):
            return {}
    return {}


def _write_logged(path: Path, ordered: list[tuple[int, str, bytes]], topics: Mapping[str, str],
                  metadata: Mapping[str, Any], qos: Mapping[str, Any] | None = None,
                  chunk_bytes: int | None = None) -> Path:
    """Write (log time, topic, raw) messages in the given order (each topic of ``topics``)."""
    store = typestore_for(set(topics.values()))
    writer = open_writer(path, metadata)
    try:
        conns = {}
        for topic, msgtype in topics.items():
            offered = [_qos_of(qos[topic])] if qos and topic in qos else []
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store,
                                                 offered_qos_profiles=offered)
        for log_time, topic, raw in ordered:
            writer.write(conns[topic], log_time, raw)
            if chunk_bytes and writer.storage.chunk.bio.tell() >= chunk_bytes:
                writer.storage.close_chunk()
    finally:
        writer.close()
    return path


def open_writer(path: Path, metadata: Mapping[str, Any] | None = None) -> Any:
    """An opened rosbags Writer (rosbag2 format 9, MCAP) whose chunks carry their CRC, with
    ``metadata`` as custom data ``avc/<key>`` (JSON)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    for key, value in (metadata or {}).items():
        writer.set_custom_data(f'avc/{key}', json.dumps(value, default=str))
    writer.open()
    _store_chunk_crcs(writer.storage)
    return writer


def _store_chunk_crcs(storage: Any) -> None:
    """rosbags 0.11.9's McapWriter writes 0 ("not computed") as every chunk's CRC: after it has
    written a chunk, write the CRC-32 of the chunk's uncompressed records into its header, so
    that readers can tell a damaged chunk (avc_bringup.bag_check; rosbags' and mcap's readers
    check it too)."""
    close = storage.close_chunk

    def close_chunk() -> None:
        records = storage.chunk.bio.getvalue()
        start = storage.bio.tell()
        close()
        if records:
            end = storage.bio.tell()
            storage.bio.seek(start + CHUNK_CRC_OFFSET)
            storage.bio.write(struct.pack('<I', zlib.crc32(records)))
            storage.bio.seek(end)

    storage.close_chunk = close_chunk


class BagError(ValueError):
    """A bag that cannot be used (missing, corrupt, not a bag): the message says why."""


def bag_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic of a bag, read with rosbags."""
    from rosbags.rosbag2 import Reader
    with Reader(Path(path)) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


__all__ = ['CHUNK_BYTES', 'DEPTH', 'BagError', 'BagStream', 'Recorder', 'bag_counts',
           'cdr_stamp_ns', 'recover_bag', 'typestore_for', 'write_bag']
