"""Run a RunConfig on the 4-process lock-step graph and collect its signals (``./avc demo``).

:func:`run_graph` derives every node's parameters from the RunConfig
(:mod:`avc_bringup.graph_params`), starts the graph with the launcher, records every lock-step
topic with an in-process tap (serialized subscriptions, the bag recorder's QoS; the nodes wait
until the tap is matched, so it misses nothing), stops the graph and returns a
:class:`GraphResult` with the same signals as the pipeline's RunResult (control phase,
sample 0 = start of control)::

    result = run_graph(RunConfig(frame=100, duration_s=0.5))
    np.array_equal(result.e, pipeline.run(RunConfig(frame=100, duration_s=0.5)).e)  # True

``record_dir`` also writes the recorded messages as a rosbag2 (MCAP) bag there
(:mod:`avc_bringup.recorder`) next to the node logs.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avc_bringup import metrics
from avc_bringup.graph_params import graph_for_run, total_samples
from avc_bringup.pipeline import RunConfig, mu_max_eq20

#: Lock-step topics of the graph and their message type names.
FRAME_TOPICS = ('plant/reference', 'plant/error', 'plant/disturbance', 'anc/control',
                'spid/probe', 'spid/error_w', 'actuator/drive')
ESTIMATE_TOPIC = 'spid/estimate'
TOPIC_TYPES = {**{t: 'avc_interfaces/msg/SignalFrame' for t in FRAME_TOPICS},
               ESTIMATE_TOPIC: 'avc_interfaces/msg/SecondaryPath'}


class GraphRunError(RuntimeError):
    """The graph run failed (a node failed, a timeout, frames missing)."""


@dataclass
class GraphResult:
    """Signals (control phase only, sample 0 = start of control) and figures of a graph run.

    The fields e, d, e_w, y, v, u, s_hat, s_true mean what they mean in the pipeline's
    RunResult; x is the reference.
    """

    config: RunConfig
    fs: float
    e: np.ndarray
    d: np.ndarray
    e_w: np.ndarray
    y: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x: np.ndarray
    s_hat: np.ndarray
    s_true: np.ndarray | None
    wall_time_s: float
    diverged: bool
    status: int
    domain_id: int
    log_dir: Path
    real_time_factor: float | None = None
    round_trip_ms: tuple[float, float] | None = None
    bag: Path | None = None
    counts: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The figures of merit (the keys of RunResult.summary, plus the graph's timing)."""
        from secondary_path_id.identifier import delta_s_db
        ok = not self.diverged
        delta = None
        if self.s_true is not None and self.config.method != 'fxlms-true-s' and ok:
            delta = delta_s_db(self.s_true, self.s_hat)
        return {
            'attenuation_db': metrics.attenuation_db(self.e, self.d) if ok else None,
            'time_to_20db_s': metrics.time_to_db(self.e, self.d, self.fs) if ok else None,
            'delta_s_db': delta,
            'diverged': self.diverged,
            'final_w_norm': None,
            'mu_max_eq20': mu_max_eq20(self),  # type: ignore[arg-type]
            'samples': len(self.e),
            'wall_time_s': self.wall_time_s,
            'real_time_factor': self.real_time_factor,
            'round_trip_ms': list(self.round_trip_ms) if self.round_trip_ms else None,
            'domain_id': self.domain_id,
            'params': self.config.to_dict(),
        }


def _assemble(frames: list[Any], total: int, n: int, channels: slice | None,
              topic: str) -> np.ndarray:
    """Frames (by first_sample) -> one (total, C) array; raise if a frame is missing."""
    from avc_common.frames import decode_frame
    by_start = {}
    for msg in frames:
        by_start[int(msg.first_sample)] = decode_frame(msg).data
    missing = [k for k in range(0, total, n) if k not in by_start]
    if missing:
        raise GraphRunError(f'{topic}: {len(missing)} of {total // n} frames missing (first at '
                            f'sample {missing[0]})')
    out = np.concatenate([by_start[k] for k in range(0, total, n)])
    return out if channels is None else out[:, channels]


def _parse_plant_log(text: str) -> tuple[float | None, float | None,
                                         tuple[float, float] | None]:
    """(wall [s], steady real-time factor, (p50, p99) round trip [ms]) from the plant's log."""
    m = re.search(r'([\d.]+) s wall from the first reference, \d+ frames/s, real-time factor '
                  r'[\d.]+; after frame 0: \d+ frames/s, real-time factor ([\d.]+); frame round '
                  r'trip p50 ([\d.na]+) ms, p99 ([\d.na]+) ms', text)
    if not m:
        return None, None, None
    return float(m.group(1)), float(m.group(2)), (float(m.group(3)), float(m.group(4)))


