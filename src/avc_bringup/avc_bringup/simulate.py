"""`./avc simulate`: plant, controller, identifier and drive cores in one process.

Prints a result table and, with --json, writes the figures and the parameters used.

``--plant fir-benchmark`` (the default) runs the paper's FIR benchmark (Eq. 18) with the
RunConfig defaults. ``--plant gearbox`` runs the project's gearbox configuration
(:func:`avc_bringup.presets.gearbox_run_config`: every mesh order below the cut-off, 500 rpm,
5 N m, 1 s pre-identification, 2 s of control) and prints the per-segment report of
:mod:`avc_bringup.gearbox_report` (overall attenuation first, then every order), then the
parameters. The generic options (--method, --duration, ...) replace the preset's values only
when given. Exit status: 0; 2 for a bad option (one line on stderr); 3 if a gearbox run diverged.

Sign convention: attenuation in dB is 10 log10(P_d / P_e), positive = the vibration is reduced,
in the table and in the JSON (``attenuation_db``) alike.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from avc_bringup.gearbox_report import final_overall_db
from avc_bringup.metrics import DIVERGENCE_FACTOR, attenuation_db
from avc_bringup.pipeline import METHODS, PATH_CHANGES, PLANTS, RunConfig, RunResult, run
from avc_bringup.run_summary import EXIT_DIVERGED, outcome

PROG = 'avc simulate'
#: The most simulated time of one run (control + pre-identification) [s].
MAX_SIMULATED_S = 600.0
#: The most mesh orders of a gearbox run (2 reference channels each).
MAX_ORDERS = 200
#: The most memory the recorded signals of a run may take [bytes] (8 bytes per value).
MAX_RECORD_BYTES = 4e9
#: The gearbox model's step: fs R with R = 4 sub-steps per sample (GearboxPlant's default).
GEARBOX_SUBSTEPS = 4
TEETH = 28
FS = RunConfig().fs

#: Options that only the FIR benchmark takes (argparse dest -> flag).
FIR_ONLY = {'tone_hz': '--tone-hz', 'harmonic': '--harmonic', 'ref_noise': '--ref-noise',
            'meas_noise': '--meas-noise'}
#: Options that only the gearbox takes.
GEARBOX_ONLY = {'rpm': '--rpm', 'load_torque': '--load-torque', 'speed_step': '--speed-step',
                'speed_ramp': '--speed-ramp', 'orders': '--orders', 'cutoff_hz': '--cutoff-hz'}
#: Options of both plants (argparse dest -> RunConfig field); default None = not given.
GENERIC = {'method': 'method', 'probe_variance': 'probe_variance', 'mu_w': 'mu_w',
           'mu_s': 'mu_s', 'mu_q': 'mu_q', 'taps': 'taps', 'frame': 'frame',
           'duration': 'duration_s', 'preid': 'preid_s', 'seed': 'seed',
           'normalized': 'normalized', 'leak_w': 'leak_w', 'change_at': 'change_at_s',
           'change': 'change'}


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line errors: ``avc simulate: <message>``, exit 2."""

    def error(self, message: str) -> NoReturn:
        fail(message)


