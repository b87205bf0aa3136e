"""The plant node: a plant core (gearbox or FIR benchmark) on the AVC topic contract.

Publishes ``plant/reference`` (I channels), ``plant/error`` (K channels), ``plant/disturbance``
(K channels, where the core knows d), ``/clock`` and ``monitor/*``; subscribes ``actuator/drive``
(J channels), joined by first_sample with :class:`avc_common.join.FrameJoin`.

Lock-step (``mode: lockstep``): once its peers are matched (at least ``reference_subscribers``,
``error_subscribers``, ``disturbance_subscribers`` and ``drive_publishers``; bounded by
``match_timeout_s``) and ``start_delay_s`` later (the peers' own discovery), it publishes
/clock = 0 and reference[0]; when drive[k] arrives it steps the core, publishes error[k]
(+ disturbance[k]), /clock = end of frame k and reference[k + 1]. After ``duration_s`` it exits
with status 0.

``speed_steps`` (plants with a shaft speed, the gearbox): (time [s], rpm) steps, each applied
with ``set_speed`` at the first frame boundary at or after its sample, before that frame's
reference is made: the in-process pipeline's ``RunConfig.speed_steps`` schedule.

An actuator gain change (gearbox: ``plant_options`` ``actuator_gain_steps``, from the RunConfig's
``change``/``change_at_s`` by avc_bringup.graph_params) is applied by the core itself on its exact
sample, whatever the frame partition; the node republishes ``plant/true_path`` (the path in force
from that sample) before the reference of the frame after it.

Free-running (``mode: free``): a wall-clock timer per frame (N / fs). At each tick the drive of
the frame is taken if it arrived; otherwise the miss is counted (``/diagnostics``,
``monitor/missed_frames``) and the last drive is held or zero is applied (``miss_policy``).

Timing (both modes): the frame round trip, reference[k] published -> drive[k] received, is kept
per frame; its p50/p99 are on /diagnostics and, with the frames/s and the real-time factor after
frame 0 (the start-up joins excluded), in the final ``run complete`` line.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock

from avc_common.config import ConfigError, param
from avc_common.frames import (
    FrameError,
    clock_cdr,
    decode_frame,
    frame_to_cdr,
    secondary_path_to_cdr,
)
from avc_common.node_base import AvcNode, PlantSidePeerCounts, plant_side_peers, run_node
from avc_common.qos import CLOCK, ESTIMATE, LOCKSTEP, LOCKSTEP_PUB
from avc_common.run_tail import SUMMARY_WINDOW_S, RunTail, plant_facts
from avc_interfaces.msg import SecondaryPath, SignalFrame
from gear_plant_sim.factory import PLANTS, make_plant

#: plant/states channels: PlantFrame.extras key -> channel names (the gearbox's, SPEC.md).
STATE_CHANNELS = {
    'mesh_force': ('mesh_force',), 'contact': ('contact',),
    'mesh_deflection': ('mesh_deflection',),
    'housing_disp': ('housing_y_S1R', 'housing_y_S1B', 'housing_y_S2R', 'housing_y_S2B'),
    'actuator_disp': ('actuator_disp_1', 'actuator_disp_2'),
}

#: Node parameters that are also FirBenchmarkConfig fields (passed to the core).
FIR_OPTIONS = ('tone_hz', 'amplitude', 'ref_noise_std', 'meas_noise_std')


@dataclass
class PlantNodeConfig(PlantSidePeerCounts):
    """Parameters of the plant node."""

    plant: str = param('fir-benchmark', 'plant core', choices=PLANTS, read_only=True)
    mode: str = param('lockstep', 'pacing: lockstep (wait for each drive frame, publish /clock) '
                      'or free (wall-clock timer, late drive frames are missed)',
                      choices=('lockstep', 'free'), read_only=True)
    frame_size: int = param(100, 'samples per frame N', lo=1, hi=1000, read_only=True)
    fs: float = param(10_000.0, 'sample rate [Hz]', lo=1.0, hi=1e6, read_only=True)
    duration_s: float = param(0.0, 'run length [s] (simulated time); 0 runs until stopped',
                              lo=0.0, hi=1e7, read_only=True)
    seed: int = param(0, 'seed of every random stream of the plant', lo=0, hi=2**32 - 1,
                      read_only=True)
    tone_hz: float = param(500.0, 'fir-benchmark: reference tone f [Hz]', lo=0.0, hi=5e5)
    amplitude: float = param(1.0, 'fir-benchmark: reference amplitude A', lo=0.0, hi=1e6)
    ref_noise_std: float = param(0.0, 'fir-benchmark: std of broadband noise on the reference',
                                 lo=0.0, hi=1e6)
    meas_noise_std: float = param(0.0, 'fir-benchmark: std of measurement noise on e [m/s^2]',
                                  lo=0.0, hi=1e6)
    plant_options: str = param('', 'further options of the plant core, a YAML mapping, e.g. '
                               '"{change_at: 50000}"', read_only=True)
    speed_steps: str = param('', 'shaft speed steps, a YAML list of [time_s, rpm] pairs, time in '
                             'simulated seconds from sample 0 of the run; a step is applied at '
                             'the first frame boundary at or after round(time_s fs) samples, '
                             'e.g. "[[3.0, 1000.0]]" (plants with a shaft speed: gearbox)',
                             read_only=True)
    miss_policy: str = param('hold', 'free mode: drive applied when a frame is late',
                             choices=('hold', 'zero'))
    match_timeout_s: float = param(30.0, 'wall time to wait for the peers before failing [s]',
                                   lo=0.1, hi=3600.0, read_only=True)
    start_delay_s: float = param(0.3, 'wall time from the peers being matched to reference[0] [s]: '
                                 'lets the peers finish their own discovery (a sample sent to a '
                                 'reader that has not matched its writer yet is repaired only at '
                                 "the writer's next heartbeat, a stall of seconds)", lo=0.0,
                                 hi=60.0, read_only=True)
    ack_timeout_s: float = param(0.5, 'at the end of the run: wall time to wait for the last '
                                 'frames to be acknowledged by every subscriber [s]', lo=0.0,
                                 hi=60.0, read_only=True)
    stall_timeout_s: float = param(30.0, 'lock-step: wall time without a drive frame after which '
                                   'the run fails with the join status (0: wait forever) [s]',
                                   lo=0.0, hi=3600.0, read_only=True)
    frame_id: str = param('plant', 'header.frame_id of the published frames', read_only=True)
    publish_states: bool = param(False, 'also publish plant/states every frame: the internal '
                                 'states of a plant that has them (gearbox: mesh force, contact '
                                 'state, mesh deflection, housing and actuator displacements)',
                                 read_only=True)
    true_path_taps: int = param(128, 'taps of the linearised secondary path published on '
                                'plant/true_path (at the start and after each speed step, for '
                                'evaluation; 0: not published)', lo=0, hi=4096, read_only=True)
    monitor_decimation: int = param(10, 'frames per monitor/* sample', lo=1, hi=1_000_000)


class PowerWindow:
    """Running sums of e^2 and d^2 over a monitor window (error power, attenuation)."""

    def __init__(self) -> None:
        self.e2 = self.d2 = 0.0
        self.n = 0

    def add(self, e: np.ndarray, d: np.ndarray | None) -> None:
        """Accumulate one frame."""
        self.e2 += float(np.sum(e * e))
        self.d2 += float(np.sum(d * d)) if d is not None else math.nan
        self.n += e.size

    def pop(self) -> dict[str, float]:
        """The window's error power [dB] and attenuation [dB]; restart the window."""
        out = {'error_power_db': 10.0 * math.log10(max(self.e2 / max(self.n, 1), 1e-300))}
        if math.isfinite(self.d2) and self.e2 > 0:
            out['attenuation_db'] = 10.0 * math.log10(max(self.d2, 1e-300) / self.e2)
        self.e2 = self.d2 = 0.0
        self.n = 0
        return out


