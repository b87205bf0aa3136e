"""`./avc simulate`: plant, controller, identifier and drive cores in one process.

Prints a result table and, with --json, writes the figures and the parameters used.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from avc_bringup.pipeline import METHODS, PATH_CHANGES, PLANTS, RunConfig, RunResult, run


def build_parser() -> argparse.ArgumentParser:
    """The command-line options of `./avc simulate`."""
    d = RunConfig()
    p = argparse.ArgumentParser(prog='avc simulate', description=__doc__.splitlines()[0])
    p.add_argument('--plant', choices=PLANTS, default=d.plant)
    p.add_argument('--method', choices=METHODS, default=d.method)
    p.add_argument('--probe-variance', type=float, default=d.probe_variance,
                   help='variance sigma^2 of the white probe v (paper: 0.001, 0.01, 0.1)')
    p.add_argument('--mu-w', type=float, default=d.mu_w, help='step size of W (paper: 0.01)')
    p.add_argument('--mu-s', type=float, default=d.mu_s,
                   help='step size of S_hat per unit probe variance (applied: mu_s / (L sigma^2))')
    p.add_argument('--mu-q', type=float, default=d.mu_q, help='normalised step size of Q')
    p.add_argument('--taps', type=int, default=d.taps, help='L_w = L_s = L_q (paper: 32)')
    p.add_argument('--frame', type=int, default=d.frame, help='samples per frame N')
    p.add_argument('--duration', type=float, default=d.duration_s,
                   help='seconds of control (metrics count from the start of control)')
    p.add_argument('--preid', type=float, default=d.preid_s, metavar='SECONDS',
                   help='offline pre-identification before control starts')
    p.add_argument('--seed', type=int, default=d.seed)
    p.add_argument('--tone-hz', type=float, default=d.tone_hz, help='reference frequency')
    p.add_argument('--harmonic', action='append', default=[], metavar='ORDER:REL',
                   help='add a harmonic of the reference tone, e.g. 2:0.5 (repeatable)')
    p.add_argument('--ref-noise', type=float, default=d.ref_noise_std,
                   help='std of broadband noise added to the reference source')
    p.add_argument('--meas-noise', type=float, default=d.meas_noise_std,
                   help='std of measurement noise on the error sensor')
    p.add_argument('--normalized', action='store_true', help='normalised step size for W')
    p.add_argument('--leak-w', type=float, default=d.leak_w, help='leakage of W')
    p.add_argument('--change-at', type=float, default=None, metavar='SECONDS',
                   help='change the secondary path at this time (from the start of control)')
    p.add_argument('--change', choices=sorted(PATH_CHANGES), default=d.change)
    p.add_argument('--json', type=Path, default=None, metavar='PATH', help='write the results')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """Turn parsed options into a validated RunConfig."""
    harmonics = []
    for spec in args.harmonic:
        try:
            order, rel = spec.split(':')
            harmonics.append((int(order), float(rel)))
        except ValueError:
            raise ValueError(f'--harmonic takes ORDER:REL such as 2:0.5, got {spec!r}') from None
    cfg = RunConfig(plant=args.plant, method=args.method, frame=args.frame,
                    duration_s=args.duration, preid_s=args.preid, seed=args.seed, taps=args.taps,
                    mu_w=args.mu_w, mu_q=args.mu_q, mu_s=args.mu_s,
                    probe_variance=args.probe_variance, normalized=args.normalized,
                    leak_w=args.leak_w, tone_hz=args.tone_hz, harmonics=tuple(harmonics),
                    ref_noise_std=args.ref_noise, meas_noise_std=args.meas_noise,
                    change_at_s=args.change_at, change=args.change)
    cfg.validate()
    return cfg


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
        ('attenuation (last 20 %)', fmt_db(s['attenuation_db'])),
        ('time to -20 dB', 'never' if t20 is None else f'{t20 * 1e3:.1f} ms'),
        ('Delta S (final)', fmt_db(s['delta_s_db'])),
        ('diverged', s['diverged']),
        ('Eq. 20 mu_max = 2/(P_x L)', s['mu_max_eq20']),
        ('final ||W||', s['final_w_norm']),
        ('wall time', f"{s['wall_time_s']:.2f} s"),
    ]


def main(argv: list[str] | None = None) -> int:
    """Run one simulation; print the table; optionally write JSON."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
        result = run(cfg, progress=False if args.no_progress else None)
    except ValueError as exc:
        parser.error(str(exc))
    print(format_table(result_rows(result)))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result.summary(), indent=2, default=_json_default) + '\n')
        print(f'wrote {args.json}', file=sys.stderr)
    return 0


def _json_default(obj: Any) -> Any:
    if hasattr(obj, 'tolist'):
        return obj.tolist()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    raise TypeError(f'not JSON-serialisable: {type(obj).__name__}')