def fail(message: str) -> NoReturn:
    """Print ``avc simulate: <message>`` (one line) on stderr and exit 2."""
    print(f'{PROG}: {" ".join(str(message).split())}', file=sys.stderr)
    raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The command-line options of `./avc simulate`."""
    from avc_bringup.presets import gearbox_run_config
    d = RunConfig()
    gb = gearbox_run_config()
    p = _Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument('--plant', choices=PLANTS, default=d.plant)
    g = p.add_argument_group('both plants (the gearbox preset\'s value unless given)')
    g.add_argument('--method', choices=METHODS, default=None,
                   help=f'(default {d.method})')
    g.add_argument('--probe-variance', type=float, default=None,
                   help='variance sigma^2 of the white probe v (paper: 0.001, 0.01, 0.1; '
                   f'fir default {d.probe_variance}; gearbox preset {gb.probe_variance:g} N^2)')
    g.add_argument('--mu-w', type=float, default=None,
                   help=f'step size of W (paper: 0.01; fir default {d.mu_w}; gearbox preset '
                   f'{gb.mu_w:g})')
    g.add_argument('--mu-s', type=float, default=None,
                   help='step size of S_hat per unit probe variance (applied: mu_s / (L sigma^2)); '
                   f'fir default {d.mu_s}, gearbox preset {gb.mu_s:g}')
    g.add_argument('--mu-q', type=float, default=None, help='normalised step size of Q')
    g.add_argument('--taps', type=int, default=None,
                   help=f'L_w = L_q = L_s (paper: 32; fir default {d.taps}); gearbox: L_s (preset '
                   f'{gb.taps}, L_w = {gb.taps_w}, L_q = {gb.taps_q})')
    g.add_argument('--frame', type=int, default=None,
                   help=f'samples per frame N, 1 .. 10000 (fir default {d.frame}, gearbox preset '
                   f'{gb.frame})')
    g.add_argument('--duration', type=float, default=None,
                   help='seconds of control (metrics count from the start of control; fir '
                   f'default {d.duration_s}, gearbox {gb.duration_s:g}, or the ramps + 0.5 s; '
                   f'at most {MAX_SIMULATED_S:g} s simulated)')
    g.add_argument('--preid', type=float, default=None, metavar='SECONDS',
                   help='offline pre-identification before control starts (fir default '
                   f'{d.preid_s}, gearbox preset {gb.preid_s:g})')
    g.add_argument('--seed', type=int, default=None, help=f'(default {d.seed})')
    g.add_argument('--normalized', action='store_const', const=True, default=None,
                   help='normalised step size for W')
    g.add_argument('--leak-w', type=float, default=None, help=f'leakage of W (default {d.leak_w})')
    g.add_argument('--change-at', type=float, default=None, metavar='SECONDS',
                   help='change the secondary path at this time (from the start of control)')
    g.add_argument('--change', choices=sorted(PATH_CHANGES), default=None,
                   help=f'(default {d.change}; the gearbox takes gain0.3, gain3, sign-flip)')
    f = p.add_argument_group('fir-benchmark only')
    f.add_argument('--tone-hz', type=float, default=None,
                   help=f'reference frequency (default {d.tone_hz})')
    f.add_argument('--harmonic', action='append', default=None, metavar='ORDER:REL',
                   help='add a harmonic of the reference tone, e.g. 2:0.5 (repeatable)')
    f.add_argument('--ref-noise', type=float, default=None,
                   help=f'std of broadband noise added to the reference source '
                   f'(default {d.ref_noise_std})')
    f.add_argument('--meas-noise', type=float, default=None,
                   help=f'std of measurement noise on the error sensor (default '
                   f'{d.meas_noise_std})')
    b = p.add_argument_group('gearbox only')
    b.add_argument('--rpm', type=float, default=None,
                   help=f"initial shaft speed [rpm] (default {gb.plant_options['rpm']:g}; "
                   f'0 < rpm < {max_rpm():.1f})')
    b.add_argument('--load-torque', type=float, default=None, metavar='NM',
                   help=f'load torque T_l [N m] (default {default_load_torque():g})')
    b.add_argument('--speed-step', action='append', default=None, metavar='T:RPM',
                   help='step the speed to RPM at T s from the start of control (repeatable)')
    b.add_argument('--speed-ramp', action='append', default=None, metavar='RPM0:RPM1:SECONDS',
                   help='linear speed ramp from RPM0 to RPM1 over SECONDS; ramps run one after '
                   'another from the start of control, the first RPM0 is the initial speed, '
                   'each later RPM0 the previous RPM1 (repeatable; not with --speed-step)')
    b.add_argument('--orders', default=None, metavar='auto|1,2,3',
                   help='controlled mesh orders (default auto: every h with h f_m below the '
                   'cut-off at the lowest speed)')
    b.add_argument('--cutoff-hz', type=float, default=None,
                   help='cut-off of the controlled orders [Hz] (default the preset\'s '
                   f"{gb.plant_options['order_cutoff_hz']:g})")
    p.add_argument('--json', type=Path, default=None, metavar='PATH', help='write the results')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


# --- range checks -------------------------------------------------------------------------------


def _num(value: float) -> str:
    return f'{value:g}' if isinstance(value, float) else str(value)


def _check(flag: str, value: float | None, ok: Callable[[float], bool], expected: str) -> None:
    """Raise ValueError('FLAG VALUE: expected') unless ``value`` is None or finite and ok."""
    if value is None:
        return
    if not (math.isfinite(value) and ok(value)):
        raise ValueError(f'{flag} {_num(value)}: {expected}')


def _check_field(flag: str, value: float | None, cls: type, name: str) -> None:
    """Check ``value`` against the declared range of field ``name`` of the core config ``cls``."""
    from avc_common.config import ConfigError, check_value
    if value is None:
        return
    try:
        check_value(cls, name, value)
    except ConfigError as err:
        raise ValueError(f'{flag} {_num(value)}: {err}') from None


def max_rpm(fs: float = FS) -> float:
    """The highest shaft speed the gearbox run takes [rpm]: order 1 below the Nyquist frequency
    (the model's own bound f_m / (fs R) < max_phase_step is higher, see :func:`rpm_range`)."""
    return min(model_max_rpm(fs), fs / 2 * 60.0 / TEETH)


def model_max_rpm(fs: float = FS) -> float:
    """The speed at which f_m / (fs R) reaches GearboxParams().max_phase_step [rpm]."""
    from gear_plant_sim.gearbox.params import GearboxParams
    p = GearboxParams()
    return p.max_phase_step * fs * GEARBOX_SUBSTEPS / p.mesh_frequency(1.0)


def check_rpm(flag: str, text: str, rpm: float) -> None:
    """Raise ValueError unless 0 < rpm < max_rpm()."""
    hi = max_rpm()
    if not (math.isfinite(rpm) and 0.0 < rpm < hi):
        raise ValueError(
            f'{flag} {text}: rpm {_num(rpm)} is outside the gearbox plant\'s range 0 < rpm < '
            f'{hi:.1f} (f_m = {TEETH} rpm / 60 below the Nyquist frequency {FS / 2:g} Hz; the '
            f'model\'s step bound f_m/(fs R) < {_max_phase_step():.3f} with R = '
            f'{GEARBOX_SUBSTEPS} allows {model_max_rpm():.0f} rpm)')


def default_load_torque() -> float:
    """The gearbox model's load torque T_l [N m] (GearboxParams)."""
    from gear_plant_sim.gearbox.params import GearboxParams
    return GearboxParams().T_l


def _max_phase_step() -> float:
    from gear_plant_sim.gearbox.params import GearboxParams
    return GearboxParams().max_phase_step


def _floats(flag: str, text: str, count: int, form: str) -> list[float]:
    parts = text.split(':')
    try:
        if len(parts) != count:
            raise ValueError
        return [float(v) for v in parts]
    except ValueError:
        raise ValueError(f'{flag} takes {form}, got {text!r}') from None


def parse_speed_steps(specs: list[str] | None) -> tuple[tuple[float, float], ...]:
    """``--speed-step T:RPM`` values -> RunConfig.speed_steps (sorted by time)."""
    steps = []
    for spec in specs or ():
        t, rpm = _floats('--speed-step', spec, 2, 'T:RPM such as 2:1000')
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f'--speed-step {spec}: the time {_num(t)} s must be >= 0 (from the '
                             'start of control)')
        check_rpm('--speed-step', spec, rpm)
        steps.append((t, rpm))
    return tuple(sorted(steps))


