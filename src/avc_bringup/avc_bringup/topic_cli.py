"""``./avc topic list|echo|hz``: a quick look at a running graph from a second terminal.

There is no ros2cli on PyPI, so the project carries the three commands a user reaches for
first. They attach as ``./avc bag record`` does (avc_bringup.running.resolve): ``--domain-id``,
else $ROS_DOMAIN_ID, else the one running ``./avc launch``.

* ``list``: every topic and its type seen within ``--wait`` seconds of discovery;
* ``echo TOPIC [--count N]``: N messages, a SignalFrame as one line (first sample, frame size,
  channels, rms and peak per channel), anything else as its text (truncated);
* ``hz TOPIC [--window S]``: the message rate over S seconds after the first message, with the
  shortest and longest interval.

The reader's QoS follows the publishers' (best effort if any publisher is; volatile), so that
it matches every publisher of the graph. Exit status: 0; 2 for bad arguments or nothing to
attach to; 3 when the topic was not found or sent nothing within ``--wait``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Any

import numpy as np

from avc_bringup import running

EXIT_NOTHING = 3
SIGNAL_FRAME = 'avc_interfaces/msg/SignalFrame'


def message_class(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Type``."""
    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def frame_line(msg: Any) -> str:
    """One line for a SignalFrame."""
    c = max(int(msg.channels), 1)
    data = np.asarray(msg.data, dtype=float).reshape(-1, c)
    rms = np.sqrt(np.mean(data ** 2, axis=0)) if len(data) else np.zeros(c)
    peak = np.max(np.abs(data), axis=0) if len(data) else np.zeros(c)
    return (f'first_sample {int(msg.first_sample)}  {len(data)} x {c}  rms '
            + ' '.join(f'{v:.4g}' for v in rms) + '  peak ' + ' '.join(f'{v:.4g}' for v in peak))


def _full(node: Any, topic: str) -> str:
    return topic if topic.startswith('/') else node.get_namespace().rstrip('/') + '/' + topic


def _wait_type(node: Any, topic: str, wait_s: float) -> str | None:
    import rclpy
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        found = dict(node.get_topic_names_and_types()).get(topic)
        if found:
            return found[0]
        rclpy.spin_once(node, timeout_sec=0.05)
    return None


def _reader_qos(node: Any, topic: str) -> Any:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    infos = node.get_publishers_info_by_topic(topic)
    best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                      else ReliabilityPolicy.RELIABLE)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='avc topic', description=__doc__.splitlines()[0])
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else the running launch\'s)')
    p.add_argument('--namespace', default=None, help='default: the running launch\'s')
    p.add_argument('--wait', type=float, default=5.0,
                   help='seconds to wait for discovery and the first message (default 5)')
    sub = p.add_subparsers(dest='cmd', required=True)
    sub.add_parser('list', help='topics and types')
    e = sub.add_parser('echo', help='print messages')
    e.add_argument('topic')
    e.add_argument('--count', type=int, default=10, help='messages to print (default 10)')
    h = sub.add_parser('hz', help='message rate')
    h.add_argument('topic')
    h.add_argument('--window', type=float, default=2.0, help='seconds to count (default 2)')
    return p


def main(argv: list[str] | None = None) -> int:
    """``./avc topic ...``."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    bad = [] if args.wait > 0 else [f'--wait {args.wait}']
    if args.cmd == 'echo' and args.count < 1:
        bad.append(f'--count {args.count}')
    if args.cmd == 'hz' and not args.window > 0:
        bad.append(f'--window {args.window}')
    if bad:
        print(f'avc topic: error: {", ".join(bad)}: must be positive', file=sys.stderr)
        return 2
    attached = running.attach('avc topic', args.domain_id, args.namespace)
    if attached is None:
        return 2
    domain, namespace = attached
    import rclpy
    ros_args = ['--ros-args', '-r', f'__ns:={namespace}'] if namespace else None
    rclpy.init(args=ros_args, **({} if domain is None else {'domain_id': domain}))
    node = rclpy.create_node('avc_topic')
    try:
        return _run(node, args)
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _run(node: Any, args: argparse.Namespace) -> int:
    import rclpy
    if args.cmd == 'list':
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        topics = sorted((t, ty) for t, ty in node.get_topic_names_and_types()
                        if t not in ('/parameter_events', '/rosout'))
        width = max((len(t) for t, _ in topics), default=0)
        for t, ty in topics:
            print(f'{t:<{width}}  {", ".join(ty)}')
        return 0 if topics else EXIT_NOTHING
    topic = _full(node, args.topic)
    type_name = _wait_type(node, topic, args.wait)
    if type_name is None:
        print(f'avc topic: error: no publisher of {topic} within {args.wait:g} s',
              file=sys.stderr)
        return EXIT_NOTHING
    got: list[tuple[float, Any]] = []
    node.create_subscription(message_class(type_name), topic,
                             lambda m: got.append((time.monotonic(), m)),
                             _reader_qos(node, topic))
    deadline = time.monotonic() + args.wait
    while not got and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if not got:
        print(f'avc topic: error: {topic} ({type_name}) sent nothing within {args.wait:g} s',
              file=sys.stderr)
        return EXIT_NOTHING
    if args.cmd == 'echo':
        shown, last = 0, time.monotonic()
        while shown < args.count:
            while got and shown < args.count:
                _, m = got.pop(0)
                text = frame_line(m) if type_name == SIGNAL_FRAME else str(m)
                print(text if len(text) <= 400 else text[:397] + '...', flush=True)
                shown, last = shown + 1, time.monotonic()
            if shown < args.count:
                if time.monotonic() - last > args.wait:  # the publisher went quiet
                    print(f'avc topic: error: {topic} sent nothing for {args.wait:g} s after '
                          f'{shown} of {args.count} messages', file=sys.stderr)
                    return EXIT_NOTHING
                rclpy.spin_once(node, timeout_sec=0.1)
        return 0
    t_first = got[0][0]
    while time.monotonic() - t_first < args.window:
        rclpy.spin_once(node, timeout_sec=0.01)
    times = np.array([t for t, _ in got if t - t_first <= args.window])
    if len(times) < 2:
        print(f'{topic}: 1 message in {args.window:g} s')
        return 0
    gaps = np.diff(times)
    print(f'{topic}: {(len(times) - 1) / (times[-1] - times[0]):.2f} Hz over {len(times)} '
          f'messages; interval min {gaps.min() * 1e3:.2f} ms, max {gaps.max() * 1e3:.2f} ms')
    return 0


__all__ = ['frame_line', 'main', 'message_class']
