"""The PortAudio backend for real: a JACK server (dummy driver, 10 kHz, periods of 100) with the
stream's outputs looped back to its inputs by jack_connect.

The test starts and stops its own server, under a unique name (JACK_DEFAULT_SERVER), so runs
do not clash. A known sequence written to both outputs must come back on the inputs sample for
sample, after a latency that is measured (and printed). jackd2 and libportaudio2 are installed
by ./avc (apt); without them the tests are skipped, saying why.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

N = 100


def _portaudio_missing() -> str:
    if not (shutil.which('jackd') and shutil.which('jack_connect') and shutil.which('jack_lsp')):
        return 'jackd2 is not installed (./avc installs it with apt as root)'
    try:
        import sounddevice  # noqa: F401
    except (ImportError, OSError) as err:
        return f'sounddevice / libportaudio2 missing: {err}'
    return ''


pytestmark = pytest.mark.skipif(bool(_portaudio_missing()), reason=_portaudio_missing() or 'ok')


@pytest.fixture
def jack(tmp_path, ros_env) -> Iterator[dict[str, str]]:
    """A JACK server of our own (dummy driver, 2 in, 2 out); yields the clients' environment."""
    name = f'avc-test-{os.getpid()}-{time.monotonic_ns() % 10**9}'
    env = {**os.environ, 'JACK_DEFAULT_SERVER': name, 'JACK_NO_START_SERVER': '1'}
    log = open(tmp_path / 'jackd.log', 'w')  # noqa: SIM115 (kept open by the server)
    server = subprocess.Popen(['jackd', '--no-realtime', '-d', 'dummy', '-r', '10000', '-p',
                               str(N), '-C', '2', '-P', '2'], stdin=subprocess.DEVNULL,
                              stdout=log, stderr=subprocess.STDOUT, env=env,
                              start_new_session=True)
    log.close()
    try:
        deadline = time.monotonic() + 15
        while True:
            lsp = subprocess.run(['jack_lsp'], env=env, capture_output=True, text=True,
                                 timeout=10)
            if 'system:playback_2' in lsp.stdout:
                break
            assert server.poll() is None, (tmp_path / 'jackd.log').read_text()
            assert time.monotonic() < deadline, 'the JACK server did not come up'
            time.sleep(0.1)
        yield env
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(5)


def latency_cmd(*args: str) -> list[str]:
    return [sys.executable, '-m', 'actuator_driver.latency', '--fs', '10000', '--frame',
            str(N), *args]


@pytest.mark.timeout(60)
def test_outputs_come_back_on_the_inputs_sample_exact(jack) -> None:
    out = subprocess.run(latency_cmd('--device', 'system', '--channels', '2', '--jack-connect'),
                         env=jack, capture_output=True, text=True, timeout=40)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"\nPortAudio over JACK (dummy, 10 kHz, period {N}): written -> read latency "
          f"{res['lag_samples']} samples = I/O delay d = {res['io_delay_frames']} frames; "
          f"exact {res['exact']}; {res['status']}")
    assert res['exact'] == [True, True]
    lag = res['lag_samples'][0]
    assert res['lag_samples'] == [lag, lag]
    assert lag > 0 and lag % N == 0  # whole periods: the dummy driver moves blocks of N


@pytest.mark.timeout(30)
def test_no_audio_server_is_a_clear_error(ros_env) -> None:
    env = {**os.environ, 'JACK_DEFAULT_SERVER': f'avc-none-{os.getpid()}',
           'JACK_NO_START_SERVER': '1'}
    out = subprocess.run(latency_cmd('--device', 'system'), env=env, capture_output=True,
                         text=True, timeout=25)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "latency: error: backend 'portaudio'" in out.stderr
    assert 'Traceback' not in out.stderr


