"""`./avc simulate --plant gearbox`: the project's gearbox preset, its report and its options;
the FIR benchmark's output with the positive attenuation sign; one-line refusals of bad input."""

import dataclasses
import json

import pytest

from avc_bringup import pipeline, simulate
from avc_bringup.presets import gearbox_run_config

SHORT = ['--duration', '0.6', '--no-progress']  # with the preset's 2 s pre-identification


def config(*argv: str) -> pipeline.RunConfig:
    """The RunConfig `./avc simulate ARGV` would run (nothing is simulated)."""
    return simulate.config_from_args(simulate.build_parser().parse_args(list(argv)))


def test_gearbox_run_prints_the_overall_line_first_and_writes_the_report(tmp_path, capsys):
    path = tmp_path / 'gearbox.json'
    rc = simulate.main(['--plant', 'gearbox', *SHORT, '--json', str(path)])
    assert rc == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].startswith('overall attenuation at the error sensors')
    assert '500 rpm (f_m 233.3 Hz)' in lines[2]
    assert any(line.startswith('acceptance') for line in lines)
    assert 'load torque         5 N m' in out and 'orders              1 .. 20' in out
    data = json.loads(path.read_text())
    for key in ('segments', 'diverged', 'max_drive_n', 'cutoff_hz', 'params', 'wall_time_s'):
        assert key in data
    assert data['diverged'] is False and data['cutoff_hz'] == 4800.0
    (seg,) = data['segments']
    for key in ('overall_attenuation_db', 'limit_db', 'orders', 'probe_gain_db_drop',
                'max_drive_n', 'converged_after_s'):
        assert key in seg
    assert len(seg['overall_attenuation_db']) == 2 and len(seg['limit_db']) == 2
    assert [o['order'] for o in seg['orders']] == list(range(1, 21))
    for key in ('order', 'f_hz', 'd_amplitude', 'e_amplitude', 'e_floor', 'attenuation_db'):
        assert key in seg['orders'][0]
    params = data['params']
    assert params['plant'] == 'gearbox' and params['duration_s'] == 0.6
    assert params['plant_options']['rpm'] == 500.0
    assert params['plant_options']['params'] == {'T_l': 5.0}
    assert params['plant_options']['harmonics'] == list(range(1, 21))


def test_a_diverged_gearbox_run_says_so_and_exits_3(monkeypatch, capsys):
    real_run = simulate.run

    def diverging(cfg, **kw):
        return dataclasses.replace(real_run(cfg, **kw), diverged=True)

    monkeypatch.setattr(simulate, 'run', diverging)
    rc = simulate.main(['--plant', 'gearbox', '--duration', '0.3', '--preid', '0.2',
                        '--no-progress'])
    assert rc == 4  # run_summary.EXIT_DIVERGED, as launch
    out = capsys.readouterr().out
    assert out.startswith('DIVERGED')
    assert 'diverged            True' in out


def test_gearbox_defaults_are_the_preset_and_options_override_only_when_given():
    preset = gearbox_run_config(plant_options={'rpm': 500.0, 'params': {'T_l': 5.0}})
    cfg = config('--plant', 'gearbox')
    assert cfg == preset
    assert (cfg.frame, cfg.taps, cfg.mu_w, cfg.preid_s, cfg.duration_s) == \
        (preset.frame, preset.taps, preset.mu_w, 2.0, 2.0)
    cfg = config('--plant', 'gearbox', '--method', 'eriksson', '--seed', '3', '--frame', '100',
                 '--probe-variance', '5', '--mu-w', '0.1', '--duration', '1.5',
                 '--change-at', '0.5', '--change', 'gain3', '--rpm', '600',
                 '--load-torque', '2.5', '--orders', '3,1,2', '--cutoff-hz', '4000')
    assert (cfg.method, cfg.seed, cfg.frame, cfg.probe_variance, cfg.mu_w, cfg.duration_s,
            cfg.change_at_s, cfg.change) == ('eriksson', 3, 100, 5.0, 0.1, 1.5, 0.5, 'gain3')
    assert cfg.plant_options['rpm'] == 600.0 and cfg.plant_options['params'] == {'T_l': 2.5}
    assert cfg.plant_options['harmonics'] == (1, 2, 3)
    assert cfg.plant_options['order_cutoff_hz'] == 4000.0
    assert cfg.mu_s == preset.mu_s and cfg.taps == preset.taps  # not given: the preset's
    cfg = config('--plant', 'gearbox', '--speed-step', '1.5:1000', '--speed-step', '0.5:700',
                 '--duration', '2')
    assert cfg.speed_steps == ((0.5, 700.0), (1.5, 1000.0))
    assert cfg.plant_options['harmonics'] == tuple(range(1, 21))  # auto at 500 rpm


