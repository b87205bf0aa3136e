"""The base of every Gearbox AVC node: diagnostics, monitors, joins and the Jazzy main loop.

:class:`AvcNode` adds to rclpy's Node:

* ``declare_config(config)``: ROS parameters from a config dataclass (:mod:`avc_common.params`);
* ``make_join(...)``: a :class:`~avc_common.join.FrameJoin` whose refusals are logged
  (throttled) and counted on ``/diagnostics``, and whose resyncs (free-running) are logged and
  counted (``<join>/resyncs``);
* ``/diagnostics``: one DiagnosticStatus per node, once per ``diagnostics_period`` of wall time,
  with the node's counters (processed frames, misses, ...) and every join's counters
  (``<join>/refused/<reason>``); level WARN once a frame was refused or missed; stamped with
  the node's simulated time (:meth:`AvcNode.sim_stamp`: the ROS clock with ``use_sim_time``,
  else the end of the last frame its joins completed, with no /clock subscription);
* ``monitor(values, frame_index)``: decimated scalar topics ``monitor/<name>``
  (std_msgs/Float64), published every ``monitor_decimation`` frames;
* ``finish(code)``: end the run; :func:`run_node` then returns ``code``;
* repeats: a join made by ``make_join`` that drops a re-sent input frame (same first_sample,
  same samples: the hardware bridge's start-up handshake) re-sends the node's own last output
  frame of that first_sample (:meth:`AvcNode._answer_repeat`), so that a frame lost on any hop
  of the chain is repeated too;
* ``AVC_TRACE=1`` in the environment: :class:`TopicTrace` logs what the node matched, sent
  and received (first frames, matched events, a summary at exit);
* ``AVC_SUMMARY_DIR=DIR`` (set by the launcher): at exit the node writes its run summary there
  (:func:`write_summary`: status, diagnostics, ERROR messages; the plant side's end of e and d),
  from which ``./avc launch`` prints the run's result and chooses its exit status.

:func:`run_node` is the Jazzy main pattern (init, EventsExecutor driven by spin_once so that
SIGINT/SIGTERM stop it, KeyboardInterrupt/ExternalShutdownException, destroy_node and
try_shutdown), so that a node's ``main()`` is ``sys.exit(run_node(MyNode, args))``. A
:class:`~avc_common.config.ConfigError` raised while the node is built becomes a one-line error
and exit status 2, never a traceback. With ``AVC_PROFILE=DIR`` in its environment a node runs
under cProfile and writes ``DIR/<node name>.prof`` when it ends (a development aid:
``start_graph(..., env={'AVC_PROFILE': DIR})``).
"""

from __future__ import annotations

import faulthandler
import inspect
import math
import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Float64

from avc_common.config import ConfigError, param
from avc_common.join import FrameJoin
from avc_common.params import ConfigParameters
from avc_common.params_file import command_line_names, did_you_mean, node_sections, params_files
from avc_common.qos import MONITOR
from avc_common.run_tail import SUMMARY_ENV, RunTail
from avc_common.topic_trace import TRACE_ENV, TopicTrace, first_sample_of
from avc_interfaces.msg import SignalFrame

#: Exit status of a node that could not start because of its configuration.
EXIT_CONFIG = 2


