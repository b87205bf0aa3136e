"""The node parameters of a lock-step graph run from a :class:`~avc_bringup.pipeline.RunConfig`.

The in-process pipeline (``./avc simulate``) and the 4-process graph (``./avc launch
fir-benchmark``) run the same cores; to give bit-identical signals they must get the same core
parameters. :func:`node_parameters` derives every node's parameters from the RunConfig's own
``plant_config()``, ``controller_config()``, ``identifier_config()`` and ``seeds()`` (the
pipeline's single source), so nothing is written twice::

    params = node_parameters(run)          # {'plant': {...}, 'controller': {...}, ...}
    sets = launcher_sets(run)              # ['plant.frame_size=100', ...] for ./avc launch --set
    graph = graph_for_run(run)             # the fir-benchmark Graph with them applied

Mapping (DESIGN.md §4):

* plant: the node-level FIR options (fs, tone_hz, amplitude, noise stds) as parameters, every
  other FirBenchmarkConfig field that differs from its default, and the plant seed (a uint64,
  wider than a ROS integer parameter) in ``plant_options``; ``duration_s`` covers
  pre-identification + control (gearbox: the pipeline's plant options with the disturbance
  twin, the actuator gain change of ``change``/``change_at_s`` as ``actuator_gain_steps``,
  and the seed); ``speed_steps`` (times from the start of control) become the plant's
  ``speed_steps`` parameter, in simulated time from sample 0 (pre-identification included) and
  on the same sample as the pipeline's;
* controller: every ControllerConfig field (``adapt_after`` = the pre-identification samples),
  ``s_hat_taps``; for 'fxlms-true-s' ``fixed_s_hat`` = the plant's true S (the controller then
  ignores the identifier's estimate, as the pipeline does);
* identifier: every IdentifierConfig field (``preid_samples``, probe seed);
* driver: every DriveConfig field (the pipeline uses the defaults).

``extra_subscribers`` raises every lock-step wait count by that many (a tap or a recorder that
subscribes every topic): the nodes start only once it is matched, so it misses no frame.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import yaml

from actuator_driver.drive import DriveConfig
from avc_bringup.pipeline import RunConfig, build_cores
from gear_plant_sim.fir_benchmark import FirBenchmarkConfig

#: FirBenchmarkConfig fields that are plant-node parameters of their own (plant_node.FIR_OPTIONS).
PLANT_NODE_FIELDS = ('fs', 'tone_hz', 'amplitude', 'ref_noise_std', 'meas_noise_std')
#: The graph description the RunConfig parameters apply to.
GRAPHS = {'fir-benchmark': 'fir-benchmark', 'gearbox': 'gearbox'}


class GraphParamsError(ValueError):
    """A RunConfig the lock-step graph cannot run as given."""


def _plain(value: Any) -> Any:
    """numpy arrays and scalars, tuples -> plain Python (YAML-safe, exact float repr)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return a is not None and b is not None and np.array_equal(np.asarray(a), np.asarray(b))
    return a == b


def _ros_fields(config: Any) -> dict[str, Any]:
    """The fields of a core config that are ROS parameters (they carry a description)."""
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)
            if 'description' in f.metadata}


def total_samples(run: RunConfig) -> int:
    """Samples of pre-identification + control."""
    return run.preid_samples + run.control_samples