def test_speed_ramps_run_one_after_another_from_the_start_of_control():
    assert simulate.parse_speed_ramps(['500:1000:2', '1000:1500:1.5']) == \
        (500.0, ((0.0, 2.0, 1000.0), (2.0, 3.5, 1500.0)))
    assert simulate.parse_speed_ramps(None, 700.0) == (700.0, ())
    cfg = config('--plant', 'gearbox', '--speed-ramp', '800:600:1', '--speed-ramp', '600:900:2')
    assert cfg.speed_ramps == ((0.0, 1.0, 600.0), (1.0, 3.0, 900.0))
    assert cfg.plant_options['rpm'] == 800.0
    assert cfg.duration_s == 3.5  # the ramps + 0.5 s
    auto = gearbox_run_config(plant_options={'rpm': 600.0})  # orders: at the lowest speed
    assert cfg.plant_options['harmonics'] == auto.plant_options['harmonics']
    cfg = config('--plant', 'gearbox', '--rpm', '800', '--speed-ramp', '800:1000:1',
                 '--duration', '4')
    assert cfg.speed_ramps == ((0.0, 1.0, 1000.0),) and cfg.duration_s == 4.0


G = ['--plant', 'gearbox']


@pytest.mark.parametrize(('argv', 'names'), [
    (G + ['--orders', '0'], '--orders 0'),
    (G + ['--orders', '1,x'], '--orders'),
    (G + ['--orders', '2,2'], '--orders 2,2'),
    (G + ['--orders', '1,22'], '--orders 1,22'),  # 22 f_m = 5133 Hz at 500 rpm > Nyquist
    (G + ['--rpm', '10400', '--orders', '1'], '--orders 1'),  # f_m 4853 Hz: above the cut-off
    (G + ['--rpm', '10400'], '--orders auto'),  # no order below the cut-off
    (G + ['--speed-ramp', '500:1000:0'], '--speed-ramp 500:1000:0'),
    (G + ['--speed-ramp', '500:1000:-1'], '--speed-ramp 500:1000:-1'),
    (G + ['--speed-ramp', '500:1000'], '--speed-ramp'),
    (G + ['--speed-ramp', 'a:b:c'], '--speed-ramp'),
    (G + ['--speed-ramp', '500:1000:1', '--speed-ramp', '900:1200:1'], '--speed-ramp 900'),
    (G + ['--rpm', '600', '--speed-ramp', '500:1000:1'], '--rpm'),
    (G + ['--speed-ramp', '500:1000:3', '--duration', '2'], '--speed-ramp'),
    (G + ['--speed-step', '1:1000', '--speed-ramp', '500:1000:1'], '--speed-step'),
    (G + ['--speed-step', '1000'], '--speed-step'),
    (G + ['--speed-step=-1:1000'], '--speed-step -1:1000'),
    (G + ['--speed-step', '-1:1000'], '--speed-step'),  # argparse: expected one argument
    (G + ['--speed-step', '5:1000'], '--speed-step 5:1000'),  # after the end of control
    (G + ['--speed-step', '1:20000'], '--speed-step 1:20000'),
    (G + ['--rpm', '0'], '--rpm 0'),
    (G + ['--rpm', '-100'], '--rpm -100'),
    (G + ['--rpm', '11000'], '--rpm 11000'),  # order 1 above Nyquist (model: < 31028 rpm)
    (G + ['--rpm', 'nan'], '--rpm nan'),
    (G + ['--rpm', 'fast'], '--rpm'),
    (G + ['--rpm', '20'], '--orders auto'),  # 482 orders
    (G + ['--duration', '0'], '--duration 0'),
    (G + ['--duration', '1e6'], '--duration 1e+06'),
    (G + ['--preid', '599.9'], '--duration'),  # 601.9 s simulated
    (G + ['--load-torque', '-1'], '--load-torque -1'),
    (G + ['--probe-variance', '-1'], '--probe-variance -1'),
    (G + ['--frame', '0'], '--frame 0'),
    (G + ['--frame', '10001'], '--frame 10001'),
    (G + ['--cutoff-hz', '0'], '--cutoff-hz 0'),
    (G + ['--cutoff-hz', '6000'], '--cutoff-hz 6000'),
    (G + ['--seed', '-1'], '--seed -1'),
    (G + ['--change-at', '0.5', '--change', 'delay6'], 'delay6'),
    (G + ['--tone-hz', '300'], '--tone-hz'),
    (G + ['--harmonic', '2:0.5'], '--harmonic'),
    (G + ['--meas-noise', '0.1'], '--meas-noise'),
    (['--rpm', '500'], '--rpm'),
    (['--load-torque', '3'], '--load-torque'),
    (['--orders', 'auto'], '--orders'),
    (['--speed-ramp', '500:1000:1'], '--speed-ramp'),
    (['--duration', '-1'], '--duration -1'),
    (['--duration', '601'], '--duration 601'),
    (['--frame', '0'], '--frame 0'),
    (['--probe-variance', '-1'], "'probe_variance' = -1.0 is outside"),
    (['--tone-hz', '6000'], '--tone-hz 6000'),
    (['--harmonic', 'two'], '--harmonic'),
    (['--method', 'nope'], "invalid choice: 'nope'"),
])
def test_bad_input_is_one_line_and_exit_2(argv, names, capsys):
    with pytest.raises(SystemExit) as exc:
        simulate.main([*argv, '--no-progress'])
    assert exc.value.code == 2
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith('avc simulate: ')
    assert names in err[0]
    assert 'Traceback' not in captured.err + captured.out


