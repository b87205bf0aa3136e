"""Bags with a running graph: ./avc launch --record (complete, Ctrl-C, SIGKILL of the recorder)
and the player feeding a recorded run's sensor topics into a controller node (open loop).

Each test has its own ROS_DOMAIN_ID (conftest.py); processes are stopped and Fast DDS shared
memory is cleaned before the leftover checks.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from avc_bringup import player
from avc_bringup.bag_cli import open_bag
from avc_bringup.recorder import bag_counts, recover_bag

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / 'bags' / 'example'
FRAME_TOPICS = ('/plant/reference', '/plant/error', '/plant/disturbance', '/anc/control',
                '/spid/error_w', '/actuator/drive')


def _launch(procs, name: str, tmp_path: Path, ros_env: dict, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'avc_bringup.cli', 'launch', 'fir-benchmark', '--domain-id',
           ros_env['ROS_DOMAIN_ID'], '--log-dir', str(tmp_path / f'{name}-logs'), *extra]
    return procs.start(name, cmd)


def _recorder_pid(root: int) -> int | None:
    from test.conftest import child_pids
    for pid in child_pids(root):
        try:
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if b'avc_bringup.bag_cli' in cmd and b'record' in cmd:
            return pid
    return None


@pytest.mark.timeout(120)
def test_launch_record_keeps_every_frame_and_verifies(procs, tmp_path, ros_env) -> None:
    bag = tmp_path / 'run1'
    p = _launch(procs, 'launch', tmp_path, ros_env, '--duration', '1.0', '--record', str(bag))
    assert p.wait(90) == 0, procs.log('launch')
    counts = bag_counts(bag)
    for t in FRAME_TOPICS:
        assert counts[t] == 100, (t, counts)
    assert counts['/spid/probe'] == 101 and counts['/spid/estimate'] == 101
    assert counts['/clock'] >= 100 and counts['/diagnostics'] >= 1
    data = open_bag(bag)
    assert data.metadata['run']['duration_s'] == 1.0 and 'versions' in data.metadata
    assert data.metadata['graph'] == 'fir-benchmark' and 'node_parameters' in data.metadata
    assert data.info['duration_ns'] <= 1_000_000_001  # log time = sim time (rosbags: +1 ns)
    assert player.verify(data).identical


@pytest.mark.timeout(120)
def test_launch_record_stops_cleanly_on_ctrl_c(procs, tmp_path, ros_env) -> None:
    bag = tmp_path / 'run2'
    p = _launch(procs, 'launch', tmp_path, ros_env, '--duration', '600', '--record', str(bag))
    deadline = time.monotonic() + 60
    while not list(bag.glob('*.mcap')) or next(bag.glob('*.mcap')).stat().st_size < 300_000:
        assert time.monotonic() < deadline and p.poll() is None, procs.log('launch')
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    assert p.wait(60) == 130, procs.log('launch')
    counts = bag_counts(bag)  # metadata.yaml written: the bag was closed
    frames = open_bag(bag).frames('plant/error')
    assert sorted(frames) == [100 * i for i in range(len(frames))] and len(frames) > 20
    assert counts['/plant/reference'] >= counts['/plant/error']


@pytest.mark.timeout(120)
def test_sigkill_of_the_recorder_leaves_every_complete_chunk(procs, tmp_path, ros_env) -> None:
    from test.conftest import fastdds_shm_clean, shm_files, stale_shm
    before = shm_files()
    bag = tmp_path / 'run3'
    p = _launch(procs, 'launch', tmp_path, ros_env, '--duration', '600', '--record', str(bag))
    deadline = time.monotonic() + 60
    while not list(bag.glob('*.mcap')) or next(bag.glob('*.mcap')).stat().st_size < 400_000:
        assert time.monotonic() < deadline and p.poll() is None, procs.log('launch')
        time.sleep(0.1)
    pid = _recorder_pid(p.pid)
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    time.sleep(0.3)
    size_at_kill = next(bag.glob('*.mcap')).stat().st_size
    p.send_signal(signal.SIGINT)
    p.wait(60)
    fastdds_shm_clean()
    # the killed recorder had the nodes' port files open: they outlive the nodes, without the
    # lock files that `fastdds shm clean` looks for; remove the unused ones of this test
    for name in stale_shm(before):
        (Path('/dev/shm') / name).unlink(missing_ok=True)
    assert not (bag / 'metadata.yaml').exists()
    out, counts = recover_bag(bag, tmp_path / 'recovered')
    # every chunk on disk is read back: the recovered messages make up most of the file up to
    # the cut (their payload against its bytes, all topics together: the topics need not be
    # level at the cut, a reliable reader trails on a topic while a lost sample is repaired)
    from rosbags.rosbag2 import Reader
    with Reader(out) as reader:
        payload = sum(len(raw) for _, _, raw in reader.messages())
    assert payload > 0.5 * size_at_kill, (payload, size_at_kill, counts)
    data = open_bag(out)
    for t in FRAME_TOPICS:
        starts = sorted(data.frames(t))
        assert starts == [100 * i for i in range(len(starts))], t  # no hole
    rep = player.verify(data)
    assert all(d.differing == 0 and d.missing <= 2 for d in rep.topics.values()), rep.text()
    assert rep.frames > 40


@pytest.mark.timeout(120)
@pytest.mark.parametrize('mu_w', [None, 0.02])
def test_open_loop_replay_into_a_controller_node(ros, procs, tmp_path, mu_w) -> None:
    from avc_bringup.launcher import format_value, resolve_executable
    from avc_bringup.pipeline import build_cores
    bag = open_bag(EXAMPLE)
    params = dict(bag.metadata['node_parameters']['controller'])
    params['control_subscribers'] = 2  # the player's lock-step ack and its recorder
    if mu_w is not None:
        params['mu_w'] = mu_w
    cmd = [str(resolve_executable('anc_controller', 'controller_node')), '--ros-args']
    for k, v in params.items():
        cmd += ['-p', f'{k}:={format_value(v)}']
    procs.start('controller', cmd)
    out = tmp_path / 'answers'
    stats = player.play(bag, topics=['plant/reference', 'spid/error_w', 'spid/estimate'],
                        lockstep=True, record=out,
                        record_topics=['anc/control'], timeout=40)
    assert stats.published['/plant/reference'] == 100
    assert procs.stop('controller') == 0
    answers = open_bag(out).frames('anc/control')
    recorded = bag.frames('anc/control')
    assert sorted(answers) == sorted(recorded)
    same = all(np.array_equal(answers[k], recorded[k]) for k in recorded)
    if mu_w is None:
        assert same  # the node fed the recorded sensor topics reproduces its outputs exactly
    else:
        assert not same
        # open loop: the core fed the same recorded inputs gives the node's answers exactly
        run = player.run_config_from_bag(bag, [f'controller.mu_w={mu_w}'])
        ctl = build_cores(run).controller
        refs, ews, est = (bag.frames('plant/reference'), bag.frames('spid/error_w'),
                          bag.estimates())
        for k0 in sorted(refs):
            o = ctl.control(refs[k0], est[k0])
            assert np.array_equal(np.hstack((o.y, o.q)), answers[k0]), k0
            e_w, e_s, e = (np.array(ews[k0][:, i:i + 1]) for i in range(3))
            ctl.update(e, e_w, e_s)


@pytest.mark.timeout(60)
def test_paced_replay_publishes_raw_frames_in_order_with_the_bag_clock(ros) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from avc_interfaces.msg import SignalFrame
    bag = open_bag(EXAMPLE)
    node = ros.node('listener')
    got, clocks = [], []
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(SignalFrame, '/rig/error', lambda m: got.append(m), qos)
    node.create_subscription(Clock, '/clock', lambda m: clocks.append(m), qos)
    ros.spin_until(lambda: True, 1)
    t0 = time.monotonic()
    stats = player.play(bag, topics=['plant/error'], remap=player.parse_remaps(
        ['plant/error:=rig/error']), rate=4.0, timeout=20, start_delay=0.3)
    wall = time.monotonic() - t0
    ros.spin_until(lambda: len(got) >= 100 and len(clocks) >= 101, 10, 'the replayed frames')
    assert stats.published == {'/plant/error': 100}
    assert [m.first_sample for m in got] == [100 * i for i in range(100)]
    want = bag.frames('plant/error')
    assert all(np.array_equal(np.asarray(m.data), want[m.first_sample][:, 0]) for m in got)
    assert wall >= 0.99 / 4.0 * 0.9  # paced: about 1 s of bag time at x4
    assert [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks] == [
        10**7 * i for i in range(101)]  # the bag's /clock, every frame and the end
