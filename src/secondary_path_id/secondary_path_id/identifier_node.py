"""The identifier node: online S-hat identification and the probe (OnlineIdentifier) on the graph.

Lock-step (DESIGN.md §4): once the driver and the controller are matched it publishes the initial
``spid/estimate`` (valid_from = 0, transient local) and ``spid/probe`` [0]. For each frame k,
when ``plant/error`` [k] and ``anc/control`` [k] (for q) are both there, it updates S-hat with the
probe it sent for frame k, then publishes ``spid/error_w`` [k] (3K channels: e_w, e_s, and the e
they were formed from, so the controller needs no ``plant/error`` subscription), the
estimate in force from frame k+1 (valid_from = (k+1) N) and ``spid/probe`` [k+1].

Free-running (``free_running: true``; lock-step unchanged): the join resyncs (avc_common.join)
after a gap or a restart of a peer. A set for which this node sent no probe (the first after a
resync, or after this node restarted: its S-hat starts again from the initial estimate) is not
used for identification (``probe_missing``: e cannot be split without the probe the driver
added), nor is one whose error frame came in a burst rather than paced by the device clock
(``updates_unpaced``, avc_common.join.PaceMonitor: a backlog replayed after a link outage, whose
probe never reached the actuators); the estimate and the probe for the next frame are still
published, so the chain (driver, controller) resumes with the frame after it. The order differs
from lock-step: probe[k+1] first (the free-running driver drives a control frame without waiting
for its probe, and control[k+1] follows error_w[k] through the controller), then error_w[k],
then the estimate (a controller awaiting the update of frame k takes an estimate valid from
k+1 with no error_w[k] before it as the sign that none will come).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from avc_common.config import param
from avc_common.frames import FrameError, decode_frame, frame_to_cdr, secondary_path_to_cdr
from avc_common.join import PaceMonitor
from avc_common.node_base import AvcNode, run_node
from avc_common.qos import ESTIMATE_PUB, LOCKSTEP, LOCKSTEP_PUB
from avc_interfaces.msg import SecondaryPath, SignalFrame
from secondary_path_id.identifier import IdentifierConfig, OnlineIdentifier


@dataclass
class IdentifierNodeConfig:
    """Graph-level parameters of the identifier node."""

    frame_size: int = param(100, 'samples per frame N', lo=1, hi=1000, read_only=True)
    fs: float = param(10_000.0, 'sample rate [Hz]', lo=1.0, hi=1e6, read_only=True)
    num_actuators: int = param(1, 'actuators J', lo=1, hi=64, read_only=True)
    num_errors: int = param(1, 'error sensors K', lo=1, hi=64, read_only=True)
    probe_subscribers: int = param(1, 'subscribers of spid/probe to wait for (the driver)', lo=0,
                                   hi=100, read_only=True)
    error_w_subscribers: int = param(1, 'subscribers of spid/error_w to wait for', lo=0, hi=100,
                                     read_only=True)
    estimate_subscribers: int = param(1, 'subscribers of spid/estimate to wait for (the '
                                      'controller; a recorder then gets every estimate)', lo=0,
                                      hi=100, read_only=True)
    match_timeout_s: float = param(30.0, 'wall time to wait for the peers before failing [s]',
                                   lo=0.1, hi=3600.0, read_only=True)
    monitor_decimation: int = param(10, 'frames per monitor/* sample', lo=1, hi=1_000_000)
    free_running: bool = param(False, 'the plant side is paced by a clock (hardware bridge, '
                               'plant mode free): the join resyncs after a gap or a restart',
                               read_only=True)


class IdentifierNode(AvcNode):
    """OnlineIdentifier between plant/error, anc/control and spid/*."""

    def __init__(self) -> None:
        super().__init__('identifier')
        self.cfg = cfg = self.declare_config(IdentifierNodeConfig, on_change=self._on_change)
        self.monitor_decimation = cfg.monitor_decimation
        self.core = OnlineIdentifier(self.declare_config(IdentifierConfig), cfg.num_actuators,
                                     cfg.num_errors)
        self.n, self.fs = cfg.frame_size, cfg.fs
        j, k = cfg.num_actuators, cfg.num_errors
        self._names = {'probe': [f'v{i}' for i in range(j)],
                       'error_w': [f'{name}{i}' for name in ('e_w', 'e_s', 'e') for i in range(k)]}
        self._probes: dict[int, np.ndarray] = {}
        self.pace = PaceMonitor(self.n, self.fs)  # free-running: may a frame adapt S-hat?
        self._paced: dict[int, bool] = {}
        self.free = cfg.free_running
        self.join = self.make_join('update', frame_size=self.n, fs=self.fs, resync=self.free)
        self.join.add_input('error', k).add_input('control', j + k)
        self.declare_monitors('probe_gain', 's_hat_norm')
        self.pub_probe = self.create_publisher(SignalFrame, 'spid/probe', LOCKSTEP_PUB)
        self.pub_error_w = self.create_publisher(SignalFrame, 'spid/error_w', LOCKSTEP_PUB)
        self.pub_estimate = self.create_publisher(SecondaryPath, 'spid/estimate', ESTIMATE_PUB)
        sub_e = self.create_subscription(SignalFrame, 'plant/error', self._on_error, LOCKSTEP,
                                         raw=True)  # CDR bytes, decoded by the join
        sub_c = self.create_subscription(SignalFrame, 'anc/control', self._on_control, LOCKSTEP,
                                         raw=True)
        self.wait_for_peers({  # both sides of every match (see the controller node)
            'plant/error publishers': (sub_e.get_publisher_count, 1),
            'anc/control publishers': (sub_c.get_publisher_count, 1),
            'spid/probe subscribers': (self.pub_probe.get_subscription_count,
                                       cfg.probe_subscribers),
            'spid/error_w subscribers': (self.pub_error_w.get_subscription_count,
                                         cfg.error_w_subscribers),
            'spid/estimate subscribers': (self.pub_estimate.get_subscription_count,
                                          cfg.estimate_subscribers)}, cfg.match_timeout_s,
            self._start)

    def _on_change(self, name: str, value: Any) -> None:
        if name == 'monitor_decimation':
            self.monitor_decimation = value

    def _start(self) -> None:
        self.pub_estimate.publish(secondary_path_to_cdr(self.core.s_hat, 0, self.fs))
        self._publish_probe(0)

    def _publish_probe(self, k0: int) -> None:
        v = self.core.probe(self.n)
        self._probes[k0] = v
        self.pub_probe.publish(frame_to_cdr(v, k0, self.fs, self._names['probe']))

    def _on_error(self, raw: bytes) -> None:
        if self.free:  # was the frame paced by the device clock (not a replayed backlog)?
            try:
                frame = decode_frame(raw, self.cfg.num_errors, self.fs, self.n)
            except FrameError as err:
                self.join.refuse('error', err)
                return
            self._paced[frame.first_sample] = self.pace.arrived(frame.first_sample,
                                                                time.monotonic())
            while len(self._paced) > 2 * self.join.max_pending:
                del self._paced[next(iter(self._paced))]
            raw = frame
        self._update(self.join.offer('error', raw))

    def _on_control(self, raw: bytes) -> None:
        self._update(self.join.offer('control', raw))

    def _update(self, done: list[tuple[int, dict[str, Any]]]) -> None:
        j = self.cfg.num_actuators
        for k0, frames in done:
            v = self._probes.pop(k0, None)
            unpaced = self.free and v is not None and not self._paced.pop(k0, False)
            if unpaced or (v is None and self.free):  # resume with k0 + N
                # (no probe: after a resync or a restart; unpaced: a replayed backlog, whose
                # probe was never driven)
                self.counters['probe_missing' if v is None else 'updates_unpaced'] += 1
                self._probes.clear()  # (another numbering's, or lost frames')
                if v is None:
                    self.core.restart_lines()  # the probe history does not continue
                else:  # the frame passed without its probe reaching the actuators: the lines
                    self.core.advance(np.zeros_like(v))  # move on by it (bulk delay aligned)
                nxt = k0 + self.n
                self._publish_probe(nxt)
                self.pub_estimate.publish(secondary_path_to_cdr(self.core.s_hat, nxt, self.fs))
                continue
            if v is None:  # cannot happen in lock-step: the probe of k0 was sent by this node
                self.finish(1, f'no probe was sent for frame {k0}')
                return
            if self.free:  # probes of frames that were skipped are never needed
                for old in [key for key in self._probes if key < k0]:
                    del self._probes[old]
            q = np.array(frames['control'].data[:, j:])  # contiguous, as the pipeline's q
            e = frames['error'].data
            out = self.core.update(e, v, q)
            nxt = k0 + self.n
            if self.free:
                # the probe first: the free-running driver does not wait for it, and the control
                # frame it goes with follows error_w through the controller (lock-step: error_w
                # first, it is on the critical path and the driver waits for both)
                self._publish_probe(nxt)
            self.pub_error_w.publish(frame_to_cdr(np.hstack((out.e_w, out.e_s, e)), k0, self.fs,
                                                  self._names['error_w']))
            # the estimate after error_w: a free-running controller takes one valid after a
            # frame it has no error_w for as the sign that none will come
            self.pub_estimate.publish(secondary_path_to_cdr(self.core.s_hat, nxt, self.fs))
            if not self.free:
                self._publish_probe(nxt)
            self.counters['frames'] += 1
            if self.counters['frames'] % self.monitor_decimation == 0:  # (computed only then)
                self.monitor({'probe_gain': float(np.mean(self.core.gain)),
                              's_hat_norm': float(np.linalg.norm(self.core.s_hat))})


#: The config dataclasses whose fields this node declares as its ROS parameters (the
#: launcher checks --set and params files against them before anything starts).
PARAMETER_CONFIGS = (IdentifierNodeConfig, IdentifierConfig)


def main(args: list[str] | None = None) -> None:
    """Entry point ``identifier_node``."""
    sys.exit(run_node(IdentifierNode, args))