def parse_speed_ramps(specs: list[str] | None, rpm: float | None = None
                      ) -> tuple[float | None, tuple[tuple[float, float, float], ...]]:
    """``--speed-ramp RPM0:RPM1:SECONDS`` values -> (initial rpm, RunConfig.speed_ramps).

    The ramps run one after another from the start of control; the first RPM0 is the initial
    speed (``rpm``, the explicit --rpm, must agree with it), each later RPM0 the previous RPM1.
    Without ramps: (``rpm``, ()).
    """
    ramps: list[tuple[float, float, float]] = []
    t = 0.0
    start = rpm
    prev: float | None = None
    for spec in specs or ():
        r0, r1, secs = _floats('--speed-ramp', spec, 3, 'RPM0:RPM1:SECONDS such as 500:1000:2')
        check_rpm('--speed-ramp', spec, r0)
        check_rpm('--speed-ramp', spec, r1)
        if not (math.isfinite(secs) and secs > 0):
            raise ValueError(f'--speed-ramp {spec}: the ramp time {_num(secs)} s must be > 0')
        if prev is None:
            if rpm is not None and r0 != rpm:
                raise ValueError(f'--speed-ramp {spec}: the first ramp starts at {_num(r0)} rpm '
                                 f'but --rpm is {_num(rpm)} (give one of them, or the same)')
            start = r0
        elif r0 != prev:
            raise ValueError(f'--speed-ramp {spec}: starts at {_num(r0)} rpm but the previous '
                             f'ramp ends at {_num(prev)} rpm (each ramp starts where the last '
                             'ended)')
        ramps.append((t, t + secs, r1))
        t += secs
        prev = r1
    return start, tuple(ramps)