def test_fir_default_output_has_the_positive_attenuation(tmp_path, capsys):
    path = tmp_path / 'fir.json'
    assert simulate.main(['--no-progress', '--json', str(path)]) == 0
    table = capsys.readouterr().out
    data = json.loads(path.read_text())
    defaults = json.loads(json.dumps(dataclasses.asdict(pipeline.RunConfig())))
    assert data['params'] == defaults  # the FIR defaults
    assert data['attenuation_db'] > 200.0  # 10 log10(d^2/e^2): positive = reduced
    assert 'attenuation_db_reduced' not in data
    (row,) = [line for line in table.splitlines() if line.startswith('attenuation')]
    assert row.split()[:6] == ['attenuation', '(last', '20', '%,', 'positive', '=']
    assert row.endswith(f"{data['attenuation_db']:.1f} dB")
    assert float(row.split()[-2]) > 200.0


def test_a_ramp_is_reported_by_its_windows_without_an_order_table() -> None:
    """A run-up is one segment: the overall attenuation per 0.5 s window and their mean (the
    issue's >= 10 dB), no order table, limit or converged-after (a line sweeps through a
    fixed-frequency window); the acceptance reads the mean. Synthetic signals: e = d / 10
    (20 dB) in the first half of the ramp and e = d (0 dB) in the second, mean 10 dB."""
    from types import SimpleNamespace

    import numpy as np

    from avc_bringup import gearbox_report as gr
    cfg = gearbox_run_config(duration_s=2.0, speed_ramps=((0.0, 1.0, 700.0), (1.0, 2.0, 500.0)))
    n = round(2.0 * cfg.fs)
    d = np.random.default_rng(0).standard_normal((n, 2))
    e = d.copy()
    e[: n // 2] /= 10.0
    res = SimpleNamespace(e=e, d=d, u=np.full((n, 2), 3.0), v=np.ones((n, 2)), diverged=False)
    rep = gr.gearbox_report(cfg, res)
    (seg,) = rep['segments']
    assert seg['ramp'] and (seg['rpm_min'], seg['rpm_max']) == (500.0, 700.0)
    assert seg['orders'] == [] and seg['limit_db'] is None and seg['converged_after_s'] is None
    np.testing.assert_allclose(np.asarray(seg['window_attenuation_db']),
                               [[20.0, 20.0]] * 2 + [[0.0, 0.0]] * 2, atol=1e-9)
    np.testing.assert_allclose(seg['ramp_mean_attenuation_db'], [10.0, 10.0], atol=1e-9)
    assert gr.acceptance(rep) == (True, [])
    e[n // 2:] *= 1.1  # -0.8 dB in the second half: the mean falls below 10 dB
    ok, fails = gr.acceptance(gr.gearbox_report(cfg, res))
    assert not ok and 'averaged over the ramp' in fails[0]
    lines = gr.format_report(rep)
    assert lines[2].lstrip().startswith('ramp 500-700 rpm *')
    assert not any(line.startswith('orders at') for line in lines)


def test_a_limit_whose_forces_exceed_the_drive_is_the_bounded_one(tmp_path, capsys):
    """At 1327.7 rpm the least-squares forces of the limit exceed the 200 N drive (190 N at
    5 f_m, peaks above 200 N): the limit reported is the force-bounded one (21.3 / 16.8 dB
    measured), marked, not that of clipped forces (-4.0 / -6.2 dB)."""
    path = tmp_path / 'g.json'
    simulate.main(['--plant', 'gearbox', *SHORT, '--rpm', '1327.7', '--json', str(path)])
    out = capsys.readouterr().out
    (seg,) = json.loads(path.read_text())['segments']
    assert seg['limit_bounded_n'] == 200.0
    assert all(v > 10.0 for v in seg['limit_db']), seg['limit_db']
    assert '21.3/16.8 b' in out and 'bounded at 200 N' in out
