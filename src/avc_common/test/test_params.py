"""ROS parameters from config dataclasses: descriptors, start-up overrides, run-time refusals."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from avc_common.config import ConfigError, param
from avc_common.params import ConfigParameters


@dataclass
class Cfg:
    frame_size: int = param(100, 'samples per frame N', lo=1, hi=1000, read_only=True)
    gain: float = param(0.5, 'gain [1]', lo=0.0, hi=2.0)
    noise: float = param(0.0, 'noise std [m/s^2]', lo=0.0)
    mode: str = param('lockstep', 'pacing', choices=('lockstep', 'free'))
    enable: bool = param(True, 'on/off')


@pytest.fixture
def make_node():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    nodes = []

    def make(**overrides) -> Node:
        node = Node('params_test', context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def test_defaults_and_descriptors(make_node) -> None:
    node = make_node()
    cfg = ConfigParameters(node, Cfg).config
    assert cfg == Cfg()
    d = node.describe_parameter('frame_size')
    assert d.read_only
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == (1, 1000)
    assert 'samples per frame' in d.description
    assert node.describe_parameter('gain').floating_point_range[0].to_value == 2.0
    assert "'lockstep'" in node.describe_parameter('mode').additional_constraints


def test_start_up_overrides(make_node) -> None:
    node = make_node(gain=1, mode='free', enable=False)  # an int for a float is taken
    cfg = ConfigParameters(node, Cfg()).config
    assert cfg.gain == 1.0 and isinstance(cfg.gain, float)
    assert node.get_parameter('gain').value == 1.0
    assert (cfg.mode, cfg.enable) == ('free', False)


@pytest.mark.parametrize('overrides, words', [
    ({'frame_size': 0}, ["'frame_size'", '[1, 1000]']),
    ({'noise': -1.0}, ["'noise'", '[0.0, inf]']),
    ({'mode': 'fast'}, ["'mode'", "'lockstep', 'free'"]),
    ({'frame_size': 'big'}, ["'frame_size'", 'integer']),
    ({'gain': 'x'}, ["'gain'", 'number']),
])
def test_bad_start_up_values_refused_node_runs(make_node, overrides, words) -> None:
    node = make_node(**overrides)
    params = ConfigParameters(node, Cfg)
    assert params.config == Cfg()          # the defaults are used
    assert len(params.refused_at_start) == 1
    for w in words:
        assert w in params.refused_at_start[0]


def test_strict_raises_config_error(make_node) -> None:
    msg = r"'frame_size' = 0 is outside the allowed range \[1, 1000\]"
    with pytest.raises(ConfigError, match=msg):
        ConfigParameters(make_node(frame_size=0), Cfg, strict=True)


def test_run_time_changes(make_node) -> None:
    node = make_node()
    changes = []
    params = ConfigParameters(node, Cfg, on_change=lambda n, v: changes.append((n, v)))
    cfg = params.config
    ok, = node.set_parameters([Parameter('gain', value=1.5)])
    assert ok.successful and cfg.gain == 1.5 and changes == [('gain', 1.5)]
    ok, = node.set_parameters([Parameter('gain', value=2)])  # int for a float
    assert ok.successful and cfg.gain == 2.0


@pytest.mark.parametrize('name, value, words', [
    ('gain', 3.0, ['gain', '2.0']),
    ('noise', -1.0, ["'noise'", '[0.0, inf]']),
    ('mode', 'fast', ["'mode'", "'lockstep', 'free'"]),
    ('frame_size', 10, ['read-only', 'frame_size']),
])
def test_run_time_refusals_keep_values(make_node, name, value, words) -> None:
    node = make_node()
    cfg = ConfigParameters(node, Cfg).config
    res, = node.set_parameters([Parameter(name, value=value)])
    assert not res.successful
    for w in words:
        assert w in res.reason
    assert cfg == Cfg()


def test_prefix(make_node) -> None:
    node = make_node(**{'core.gain': 0.25})
    cfg = ConfigParameters(node, Cfg, prefix='core.').config
    assert cfg.gain == 0.25 and node.has_parameter('core.mode')
