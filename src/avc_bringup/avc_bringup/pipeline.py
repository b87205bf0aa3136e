"""The in-process pipeline: plant, controller, identifier and drive cores chained without ROS.

It runs the same cores in the same order as the lock-step ROS graph (DESIGN.md §4), so that for
the same seed and frame size both give the same numbers::

    x      = plant.reference(N)                 plant/reference[k]
    v'     = identifier.probe(N)                spid/probe[k]
    y, q   = controller.control(x, S_hat)       anc/control[k]   (S_hat in force for frame k)
    u      = drive.drive(y, v')                 actuator/drive[k]
    e      = plant.step(u)                      plant/error[k]
    e_w,e_s = identifier.update(e, v', q)       spid/error_w[k], spid/estimate, spid/probe[k+1]
    controller.update(e, e_w, e_s)

Method presets: 'modified' (the paper's Fig. 13: Q(z), W on e_w, energy-weighted probe),
'eriksson' (Fig. 12: constant-variance probe, W on the raw error) and 'fxlms-true-s' (standard
FxLMS with S_hat = the true S, no probe).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from actuator_driver.drive import DriveConfig, DriveCore
from anc_controller.fxlms import AdaptiveController, ControllerConfig
from anc_controller.rig_delay import rig_adaptation
from avc_bringup import metrics
from avc_common.fir import SampleDelay
from gear_plant_sim.factory import make_plant
from gear_plant_sim.fir_benchmark import S_EQ18, FirBenchmarkConfig, FirBenchmarkPlant
from gear_plant_sim.plant_core import Plant
from secondary_path_id.identifier import IdentifierConfig, OnlineIdentifier, delta_s_db

METHODS = ('modified', 'modified-plain', 'eriksson', 'fxlms-true-s')
PLANTS = ('fir-benchmark', 'gearbox')
#: Normalised Q step of 'modified-plain' (the fast Q of the first implementation).
PLAIN_MU_Q = 0.5

#: Secondary-path changes of the tracking scenarios (applied to every path at ``change_at_s``).
#: FIR benchmark: the FIR taps S(z) are replaced by these (every change).
PATH_CHANGES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    'sign-flip': lambda s: -s,
    'delay6': lambda s: np.concatenate((np.zeros(s.shape[:-1] + (6,)), s), axis=-1),
    'gain0.3': lambda s: 0.3 * s,
    'gain3': lambda s: 3.0 * s,
}
#: Gearbox: the changes that are a change of the actuators' force constant, as the factor on
#: both GMAs' force (GearboxPlant ``actuator_gain_steps``). A sign flip is the coil leads
#: swapped (the force of a biased magnetostrictive actuator reverses with its AC current);
#: 'delay6' has no physical counterpart in the gearbox model and is refused.
GEARBOX_GAIN_CHANGES: dict[str, float] = {'sign-flip': -1.0, 'gain0.3': 0.3, 'gain3': 3.0}
#: Taps of the gearbox's secondary path when recorded signals are injected (its lightly damped
#: low orders need more than the controller's 256: 1024 taps are 0.1 s at 10 kHz).
GEARBOX_INJECTED_TAPS = 1024


@dataclass
class RunConfig:
    """One run: the plant, the method and every parameter of the cores."""

    plant: str = 'fir-benchmark'
    method: str = 'modified'
    fs: float = 10_000.0
    frame: int = 1
    duration_s: float = 1.0
    preid_s: float = 0.0
    seed: int = 0
    taps: int = 32
    #: Lengths of W and of Q when they differ from ``taps`` (which is then L_s, the S_hat length).
    taps_w: int | None = None
    taps_q: int | None = None
    mu_w: float = 0.01
    mu_q: float | None = None  # None: the method's default (ControllerConfig.mu_q; 0.5 plain)
    mu_s: float = IdentifierConfig.mu_s
    probe_variance: float = 0.001
    normalized: bool = False
    leak_w: float = 0.0
    tone_hz: float = 500.0
    harmonics: tuple[tuple[int, float], ...] = ()
    ref_noise_std: float = 0.0
    meas_noise_std: float = 0.0
    change_at_s: float | None = None
    change: str = 'sign-flip'
    decentralized: bool = False
    #: (time [s from the start of control], shaft speed [rpm]) steps, for plants with set_speed.
    speed_steps: tuple[tuple[float, float], ...] = ()
    #: (start [s], end [s], rpm at the end) linear speed ramps from the start of control, for
    #: the gearbox (GearboxPlant ``speed_ramps``): sorted, not overlapping.
    speed_ramps: tuple[tuple[float, float, float], ...] = ()
    #: Frames d of I/O delay, as a rig's DAQ buffers add (the hardware bridge: the drive
    #: computed from frame k acts during frame k + d): the plant applies the drive d N samples
    #: late and the controller and identifier are adapted to it as the launcher adapts a rig's
    #: (anc_controller.rig_delay). 0: the lock-step graph (the drive of frame k acts during
    #: frame k).
    io_delay_frames: int = 0
    plant_options: dict[str, Any] = field(default_factory=dict)
    #: Extra ControllerConfig / IdentifierConfig fields (override the method preset).
    controller_options: dict[str, Any] = field(default_factory=dict)
    identifier_options: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Raise ValueError naming the first bad value."""
        if self.method not in METHODS:
            raise ValueError(f'method must be one of {", ".join(METHODS)}, got {self.method!r}')
        if self.plant not in PLANTS:
            raise ValueError(f'plant must be one of {", ".join(PLANTS)}, got {self.plant!r}')
        if not 1 <= self.frame <= 10_000:
            raise ValueError(f'frame must be in [1, 10000] samples, got {self.frame}')
        if not self.duration_s > 0 or self.preid_s < 0:
            raise ValueError('duration_s must be > 0 and preid_s >= 0 [s]')
        if not 0 <= self.io_delay_frames <= 64:
            raise ValueError(f'io_delay_frames must be in [0, 64], got {self.io_delay_frames}')
        if self.change not in PATH_CHANGES:
            raise ValueError(f'change must be one of {", ".join(PATH_CHANGES)}, '
                             f'got {self.change!r}')
        last = 0.0
        for ramp in self.speed_ramps:
            if self.plant != 'gearbox':
                raise ValueError('speed_ramps need the gearbox plant')
            t0, t1, rpm = ramp
            if not (t0 >= last and t1 > t0 and rpm > 0):
                raise ValueError(f'speed ramp {ramp!r}: needs start >= the previous end, end > '
                                 'start [s] and a positive rpm')
            last = t1
            for t, _ in self.speed_steps:
                if t0 <= t < t1:
                    raise ValueError(f'speed step at {t:g} s is inside the speed ramp {ramp!r}: '
                                     'step before or after it')
        if self.change_at_s is not None:
            if not self.change_at_s >= 0:
                raise ValueError(f'change_at_s must be >= 0 [s], got {self.change_at_s}')
            if self.plant == 'gearbox' and self.change not in GEARBOX_GAIN_CHANGES:
                raise ValueError(f'change {self.change!r} is not supported on the gearbox plant '
                                 f'(an actuator gain change: one of '
                                 f'{", ".join(GEARBOX_GAIN_CHANGES)}); the fir-benchmark plant '
                                 f'supports {", ".join(PATH_CHANGES)}')
            if self.plant == 'gearbox' and 'actuator_gain_steps' in self.plant_options:
                raise ValueError('give the gearbox gain change either as change/change_at_s or '
                                 'as plant_options actuator_gain_steps, not both')

    @property
    def preid_samples(self) -> int:
        """Samples of offline pre-identification before control starts."""
        return round(self.preid_s * self.fs)

    @property
    def control_samples(self) -> int:
        """Samples of the control phase (the metrics cover these)."""
        return round(self.duration_s * self.fs)

    @property
    def io_delay_samples(self) -> int:
        """Samples of I/O delay, d N."""
        return self.io_delay_frames * self.frame

    def seeds(self) -> tuple[int, int]:
        """(plant seed, probe seed), derived from ``seed`` (graph and pipeline use the same)."""
        plant_seed, probe_seed = np.random.SeedSequence(self.seed).generate_state(2, np.uint64)
        return int(plant_seed), int(probe_seed >> np.uint64(1))

    def controller_config(self) -> ControllerConfig:
        """The controller's parameters for this run (method preset, then controller_options)."""
        method = {'modified': 'modified', 'modified-plain': 'modified', 'eriksson': 'eriksson',
                  'fxlms-true-s': 'fxlms'}
        preset: dict[str, Any] = {}
        if self.method != 'modified':
            # The paper's algorithms as written: no identification gate, no watchdog.
            preset.update(gate=False, watchdog_factor=0.0, q_method='nlms', q_control=False)
        mu_q = self.mu_q
        if mu_q is None:
            mu_q = PLAIN_MU_Q if self.method == 'modified-plain' else ControllerConfig.mu_q
        cfg = ControllerConfig(method=method[self.method], taps_w=self.taps_w or self.taps,
                               taps_q=self.taps_q or self.taps,
                               mu_w=self.mu_w, mu_q=mu_q, leak_w=self.leak_w,
                               normalized=self.normalized, decentralized=self.decentralized,
                               adapt_after=self.preid_samples, **preset)
        if self.controller_options:
            cfg = dataclasses.replace(cfg, **self.controller_options)
        # a rig's I/O delay, as the launcher configures a graph swapped to the bridge (the
        # run's own controller_options win, as a --set does there)
        rig = {k: v for k, v in rig_adaptation(cfg, self.io_delay_frames, self.frame).items()
               if k not in self.controller_options}
        return dataclasses.replace(cfg, **rig) if rig else cfg

    def identifier_config(self) -> IdentifierConfig:
        """The identifier's parameters for this run (method preset, then identifier_options)."""
        probe = {'modified': 'energy', 'modified-plain': 'energy', 'eriksson': 'constant',
                 'fxlms-true-s': 'off'}
        cfg = IdentifierConfig(taps=self.taps, mu_s=self.mu_s, probe=probe[self.method],
                               probe_variance=self.probe_variance,
                               use_q=self.method in ('modified', 'modified-plain'),
                               decentralized=self.decentralized,
                               preid_samples=self.preid_samples, seed=self.seeds()[1],
                               s_hat_delay=self.io_delay_samples)
        ctl = self.controller_config()  # the identifier mirrors the controller's gate
        cfg = dataclasses.replace(cfg, gate=ctl.gate and ctl.method != 'fxlms',
                                  gate_ratio=ctl.gate_ratio, gate_tau=ctl.gate_tau,
                                  watchdog_factor=ctl.watchdog_factor,
                                  normalize_probe=self.method == 'modified')
        return dataclasses.replace(cfg, **self.identifier_options) if self.identifier_options \
            else cfg

    @property
    def change_sample(self) -> int | None:
        """Sample index (from sample 0 of the run, pre-identification included) of the path
        change, or None."""
        if self.change_at_s is None:
            return None
        return self.preid_samples + round(self.change_at_s * self.fs)

    def gearbox_plant_options(self) -> dict[str, Any]:
        """GearboxPlant options of a gearbox run: the disturbance twin (the metrics need d),
        ``plant_options``, and the change as an actuator gain step (``change_at_s``)."""
        options: dict[str, Any] = {'track_disturbance': True, **self.plant_options}
        if self.speed_ramps:
            n_pre = self.preid_samples
            options['speed_ramps'] = tuple(
                (n_pre + round(t0 * self.fs), n_pre + round(t1 * self.fs), float(rpm))
                for t0, t1, rpm in self.speed_ramps)
        if self.change_at_s is not None:
            options['actuator_gain_steps'] = (
                (self.change_sample, GEARBOX_GAIN_CHANGES[self.change]),)
        return options

    def plant_config(self) -> FirBenchmarkConfig:
        """The FIR benchmark plant's parameters for this run."""
        cfg = FirBenchmarkConfig(fs=self.fs, tone_hz=self.tone_hz, harmonics=self.harmonics,
                                 ref_noise_std=self.ref_noise_std,
                                 meas_noise_std=self.meas_noise_std, seed=self.seeds()[0],
                                 **self.plant_options)
        if self.change_at_s is not None:
            cfg.change_at = self.change_sample
            cfg.secondary_after = PATH_CHANGES[self.change](np.asarray(cfg.secondary))
        return cfg

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters."""
        return dataclasses.asdict(self)


@dataclass
class Cores:
    """The four cores of one run, wired as the graph wires them."""

    plant: Plant
    controller: AdaptiveController
    identifier: OnlineIdentifier
    drive: DriveCore
    s_true: np.ndarray | None


def make_run_plant(run: RunConfig, *, reference: np.ndarray | None = None,
                   disturbance: np.ndarray | None = None) -> Plant:
    """The run's plant: the FIR benchmark, or the gearbox (``run.gearbox_plant_options()``:
    the uncontrolled twin, so that the disturbance d is known for the metrics, the
    ``plant_options`` and the actuator gain change)."""
    if run.plant == 'fir-benchmark':
        return FirBenchmarkPlant(run.plant_config(), reference=reference, disturbance=disturbance)
    gearbox = make_plant('gearbox', fs=run.fs, seed=run.seeds()[0], **run.gearbox_plant_options())
    if reference is None and disturbance is None:
        return gearbox
    if reference is None or disturbance is None:
        raise ValueError('a gearbox run takes an injected reference and disturbance together')
    # Recorded signals (a bag): e = d + S * u with the gearbox's secondary path as FIR taps at
    # the run's first speed, the plant of the FIR form (no set_speed: the recorded reference
    # carries the speed changes).
    s = gearbox.secondary_path(GEARBOX_INJECTED_TAPS)
    cfg = FirBenchmarkConfig(fs=run.fs, primary=np.zeros((s.shape[0], np.shape(reference)[1], 1)),
                             secondary=s, seed=run.seeds()[0])
    return FirBenchmarkPlant(cfg, reference=reference, disturbance=disturbance)


def build_cores(run: RunConfig, *, reference: np.ndarray | None = None,
                disturbance: np.ndarray | None = None,
                probe_source: np.ndarray | None = None) -> Cores:
    """Make the plant and the cores for ``run`` (signals may be injected, see the cores)."""
    run.validate()
    plant = make_run_plant(run, reference=reference, disturbance=disturbance)
    s_true = plant.secondary_path(run.taps)
    i, j, k = plant.num_references, plant.num_actuators, plant.num_errors
    fixed = s_true if run.method == 'fxlms-true-s' else None
    controller = AdaptiveController(run.controller_config(), i, j, k, run.taps, fixed_s_hat=fixed)
    identifier = OnlineIdentifier(run.identifier_config(), j, k, probe_source=probe_source)
    return Cores(plant, controller, identifier, DriveCore(DriveConfig(), j), s_true)


@dataclass
class RunResult:
    """Signals (control phase only, sample 0 = start of control) and figures of a run."""

    config: RunConfig
    fs: float
    x: np.ndarray
    e: np.ndarray
    d: np.ndarray
    e_w: np.ndarray
    y: np.ndarray
    v: np.ndarray
    u: np.ndarray
    w_norm: np.ndarray
    probe_gain: np.ndarray
    s_hat: np.ndarray
    s_true: np.ndarray | None
    s_hat_snapshots: dict[float, np.ndarray]
    wall_time_s: float
    diverged: bool
    #: Loop-gain rescales of the controller (``gain_track``): (sample from the start of control,
    #: the new loop gain rho).
    loop_gain_events: list[tuple[int, float]] = field(default_factory=list)
    #: Resets of the controller's ungated divergence watchdog (``watchdog_ungated``): (sample
    #: from the start of control, the W step scale after it).
    watchdog_events: list[tuple[int, float]] = field(default_factory=list)
    #: Trips of the order guard (``order_guard``): (sample from the start of control at the end
    #: of the frame, the tripped Newton block, 0 = the first order).
    order_guard_events: list[tuple[int, int]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The figures of merit (JSON-ready)."""
        ok = not self.diverged
        delta = None
        if self.s_true is not None and self.config.method != 'fxlms-true-s' and ok:
            delta = delta_s_db(self.s_true, self.s_hat)
        return {
            'attenuation_db': metrics.attenuation_db(self.e, self.d) if ok else None,
            'time_to_20db_s': metrics.time_to_db(self.e, self.d, self.fs) if ok else None,
            'delta_s_db': delta,
            'diverged': self.diverged,
            'final_w_norm': float(self.w_norm[-1]) if len(self.w_norm) else 0.0,
            'loop_gain_events': [[int(k), float(g)] for k, g in self.loop_gain_events],
            'watchdog_events': [[int(k), float(s)] for k, s in self.watchdog_events],
            'mu_max_eq20': mu_max_eq20(self),
            'samples': len(self.e),
            'wall_time_s': self.wall_time_s,
            'params': self.config.to_dict(),
        }


