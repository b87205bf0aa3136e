"""Start a graph description as separate ROS 2 processes: ``./avc launch GRAPH [options]``.

A graph description is a YAML file (``config/graphs/<name>.yaml`` of this package, or a path)::

    description: the paper's FIR benchmark, lock-step
    namespace: /rig1              # optional, for every node
    nodes:
      - name: plant                # node name (-r __node:=plant)
        package: gear_plant_sim
        executable: plant_node
        params: [plant.yaml]       # files of config/params/ (or paths), --params-file each
        parameters: {frame_size: 100}   # inline, -p k:=v (after the files: they win)
        namespace: ''              # optional, relative to the graph's
        remap: {plant/error: /rig1/accel}
        ends_run: true             # its exit 0 completes the run (default: the node 'plant')
        cpus: [0]                  # optional CPU affinity (indices into the CPUs this process
                                   # may use, modulo their number; ignored with fewer than 2)
    run_config: {duration_s: 2.0}  # optional: RunConfig fields (avc_bringup.pipeline); the
                                   # nodes' core parameters are then derived from it exactly as
                                   # the in-process pipeline's (avc_bringup.graph_params);
                                   # --run FIELD=VALUE changes a field
    # or run_config: {preset: gearbox, ...}: avc_bringup.presets.gearbox_run_config(...) with
    # the other fields as its overrides (config/graphs/gearbox.yaml)

Each node is started by its *installed* executable, resolved as ``ros2 run`` does
(``get_package_prefix(pkg)/lib/<pkg>/<exe>``), with ``--ros-args``; its stdout and stderr go to
``<log-dir>/<name>.log`` and ROS_LOG_DIR is ``<log-dir>/ros``. The run ends when the run-ending
node exits 0 (the others are stopped, status 0), when any node fails (the others are stopped,
status = that node's), or on SIGINT/SIGTERM (everything is stopped, status 130). Stopping sends
SIGINT, then SIGTERM, then SIGKILL after bounded waits, and cleans Fast DDS shared memory after a
SIGKILL. ``cpus`` pins a node's process (all its threads) to CPUs; ``--no-pin`` ignores it.

Programmatic use (tests, the demo): :func:`start_graph` returns a :class:`GraphHandle` with
``wait(timeout)``, ``stop()`` and ``poll()``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import yaml

from avc_bringup import running
from avc_bringup.isolation import clean_after_kill, shm_files
from avc_common.run_tail import SUMMARY_ENV

PACKAGE = 'avc_bringup'
NODE_KEYS = {'name', 'package', 'executable', 'params', 'parameters', 'namespace', 'remap',
             'ends_run', 'args', 'cpus'}
GRAPH_KEYS = {'description', 'namespace', 'nodes', 'duration_s', 'run_config'}
#: Bounded waits of the stop sequence [s]: after SIGINT, after SIGTERM, after SIGKILL.
STOP_WAITS = (5.0, 3.0, 2.0)
EXIT_INTERRUPTED = 130


class GraphError(ValueError):
    """A graph description, override or executable that cannot be used (message says why)."""


# -- descriptions ------------------------------------------------------------------------------
def _config_dirs(kind: str) -> list[Path]:
    """Where config/<kind>/ files are looked up: the installed share dir, then the source tree."""
    dirs = []
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory(PACKAGE)) / 'config' / kind)
    except (ImportError, LookupError, ValueError):
        pass
    dirs.append(Path(__file__).resolve().parents[1] / 'config' / kind)
    root = os.environ.get('AVC_ROOT')
    if root:
        dirs.append(Path(root) / 'src' / PACKAGE / 'config' / kind)
    return dirs


def find_config(kind: str, name: str, suffix: str = '.yaml') -> Path:
    """Resolve a graph or params file given by name (``fir-benchmark``) or by path.

    :param kind: ``'graphs'`` or ``'params'``.
    :param name: a path to an existing file, or a file name (the suffix may be left out).
    :raises GraphError: listing the places searched.
    """
    p = Path(name).expanduser()
    if p.is_file():
        return p.absolute()
    names = [name] if name.endswith(suffix) else [name + suffix, name]
    searched = []
    for d in _config_dirs(kind):
        for n in names:
            if (d / n).is_file():
                return (d / n).absolute()
        searched.append(str(d))
    available = sorted({f.stem for d in _config_dirs(kind) if d.is_dir() for f in d.glob('*'
                                                                                       + suffix)})
    raise GraphError(f'no {kind[:-1]} file {name!r} (searched {", ".join(searched)}); '
                     f'available: {", ".join(available) or "none"}')


def list_graphs() -> list[str]:
    """Names of the graph descriptions shipped in config/graphs/."""
    return sorted({f.stem for d in _config_dirs('graphs') if d.is_dir() for f in d.glob('*.yaml')})


@dataclasses.dataclass
class NodeSpec:
    """One node of a graph description (see the module docstring)."""

    name: str
    package: str
    executable: str
    params: list[Path] = dataclasses.field(default_factory=list)
    parameters: dict[str, Any] = dataclasses.field(default_factory=dict)
    namespace: str = ''
    remap: dict[str, str] = dataclasses.field(default_factory=dict)
    ends_run: bool = False
    args: list[str] = dataclasses.field(default_factory=list)
    #: CPU affinity, as indices into the CPUs the launcher may use (see :func:`node_cpus`).
    cpus: list[int] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Graph:
    """A loaded graph description."""

    name: str
    nodes: list[NodeSpec]
    namespace: str = ''
    description: str = ''
    #: RunConfig fields the core parameters of the nodes are derived from
    #: (avc_bringup.graph_params), or None; consumed by :func:`apply_overrides`.
    run_config: dict[str, Any] | None = None
    #: :func:`configure_rig` has adapted the nodes to the bridge's delay (once: it scales).
    rig_adapted: bool = False
    #: (node, parameter) pairs set with ``--set`` (:func:`apply_overrides`).
    explicit: set[tuple[str, str]] = dataclasses.field(default_factory=set)

    def node(self, name: str) -> NodeSpec:
        """The node called ``name``.

        :raises GraphError: naming the nodes of the graph.
        """
        for n in self.nodes:
            if n.name == name:
                return n
        raise GraphError(f'graph {self.name!r} has no node {name!r}; nodes: '
                         f'{", ".join(n.name for n in self.nodes)}')

    @property
    def run_enders(self) -> list[NodeSpec]:
        """Nodes whose exit 0 completes the run."""
        marked = [n for n in self.nodes if n.ends_run]
        return marked or [n for n in self.nodes if n.name == 'plant']


def _join_ns(graph_ns: str, node_ns: str) -> str:
    """The namespace of a node: its own if absolute, else under the graph's."""
    base = node_ns if node_ns.startswith('/') else f'{graph_ns}/{node_ns}'
    segs = [s for s in base.split('/') if s]
    return '/' + '/'.join(segs) if segs else ''


