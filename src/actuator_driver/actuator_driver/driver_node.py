"""The driver node: control + probe -> safe actuator drive, as a lifecycle node.

For each frame k, when ``anc/control`` [k] (J + K channels: y then q) and ``spid/probe`` [k]
(J channels) are both there, it publishes ``actuator/drive`` [k] [N] from
:class:`actuator_driver.drive.DriveCore` (sum, force and current limits, slew limit, non-finite
guard), and with ``publish_current`` the coil currents on ``actuator/current`` [A] (GMA model).

Lifecycle (rclpy.lifecycle, as ros2_control's hardware components): *configure* checks the
parameters (an out-of-range limit fails the transition with the reason) and builds the core;
*activate* lets control through; *deactivate* ramps the drive to zero; *cleanup* drops the
core; *shutdown* and *error* zero the drive. Outside ACTIVE, while faulted or E-stopped, the
node still answers every frame, with a safe one (ramp, then zeros), so a free-running bridge
never holds a stale drive. ``autostart`` (default true) configures and activates at start-up:
the graphs need no lifecycle manager. A refused configuration (a limit out of range at start-up:
the message names it) leaves the node UNCONFIGURED, its drive zero, until the parameter is set
(``set_parameters`` checks it) and ``configure`` is called again.

Safety inputs: ``~/emergency_stop`` (std_srvs/Trigger) or ``actuator/emergency_stop``
(std_msgs/Bool, true): zeros from the next frame on, latched until ``~/reset`` (Trigger), which
also clears a watchdog fault; ``~/enable`` (std_srvs/SetBool). Watchdog
(``watchdog_timeout_s`` > 0 at start-up; the node then also subscribes ``plant/reference``): a
reference frame with no valid control frame after that time is a fault (armed once
``watchdog_arm_frames`` drive frames are out): the drive of it and of every later reference
frame ramps to zero. A control frame with a non-finite value never reaches the drive (the
core's guard zeroes it). State and counters are on /diagnostics.

Free-running (``free_running: true``, set by the launcher for the hardware bridge or a plant in
``mode: free``; lock-step unchanged): the join resyncs after a gap or a restart
(avc_common.join), a plant side whose numbering restarted is followed (its reference frames
re-arm the watchdog), and the probe is not waited for: a control frame whose probe is not there
(the identifier is dead or restarting) is driven without one (``probe_missing``), so the
identifier's death does not stop control. ``watchdog_recover_frames`` > 0 clears a watchdog
fault by itself once control has been back on time for that many consecutive reference frames
(an unattended rig that must resume after a restart or a link loss); 0 (default) latches it
until ``~/reset``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from actuator_driver.drive import DriveConfig, DriveCore, GmaConfig
from avc_common.config import ConfigError, param, validate
from avc_common.frames import FrameError, decode_frame, frame_to_cdr
from avc_common.node_base import AvcNode, run_node
from avc_common.params import ConfigParameters
from avc_common.qos import LOCKSTEP, LOCKSTEP_PUB
from avc_common.run_tail import SUMMARY_WINDOW_S
from avc_common.runaway import LimitTail
from avc_interfaces.msg import SignalFrame

#: Wall-clock period of the watchdog check [s].
WATCHDOG_PERIOD_S = 0.005


@dataclass
class DriverNodeConfig:
    """Graph-level parameters of the driver node."""

    frame_size: int = param(100, 'samples per frame N', lo=1, hi=1000, read_only=True)
    fs: float = param(10_000.0, 'sample rate [Hz]', lo=1.0, hi=1e6, read_only=True)
    num_actuators: int = param(1, 'actuators J', lo=1, hi=64, read_only=True)
    num_errors: int = param(1, 'error sensors K (anc/control carries J + K channels)', lo=1,
                            hi=64, read_only=True)
    drive_subscribers: int = param(1, 'subscribers of actuator/drive to wait for (the plant)',
                                   lo=0, hi=100, read_only=True)
    match_timeout_s: float = param(30.0, 'wall time to wait for the peers before failing [s]',
                                   lo=0.1, hi=3600.0, read_only=True)
    monitor_decimation: int = param(10, 'frames per monitor/* sample', lo=1, hi=1_000_000)
    autostart: bool = param(True, 'configure and activate at start-up (no lifecycle manager)',
                            read_only=True)
    watchdog_arm_frames: int = param(100, 'the watchdog is armed once this many drive frames '
                                     'are out (more than the bridge\'s start-up handshake: '
                                     'first-frame costs such as JIT compilation are no fault)',
                                     lo=1,
                                     hi=1_000_000, read_only=True)
    free_running: bool = param(False, 'the plant side is paced by a clock (hardware bridge, '
                               'plant mode free): resync after a gap or a restart, the probe is '
                               'not waited for', read_only=True)
    watchdog_recover_frames: int = param(0, 'clear a watchdog fault once control frames came on '
                                         'time for this many consecutive reference frames; 0: '
                                         'latched until ~/reset', lo=0, hi=1_000_000)
    publish_current: bool = param(False, 'also publish the coil currents on actuator/current '
                                  '[A] (GMA model)', read_only=True)


class DriverNode(AvcNode, LifecycleNode):
    """DriveCore between anc/control, spid/probe and actuator/drive, with a lifecycle."""

    def __init__(self) -> None:
        super().__init__('driver')
        self.cfg = cfg = self.declare_config(DriverNodeConfig, on_change=self._on_change)
        self.monitor_decimation = cfg.monitor_decimation
        # limits: checked again at configure (a bad start-up value fails the transition)
        self._drive_params = ConfigParameters(self, DriveConfig(), on_change=self._on_limit)
        self._gma_params = ConfigParameters(self, GmaConfig(), on_change=self._on_limit)
        # start-up values refused (the default stood in): configure fails until they are set
        self._refused = {m.split("'")[1]: m.split('; refused')[0] for m in
                         self._drive_params.refused_at_start + self._gma_params.refused_at_start}
        self.core: DriveCore | None = None
        self.configure_error = ''
        self.n, self.fs, self.j = cfg.frame_size, cfg.fs, cfg.num_actuators
        # the drive at its limit over the run's last window (avc_common.runaway, "diverged")
        self.limit_tail = LimitTail(round(SUMMARY_WINDOW_S * self.fs))
        self._names = [f'u{i}' for i in range(self.j)]
        self.free = cfg.free_running
        # with the watchdog on, the plant side's references tell a restart of its numbering
        # (a far-behind control frame may be a late one, replayed after a link came back)
        self._watch_refs = self._drive_params.config.watchdog_timeout_s > 0
        self.join = self.make_join('drive', frame_size=self.n, fs=self.fs, resync=self.free,
                                   restarts=not self._watch_refs, on_resync=self._on_resync)
        self.join.add_input('control', self.j + cfg.num_errors).add_input(
            'probe', self.j, required=not self.free)
        self.declare_monitors('clipped_samples')
        self.pub_drive = self.create_publisher(SignalFrame, 'actuator/drive', LOCKSTEP_PUB)
        self.pub_current = (self.create_publisher(SignalFrame, 'actuator/current', LOCKSTEP_PUB)
                            if cfg.publish_current else None)
        # raw=True: CDR bytes, decoded by avc_common.frames (no Python message is built)
        sub_c = self.create_subscription(SignalFrame, 'anc/control', self._on_control, LOCKSTEP,
                                         raw=True)
        sub_p = self.create_subscription(SignalFrame, 'spid/probe', self._on_probe, LOCKSTEP,
                                         raw=True)
        self.create_subscription(Bool, 'actuator/emergency_stop', self._on_estop_topic, 10)
        self.create_service(Trigger, '~/emergency_stop', self._srv_estop)
        self.create_service(Trigger, '~/reset', self._srv_reset)
        self.create_service(SetBool, '~/enable', self._srv_enable)
        self._pending: list[tuple[int, dict[str, Any]]] = []
        self._nonfinite: dict[int, np.ndarray] = {}  # first_sample -> the control's y
        self.last_driven = -1  # first_sample of the last published drive frame
        self._ref_times: dict[int, float] = {}  # watchdog: reference first_sample -> arrival
        self._last_control = -1  # first_sample of the newest valid control frame (recovery)
        self._on_time = 0  # consecutive reference frames with control on time (recovery)
        if self._drive_params.config.watchdog_timeout_s > 0:
            self.create_subscription(SignalFrame, 'plant/reference', self._on_reference,
                                     LOCKSTEP)
            self.create_timer(WATCHDOG_PERIOD_S, self._check_watchdog, clock=self._steady)
        self.wait_for_peers({'actuator/drive subscribers': (self.pub_drive.get_subscription_count,
                                                            cfg.drive_subscribers),
                             # both sides of every match (see the controller node)
                             'anc/control publishers': (sub_c.get_publisher_count, 1),
                             'spid/probe publishers': (sub_p.get_publisher_count, 1)},
                            cfg.match_timeout_s, lambda: self._drive([]))
        if cfg.autostart:
            self.trigger_configure()
            if self.core is not None:
                self.trigger_activate()

    # -- lifecycle ------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Check the limits and build the core (output disabled).

        SUCCESS: the core exists, INACTIVE. FAILURE: a parameter is out of range or of the
        wrong type (the reason is logged and in ``configure_error``); stays UNCONFIGURED.
        """
        try:
            if self._refused:
                raise ConfigError('; '.join(self._refused.values()))
            validate(self._drive_params.config)
            core = DriveCore(self._drive_params.config, self.j, self.fs,
                             self._gma_params.config)
        except ConfigError as err:
            self.configure_error = str(err)
            self.status_message = f'configure refused: {err}'
            self.get_logger().error(f'{self.status_message}; the drive stays zero (unconfigured) '
                                    'until the value is set and configure is called again')
            return TransitionCallbackReturn.FAILURE
        core.set_enabled(False)
        self.core, self.configure_error = core, ''
        self.status_message = 'inactive'
        self.get_logger().info(f'configured: force limit {core.force_limit:.1f} N, current gain '
                               f'{core.gma.current_gain:.2f} N/A')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Let control reach the drive. SUCCESS always (a latched E-stop stays latched)."""
        if self.core is not None:
            self.core.set_enabled(True)
        self.status_message = 'active'
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Ramp the drive to zero (frames keep flowing). SUCCESS always."""
        if self.core is not None:
            self.core.set_enabled(False)
        self.status_message = 'inactive'
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the core (frames are answered with zeros). SUCCESS always."""
        self.core = None
        self.status_message = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Zero the drive. SUCCESS always."""
        if self.core is not None:
            self.core.emergency_stop()
        self.status_message = 'finalized'
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Zero the drive and go back to UNCONFIGURED. SUCCESS always."""
        self.core = None
        self.status_message = 'error: unconfigured'
        return TransitionCallbackReturn.SUCCESS

    def _on_limit(self, name: str, _value: object) -> None:
        self._refused.pop(name, None)  # set at run time (checked): no longer refused

    # -- safety inputs --------------------------------------------------------------------
    def _estop(self, source: str) -> str:
        if self.core is not None:
            self.core.emergency_stop()
        msg = f'emergency stop ({source}) latched after drive frame {self.last_driven}'
        self.get_logger().error(msg)
        self.publish_diagnostics()
        return msg

    def _srv_estop(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        res.success, res.message = True, self._estop('service')
        return res

    def _on_estop_topic(self, msg: Bool) -> None:
        if msg.data:
            self._estop('topic')

    def _srv_reset(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        if self.core is None:
            res.success, res.message = False, 'not configured'
            return res
        was = self.core.state
        self.core.reset()
        self._ref_times.clear()
        res.success, res.message = True, f'reset from {was!r} after drive frame {self.last_driven}'
        self.get_logger().info(res.message)
        return res

    def _srv_enable(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        if self.core is None:
            res.success, res.message = False, 'not configured'
            return res
        self.core.set_enabled(req.data)
        res.success, res.message = True, f'output {"enabled" if req.data else "disabled"}'
        return res

    # -- frames ---------------------------------------------------------------------------
    def _on_change(self, name: str, value: Any) -> None:
        if name == 'monitor_decimation':
            self.monitor_decimation = value

    def _on_control(self, raw: bytes) -> None:
        try:
            frame = decode_frame(raw, finite=False)
        except FrameError as err:
            self.join.refuse('control', err)
            return
        if np.isfinite(frame.data).all():
            self._last_control = max(self._last_control, frame.first_sample)
        else:
            # keep it from the join (which would refuse it and stall the frame): the core's
            # guard zeroes the frame and counts it
            self._nonfinite[frame.first_sample] = np.array(frame.data[:, :self.j])
            frame = replace(frame, data=np.zeros_like(frame.data))
        self._drive(self.join.offer('control', frame))

    def _on_probe(self, raw: bytes) -> None:
        self._drive(self.join.offer('probe', raw))

    def _drive(self, done: list[tuple[int, dict[str, Any]]]) -> None:
        self._pending.extend(done)
        if not self.peers_ready:
            return
        done, self._pending = self._pending, []
        for k0, frames in done:
            if k0 <= self.last_driven:  # the watchdog already answered this frame
                continue
            # contiguous copies of the channel slices: the cores' matrix products then sum in the
            # same order as the in-process pipeline's (bit-identical results)
            y = self._nonfinite.pop(k0, None)
            if y is None:
                y = np.array(frames['control'].data[:, :self.j])
            probe = frames.get('probe')
            if probe is None:  # free-running only (lock-step waits for it)
                self.counters['probe_missing'] += 1
                v = np.zeros((self.n, self.j))
            else:
                v = probe.data
            if self.core is None:
                u = np.zeros((self.n, self.j))
            else:
                u = self.core.drive(y, v)
                self.limit_tail.push(u, self.core.force_limit)
            self._publish(k0, u)

    def _publish(self, k0: int, u: np.ndarray) -> None:
        self.pub_drive.publish(frame_to_cdr(u, k0, self.fs, self._names))
        if self.pub_current is not None and self.core is not None:
            self.pub_current.publish(frame_to_cdr(self.core.current(u), k0, self.fs,
                                                  self._names))
        self.last_driven = k0
        for k in [k for k in self._ref_times if k <= k0]:
            del self._ref_times[k]
        self.counters['frames'] += 1
        if self.core is not None:
            self.monitor({'clipped_samples': self.core.counters.clipped_samples},
                         self.core.counters.frames)

    # -- watchdog -------------------------------------------------------------------------
    def _on_resync(self, expected: int, k0: int, kind: str) -> None:
        """The join re-aligned; after a restart of the plant side's numbering, follow it."""
        if kind == 'restart':
            self._follow_restart(k0)

    def _follow_restart(self, k0: int) -> None:
        """Frames from k0 on are new (the plant side's numbering went back to k0)."""
        if self.last_driven >= k0:
            self.counters['plant_restarts'] += 1
        self.last_driven = min(self.last_driven, k0 - self.n)
        self._last_control = min(self._last_control, k0 - self.n)
        self._ref_times.clear()
        if self._watch_refs and self.join.next_first_sample > k0:
            self.join.realign(k0)

    def _on_reference(self, msg: SignalFrame) -> None:
        k0 = int(msg.first_sample)
        if self.free and k0 < self.last_driven - self.join.max_pending * self.n:
            self._follow_restart(k0)  # the plant side restarted its numbering
        if self.core is not None and self.core.fault and self.cfg.watchdog_recover_frames:
            self._recover(k0)
        # armed after the start-up frames: the peers' first frames are slow (JIT, discovery)
        if k0 > self.last_driven and self.counters['frames'] >= self.cfg.watchdog_arm_frames:
            self._ref_times[k0] = time.monotonic()
        if self.core is not None and self.core.fault:
            self._answer_references()

    def _recover(self, k0: int) -> None:
        """Faulted, reference frame k0 arrived: count it as on time if the control frame of
        the frame before it is there; enough in a row clear the fault (watchdog only)."""
        if not self.core.fault.startswith('watchdog'):
            return
        self._on_time = self._on_time + 1 if self._last_control >= k0 - self.n else 0
        if self._on_time >= self.cfg.watchdog_recover_frames:
            self.get_logger().warning(f'watchdog: control frames on time for {self._on_time} '
                                      f'reference frames, fault cleared at frame {k0}')
            self.core.reset()
            self._on_time = 0
            self._ref_times.clear()
            self.counters['watchdog_recoveries'] += 1
            self.status_message = self.core.state
            self.join.skip_to(k0)

    def _check_watchdog(self) -> None:
        core, timeout = self.core, self._drive_params.config.watchdog_timeout_s
        if core is None or timeout <= 0 or not self._ref_times:
            return
        k0 = min(self._ref_times)
        if not core.fault and time.monotonic() - self._ref_times[k0] > timeout:
            core.set_fault(f'watchdog: no valid control frame for reference frame {k0} within '
                           f'{timeout} s')
            self.counters['watchdog_trips'] += 1
            self.status_message = core.state
            self.get_logger().error(f'{core.fault}; ramping the drive to zero')
            self.publish_diagnostics()
        if core.fault:
            self._answer_references()

    def _answer_references(self) -> None:
        """Faulted: a safe drive frame for the newest reference frame not yet driven.

        Older ones are too late for a free-running bridge (it has moved on: they would only be
        refused as stale and use up the ramp); in lock-step only one is ever pending.
        """
        pending = [k for k in self._ref_times if k > self.last_driven]
        if pending:
            k0 = max(pending)
            gap = k0 > self.last_driven + self.n  # frames in between went undriven
            self._publish(k0, self.core.safe_frame(self.n, after_gap=gap))
            self.join.skip_to(k0 + self.n)

    # -- diagnostics ----------------------------------------------------------------------
    def diagnostic_values(self) -> dict[str, Any]:
        """The node's counters plus the drive core's (frames, clipped, non-finite, state)."""
        values = super().diagnostic_values()
        if self.core is not None:
            counters = asdict(self.core.counters)
            counters.update(counters.pop('extra'))
            values.update({f'drive/{k}': v for k, v in counters.items()})
            values['drive/state'] = self.core.state
        else:
            values['drive/state'] = 'unconfigured'
        values['drive/last_first_sample'] = self.last_driven
        values['drive/at_limit_tail'] = self.limit_tail.fraction()
        return values

    def diagnostic_level(self) -> bytes:
        """ERROR while faulted or E-stopped, else the base level."""
        if self.configure_error or (self.core is not None
                                    and (self.core.fault or self.core.estopped)):
            return DiagnosticStatus.ERROR
        return super().diagnostic_level()


#: The config dataclasses whose fields this node declares as its ROS parameters (the
#: launcher checks --set and params files against them before anything starts).
PARAMETER_CONFIGS = (DriverNodeConfig, DriveConfig, GmaConfig)


def main(args: list[str] | None = None) -> None:
    """Entry point ``driver_node``."""
    sys.exit(run_node(DriverNode, args))
