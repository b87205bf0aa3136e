"""run_graph(record_dir=...) writes a rosbag2 bag (MCAP, version 9) with every message."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from avc_bringup.graph_run import run_graph
from avc_bringup.pipeline import RunConfig
from avc_bringup.recorder import bag_counts


@pytest.mark.timeout(180)
def test_recorded_bag_opens_and_holds_every_published_message(ros_env, tmp_path) -> None:
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    from avc_bringup.recorder import typestore_for
    # 1 s of signal: a few seconds of wall time, so that the once-a-second /diagnostics of the
    # nodes reach the recorder even when discovery of that topic is slow on a loaded machine
    run = RunConfig(frame=100, method='modified', duration_s=1.0, seed=2)
    frames = 100
    result = run_graph(run, domain_id=int(ros_env['ROS_DOMAIN_ID']), record_dir=tmp_path / 'rec')
    bag = result.bag
    assert bag is not None and (bag / 'metadata.yaml').is_file()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert json.loads(meta['custom_data']['avc/run'])['seed'] == 2
    # what the graph published, by the lock-step contract: one frame per topic and frame, the
    # identifier's probe and estimate one more (frame F's probe, the initial estimate)
    want = {'/plant/reference': frames, '/plant/error': frames, '/plant/disturbance': frames,
            '/anc/control': frames, '/spid/error_w': frames, '/actuator/drive': frames,
            '/spid/probe': frames + 1, '/spid/estimate': frames + 1}
    counts = bag_counts(bag)
    assert {t: counts.get(t) for t in want} == want
    assert counts.get('/clock', 0) >= frames and counts.get('/diagnostics', 0) >= 1
    assert f'run complete: {frames} frames' in (result.log_dir / 'plant.log').read_text()
    # rosbags reads it back: log time = header stamp, the data = the run's signals
    store = typestore_for({'avc_interfaces/msg/SignalFrame'})
    errors = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/plant/error']
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            assert t_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert t_ns == round(msg.first_sample / run.fs * 1e9)
            errors.append(np.asarray(msg.data))
    np.testing.assert_array_equal(np.concatenate(errors), result.e[:, 0])
    # and the mcap reader agrees on the counts
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_channel = summary.statistics.channel_message_counts
        topics = {ch.id: ch.topic for ch in summary.channels.values()}
        mcap_counts = {topics[cid]: n for cid, n in by_channel.items()}
    assert {t: mcap_counts.get(t) for t in want} == want
    assert sum(mcap_counts.values()) == meta['message_count']