def load_graph(description: str | Path | Mapping[str, Any]) -> Graph:
    """Load and check a graph description (a name, a path, or an already parsed mapping).

    :raises GraphError: naming the missing or unknown key, or the unreadable file.
    """
    if isinstance(description, Mapping):
        data, name = dict(description), str(description.get('name', 'graph'))
    else:
        path = find_config('graphs', str(description))
        name = path.stem
        try:
            data = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as err:
            raise GraphError(f'cannot read graph {str(path)!r}: {err}') from None
    if not isinstance(data, dict) or not isinstance(data.get('nodes'), list) or not data['nodes']:
        raise GraphError(f'graph {name!r} must be a mapping with a non-empty list "nodes"')
    unknown = set(data) - GRAPH_KEYS - {'name'}
    if unknown:
        raise GraphError(f'graph {name!r}: unknown key(s) {sorted(unknown)}; known: '
                         f'{sorted(GRAPH_KEYS)}')
    nodes = []
    for i, entry in enumerate(data['nodes']):
        if not isinstance(entry, dict):
            raise GraphError(f'graph {name!r}: node #{i} must be a mapping')
        missing = {'name', 'package', 'executable'} - set(entry)
        bad = set(entry) - NODE_KEYS
        if missing or bad:
            raise GraphError(f'graph {name!r}: node #{i} ({entry.get("name", "?")}): '
                             + (f'missing {sorted(missing)} ' if missing else '')
                             + (f'unknown {sorted(bad)}; known: {sorted(NODE_KEYS)}' if bad
                                else ''))
        cpus = entry.get('cpus') or []
        if not (isinstance(cpus, list)
                and all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in cpus)):
            raise GraphError(f'graph {name!r}: node #{i} ({entry["name"]}): cpus must be a list '
                             f'of CPU indices >= 0, got {cpus!r}')
        params = entry.get('params') or []
        params = [params] if isinstance(params, str) else params
        nodes.append(NodeSpec(
            name=str(entry['name']), package=str(entry['package']),
            executable=str(entry['executable']),
            params=[find_config('params', str(p)) for p in params],
            parameters=dict(entry.get('parameters') or {}),
            namespace=str(entry.get('namespace') or ''),
            remap={str(k): str(v) for k, v in (entry.get('remap') or {}).items()},
            ends_run=bool(entry.get('ends_run', False)),
            args=[str(a) for a in entry.get('args') or []], cpus=list(cpus)))
    names = [n.name for n in nodes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise GraphError(f'graph {name!r}: duplicate node name(s) {dupes}')
    run_config = data.get('run_config')
    if run_config is not None and not isinstance(run_config, dict):
        raise GraphError(f'graph {name!r}: run_config must be a mapping of RunConfig fields')
    return Graph(name=name, nodes=nodes, namespace=str(data.get('namespace') or ''),
                 description=str(data.get('description') or ''),
                 run_config=None if run_config is None else dict(run_config))


def _parse_assignment(item: str, what: str) -> tuple[str, Any]:
    key, sep, raw = item.partition('=')
    if not (sep and key):
        raise GraphError(f'{what} {item!r}: expected FIELD=VALUE')
    try:
        value = yaml.safe_load(raw) if raw.strip() else ''
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def _gearbox_preset(**fields: Any) -> Any:
    from avc_bringup.presets import gearbox_run_config
    return gearbox_run_config(**fields)


#: ``run_config: {preset: NAME, ...}``: a RunConfig factory of avc_bringup.presets; the other
#: fields of the run_config (and --run) are its keyword overrides.
RUN_PRESETS = {'gearbox': _gearbox_preset}


def apply_run_config(graph: Graph, runs: Iterable[str] = (),
                     duration: float | None = None) -> None:
    """Derive the nodes' core parameters from the graph's ``run_config`` (+ ``--run`` fields).

    The parameters are exactly the in-process pipeline's for the same RunConfig
    (:func:`avc_bringup.graph_params.node_parameters`), so ``./avc launch fir-benchmark`` and
    ``./avc simulate`` run the same cores. ``duration`` is the RunConfig's ``duration_s`` (the
    control time). The run config is consumed (``graph.run_config`` becomes None).

    :raises GraphError: for an unknown field, a bad value or a graph without run_config.
    """
    runs = list(runs)
    if graph.run_config is None:
        if runs:
            raise GraphError(f'graph {graph.name!r} has no run_config: --run cannot be used')
        return
    from avc_bringup.graph_params import node_parameters
    run = run_config_of(graph, runs, duration or None)
    if duration and abs(run.duration_s - duration) > 1e-12:
        say(f'--duration {duration:g} s rounded up to {run.duration_s:g} s (pre-identification '
            f'+ control in whole frames of {run.frame} samples)')
    try:
        params = node_parameters(run)
    except (TypeError, ValueError) as err:
        raise GraphError(f'run_config: {err}') from None
    for node, values in params.items():
        graph.node(node).parameters.update(values)
    if duration == 0:  # until stopped: the run-ending nodes never end it
        for spec in graph.run_enders:
            spec.parameters['duration_s'] = 0.0
    graph.run_config = None


def run_config_of(graph: Graph, runs: Sequence[str] = (), duration: float | None = None) -> Any:
    """The RunConfig of a graph with a ``run_config`` (presets included), with the ``--run``
    assignments and ``duration`` applied.

    :raises GraphError: for an unknown preset or field, or a bad value.
    """
    from avc_bringup.pipeline import RunConfig
    fields = dict(graph.run_config or {})
    for item in runs:
        key, value = _parse_assignment(item, '--run')
        fields[key] = value
    if duration is not None:
        if not duration > 0:
            raise GraphError(f'--duration must be > 0 s (or 0: until stopped), got {duration:g}')
        fields['duration_s'] = float(duration)
    for name in ('harmonics', 'speed_steps'):
        if isinstance(fields.get(name), list):
            fields[name] = tuple(tuple(h) for h in fields[name])
    preset = fields.pop('preset', None)
    if preset not in (None, *RUN_PRESETS):
        raise GraphError(f'run_config: unknown preset {preset!r}; one of {sorted(RUN_PRESETS)}')
    known = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise GraphError(f'run_config: unknown field(s) {unknown}; known: {sorted(known)}')
    from avc_bringup.graph_params import whole_frames
    try:
        run = RUN_PRESETS[preset](**fields) if preset else RunConfig(**fields)
        run.validate()
        return whole_frames(run)
    except (TypeError, ValueError) as err:
        raise GraphError(f'run_config: {err}') from None


def swap_plant(graph: Graph, plant: str = 'sim', backend: str | None = None) -> None:
    """``--plant hardware [--backend NAME]``: the graph's node ``plant`` runs the hardware
    bridge (actuator_driver/bridge_node: same topics, free-running) instead of the simulation.

    The node keeps its name, params files and parameters (the loopback backend's plant core
    reads the plant's), and also reads driver.yaml (GMA) and bridge.yaml (channel map,
    calibration, backend). The driver's watchdog is turned on (:data:`HARDWARE_WATCHDOG_S`):
    lock-step never times out, a rig must. The watchdog subscribes ``plant/reference``, so the
    bridge waits for one more reader of it per driver (``reference_subscribers``): counting
    the controller's and the driver's readers as one, it started as soon as the driver's had
    matched, and a controller that matched later never got reference[0] (the start-up hang of
    issue 17). Nothing else changes.

    :raises GraphError: for an unknown ``plant`` or a graph without a node ``plant``.
    """
    if plant == 'sim':
        if backend is not None:
            raise GraphError('--backend needs --plant hardware')
        return
    if plant != 'hardware':
        raise GraphError(f"--plant must be 'sim' or 'hardware', got {plant!r}")
    spec = graph.node('plant')
    spec.package, spec.executable = 'actuator_driver', 'bridge_node'
    spec.params += [find_config('params', name) for name in ('driver.yaml', 'bridge.yaml')]
    spec.parameters.pop('mode', None)
    if backend is not None:
        spec.parameters['backend'] = backend
    drivers = [node for node in graph.nodes if node.executable == 'driver_node']
    for node in drivers:
        node.parameters['watchdog_timeout_s'] = HARDWARE_WATCHDOG_S
    spec.parameters['reference_subscribers'] = (
        int(spec.parameters.get('reference_subscribers', 1)) + len(drivers))


def effective_parameters(spec: NodeSpec) -> dict[str, Any]:
    """The parameters a node will start with: its params files in order (the ``/**`` section
    and the node's own, by name), then its inline parameters (which win, as on the command
    line). Unreadable files contribute nothing (the node itself reports them)."""
    from avc_common.params_file import node_sections
    out: dict[str, Any] = {}
    for path in spec.params:
        for _own, params in node_sections(path, spec.name):
            out.update(params)
    out.update(spec.parameters)
    return out


#: The I/J/K parameters the bridge takes from the controller (its channel map's size).
CHANNEL_COUNTS = ('num_references', 'num_actuators', 'num_errors')


def configure_rig(graph: Graph, explicit: Iterable[tuple[str, str]] = ()) -> None:
    """A graph whose plant is the hardware bridge: its channel counts I/J/K are the
    controller's, and the controller and the identifier are adapted to the backend's buffering
    of d frames (:func:`actuator_driver.backends.buffer_delay_frames`, a lower bound of the
    rig's I/O delay; a device's converter latency on top is left to S_hat's taps) as
    :func:`anc_controller.rig_delay.rig_adaptation` says: the bulk delay ``s_hat_delay`` = d N
    of their model of the path, ``delay_compensation`` and the W step (docs/HARDWARE.md).
    Once per graph (``Graph.rig_adapted``: the step is scaled, and start_graph applies the
    overrides again).

    :param explicit: (node, parameter) pairs the user set (``--set``): those are kept.
    """
    from actuator_driver.backends import buffer_delay_frames
    from anc_controller.rig_delay import rig_adaptation
    plant = next((n for n in graph.nodes if n.name == 'plant'), None)
    if plant is None or plant.executable != 'bridge_node' or graph.rig_adapted:
        return
    graph.rig_adapted = True
    keep = set(explicit)
    bridge = effective_parameters(plant)
    controllers = [n for n in graph.nodes if n.executable == 'controller_node']
    if controllers:
        ctl = effective_parameters(controllers[0])
        for name in CHANNEL_COUNTS:
            if name in ctl and ('plant', name) not in keep:
                plant.parameters[name] = ctl[name]
    options = bridge.get('backend_options') or {}
    if isinstance(options, str):
        try:
            options = yaml.safe_load(options) or {}
        except yaml.YAMLError:
            options = {}  # the bridge refuses it with its own message
    frames = buffer_delay_frames(str(bridge.get('backend', 'loopback')),
                                 options if isinstance(options, dict) else {})
    frame = int(bridge.get('frame_size', 1))
    for node in graph.nodes:
        if node.executable == 'controller_node':
            changes = rig_adaptation(_controller_config(node), frames, frame)
        elif node.executable == 'identifier_node':
            changes = {'s_hat_delay': frames * frame}
        else:
            continue
        for name, value in changes.items():
            if (node.name, name) not in keep:
                node.parameters[name] = value


def _controller_config(spec: NodeSpec) -> Any:
    """The ControllerConfig a controller node will start with (its effective parameters; the
    defaults where one is missing or malformed: the node itself refuses a bad value)."""
    from anc_controller.fxlms import ControllerConfig
    fields = {f.name for f in dataclasses.fields(ControllerConfig)}
    values = {k: v for k, v in effective_parameters(spec).items() if k in fields}
    try:
        return ControllerConfig(**values)
    except (TypeError, ValueError):
        return ControllerConfig()


#: The nodes told ``free_running: true`` when the plant side is paced by a clock.
FREE_RUNNING_NODES = ('controller_node', 'identifier_node', 'driver_node')


def mark_free_running(graph: Graph) -> None:
    """A graph whose plant side is free-running (the hardware bridge, or the plant node with
    ``mode: free``): its controller, identifier and driver get ``free_running: true`` (their
    joins resync after a gap or a restart, docs/ARCHITECTURE.md), unless set explicitly; with
    the plant node, which publishes reference[k+1] with error[k], the controller also gets
    ``reference_leads: true``."""
    plant = next((n for n in graph.nodes if n.name == 'plant'), None)
    if plant is None or not (plant.executable == 'bridge_node'
                             or plant.parameters.get('mode') == 'free'):
        return
    for node in graph.nodes:
        if node.executable in FREE_RUNNING_NODES:
            node.parameters.setdefault('free_running', True)
        if node.executable == 'controller_node' and plant.executable == 'plant_node':
            node.parameters.setdefault('reference_leads', True)


#: The driver's watchdog timeout [s] of a graph swapped to hardware (see :func:`swap_plant`).
HARDWARE_WATCHDOG_S = 0.2


def apply_overrides(graph: Graph, sets: Iterable[str] = (), duration: float | None = None,
                    runs: Iterable[str] = (), plant: str = 'sim',
                    backend: str | None = None) -> None:
    """Apply the run config (``--run field=value``), ``--set node.param=value`` (value parsed
    as YAML) and ``--duration S``.

    :param graph: the graph, changed in place.
    :param sets: ``node.param=value`` strings (``*.param=value`` sets it on every node).
    :param duration: run length [s] given to the run-ending nodes as ``duration_s`` (for a
        graph with a run_config: the RunConfig's control time ``duration_s``).
    :param runs: ``field=value`` strings of RunConfig fields (graphs with a run_config).
    :param plant: 'sim', or 'hardware' for the bridge (:func:`swap_plant`; before ``sets``).
    :param backend: the bridge's backend (``--plant hardware`` only).
    :raises GraphError: for a malformed override or an unknown node.
    """
    if graph.run_config is not None:
        apply_run_config(graph, runs, duration)
        duration = None
    elif list(runs):
        raise GraphError(f'graph {graph.name!r} has no run_config: --run cannot be used')
    swap_plant(graph, plant, backend)
    explicit: set[tuple[str, str]] = set()
    for item in sets:
        key, sep, raw = item.partition('=')
        node, dot, pname = key.partition('.')
        if not (sep and dot and node and pname):
            raise GraphError(f'--set {item!r}: expected NODE.PARAM=VALUE, e.g. plant.frame_size=50')
        try:
            value = yaml.safe_load(raw) if raw.strip() else ''
        except yaml.YAMLError:
            value = raw
        targets = graph.nodes if node == '*' else [graph.node(node)]
        for spec in targets:
            spec.parameters[pname] = value
            explicit.add((spec.name, pname))
        if node == '*':
            explicit.add(('*', pname))  # (the nodes that do not declare it ignore it)
    graph.explicit |= explicit
    configure_rig(graph, graph.explicit)
    if duration is not None:
        if duration < 0:
            raise GraphError(f'--duration must be >= 0 s, got {duration}')
        for spec in graph.run_enders:
            spec.parameters['duration_s'] = float(duration)
    mark_free_running(graph)


# -- commands ----------------------------------------------------------------------------------
def resolve_executable(package: str, executable: str) -> Path:
    """The installed executable of a node, as ``ros2 run`` finds it.

    :raises GraphError: if the package is not in the ament index or the file is missing.
    """
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, ValueError) as err:
        raise GraphError(f'package {package!r} is not in the ament index ({err}); was the '
                         'workspace built and sourced (./avc setup)?') from None
    exe = Path(prefix) / 'lib' / package / executable
    if not exe.is_file() or not os.access(exe, os.X_OK):
        lib = Path(prefix) / 'lib' / package
        found = sorted(p.name for p in lib.iterdir()) if lib.is_dir() else []
        raise GraphError(f'no executable {executable!r} in package {package!r} ({exe}); '
                         f'it has: {", ".join(found) or "none"}')
    return exe


