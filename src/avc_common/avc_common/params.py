"""ROS parameters declared from a config dataclass (see :mod:`avc_common.config`).

Each field made with :func:`avc_common.config.param` carries ``description``, ``min``/``max`` or
``choices`` and ``read_only`` in its metadata. :class:`ConfigParameters`:

* declares one ROS parameter per field, with a ParameterDescriptor (description + allowed values,
  an IntegerRange / FloatingPointRange, read_only), typed from the field's default;
* checks start-up overrides (``--params-file``, ``-p k:=v``) itself before declaring: an integer
  given for a float field is taken as a float; a value out of range, not among the choices or of
  the wrong type is refused with a message naming the parameter and its allowed values, and the
  default is used (``strict=True`` raises :class:`~avc_common.config.ConfigError` instead), so
  the node keeps running and says why;
* refuses bad run-time values (``set_parameters``) with a reason naming the parameter and range
  (the node keeps running) and applies accepted ones to the config instance in place, then calls
  ``on_change(name, value)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from avc_common.config import ConfigError, check_value, describe_range


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _kind(value: Any) -> type | None:
    """The scalar parameter kind of a default value (bool, int, float, str) or None."""
    for kind in (bool, int, float, str):
        if isinstance(value, kind):
            return kind
    if isinstance(value, (list, tuple)) and value:
        return list
    return None


def parameter_fields(config: Any) -> list[dataclasses.Field]:
    """The fields of a config dataclass that are ROS parameters (they have a description)."""
    return [f for f in dataclasses.fields(config)
            if 'description' in f.metadata and _kind(_default_of(f)) is not None]


def coerce(f: dataclasses.Field, value: Any) -> Any:
    """Convert a parameter value to the field's kind where that loses nothing (int -> float).

    :raises ConfigError: naming the parameter if the type is wrong.
    """
    kind = _kind(_default_of(f))
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is list and isinstance(value, (list, tuple)):
        return list(value)
    ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    if not ok:
        want = {bool: 'a bool', int: 'an integer', float: 'a number', str: 'a string',
                list: 'a list'}[kind]
        raise ConfigError(f'parameter {f.name!r} must be {want} ({describe_range(f)}), '
                          f'got {type(value).__name__} {value!r}')
    return value


def make_descriptor(f: dataclasses.Field, read_only: bool = False) -> ParameterDescriptor:
    """The ParameterDescriptor of a config field (description, range, read_only).

    :param f: the dataclass field.
    :param read_only: force read-only (in addition to the field's own metadata).
    """
    m = f.metadata
    allowed = describe_range(f)
    desc = ParameterDescriptor(description=m['description'],
                               read_only=bool(read_only or m.get('read_only')))
    if m.get('choices'):
        desc.additional_constraints = allowed
    kind = _kind(_default_of(f))
    lo, hi = m.get('min'), m.get('max')
    if lo is None and hi is None:
        return desc
    desc.additional_constraints = allowed
    if lo is None or hi is None:  # half-open: checked by the on-set callback only
        return desc
    if kind is int:
        desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
    elif kind is float:
        desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                        step=0.0)]
    return desc


class ConfigParameters:
    """The ROS parameters of one config dataclass instance on one node."""

    def __init__(self, node: Node, config: Any, prefix: str = '',
                 read_only: Iterable[str] = (), strict: bool = False,
                 on_change: Callable[[str, Any], None] | None = None) -> None:
        """Declare the parameters and read the effective values into ``self.config``.

        :param node: the node that owns the parameters.
        :param config: a config dataclass instance (its values are the defaults) or class.
        :param prefix: parameter name prefix, e.g. ``'controller.'`` (default: none).
        :param read_only: extra field names that must not change at run time.
        :param strict: raise ConfigError on a bad start-up value instead of using the default.
        :param on_change: called with (field name, new value) after a run-time change.
        :raises ConfigError: (strict) naming the parameter and its allowed values.
        """
        self.node = node
        self.config = config() if isinstance(config, type) else config
        self.prefix = prefix
        self.on_change = on_change
        self.refused_at_start: list[str] = []
        self._fields = {prefix + f.name: f for f in parameter_fields(self.config)}
        extra_ro = set(read_only)
        overrides = getattr(node, '_parameter_overrides', {})  # rclpy keeps no public accessor
        for name, f in self._fields.items():
            value = getattr(self.config, f.name)
            if name in overrides:
                value = self._start_value(f, name, overrides[name].value, value, strict)
            self._set_field(f, value)
            try:
                node.declare_parameter(name, value, make_descriptor(f, f.name in extra_ro),
                                       ignore_override=True)
            except (InvalidParameterTypeException, InvalidParameterValueException) as err:
                raise ConfigError(f'parameter {name!r}: {err}') from None
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def _start_value(self, f: dataclasses.Field, name: str, raw: Any, default: Any,
                     strict: bool) -> Any:
        try:
            value = coerce(f, raw)
            check_value(self.config, f.name, value)
            return value
        except ConfigError as err:
            msg = f'{err}'.replace(repr(f.name), repr(name), 1)
            if strict:
                raise ConfigError(msg) from None
            msg += f'; refused, using the default {default!r}'
            self.refused_at_start.append(msg)
            self.node.get_logger().error(msg)  # (AvcNode.declare_config keeps it for the summary)
            return default

    def _set_field(self, f: dataclasses.Field, value: Any) -> None:
        if type(self.config).__dataclass_params__.frozen:
            self.config = dataclasses.replace(self.config, **{f.name: value})
        else:
            setattr(self.config, f.name, value)

    # -- run-time changes -----------------------------------------------------------------
    def _pre_set(self, params: list[Parameter]) -> list[Parameter]:
        """Take integers for float parameters; log wrong types by name (rclpy's does not)."""
        out = []
        for p in params:
            f = self._fields.get(p.name)
            if f is not None:
                try:
                    value = coerce(f, p.value)
                    if value is not p.value:
                        p = Parameter(p.name, value=value)
                except ConfigError as err:
                    self.node.get_logger().error(f'refused: {err}')
            out.append(p)
        return out

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            f = self._fields.get(p.name)
            if f is None:
                continue
            try:
                check_value(self.config, f.name, coerce(f, p.value))
            except ConfigError as err:
                reason = str(err).replace(repr(f.name), repr(p.name), 1)
                self.node.get_logger().warning(f'refused: {reason}')
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        for p in params:
            f = self._fields.get(p.name)
            if f is None:
                continue
            value = coerce(f, p.value)
            self._set_field(f, value)
            if self.on_change is not None:
                self.on_change(f.name, value)
