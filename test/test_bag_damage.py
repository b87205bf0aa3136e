"""Damaged bags (issue 16): random bytes in the middle of the .mcap, a truncated file, frames
missing from a recording; every bag command says so in one line (no ROS graph)."""

from __future__ import annotations

import random
import shutil
from pathlib import Path

import numpy as np
import pytest

from avc_bringup import bag_check, bag_cli, player, report
from avc_bringup.bag_cli import open_bag
from avc_bringup.recorder import write_bag

EXAMPLE = Path(__file__).resolve().parents[1] / 'bags' / 'example'


def _rewritten(tmp_path: Path, name: str = 'bag', drop: tuple[str, int] | None = None) -> Path:
    """The example bag's messages written again by the project's writer (which stores chunk
    CRCs), in small chunks; ``drop`` = (topic, index) leaves one message out."""
    src = open_bag(EXAMPLE)
    messages = {t: list(m) for t, m in src.messages.items()}
    if drop is not None:
        del messages[src.topic(drop[0])][drop[1]]
    return write_bag(tmp_path / name, messages, src.topics, src.metadata, chunk_bytes=16 * 1024)


def _garble(bag: Path, at: float, n: int = 4096, seed: int = 1) -> None:
    mcap = next(bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    rng = random.Random(seed)
    a = int(at * len(data))
    data[a:a + n] = bytes(rng.getrandbits(8) for _ in range(n))
    mcap.write_bytes(bytes(data))


def test_the_writer_stores_crcs_and_an_intact_bag_says_so(tmp_path: Path) -> None:
    bag = _rewritten(tmp_path)
    scan = bag_check.scan_mcap(next(bag.glob('*.mcap')))
    assert scan.ok and scan.chunks > 5 and scan.crc_checked == scan.chunks
    assert scan.verdict().startswith('intact')
    legacy = bag_check.scan_mcap(next(EXAMPLE.glob('*.mcap')))  # written before the CRCs
    assert legacy.ok and legacy.crc_checked == 0 and 'no CRCs' in legacy.verdict()
    assert open_bag(bag).info['message_count'] == open_bag(EXAMPLE).info['message_count']


@pytest.mark.parametrize('seed', range(6))
def test_random_bytes_anywhere_in_the_data_are_found(tmp_path: Path, seed: int) -> None:
    """4 KB of random bytes at a random place of the data section: reported with the damaged
    time range; the other chunks stay readable."""
    bag = _rewritten(tmp_path)
    _garble(bag, random.Random(seed).uniform(0.05, 0.85), seed=seed)
    scan = bag_check.scan_mcap(next(bag.glob('*.mcap')))
    assert not scan.ok, scan
    text = scan.verdict()
    assert text.startswith('DAMAGED') and ' s to ' in text
    assert 0 < len(scan.messages) < open_bag(EXAMPLE).info['message_count']


def test_a_truncated_bag_is_reported_with_what_was_lost(tmp_path: Path) -> None:
    bag = _rewritten(tmp_path)
    mcap = next(bag.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:int(0.6 * mcap.stat().st_size)])
    scan = bag_check.scan_mcap(mcap)
    assert not scan.ok and scan.damage[-1].end_ns is None and not scan.summary
    assert 'to the end lost' in scan.verdict()


def test_every_bag_command_refuses_a_damaged_bag_in_one_line(tmp_path: Path, capsys) -> None:
    bag = _rewritten(tmp_path)
    _garble(bag, 0.4)
    for main, args in ((bag_cli.main, ['info', str(bag)]), (player.main, [str(bag), '--verify']),
                       (player.main, [str(bag), '--drive-plant']), (report.main, [str(bag)])):
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and 'Traceback' not in err, err
        assert 'DAMAGED' in err and 'bag recover' in err and str(bag) in err
    # the readable part on request
    assert player.main([str(bag), '--drive-plant', '--allow-partial']) == 0
    out = capsys.readouterr()
    assert 'partial' in out.err and 'bag-driven plant' in out.out


def test_recover_keeps_the_intact_chunks_of_a_damaged_bag(tmp_path: Path) -> None:
    from avc_bringup.recorder import recover_bag
    bag = _rewritten(tmp_path)
    _garble(bag, 0.4)
    out, counts = recover_bag(bag)
    n_total = open_bag(EXAMPLE).info['message_count']
    assert 0.5 * n_total < sum(counts.values()) < n_total
    assert bag_check.scan_mcap(next(out.glob('*.mcap'))).ok
    assert bag_cli.main(['info', str(out)]) == 0


def test_missing_frames_are_not_damage_but_verify_says_so(tmp_path: Path, capsys) -> None:
    """A recording that lost one controller frame (the bag itself intact): info lists the gap,
    verify's verdict is 'frames missing', not 'different'."""
    bag = _rewritten(tmp_path, drop=('anc/control', 40))
    assert bag_cli.main(['info', str(bag)]) == 0
    out = capsys.readouterr().out
    assert 'frames missing' in out and 'anc/control' in out
    assert player.main([str(bag), '--verify']) == player.EXIT_MISMATCH
    assert 'FRAMES MISSING' in capsys.readouterr().out