def format_value(value: Any) -> str:
    """A parameter value as rcl parses it after ``-p name:=`` (YAML, flow style).

    A mapping (not a ROS parameter type) becomes its YAML text, a string parameter, e.g. the
    plant's ``plant_options``.
    """
    if isinstance(value, dict):
        value = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
    text = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
    text = text.removesuffix('\n...')
    return text.removesuffix('...').strip()


def ros_parameters(spec: NodeSpec) -> dict[str, Any]:
    """The node's inline parameters as ROS parameter values (mappings become YAML strings)."""
    return {k: yaml.safe_dump(v, default_flow_style=True, width=10**6).strip()
            if isinstance(v, dict) else v for k, v in spec.parameters.items()}


def node_namespace(graph: Graph, spec: NodeSpec) -> str:
    """The node's namespace ('' for the root): its own if absolute, else under the graph's."""
    return _join_ns(graph.namespace, spec.namespace)


def node_command(spec: NodeSpec, graph_namespace: str = '') -> list[str]:
    """The full command line of one node (installed executable + ``--ros-args``)."""
    cmd = [str(resolve_executable(spec.package, spec.executable)), *spec.args, '--ros-args']
    for f in spec.params:
        cmd += ['--params-file', str(f)]
    for k, v in spec.parameters.items():
        cmd += ['-p', f'{k}:={format_value(v)}']
    for src, dst in spec.remap.items():
        cmd += ['-r', f'{src}:={dst}']
    ns = _join_ns(graph_namespace, spec.namespace)
    if ns:
        cmd += ['-r', f'__ns:={ns}']
    cmd += ['-r', f'__node:={spec.name}']
    return cmd


