"""GearboxPlant ``actuator_gain_steps`` (issue 7): a change of the GMAs' force constant at an
exact sample, frame-partition invariant, linear in the force, reflected in ``secondary_path``,
restarted by ``reset``, refused when malformed; and its way through RunConfig and the plant
node's parameters (the graph gets the pipeline's schedule)."""

from __future__ import annotations

import numpy as np
import pytest

from gear_plant_sim.factory import make_plant
from gear_plant_sim.gearbox import GearboxPlant

STEPS = ((1234, 0.3), (2000, (3.0, -1.0)))


def _run(parts: list[int], u: np.ndarray, steps=STEPS, **kw) -> tuple[np.ndarray, GearboxPlant]:
    plant = GearboxPlant(seed=1, noise_std=0.002, track_disturbance=True,
                         actuator_gain_steps=steps, **kw)
    out, a = [], 0
    for m in parts:
        plant.reference(m)
        out.append(plant.step(u[a:a + m]).error)
        a += m
    return np.concatenate(out), plant


@pytest.fixture(scope='module')
def drive() -> np.ndarray:
    return 20.0 * np.random.default_rng(0).standard_normal((2600, 2))


def test_partition_invariant_and_exact_sample(drive) -> None:
    """Steps inside frames and on frame boundaries give the same samples bit for bit."""
    e1, p1 = _run([150] * 17 + [50], drive)
    e2, _ = _run([7, 1, 1000, 226, 766, 600], drive)  # boundaries at 1234 and 2000
    e3, _ = _run([1233, 1, 1, 1365], drive)
    np.testing.assert_array_equal(e1, e2)
    np.testing.assert_array_equal(e1, e3)
    e0, _ = _run([2600], drive, steps=())
    # the error at sample i depends on the force up to i - 1 (strictly proper plant)
    np.testing.assert_array_equal(e0[:1235], e1[:1235])
    assert not np.array_equal(e0[1235:1240], e1[1235:1240])
    np.testing.assert_array_equal(p1.actuator_gain, [3.0, -1.0])


def test_gain_is_a_factor_on_the_force() -> None:
    """gain g on sat(u) == the command g u while unsaturated (exactly: both multiply by g);
    the commanded current and its limit are the command's."""
    u = np.random.default_rng(1).standard_normal((400, 2))
    a = GearboxPlant(track_disturbance=True, actuator_gain_steps=((0, (2.0, -0.5)),))
    b = GearboxPlant(track_disturbance=True)
    a.reference(400)
    b.reference(400)
    fa, fb = a.step(u), b.step(u * np.array([2.0, -0.5]))
    np.testing.assert_array_equal(fa.error, fb.error)
    np.testing.assert_array_equal(fa.disturbance, fb.disturbance)
    np.testing.assert_allclose(fa.extras['current'], u / a.params.current_gain)
    c = GearboxPlant(actuator_gain_steps=((0, 3.0),))
    c.reference(10)
    sat = c.step(np.full((10, 2), 500.0))  # the current at its 200 N limit, the force x 3
    np.testing.assert_allclose(sat.extras['current'], 200.0 / c.params.current_gain)


def test_secondary_path_reset_and_schedule(drive) -> None:
    e1, plant = _run([2600], drive)
    s0 = GearboxPlant().secondary_path(16)
    np.testing.assert_array_equal(plant.secondary_path(16), s0 * np.array([[[3.0], [-1.0]]]))
    np.testing.assert_array_equal(plant.secondary_path(16, at_sample=1500), 0.3 * s0)
    np.testing.assert_array_equal(plant.secondary_path(16, at_sample=1233), s0)
    assert plant.actuator_gain_steps == ((1234, (0.3, 0.3)), (2000, (3.0, -1.0)))
    plant.reset()
    np.testing.assert_array_equal(plant.actuator_gain, [1.0, 1.0])
    out = []
    for a in range(0, 2600, 650):
        plant.reference(650)
        out.append(plant.step(drive[a:a + 650]).error)
    np.testing.assert_array_equal(np.concatenate(out), e1)


@pytest.mark.parametrize('steps', [((-1, 2.0),), ((10, float('nan')),), ((10.5, 2.0),),
                                   ((10,),), ((10, (1.0, 2.0, 3.0)),)])
def test_bad_schedules_are_refused(steps) -> None:
    with pytest.raises(ValueError):
        GearboxPlant(actuator_gain_steps=steps)


def test_run_config_and_node_parameters_carry_the_change() -> None:
    from avc_bringup.graph_params import node_parameters
    from avc_bringup.pipeline import RunConfig
    from avc_bringup.presets import gearbox_three_orders_config

    run = gearbox_three_orders_config(duration_s=2.0, change_at_s=0.5, change='gain0.3')
    assert run.change_sample == 15000  # 1 s of pre-identification first
    opts = node_parameters(run)['plant']['plant_options']
    assert opts['actuator_gain_steps'] == [[15000, 0.3]]
    # the plant node builds its core from these options (PlantNode._plant_options + factory)
    plant = make_plant('gearbox', **{**opts, 'fs': 10000.0})
    assert plant.actuator_gain_steps == ((15000, (0.3, 0.3)),)
    assert run.gearbox_plant_options()['actuator_gain_steps'] == ((15000, 0.3),)
    flip = gearbox_three_orders_config(change_at_s=0.5, change='sign-flip').gearbox_plant_options()
    assert flip['actuator_gain_steps'] == ((15000, -1.0),)
    with pytest.raises(ValueError, match="'delay6' is not supported on the gearbox"):
        gearbox_three_orders_config(change_at_s=0.5, change='delay6').validate()
    with pytest.raises(ValueError, match='either'):
        gearbox_three_orders_config(change_at_s=0.5, change='gain3',
                           plant_options={'actuator_gain_steps': [[1, 2.0]]}).validate()
    RunConfig(change_at_s=0.5, change='delay6').validate()  # the FIR benchmark has it
