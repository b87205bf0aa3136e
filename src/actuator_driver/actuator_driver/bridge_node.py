"""The hardware bridge node: a DAQ backend on the plant node's topics, free-running.

Publishes ``plant/reference`` (I channels), ``plant/error`` (K channels), ``plant/disturbance``
(K, only where the backend knows d: the loopback's plant core), ``/clock`` and ``monitor/*``;
consumes ``actuator/drive`` (J channels, [N]) joined by first_sample: the same topics and
messages as ``gear_plant_sim.plant_node``, so a graph swaps one for the other by one argument
(``./avc launch GRAPH --plant hardware --backend loopback``).

Start-up handshake: the first ``warmup_frames`` frames are exchanged in lock-step (each waits
for its drive frame), so that the peers' first-frame costs (imports, first BLAS calls, a DDS
repair stall of seconds) do not overflow their joins; then the device clock is re-anchored
(``Backend.resync``) and the run free-runs. A handshake frame whose drive has not come after
``warmup_resend_s`` is published again (the same messages), until it comes or
``warmup_timeout_s`` is over: a consumer whose own side of a DDS match completed after the
first send never got that volatile sample (the bridge's writer had already counted its reader),
and without a frame nothing downstream ever moves; a consumer that did get it drops the repeat
(``FrameJoin``: same first_sample, same samples) and re-sends its own output of that frame
(``AvcNode.make_join``), in case that was what got lost. The failure names the matched peers
and the last drive frame seen.

An I/O thread runs the device loop (the device's clock paces it; the loopback's is the wall clock):
read input frame m (blocks until it is complete), publish reference[m] and error[m], take drive[m-1]
(it had one frame period to arrive) and write it as the next output frame. The loop never waits for
DDS: its publishes go through an outbox made by a thread of its own (:mod:`avc_common.outbox`; a
publish towards a frozen reader blocked the device loop, which then wrote no output at all). A drive
frame that is late is a miss: the last drive is held for at most ``max_held_frames`` frames
(``miss_policy: hold``), then the outputs are zero. Volts <-> SI units through the channel map and
calibration (:mod:`actuator_driver.bridge`); the backend is chosen by ``backend`` with its own
``backend_options`` (:mod:`actuator_driver.backends`). The drive computed from frame k reaches the
actuators during frame k + d (d >= 2: the backend's output buffer); the controller's online S-hat
identification absorbs that delay if L_s >= d N + the length of the path itself (docs/HARDWARE.md).

The loopback backend takes its plant from the plant node's parameters (``plant``, ``seed``,
``tone_hz``, ..., ``plant_options``), so the swapped node gets the same ones.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock

from actuator_driver.backends import BACKENDS, BackendError, make_backend
from actuator_driver.bridge import ChannelIo, ChannelMap, parse_list
from actuator_driver.drive import GmaConfig, GmaModel
from avc_common.config import ConfigError, param
from avc_common.frames import encode_frame, stamp
from avc_common.node_base import AvcNode, PlantSidePeerCounts, plant_side_peers, run_node
from avc_common.outbox import Outbox
from avc_common.qos import CLOCK, LOCKSTEP, LOCKSTEP_PUB
from avc_common.run_tail import SUMMARY_WINDOW_S, RunTail, plant_facts
from avc_interfaces.msg import SignalFrame

#: Seconds of the device loop's publishes the outbox holds (8 calls per frame at most) while
#: its worker is stuck in a publish; then the oldest are dropped (counted).
OUTBOX_HOLD_S = 5.0
#: Wall time to wait for the outbox's queued publishes at the end of a run [s].
OUTBOX_FLUSH_S = 2.0
#: Node parameters passed to the loopback's FIR benchmark core (as the plant node's).
FIR_OPTIONS = ('tone_hz', 'amplitude', 'ref_noise_std', 'meas_noise_std')


@dataclass
class BridgeNodeConfig(PlantSidePeerCounts):
    """Parameters of the hardware bridge node."""

    backend: str = param('loopback', 'DAQ backend', choices=BACKENDS, read_only=True)
    backend_options: str = param('', "the backend's options, a YAML mapping (loopback: "
                                 'io_delay_frames; portaudio: device, latency, prefill_frames; '
                                 'nidaqmx: device, ai_channels, ao_channels, ...)',
                                 read_only=True)
    frame_size: int = param(100, 'samples per frame N', lo=1, hi=1000, read_only=True)
    fs: float = param(10_000.0, 'sample rate [Hz]', lo=1.0, hi=1e6, read_only=True)
    num_references: int = param(1, 'reference sensors I', lo=1, hi=256, read_only=True)
    num_actuators: int = param(1, 'actuators J', lo=1, hi=64, read_only=True)
    num_errors: int = param(1, 'error sensors K', lo=1, hi=64, read_only=True)
    duration_s: float = param(0.0, 'run length [s]; 0 runs until stopped', lo=0.0, hi=1e7,
                              read_only=True)
    reference_inputs: str = param('', 'physical inputs of the reference sensors, a YAML list '
                                  "('': 0 .. I-1)", read_only=True)
    error_inputs: str = param('', "physical inputs of the error sensors, a YAML list ('': I .. "
                              'I+K-1)', read_only=True)
    drive_outputs: str = param('', "physical outputs of the actuator amplifiers ('': 0 .. J-1)",
                               read_only=True)
    reference_sensitivity: str = param('', 'reference sensor sensitivity [V per unit], a number '
                                       "or a list ('': 1.0)", read_only=True)
    reference_offset: str = param('', "reference sensor offset [V] ('': 0)", read_only=True)
    error_sensitivity: str = param('', 'error sensor sensitivity [V/(m/s^2)], e.g. 0.0102 for '
                                   "100 mV/g ('': 1.0)", read_only=True)
    error_offset: str = param('', "error sensor offset [V] ('': 0)", read_only=True)
    amplifier_gain: str = param('', "amplifier transconductance [A/V] per output ('': 1.0)",
                                read_only=True)
    output_limit_v: float = param(10.0, 'output range of the DAQ, +-V (outputs are clipped)',
                                  lo=1e-3, hi=1e3, read_only=True)
    warmup_frames: int = param(10, 'start-up handshake: frames exchanged in lock-step (each '
                               'waits for its drive frame) before the device clock is '
                               're-anchored and the run free-runs', lo=0, hi=10_000,
                               read_only=True)
    warmup_timeout_s: float = param(30.0, 'wall time a handshake frame may wait for its drive '
                                    '[s]', lo=0.1, hi=3600.0, read_only=True)
    warmup_resend_s: float = param(0.25, 'start-up handshake: publish a frame again when its '
                                   'drive has not come after this wall time [s] (a reader that '
                                   'matched after the send never got it; the consumers drop '
                                   'repeats)', lo=0.001, hi=3600.0, read_only=True)
    miss_policy: str = param('hold', 'drive frame late: hold the last one or output zero',
                             choices=('hold', 'zero'))
    max_held_frames: int = param(5, 'consecutive late drive frames held before zero', lo=0,
                                 hi=1000)
    publish_output: bool = param(False, 'also publish the volts written on bridge/output',
                                 read_only=True)
    plant: str = param('fir-benchmark', 'loopback: plant core', choices=('fir-benchmark',
                                                                          'gearbox'),
                       read_only=True)
    seed: int = param(0, 'loopback: seed of the plant', lo=0, hi=2**32 - 1, read_only=True)
    tone_hz: float = param(500.0, 'loopback fir-benchmark: reference tone [Hz]', lo=0.0,
                           hi=5e5, read_only=True)
    amplitude: float = param(1.0, 'loopback fir-benchmark: reference amplitude', lo=0.0, hi=1e6,
                             read_only=True)
    ref_noise_std: float = param(0.0, 'loopback fir-benchmark: reference noise std', lo=0.0,
                                 hi=1e6, read_only=True)
    meas_noise_std: float = param(0.0, 'loopback fir-benchmark: measurement noise std', lo=0.0,
                                  hi=1e6, read_only=True)
    plant_options: str = param('', 'loopback: further options of the plant core (YAML mapping)',
                               read_only=True)
    match_timeout_s: float = param(30.0, 'wall time to wait for the peers before failing [s]',
                                   lo=0.1, hi=3600.0, read_only=True)
    start_delay_s: float = param(0.3, 'wall time from the peers being matched to the start of '
                                 'the device loop [s]', lo=0.0, hi=60.0, read_only=True)
    ack_timeout_s: float = param(0.5, 'at the end: wait for the last frames to be acknowledged '
                                 '[s]', lo=0.0, hi=60.0, read_only=True)
    frame_id: str = param('hardware', 'header.frame_id of the published frames', read_only=True)
    monitor_decimation: int = param(10, 'frames per monitor/* sample', lo=1, hi=1_000_000)


def _yaml_mapping(text: str, name: str) -> dict[str, Any]:
    try:
        out = yaml.safe_load(text) if text.strip() else {}
    except yaml.YAMLError as err:
        raise ConfigError(f'parameter {name!r} is not valid YAML: {err}') from None
    if not isinstance(out, dict):
        raise ConfigError(f'parameter {name!r} must be a YAML mapping, got {text!r}')
    return out


class BridgeNode(AvcNode):
    """A DAQ backend behind the plant/* and actuator/drive topics; see the module docstring."""

    def __init__(self) -> None:
        super().__init__('bridge')
        self.cfg = cfg = self.declare_config(BridgeNodeConfig, on_change=self._on_change,
                                             strict=True)
        self.monitor_decimation = cfg.monitor_decimation
        gma = GmaModel(self.declare_config(GmaConfig, strict=True))
        self.n, self.fs = cfg.frame_size, cfg.fs
        i, j, k = cfg.num_references, cfg.num_actuators, cfg.num_errors
        channels = ChannelMap.from_params(i, j, k, cfg.reference_inputs, cfg.error_inputs,
                                          cfg.drive_outputs)
        self.io = ChannelIo(
            channels,
            parse_list(cfg.reference_sensitivity, 'reference_sensitivity', [1.0] * i, i),
            parse_list(cfg.reference_offset, 'reference_offset', [0.0] * i, i),
            parse_list(cfg.error_sensitivity, 'error_sensitivity', [1.0] * k, k),
            parse_list(cfg.error_offset, 'error_offset', [0.0] * k, k),
            parse_list(cfg.amplifier_gain, 'amplifier_gain', [1.0] * j, j),
            gma.current_gain, cfg.output_limit_v)
        self.i, self.j, self.k = i, j, k
        try:
            self.backend = make_backend(cfg.backend, self.fs, self.n, self.io,
                                        _yaml_mapping(cfg.backend_options, 'backend_options'),
                                        self._make_plant)
        except BackendError as err:
            raise ConfigError(str(err)) from None
        self.num_frames = round(cfg.duration_s * self.fs / self.n) if cfg.duration_s else 0
        self.run_tail = RunTail(k, round(SUMMARY_WINDOW_S * self.fs))
        self.declare_monitors('error_power_db', 'attenuation_db', 'missed_frames')
        self.pub_ref = self.create_publisher(SignalFrame, 'plant/reference', LOCKSTEP_PUB)
        self.pub_err = self.create_publisher(SignalFrame, 'plant/error', LOCKSTEP_PUB)
        self.pub_dist = self.create_publisher(SignalFrame, 'plant/disturbance', LOCKSTEP_PUB)
        self.pub_out = (self.create_publisher(SignalFrame, 'bridge/output', LOCKSTEP_PUB)
                        if cfg.publish_output else None)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK)
        self.join = self.make_join('drive', frame_size=self.n, fs=self.fs, paced=True,
                                   answer_repeats=False)  # (its own re-sends start them)
        self.join.add_input('drive', j)
        self.sub_drive = self.create_subscription(SignalFrame, 'actuator/drive', self._on_drive,
                                                  LOCKSTEP)
        self._names = {'x': [f'x{c}' for c in range(i)], 'e': [f'e{c}' for c in range(k)],
                       'v': [f'ao{c}' for c in range(channels.num_outputs)]}
        # the join: executor thread offers, I/O thread takes (and waits during the handshake)
        self._lock = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._thread_result: tuple[int, str] | None = None
        self._u_last = np.zeros((self.n, j))
        self._held = 0
        self._t_ref: dict[int, float] = {}
        self._sent: list[tuple[Any, SignalFrame]] = []  # the last frame's messages (re-sends)
        # the device loop's publishes, made by a thread of their own (avc_common.outbox: a
        # publish towards a frozen reader blocked the device loop); a few seconds of frames
        self.outbox = Outbox(max(1000, 8 * round(OUTBOX_HOLD_S * self.fs / self.n)), 'publish')
        self._last_drive: int | None = None  # first_sample of the newest drive frame seen
        self.round_trips: list[float] = []
        self.frame = 0
        self._t_start = self._t_free = 0.0
        self.wait_for_peers(plant_side_peers(self.pub_ref, self.pub_err, self.pub_dist,
                                             self.sub_drive, cfg),
                            cfg.match_timeout_s, self._start_after_delay)
        self.create_timer(0.02, self._check_thread, clock=self._steady)
        self.get_logger().info(
            f'{cfg.backend} backend, N = {self.n}, fs = {self.fs} Hz, I/J/K = {i}/{j}/{k}, '
            f'inputs {list(channels.reference_inputs)} (reference) {list(channels.error_inputs)}'
            f' (error), outputs {list(channels.drive_outputs)}, current gain '
            f'{gma.current_gain:.2f} N/A, ' + (f'{self.num_frames} frames' if self.num_frames
                                               else 'until stopped'))

    def run_facts(self) -> dict[str, Any]:
        """The run summary's facts: the loopback plant's mesh frequency and controlled orders
        (a gearbox); none for a device."""
        return plant_facts(getattr(self.backend, 'plant', None))

    def _make_plant(self) -> Any:
        from gear_plant_sim.factory import make_plant
        opts: dict[str, Any] = {'fs': self.cfg.fs, 'seed': self.cfg.seed}
        if self.cfg.plant == 'fir-benchmark':
            opts.update({name: getattr(self.cfg, name) for name in FIR_OPTIONS})
        opts.update(_yaml_mapping(self.cfg.plant_options, 'plant_options'))
        return make_plant(self.cfg.plant, **opts)

    def _on_change(self, name: str, value: Any) -> None:
        if name == 'monitor_decimation':
            self.monitor_decimation = value

    # -- start and stop -------------------------------------------------------------------
    def _start_after_delay(self) -> None:
        def once() -> None:
            timer.cancel()
            self._thread = threading.Thread(target=self._io_loop, name='daq', daemon=True)
            self._t_start = time.perf_counter()
            self._thread.start()

        timer = self.create_timer(max(self.cfg.start_delay_s, 1e-3), once, clock=self._steady)

    def _check_thread(self) -> None:
        """Executor side: end the run once the I/O thread is done (finish is not thread-safe)."""
        if self._thread_result is None or self.exit_code is not None:
            return
        code, message = self._thread_result
        self.outbox.flush(OUTBOX_FLUSH_S)  # the run's last frames out before the acks
        if code == 0:
            self._wait_acked()
        self.finish(code, message)

    def _wait_acked(self) -> None:
        deadline = time.perf_counter() + self.cfg.ack_timeout_s
        for pub in (self.pub_err, self.pub_dist, self.pub_clock):
            left = max(deadline - time.perf_counter(), 0.0)
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

    def destroy_node(self) -> None:
        """Stop the I/O thread (outputs to zero) and release the device."""
        self._stop.set()
        with self._lock:
            self._lock.notify_all()  # a handshake wait
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.outbox.close(OUTBOX_FLUSH_S)
        try:
            self.backend.close()
        except BackendError as err:
            self.get_logger().error(f'closing the backend: {err}')
        super().destroy_node()

    # -- the device loop (I/O thread) -----------------------------------------------------
    def _io_loop(self) -> None:
        try:
            self.backend.start()
            self.outbox.put(self.monitor, {'missed_frames': 0})
            while not self._stop.is_set():
                frame = self.backend.read()
                m = self.frame
                self._publish_inputs(frame)  # reference[m], error[m]
                if m < self.cfg.warmup_frames:  # handshake: lock-step, then a fresh clock
                    self._wait_for_drive(m)
                    self.backend.resync()
                    self._t_free = time.perf_counter()
                # drive[m-1] had the frame period m to arrive; it acts during frame m-1+d
                volts = self.io.drive_to_volts(self._drive_for(m - 1))
                self.backend.write(volts)
                if self.pub_out is not None and m >= 1:  # what the device got for drive[m-1]
                    self.outbox.put(self.pub_out.publish, encode_frame(
                        volts, (m - 1) * self.n, self.fs, self._names['v'], self.cfg.frame_id))
                if self.num_frames and self.frame >= self.num_frames:
                    self._thread_result = (0, self._summary())
                    break
            else:
                self._thread_result = (0, 'stopped')
        except BackendError as err:
            self._thread_result = (1, f'backend {self.cfg.backend!r} failed: {err}')
        except Exception as err:  # reported as the node's failure, not lost
            self._thread_result = (1, f'device loop failed: {type(err).__name__}: {err}')
        finally:
            try:
                self.backend.write(np.zeros((self.n, self.backend.num_outputs)))
                self.backend.stop()
            except BackendError as err:
                self.get_logger().error(f'stopping the backend: {err}')

    def _wait_for_drive(self, m: int) -> None:
        """Handshake frame m: block until drive[m] is there (the chain did frame m); publish
        frame m again every ``warmup_resend_s`` until then (module docstring)."""
        pending = self.join.inputs['drive'].pending
        resend, timeout = self.cfg.warmup_resend_s, self.cfg.warmup_timeout_s
        deadline = time.monotonic() + timeout
        sends = 1
        while True:
            left = deadline - time.monotonic()
            with self._lock:
                if self._lock.wait_for(lambda: m * self.n in pending or self._stop.is_set(),
                                       timeout=max(min(resend, left), 0.0)):
                    return
            if left <= resend:
                break
            for pub, msg in self._sent:
                self.outbox.put(pub.publish, msg)
            sends += 1
            self.counters['handshake_resends'] += 1
        if self.trace is not None:
            self.trace.summary(f'handshake frame {m}')
        last = 'none' if self._last_drive is None else f'frame {self._last_drive // self.n}'
        raise BackendError(
            f'start-up handshake: no drive frame {m} within {timeout} s ({sends} sends of '
            f'frame {m}); matched: {self.pub_ref.get_subscription_count()} subscribers of '
            f'plant/reference, {self.pub_err.get_subscription_count()} of plant/error, '
            f'{self.sub_drive.get_publisher_count()} publishers of actuator/drive; last drive '
            f'received: {last}; the chain plant/reference -> controller -> anc/control -> '
            'driver -> actuator/drive stopped (see the peers\' logs)')

    def _publish_inputs(self, frame: Any) -> None:
        x, e = self.io.inputs_to_signals(frame.inputs)
        k0, fid = self.frame * self.n, self.cfg.frame_id
        ref = encode_frame(x, k0, self.fs, self._names['x'], fid)
        self.outbox.put(self.pub_ref.publish, ref)
        self._t_ref[k0] = time.perf_counter()
        if len(self._t_ref) > 1000:
            self._t_ref.pop(next(iter(self._t_ref)))
        sent = [(self.pub_ref, ref),
                (self.pub_err, encode_frame(e, k0, self.fs, self._names['e'], fid))]
        if frame.disturbance is not None:
            sent.append((self.pub_dist, encode_frame(frame.disturbance, k0, self.fs, (), fid)))
        for pub, msg in sent[1:]:
            self.outbox.put(pub.publish, msg)
        if self.frame < self.cfg.warmup_frames:  # kept for the handshake's re-sends
            self._sent = sent
        self.run_tail.push(e, frame.disturbance)
        self.frame += 1
        self.counters['frames'] += 1
        self.outbox.put(self.pub_clock.publish, Clock(clock=stamp(self.frame * self.n, self.fs)))
        if self.frame % self.monitor_decimation == 0:
            values = self._power(e, frame.disturbance)
            self.outbox.put(self.monitor, values)
            self.outbox.put(self.write_status, {**values, 'sim_s': self.frame * self.n / self.fs})

    def _power(self, e: np.ndarray, d: np.ndarray | None) -> dict[str, float]:
        e2 = float(np.mean(e * e))
        out = {'error_power_db': 10.0 * math.log10(max(e2, 1e-300)),
               'missed_frames': self.counters['missed_frames']}
        if d is not None and e2 > 0:
            out['attenuation_db'] = 10.0 * math.log10(max(float(np.mean(d * d)), 1e-300) / e2)
        return out

    def _drive_for(self, k: int) -> np.ndarray:
        """The drive [N] to write now: drive[k] if it arrived, else the miss policy."""
        if k < 0:
            return self._u_last
        with self._lock:
            frames = self.join.take(k * self.n)
        if frames is not None:
            self._held = 0
            self._u_last = np.array(frames['drive'].data)
            u = self._u_last
        else:
            self.counters['missed_frames'] += 1
            self._held += 1
            hold = self.cfg.miss_policy == 'hold' and self._held <= self.cfg.max_held_frames
            u = self._u_last if hold else np.zeros_like(self._u_last)
            if not hold:
                self._u_last = u
        return u

    # -- executor side --------------------------------------------------------------------
    def _on_drive(self, msg: SignalFrame) -> None:
        self._last_drive = int(msg.first_sample)
        t_ref = self._t_ref.pop(msg.first_sample, None)
        if t_ref is not None:
            self.round_trips.append(time.perf_counter() - t_ref)
            if len(self.round_trips) > 100_000:
                del self.round_trips[:50_000]
        with self._lock:
            self.join.offer('drive', msg)
            self._lock.notify_all()

    def round_trip_ms(self) -> tuple[float, float]:
        """Median and 99th percentile of reference[k] -> drive[k] [ms] (nan before any)."""
        if not self.round_trips:
            return math.nan, math.nan
        p50, p99 = np.percentile(np.asarray(self.round_trips) * 1e3, [50, 99])
        return float(p50), float(p99)

    def _summary(self) -> str:
        free = max(self.frame - self.cfg.warmup_frames, 0)
        wall = max(time.perf_counter() - (self._t_free or self._t_start), 1e-9)
        p50, p99 = self.round_trip_ms()
        status = ', '.join(f'{k} {v}' for k, v in self.backend.status().items())
        return (f'run complete: {self.frame} frames of {self.n} samples '
                f'({self.frame * self.n / self.fs} s), {self.counters["missed_frames"]} missed '
                f'drive frames, {self.io.clipped_samples} clipped output samples; '
                f'{self.cfg.warmup_frames} handshake frames, then {free} free-running in '
                f'{wall:.3f} s wall, real-time factor {free * self.n / self.fs / wall:.3f}; '
                f'frame round trip p50 {p50:.3f} ms, p99 {p99:.3f} ms; backend '
                f'{self.cfg.backend}: {status}')

    def diagnostic_values(self) -> dict[str, Any]:
        """Counters, round-trip percentiles [ms] and the backend's status."""
        values = super().diagnostic_values()
        values['missed_frames'] = self.counters['missed_frames']
        values['clipped_output_samples'] = self.io.clipped_samples
        if self.round_trips:
            values['round_trip_p50_ms'], values['round_trip_p99_ms'] = self.round_trip_ms()
        values.update({f'backend/{k}': v for k, v in self.backend.status().items()})
        values.update(self.outbox.status())
        return values


#: The config dataclasses whose fields this node declares as its ROS parameters (the
#: launcher checks --set and params files against them before anything starts).
PARAMETER_CONFIGS = (BridgeNodeConfig, GmaConfig)


def main(args: list[str] | None = None) -> None:
    """Entry point ``bridge_node``."""
    sys.exit(run_node(BridgeNode, args))