# -- processes ---------------------------------------------------------------------------------
@dataclasses.dataclass
class NodeProcess:
    """A started node process."""

    spec: NodeSpec
    cmd: list[str]
    log_path: Path
    popen: subprocess.Popen

    @property
    def returncode(self) -> int | None:
        """Exit status once it ended (negative: killed by that signal), else None."""
        return self.popen.poll()


def _status(rc: int) -> int:
    return 128 - rc if rc < 0 else rc


class GraphHandle:
    """A running graph: one process per node."""

    def __init__(self, graph: Graph, processes: list[NodeProcess], log_dir: Path,
                 domain_id: int, env: Mapping[str, str] | None = None,
                 prefixes: Mapping[str, Sequence[str]] | None = None, pin: bool = True) -> None:
        self.env = dict(env or os.environ)  # the nodes' environment (for restart)
        self.pin = pin  # apply the nodes' cpus (also on restart)
        self.prefixes = {k: list(v) for k, v in (prefixes or {}).items()}
        self.graph = graph
        self.processes = {p.spec.name: p for p in processes}
        self.log_dir = log_dir
        self.domain_id = domain_id
        self.result: int | None = None
        self.reason = ''
        self.killed: list[str] = []
        # the Fast DDS shared-memory files before the nodes started: what a SIGKILLed node
        # leaves behind is cleaned up after it (isolation.clean_after_kill)
        self._shm_before = shm_files()

    def poll(self) -> int | None:
        """Check the processes once; return the run's status once it ended, else None.

        The run ends when a run-ending node exits 0 (status 0), when any node exits with an
        error (its status) or when every node has exited.
        """
        if self.result is not None:
            return self.result
        enders = {n.name for n in self.graph.run_enders}
        ended = {name: p.returncode for name, p in self.processes.items()
                 if p.returncode is not None}
        failed = {n: rc for n, rc in ended.items() if rc != 0}
        if failed:
            name, rc = next(iter(failed.items()))
            self._end(_status(rc), f'node {name!r} failed with status {_status(rc)} (log: '
                      f'{self.processes[name].log_path})')
        elif any(ended.get(n) == 0 for n in enders):
            self._end(0, 'run complete')
        elif len(ended) == len(self.processes):
            self._end(0, 'every node exited')
        return self.result

    def _end(self, status: int, reason: str) -> None:
        self.result, self.reason = status, reason
        self._stop_all()

    def wait(self, timeout: float | None = None, interval: float = 0.05) -> int | None:
        """Wait for the run to end (see :meth:`poll`); the remaining nodes are stopped.

        :param timeout: wall time to wait [s] (None: forever).
        :return: the run's status, or None on timeout (the graph keeps running).
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                return None
            time.sleep(interval)
        return self.result

    def stop(self, reason: str = 'stopped') -> int:
        """Stop every node (SIGINT, SIGTERM, SIGKILL); return the run's status.

        A graph stopped before its end has status 130 unless a node failed first.
        """
        if self.poll() is None:
            self._stop_all()
            self.result, self.reason = EXIT_INTERRUPTED, reason
        return self.result

    def _stop_all(self) -> None:
        """Stop the remaining processes: SIGINT, then SIGTERM, then SIGKILL (bounded waits)."""
        alive = [p for p in self.processes.values() if p.returncode is None]
        for sig, wait in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), STOP_WAITS,
                             strict=True):
            for p in alive:
                if p.returncode is None:
                    with contextlib.suppress(ProcessLookupError):
                        p.popen.send_signal(sig)
                    if sig == signal.SIGKILL:
                        self.killed.append(p.spec.name)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.returncode is None for p in alive):
                time.sleep(0.02)
            alive = [p for p in alive if p.returncode is None]
            if not alive:
                break
        if self.killed:
            clean_after_kill(self._shm_before)

    def restart(self, name: str) -> NodeProcess:
        """Start node ``name`` again with its command, prefix and environment (fault injection:
        after it was killed); its log continues in the same file. The old process must have
        ended. :meth:`poll` must not run meanwhile (the dead node would end the run)."""
        old = self.processes[name]
        if old.returncode is None:
            raise GraphError(f'node {name!r} is still running')
        popen = _spawn(self.prefixes.get(name, []) + old.cmd, old.log_path, self.env,
                       mode='a', cpus=node_cpus(old.spec) if self.pin else None)
        self.processes[name] = NodeProcess(old.spec, old.cmd, old.log_path, popen)
        return self.processes[name]

    def returncodes(self) -> dict[str, int | None]:
        """Exit status of each node (None: still running)."""
        return {name: p.returncode for name, p in self.processes.items()}

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def node_cpus(spec: NodeSpec) -> set[int] | None:
    """The CPUs to pin ``spec``'s process to, or None (no ``cpus``, or fewer than 2 CPUs).

    Index i is the i-th CPU (modulo their number) of those this process may run on, so a
    description written for two cores means the same on a bigger machine or in a cpuset.

    Why the graphs pin: each lock-step frame crosses the four processes in series, and each
    node still publishes and returns after it has handed the frame on. Alternating the nodes
    of the critical path between two cores (plant 0, identifier 1, controller 0, driver 1)
    wakes each receiver on the core its sender is not busy on: measured here, +5 % frames/s
    for the FIR benchmark at N = 10 and 100 and +4 % for the gearbox (bench/graph_rtf.py).
    """
    if not spec.cpus or not hasattr(os, 'sched_getaffinity'):
        return None
    avail = sorted(os.sched_getaffinity(0))
    if len(avail) < 2:
        return None  # one CPU for everything: pinning could only serialise more
    return {avail[c % len(avail)] for c in spec.cpus}


def taskset_prefix(spec: NodeSpec) -> list[str]:
    """``taskset -c CPUS``, the shell form of :func:`node_cpus` (``--print``, ros2 launch), or
    [] when the node is not pinned."""
    cpus = node_cpus(spec)
    return ['taskset', '-c', ','.join(map(str, sorted(cpus)))] if cpus else []


def _spawn(cmd: list[str], log_path: Path, env: Mapping[str, str],
           mode: str = 'w', cpus: set[int] | None = None) -> subprocess.Popen:
    """Start one node process, stdout and stderr to ``log_path`` (its command line first);
    pin it to ``cpus`` (set before the interpreter has started any thread: they inherit it)."""
    with open(log_path, mode) as log:
        log.write('$ ' + ' '.join(cmd) + (f'   # cpus {sorted(cpus)}' if cpus else '') + '\n')
        log.flush()
        popen = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log,
                                 stderr=subprocess.STDOUT, env=dict(env), start_new_session=True)
    if cpus:
        with contextlib.suppress(OSError):  # (it already exited: its log says why)
            os.sched_setaffinity(popen.pid, cpus)
    return popen


def avc_root() -> Path:
    """The project folder of the logs (``$AVC_ROOT``, set by ./avc; else the working dir)."""
    return Path(os.environ.get('AVC_ROOT', '.'))


def default_log_dir(graph_name: str) -> Path:
    """``log/launch/<graph>-<date>-<time>-<pid>``: one folder per run, also for two launches
    started in the same second."""
    return (avc_root() / 'log' / 'launch'
            / f'{graph_name}-{time.strftime("%Y%m%d-%H%M%S")}-{os.getpid()}')


def default_domain_id() -> int:
    """ROS_DOMAIN_ID from the environment, else one derived from the pid (0-101)."""
    env = os.environ.get('ROS_DOMAIN_ID', '')
    return int(env) if env.isdigit() else os.getpid() % 102


def start_graph(description: str | Path | Mapping[str, Any] | Graph,
                domain_id: int | None = None, log_dir: str | Path | None = None,
                sets: Sequence[str] = (), duration: float | None = None,
                env: Mapping[str, str] | None = None, runs: Sequence[str] = (),
                prefixes: Mapping[str, Sequence[str]] | None = None,
                pin: bool = True) -> GraphHandle:
    """Start every node of a graph description as its own process.

    :param description: graph name, path, parsed mapping or :class:`Graph`.
    :param domain_id: ROS_DOMAIN_ID of the run (0-101; default: :func:`default_domain_id`).
    :param log_dir: directory for ``<node>.log`` and ``ros/`` (default: log/launch/<graph>-<t>).
    :param sets: ``node.param=value`` overrides.
    :param duration: run length [s] of the run-ending nodes (``duration_s``).
    :param env: extra environment variables for the nodes.
    :param runs: ``field=value`` RunConfig fields (graphs with a run_config).
    :param prefixes: node name -> command prefix, e.g. ``['ip', 'netns', 'exec', 'rig']`` to
        run it in a network namespace (the fault tests' two hosts).
    :param pin: apply the nodes' ``cpus`` (:func:`node_cpus`).
    :raises GraphError: before anything is started, for a bad description or executable.
    """
    graph = description if isinstance(description, Graph) else load_graph(description)
    apply_overrides(graph, sets, duration, runs)
    domain = default_domain_id() if domain_id is None else int(domain_id)
    if not 0 <= domain <= 101:
        raise GraphError(f'domain id must be in 0..101 (Fast DDS ports), got {domain}')
    commands = [(spec, node_command(spec, graph.namespace)) for spec in graph.nodes]
    log_dir = Path(log_dir) if log_dir is not None else default_log_dir(graph.name)
    (log_dir / 'ros').mkdir(parents=True, exist_ok=True)
    child_env = dict(os.environ)
    child_env.update({'ROS_DOMAIN_ID': str(domain), 'ROS_LOG_DIR': str(log_dir / 'ros'),
                      'ROS_AUTOMATIC_DISCOVERY_RANGE':
                          os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
                      'PYTHONUNBUFFERED': '1', 'RCUTILS_COLORIZED_OUTPUT': '0',
                      SUMMARY_ENV: str(log_dir / 'summary')})
    child_env.update(env or {})
    processes: list[NodeProcess] = []
    handle = GraphHandle(graph, processes, log_dir, domain, child_env, prefixes, pin)
    try:
        for spec, cmd in commands:
            log_path = log_dir / f'{spec.name}.log'
            popen = _spawn(handle.prefixes.get(spec.name, []) + cmd, log_path, child_env,
                           cpus=node_cpus(spec) if pin else None)
            processes.append(NodeProcess(spec, cmd, log_path, popen))
            handle.processes[spec.name] = processes[-1]
    except OSError as err:
        handle.stop()
        raise GraphError(f'cannot start node {spec.name!r}: {err}') from None
    return handle


class StatusLine:
    """One line every ``every_s`` while a launch runs, from the plant side's status file
    (avc_common.node_base.AvcNode.write_status): simulated time, real-time factor since the
    last line, attenuation over the last monitor window (all error sensors, positive =
    reduced), missed frames."""

    def __init__(self, folder: Path, every_s: float) -> None:
        self.folder, self.every_s = folder, every_s
        self._next = time.monotonic() + every_s
        self._last: tuple[float, float] | None = None  # (sim_s, wall_s)

    def poll(self) -> None:
        """Print the line when it is due (and the plant side has written a status)."""
        now = time.monotonic()
        if self.every_s <= 0 or now < self._next:
            return
        self._next = now + self.every_s
        import json
        for path in sorted(self.folder.glob('*.status.json')):
            try:
                st = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            sim, wall = float(st.get('sim_s', 0.0)), float(st.get('wall_s', now))
            rtf = ''
            if self._last is not None and wall > self._last[1]:
                rtf = f', real-time factor {(sim - self._last[0]) / (wall - self._last[1]):.2f}'
            self._last = (sim, wall)
            att = st.get('attenuation_db')
            att_text = 'n/a' if att is None else f'{att:.1f} dB'
            say(f'status: {sim:.2f} s simulated{rtf}, attenuation {att_text} (last monitor '
                f'window, positive = reduced), missed frames {st.get("missed_frames", 0)}')
            return


def report_run(handle: GraphHandle, node_status: int) -> int:
    """Print the run's result from the nodes' summaries (avc_bringup.run_summary) and return
    the launch's exit status: ``node_status`` if a node failed, else the summary's verdict."""
    from avc_bringup import run_summary
    names = [spec.name for spec in handle.graph.nodes]
    controllers = [spec.name for spec in handle.graph.nodes
                   if spec.executable == 'controller_node']
    summary = run_summary.read_summary(handle.log_dir / 'summary', names, controllers)
    for line in run_summary.format_summary(summary):
        say(line)
    status, reason = run_summary.exit_status(summary, node_status)
    if not node_status:  # (a failed node's reason is the handle's own)
        handle.reason = reason
    return status


# -- command line ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='avc launch', description='Start a graph description as '
                                'separate ROS 2 processes (one per node).')
    p.add_argument('graph', nargs='?', help='graph name in config/graphs/ or a YAML path')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID, 0-101 (default: $ROS_DOMAIN_ID or from the pid)')
    p.add_argument('--duration', type=float, default=None,
                   help='run length [s] (duration_s of the plant); 0 runs until Ctrl-C')
    p.add_argument('--set', dest='sets', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='parameter override (repeatable); NODE may be * for every node')
    p.add_argument('--run', dest='runs', action='append', default=[], metavar='FIELD=VALUE',
                   help='RunConfig field of a graph with a run_config (fir-benchmark, gearbox), '
                   'e.g. '
                   'method=eriksson, frame=10, seed=3, preid_s=0.5: the nodes then get the '
                   'parameters ./avc simulate uses (repeatable; --set applies after)')
    p.add_argument('--plant', choices=('sim', 'hardware'), default='sim',
                   help='hardware: the node plant runs the hardware bridge (actuator_driver) '
                   'instead of the simulation, free-running; see docs/HARDWARE.md')
    p.add_argument('--backend', default=None, metavar='NAME',
                   help='the bridge backend with --plant hardware: loopback, portaudio, nidaqmx')
    p.add_argument('--log-dir', default=None, help='directory for the per-node log files')
    p.add_argument('--status-every', type=float, default=5.0, metavar='S',
                   help='print a status line (simulated time, real-time factor, attenuation, '
                   'missed frames) every S seconds of wall time; 0: none')
    p.add_argument('--timeout', type=float, default=None,
                   help='wall-clock limit [s]: stop the graph and fail when it is exceeded')
    p.add_argument('--record', nargs='?', const='', default=None, metavar='NAME',
                   help='record every topic, /clock, /diagnostics and the run parameters to '
                   'bags/NAME/ (default NAME: GRAPH-<time>); see avc_bringup.bag_cli')
    p.add_argument('--no-pin', action='store_true',
                   help="ignore the nodes' cpus (CPU affinity) of the graph description")
    p.add_argument('--print', dest='print_only', action='store_true',
                   help='print the node commands and exit')
    p.add_argument('--list', action='store_true', help='list the available graphs')
    return p


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return ''.join(path.read_text(errors='replace').splitlines(True)[-lines:])
    except OSError:
        return ''


def say(text: str) -> None:
    """Print a launcher message on stderr."""
    print(f'[launch] {text}', file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """``./avc launch``: start the graph, wait for its end, stop everything; return the status."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.list or not args.graph:
        print('\n'.join(list_graphs()) or '(no graphs)')
        return 0 if args.list else 2
    recording = None
    try:
        graph = load_graph(args.graph)
        apply_overrides(graph, args.sets, args.duration, args.runs, args.plant, args.backend)
        from avc_bringup.param_check import check_graph
        problems = check_graph(graph, graph.explicit)
        if problems:
            for line in problems:
                say(f'error: {line}')
            say(f'nothing started: {len(problems)} bad parameter(s)')
            return 2
        if args.print_only:
            for spec in graph.nodes:
                pin = [] if args.no_pin else taskset_prefix(spec)
                print(' '.join(pin + node_command(spec, graph.namespace)))
            return 0
        domain = default_domain_id() if args.domain_id is None else args.domain_id
        if args.record is not None:  # hook: avc_bringup.bag_cli starts the recorder process
            from avc_bringup import bag_cli
            log_dir = Path(args.log_dir) if args.log_dir else default_log_dir(graph.name)
            args.log_dir = str(log_dir)
            recording = bag_cli.start_recording(
                graph, args.record or None, domain, log_dir,
                bag_cli.run_fields_for(args.graph, args.runs, args.duration))
            if not recording.wait_ready():
                raise GraphError(f'the recorder did not start (log: {recording.log_path})')
            say(f'recording to {recording.bag}')
        handle = start_graph(graph, domain, args.log_dir, pin=not args.no_pin)
    except (GraphError, FileExistsError) as err:
        if recording is not None:
            recording.stop()
        say(f'error: {err}')
        return 2
    say(f'graph {graph.name!r}: {len(handle.processes)} nodes, ROS_DOMAIN_ID={handle.domain_id}, '
        f'logs in {handle.log_dir}')
    # where `./avc bag record` and others in a second terminal find this graph
    with contextlib.suppress(OSError):  # a read-only log folder: nothing to attach to
        running.register(avc_root(), running.RunningGraph(
            pid=os.getpid(), graph=graph.name, domain_id=handle.domain_id,
            log_dir=str(handle.log_dir), namespace=graph.namespace, started=time.time()))
    stop_requested: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop_requested.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    status_line = StatusLine(handle.log_dir / 'summary', args.status_every)
    try:
        while handle.poll() is None:
            status_line.poll()
            if stop_requested:
                say('stopping (signal)')
                handle.stop('interrupted')
                break
            if args.timeout is not None and time.monotonic() - t0 > args.timeout:
                say(f'error: wall-clock timeout of {args.timeout} s exceeded; stopping')
                handle.stop('timeout')
                handle.result = 124
                break
            time.sleep(0.05)
    finally:
        running.unregister(avc_root())
        for s, h in old.items():
            signal.signal(s, h)
        if recording is not None:
            say(f'recorder: exit {recording.stop()}, bag {recording.bag}')
    status = handle.result if handle.result is not None else 1
    for name, rc in handle.returncodes().items():
        say(f'  {name}: exit {rc}' + (' (killed)' if name in handle.killed else ''))
    until_stopped = args.duration == 0 and stop_requested
    node_status = 0 if until_stopped and status == EXIT_INTERRUPTED else status
    if node_status != EXIT_INTERRUPTED:
        status = report_run(handle, node_status)
    say(f'{handle.reason}; status {status} after {time.monotonic() - t0:.1f} s')
    if status not in (0, EXIT_INTERRUPTED):
        for p in handle.processes.values():
            if p.returncode not in (0, None, -signal.SIGINT):
                say(f'last lines of {p.log_path}:\n{_tail(p.log_path)}')
    return status
