"""The controller node: W(z) and Q(z) (anc_controller.fxlms.AdaptiveController) on the graph.

Per frame k (lock-step, DESIGN.md §4):

1. control: when ``plant/reference`` [k] and the ``spid/estimate`` in force for frame k
   (valid_from = k N) are both there, and the update of frame k-1 is done, publish
   ``anc/control`` [k] = (y, q): J + K channels, y then q;
2. update: when ``spid/error_w`` [k] is there (3K channels: e_w, e_s, then the e of
   ``plant/error`` [k] they were formed from), ``update(e, e_w, e_s)``. The controller does not
   subscribe ``plant/error`` itself: the identifier forwards e with e_w, which saves one delivery
   per frame on the lock-step critical path (docs/ARCHITECTURE.md).

Both are FrameJoins (avc_common.join); the two alternate strictly (control k, update k,
control k+1, ...), as the core requires.

Fixed estimate (standard FxLMS with the true S, method 'fxlms-true-s' of the pipeline): with
``fixed_s_hat`` set (YAML ``{shape: [K, J, L], taps: [...]}``, see
``avc_bringup.graph_params.fixed_s_hat_text``) the controller filters x by that estimate and
ignores the content of ``spid/estimate`` (it still waits for it, so the graph keeps its shape
and its lock-step order).

Free-running (``free_running: true``, set by the launcher for the hardware bridge or a plant in
``mode: free``; lock-step is unchanged): the joins resync (avc_common.join) and the controller does
not wait for anything the clock does not wait for. It controls each reference frame with the newest
estimate it has (not the one valid for that frame: after an identifier restart none would ever be;
S-hat = 0 before the first, so W does not adapt; the estimate reader is volatile,
``qos.ESTIMATE_FREE``, so that a restarted controller is not replayed the writer's history); the
update of a frame whose ``spid/error_w`` has not come when the next reference frame is there is lost
(``updates_lost``: W is not adapted for it; waiting would make every later drive frame late for the
bridge, which publishes reference[k] with error[k]). A source that publishes reference[k+1] with
error[k] instead (the plant node in ``mode: free``: it steps frame k on its tick, then gives the
graph a whole period for drive[k+1]) always has the next reference first; told so
(``reference_leads``, set by the launcher) or once updates are seen to trail their next reference
that way (anc_controller.update_wait: a few frames in a row, not one late update of a busy host, and
not while the updates are missing: a dead identifier), the controller waits for it while only one
newer reference is queued, and gives it up at the second (then only the newest reference is
controlled: the others' drive is already past due) or as soon as an estimate valid after that frame
comes without it (the identifier did not identify the frame and sends no error_w for it); references
that do not continue the last controlled one (a gap, a restarted plant side) restart the filter
lines from zero (``line_restarts``). Of a backlog of reference frames (a stall, or the queue of a
restarted controller) only the newest two are controlled (``references_dropped``): the drive of a
frame is due at the bridge before the next frame's reference. W is kept: the rig and its paths are
the same, so control resumes at once (a restarted controller starts from W = 0, as at any start). W
adapts only on frames whose reference came paced by the device clock (avc_common.join.PaceMonitor;
``updates_unpaced`` otherwise): a backlog replayed after a link outage was never driven, its errors
would push W the wrong way.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml

from anc_controller.fxlms import AdaptiveController, ControllerConfig
from anc_controller.update_wait import UpdateWait
from avc_common.config import ConfigError, param
from avc_common.frames import FrameError, decode_frame, decode_secondary_path, frame_to_cdr
from avc_common.join import PaceMonitor
from avc_common.node_base import AvcNode, run_node, take_queued
from avc_common.qos import ESTIMATE, ESTIMATE_FREE, LOCKSTEP, LOCKSTEP_PUB
from avc_common.run_tail import SUMMARY_WINDOW_S
from avc_common.runaway import GrowthTail
from avc_interfaces.msg import SecondaryPath, SignalFrame


@dataclass
class ControllerNodeConfig:
    """Graph-level parameters of the controller node."""

    frame_size: int = param(100, 'samples per frame N', lo=1, hi=1000, read_only=True)
    fs: float = param(10_000.0, 'sample rate [Hz]', lo=1.0, hi=1e6, read_only=True)
    num_references: int = param(1, 'reference channels I', lo=1, hi=256, read_only=True)
    num_actuators: int = param(1, 'actuators J', lo=1, hi=64, read_only=True)
    num_errors: int = param(1, 'error sensors K', lo=1, hi=64, read_only=True)
    s_hat_taps: int = param(32, 'taps L_s of the secondary-path estimates', lo=1, hi=4096,
                            read_only=True)
    control_subscribers: int = param(2, 'subscribers of anc/control to wait for (the driver and '
                                     'the identifier)', lo=0, hi=100, read_only=True)
    match_timeout_s: float = param(30.0, 'wall time to wait for the peers before failing [s]',
                                   lo=0.1, hi=3600.0, read_only=True)
    monitor_decimation: int = param(10, 'frames per monitor/* sample', lo=1, hi=1_000_000)
    fixed_s_hat: str = param('', "fixed secondary-path estimate, YAML '{shape: [K, J, L_s], "
                             "taps: [...]}' (row-major); set: spid/estimate is only waited for, "
                             "its taps are not used (standard FxLMS with a known S); '': use the "
                             'estimates', read_only=True)
    free_running: bool = param(False, 'the plant side is paced by a clock (hardware bridge, '
                               'plant mode free): the joins resync after a gap or a restart, '
                               'the newest estimate is used, a lost update is skipped',
                               read_only=True)
    reference_leads: bool = param(False, 'free-running: the plant side publishes reference[k+1] '
                                  'with error[k] (the plant node in mode free; set by the '
                                  'launcher): wait for each update from the first frame on '
                                  '(otherwise learned when an update first trails its next '
                                  'reference)', read_only=True)


def parse_fixed_s_hat(text: str, shape: tuple[int, int, int]) -> np.ndarray | None:
    """The ``fixed_s_hat`` parameter as a (K, J, L_s) array (None for '').

    :raises ConfigError: naming the parameter for bad YAML or a wrong shape.
    """
    if not text.strip():
        return None
    try:
        spec = yaml.safe_load(text)
        arr = np.asarray(spec['taps'], dtype=float).reshape(spec['shape'])
    except (yaml.YAMLError, TypeError, KeyError, ValueError) as err:
        raise ConfigError(f"parameter 'fixed_s_hat' must be YAML '{{shape: [K, J, L_s], taps: "
                          f"[...]}}': {err}") from None
    if arr.shape != shape:
        raise ConfigError(f"parameter 'fixed_s_hat' must have shape (K, J, L_s) = {shape}, got "
                          f'{arr.shape}')
    return arr


class ControllerNode(AvcNode):
    """AdaptiveController between plant/reference, spid/* and anc/control."""

    def __init__(self) -> None:
        super().__init__('controller')
        self.cfg = cfg = self.declare_config(ControllerNodeConfig, on_change=self._on_change)
        self.monitor_decimation = cfg.monitor_decimation
        fixed = parse_fixed_s_hat(cfg.fixed_s_hat, (cfg.num_errors, cfg.num_actuators,
                                                    cfg.s_hat_taps))
        self.use_estimate = fixed is None
        self.core = AdaptiveController(self.declare_config(ControllerConfig), cfg.num_references,
                                       cfg.num_actuators, cfg.num_errors, cfg.s_hat_taps,
                                       fixed_s_hat=fixed)
        self.n, self.fs = cfg.frame_size, cfg.fs
        j, k = cfg.num_actuators, cfg.num_errors
        self._names = [f'y{i}' for i in range(j)] + [f'q{i}' for i in range(k)]
        self.free = cfg.free_running
        self.join_control = self.make_join('control', frame_size=self.n, fs=self.fs,
                                           resync=self.free)
        self.join_control.add_input('reference', cfg.num_references)
        if not self.free:  # lock-step: the estimate valid for the frame; free: the newest
            self.join_control.add_input('estimate', None)
        self.join_update = self.make_join('update', frame_size=self.n, fs=self.fs,
                                          resync=self.free)
        self.join_update.add_input('error_w', 3 * k)
        self._ready: deque[tuple[int, dict[str, Any]]] = deque()
        self._next_control = 0  # first_sample of the next frame allowed to be controlled
        self._s_hat: np.ndarray | None = None  # free-running: the newest estimate
        self._awaiting: int | None = None  # free-running: frame controlled, update not yet done
        self._skipped: int | None = None  # free-running: the last frame whose update was given up
        self.wait = UpdateWait(cfg.reference_leads)  # free-running: wait for the update?
        self._identified_to = 0  # free-running: valid_from of the newest estimate (the
        # identifier is done with every frame before it, with or without an error_w)
        self._last_controlled: int | None = None
        self.pace = PaceMonitor(self.n, self.fs)  # free-running: may a frame adapt W?
        # ||W|| over the run's last window (avc_common.runaway, "diverged")
        self.w_growth = GrowthTail(-(-round(SUMMARY_WINDOW_S * self.fs) // self.n))
        self._paced: dict[int, bool] = {}
        self._adapt = False  # free-running: the frame awaiting its update may adapt W
        self.declare_monitors('w_norm')
        self.pub_control = self.create_publisher(SignalFrame, 'anc/control', LOCKSTEP_PUB)
        # raw=True: the callbacks get the CDR bytes, decoded by avc_common.frames (no Python
        # message is built; the same values, see frames.py)
        subs = {t: self.create_subscription(cls, t, cb, qos, raw=True) for t, cls, cb, qos in (
            ('plant/reference', SignalFrame, self._on_reference, LOCKSTEP),
            ('spid/estimate', SecondaryPath, self._on_estimate,
             ESTIMATE_FREE if self.free else ESTIMATE),
            ('spid/error_w', SignalFrame, self._on_error_w, LOCKSTEP))}
        # both sides of every match: a sample sent to a reader that has not matched its writer
        # yet is dropped and only repaired at the writer's next heartbeat (a stall of seconds)
        self.wait_for_peers({'anc/control subscribers': (self.pub_control.get_subscription_count,
                                                         cfg.control_subscribers),
                             **{f'{t} publishers': (s.get_publisher_count, 1)
                                for t, s in subs.items()}},
                            cfg.match_timeout_s, self._control_ready)
        self._sub_reference = subs['plant/reference']

    def _on_change(self, name: str, value: Any) -> None:
        if name == 'monitor_decimation':
            self.monitor_decimation = value

    # -- inputs ---------------------------------------------------------------------------
    def _on_reference(self, raw: bytes) -> None:
        if self.free:  # a backlog (after a stall or at a restart): only the newest counts
            for msg in [raw, *take_queued(self._sub_reference)]:
                for k0, frames in self.join_control.offer('reference', msg):
                    self._ready.append((k0, frames))
                    self._paced[k0] = self.pace.arrived(k0, time.monotonic())
            # older ones are too late (drive[k] is due at the bridge before reference[k + 1]);
            # the one before the newest is kept: a reference delayed by a DDS repair (the first
            # after a bridge restart) arrives with the next one, and the bridge's lock-step
            # handshake waits for its drive
            while len(self._ready) > 2:
                self._ready.popleft()
                self.counters['references_dropped'] += 1
        else:
            self._ready.extend(self.join_control.offer('reference', raw))
        self._control_ready()

    def _on_estimate(self, raw: bytes) -> None:
        try:
            est = decode_secondary_path(raw, self.cfg.num_errors, self.cfg.num_actuators,
                                        self.fs, self.cfg.s_hat_taps)
        except FrameError as err:
            self.join_control.refuse('estimate', err)
            return
        if self.free:
            self._s_hat = est.taps
            self._identified_to = est.valid_from  # (one writer, in order; a restarted one
            # starts again from its initial estimate, valid from 0)
            self._control_ready()
            return
        self._ready.extend(self.join_control.offer('estimate', est))
        self._control_ready()

    def _on_error_w(self, raw: bytes) -> None:
        if self.free and self._skipped is not None:
            try:
                frame = decode_frame(raw)
            except FrameError as err:
                self.join_update.refuse('error_w', err)
                return
            if frame.first_sample == self._skipped:  # it came, just after the next reference
                self.wait.came_late()
            self._update(self.join_update.offer('error_w', frame))
            return
        self._update(self.join_update.offer('error_w', raw))

    # -- core -----------------------------------------------------------------------------
    def _control_ready(self) -> None:
        if self.free:
            self._control_free()
            return
        while self.peers_ready and self._ready and self._ready[0][0] == self._next_control:
            k0, frames = self._ready.popleft()
            s_hat = frames['estimate'].taps if self.use_estimate else None
            out = self.core.control(frames['reference'].data, s_hat)
            self.pub_control.publish(frame_to_cdr(np.hstack((out.y, out.q)), k0, self.fs,
                                                  self._names))
            self._next_control = -1  # wait for update k

    def _control_free(self) -> None:
        """Free-running: control the queued reference frames (see the module docstring)."""
        if not self.peers_ready:
            return
        if self.use_estimate and self._s_hat is None:  # none yet: S-hat = 0 (W does not adapt)
            self._s_hat = np.zeros((self.cfg.num_errors, self.cfg.num_actuators,
                                    self.cfg.s_hat_taps))
        while self._ready:
            if self._awaiting is not None:
                # the identifier publishes the estimate for the next frame after error_w, and
                # without one for a frame it did not identify (a resync, an unpaced frame)
                given_up = self._identified_to > self._awaiting
                if self.wait.should_wait() and len(self._ready) < 2 and not given_up:
                    return  # this source sends the next reference first: the update is near
                # a newer reference is here and the update is not: control it now (on time
                # for the bridge) and do without that update (it normally comes within ~1 ms of
                # its reference, a frame period before the next one)
                self.core.skip_update()
                self.counters['updates_lost'] += 1
                self._skipped, self._awaiting = self._awaiting, None
                self.wait.given_up()
            if self.wait.trails:
                # this source publishes reference[k + 1] at the tick that takes drive[k]: with
                # a newer reference here, this one's drive is already past due (controlling it
                # anyway kept the loop one frame late for as long as no update came)
                while len(self._ready) > 1:
                    self._ready.popleft()
                    self.counters['references_dropped'] += 1
            k0, frames = self._ready.popleft()
            if self._last_controlled is not None and k0 != self._last_controlled + self.n:
                self.core.restart_lines()
                self.counters['line_restarts'] += 1
            out = self.core.control(frames['reference'].data,
                                    self._s_hat if self.use_estimate else None)
            self.pub_control.publish(frame_to_cdr(np.hstack((out.y, out.q)), k0, self.fs,
                                                  self._names))
            self._awaiting = self._last_controlled = k0
            self._adapt = self._paced.pop(k0, False)
            for old in [k for k in self._paced if k < k0]:
                del self._paced[old]
            self.join_update.skip_to(k0)  # its error_w is the next update (forward only)

    def _update(self, done: list[tuple[int, dict[str, Any]]]) -> None:
        k = self.cfg.num_errors
        for k0, frames in done:
            if self.free:
                if k0 != self._awaiting:  # not the frame controlled last: its update is lost
                    self.counters['updates_dropped'] += 1
                    continue
                self._awaiting = None
                self.wait.arrived(after_next_reference=bool(self._ready))
                if not self._adapt:  # its reference came in a burst: its drive was not applied
                    self.core.skip_update()
                    self.counters['updates_unpaced'] += 1
                    continue
            e_ws = frames['error_w'].data
            # contiguous copies of the slices: the matrix products of the core then sum in the
            # same order as in the in-process pipeline (bit-identical results)
            e_w, e_s, e = (np.array(e_ws[:, i * k:(i + 1) * k]) for i in range(3))
            self.core.update(e, e_w, e_s)
            self.w_growth.push(self.core.w_norm)
            self.counters['frames'] += 1
            self._next_control = k0 + self.n
            if self.counters['frames'] % self.monitor_decimation == 0:  # (computed only then)
                self.monitor({'w_norm': self.core.w_norm})
        if done:
            self._control_ready()

    def diagnostic_values(self) -> dict[str, Any]:
        """Counters, and the core's watchdog resets of W (gated and ungated), the ungated
        watchdog's back-offs of the W step and the step scale now; the loop gain in force and
        its rescales (the tracker's rises and reversals, the fall estimate's falls)."""
        values = super().diagnostic_values()
        values['watchdog_resets'] = self.core.resets
        values['watchdog_backoffs'] = self.core.backoffs
        values['w_step_scale'] = self.core.mu_scale
        values['loop_gain'] = self.core.loop_gain
        values['loop_gain_rescales'] = len(self.core.gain_events)
        values['w_growth_tail'] = self.w_growth.growth()
        if self.free:
            values['updates_trail'] = self.wait.trails
            values['updates_missing_run'] = self.wait.missing
        return values


#: The config dataclasses whose fields this node declares as its ROS parameters (the
#: launcher checks --set and params files against them before anything starts).
PARAMETER_CONFIGS = (ControllerNodeConfig, ControllerConfig)


def main(args: list[str] | None = None) -> None:
    """Entry point ``controller_node``."""
    sys.exit(run_node(ControllerNode, args))