def test_frame_gaps() -> None:
    assert bag_check.frame_gaps([0, 100, 200, 300], 100) == []
    assert bag_check.frame_gaps([0, 100, 400, 500], 100) == [(200, 2)]
    assert bag_check.frame_gaps([0, 100, 100, 200], 100) == [(100, 0)]


def test_the_example_bag_copy_is_unchanged(tmp_path: Path) -> None:
    """The committed example bag is read as before (intact, no CRCs) and unmodified."""
    shutil.copytree(EXAMPLE, tmp_path / 'ex')
    assert bag_cli.main(['info', str(tmp_path / 'ex')]) == 0


def _gearbox_bag(tmp_path: Path) -> tuple[Path, object]:
    """A gearbox run's reference and disturbance (the plant stepped with u = 0: d does not
    depend on the control) written as a bag with the run's parameters, what a graph recording
    holds for --drive-plant; and the run itself in process."""
    import dataclasses

    import numpy as np

    from avc_bringup.pipeline import build_cores, run
    from avc_bringup.presets import gearbox_run_config
    from avc_bringup.recorder import typestore_for
    cfg = gearbox_run_config(seed=0, duration_s=1.0)
    res = run(cfg, progress=False)
    plant = build_cores(cfg).plant
    total = cfg.preid_samples + cfg.control_samples
    xs, ds = [], []
    for _ in range(0, total, cfg.frame):
        xs.append(plant.reference(cfg.frame))
        ds.append(plant.step(np.zeros((cfg.frame, 2))).disturbance)
    x, d = np.concatenate(xs)[:total], np.concatenate(ds)[:total]
    store = typestore_for({bag_cli.SIGNAL_FRAME})
    Frame = store.types[bag_cli.SIGNAL_FRAME]
    Header, Time = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    messages = {'/plant/reference': [], '/plant/disturbance': []}
    for k in range(0, total, cfg.frame):
        ns = round(k / cfg.fs * 1e9)
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        for topic, sig in (('/plant/reference', x), ('/plant/disturbance', d)):
            part = sig[k:k + cfg.frame]
            msg = Frame(header=Header(stamp=stamp, frame_id=''), first_sample=k,
                        sample_rate=cfg.fs, channels=part.shape[1], channel_names=[],
                        data=np.ascontiguousarray(part).reshape(-1))
            messages[topic].append((k, bytes(store.serialize_cdr(msg, bag_cli.SIGNAL_FRAME))))
    topics = dict.fromkeys(messages, bag_cli.SIGNAL_FRAME)
    bag = write_bag(tmp_path / 'gearbox', messages, topics, {'run': dataclasses.asdict(cfg)})
    return bag, res


def test_drive_plant_runs_a_gearbox_bag(tmp_path: Path, capsys) -> None:
    """--drive-plant on a gearbox bag: the recorded reference and disturbance with the gearbox's
    secondary path close the loop in process (it was a traceback: the FIR plant was forced)."""
    bag, res = _gearbox_bag(tmp_path)
    out = player.drive_plant(open_bag(bag))
    assert out.config.plant == 'gearbox' and not out.diverged
    assert out.e.shape == res.e.shape
    # the same cores on the recorded signals through the same S (as FIR taps): close to the
    # recorded run's attenuation
    def att(r) -> float:
        return float(10 * np.log10(np.mean(r.d[-5000:] ** 2) / np.mean(r.e[-5000:] ** 2)))

    np.testing.assert_array_equal(out.d, res.d)  # the recorded disturbance is the run's
    assert att(out) > 10.0 and abs(att(out) - att(res)) < 3.0, (att(out), att(res))
    assert player.main([str(bag), '--drive-plant']) == 0
    assert 'bag-driven plant' in capsys.readouterr().out


def test_no_damage_passes_as_intact(tmp_path: Path) -> None:
    """Random damage anywhere in the file (4 bytes to 8 KB, data, indexes, summary, footer):
    the scan never raises, and whatever it reports as read is the original messages exactly;
    a damaged chunk's messages are never among them."""
    bag = _rewritten(tmp_path)
    mcap = next(bag.glob('*.mcap'))
    original = mcap.read_bytes()
    want = bag_check.scan_mcap(mcap)
    good = {(cid, t, raw) for cid, t, raw in want.messages}
    rng = random.Random(7)
    flagged = 0
    for _ in range(40):
        data = bytearray(original)
        n = rng.choice((4, 64, 1024, 8192))
        a = rng.randrange(8, len(data) - n)
        data[a:a + n] = bytes(rng.getrandbits(8) for _ in range(n))
        mcap.write_bytes(bytes(data))
        scan = bag_check.scan_mcap(mcap)
        got = {(scan.channels.get(cid, ('?', 0))[0], t, raw) for cid, t, raw in scan.messages}
        assert got <= {(want.channels[cid][0], t, raw) for cid, t, raw in good}, (a, n)
        flagged += not scan.ok
        if scan.ok:  # only what no reader needs was hit (an index, statistics, padding)
            assert len(scan.messages) == len(want.messages), (a, n)
    assert flagged >= 30
