"""The committed example bag (bags/example/): readers, metadata, info, verify, report, replay
into the in-process pipeline, and the one-line errors for missing or corrupt bags (no ROS graph).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from avc_bringup import bag_cli, player, report
from avc_bringup.bag_cli import open_bag

EXAMPLE = Path(__file__).resolve().parents[1] / 'bags' / 'example'


def test_example_bag_is_small_and_ros2_bag_info_compatible() -> None:
    size = sum(f.stat().st_size for f in EXAMPLE.rglob('*') if f.is_file())
    assert size <= 5 * 2**20
    meta = yaml.safe_load((EXAMPLE / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == [f.name for f in EXAMPLE.glob('*.mcap')]
    assert meta['files'][0]['path'] == meta['relative_file_paths'][0]
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    assert counts['/plant/error'] == 100 and counts['/spid/estimate'] == 101
    assert sum(counts.values()) == meta['message_count']
    for t in meta['topics_with_message_count']:
        tm = t['topic_metadata']
        assert tm['serialization_format'] == 'cdr' and tm['type'].count('/') == 2
    assert 'avc/run' in meta['custom_data'] and 'avc/node_parameters' in meta['custom_data']


def test_example_bag_decodes_with_rosbags_and_with_mcap_ros2() -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader

    from avc_bringup.recorder import typestore_for
    with Reader(EXAMPLE) as reader:
        store = typestore_for({c.msgtype for c in reader.connections})
        n_rosbags = 0
        for conn, t_ns, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.msgtype == 'avc_interfaces/msg/SignalFrame':
                assert t_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            n_rosbags += 1
    n_mcap = 0
    with open(next(EXAMPLE.glob('*.mcap')), 'rb') as f:
        mreader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in mreader.iter_decoded_messages():
            if channel.topic == '/plant/error':
                assert len(decoded.data) == 100 and decoded.channels == 1
            n_mcap += 1
    assert n_mcap == n_rosbags > 800


def test_bag_info_lists_topics_counts_and_parameters(capsys: pytest.CaptureFixture) -> None:
    assert bag_cli.main(['info', str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert '/plant/reference' in out and 'avc_interfaces/msg/SignalFrame' in out
    assert 'duration:   1.0000 s' in out or 'duration:   0.99' in out
    assert 'controller:' in out and 'mu_w=0.01' in out and 'run:' in out


def test_verify_passes_on_the_example_bag(capsys: pytest.CaptureFixture) -> None:
    rep = player.verify(open_bag(EXAMPLE))
    assert rep.identical and rep.frames == 100
    assert {t: d.frames for t, d in rep.topics.items()} == {
        'anc/control': 100, 'spid/error_w': 100, 'spid/probe': 101, 'spid/estimate': 101}
    assert player.main([str(EXAMPLE), '--verify']) == 0
    assert 'IDENTICAL' in capsys.readouterr().out


def test_verify_fails_with_a_changed_parameter(capsys: pytest.CaptureFixture) -> None:
    assert player.main([str(EXAMPLE), '--verify', '--set', 'controller.mu_w=0.02']) == 1
    out = capsys.readouterr().out
    assert 'DIFFERENT: first at frame' in out and 'max |diff|' in out
    rep = player.verify(open_bag(EXAMPLE), ['controller.mu_w=0.02'])
    first = rep.first()
    assert first is not None and first.topic == 'anc/control' and first.max_abs_diff > 0
    # the identifier's outputs only differ after the controller's (they depend on q, e)
    assert rep.topics['spid/error_w'].first_frame >= first.first_frame
    rep2 = player.verify(open_bag(EXAMPLE), ['identifier.mu_s=0.4'])
    assert not rep2.identical


def test_verify_detects_a_corrupted_recorded_frame(tmp_path: Path) -> None:
    bag = open_bag(EXAMPLE)
    from avc_bringup.recorder import typestore_for
    store = typestore_for({'avc_interfaces/msg/SignalFrame'})
    t = bag.topic('anc/control')
    t_ns, raw = bag.messages[t][40]
    msg = store.deserialize_cdr(raw, 'avc_interfaces/msg/SignalFrame')
    msg.data = msg.data.copy()
    msg.data[3] += 1e-12
    bag.messages[t][40] = (t_ns, bytes(store.serialize_cdr(msg, 'avc_interfaces/msg/SignalFrame')))
    rep = player.verify(bag)
    d = rep.topics['anc/control']
    assert d.differing == 1 and d.first_frame == 40 and 0 < d.max_abs_diff < 1e-9


def test_drive_plant_replays_recorded_reference_and_disturbance(capsys) -> None:
    bag = open_bag(EXAMPLE)
    res = player.drive_plant(bag)
    # the recorded reference and disturbance with the FIR plant's S reproduce the recorded run
    np.testing.assert_array_equal(res.e[:, 0], bag.signal('plant/error')[:, 0])
    assert player.main([str(EXAMPLE), '--drive-plant']) == 0
    assert 'verdict: controlled' in capsys.readouterr().out
    # the Eriksson baseline diverges on this bag's configuration (||W|| ~ 7e7): the command
    # says so and exits 4, as launch and simulate do (it printed DIVERGED and exited 0)
    assert player.main([str(EXAMPLE), '--drive-plant', '--method', 'eriksson']) == 4
    out = capsys.readouterr().out
    assert 'method eriksson' in out and 'verdict: the loop diverged' in out


def test_report_writes_plots_and_markdown(tmp_path: Path) -> None:
    path = report.make_report(EXAMPLE, tmp_path / 'rep')
    text = path.read_text()
    for png in ('error.png', 'spectra.png', 's_hat.png', 'monitors.png'):
        assert (tmp_path / 'rep' / png).stat().st_size > 5000
        assert f'({png})' in text
    assert '| 1 | 500.0 | 0 |' in text and 'missing' in text


@pytest.mark.parametrize('make', ['missing', 'empty-dir', 'corrupt-mcap', 'no-metadata'])
def test_bad_bags_give_one_line_and_exit_2(tmp_path: Path, capsys, make: str) -> None:
    bag = tmp_path / 'bag'
    if make == 'empty-dir':
        bag.mkdir()
    elif make in ('corrupt-mcap', 'no-metadata'):
        shutil.copytree(EXAMPLE, bag)
        mcap = next(bag.glob('*.mcap'))
        if make == 'corrupt-mcap':
            mcap.write_bytes(mcap.read_bytes()[:1000])
        else:
            (bag / 'metadata.yaml').unlink()
    for main, args in ((bag_cli.main, ['info', str(bag)]), (player.main, [str(bag), '--verify']),
                       (report.main, [str(bag)])):
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and 'Traceback' not in err and str(bag) in err
        if make == 'no-metadata':
            assert 'bag recover' in err


def test_recover_rewrites_a_bag_without_metadata(tmp_path: Path) -> None:
    from avc_bringup.recorder import recover_bag
    bag = tmp_path / 'bag'
    shutil.copytree(EXAMPLE, bag)
    (bag / 'metadata.yaml').unlink()
    out, counts = recover_bag(bag)
    assert counts['/plant/error'] == 100
    assert bag_cli.main(['info', str(out)]) == 0


def test_drive_plant_says_diverged_when_the_loop_runs_away_at_the_drive_limit(capsys) -> None:
    """The paper's Eriksson baseline replayed on the example bag: ||W|| 7e7, the drive at its
    200 N limit throughout the last 0.5 s, e 48 dB above d; it said 'diverged False' (the
    clipped drive keeps |e| below 1000 max |d|). The modified algorithm on the same bag is not."""
    bag = open_bag(EXAMPLE)
    assert player.drive_plant(bag, 'eriksson').diverged
    assert not player.drive_plant(bag).diverged