class AvcNode(Node):
    """rclpy Node with the project's diagnostics, monitors, joins and run control."""

    def __init__(self, node_name: str, diagnostics_period: float = 1.0,
                 monitor_decimation: int = 10, **kwargs: Any) -> None:
        """Create the node and its /diagnostics publisher and wall-clock timer.

        :param node_name: default node name (remappable with ``__node:=``).
        :param diagnostics_period: wall time between /diagnostics messages [s].
        :param monitor_decimation: frames between two monitor/* samples.
        :param kwargs: passed to rclpy's Node.
        """
        self.trace: TopicTrace | None = None
        super().__init__(node_name, **kwargs)
        if os.environ.get(TRACE_ENV, '') not in ('', '0'):
            self.trace = TopicTrace(self)
        self.exit_code: int | None = None
        self.counters: Counter[str] = Counter()
        #: ERROR messages of the run (report_error, refused parameters), for the run summary
        self.errors: list[str] = []
        #: plant-side nodes: the end of the run's e and d, for the run summary (run_tail)
        self.run_tail: RunTail | None = None
        self._status_at = -math.inf  # wall time of the last write_status
        self.monitor_decimation = monitor_decimation
        self.status_message = 'starting'
        self.peers_ready = False
        self.cpu_at_ready: float | None = None  # process CPU time when the peers matched
        from rclpy.task import Future
        self.finished = Future()  # done once finish() was called (ends run_node's spin)
        self._joins: dict[str, FrameJoin] = {}
        self._monitor_pubs: dict[str, Any] = {}
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', MONITOR)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(diagnostics_period, self.publish_diagnostics,
                                             clock=self._steady)
        self._drain_timer = self.create_timer(DRAIN_PERIOD_S, self._drain, clock=self._steady)

    def _drain(self) -> None:
        """The drain timer (:func:`drain_subscriptions`). A take that fails while the context
        shuts down (a SIGINT/SIGTERM between the timer's wake-up and its call: seen once as a
        FATAL 'Exception in timers callback' at the end of a rig run) is the shutdown, not an
        error; while the context is up it still raises."""
        try:
            drain_subscriptions(self.subscriptions)
        except Exception:
            if self.context.ok():
                raise

    # -- publishers and subscriptions: repeats, AVC_TRACE=1 -------------------------------
    def create_publisher(self, msg_type: Any, topic: str, qos_profile: Any,
                         **kwargs: Any) -> Any:
        """rclpy's, traced with ``AVC_TRACE=1`` (:class:`TopicTrace`)."""
        trace = getattr(self, 'trace', None)
        if trace is not None and 'event_callbacks' not in kwargs:
            kwargs['event_callbacks'] = trace.publisher_events(topic)
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        if trace is not None:
            trace.wrap_publisher(pub)
        if msg_type is SignalFrame:
            self._remember_last(pub)
        return pub

    def _remember_last(self, pub: Any) -> None:
        """Keep the last frame ``pub`` published, for :meth:`_answer_repeat`."""
        last = getattr(self, '_last_out', None)
        if last is None:
            last = self._last_out = {}
        publish = pub.publish

        def remembered(msg: Any) -> None:
            publish(msg)
            last[pub] = msg

        pub.publish = remembered

    def _answer_repeat(self, name: str, first_sample: int) -> None:
        """A join dropped a re-sent input frame: re-send this node's own output frames of that
        first_sample (if it published one last), once each.

        The hardware bridge re-sends a start-up handshake frame until its drive comes
        (actuator_driver.bridge_node). A peer that had it already answered it, but its answer
        may be what was lost (its writer counted a reader that had not matched it yet): so
        the repeat travels down the chain, each node re-sending its answer, and a node that
        never got a frame takes the re-send as new. Never in lock-step (nothing re-sends
        there); the bridge's own join does not answer (``answer_repeats=False``).
        """
        for pub, msg in list(getattr(self, '_last_out', {}).items()):
            if first_sample_of(msg) == first_sample:
                pub.publish(msg)
                self.counters['repeats_answered'] += 1

    def create_subscription(self, msg_type: Any, topic: str, callback: Callable[[Any], None],
                            qos_profile: Any, **kwargs: Any) -> Any:
        """rclpy's, traced with ``AVC_TRACE=1`` (:class:`TopicTrace`)."""
        trace = getattr(self, 'trace', None)
        if trace is None:
            return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)
        if 'event_callbacks' not in kwargs:
            kwargs['event_callbacks'] = trace.subscription_events(topic)
        sub = super().create_subscription(msg_type, topic, trace.wrap_callback(topic, callback),
                                          qos_profile, **kwargs)
        trace.subs[topic] = (sub, trace.subs[topic][1])
        return sub

    # -- configuration --------------------------------------------------------------------
    def declare_config(self, config: Any, prefix: str = '', read_only: Sequence[str] = (),
                       on_change: Any = None, strict: bool = False) -> Any:
        """Declare the parameters of a config dataclass; return the config with the values.

        The returned instance is updated in place when a parameter changes at run time.

        :param config: dataclass instance (defaults) or class.
        :param prefix: parameter name prefix.
        :param read_only: field names that must not change at run time.
        :param on_change: called with (field name, value) after a run-time change.
        :param strict: refuse bad start-up values with ConfigError instead of using defaults.
        """
        params = ConfigParameters(self, config, prefix, read_only, strict, on_change)
        for msg in params.refused_at_start:
            self.counters['refused_parameters'] += 1
            self.status_message = msg
            self.errors.append(msg)
        return params.config

    # -- joins ----------------------------------------------------------------------------
    def make_join(self, name: str, **kwargs: Any) -> FrameJoin:
        """A FrameJoin reported on /diagnostics as ``name``, refusals logged (throttled).

        :param name: the join's name in diagnostics and log lines.
        :param kwargs: FrameJoin arguments, and ``answer_repeats`` (default True: a re-sent
            input frame is answered by re-sending this node's output frames of that
            first_sample, :meth:`_answer_repeat`; False for the frame's originator, the
            bridge, whose own re-sends started it).
        """
        logged: dict[tuple[str, str], list[float]] = {}

        def refuse(inp: str, reason: str, message: str) -> None:
            # throttled per input and reason (not per call site, as rclpy's throttle is): the
            # first ten refusals of each kind are logged, then at most one a second
            now = time.monotonic()
            seen = logged.setdefault((inp, reason), [0, -math.inf])
            if seen[0] < 10 or now - seen[1] >= 1.0:
                seen[0] += 1
                seen[1] = now
                self.get_logger().warning(f'{name}: refused a frame on {inp!r} ({reason}): '
                                          f'{message}')

        user_resync = kwargs.pop('on_resync', None)
        if kwargs.pop('answer_repeats', True):
            kwargs.setdefault('on_repeat', self._answer_repeat)

        def resync(expected: int, first_sample: int, kind: str) -> None:
            # rare (a stall, a lost frame, a restarted peer): every one is logged
            self.get_logger().warning(f'{name}: resync ({kind}): expected first_sample '
                                      f'{expected}, re-aligned on {first_sample}')
            if user_resync is not None:
                user_resync(expected, first_sample, kind)

        join = FrameJoin(on_refuse=refuse, on_resync=resync, **kwargs)
        self._joins[name] = join
        return join

    # -- monitors and diagnostics ---------------------------------------------------------
    def declare_monitors(self, *names: str) -> None:
        """Create the ``monitor/<name>`` publishers now, before the run starts.

        A recorder finds topics by polling the graph; a publisher created at its first sample
        (lazily, in :meth:`monitor`) can appear after a short lock-step run is already over.
        """
        for name in names:
            if name not in self._monitor_pubs:
                self._monitor_pubs[name] = self.create_publisher(Float64, f'monitor/{name}',
                                                                 MONITOR)

    def monitor(self, values: dict[str, float], frame_index: int | None = None) -> None:
        """Publish scalars on ``monitor/<name>``, every ``monitor_decimation`` frames.

        :param values: name -> value.
        :param frame_index: frame counter; None publishes unconditionally.
        """
        if frame_index is not None and frame_index % self.monitor_decimation:
            return
        for key, value in values.items():
            if key not in self._monitor_pubs:
                self.declare_monitors(key)
            self._monitor_pubs[key].publish(Float64(data=float(value)))

    def diagnostic_values(self) -> dict[str, Any]:
        """All counters reported on /diagnostics (override to add more)."""
        values: dict[str, Any] = dict(self.counters)
        for name, join in self._joins.items():
            values.update({f'{name}/{k}': v for k, v in join.status().items()})
            if join.last_refusal:
                values[f'{name}/last_refusal'] = join.last_refusal
        return values

    def diagnostic_level(self) -> bytes:
        """OK, or WARN once a frame was refused or missed (override for more)."""
        bad = self.counters.get('missed_frames', 0) + sum(j.refused_total
                                                          for j in self._joins.values())
        return DiagnosticStatus.WARN if bad else DiagnosticStatus.OK

    def publish_diagnostics(self) -> None:
        """Publish this node's DiagnosticStatus on /diagnostics."""
        status = DiagnosticStatus(level=self.diagnostic_level(),
                                  name=self.get_fully_qualified_name(),
                                  message=self.status_message, hardware_id=self.get_name())
        status.values = [KeyValue(key=str(k), value=str(v))
                         for k, v in self.diagnostic_values().items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.sim_stamp()
        self._diag_pub.publish(msg)

    def sim_stamp(self) -> Any:
        """The node's simulated time as a builtin_interfaces/Time.

        With ``use_sim_time`` the ROS clock (the plant's /clock). Without it (the default of
        the graphs: a /clock subscription in every node costs a Python callback per frame), the
        end of the last frame the node's joins completed, which in lock-step is the /clock the
        plant published for it; 0 before any frame.
        """
        if self._use_sim_time():
            return self.get_clock().now().to_msg()
        from avc_common.frames import stamp
        best = (0, 1.0)
        for join in self._joins.values():
            if join.fs and join.next_first_sample / join.fs > best[0] / best[1]:
                best = (join.next_first_sample, join.fs)
        return stamp(*best)

    def _use_sim_time(self) -> bool:
        return (self.has_parameter('use_sim_time')
                and bool(self.get_parameter('use_sim_time').value))

    # -- start-up -------------------------------------------------------------------------
    def wait_for_peers(self, requirements: dict[str, tuple[Callable[[], int], int]],
                       timeout: float, on_ready: Callable[[], None]) -> None:
        """Call ``on_ready`` once every count reaches its minimum; fail after ``timeout``.

        Polled by a 50 ms wall-clock timer; sets ``peers_ready`` before calling ``on_ready``.
        On timeout the node finishes with status 1 and a message listing what is missing.
        A volatile reliable sample published before the publisher has matched a subscriber is
        not delivered to it, so every lock-step output waits for its own subscription count.

        :param requirements: what -> (count function, minimum), e.g.
            ``{'plant/error subscribers': (pub.get_subscription_count, 2)}``.
        :param timeout: wall time [s].
        :param on_ready: called once, from the timer callback.
        """
        t0 = self._steady.now()

        def poll() -> None:
            counts = {name: (count(), want) for name, (count, want) in requirements.items()}
            if all(have >= want for have, want in counts.values()):
                timer.cancel()
                self.status_message = 'running'
                self.peers_ready = True
                self.cpu_at_ready = time.process_time()
                on_ready()
                return
            if (self._steady.now() - t0).nanoseconds * 1e-9 > timeout:
                timer.cancel()
                missing = ', '.join(f'{name}: {have} of {want}' for name, (have, want)
                                    in counts.items() if have < want)
                self.finish(1, f'peers not matched after {timeout} s ({missing}); is the rest of '
                            'the graph running in this ROS_DOMAIN_ID and namespace?')

        self.status_message = 'waiting for peers'
        timer = self.create_timer(0.05, poll, clock=self._steady)

    # -- run control ----------------------------------------------------------------------
    def report_error(self, message: str) -> None:
        """Log an ERROR and keep it for the run summary (a run with one does not succeed)."""
        self.get_logger().error(message)
        self.errors.append(message)

    def write_status(self, values: dict[str, Any], period_s: float = 1.0) -> None:
        """With ``AVC_SUMMARY_DIR`` set: ``<dir>/<node>.status.json`` = ``values`` plus the
        wall time, at most once per ``period_s`` (replaced atomically; the launcher's status
        line reads it while the run goes on)."""
        folder = os.environ.get(SUMMARY_ENV)
        now = time.monotonic()
        if not folder or now - self._status_at < period_s:
            return
        self._status_at = now
        import json
        path = os.path.join(folder, f'{self.get_name()}.status.json')
        try:
            os.makedirs(folder, exist_ok=True)
            with open(path + '.tmp', 'w') as f:
                json.dump({**values, 'wall_s': now}, f)
            os.replace(path + '.tmp', path)
        except OSError:
            pass  # a status line is a convenience: never the run's failure

    def run_facts(self) -> dict[str, Any]:
        """Facts for the run summary's tail file (override: a gearbox's f_m and orders)."""
        return {}

    def finish(self, code: int = 0, message: str = '') -> None:
        """End the run: :func:`run_node` stops spinning and returns ``code``.

        :param code: exit status (0: run complete).
        :param message: logged (info for 0, error otherwise).
        """
        if message:
            if code == 0:
                self.get_logger().info(message)
            else:
                self.report_error(message)
        self.status_message = message or ('done' if code == 0 else 'failed')
        if self.exit_code is None:
            self.exit_code = code
            self.publish_diagnostics()
            self.finished.set_result(code)


@dataclass
class PlantSidePeerCounts:
    """The peer counts of a plant-side node (the plant node, the hardware bridge): base of their
    config dataclasses, read by :func:`plant_side_peers`."""

    reference_subscribers: int = param(1, 'subscribers of plant/reference to wait for', lo=0,
                                       hi=100, read_only=True)
    error_subscribers: int = param(1, 'subscribers of plant/error to wait for', lo=0, hi=100,
                                   read_only=True)
    drive_publishers: int = param(1, 'publishers of actuator/drive to wait for', lo=0, hi=100,
                                  read_only=True)
    disturbance_subscribers: int = param(0, 'subscribers of plant/disturbance to wait for (a tap '
                                         'or a recorder)', lo=0, hi=100, read_only=True)


def plant_side_peers(pub_ref: Any, pub_err: Any, pub_dist: Any, sub_drive: Any,
                     cfg: Any) -> dict[str, tuple[Callable[[], int], int]]:
    """The matches a plant-side node (the plant node, the hardware bridge) waits for before
    its first frame (:meth:`AvcNode.wait_for_peers`): its reference, error and disturbance
    subscribers and the actuator/drive publishers, counts from ``cfg`` (``*_subscribers``,
    ``drive_publishers``)."""
    return {
        'plant/reference subscribers': (pub_ref.get_subscription_count,
                                        cfg.reference_subscribers),
        'plant/error subscribers': (pub_err.get_subscription_count, cfg.error_subscribers),
        'actuator/drive publishers': (sub_drive.get_publisher_count, cfg.drive_publishers),
        'plant/disturbance subscribers': (pub_dist.get_subscription_count,
                                          cfg.disturbance_subscribers)}


#: Period of the fallback take of queued messages [s of wall time] (drain_subscriptions).
DRAIN_PERIOD_S = 0.05


def drain_subscriptions(subscriptions: Any, in_order: bool = False) -> int:
    """Take and dispatch every message still queued in the given rclpy subscriptions; return
    how many.

    rclpy's EventsExecutor (Jazzy) sometimes loses a subscription's new-message event under
    load: the message then stays in the reader's queue and no callback ever takes it (measured
    here: a test tap missed 430 of 500 frames of one topic, all of them still queued; a lost
    event of a lock-step input stalls the loop). Calling this on a timer takes them; a message
    taken here is not seen again by the executor, whose late event then finds nothing.

    :param in_order: dispatch the messages of all subscriptions in the order they were
        published (their source timestamps) rather than subscription by subscription (a
        recorder polled without an executor: its bag stays in publication order).
    """
    taken = []
    for sub in list(subscriptions):
        while True:
            try:
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
            except InvalidHandle:  # destroyed meanwhile: nothing to take
                break
            if got is None:
                break
            taken.append((sub, got[0], got[1]))
    if in_order:  # (a stable sort: one subscription's messages keep their order)
        taken.sort(key=lambda item: item[2].get('source_timestamp', 0))
    for sub, msg, _ in taken:
        sub.callback(msg)
    return len(taken)


def take_queued(sub: Any) -> list[Any]:
    """Take every message still queued in one rclpy subscription (no callback is called);
    a free-running consumer that fell behind uses it to skip to the newest frame."""
    out = []
    while True:
        try:
            with sub.handle:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
        except InvalidHandle:
            return out
        if got is None:
            return out
        out.append(got[0])


def _level_name(level: bytes) -> str:
    return {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN',
            DiagnosticStatus.ERROR: 'ERROR'}.get(level, 'STALE')


def write_summary(node: Node, status: int) -> None:
    """With ``AVC_SUMMARY_DIR`` set (the launcher sets it): ``<dir>/<node>.json`` (exit status,
    diagnostic level and values, the ERROR messages) and, for a plant-side node,
    ``<dir>/<node>.tail.npz`` (avc_common.run_tail). Read by avc_bringup.run_summary."""
    folder = os.environ.get(SUMMARY_ENV)
    if not folder or not isinstance(node, AvcNode):
        return
    import json
    from pathlib import Path
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
        name = node.get_name()
        doc = {'node': name, 'status': status, 'level': _level_name(node.diagnostic_level()),
               'message': node.status_message, 'errors': node.errors,
               'values': {k: v if isinstance(v, (int, float, str, bool)) or v is None
                          else str(v) for k, v in node.diagnostic_values().items()}}
        (path / f'{name}.json').write_text(json.dumps(doc, indent=1, default=str))
        if node.run_tail is not None:
            node.run_tail.save(path / f'{name}.tail.npz', getattr(node, 'fs', 0.0),
                               **node.run_facts())
    except (OSError, ValueError, TypeError) as err:
        print(f'{node.get_name()}: could not write the run summary to {folder}: {err}',
              file=sys.stderr, flush=True)


def _log_cpu(node: Node) -> None:
    """Print the CPU time since the peers were matched and its cost per processed frame."""
    start = getattr(node, 'cpu_at_ready', None)
    frames = getattr(node, 'counters', {}).get('frames', 0)
    if start is None or not frames:
        return
    cpu = time.process_time() - start
    print(f'{node.get_name()}: cpu time {cpu:.3f} s for {frames} frames since the peers matched, '
          f'{cpu / frames * 1e3:.3f} ms per frame; counters {dict(node.counters)}',
          file=sys.stderr, flush=True)


def _start_profile() -> Any:
    """A running cProfile.Profile if $AVC_PROFILE names a directory (development aid)."""
    import os
    if not os.environ.get('AVC_PROFILE'):
        return None
    import cProfile
    profile = cProfile.Profile()
    profile.enable()
    return profile


def _stop_profile(profile: Any, name: str) -> None:
    """Write the profile to $AVC_PROFILE/<node name>.prof."""
    if profile is None:
        return
    import os
    from pathlib import Path
    profile.disable()
    out = Path(os.environ['AVC_PROFILE'])
    out.mkdir(parents=True, exist_ok=True)
    profile.dump_stats(str(out / f'{name}.prof'))


def warm_logger_caller_lookup() -> None:
    """Pay at start-up, not at a node's first warning mid-run, for rclpy's caller lookup.

    rclpy's logger names the calling file through ``inspect.getframeinfo``, whose first call in
    a process maps every module in ``sys.modules`` to its file (``inspect.getmodule``): 40-55 ms
    with numpy, scipy and numba loaded, measured here. A node's first refusal or resync warning
    then stalled its callbacks for that long, and in a free-running graph at N = 100 that made
    5-10 frames in a row late (the misses of the first 0.2 s). Later calls reuse the map
    (about 0.5 ms per warning).
    """
    inspect.getframeinfo(sys._getframe())


def own_parameter_problems(node: Node, argv: list[str]) -> list[str]:
    """One line per parameter given to this node by name that it does not declare: in the
    sections of its own name of its ``--params-file`` files, or as ``-p NAME:=VALUE`` (rclpy
    would ignore them and run on the default). The shared ``/**`` sections may hold other
    nodes' parameters and are not checked here (the launcher checks them against every node)."""
    known = list(node.get_parameters_by_prefix(''))

    def unknown(name: str) -> bool:
        return not (node.has_parameter(name) or node.has_parameter(name.split('.', 1)[0]))

    def names(params: dict[str, Any], prefix: str = '') -> list[str]:
        out = []
        for key, value in params.items():
            full = f'{prefix}{key}'
            nested = isinstance(value, dict) and not node.has_parameter(full)
            out += names(value, full + '.') if nested else [full]
        return out

    problems = []
    for path in params_files(argv):
        for own, params in node_sections(path, node.get_name()):
            problems += [f'unknown parameter {n!r} in {path} (the {node.get_name()!r} section): '
                         f'the node does not declare it{did_you_mean(n, known)}'
                         for n in names(params) if own and unknown(n)]
    problems += [f'unknown parameter {n!r} on the command line (-p): the node does not declare '
                 f'it{did_you_mean(n, known)}' for n in command_line_names(argv) if unknown(n)]
    return problems


def run_node(node_cls: type[Node], args: list[str] | None = None) -> int:
    """Run one node until it finishes, fails or is interrupted; return the exit status.

    :param node_cls: a Node subclass constructible with no arguments.
    :param args: command-line arguments (default: sys.argv), ``--ros-args`` included.
    :return: the node's ``exit_code`` (0 if it was stopped by SIGINT/SIGTERM), 2 for a
        configuration error.
    """
    from rclpy.experimental import EventsExecutor

    prog = node_cls.__name__
    # `kill -USR1 <pid>` writes every thread's Python stack to stderr (the node's log): where a
    # hung node waits, even inside a C call that holds the GIL (the fault tests use it)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        rclpy.init(args=args)
    except Exception as err:
        print(f'{prog}: error: could not parse the ROS arguments: {err}', file=sys.stderr)
        return EXIT_CONFIG
    node = None
    status = EXIT_CONFIG
    profile = _start_profile()
    try:
        node = node_cls()
        problems = own_parameter_problems(node, list(sys.argv if args is None else args))
        if problems:
            for line in problems:
                print(f'{prog}: error: {line}', file=sys.stderr)
            return EXIT_CONFIG
        warm_logger_caller_lookup()
        executor = EventsExecutor()
        executor.add_node(node)
        # the loop runs in C++ until finish() completes the future (or SIGINT/SIGTERM shut the
        # context down): a Python spin_once loop costs ~0.1 ms per event more
        done = getattr(node, 'finished', None)
        while rclpy.ok() and getattr(node, 'exit_code', None) is None:
            if done is not None:
                executor.spin_until_future_complete(done, timeout_sec=1.0)
            else:
                executor.spin_once(timeout_sec=0.1)
        status = int(getattr(node, 'exit_code', None) or 0)
        return status
    except (KeyboardInterrupt, ExternalShutdownException):
        status = int(getattr(node, 'exit_code', None) or 0)
        return status
    except ConfigError as err:
        print(f'{prog}: error: {err}', file=sys.stderr)
        return EXIT_CONFIG
    finally:
        if node is not None:
            write_summary(node, status)
            if getattr(node, 'trace', None) is not None:
                node.trace.summary('exit')
            _log_cpu(node)
            _stop_profile(profile, node.get_name())
            node.destroy_node()
        rclpy.try_shutdown()
