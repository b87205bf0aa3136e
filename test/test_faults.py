"""Fault injection: malformed and mis-sequenced frames into a running node, broken config files.

The test process plays the plant and the identifier for a controller node started by its
installed executable: it publishes every frame the controller needs, in lock-step, and between
them the faults a broken or hostile peer produces (wrong channel count, length or rate; NaN and
Inf; a duplicated, an out-of-order and a stale sequence number; a truncated CDR message). The
controller must refuse each with its reason counted on /diagnostics, never pass a non-finite
value on, and keep controlling the valid frames in order.
"""

from __future__ import annotations

import numpy as np
import pytest

from avc_bringup.launcher import resolve_executable
from avc_common.frames import encode_frame, encode_secondary_path, frame_to_cdr
from test.conftest import write_params

N = 10
FS = 10_000.0
FRAMES = 14


@pytest.mark.timeout(120)
def test_controller_refuses_malformed_frames_and_keeps_controlling(ros, procs,
                                                                   tmp_path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile

    from avc_common.qos import ESTIMATE, LOCKSTEP
    from avc_interfaces.msg import SecondaryPath, SignalFrame

    params = write_params(tmp_path / 'controller.yaml', {
        'frame_size': N, 'control_subscribers': 1, 'match_timeout_s': 60.0, 'gate': False,
        'mu_w': 0.01})
    cmd = [str(resolve_executable('anc_controller', 'controller_node')), '--ros-args',
           '--params-file', str(params)]
    proc = procs.start('controller', cmd)
    node = ros.node('fault_injector')
    pubs = {t: node.create_publisher(cls, t, qos) for t, cls, qos in (
        ('plant/reference', SignalFrame, LOCKSTEP), ('spid/error_w', SignalFrame, LOCKSTEP),
        ('spid/estimate', SecondaryPath, ESTIMATE))}
    controls: list[SignalFrame] = []
    node.create_subscription(SignalFrame, 'anc/control', controls.append, LOCKSTEP)
    diags: list[dict[str, str]] = []

    def on_diag(msg: DiagnosticArray) -> None:
        diags.extend({kv.key: kv.value for kv in s.values} for s in msg.status
                     if s.hardware_id == 'controller')

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, QoSProfile(depth=50))
    ros.spin_until(lambda: (all(p.get_subscription_count() for p in pubs.values())
                            and node.count_publishers('anc/control')) or proc.poll() is not None,
                   60,
                   'the controller to match')
    assert proc.poll() is None, procs.log('controller')

    rng = np.random.default_rng(5)
    s_hat = 0.1 * rng.standard_normal((1, 1, 32))
    x = np.sin(2 * np.pi * 500 * np.arange(FRAMES * N) / FS)[:, None]
    good = {'reference': lambda k: encode_frame(x[k * N:(k + 1) * N], k * N, FS),
            # (e_w, e_s, e): the identifier forwards e with its errors
            'error_w': lambda k: encode_frame(np.hstack([0.5 * x[k * N:(k + 1) * N]] * 3),
                                              k * N, FS)}
    bad_nan = np.full((N, 3), 0.1)
    bad_nan[4, 0] = np.nan
    bad_inf = np.full((N, 3), 0.1)
    bad_inf[2, 2] = np.inf
    # faults sent just before the good frames of frame k (topic, message or raw bytes)
    faults = {
        1: [('plant/reference', encode_frame(np.ones((N, 2)), N, FS))],            # channels
        2: [('plant/reference', encode_frame(np.ones((N - 3, 1)), 2 * N, FS))],    # length
        3: [('plant/reference', encode_frame(np.ones((N, 1)), 3 * N, 8000.0))],    # rate
        4: [('spid/error_w', encode_frame(bad_nan, 4 * N, FS))],                   # NaN
        5: [('spid/error_w', encode_frame(bad_inf, 5 * N, FS))],                   # Inf
        6: [('plant/reference', frame_to_cdr(np.ones((N, 1)), 6 * N, FS)[:40])],   # truncated
        8: [('plant/reference', good['reference'](2))],                            # stale
        10: [('plant/reference', encode_frame(np.ones((N, 1)), 10 * N + 3, FS))],  # off grid
    }
    # (a NaN/Inf frame takes the place of the good one: that input of frame k is refused, and
    # the good frame that follows completes it)
    expected = {'channels': 1, 'length': 2, 'rate': 1, 'non-finite': 2, 'stale': 1, 'gap': 1,
                'duplicate': 1}
    for k in range(FRAMES):
        for topic, msg in faults.get(k, []):
            pubs[topic].publish(msg)
        pubs['spid/estimate'].publish(encode_secondary_path(s_hat, k * N, FS))
        if k == 7:  # out of order: frame 8's reference arrives first, then 7's, then 7's again
            pubs['plant/reference'].publish(good['reference'](8))
        if k != 8:
            pubs['plant/reference'].publish(good['reference'](k))
        if k == 7:
            # duplicate (other samples: a second writer; the same samples are a re-send, a
            # repeat that the join drops without counting it as a fault)
            pubs['plant/reference'].publish(encode_frame(2 * x[7 * N:8 * N], 7 * N, FS))
        ros.spin_until(lambda k=k: len(controls) > k or proc.poll() is not None, 20,
                       f'control frame {k}')
        pubs['spid/error_w'].publish(good['error_w'](k))
    ros.spin_until(lambda: proc.poll() is not None or (
        diags and int(diags[-1].get('update/joined', 0)) >= FRAMES), 10, 'the last diagnostics')
    assert proc.poll() is None, procs.log('controller')

    # every valid frame controlled, in order, finite
    assert [c.first_sample for c in controls] == [k * N for k in range(FRAMES)]
    assert all(np.isfinite(np.asarray(c.data)).all() for c in controls)
    last = diags[-1]
    refused: dict[str, int] = {}
    for key, value in last.items():
        if '/refused/' in key and int(value):
            reason = key.split('/refused/')[1]
            refused[reason] = refused.get(reason, 0) + int(value)
    # the truncated CDR message counts as 'length' (named in the log). The duplicate of frame
    # 7 is 'duplicate' while frame 7 is the last joined; if it is taken only after frame 8 was
    # joined (a message the EventsExecutor left queued is taken by the 50 ms drain), it is
    # older than the next expected frame: 'stale'. Either way it is refused and named.
    dup_or_stale = refused.pop('duplicate', 0) + refused.pop('stale', 0)
    want = dict(expected)
    assert dup_or_stale == want.pop('duplicate') + want.pop('stale'), (refused, last)
    assert refused == want, (refused, last)
    log = procs.log('controller')
    for words in ('2 channels, expected 1', 'sample rate 8000.0 Hz', 'non-finite value',
                  'truncated CDR message', 'older than the next expected',
                  'off the frame grid'):
        assert words in log, (words, log[-3000:])
    assert ('a second frame with first_sample 70' in log
            or log.count('older than the next expected') >= 2), log[-3000:]


@pytest.mark.timeout(60)
@pytest.mark.parametrize('text, words', [
    ('/**:\n  ros__parameters:\n    mu_w: [0.1\n', "Couldn't parse params file"),
    (None, 'Error opening YAML file')])
def test_broken_params_file_is_a_clear_error(procs, tmp_path, text, words) -> None:
    path = tmp_path / 'controller.yaml'
    if text is not None:
        path.write_text(text)
    cmd = [str(resolve_executable('anc_controller', 'controller_node')), '--ros-args',
           '--params-file', str(path)]
    proc = procs.start('controller', cmd)
    assert proc.wait(30) == 2
    log = procs.log('controller')
    assert 'could not parse the ROS arguments' in log and words in log and str(path) in log
    assert 'Traceback' not in log
