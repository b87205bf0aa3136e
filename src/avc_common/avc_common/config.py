"""Typed configuration dataclasses with declared ranges (pure Python, no rclpy).

Every core takes its parameters as a dataclass whose fields carry their documentation and their
allowed values in ``metadata``: ``param(default, 'what it is [unit]', lo=..., hi=...)`` or
``param(default, '...', choices=(...))``. The same declaration serves the in-process pipeline
(validated by :func:`validate`), the ROS nodes (ParameterDescriptors are made from it) and the
command line, so a range is written once.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any


class ConfigError(ValueError):
    """A parameter value outside its declared range or of the wrong type."""


def param(default: Any, description: str, *, lo: float | None = None, hi: float | None = None,
          choices: tuple[Any, ...] | None = None, read_only: bool = False) -> Any:
    """Declare a config field with its description and allowed values.

    :param default: the default value (its type is the field's type).
    :param description: what the parameter is, with its SI unit.
    :param lo: smallest allowed value (inclusive), for numbers.
    :param hi: largest allowed value (inclusive), for numbers.
    :param choices: the allowed values, for strings.
    :param read_only: whether it may change only at start-up.
    """
    meta = {'description': description, 'min': lo, 'max': hi, 'choices': choices,
            'read_only': read_only}
    return dataclasses.field(default=default, metadata=meta)


def describe_range(meta: dataclasses.Field | dict) -> str:
    """Human-readable allowed values of a field, e.g. '[0, 10]' or "one of 'a', 'b'"."""
    m = meta.metadata if isinstance(meta, dataclasses.Field) else meta
    if m.get('choices'):
        return 'one of ' + ', '.join(repr(c) for c in m['choices'])
    lo, hi = m.get('min'), m.get('max')
    if lo is None and hi is None:
        return 'any value'
    return f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def check_value(cls_or_obj: Any, name: str, value: Any) -> None:
    """Raise ConfigError if ``value`` is not allowed for field ``name`` of the config class."""
    fields = {f.name: f for f in dataclasses.fields(cls_or_obj)}
    if name not in fields:
        raise ConfigError(f'unknown parameter {name!r}; known: {", ".join(sorted(fields))}')
    f = fields[name]
    m = f.metadata
    default = f.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f'parameter {name!r} must be a bool, got {value!r}')
        return
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'parameter {name!r} must be a number, got {value!r}')
        if isinstance(default, int) and not isinstance(default, bool) and int(value) != value:
            raise ConfigError(f'parameter {name!r} must be an integer, got {value!r}')
        if not math.isfinite(value):
            raise ConfigError(f'parameter {name!r} must be finite, got {value!r}')
        lo, hi = m.get('min'), m.get('max')
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(f'parameter {name!r} = {value!r} is outside the allowed range '
                              f'{describe_range(f)}')
        return
    if m.get('choices') and value not in m['choices']:
        raise ConfigError(f'parameter {name!r} = {value!r} is not {describe_range(f)}')


def validate(config: Any) -> Any:
    """Check every field of a config instance against its declaration; return the config."""
    for f in dataclasses.fields(config):
        if 'description' in f.metadata:
            check_value(config, f.name, getattr(config, f.name))
    return config


def replace(config: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that validates the changed values first."""
    for name, value in changes.items():
        check_value(config, name, value)
    return dataclasses.replace(config, **changes)
