"""A re-sent input frame is answered by re-sending the node's own output of that frame
(AvcNode.make_join + FrameJoin repeats; the hardware bridge's start-up handshake, issue 17)."""

from __future__ import annotations

import numpy as np
import rclpy

from avc_common.frames import encode_frame
from avc_common.node_base import AvcNode
from avc_common.qos import LOCKSTEP_PUB
from avc_interfaces.msg import SignalFrame

N, FS = 10, 10_000.0


def test_a_repeat_is_answered_with_the_output_of_that_frame_only() -> None:
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = AvcNode('repeats', context=ctx)
        pub = node.create_publisher(SignalFrame, 'out', LOCKSTEP_PUB)
        sent: list[int] = []
        publish = pub.publish
        pub.publish = lambda msg: (sent.append(int(msg.first_sample)), publish(msg))[1]
        node._remember_last(pub)  # (the wrapper above is below the remembering one)
        join = node.make_join('j', frame_size=N, fs=FS)
        join.add_input('x', 1)
        x0 = encode_frame(np.ones((N, 1)), 0, FS)
        for k0, _ in join.offer('x', x0):
            pub.publish(encode_frame(np.zeros((N, 1)), k0, FS))  # the node's answer to frame 0
        assert sent == [0]
        assert join.offer('x', x0) == []  # the re-send: dropped, answered
        assert sent == [0, 0] and node.counters['repeats_answered'] == 1
        assert join.refused_total == 0 and join.repeats == 1
        for k0, _ in join.offer('x', encode_frame(np.ones((N, 1)), N, FS)):
            pub.publish(encode_frame(np.zeros((N, 1)), k0, FS))
        join.offer('x', x0)  # older than the last joined: stale (refused), no repeat, no answer
        assert sent == [0, 0, N]
        quiet = node.make_join('q', frame_size=N, fs=FS, answer_repeats=False)
        quiet.add_input('x', 1)
        quiet.offer('x', encode_frame(np.ones((N, 1)), 0, FS))
        quiet.offer('x', encode_frame(np.ones((N, 1)), 0, FS))
        assert quiet.repeats == 1 and sent == [0, 0, N]
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