class StateStats:
    """Plant states between two /diagnostics messages: mesh force, contact, displacements."""

    def __init__(self) -> None:
        self.samples = self.gap = 0
        self.force_max = -math.inf
        self.force_sum = 0.0
        self.disp2 = np.zeros(4)

    def add(self, extras: dict[str, np.ndarray]) -> None:
        """Accumulate one frame's extras (those the plant has)."""
        if 'mesh_force' in extras:
            force = np.asarray(extras['mesh_force'], dtype=float)
            self.force_max = max(self.force_max, float(force.max()))
            self.force_sum += float(force.sum())
            self.samples += force.size
        if 'contact' in extras:
            self.gap += int(np.count_nonzero(np.asarray(extras['contact']) == 0))
        if 'housing_disp' in extras:
            self.disp2 += np.sum(np.square(extras['housing_disp']), axis=0)

    def pop(self) -> dict[str, Any]:
        """Diagnostics values of the window (empty for a plant without states); restart."""
        if not self.samples:
            return {}
        rms = np.sqrt(self.disp2 / self.samples)
        out = {'mesh_force_mean_N': round(self.force_sum / self.samples, 3),
               'mesh_force_max_N': round(self.force_max, 3),
               'contact_loss_fraction': round(self.gap / self.samples, 6)}
        out.update({f'housing_y_rms_{name}_m': f'{v:.3e}'
                    for name, v in zip(('S1R', 'S1B', 'S2R', 'S2B'), rms, strict=True)})
        self.__init__()
        return out