def parse_orders(text: str | None) -> str | tuple[int, ...]:
    """``--orders auto|1,2,3`` -> 'auto' or the sorted orders (>= 1, no repeats)."""
    if text is None or text.strip().lower() == 'auto':
        return 'auto'
    try:
        orders = [int(v) for v in text.split(',')]
    except ValueError:
        raise ValueError(f'--orders takes auto or a comma-separated list of mesh orders such as '
                         f'1,2,3, got {text!r}') from None
    for h in orders:
        if h < 1:
            raise ValueError(f'--orders {text}: {h} is not a mesh order (orders are >= 1)')
    if len(set(orders)) != len(orders):
        raise ValueError(f'--orders {text}: an order is given twice')
    if len(orders) > MAX_ORDERS:
        raise ValueError(f'--orders {text}: {len(orders)} orders, at most {MAX_ORDERS}')
    return tuple(sorted(orders))


def check_common(args: argparse.Namespace) -> None:
    """Range-check the options of both plants (ValueError naming the option and value)."""
    from anc_controller.fxlms import ControllerConfig
    from secondary_path_id.identifier import IdentifierConfig
    _check('--duration', args.duration, lambda v: 0 < v <= MAX_SIMULATED_S,
           f'must be > 0 and at most {MAX_SIMULATED_S:g} s (the cap on simulated time)')
    _check('--preid', args.preid, lambda v: 0 <= v <= MAX_SIMULATED_S,
           f'must be >= 0 and at most {MAX_SIMULATED_S:g} s (the cap on simulated time)')
    _check('--frame', args.frame, lambda v: 1 <= v <= 10_000, 'frame must be in [1, 10000] samples')
    _check('--seed', args.seed, lambda v: v >= 0, 'must be >= 0')
    _check('--change-at', args.change_at, lambda v: 0 <= v <= MAX_SIMULATED_S,
           f'must be >= 0 and at most {MAX_SIMULATED_S:g} [s from the start of control]')
    _check_field('--probe-variance', args.probe_variance, IdentifierConfig, 'probe_variance')
    _check_field('--mu-s', args.mu_s, IdentifierConfig, 'mu_s')
    _check_field('--taps', args.taps, IdentifierConfig, 'taps')
    _check_field('--mu-w', args.mu_w, ControllerConfig, 'mu_w')
    _check_field('--mu-q', args.mu_q, ControllerConfig, 'mu_q')
    _check_field('--leak-w', args.leak_w, ControllerConfig, 'leak_w')