class _Rclpy:
    """rclpy for the tap: the default context if free, else a private one. The tap is polled
    (``Recorder.poll``), in no executor: no wake-up per message competes with the graph."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        self.rclpy = rclpy
        self.own_default = not rclpy.ok()
        if self.own_default:
            rclpy.init(domain_id=domain_id)
            self.context = rclpy.get_default_context()
        elif rclpy.get_default_context().get_domain_id() == domain_id:
            self.context = rclpy.get_default_context()
        else:  # another domain is in use in this process: a context of our own
            self.context = rclpy.Context()
            rclpy.init(context=self.context, domain_id=domain_id)
        self.private = self.context is not rclpy.get_default_context()

    def close(self, node: Any) -> None:
        """Destroy the node (and shut a context of our own down)."""
        node.destroy_node()
        if self.own_default:  # without context=: rclpy then makes a fresh default context
            self.rclpy.try_shutdown()
        elif self.private:
            self.rclpy.try_shutdown(context=self.context)


#: Period of the tap's polling [s] (its readers hold recorder.DEPTH messages per topic).
TAP_POLL_S = 0.01


#: The plant's wait for the tap's acknowledgement of the last frames [s] (graph runs with a tap).
TAP_ACK_TIMEOUT_S = 10.0


def run_graph(run_config: RunConfig, domain_id: int | None = None,
              record_dir: str | Path | None = None, timeout: float | None = None,
              log_dir: str | Path | None = None, graph: str | None = None) -> GraphResult:
    """Run ``run_config`` on the lock-step graph (4 processes) and collect its signals.

    :param run_config: the run (its total length must be whole frames).
    :param domain_id: ROS_DOMAIN_ID of the run (default: the launcher's, from the environment
        or the pid).
    :param record_dir: directory for a rosbag2 (MCAP) bag of the run (``<dir>/bag``) and the
        node logs (``<dir>/logs``); None: no bag.
    :param timeout: wall-time limit [s] (default: 60 s + 20 x the simulated time).
    :param log_dir: directory of the node logs (default: ``record_dir/logs`` or the
        launcher's).
    :param graph: graph description (default: the plant's, 'fir-benchmark').
    :raises GraphRunError: when a node fails, on timeout or when frames are missing.
    """
    from avc_bringup.launcher import default_domain_id, start_graph
    run = run_config
    total, n = total_samples(run), run.frame
    description = graph_for_run(run, extra_subscribers=1, graph=graph)
    # The tap is not in the lock-step loop: when it lags, samples it lost in transport are only
    # repaired at a later heartbeat; the plant waits (up to this long) for its acknowledgements.
    plant = next(spec for spec in description.nodes if spec.name == 'plant')
    plant.parameters['ack_timeout_s'] = TAP_ACK_TIMEOUT_S
    domain = default_domain_id() if domain_id is None else int(domain_id)
    if timeout is None:
        timeout = 60.0 + 20.0 * total / run.fs
    if log_dir is None and record_dir is not None:
        log_dir = Path(record_dir) / 'logs'
    from avc_bringup.recorder import Recorder
    ros = _Rclpy(domain)
    # the tap: the lock-step topics at once (the nodes wait for it); with a bag, every other
    # topic of the graph too (/clock, /diagnostics, monitor/*, ...)
    tap = Recorder(ros.context, TOPIC_TYPES, discover=record_dir is not None, name='graph_tap')
    handle = None
    t0 = time.monotonic()
    try:
        handle = start_graph(description, domain_id=domain, log_dir=log_dir)
        frames = total // n

        def complete() -> bool:  # every frame, the final estimate and the probe after it
            return (all(tap.count(t) >= frames for t in FRAME_TOPICS)
                    and tap.count('spid/probe') > frames and tap.count(ESTIMATE_TOPIC) > 0
                    and _last_valid_from(tap) >= total)

        plant_done_at = None
        while not complete():
            codes = handle.returncodes()
            failed = {k: rc for k, rc in codes.items() if rc not in (None, 0)}
            if failed:
                handle.poll()
                raise GraphRunError(f'{handle.reason}\n{_logs_tail(handle)}')
            if codes.get('plant') == 0 and plant_done_at is None:
                plant_done_at = time.monotonic()
            if plant_done_at is not None and time.monotonic() - plant_done_at > 10.0:
                counts = {t: tap.count(t) for t in TOPIC_TYPES}
                raise GraphRunError(f'the plant finished but the tap is incomplete: {counts} of '
                                    f'{frames} frames')
            if time.monotonic() - t0 > timeout:
                raise GraphRunError(f'timeout after {timeout} s (tap: '
                                    f'{ {t: tap.count(t) for t in TOPIC_TYPES} }); logs in '
                                    f'{handle.log_dir}')
            time.sleep(TAP_POLL_S)
            tap.poll()
        # Keep polling while the plant finishes: its last /clock (the end of the run) and
        # /diagnostics come after the last frame.
        t_end = time.monotonic() + 30.0
        while handle.returncodes().get('plant') is None and time.monotonic() < t_end:
            time.sleep(TAP_POLL_S)
            tap.poll()
        t_end = time.monotonic() + 1.0
        while (record_dir is not None and tap.count('/clock') <= frames
               and time.monotonic() < t_end):
            time.sleep(TAP_POLL_S)
            tap.poll()
        status = handle.wait(30)
        if status is None:
            handle.stop('plant did not exit')
            status = handle.result
        if status != 0:
            raise GraphRunError(f'{handle.reason}\n{_logs_tail(handle)}')
    finally:
        if handle is not None:
            handle.stop()
        tap.stop_discovery()
        ros.close(tap.node)  # the messages stay in the tap
    wall = time.monotonic() - t0
    result = _result(run, tap, handle, domain, wall)
    if record_dir is not None:
        from avc_bringup.recorder import write_bag
        nodes = {spec.name: spec.parameters for spec in description.nodes}
        result.bag = write_bag(Path(record_dir) / 'bag', tap.messages, tap.topics,
                               metadata={'run': run.to_dict(), 'domain_id': domain,
                                         'graph': description.name, 'node_parameters': nodes,
                                         'published': result.counts},
                               qos=tap.qos)
    return result


def _last_valid_from(tap: Any) -> int:
    msgs = tap.raw(ESTIMATE_TOPIC)
    if not msgs:
        return -1
    from rclpy.serialization import deserialize_message

    from avc_interfaces.msg import SecondaryPath
    return int(deserialize_message(msgs[-1][1], SecondaryPath).valid_from)


def _logs_tail(handle: Any, lines: int = 12) -> str:
    out = []
    for name, p in handle.processes.items():
        try:
            text = p.log_path.read_text(errors='replace').splitlines()[-lines:]
        except OSError:
            text = []
        out.append(f'--- {name} (exit {p.returncode}):\n' + '\n'.join(text))
    return '\n'.join(out)


def _result(run: RunConfig, tap: Any, handle: Any, domain: int, wall: float) -> GraphResult:
    from avc_bringup.graph_params import node_parameters
    from avc_bringup.pipeline import build_cores
    from avc_common.frames import decode_secondary_path
    total, n, pre = total_samples(run), run.frame, run.preid_samples
    params = node_parameters(run)
    j, k = params['driver']['num_actuators'], params['driver']['num_errors']
    sig = {}
    for name, topic, ch in (('x', 'plant/reference', None), ('e', 'plant/error', None),
                            ('d', 'plant/disturbance', None), ('e_w', 'spid/error_w', slice(0, k)),
                            ('y', 'anc/control', slice(0, j)), ('v', 'spid/probe', None),
                            ('u', 'actuator/drive', None)):
        sig[name] = _assemble(tap.decoded(topic), total, n, ch, topic)[pre:]
    estimates = tap.decoded(ESTIMATE_TOPIC)
    last = max(estimates, key=lambda m: m.valid_from)
    s_hat = np.array(decode_secondary_path(last).taps)
    s_true = _final_secondary_path(run, build_cores(run).plant, total)
    plant_log = handle.processes['plant'].log_path.read_text(errors='replace')
    graph_wall, rtf, rt = _parse_plant_log(plant_log)
    # the launcher's rule: |e| > 1000 max |d| or non-finite, or the runaway against the drive
    # limit from the nodes' own summaries (as the pipeline's metrics.ran_away on u and ||W||)
    from avc_bringup.run_summary import read_summary
    ran_away = read_summary(Path(handle.log_dir) / 'summary', list(handle.processes)).ran_away
    diverged = metrics.diverged(sig['e'], sig['d']) or ran_away
    counts = {t: tap.count(t) for t in TOPIC_TYPES}
    return GraphResult(config=run, fs=run.fs, **sig, s_hat=s_hat, s_true=s_true,
                       wall_time_s=graph_wall if graph_wall is not None else wall,
                       diverged=diverged, status=int(handle.result or 0), domain_id=domain,
                       log_dir=Path(handle.log_dir), real_time_factor=rtf, round_trip_ms=rt,
                       counts=counts)


def _final_secondary_path(run: RunConfig, plant: Any, total: int) -> np.ndarray | None:
    """The true secondary path at the end of the run (as the pipeline's RunResult.s_true):
    after a path change, the changed one (the FIR plant is stepped with zero drive; the
    gearbox's actuator gain schedule is read at the sample after the run)."""
    if run.change_at_s is not None and run.plant == 'fir-benchmark':
        plant.reference(total)
        plant.step(np.zeros((total, plant.num_actuators)))
    if hasattr(plant, 'actuator_gain_at'):
        return plant.secondary_path(run.taps, at_sample=total)
    return plant.secondary_path(run.taps)


def same_signals(a: Any, b: Any, fields: tuple[str, ...] = ('e', 'd', 'e_w', 'y', 'v', 'u',
                                                           's_hat')) -> dict[str, bool]:
    """Field -> bit-identical (np.array_equal) between two results (RunResult, GraphResult)."""
    return {f: bool(np.array_equal(getattr(a, f), getattr(b, f))) for f in fields}


__all__ = ['FRAME_TOPICS', 'GraphResult', 'GraphRunError', 'run_graph', 'same_signals']