@pytest.mark.timeout(60)
def test_bridge_node_runs_on_the_portaudio_backend(jack, ros, procs, monkeypatch) -> None:
    """The bridge node on JACK: output 0 wired to input 1 (the error sensor); a drive step of
    3.025 N (0.1 A at 30.25 N/A, 0.1 V at 1 A/V) comes back as e = 0.1 m/s^2 (1 V/(m/s^2)),
    exactly (float32) and d frames later."""
    import numpy as np

    from avc_bringup.launcher import resolve_executable
    from avc_common.frames import encode_frame
    from avc_common.qos import LOCKSTEP
    from avc_interfaces.msg import SignalFrame
    for k, v in jack.items():
        monkeypatch.setenv(k, v)
    node = ros.node('fake_graph')
    errors: dict[int, np.ndarray] = {}
    pub = node.create_publisher(SignalFrame, 'actuator/drive', LOCKSTEP)
    step_at = 20

    def on_reference(msg) -> None:
        k = int(msg.first_sample)
        u = np.full((N, 1), 3.025 if k >= step_at * N else 0.0)
        pub.publish(encode_frame(u, k, 10_000.0))

    node.create_subscription(SignalFrame, 'plant/reference', on_reference, LOCKSTEP)
    node.create_subscription(SignalFrame, 'plant/error',
                             lambda m: errors.__setitem__(int(m.first_sample),
                                                          np.asarray(m.data).copy()), LOCKSTEP)
    # the YAML-text parameters quoted: -p parses its value as YAML
    params = ['backend:=portaudio', "backend_options:='{device: system}'", 'frame_size:=100',
              "reference_inputs:='[0]'", "error_inputs:='[1]'", "drive_outputs:='[0]'",
              "error_sensitivity:='1.0'", "amplifier_gain:='1.0'", 'output_limit_v:=1.0',
              'warmup_frames:=5', 'duration_s:=1.0', 'start_delay_s:=0.2']
    cmd = [str(resolve_executable('actuator_driver', 'bridge_node')), '--ros-args']
    for p in params:
        cmd += ['-p', p]
    bridge = procs.start('bridge', cmd)

    def ports() -> str:
        return subprocess.run(['jack_lsp'], env=jack, capture_output=True, text=True,
                              timeout=10).stdout

    ros.spin_until(lambda: 'PortAudio:out_0' in ports() or bridge.poll() is not None, 30,
                   'the bridge stream')
    subprocess.run(['jack_connect', 'PortAudio:out_0', 'PortAudio:in_1'], env=jack, check=True,
                   capture_output=True, timeout=10)
    ros.spin_until(lambda: bridge.poll() is not None, 30, 'the end of the bridge run')
    assert bridge.returncode == 0, procs.log('bridge')
    assert len(errors) == 100
    e = np.array([errors[k * N].mean() for k in range(100)])
    first = int(np.argmax(np.abs(e) > 0.05))
    d = first - step_at
    print(f'\nbridge on PortAudio/JACK: drive step at frame {step_at} seen at error frame '
          f'{first} (d = {d} frames); {procs.log("bridge").splitlines()[-2][-200:]}')
    assert 2 <= d <= 10
    from actuator_driver.drive import GmaModel
    volts = float(np.float32(3.025 / GmaModel().current_gain))  # float32 through JACK
    # exact (float32) in every frame after the step, except frames that fell silent for a
    # reason the backend counted: a block the stream's callback had no output for is written
    # as zeros (an underrun: one frame each, the period being N), and an xrun of the JACK
    # server (reported once per late cycle; margin: two frames each). A late drive frame is
    # held by the bridge (miss_policy hold, the same step value), not silent. Never a wrong
    # value, never a silent frame that nothing counted.
    summary = re.search(r'underruns (\d+), xruns (\d+)', procs.log('bridge'))
    assert summary, procs.log('bridge')[-2000:]
    underruns, xruns = int(summary.group(1)), int(summary.group(2))
    after = e[first + 1:]
    wrong = after[after != volts]
    assert np.all(wrong == 0.0), (wrong, after)
    assert len(wrong) <= underruns + 2 * xruns, (
        f'{len(wrong)} silent frames, the backend counted {underruns} underruns and {xruns} '
        f'xruns', after)
    assert np.all(e[:first] == 0.0)
