"""Tests of the command line: dispatch, `simulate` output and its refusal of bad options."""

import json

import pytest

from avc_bringup import cli, simulate


def test_help_lists_every_command(capsys):
    assert cli.main(['help']) == 0
    out = capsys.readouterr().out
    for name in cli.SUBCOMMANDS:
        assert name in out
    assert cli.main(['no-such-command']) == 2


def test_simulate_writes_the_figures_and_parameters(tmp_path, capsys):
    path = tmp_path / 'run.json'
    rc = simulate.main(['--method', 'fxlms-true-s', '--duration', '0.2', '--frame', '10',
                        '--json', str(path), '--no-progress'])
    assert rc == 0
    table = capsys.readouterr().out
    assert 'attenuation (last 20 %, positive = reduced)' in table
    data = json.loads(path.read_text())
    for key in ('attenuation_db', 'time_to_20db_s', 'delta_s_db', 'diverged', 'params'):
        assert key in data
    assert data['params']['method'] == 'fxlms-true-s'
    assert data['attenuation_db'] > 40.0
    assert data['diverged'] is False


@pytest.mark.parametrize(('args', 'message'), [
    (['--method', 'nope'], "invalid choice: 'nope'"),
    (['--frame', '0'], 'frame must be in [1, 10000]'),
    (['--harmonic', 'two'], '--harmonic takes ORDER:REL'),
    (['--probe-variance', '-1'], "'probe_variance' = -1.0 is outside"),
])
def test_simulate_refuses_bad_options_with_a_message(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        simulate.main([*args, '--no-progress'])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_the_fir_demo_says_when_it_did_not_control(capsys):
    """`demo --plant fir-benchmark` (in process here): the benchmark's own probe variance
    controls (exit 0); sigma^2 = 0.01 at N = 100 leaves W at zero for the whole second, and
    the demo says so and exits 5 (it printed 0.0 dB and exited 0)."""
    from avc_bringup import demo
    assert demo.main(['--plant', 'fir-benchmark', '--in-process']) == 0
    assert 'did not control' not in capsys.readouterr().out
    assert demo.main(['--plant', 'fir-benchmark', '--in-process',
                      '--probe-variance', '0.01']) == 5
    assert 'in-process: did not control: overall attenuation 0.0 dB (< 1 dB at every sensor) ' \
        '(exit 5)' in capsys.readouterr().out


@pytest.mark.parametrize(('argv', 'words'), [
    (['--duration', '-1'], '--duration -1: must be > 0'),
    (['--duration', '1e9'], 'at most 600 s'),
    (['--probe-variance', '-1'], "'probe_variance' = -1.0 is outside the allowed range"),
    (['--plant', 'fir-benchmark', '--probe-variance', '-1'], "'probe_variance' = -1.0"),
])
def test_the_demo_refuses_bad_input_in_one_line(argv, words, capsys):
    from avc_bringup import demo
    assert demo.main([*argv, '--in-process']) == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1 and words in err, err


@pytest.mark.parametrize(('module', 'argv', 'words'), [
    ('topic_cli', ['--wait', '0', 'list'], '--wait 0.0: must be positive'),
    ('topic_cli', ['echo', 'plant/error', '--count', '0'], '--count 0: must be positive'),
    ('topic_cli', ['hz', 'plant/error', '--window', '-1'], '--window -1.0: must be positive'),
    ('topic_cli', ['--domain-id', '500', 'list'], '--domain-id 500: must be in 0..101'),
    ('bag_cli', ['record', 'x', '--domain-id', '500'], '--domain-id 500: must be in 0..101'),
])
def test_second_terminal_commands_refuse_bad_input_in_one_line(module, argv, words, capsys):
    import importlib
    assert importlib.import_module(f'avc_bringup.{module}').main(argv) == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1 and words in err, err
