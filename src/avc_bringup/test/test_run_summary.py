"""The launcher's run result from the nodes' summaries (avc_bringup.run_summary) and the plant
side's end-of-run window (avc_common.run_tail): synthetic summaries, no processes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from avc_bringup import run_summary as rs
from avc_common.run_tail import RunTail, plant_facts

FS = 10_000.0
NODES = ['plant', 'controller', 'identifier', 'driver']


def write_nodes(folder: Path, **changes: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in NODES:
        doc = {'node': name, 'status': 0, 'level': 'OK', 'message': 'done', 'errors': [],
               'values': {'frames': 10}}
        doc.update(changes.get(name, {}))
        (folder / f'{name}.json').write_text(json.dumps(doc))


def write_tail(folder: Path, e_scale: float, *, f_m: float | None = None,
               orders=(), d: bool = True, spike: float = 0.0) -> None:
    t = np.arange(round(2 * FS)) / FS
    rng = np.random.default_rng(0)
    dd = np.stack([np.sin(2 * np.pi * 233.3 * t) + 0.5 * np.sin(2 * np.pi * 466.6 * t)] * 2,
                  axis=1) + 0.001 * rng.standard_normal((len(t), 2))
    e = e_scale * dd + 1e-4 * rng.standard_normal(dd.shape)
    tail = RunTail(2, round(0.5 * FS))
    for a in range(0, len(t), 300):
        frame = e[a:a + 300].copy()
        if spike and a == 0:
            frame[0, 0] = spike
        tail.push(frame, dd[a:a + 300] if d else None)
    meta = {'f_m_hz': f_m, 'orders': list(orders)} if f_m else {}
    tail.save(folder / 'plant.tail.npz', FS, **meta)


def test_run_tail_keeps_the_window_and_the_extremes(tmp_path: Path) -> None:
    tail = RunTail(2, 100)
    tail.push(np.full((70, 2), 2.0), np.ones((70, 2)))
    tail.push(np.array([[np.nan, 1.0]] + [[1.0, 1.0]] * 69), np.full((70, 2), 3.0))
    tail.save(tmp_path / 't.npz', FS, f_m_hz=1.0, orders=[1, 2])
    with np.load(tmp_path / 't.npz') as f:
        assert f['e'].shape == (100, 2) and f['d'].shape == (100, 2)
        assert float(f['max_abs_e']) == 2.0 and float(f['max_abs_d']) == 3.0
        assert int(f['nonfinite']) == 1 and int(f['samples']) == 140
        assert list(f['orders']) == [1, 2]

    class Gear:
        mesh_frequency, harmonics, order_cutoff_hz = 233.3, (1, 2, 19, 20), 4500.0

    assert plant_facts(Gear()) == {'f_m_hz': 233.3, 'orders': [1, 2, 19]}
    assert plant_facts(object()) == {}


def test_a_controlled_run_succeeds_and_reports_every_order(tmp_path: Path) -> None:
    write_nodes(tmp_path)
    write_tail(tmp_path, 0.01, f_m=233.3, orders=[1, 2])
    s = rs.read_summary(tmp_path, NODES, ['controller'])
    assert s.overall_db == pytest.approx([40.0, 40.0], abs=0.5)
    assert [o['order'] for o in s.orders] == [1, 2]
    assert all(a == pytest.approx(40.0, abs=1.0) for o in s.orders for a in o['attenuation_db'])
    assert rs.exit_status(s, 0) == (0, 'run complete')
    text = '\n'.join(rs.format_summary(s))
    assert 'overall attenuation (last 0.5 s, sensors s3/s4): 40.0 / 40.0 dB' in text
    assert 'positive = reduced' in text and ' 1: 40/40' in text


@pytest.mark.parametrize(('case', 'status', 'words'), [
    ('no-control', rs.EXIT_NO_CONTROL, 'did not control'),
    ('amplified', rs.EXIT_NO_CONTROL, 'did not control'),
    ('diverged', rs.EXIT_DIVERGED, 'diverged'),
    ('error', rs.EXIT_ERRORS, "controller reported an ERROR: parameter 'mu_w'"),
    ('driver-fault', rs.EXIT_ERRORS, 'driver reported an ERROR'),
    ('missing', rs.EXIT_ERRORS, 'no run summary from identifier'),
    ('node-failed', 1, 'a node failed with status 1'),
])
def test_a_run_that_did_not_do_its_job_exits_non_zero(tmp_path: Path, case: str, status: int,
                                                       words: str) -> None:
    nodes: dict = {}
    if case == 'error':
        nodes['controller'] = {'errors': ["parameter 'mu_w': -5 is below 0; refused"]}
    if case == 'driver-fault':
        nodes['driver'] = {'level': 'ERROR', 'message': 'watchdog: no control frame'}
    write_nodes(tmp_path, **nodes)
    if case == 'missing':
        (tmp_path / 'identifier.json').unlink()
    scale = {'no-control': 1.0, 'amplified': 3.0}.get(case, 0.01)
    write_tail(tmp_path, scale, spike=1e9 if case == 'diverged' else 0.0)
    s = rs.read_summary(tmp_path, NODES, ['controller'])
    got, reason = rs.exit_status(s, 1 if case == 'node-failed' else 0)
    assert got == status and words in reason, reason
    if case == 'diverged':
        assert 'DIVERGED' in rs.format_summary(s)[0]


def test_without_a_controller_or_a_disturbance_nothing_is_claimed(tmp_path: Path) -> None:
    write_nodes(tmp_path)
    write_tail(tmp_path, 1.0)
    assert rs.exit_status(rs.read_summary(tmp_path, NODES, []), 0)[0] == 0  # plant only
    write_tail(tmp_path, 1.0, d=False)  # a rig: no d
    s = rs.read_summary(tmp_path, NODES, ['controller'])
    assert s.overall_db is None and rs.exit_status(s, 0)[0] == 0
    assert 'not known' in rs.format_summary(s)[0]


def test_the_status_line_reads_the_plant_sides_status(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from avc_bringup.launcher import StatusLine
    line = StatusLine(tmp_path, 1.0)
    line._next = 0.0
    line.poll()  # no status file yet: nothing printed
    assert capsys.readouterr().err == ''
    (tmp_path / 'plant.status.json').write_text(json.dumps(
        {'sim_s': 2.0, 'wall_s': 10.0, 'attenuation_db': 15.26, 'missed_frames': 3}))
    line._next = 0.0
    line.poll()
    (tmp_path / 'plant.status.json').write_text(json.dumps(
        {'sim_s': 6.0, 'wall_s': 12.0, 'attenuation_db': 16.0, 'missed_frames': 3}))
    line._next = 0.0
    line.poll()
    err = capsys.readouterr().err.splitlines()
    assert err[0] == ('[launch] status: 2.00 s simulated, attenuation 15.3 dB (last monitor '
                      'window, positive = reduced), missed frames 3')
    assert 'real-time factor 2.00' in err[1]


@pytest.mark.parametrize(('at_limit', 'growth', 'scale', 'ran_away'), [
    (1.0, 1.5, 3.0, True),     # amplified, pinned, W growing: diverged
    (1.0, 1.0, 3.0, False),    # W no longer growing: "did not control", not diverged
    (0.02, 1.5, 3.0, False),   # the drive mostly below its limit
    (1.0, 1.5, 0.01, False),   # controlled (e far below d)
])
def test_a_loop_running_away_against_the_drive_limit_is_diverged(
        tmp_path: Path, at_limit: float, growth: float, scale: float, ran_away: bool) -> None:
    """The runaway rule from the driver's and the controller's summaries (their diagnostic
    values) and the plant side's window: the rule the pipeline applies to u and ||W||."""
    write_nodes(tmp_path, driver={'values': {'drive/at_limit_tail': at_limit}},
                controller={'values': {'w_growth_tail': growth}})
    write_tail(tmp_path, scale)
    s = rs.read_summary(tmp_path, NODES, ['controller'])
    assert s.ran_away is ran_away and s.diverged is ran_away
    got, reason = rs.exit_status(s, 0)
    if ran_away:
        assert got == rs.EXIT_DIVERGED and 'against the drive limit' in reason, reason
    else:
        assert got != rs.EXIT_DIVERGED


@pytest.mark.parametrize(('diverged', 'att', 'status', 'words'), [
    (True, [30.0], rs.EXIT_DIVERGED, 'diverged'),
    (False, [0.5, -3.0], rs.EXIT_NO_CONTROL, 'did not control: overall attenuation 0.5 / -3.0'),
    (False, [0.5, 1.0], 0, 'controlled'),
    (False, None, 0, 'controlled'),  # d not known: not judged
])
def test_one_outcome_rule_for_every_command(diverged, att, status, words) -> None:
    got, reason = rs.outcome(diverged, att)
    assert got == status and words in reason, (got, reason)
