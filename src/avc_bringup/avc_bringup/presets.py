"""Run configurations of the project for the gearbox plant (SPEC.md), pure Python (no rclpy).

``gearbox_run_config(**overrides)`` is the project's gearbox configuration: every mesh order
below the cut-off, the Newton step of W, the measured Eq. 19 reference (docs/ALGORITHM.md,
"Every order"; below). ``gearbox_three_orders_config(**overrides)`` is the earlier
configuration of issues 4 and 7, kept for its mechanisms' tests and benches
(bench/gearbox_gain_step.py, test/test_gearbox_closed_loop.py):

* operating point 500 rpm, T_l = 5 N m, sensor noise sigma_n = 0.002 m/s^2 (SPEC §5), 2 actuators
  x 2 error sensors (s3, s4), fs = 10 kHz;
* reference: the tachometer-synthesised cos/sin of the first three mesh harmonics (SPEC §8: the
  accelerometer references are contaminated by the control), with the per-harmonic amplitudes
  a_h = 1/sigma_max(S(h f_m)) ('inverse-s', re-evaluated at every speed change). The FxLMS rate
  of harmonic h scales with a_h^2 |S(h f_m)|^2, and |S| spans 5e-3 (f_m at 500 rpm) to 1.2
  (3 f_m at 1000 rpm) m/s^2/N: with unit amplitudes one mu_w cannot be both stable at the
  strong lines and fast at the weak ones;
* frame N = 150 samples: 3.5 / 7 mesh periods at 500 / 1000 rpm. Over whole periods the block
  gradient of harmonic h is free of the products with the other mesh harmonics, among them
  the uncontrolled 12 f_m line (1.1 m/s^2 at 500 rpm, 800x the f_m line), which with short
  frames jitters W and drives the actuators into the 200 N limit;
* L_s = 128 taps (SPEC §8: >= 128 for Re eig(S_hat^H S) > 0 at every harmonic), L_w = L_q = 1
  (a cos/sin pair per harmonic is a complex gain);
* mu_w = 0.018: per-frame gain mu_w N / 2 = 1.35 on the strongest direction of every harmonic
  (unstable above ~1.6). The 2 x 2 paths have an eigenvalue spread of sigma_max^2/sigma_min^2
  up to 43 at 466.7 Hz and 1400 Hz, and that weak direction sets the re-convergence time after
  a speed step (about 1.4 s to 20 dB at 1000 rpm);
* identification ('modified', 'eriksson'): probe variance 10 N^2 (3.2 N rms) during a 1 s
  pre-identification (constant probe, no control), then the energy-weighted probe
  g = e_w^2 / e_ref^2 with e_ref = 100 m/s^2. e_w is dominated by the uncontrolled 12 f_m line
  (about 1 m/s^2) and does not fall with control, so Eq. 19 cannot fade the probe on this
  plant; g ~ 1e-4 keeps the probe (~3e-4 N) out of the error and in effect freezes S_hat after
  the pre-identification (with e_ref = 10, g ~ 0.01, S_hat drifts at f_m, where |S| is 100x
  below its broadband level, and W diverges within 1.5 s). mu_s = 0.02. Identification gate and
  watchdog off (in the controller and in the identifier's mirror): the gate ratio
  P(e_s) < 0.02 P(S_hat v') cannot be met while e_s carries the uncontrolled harmonics.
  normalize_probe off (see gearbox_run_config). Q: the controller defaults of 'modified'
  (LS Q with the control term S_hat * y); an NLMS Q ('modified-plain') diverges here, its rate
  on the weak-amplitude harmonics being (a_h / a_1)^2 ~ 1e-2 of the strongest;
* loop-gain tracking ('modified': controller gain_track): with S_hat frozen after the
  pre-identification and a gain margin of only ~1.2 (per-frame gain 1.35, unstable above ~1.6),
  a change of the actuators' force constant by x 3 or a reversal makes W diverge within ~10
  frames; the controller estimates the common gain of the secondary path relative to S_hat
  from the control's own transient and rescales W and its step (docs/ALGORITHM.md);
* the fall of the loop gain ('modified': controller gain_fall, with gain_track): after a fall
  of the force constant (x 0.3) the loop stays stable, but at 0.3 of its gain the f_m line,
  cancelled into the sensor noise, is not held; an instrumental-variable estimate from the
  frame-to-frame changes of the harmonic amplitudes measures the fall from the re-convergence
  and rescales W and its step as the tracker does for a rise (docs/ALGORITHM.md);
* divergence watchdog without the gate ('modified': controller watchdog_ungated): the 1 s
  pre-identified S_hat of some seeds (4, 9) overestimates S at f_m, whose loop gain is then
  1.7-2.1 (unstable above ~1.6); when P(e_w) over 0.2 s exceeds 3x its slow (1 s) reference,
  W is reset to zero and the W step halved (docs/ALGORITHM.md).

``GEARBOX_REFERENCE_METHOD`` ('fxlms-true-s': S_hat = the plant's linearised secondary path) is the
reference result: ``gearbox_run_config(method=GEARBOX_REFERENCE_METHOD)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from avc_bringup.pipeline import RunConfig

#: The reference result: standard FxLMS with the true (linearised) secondary path.
GEARBOX_REFERENCE_METHOD = 'fxlms-true-s'
#: Operating point and plant options (GearboxPlant keyword arguments).
GEARBOX_RPM = 500.0
GEARBOX_NOISE_STD = 0.002  # m/s^2, SPEC §5
GEARBOX_HARMONICS = (1, 2, 3)
GEARBOX_FRAME = 150
GEARBOX_TAPS_S = 128
GEARBOX_MU_W = 0.018
GEARBOX_PREID_S = 1.0
GEARBOX_PROBE_VARIANCE = 10.0  # N^2, during pre-identification (constant probe)
GEARBOX_MU_S = 0.02
GEARBOX_ENERGY_REF = 100.0  # m/s^2 (Eq. 19 gain g = e_w^2 / e_ref^2 during control)
#: The ungated divergence watchdog: factor, fast time constant and reference memory [samples].
GEARBOX_WATCHDOG_FACTOR = 3.0
GEARBOX_WATCHDOG_TAU = 2000.0
GEARBOX_WATCHDOG_MEMORY = 10000.0
#: Every order (gearbox_run_config): the cut-off of the controlled orders [Hz] and its taper,
#: the Newton step, S_hat length and steps (docs/ALGORITHM.md, "Every order").
GEARBOX_CUTOFF_HZ = 4800.0  # 0.48 fs
GEARBOX_FADE_HZ = 300.0
#: The aliases of the mesh orders between fs/2 and this frequency are in Q's reference (W off).
GEARBOX_ALIAS_MAX_HZ = 6500.0
GEARBOX_REFERENCE_FADE = 200  # samples
GEARBOX_NEWTON_MU = 0.2
GEARBOX_ALL_FRAME = 300  # samples: 7 / 14 mesh periods at 500 / 1000 rpm
GEARBOX_NEWTON_REG = 1e-6
GEARBOX_ALL_TAPS_S = 256
GEARBOX_ALL_MU_S = 0.2
#: The pre-identification's S_hat step decays as n1 / n after this many LMS time constants,
#: over a pre-identification of GEARBOX_ALL_PREID_S.
GEARBOX_PREID_ANNEAL = 3.0
GEARBOX_ALL_PREID_S = 2.0
#: The identification gate of 'modified' (docs/ALGORITHM.md, "Every order").
GEARBOX_GATE_RATIO = 0.001
GEARBOX_GATE_TAU = 1000  # samples
GEARBOX_GATE_WATCHDOG = 3.0
#: Probe variance of the pre-identification [N^2] and the Eq. 19 reference factor.
GEARBOX_ALL_PROBE_VARIANCE = 100.0
GEARBOX_ENERGY_REF_FACTOR = 30.0
#: The control-phase probe's response at most this fraction of the uncontrolled error power.
GEARBOX_PROBE_RATIO = 1.0
#: The Newton step's effort weight rises while the control's peak exceeds this [N] (of 200 N).
GEARBOX_FORCE_LIMIT = 180.0
#: An order whose line stands this many times (power) above its level without control is
#: switched off alone (anc_controller.order_guard).
GEARBOX_ORDER_GUARD = 4.0


def gearbox_plant_options(**overrides: Any) -> dict[str, Any]:
    """GearboxPlant options of the project configuration (``overrides`` win)."""
    opts: dict[str, Any] = {'rpm': GEARBOX_RPM, 'noise_std': GEARBOX_NOISE_STD,
                            'reference': 'tacho', 'harmonics': GEARBOX_HARMONICS,
                            'reference_gain': 'inverse-s'}
    opts.update(overrides)
    return opts


def gearbox_three_orders_config(**overrides: Any) -> RunConfig:
    """The issue-4 gearbox run: f_m, 2 f_m, 3 f_m only, FxLMS step (module docstring);
    keyword ``overrides`` replace RunConfig fields. ``plant_options`` / ``controller_options``
    / ``identifier_options`` given here are merged into the preset's dicts rather than
    replacing them.

    For the method 'fxlms-true-s' there is no probe, so the pre-identification is dropped
    unless ``preid_s`` is given.
    """
    method = overrides.get('method', 'modified')
    online = method != GEARBOX_REFERENCE_METHOD
    # loop-gain tracking (docs/ALGORITHM.md; 'modified' only: it needs the control term of q):
    # a change of the actuators' gain rescales W and the W step instead of letting the loop,
    # with its gain margin of ~1.2, diverge.
    # The divergence watchdog without the gate ('modified', docs/ALGORITHM.md): P(e_w) over
    # 0.2 s above 3x its slow reference (1 s) resets W and halves the W step; the speed-step
    # transient and the gain changes stay below 2.2x (seeds 0-9), a diverging loop passes 3x at
    # ~90 N of drive. Not for 'eriksson' (W on e with the constant probe: its start-up
    # transients pass 3x) nor for the reference 'fxlms-true-s' (true S; no pre-identification,
    # so the reference level would be the plant's first frame).
    controller = {'gate': False, 'watchdog_factor': 0.0, 'watchdog_ungated': method == 'modified',
                  'watchdog_ref_factor': GEARBOX_WATCHDOG_FACTOR,
                  'watchdog_tau': GEARBOX_WATCHDOG_TAU,
                  'watchdog_memory': GEARBOX_WATCHDOG_MEMORY,
                  'gain_track': method == 'modified'}
    # the identifier mirrors the controller's gate and watchdog: both off (module docstring).
    # S_hat step per unit of the nominal probe variance (normalize_probe off): normalising by the
    # actual probe power (g^2 sigma^2, g ~ 1e-4 here) multiplies the step by up to 1/probe_floor
    # and S_hat, then W, diverge within 0.3 s.
    identifier = {'energy_ref': GEARBOX_ENERGY_REF, 'gate': False, 'watchdog_factor': 0.0,
                  'normalize_probe': False}
    plant = gearbox_plant_options()
    plant.update(overrides.pop('plant_options', {}) or {})
    controller.update(overrides.pop('controller_options', {}) or {})
    # the fall estimate rescales through the tracker: on with it unless given
    controller.setdefault('gain_fall', bool(controller['gain_track']))
    identifier.update(overrides.pop('identifier_options', {}) or {})
    cfg = RunConfig(plant='gearbox', method=method, fs=10_000.0, frame=GEARBOX_FRAME,
                    duration_s=2.0, preid_s=GEARBOX_PREID_S if online else 0.0, seed=0,
                    taps=GEARBOX_TAPS_S, taps_w=1, taps_q=1, mu_w=GEARBOX_MU_W,
                    mu_s=GEARBOX_MU_S, probe_variance=GEARBOX_PROBE_VARIANCE,
                    plant_options=plant, controller_options=controller,
                    identifier_options=identifier)
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def mesh_frequency_track(config: RunConfig, n: int, teeth: int = 28) -> list[float]:
    """Mesh frequency [Hz] per control sample (0 .. n-1) of ``config``, from its speed steps
    and ramps.

    The pipeline applies a step at the first frame boundary at or after its time (counted from
    the start of control), so the track changes there; a ramp is linear in rpm from its start
    sample to its end sample (the plant's speed at each sample's start).
    """
    return (np.asarray(rpm_track(config, n)) * teeth / 60.0).tolist()


def rpm_track(config: RunConfig, n: int) -> np.ndarray:
    """Shaft speed [rpm] per control sample (0 .. n-1) of ``config`` (see
    :func:`mesh_frequency_track`)."""
    rpm = float(config.plant_options.get('rpm', GEARBOX_RPM))
    n_pre, frame, fs = config.preid_samples, config.frame, config.fs
    events: list[tuple[int, int, float]] = []  # (start, end, rpm at end); a step: start = end
    for t, r in config.speed_steps:
        k = -(-(n_pre + round(t * fs)) // frame) * frame - n_pre
        events.append((k, k, float(r)))
    for t0, t1, r in config.speed_ramps:
        events.append((round(t0 * fs), round(t1 * fs), float(r)))
    events.sort(key=lambda ev: ev[0])
    out = np.empty(n)
    i = 0
    for k0, k1, r in events:
        k0c = min(max(k0, 0), n)
        out[i:k0c] = rpm
        i = max(i, k0c)
        if k1 > k0:
            k = np.arange(k0, k1)
            seg = rpm + (r - rpm) * (k - k0) / (k1 - k0)
            sel = (k >= i) & (k < n)
            out[k[sel]] = seg[sel]
            i = max(i, min(k1, n))
        rpm = r
    out[i:] = rpm
    return out


def run_speeds(config: RunConfig) -> list[float]:
    """Every shaft speed [rpm] the run passes through (its start, steps and ramp ends)."""
    rpm0 = float(config.plant_options.get('rpm', GEARBOX_RPM))
    return [rpm0, *(float(r) for _, r in config.speed_steps),
            *(float(r) for _, _, r in config.speed_ramps)]


def auto_orders(speeds: list[float], cutoff_hz: float, teeth: int = 28) -> tuple[int, ...]:
    """The mesh orders 1 .. H with H f_m < cutoff at the lowest speed of the run (the plant's
    taper then fades each order out above the cut-off at higher speeds)."""
    f_min = min(speeds) * teeth / 60.0
    h = int(cutoff_hz // f_min)
    if h * f_min >= cutoff_hz:
        h -= 1
    if h < 1:
        raise ValueError(f'no mesh order below the cut-off {cutoff_hz:g} Hz at {min(speeds):g} '
                         'rpm')
    return tuple(range(1, h + 1))


def alias_orders(speeds: list[float], fs: float, alias_max_hz: float,
                 teeth: int = 28) -> tuple[int, ...]:
    """The mesh orders h whose h f_m lies in (fs/2, alias_max_hz] at some speed between the
    run's lowest and highest (their aliases fall below fs/2)."""
    f_lo, f_hi = min(speeds) * teeth / 60.0, max(speeds) * teeth / 60.0
    return tuple(h for h in range(1, int(alias_max_hz // f_lo) + 1)
                 if h * f_hi > fs / 2 and h * f_lo <= alias_max_hz)


def gearbox_run_config(*, orders: str | tuple[int, ...] = 'auto',
                       cutoff_hz: float = GEARBOX_CUTOFF_HZ,
                       alias_max_hz: float | None = GEARBOX_ALIAS_MAX_HZ,
                       **overrides: Any) -> RunConfig:
    """The project's gearbox run: every mesh order below ``cutoff_hz`` (docs/ALGORITHM.md,
    "Every order"), keyword ``overrides`` replace RunConfig fields (``plant_options`` /
    ``controller_options`` / ``identifier_options`` are merged into the preset's).

    * reference: tacho cos/sin of the orders 1 .. H (``orders='auto'``: H f_m below the cut-off
      at the run's lowest speed; or a tuple of orders), unit amplitude times the plant's taper
      (a raised cosine over the GEARBOX_FADE_HZ below the cut-off, amplitude changes spread
      over GEARBOX_REFERENCE_FADE samples): the amplitude is the order's weight in the Newton
      step, so an order crossing the cut-off fades in or out with it;
    * W: the Newton step (anc_controller.newton), mu_w = GEARBOX_NEWTON_MU of the frame's
      regularised least-squares step, effort weight GEARBOX_NEWTON_REG; L_w = L_q = 1; frames of
      N = 300 samples (the same attenuation as 150, and half the graph's per-frame hops: the
      lock-step graph ran at 3.1x real time instead of 2.65x when measured; 2.0-2.5x on
      another day of this virtual machine, README);
    * Q's reference also holds the orders whose h f_m is in (fs/2, ``alias_max_hz``] at some
      speed of the run (``alias_orders``; None: none), W held at zero there
      (``passive_refs``): sampled at fs they are the aliases, which Q then predicts, so that
      e_s is free of them (an alias next to an order spoiled S_hat there: docs/ALGORITHM.md,
      "The aliases in Q's model");
    * the cut-off 0.48 fs and a fade band of 300 Hz (README, "Per speed": at 0.45 fs with a
      700 Hz fade 16 of 40 random speeds reached 15 dB; the orders of 4.5-4.8 kHz carry it at
      1300-1450 rpm), possible since the annealed pre-identification knows S there;
    * S_hat: L_s = 256 taps (128 truncate the lightly damped low-order response: 1.7 dB of
      error at f_m, SPEC §8), 2 s pre-identification with a constant 100 N^2 probe and
      mu_s = 0.2, annealed after GEARBOX_PREID_ANNEAL time constants (0.38 s): the constant
      step's misadjustment left the orders above 3.8 kHz, in the anti-alias roll-off, 0-10 dB
      off (Delta S), the annealed step -17 to -21 dB (2 s; 1 s: -7 to -10 dB, and an order
      near the cut-off the guard had to switch off; docs/ALGORITHM.md, "Annealed
      pre-identification");
    * the probe during control ('modified'): Eq. 19 weighted by the energy of q (the part of
      e_w the reference predicts, the controlled orders' residual), e_ref^2 = 30 x its mean in
      the second half of the pre-identification, capped so that the modelled probe response
      is at most the uncontrolled error power (probe_ratio 1); S_hat steps at the gate's
      tracking step (0.01 mu_s) while W adapts;
    * supervision ('modified'): the identification gate with its watchdog: W held until the
      identification explains the probe to 0.1 % (gate_ratio 0.001, 1000-sample powers); when
      P(e_w) exceeds 3 x the uncontrolled level at the opening, W is reset and held, S_hat
      re-identified with the pre-identification's probe (held_probe) at the full normalised
      step, and control resumes when the gate re-opens (a reversed actuator: back in
      1.5-1.8 s); the force limit of the Newton step (180 N) keeps W from winding up; the
      order guard resets and holds an order that rises 6 dB above its level without control
      (measured at the same frequency: an order the re-identified S_hat cannot control, in
      the anti-alias roll-off);
    * no ungated watchdog, loop-gain tracking, fall estimate or level meter (the Newton loop is
      stable for common loop gains 0 < rho < 2 / mu_w = 10, so a rise x 3 needs none).
    """
    method = overrides.get('method', 'modified')
    online = method != GEARBOX_REFERENCE_METHOD
    plant = gearbox_plant_options(reference_gain='unit', order_cutoff_hz=float(cutoff_hz),
                                  order_fade_hz=GEARBOX_FADE_HZ,
                                  reference_fade=GEARBOX_REFERENCE_FADE)
    del plant['harmonics']  # the orders below (unless plant_options give them)
    plant.update(overrides.pop('plant_options', {}) or {})
    modified = method == 'modified'
    # The gate and its watchdog ('modified'; the identifier mirrors the controller's settings,
    # RunConfig.identifier_config). The ungated watchdog is off: its reference is the converged
    # error level, 40x below d once every order is cancelled, so a speed step fires it.
    controller: dict[str, Any] = {'w_step': 'newton', 'newton_reg': GEARBOX_NEWTON_REG,
                                  'newton_force_limit': GEARBOX_FORCE_LIMIT,
                                  'order_guard': GEARBOX_ORDER_GUARD, 'watchdog_ungated': False}
    if modified:
        controller.update(gate=True, gate_ratio=GEARBOX_GATE_RATIO, gate_tau=GEARBOX_GATE_TAU,
                          watchdog_factor=GEARBOX_GATE_WATCHDOG)
    controller.update(overrides.pop('controller_options', {}) or {})
    identifier: dict[str, Any] = {'energy_ref': 0.0 if online else 1.0,
                                  'energy_ref_factor': GEARBOX_ENERGY_REF_FACTOR,
                                  'preid_anneal': GEARBOX_PREID_ANNEAL if online else 0.0}
    if modified:
        identifier.update(probe_weight='q', probe_ratio=GEARBOX_PROBE_RATIO, held_probe=True)
    else:  # the paper's baselines: the constant-probe step, no gate
        identifier.update(normalize_probe=False)
    identifier.update(overrides.pop('identifier_options', {}) or {})
    cfg = RunConfig(plant='gearbox', method=method, fs=10_000.0, frame=GEARBOX_ALL_FRAME,
                    duration_s=2.0, preid_s=GEARBOX_ALL_PREID_S if online else 0.0, seed=0,
                    taps=GEARBOX_ALL_TAPS_S, taps_w=1, taps_q=1, mu_w=GEARBOX_NEWTON_MU,
                    mu_s=GEARBOX_ALL_MU_S, probe_variance=GEARBOX_ALL_PROBE_VARIANCE,
                    plant_options=plant, controller_options=controller,
                    identifier_options=identifier)
    cfg = dataclasses.replace(cfg, **overrides) if overrides else cfg
    if 'harmonics' not in cfg.plant_options:
        if orders == 'auto':
            chosen = auto_orders(run_speeds(cfg), float(cutoff_hz))
        else:
            chosen = tuple(int(h) for h in orders)
            fs = cfg.fs
            for h in chosen:
                if h < 1:
                    raise ValueError(f'orders: {h} is not a mesh order (>= 1)')
                if h * min(run_speeds(cfg)) * 28 / 60.0 >= fs / 2:
                    raise ValueError(f'orders: {h} f_m is above the Nyquist frequency '
                                     f'{fs / 2:g} Hz at {min(run_speeds(cfg)):g} rpm')
        cfg.plant_options['harmonics'] = chosen
    if alias_max_hz and 'alias_orders' not in cfg.plant_options:
        aliases = alias_orders(run_speeds(cfg), cfg.fs, float(alias_max_hz))
        if aliases:
            cfg.plant_options.update(alias_orders=aliases, alias_max_hz=float(alias_max_hz))
    n_alias = len(cfg.plant_options.get('alias_orders', ()))
    if n_alias and 'passive_refs' not in cfg.controller_options:
        cfg.controller_options['passive_refs'] = 2 * n_alias
    return cfg


__all__ = ['GEARBOX_REFERENCE_METHOD', 'auto_orders', 'gearbox_plant_options',
           'gearbox_run_config', 'gearbox_three_orders_config', 'mesh_frequency_track',
           'rpm_track', 'run_speeds']
