"""Start a Gearbox AVC graph description with ``ros2 launch`` (on a full ROS 2 install).

    ros2 launch avc_bringup avc.launch.py graph:=fir-benchmark duration:=2.0

The nodes, params files, inline parameters, namespaces and remaps come from the same YAML
description that ``./avc launch`` reads (avc_bringup.launcher.load_graph); the launch ends when
a run-ending node (the plant) exits.
"""

import shutil

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from avc_bringup.launcher import (
    apply_overrides,
    load_graph,
    node_namespace,
    ros_parameters,
    taskset_prefix,
)


def _graph_nodes(context):
    graph = load_graph(LaunchConfiguration('graph').perform(context))
    duration = LaunchConfiguration('duration').perform(context)
    apply_overrides(graph, duration=float(duration) if duration else None)
    enders = {spec.name for spec in graph.run_enders}
    actions = []
    for spec in graph.nodes:
        pin = taskset_prefix(spec) if shutil.which('taskset') else []  # as ./avc launch pins
        node = Node(prefix=' '.join(pin) or None,
                    package=spec.package, executable=spec.executable, name=spec.name,
                    namespace=node_namespace(graph, spec),
                    parameters=[str(p) for p in spec.params] + [ros_parameters(spec)],
                    remappings=list(spec.remap.items()), arguments=spec.args, output='screen')
        actions.append(node)
        if spec.name in enders:
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=[EmitEvent(event=Shutdown(reason='run complete'))])))
    return actions


def generate_launch_description():
    """The graph named by ``graph:=`` (config/graphs/ of avc_bringup, or a path)."""
    return LaunchDescription([
        DeclareLaunchArgument('graph', default_value='fir-benchmark',
                              description='graph description: a name in config/graphs/ or a path'),
        DeclareLaunchArgument('duration', default_value='',
                              description='run length [s] of the plant (empty: the graph value)'),
        OpaqueFunction(function=_graph_nodes),
    ])
