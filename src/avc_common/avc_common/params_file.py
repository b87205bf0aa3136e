"""ROS 2 params files read as rcl reads them, for the checks of the launcher and of a node
started alone (pure Python, yaml).

Why here: the launcher checks every params file against the nodes' declared parameters before
it starts anything (avc_bringup.param_check), and a node started alone (``./avc run``,
``ros2 run ... --params-file F``) checks the sections of its own name in the files it was given
(avc_common.node_base.run_node): rclpy silently ignores a name the node does not declare, so a
misspelled ``taps_ww`` ran on the default. Both read the files with :func:`node_sections`.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml


class RclLoader(yaml.SafeLoader):
    """YAML as rcl's parameter parser reads it: ``30.0e9`` and ``1e-6`` are doubles (PyYAML's
    YAML 1.1 rules make them strings)."""


RclLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$'),
    list('-+0123456789.'))


def node_sections(path: str | Path, node: str) -> list[tuple[bool, dict[str, Any]]]:
    """The ``ros__parameters`` sections of a params file that a node called ``node`` reads, in
    file order, as (the node's own section by name, else the shared ``/**``; its parameters),
    the YAML read as rcl reads it. An unreadable file gives none (the node reports it)."""
    try:
        doc = yaml.load(Path(path).read_text(), Loader=RclLoader) or {}
    except (OSError, yaml.YAMLError):
        return []
    out = []
    if isinstance(doc, dict):
        for key, section in doc.items():
            own = str(key).rstrip('/').rsplit('/', 1)[-1] == node
            if (key == '/**' or own) and isinstance(section, dict) and \
                    isinstance(section.get('ros__parameters'), dict):
                out.append((own, section['ros__parameters']))
    return out


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """'; did you mean X?' with the declared name closest to ``name``, or ''."""
    close = difflib.get_close_matches(name, sorted(known), n=1)
    return f'; did you mean {close[0]!r}?' if close else ''


def _ros_args_values(argv: list[str], flags: tuple[str, ...]) -> list[str]:
    """The values following any of ``flags`` inside the ``--ros-args`` parts of ``argv``."""
    out, inside = [], False
    for i, a in enumerate(argv):
        if a == '--ros-args':
            inside = True
        elif a == '--':
            inside = False
        elif inside and a in flags and i + 1 < len(argv):
            out.append(argv[i + 1])
    return out


def params_files(argv: list[str]) -> list[str]:
    """The ``--params-file`` paths of a node's command line (inside ``--ros-args``)."""
    return _ros_args_values(argv, ('--params-file',))


def command_line_names(argv: list[str]) -> list[str]:
    """The names of the ``-p NAME:=VALUE`` parameters of a node's command line."""
    return [v.split(':=', 1)[0] for v in _ros_args_values(argv, ('-p', '--param'))
            if ':=' in v]


__all__ = ['RclLoader', 'command_line_names', 'did_you_mean', 'node_sections', 'params_files']
