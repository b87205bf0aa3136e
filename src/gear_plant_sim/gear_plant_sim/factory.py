"""Build a plant core by name: ``make_plant('fir-benchmark' | 'gearbox', **options)`` (no rclpy).

The plant node, the in-process pipeline and the tests choose the plant with one string, so that
swapping plants is one argument of a graph description. Options are the keyword fields of the
plant's config (FirBenchmarkConfig for 'fir-benchmark'; the gearbox core's own for 'gearbox');
an unknown option or a bad value raises :class:`~avc_common.config.ConfigError` naming it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from avc_common.config import ConfigError
from gear_plant_sim.fir_benchmark import FirBenchmarkConfig, FirBenchmarkPlant
from gear_plant_sim.plant_core import Plant

#: The plant names accepted by :func:`make_plant`.
PLANTS = ('fir-benchmark', 'gearbox')

_ARRAY_FIELDS = ('primary', 'secondary', 'secondary_after')


def make_fir_benchmark(**options: Any) -> FirBenchmarkPlant:
    """The FIR benchmark plant (Eq. 18) from FirBenchmarkConfig keyword options.

    :param options: FirBenchmarkConfig fields; arrays may be nested lists, harmonics a list of
        (order, relative amplitude) pairs.
    :raises ConfigError: for an unknown option or an inconsistent value.
    """
    known = {f.name for f in dataclasses.fields(FirBenchmarkConfig)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ConfigError(f"unknown option(s) {', '.join(map(repr, unknown))} of plant "
                          f"'fir-benchmark'; known: {', '.join(sorted(known))}")
    opts = dict(options)
    for name in _ARRAY_FIELDS:
        if opts.get(name) is not None:
            opts[name] = np.asarray(opts[name], dtype=float)
    if 'harmonics' in opts:
        opts['harmonics'] = tuple((int(o), float(a)) for o, a in opts['harmonics'])
    try:
        return FirBenchmarkPlant(FirBenchmarkConfig(**opts))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"plant 'fir-benchmark': {err}") from None


def make_gearbox(**options: Any) -> Plant:
    """The gearbox plant (SPEC.md), built by ``gear_plant_sim.gearbox.GearboxPlant``.

    :param options: passed to ``GearboxPlant.from_options`` if it exists, else to the
        constructor (fs, seed, rpm, noise_std, ...); ``params`` may be a mapping of
        GearboxParams fields.
    :raises ConfigError: if the gearbox core is not available or refuses the options.
    """
    try:
        from gear_plant_sim.gearbox import GearboxPlant
    except ImportError as err:
        raise ConfigError(f"plant 'gearbox' is not available (gear_plant_sim.gearbox.GearboxPlant "
                          f'could not be imported: {err}); use plant:=fir-benchmark') from None
    opts = dict(options)
    if isinstance(opts.get('params'), dict):  # GearboxParams field overrides
        from gear_plant_sim.gearbox.params import GearboxParams
        try:
            opts['params'] = GearboxParams(**opts['params'])
        except TypeError as err:
            raise ConfigError(f"plant 'gearbox': bad params: {err}") from None
    if isinstance(opts.get('harmonics'), list):
        opts['harmonics'] = tuple(opts['harmonics'])
    build = getattr(GearboxPlant, 'from_options', GearboxPlant)
    try:
        return build(**opts)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"plant 'gearbox': {err}") from None


def make_plant(plant: str, **options: Any) -> Plant:
    """Build the plant core named ``plant`` with its keyword options.

    :param plant: one of :data:`PLANTS`.
    :param options: the plant's config fields (e.g. fs, seed, tone_hz for 'fir-benchmark').
    :raises ConfigError: for an unknown plant, an unknown option or a bad value.
    """
    if plant == 'fir-benchmark':
        return make_fir_benchmark(**options)
    if plant == 'gearbox':
        return make_gearbox(**options)
    raise ConfigError(f"unknown plant {plant!r}; one of {', '.join(map(repr, PLANTS))}")