def whole_frames(run: RunConfig) -> RunConfig:
    """``run`` with duration_s rounded up so that pre-identification + control is whole
    frames (the graph runs whole frames only)."""
    total = run.preid_samples + run.control_samples
    frames = -(-total // run.frame)
    ctl = frames * run.frame - run.preid_samples
    return dataclasses.replace(run, duration_s=ctl / run.fs) if ctl != run.control_samples \
        else run


def check_run(run: RunConfig) -> None:
    """Raise GraphParamsError if the graph cannot run ``run`` frame for frame like the pipeline.

    The graph has whole frames only; the pipeline's last frame may be partial.
    """
    run.validate()
    if run.plant not in GRAPHS:
        raise GraphParamsError(f'no graph for plant {run.plant!r}; one of {", ".join(GRAPHS)}')
    if run.frame > 1000:
        raise GraphParamsError(f'frame must be <= 1000 samples in the graph, got {run.frame}')
    if run.speed_steps and run.plant != 'gearbox':
        raise GraphParamsError(f'speed_steps need a plant with a shaft speed (gearbox), not '
                               f'{run.plant!r}')
    if run.io_delay_frames:
        raise GraphParamsError(
            f'io_delay_frames = {run.io_delay_frames}: the lock-step plant node applies the drive '
            'of frame k during frame k; an I/O delay is a rig\'s (--plant hardware: the '
            'controller and identifier model its backend\'s buffering)')
    total = total_samples(run)
    if total % run.frame:
        raise GraphParamsError(
            f'pre-identification + control = {total} samples is not a whole number of frames '
            f'of {run.frame}; choose duration_s and preid_s so that it is')


def plant_options(run: RunConfig) -> dict[str, Any]:
    """The plant's ``plant_options`` mapping: non-default FirBenchmarkConfig fields + seed
    (gearbox: the pipeline's options, with the disturbance twin and the gain change, + seed)."""
    if run.plant == 'gearbox':
        return _plain({**run.gearbox_plant_options(), 'seed': run.seeds()[0]})
    cfg, default = run.plant_config(), FirBenchmarkConfig()
    opts: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        if f.name in PLANT_NODE_FIELDS:
            continue
        value = getattr(cfg, f.name)
        if f.name == 'seed' or not _same(value, getattr(default, f.name)):
            opts[f.name] = _plain(value)
    return opts


def speed_steps_text(run: RunConfig) -> str:
    """The plant node's ``speed_steps``: [[time_s, rpm], ...] from sample 0 of the run, each time
    (n_pre + round(t fs)) / fs, so the node's round(time_s fs) is the pipeline's step sample."""
    steps = [[(run.preid_samples + round(t * run.fs)) / run.fs, float(rpm)]
             for t, rpm in run.speed_steps]
    return yaml.safe_dump(steps, default_flow_style=True, width=10**9).strip() if steps else ''


def node_parameters(run: RunConfig, extra_subscribers: int = 0) -> dict[str, dict[str, Any]]:
    """Every node's parameters for ``run`` (inline values: they override the params files).

    :param run: the run (validated; see :func:`check_run`).
    :param extra_subscribers: further subscribers of every lock-step topic to wait for.
    :raises GraphParamsError: for a run the graph cannot reproduce.
    """
    check_run(run)
    cores = build_cores(run)
    plant = cores.plant
    i, j, k = plant.num_references, plant.num_actuators, plant.num_errors
    common = {'frame_size': run.frame, 'fs': float(run.fs)}
    x = int(extra_subscribers)
    out: dict[str, dict[str, Any]] = {}
    out['plant'] = {
        **common, 'plant': run.plant, 'mode': 'lockstep',
        'duration_s': total_samples(run) / run.fs,
        'plant_options': plant_options(run),
        'reference_subscribers': 1 + x, 'error_subscribers': 1 + x,
        'disturbance_subscribers': x, 'drive_publishers': 1}
    if run.speed_steps:
        out['plant']['speed_steps'] = speed_steps_text(run)
    ctl = {**common, 'num_references': i, 'num_actuators': j, 'num_errors': k,
           's_hat_taps': run.taps, 'control_subscribers': 2 + x,
           **_ros_fields(run.controller_config())}
    if run.method == 'fxlms-true-s':
        ctl['fixed_s_hat'] = fixed_s_hat_text(cores.s_true)
    if run.plant == 'fir-benchmark':
        pcfg = run.plant_config()
        out['plant'].update({name: float(getattr(pcfg, name)) for name in PLANT_NODE_FIELDS})
    out['controller'] = ctl
    out['identifier'] = {**common, 'num_actuators': j, 'num_errors': k,
                         'probe_subscribers': 1 + x, 'error_w_subscribers': 1 + x,
                         'estimate_subscribers': 1 + x,
                         **_ros_fields(run.identifier_config())}
    out['driver'] = {**common, 'num_actuators': j, 'num_errors': k, 'drive_subscribers': 1 + x,
                     **_ros_fields(DriveConfig())}
    return out


def fixed_s_hat_text(s: np.ndarray) -> str:
    """A (K, J, L) estimate as the controller's ``fixed_s_hat`` text (YAML, exact floats)."""
    s = np.asarray(s, dtype=float)
    return yaml.safe_dump({'shape': list(s.shape), 'taps': s.ravel().tolist()},
                          default_flow_style=True, width=10**9).strip()


def launcher_sets(run: RunConfig, extra_subscribers: int = 0) -> list[str]:
    """:func:`node_parameters` as ``NODE.PARAM=VALUE`` strings (``./avc launch --set``)."""
    from avc_bringup.launcher import format_value
    return [f'{node}.{name}={format_value(value)}'
            for node, params in node_parameters(run, extra_subscribers).items()
            for name, value in params.items()]


def graph_for_run(run: RunConfig, extra_subscribers: int = 0, graph: str | None = None):
    """The graph description of ``run``'s plant with :func:`node_parameters` applied.

    :return: an :class:`avc_bringup.launcher.Graph`, ready for ``start_graph``.
    """
    from avc_bringup.launcher import load_graph
    g = load_graph(graph or GRAPHS[run.plant])
    for node, params in node_parameters(run, extra_subscribers).items():
        g.node(node).parameters.update(params)
    g.run_config = None  # the parameters above replace the description's own run config
    return g


__all__ = ['GraphParamsError', 'check_run', 'fixed_s_hat_text', 'graph_for_run', 'launcher_sets',
           'node_parameters', 'plant_options', 'speed_steps_text', 'total_samples', 'whole_frames']
