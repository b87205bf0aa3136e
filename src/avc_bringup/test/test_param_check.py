"""Bad parameters are refused before anything starts (avc_bringup.param_check): unknown names
with the closest declared name, wrong types, values out of range, misspelt names in a params
file; the shipped graphs pass. No processes are started (``launch --print``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from avc_bringup import launcher
from avc_bringup.param_check import check_graph


def problems(graph: str, *sets: str, plant: str = 'sim') -> list[str]:
    g = launcher.load_graph(graph)
    launcher.apply_overrides(g, list(sets), 1.0 if g.run_config else None, (), plant,
                             'loopback' if plant == 'hardware' else None)
    return check_graph(g, g.explicit)


@pytest.mark.parametrize('graph', ['gearbox', 'fir-benchmark', 'fir-benchmark-rig',
                                   'plant-only'])
@pytest.mark.parametrize('plant', ['sim', 'hardware'])
def test_the_shipped_graphs_pass(graph: str, plant: str) -> None:
    assert problems(graph, plant=plant) == []


@pytest.mark.parametrize(('item', 'words'), [
    ('controller.mu_w=-5', "'mu_w' = -5.0 is outside the allowed range [0.0, 10.0]"),
    ('controller.mu_w=abc', "'mu_w' must be a number"),
    ('controller.mu_ww=0.1', "node 'controller' has no parameter 'mu_ww'; did you mean 'mu_w'?"),
    ('identifier.method=eriksson', "node 'identifier' has no parameter 'method'"),
    ('controller.method=bogus', "'method' = 'bogus' is not one of"),
    ('plant.frame_size=0', "'frame_size' = 0 is outside the allowed range"),
    ('*.mu_sss=1', "--set '*.mu_sss': no node of the graph has a parameter 'mu_sss'; did you "
                   "mean 'mu_s'?"),
])
def test_a_bad_set_is_one_line_naming_it(item: str, words: str) -> None:
    got = problems('gearbox', item)
    assert len(got) == 1 and words in got[0], got


def test_a_wildcard_set_goes_to_the_nodes_that_declare_it() -> None:
    assert problems('gearbox', '*.mu_s=0.1') == []


def test_a_misspelt_name_in_a_params_file_is_refused(tmp_path: Path) -> None:
    mine = tmp_path / 'mine.yaml'
    mine.write_text('/**:\n  ros__parameters:\n    taps_ww: 8\n'
                    'controller:\n  ros__parameters:\n    mu_w: 20.0\n    mu_q: 0.1\n')
    g = launcher.load_graph('fir-benchmark')
    g.node('controller').params.append(mine)
    g.node('identifier').params.append(mine)
    launcher.apply_overrides(g, [], 1.0)
    got = check_graph(g, g.explicit)
    assert any("mine.yaml: no node has a parameter 'taps_ww'; did you mean 'taps_w'?" in p
               for p in got), got
    assert len([p for p in got if 'taps_ww' in p]) == 1  # a shared section's problem once
    # mu_w is also given inline by the graph's run_config (it wins): not the file's problem
    assert not any('mu_w' in p for p in got), got


def test_launch_refuses_before_starting(capsys: pytest.CaptureFixture[str]) -> None:
    rc = launcher.main(['gearbox', '--print', '--set', 'controller.mu_w=-5',
                        '--set', 'controller.taps_ww=3'])
    err = capsys.readouterr().err
    assert rc == 2
    assert 'Traceback' not in err and 'nothing started: 2 bad parameter(s)' in err
    assert "did you mean 'taps_w'?" in err
