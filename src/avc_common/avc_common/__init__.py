"""Shared plumbing of the Gearbox AVC graph (no algorithm).

* :mod:`avc_common.frames`: SignalFrame / SecondaryPath codecs (numpy <-> messages), FrameError;
* :mod:`avc_common.join`: FrameJoin, the seq-aligned join every node uses (pure Python);
* :mod:`avc_common.qos`: the QoS profiles of the topic contract;
* :mod:`avc_common.config`: config dataclasses with declared ranges (pure Python);
* :mod:`avc_common.params`: ROS parameters declared from those dataclasses;
* :mod:`avc_common.node_base`: AvcNode (diagnostics, monitors, joins) and run_node (Jazzy main);
* :mod:`avc_common.fir`: tap-delay lines for block FIR filtering.
"""