def _given(args: argparse.Namespace, options: dict[str, str]) -> list[str]:
    return [flag for dest, flag in options.items() if getattr(args, dest) is not None]


def _check_total(cfg: RunConfig) -> None:
    total = cfg.duration_s + cfg.preid_s
    if total > MAX_SIMULATED_S:
        raise ValueError(f'--duration {_num(cfg.duration_s)} with {_num(cfg.preid_s)} s of '
                         f'pre-identification is {_num(total)} s simulated, more than the cap '
                         f'of {MAX_SIMULATED_S:g} s')


# --- configurations -----------------------------------------------------------------------------


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """Turn parsed options into a validated RunConfig (ValueError naming the first bad one)."""
    check_common(args)
    if args.plant == 'gearbox':
        return gearbox_config_from_args(args)
    wrong = _given(args, GEARBOX_ONLY)
    if wrong:
        raise ValueError(f'{", ".join(wrong)}: only with --plant gearbox')
    d = RunConfig()
    harmonics = []
    for spec in args.harmonic or ():
        try:
            order, rel = spec.split(':')
            harmonics.append((int(order), float(rel)))
        except ValueError:
            raise ValueError(f'--harmonic takes ORDER:REL such as 2:0.5, got {spec!r}') from None
        if not (harmonics[-1][0] >= 1 and math.isfinite(harmonics[-1][1])):
            raise ValueError(f'--harmonic {spec}: needs an order >= 1 and a finite amplitude')
    _check('--tone-hz', args.tone_hz, lambda v: 0 <= v < d.fs / 2,
           f'must be in [0, {d.fs / 2:g}) Hz (below the Nyquist frequency)')
    _check('--ref-noise', args.ref_noise, lambda v: v >= 0, 'must be >= 0')
    _check('--meas-noise', args.meas_noise, lambda v: v >= 0, 'must be >= 0')
    values = {field: getattr(d, field) if getattr(args, dest) is None else getattr(args, dest)
              for dest, field in GENERIC.items()}
    cfg = RunConfig(plant=args.plant, **values,
                    tone_hz=d.tone_hz if args.tone_hz is None else args.tone_hz,
                    harmonics=tuple(harmonics),
                    ref_noise_std=d.ref_noise_std if args.ref_noise is None else args.ref_noise,
                    meas_noise_std=d.meas_noise_std if args.meas_noise is None
                    else args.meas_noise)
    cfg.validate()
    _check_total(cfg)
    return cfg


