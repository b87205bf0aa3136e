"""The 4-process lock-step graph gives the in-process pipeline's signals, bit for bit."""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from avc_bringup import pipeline
from avc_bringup.graph_params import launcher_sets, node_parameters
from avc_bringup.graph_run import run_graph, same_signals
from avc_bringup.launcher import GraphError, load_graph
from avc_bringup.pipeline import RunConfig

FIELDS = ('x', 'e', 'd', 'e_w', 'y', 'v', 'u', 's_hat')


def core_sources_stamp() -> list[float]:
    """mtimes of the core sources (the nodes import them when they start, this process once)."""
    import importlib
    mods = ('anc_controller.fxlms', 'secondary_path_id.identifier', 'avc_common.supervisor',
            'avc_common.fir', 'gear_plant_sim.fir_benchmark', 'actuator_driver.drive')
    out = []
    for name in mods:
        with contextlib.suppress(ImportError):
            out.append(Path(importlib.import_module(name).__file__).stat().st_mtime)
    return out


#: the core sources as this process imported them (the nodes import them when they start)
STAMP_AT_IMPORT = core_sources_stamp()


def compare(run: RunConfig, domain: int, tmp_path) -> None:
    graph = run_graph(run, domain_id=domain, log_dir=tmp_path / 'logs', timeout=120)
    ref = pipeline.run(run, progress=False)
    if core_sources_stamp() != STAMP_AT_IMPORT:
        pytest.skip('a core source changed since this process imported it (a concurrent edit): '
                    'the nodes and the pipeline may run different code')
    assert graph.status == 0
    frames = (run.preid_samples + run.control_samples) // run.frame
    assert all(graph.counts[t] >= frames for t in graph.counts if t != 'spid/estimate')
    assert len(graph.e) == run.control_samples
    same = same_signals(graph, ref, FIELDS)
    assert all(same.values()), same
    np.testing.assert_array_equal(graph.s_true, ref.s_true)
    assert graph.summary()['attenuation_db'] == ref.summary()['attenuation_db']
    print(f'\n{run.method} N = {run.frame}: bit-identical {sorted(same)}; graph steady RTF '
          f'{graph.real_time_factor}, round trip p50/p99 {graph.round_trip_ms} ms')


@pytest.mark.timeout(180)
@pytest.mark.parametrize(('frame', 'method'), [(10, 'modified'), (100, 'modified'),
                                               (10, 'eriksson'), (100, 'fxlms-true-s')])
def test_graph_equals_pipeline(frame, method, ros_env, tmp_path) -> None:
    run = RunConfig(frame=frame, method=method, duration_s=0.5, seed=11)
    compare(run, int(ros_env['ROS_DOMAIN_ID']), tmp_path)


@pytest.mark.timeout(180)
def test_graph_equals_pipeline_with_preid_and_noise(ros_env, tmp_path) -> None:
    # pre-identification (adapt_after / preid_samples), measurement noise (plant seed), a path
    # change (plant_options arrays), another seed
    run = RunConfig(frame=50, method='modified', duration_s=0.4, preid_s=0.1, seed=5,
                    meas_noise_std=0.01, change_at_s=0.2, change='gain3')
    compare(run, int(ros_env['ROS_DOMAIN_ID']), tmp_path)


def test_node_parameters_are_the_pipeline_configs() -> None:
    run = RunConfig(frame=20, method='eriksson', seed=9, preid_s=0.1, mu_w=0.02)
    params = node_parameters(run)
    ctl, ident = run.controller_config(), run.identifier_config()
    for f in dataclasses.fields(ctl):
        if 'description' in f.metadata:
            assert params['controller'][f.name] == getattr(ctl, f.name), f.name
    for f in dataclasses.fields(ident):
        if 'description' in f.metadata:
            assert params['identifier'][f.name] == getattr(ident, f.name), f.name
    assert params['controller']['adapt_after'] == params['identifier']['preid_samples'] == 1000
    assert params['plant']['plant_options']['seed'] == run.seeds()[0]
    assert params['plant']['duration_s'] == pytest.approx(1.1)
    assert 'fixed_s_hat' not in params['controller']
    true_s = node_parameters(dataclasses.replace(run, method='fxlms-true-s'))['controller']
    assert true_s['fixed_s_hat'].startswith('{shape: [1, 1, 32]')
    assert all(p['frame_size'] == 20 for p in params.values())
    with pytest.raises(ValueError, match='whole number of frames'):
        node_parameters(RunConfig(frame=30, duration_s=0.5))


def test_fir_benchmark_graph_uses_the_pipeline_defaults() -> None:
    from avc_bringup.launcher import apply_overrides
    graph = load_graph('fir-benchmark')
    apply_overrides(graph, runs=['method=eriksson', 'seed=4'], duration=0.3)
    want = node_parameters(RunConfig(frame=100, method='eriksson', seed=4, duration_s=0.3))
    for node, params in want.items():
        got = graph.node(node).parameters
        assert {k: got[k] for k in params} == params, node
    assert launcher_sets(RunConfig(frame=100))[0] == 'plant.frame_size=100'
    with pytest.raises(GraphError, match='no run_config'):
        apply_overrides(load_graph('plant-only'), runs=['seed=1'])
    with pytest.raises(GraphError, match=r"unknown field\(s\) \['bogus'\]"):
        apply_overrides(load_graph('fir-benchmark'), runs=['bogus=1'])
    # a duration that is not whole frames is rounded up (and said), as the demo does
    graph = load_graph('fir-benchmark')
    apply_overrides(graph, runs=['frame=3'], duration=0.5)
    assert graph.node('plant').parameters['duration_s'] == pytest.approx(1667 * 3 / 10_000)
    with pytest.raises(GraphError, match='--duration must be > 0 s'):
        apply_overrides(load_graph('fir-benchmark'), duration=-1.0)
