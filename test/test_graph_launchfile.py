"""avc.launch.py builds the same nodes as the launcher (run with stand-ins for launch/launch_ros,
which are not on PyPI: the file is only executed for real by ``ros2 launch`` on a full install).
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

LAUNCH_FILE = Path(__file__).resolve().parents[1] / 'src/avc_bringup/launch/avc.launch.py'


class Recorder:
    """Stand-in for every launch action: keeps its arguments."""

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


def stub_modules(monkeypatch, values: dict[str, str]) -> None:
    class LaunchConfiguration(Recorder):
        def perform(self, context) -> str:
            return values[self.args[0]]

    names = {'launch': ['LaunchDescription'],
             'launch.actions': ['DeclareLaunchArgument', 'EmitEvent', 'OpaqueFunction',
                                'RegisterEventHandler'],
             'launch.event_handlers': ['OnProcessExit'], 'launch.events': ['Shutdown'],
             'launch.substitutions': [], 'launch_ros': [], 'launch_ros.actions': ['Node']}
    for mod, classes in names.items():
        m = types.ModuleType(mod)
        for c in classes:
            setattr(m, c, type(c, (Recorder,), {}))
        monkeypatch.setitem(sys.modules, mod, m)
    sys.modules['launch.substitutions'].LaunchConfiguration = LaunchConfiguration


def test_launch_file_starts_the_graph_nodes(monkeypatch) -> None:
    stub_modules(monkeypatch, {'graph': 'fir-benchmark', 'duration': '1.5'})
    spec = importlib.util.spec_from_file_location('avc_launch', LAUNCH_FILE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    opaque = ld.args[0][-1]
    actions = opaque.kwargs['function'](context=None)
    nodes = [a for a in actions if type(a).__name__ == 'Node']
    assert [n.kwargs['name'] for n in nodes] == ['plant', 'controller', 'identifier', 'driver']
    plant = nodes[0].kwargs
    assert (plant['package'], plant['executable']) == ('gear_plant_sim', 'plant_node')
    assert plant['parameters'][0].endswith('common.yaml')
    assert plant['parameters'][-1]['duration_s'] == 1.5
    handlers = [a for a in actions if type(a).__name__ == 'RegisterEventHandler']
    assert len(handlers) == 1 and handlers[0].args[0].kwargs['target_action'] is nodes[0]