def gearbox_config_from_args(args: argparse.Namespace) -> RunConfig:
    """The gearbox run: the project preset, with the options given (module docstring)."""
    from avc_bringup.presets import GEARBOX_RPM, gearbox_run_config
    wrong = _given(args, FIR_ONLY)
    if wrong:
        raise ValueError(f'{", ".join(wrong)}: only with --plant fir-benchmark (the gearbox '
                         'makes its own reference and sensor noise)')
    if args.speed_step and args.speed_ramp:
        raise ValueError('--speed-step and --speed-ramp: give one or the other')
    if args.rpm is not None:
        check_rpm('--rpm', _num(args.rpm), args.rpm)
    _check('--load-torque', args.load_torque, lambda v: v >= 0, 'must be >= 0 [N m]')
    _check('--cutoff-hz', args.cutoff_hz, lambda v: 0 < v <= FS / 2,
           f'must be in (0, {FS / 2:g}] Hz (at most the Nyquist frequency)')
    steps = parse_speed_steps(args.speed_step)
    rpm, ramps = parse_speed_ramps(args.speed_ramp, args.rpm)
    rpm = GEARBOX_RPM if rpm is None else rpm
    orders = parse_orders(args.orders)
    over: dict[str, Any] = {dest_field: getattr(args, dest) for dest, dest_field in GENERIC.items()
                            if getattr(args, dest) is not None}
    duration = args.duration
    if duration is None:
        duration = ramps[-1][1] + 0.5 if ramps else gearbox_run_config().duration_s
    over['duration_s'] = duration
    for t, r in steps:
        if t >= duration:
            raise ValueError(f'--speed-step {_num(t)}:{_num(r)}: at {_num(t)} s, not before the '
                             f'end of control ({_num(duration)} s, --duration)')
    if ramps and ramps[-1][1] > duration:
        raise ValueError(f'--speed-ramp: the ramps end at {_num(ramps[-1][1])} s, after the end '
                         f'of control ({_num(duration)} s, --duration)')
    load = default_load_torque() if args.load_torque is None else args.load_torque
    over.update(speed_steps=steps, speed_ramps=ramps,
                plant_options={'rpm': rpm, 'params': {'T_l': load}})
    kw: dict[str, Any] = {'orders': orders}
    if args.cutoff_hz is not None:
        kw['cutoff_hz'] = args.cutoff_hz
    try:
        cfg = gearbox_run_config(**kw, **over)
    except ValueError as err:
        text = str(err).removeprefix('orders: ')
        if orders != 'auto':
            raise ValueError(f'--orders {args.orders}: {text}') from None
        cut = '' if args.cutoff_hz is None else f' with --cutoff-hz {_num(args.cutoff_hz)}'
        raise ValueError(f'--orders auto{cut}: {text} (the lowest speed of the run; raise '
                         f'--cutoff-hz, at most {FS / 2:g} Hz, or give --orders)') from None
    if orders != 'auto':
        cutoff = float(cfg.plant_options['order_cutoff_hz'])
        low = min(cfg_speeds(cfg))
        above = [h for h in orders if h * low * TEETH / 60.0 >= cutoff]
        if above:
            f_h = above[0] * low * TEETH / 60.0
            raise ValueError(f'--orders {args.orders}: order {above[0]} is at {f_h:.1f} Hz at '
                             f'{low:g} rpm, not below the cut-off {cutoff:g} Hz (the plant fades '
                             f'it out; raise --cutoff-hz, at most {FS / 2:g} Hz)')
    n_orders = len(cfg.plant_options['harmonics'])
    if n_orders > MAX_ORDERS:
        raise ValueError(f'--orders {args.orders or "auto"}: {n_orders} orders below the cut-off '
                         f'at {min(cfg_speeds(cfg)):g} rpm, at most {MAX_ORDERS} (raise the speed, '
                         'lower --cutoff-hz or give --orders)')
    cfg.validate()
    _check_total(cfg)
    samples = cfg.preid_samples + cfg.control_samples
    size = samples * (2 * n_orders + 6 * 2) * 8.0
    if size > MAX_RECORD_BYTES:
        raise ValueError(f'--duration {_num(cfg.duration_s)}: {n_orders} orders over {samples} '
                         f'samples would record {size / 1e9:.1f} GB of signals, at most '
                         f'{MAX_RECORD_BYTES / 1e9:g} GB (shorten the run or use fewer orders)')
    return cfg


def cfg_speeds(cfg: RunConfig) -> list[float]:
    """Every shaft speed of the run [rpm]."""
    from avc_bringup.presets import run_speeds
    return run_speeds(cfg)


def _validate_cores(cfg: RunConfig) -> None:
    """Build the core configs once (their declared ranges), before the plant is made."""
    from avc_common.config import validate
    validate(cfg.controller_config())
    validate(cfg.identifier_config())


