"""Check a graph's parameters against what its nodes declare, before anything starts.

A node declares its ROS parameters from config dataclasses (avc_common.config.param: type,
range, choices), listed in its module's ``PARAMETER_CONFIGS``. Before ``./avc launch`` starts a
process, :func:`check_graph` checks

* every ``--set NODE.PARAM=VALUE`` and every inline parameter of a node: the name must be one
  the node declares (with the closest declared name suggested), the value of its type and
  within its range;
* every name in the params files: in a section for the node by name it must be one the node
  declares; in a ``/**`` section (shared by the nodes that read the file) one that some node of
  the project declares (a file such as common.yaml gives frame_size to every node and
  num_errors to those that have it; plant.yaml's ``mode`` is the plant node's, not the bridge's
  that reads it in its place), and its value is checked where the node declares it;

so that a misspelt ``taps_ww`` or ``mu_w=-5`` is one line naming the parameter and the launch
exits 2, instead of a run on the default (ROS ignores an undeclared override, and a node
refuses a bad start-up value by logging an ERROR and using the default). Nodes of other
executables (without ``PARAMETER_CONFIGS``) are not checked. ROS's own parameters
(``use_sim_time``, ...) are accepted everywhere.
"""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path
from typing import Any

import yaml

from avc_common.config import ConfigError, check_value
from avc_common.params_file import did_you_mean, node_sections

#: Parameters rclpy declares on every node.
ROS_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
#: The project's node executables (package, executable): a ``/**`` section's name is known if
#: one of them declares it (a shared file serves nodes of other graphs too: plant.yaml's
#: ``mode`` when the bridge runs as the plant).
PROJECT_NODES = (('gear_plant_sim', 'plant_node'), ('anc_controller', 'controller_node'),
                 ('secondary_path_id', 'identifier_node'), ('actuator_driver', 'driver_node'),
                 ('actuator_driver', 'bridge_node'))


def declared(package: str, executable: str) -> dict[str, tuple[type, dataclasses.Field]] | None:
    """name -> (config class, field) of what the node ``package/executable`` declares; None
    when its module lists no ``PARAMETER_CONFIGS`` (not checked)."""
    try:
        module = importlib.import_module(f'{package}.{executable}')
    except ImportError:
        return None
    configs = getattr(module, 'PARAMETER_CONFIGS', None)
    if configs is None:
        return None
    from avc_common.params import parameter_fields
    return {f.name: (cls, f) for cls in configs for f in parameter_fields(cls)}


def _value_error(cls: type, f: dataclasses.Field, value: Any) -> str | None:
    from avc_common.params import coerce
    if isinstance(value, dict):  # a mapping is given as its YAML text (launcher.format_value)
        value = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
    try:
        check_value(cls, f.name, coerce(f, value))
    except ConfigError as err:
        return str(err)
    return None


def check_graph(graph: Any, explicit: set[tuple[str, str]] = frozenset()) -> list[str]:
    """One message per problem of ``graph`` (a launcher Graph, overrides applied); [] if none.

    :param explicit: (node, parameter) pairs given with ``--set`` (named as such; node '*'
        for ``--set '*.NAME=...'``, which only the nodes that declare NAME take).
    """
    tables = {spec.name: declared(spec.package, spec.executable) for spec in graph.nodes}
    anywhere = set(ROS_PARAMETERS)
    for package, executable in PROJECT_NODES:
        anywhere |= set(declared(package, executable) or {})
    problems: list[str] = []
    for spec in graph.nodes:
        table = tables[spec.name]
        if table is None:
            continue
        for path in spec.params:
            for own, params in node_sections(path, spec.name):
                for name, value in params.items():
                    if name in ROS_PARAMETERS:
                        continue
                    where = f'params file {Path(path).name}'
                    if name in table:
                        if (spec.name, name) not in explicit and name not in spec.parameters:
                            msg = _value_error(*table[name], value)
                            if msg:
                                problems.append(f'{where}, node {spec.name!r}: {msg}')
                    elif own:
                        problems.append(f'{where}: node {spec.name!r} has no parameter '
                                        f'{name!r}{did_you_mean(name, table)}')
                    elif name not in anywhere:
                        problems.append(f'{where}: no node has a parameter {name!r}'
                                        f'{did_you_mean(name, anywhere)}')
        for name, value in spec.parameters.items():
            where = '--set' if (spec.name, name) in explicit else 'graph parameter'
            if name in ROS_PARAMETERS:
                continue
            if name not in table:
                if ('*', name) in explicit:  # --set '*.NAME': for the nodes that declare it
                    if not any(name in (t or {}) for t in tables.values()):
                        problems.append(f"--set '*.{name}': no node of the graph has a "
                                        f'parameter {name!r}{did_you_mean(name, anywhere)}')
                    continue
                problems.append(f'{where}: node {spec.name!r} has no parameter {name!r}'
                                f'{did_you_mean(name, table)}')
                continue
            msg = _value_error(*table[name], value)
            if msg:
                problems.append(f'{where} {spec.name}.{name}: {msg}')
    return list(dict.fromkeys(problems))  # a shared file's problem once


__all__ = ['ROS_PARAMETERS', 'check_graph', 'declared', 'node_sections']