class PlantNode(AvcNode):
    """A plant core behind the plant/* and actuator/drive topics; see the module docstring."""

    def __init__(self) -> None:
        super().__init__('plant')
        self.cfg = cfg = self.declare_config(PlantNodeConfig, on_change=self._on_change)
        self.monitor_decimation = cfg.monitor_decimation
        self.plant = make_plant(cfg.plant, **self._plant_options(cfg))
        self.n = cfg.frame_size
        self.fs = float(self.plant.fs)
        self.num_frames = round(cfg.duration_s * self.fs / self.n) if cfg.duration_s else 0
        self._speed_at = self._speed_steps(cfg, self.fs)
        if self._speed_at and not hasattr(self.plant, 'set_speed'):
            raise ConfigError(f"parameter 'speed_steps': plant {cfg.plant!r} has no shaft speed")
        # samples of the core's own actuator gain steps after sample 0 (for plant/true_path)
        self._gain_at = [k for k, _ in getattr(self.plant, 'actuator_gain_steps', ()) if k > 0]
        self.frame = 0
        self._u_last = np.zeros((self.n, self.plant.num_actuators))
        self._power = PowerWindow()
        self.run_tail = RunTail(self.plant.num_errors, round(SUMMARY_WINDOW_S * self.fs))
        self.declare_monitors('error_power_db', 'attenuation_db', 'missed_frames')
        self.pub_ref = self.create_publisher(SignalFrame, 'plant/reference', LOCKSTEP_PUB)
        self.pub_err = self.create_publisher(SignalFrame, 'plant/error', LOCKSTEP_PUB)
        self.pub_dist = self.create_publisher(SignalFrame, 'plant/disturbance', LOCKSTEP_PUB)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK)
        self.pub_states = (self.create_publisher(SignalFrame, 'plant/states', LOCKSTEP_PUB)
                           if cfg.publish_states else None)
        self.pub_true_path = (self.create_publisher(SecondaryPath, 'plant/true_path', ESTIMATE)
                              if cfg.true_path_taps and hasattr(self.plant, 'secondary_path')
                              else None)
        self._state_stats = StateStats()
        self._publish_true_path(0)  # transient local: late joiners get the one in force
        self.join = self.make_join('drive', frame_size=self.n, fs=self.fs,
                                   paced=cfg.mode == 'free')
        self.join.add_input('drive', self.plant.num_actuators)
        # raw=True: CDR bytes, decoded by avc_common.frames (no Python message is built)
        self.sub_drive = self.create_subscription(SignalFrame, 'actuator/drive', self._on_drive,
                                                  LOCKSTEP, raw=True)
        self._names = {key: [f'{key[0]}{c}' for c in range(count)] for key, count in (
            ('x', self.plant.num_references), ('e', self.plant.num_errors))}
        self._frame_timer = None
        # frame round trip: reference[k] published -> drive[k] received [s], per frame
        self._t_ref: dict[int, float] = {}
        self.round_trips: list[float] = []
        self.wait_for_peers(plant_side_peers(self.pub_ref, self.pub_err, self.pub_dist,
                                             self.sub_drive, cfg),
                            cfg.match_timeout_s, self._start_after_delay)
        self.get_logger().info(
            f'{cfg.plant} plant, {cfg.mode}, N = {self.n}, fs = {self.fs} Hz, I/J/K = '
            f'{self.plant.num_references}/{self.plant.num_actuators}/{self.plant.num_errors}, '
            + (f'{self.num_frames} frames' if self.num_frames else 'until stopped'))

    # -- set-up ---------------------------------------------------------------------------
    @staticmethod
    def _plant_options(cfg: PlantNodeConfig) -> dict[str, Any]:
        try:
            extra = yaml.safe_load(cfg.plant_options) if cfg.plant_options.strip() else {}
        except yaml.YAMLError as err:
            raise ConfigError(f"parameter 'plant_options' is not valid YAML: {err}") from None
        if not isinstance(extra, dict):
            raise ConfigError(f"parameter 'plant_options' must be a YAML mapping, got {extra!r}")
        opts: dict[str, Any] = {'fs': cfg.fs, 'seed': cfg.seed}
        if cfg.plant == 'fir-benchmark':
            opts.update({name: getattr(cfg, name) for name in FIR_OPTIONS})
        opts.update(extra)
        return opts

    @staticmethod
    def _speed_steps(cfg: PlantNodeConfig, fs: float) -> list[tuple[int, float]]:
        """``speed_steps`` as sorted (sample, rpm) pairs (the pipeline's ``speed_at``)."""
        if not cfg.speed_steps.strip():
            return []
        try:
            steps = yaml.safe_load(cfg.speed_steps)
            out = sorted((round(float(t) * fs), float(rpm)) for t, rpm in steps or [])
        except (yaml.YAMLError, TypeError, ValueError):
            raise ConfigError("parameter 'speed_steps' must be a YAML list of [time_s, rpm] "
                              f'pairs, got {cfg.speed_steps!r}') from None
        if any(k < 0 for k, _ in out):
            raise ConfigError("parameter 'speed_steps': times must be >= 0 s")
        return out

    def _on_change(self, name: str, value: Any) -> None:
        core_cfg = getattr(self.plant, 'config', None)
        if name in FIR_OPTIONS and core_cfg is not None and hasattr(core_cfg, name):
            setattr(core_cfg, name, value)
        elif name == 'monitor_decimation':
            self.monitor_decimation = value

    def _start_after_delay(self) -> None:
        if self.cfg.start_delay_s <= 0:
            self._start()
            return

        def once() -> None:
            timer.cancel()
            self._start()

        timer = self.create_timer(self.cfg.start_delay_s, once, clock=self._steady)

    def _start(self) -> None:
        self._t_start = self._steady.now()
        if self.cfg.mode == 'lockstep' and self.cfg.stall_timeout_s > 0:
            self._last_progress = (self.frame, self._t_start)
            self._stall_timer = self.create_timer(1.0, self._check_stall, clock=self._steady)
        self.monitor({'missed_frames': 0})
        self.pub_clock.publish(clock_cdr(0, self.fs))
        self._publish_reference()
        if self.cfg.mode == 'free':
            self._frame_timer = self.create_timer(self.n / self.fs, self._on_tick,
                                                  clock=self._steady)

    def _check_stall(self) -> None:
        frame, since = self._last_progress
        now = self._steady.now()
        if frame != self.frame:
            self._last_progress = (self.frame, now)
        elif (now - since).nanoseconds * 1e-9 > self.cfg.stall_timeout_s:
            self._stall_timer.cancel()
            self.finish(1, f'stalled: no actuator/drive frame {self.frame} (first_sample '
                        f'{self.frame * self.n}) for {self.cfg.stall_timeout_s} s; drive join: '
                        f'{self.join.status()}; last refusal: {self.join.last_refusal or "none"}')

    # -- frames ---------------------------------------------------------------------------
    def _on_drive(self, raw: bytes) -> None:
        try:
            frame = decode_frame(raw)
        except FrameError as err:
            self.join.refuse('drive', err)
            return
        t_ref = self._t_ref.pop(frame.first_sample, None)
        if t_ref is not None:
            self.round_trips.append(time.perf_counter() - t_ref)
        for _, frames in self.join.offer('drive', frame):
            self._step(frames['drive'].data)

    def _on_tick(self) -> None:
        frames = self.join.take(self.frame * self.n)
        if frames is not None:
            self._step(frames['drive'].data)
            return
        self.counters['missed_frames'] += 1
        self._step(self._u_last if self.cfg.miss_policy == 'hold' else self._u_last * 0.0)

    def _publish_reference(self) -> None:
        k0 = self.frame * self.n
        while self._speed_at and self._speed_at[0][0] <= k0:  # as pipeline.run, before x[k]
            rpm = self._speed_at.pop(0)[1]
            self.plant.set_speed(rpm)
            self.get_logger().info(f'speed step to {rpm} rpm at sample {k0}')
            self._publish_true_path(k0)
        gain_step = None
        while self._gain_at and self._gain_at[0] <= k0:  # applied by the core in frames < k
            gain_step = self._gain_at.pop(0)
            self.get_logger().info(f'actuator gain step at sample {gain_step}')
        if gain_step is not None:
            self._publish_true_path(gain_step)
        x = self.plant.reference(self.n)
        self.pub_ref.publish(frame_to_cdr(x, k0, self.fs, self._names['x'], self.cfg.frame_id))
        self._t_ref[k0] = time.perf_counter()
        if len(self._t_ref) > 1000:  # drive frames that never came (free mode, misses)
            self._t_ref.pop(next(iter(self._t_ref)))

    def _step(self, u: np.ndarray) -> None:
        k0 = self.frame * self.n
        if self.frame == 0:
            self._t_first_step = time.perf_counter()
        out = self.plant.step(u)
        self._u_last = u
        fid = self.cfg.frame_id
        self.pub_err.publish(frame_to_cdr(out.error, k0, self.fs, self._names['e'], fid))
        if out.extras:
            self._publish_states(out.extras, k0)
        # (evaluation topics: not encoded while nobody listens; checked every frame, so a
        # recorder or monitor that subscribes later gets them from then on)
        if out.disturbance is not None and self.pub_dist.get_subscription_count():
            self.pub_dist.publish(frame_to_cdr(out.disturbance, k0, self.fs, (), fid))
        self.frame += 1
        self.counters['frames'] += 1
        if self.pub_clock.get_subscription_count():
            self.pub_clock.publish(clock_cdr(self.frame * self.n, self.fs))
        self._power.add(out.error, out.disturbance)
        self.run_tail.push(out.error, out.disturbance)
        if self.frame % self.monitor_decimation == 0:
            values = {**self._power.pop(), 'missed_frames': self.counters['missed_frames']}
            self.monitor(values)
            self.write_status({**values, 'sim_s': self.frame * self.n / self.fs})
        if self.num_frames and self.frame >= self.num_frames:
            self._complete()
        else:
            self._publish_reference()

    def _complete(self) -> None:
        if self._frame_timer is not None:
            self._frame_timer.cancel()
        # timing of the frames (before the wait for the acknowledgements below)
        wall = (self._steady.now() - self._t_start).nanoseconds * 1e-9
        steady = max(time.perf_counter() - self._t_first_step, 1e-9)  # from the step of frame 0
        # let the last frames reach their subscribers before the process ends (bounded: a
        # reader's acknowledgement can wait for a heartbeat of seconds; the data went out)
        t_ack = time.perf_counter()
        deadline = t_ack + self.cfg.ack_timeout_s
        for pub in (self.pub_err, self.pub_dist, self.pub_clock):
            left = max(deadline - time.perf_counter(), 0.0)
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        t_ack = time.perf_counter() - t_ack
        p50, p99 = self.round_trip_ms()
        rest = self.frame - 1
        self.finish(0, f'run complete: {self.frame} frames of {self.n} samples '
                    f'({self.frame * self.n / self.fs} s), '
                    f'{self.counters["missed_frames"]} missed; {wall:.3f} s wall from the first '
                    f'reference, {self.frame / max(wall, 1e-9):.0f} frames/s, real-time factor '
                    f'{self.frame * self.n / self.fs / max(wall, 1e-9):.2f}; after frame 0: '
                    f'{rest / steady:.0f} frames/s, real-time factor '
                    f'{rest * self.n / self.fs / steady:.2f}; frame round trip '
                    f'p50 {p50:.3f} ms, p99 {p99:.3f} ms; last frames acknowledged in '
                    f'{t_ack:.3f} s')

    def run_facts(self) -> dict[str, Any]:
        """The run summary's facts: a gearbox's mesh frequency and controlled orders now."""
        return plant_facts(self.plant)

    def _publish_true_path(self, k0: int) -> None:
        """The plant's linearised secondary path, in force from sample k0 (evaluation only)."""
        if self.pub_true_path is not None:
            taps = self.plant.secondary_path(self.cfg.true_path_taps)
            self.pub_true_path.publish(secondary_path_to_cdr(taps, k0, self.fs,
                                                             self.cfg.frame_id))

    def _publish_states(self, extras: dict[str, np.ndarray], k0: int) -> None:
        keys = [key for key in STATE_CHANNELS if key in extras]
        if not keys:
            return
        self._state_stats.add(extras)
        if self.pub_states is not None:
            names = [name for key in keys for name in STATE_CHANNELS[key]]
            data = np.hstack([np.asarray(extras[key], dtype=float).reshape(self.n, -1)
                              for key in keys])
            self.pub_states.publish(frame_to_cdr(data, k0, self.fs, names, self.cfg.frame_id))

    def round_trip_ms(self) -> tuple[float, float]:
        """Median and 99th percentile of reference[k] -> drive[k] [ms] (nan before any)."""
        if not self.round_trips:
            return math.nan, math.nan
        p50, p99 = np.percentile(np.asarray(self.round_trips) * 1e3, [50, 99])
        return float(p50), float(p99)

    def diagnostic_values(self) -> dict[str, Any]:
        """The node's counters plus the frame round-trip percentiles [ms]."""
        values = super().diagnostic_values()
        values['missed_frames'] = self.counters['missed_frames']
        values.update(self._state_stats.pop())
        if self.round_trips:
            values['round_trip_p50_ms'], values['round_trip_p99_ms'] = self.round_trip_ms()
        return values


#: The config dataclasses whose fields this node declares as its ROS parameters (the
#: launcher checks --set and params files against them before anything starts).
PARAMETER_CONFIGS = (PlantNodeConfig,)


def main(args: list[str] | None = None) -> None:
    """Entry point ``plant_node``."""
    sys.exit(run_node(PlantNode, args))