# --- output -------------------------------------------------------------------------------------


def format_table(rows: list[tuple[str, Any]]) -> str:
    """Two-column table of name and value."""
    width = max(len(name) for name, _ in rows)
    lines = []
    for name, value in rows:
        if isinstance(value, float):
            value = f'{value:.4g}'
        lines.append(f'{name:<{width}}  {value}')
    return '\n'.join(lines)


def fmt_db(value: float | None) -> str:
    """A level in dB, or 'n/a'."""
    return 'n/a' if value is None else f'{value:.1f} dB'


def result_rows(result: RunResult) -> list[tuple[str, Any]]:
    """The rows of the result table."""
    s = result.summary()
    cfg = result.config
    t20 = s['time_to_20db_s']
    return [
        ('plant', cfg.plant), ('method', cfg.method),
        ('probe variance', cfg.probe_variance), ('mu_w / mu_s / mu_q',
                                                 f'{cfg.mu_w} / {cfg.mu_s} / {cfg.mu_q}'),
        ('taps / frame', f'{cfg.taps} / {cfg.frame}'), ('seed', cfg.seed),
        ('control time', f'{cfg.duration_s} s (+ {cfg.preid_s} s pre-identification)'),
        ('attenuation (last 20 %, positive = reduced)', fmt_db(s['attenuation_db'])),
        ('time to 20 dB attenuation', 'never' if t20 is None else f'{t20 * 1e3:.1f} ms'),
        ('Delta S (final)', fmt_db(s['delta_s_db'])),
        ('diverged', s['diverged']),
        ('Eq. 20 mu_max = 2/(P_x L)', s['mu_max_eq20']),
        ('final ||W||', s['final_w_norm']),
        ('wall time', f"{s['wall_time_s']:.2f} s"),
    ]


def fir_summary(result: RunResult) -> dict[str, Any]:
    """The FIR run's JSON: RunResult.summary() (attenuation_db positive = reduced)."""
    return dict(result.summary())


def _speed_text(cfg: RunConfig) -> str:
    rpm = float(cfg.plant_options.get('rpm', 500.0))
    parts = [f'{rpm:g} rpm']
    parts += [f'step to {r:g} rpm at {t:g} s' for t, r in cfg.speed_steps]
    parts += [f'ramp to {r:g} rpm over {t0:g}-{t1:g} s' for t0, t1, r in cfg.speed_ramps]
    return ', '.join(parts)


def _orders_text(orders: tuple[int, ...]) -> str:
    if len(orders) > 3 and orders == tuple(range(orders[0], orders[-1] + 1)):
        return f'{orders[0]} .. {orders[-1]} ({len(orders)})'
    return ', '.join(str(h) for h in orders)


def gearbox_rows(cfg: RunConfig, result: RunResult, report: dict[str, Any]
                 ) -> list[tuple[str, Any]]:
    """The parameter table of a gearbox run."""
    po = cfg.plant_options
    load = (po.get('params') or {}).get('T_l', 5.0)
    orders = tuple(int(h) for h in po.get('harmonics', ()))
    change = 'none' if cfg.change_at_s is None else f'{cfg.change} at {cfg.change_at_s:g} s'
    return [
        ('plant', cfg.plant), ('method', cfg.method),
        ('speed', _speed_text(cfg)), ('load torque', f'{load:g} N m'),
        ('orders', f"{_orders_text(orders)} (cut-off {report['cutoff_hz']:g} Hz)"),
        ('sensor noise', f"{po.get('noise_std', 0.0):g} m/s^2"),
        ('probe variance', cfg.probe_variance),
        ('mu_w / mu_s / mu_q', f'{cfg.mu_w} / {cfg.mu_s} / {cfg.mu_q}'),
        ('taps S_hat / frame', f'{cfg.taps} / {cfg.frame}'), ('seed', cfg.seed),
        ('control time', f'{cfg.duration_s:g} s (+ {cfg.preid_s:g} s pre-identification)'),
        ('path change', change),
        ('diverged', result.diverged),
        ('max |u|', f"{report['max_drive_n']:.1f} N"),
        ('final ||W||', float(result.w_norm[-1]) if len(result.w_norm) else 0.0),
        ('wall time', f'{result.wall_time_s:.2f} s'),
    ]