def mu_max_eq20(result: RunResult) -> float | None:
    """Eq. 20 bound 2 / (P_x L), P_x the largest power of a reference filtered by a true path."""
    if result.s_true is None or not len(result.x):
        return None
    from scipy.signal import lfilter  # only needed for this report

    x = result.x[:round(0.1 * result.fs)]
    p_x = max(float(np.mean(lfilter(s, 1.0, x[:, i]) ** 2))
              for s in result.s_true.reshape(-1, result.s_true.shape[-1])
              for i in range(x.shape[1]))
    return 2.0 / (p_x * result.config.taps) if p_x > 0 else None


def run(config: RunConfig, *, snapshots_s: Sequence[float] = (), progress: bool | None = None,
        reference: np.ndarray | None = None, disturbance: np.ndarray | None = None,
        probe_source: np.ndarray | None = None) -> RunResult:
    """Run pre-identification (if any) and control; return signals and figures.

    :param config: the run.
    :param snapshots_s: times [s from the start of control] at which to keep S_hat.
    :param progress: show a progress bar (default: when the run is long and stderr a tty).
    """
    cores = build_cores(config, reference=reference, disturbance=disturbance,
                        probe_source=probe_source)
    plant, ctl, ident, drive = cores.plant, cores.controller, cores.identifier, cores.drive
    n_pre, n_ctl, n = config.preid_samples, config.control_samples, config.frame
    total = n_pre + n_ctl
    i, k, j = plant.num_references, plant.num_errors, plant.num_actuators
    rec = {name: np.zeros((total, width)) for name, width in
           (('x', i), ('e', k), ('d', k), ('e_w', k), ('y', j), ('v', j), ('u', j))}
    frames = -(-total // n)
    w_norm, gain = np.zeros(frames), np.zeros(frames)
    speed_at = sorted((n_pre + round(t * config.fs), rpm) for t, rpm in config.speed_steps)
    if speed_at and not hasattr(plant, 'set_speed'):
        raise ValueError(f'plant {config.plant!r} has no shaft speed to step')
    snap_at = sorted((n_pre + round(t * config.fs), t) for t in snapshots_s)
    snapshots: dict[float, np.ndarray] = {}
    use_estimate = config.method != 'fxlms-true-s'
    io_delay = SampleDelay(j, config.io_delay_samples)  # the drive as the plant applies it
    show = progress if progress is not None else (sys.stderr.isatty() and total > 50_000)
    bar = _progress_bar(frames) if show else None
    d_max = 0.0
    is_diverged = False
    t0 = time.perf_counter()
    for f in range(frames):
        a = f * n
        m = min(n, total - a)
        while speed_at and speed_at[0][0] <= a:
            plant.set_speed(speed_at.pop(0)[1])
        while snap_at and snap_at[0][0] <= a:
            snapshots[snap_at.pop(0)[1]] = ident.s_hat.copy()
        x = plant.reference(m)
        v = ident.probe(m)
        out = ctl.control(x, ident.s_hat if use_estimate else None)
        u = drive.drive(out.y, v)
        pf = plant.step(io_delay.push(u))
        idout = ident.update(pf.error, v, out.q)
        ctl.update(pf.error, idout.e_w, idout.e_s)
        sl = slice(a, a + m)
        d = pf.disturbance if pf.disturbance is not None else np.full_like(pf.error, np.nan)
        for name, val in (('x', x), ('e', pf.error), ('d', d), ('e_w', idout.e_w), ('y', out.y),
                          ('v', v), ('u', u)):
            rec[name][sl] = val
        w_norm[f], gain[f] = ctl.w_norm, float(np.mean(ident.gain))
        # Stop early once the run has clearly diverged: |e| > 1000 max |d| so far, a non-finite
        # error, or a non-finite controller (whose drive frames the drive core then zeroes, so
        # that e itself stays finite).
        d_max = max(d_max, float(np.max(np.abs(d), initial=0.0)))
        e_max = float(np.max(np.abs(pf.error), initial=0.0))
        if (not np.isfinite(e_max) or not np.isfinite(w_norm[f])
                or drive.counters.nonfinite_frames
                or (d_max > 0 and e_max > metrics.DIVERGENCE_FACTOR * d_max)):
            is_diverged = True
            break
        if bar:
            bar(f + 1)
    wall = time.perf_counter() - t0
    if bar:
        bar(frames, done=True)
    while snap_at:
        snapshots[snap_at.pop(0)[1]] = ident.s_hat.copy()
    first_frame = n_pre // n
    ctl_part = {name: arr[n_pre:] for name, arr in rec.items()}
    if not is_diverged:
        is_diverged = metrics.diverged(ctl_part['e'], ctl_part['d']) or metrics.ran_away(
            ctl_part['e'], ctl_part['d'], ctl_part['u'], drive.force_limit,
            w_norm[first_frame:], n, config.fs)
    return RunResult(config=config, fs=config.fs, **ctl_part, w_norm=w_norm[first_frame:],
                     probe_gain=gain[first_frame:], s_hat=ident.s_hat.copy(),
                     s_true=cores.plant.secondary_path(config.taps), s_hat_snapshots=snapshots,
                     wall_time_s=wall, diverged=is_diverged,
                     loop_gain_events=[(k - n_pre, g) for k, g in ctl.gain_events],
                     watchdog_events=[(k - n_pre, s) for k, s in ctl.watchdog_events],
                     order_guard_events=[(k - n_pre, b) for k, b in ctl.order_guard.events]
                     if ctl.order_guard is not None else [])


def _progress_bar(total: int) -> Callable[..., None]:
    """A tqdm bar updated with the absolute frame count."""
    from tqdm import tqdm

    bar = tqdm(total=total, unit='frame', file=sys.stderr, leave=False, mininterval=0.5)

    def update(count: int, done: bool = False) -> None:
        bar.update(count - bar.n)
        if done:
            bar.close()

    return update


__all__ = ['GEARBOX_GAIN_CHANGES', 'METHODS', 'PATH_CHANGES', 'S_EQ18', 'Cores', 'RunConfig',
           'RunResult', 'build_cores', 'run']