def _gearbox_report(cfg: RunConfig, result: RunResult) -> tuple[dict[str, Any], str | None]:
    """The run's report with the limit, or without it (and why) if the limit refuses a segment."""
    from avc_bringup.gearbox_report import gearbox_report
    try:
        return gearbox_report(cfg, result, limit=True), None
    except ValueError as err:
        return gearbox_report(cfg, result, limit=False), str(err)


def _criteria() -> str:
    """The acceptance criteria of avc_bringup.gearbox_report, in words."""
    from avc_bringup import gearbox_report as gr
    return (f'constant speed: overall >= {gr.REQUIRED_OVERALL_DB:g} dB, each order >= '
            f'{gr.REQUIRED_ORDER_DB:g} dB, converged within {gr.CONVERGE_WITHIN_S:g} s; a ramp: '
            f'overall >= {gr.REQUIRED_RAMP_DB:g} dB averaged over its windows')


def gearbox_output(cfg: RunConfig, result: RunResult, json_path: Path | None) -> int:
    """Write the JSON (if asked), print the gearbox report and the parameters; return the exit
    status (3: diverged)."""
    from avc_bringup.gearbox_report import acceptance, format_report
    report, no_limit = _gearbox_report(cfg, result)
    ok, fails = acceptance(report)
    if json_path:
        data = {**report, 'acceptance': {'ok': ok, 'fails': fails}, 'params': cfg.to_dict(),
                'wall_time_s': result.wall_time_s}
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(data, indent=2, default=_json_default) + '\n')
    if result.diverged:
        print(f'DIVERGED: |e| exceeded {DIVERGENCE_FACTOR:g} x the largest |d|, or the error or '
              'the controller became non-finite; the run was stopped (no attenuation figures)')
    else:
        print('\n'.join(format_report(report)))
        if no_limit:
            print(f'(limit not computed: {no_limit})')
    print(f'\nacceptance ({_criteria()}): ' + ('met' if ok else f"not met: {'; '.join(fails)}"))
    print()
    print(format_table(gearbox_rows(cfg, result, report)))
    if json_path:
        print(f'wrote {json_path}', file=sys.stderr)
    return _verdict(result.diverged, final_overall_db(report))


def _verdict(diverged: bool, attenuation_db: list[float] | None) -> int:
    """Print the verdict line unless the run controlled; return its exit status
    (run_summary.outcome: 4 diverged, 5 did not control, 0)."""
    status, reason = outcome(diverged, attenuation_db)
    if status:
        print(f'result: {reason} (exit {status})')
    return status


def main(argv: list[str] | None = None) -> int:
    """Run one simulation; print the table; optionally write JSON."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
        _validate_cores(cfg)
        result = run(cfg, progress=False if args.no_progress else None)
    except ValueError as exc:
        fail(str(exc))
    try:
        if cfg.plant == 'gearbox':
            return gearbox_output(cfg, result, args.json)
        print(format_table(result_rows(result)))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(fir_summary(result), indent=2,
                                            default=_json_default) + '\n')
            print(f'wrote {args.json}', file=sys.stderr)
        return _verdict(result.diverged, None if result.diverged else
                        [attenuation_db(result.e, result.d)])
    except BrokenPipeError:  # stdout closed early (`| head`): not an error of the run
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_DIVERGED if result.diverged else 0


def _json_default(obj: Any) -> Any:
    if hasattr(obj, 'tolist'):
        return obj.tolist()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    raise TypeError(f'not JSON-serialisable: {type(obj).__name__}')
