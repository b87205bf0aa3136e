"""Behaviour of the frame join: order, duplicates, gaps, wrong shapes, bounded buffering."""

from __future__ import annotations

import numpy as np
import pytest

from avc_common.frames import Frame, PathEstimate, encode_frame
from avc_common.join import FrameJoin

N, FS = 10, 10_000.0


def frame(k: int, c: int = 1, n: int = N, fs: float = FS, value: float = 0.0) -> Frame:
    return Frame(first_sample=k * n, fs=fs, data=np.full((n, c), value))


def make(**kw) -> FrameJoin:
    return FrameJoin(frame_size=N, fs=FS, **kw).add_input('a', 1).add_input('b', 2)


def test_in_order_join_fires_once_per_frame() -> None:
    got = []
    j = make(on_join=lambda k, s: got.append((k, sorted(s))))
    for k in range(3):
        assert j.offer('a', frame(k)) == []
        assert len(j.offer('b', frame(k, 2))) == 1
    assert got == [(0, ['a', 'b']), (10, ['a', 'b']), (20, ['a', 'b'])]
    assert j.joined == 3 and j.refused_total == 0 and j.pending_count() == 0


def test_out_of_order_arrivals_join_in_sequence() -> None:
    j = make()
    for k in (2, 1, 0):
        j.offer('a', frame(k))
    assert j.offer('b', frame(1, 2)) == []         # frame 0 is not complete yet
    assert j.offer('b', frame(2, 2)) == []
    done = j.offer('b', frame(0, 2))
    assert [k for k, _ in done] == [0, 10, 20]


def test_messages_are_decoded_and_checked() -> None:
    j = make()
    j.offer('a', encode_frame(np.zeros((N, 1)), 0, FS))
    (k, s), = j.offer('b', encode_frame(np.ones((N, 2)), 0, FS))
    assert k == 0 and s['b'].data.shape == (N, 2)


@pytest.mark.parametrize('bad, reason', [
    (frame(0, c=3), 'channels'),
    (frame(0, n=N + 1), 'length'),
    (frame(0, fs=8000.0), 'rate'),
])
def test_wrong_shapes_are_refused_and_counted(bad, reason) -> None:
    seen = []
    j = make(on_refuse=lambda name, r, msg: seen.append((name, r, msg)))
    assert j.offer('a', bad) == []
    assert j.refused[reason] == 1 and seen[0][:2] == ('a', reason) and seen[0][2]
    assert reason in j.status() or f'refused/{reason}' in j.status()


def test_non_finite_message_is_refused() -> None:
    j = make()
    x = np.zeros((N, 1))
    x[2] = np.inf
    j.offer('a', encode_frame(x, 0, FS))
    assert j.refused['non-finite'] == 1


def test_duplicates_before_and_after_join() -> None:
    # (a second frame with the same samples is a re-send: test_a_resent_frame_...)
    j = make()
    j.offer('a', frame(0))
    j.offer('a', frame(0, value=1.0))
    assert j.refused['duplicate'] == 1
    j.offer('b', frame(0, 2))
    j.offer('b', frame(0, 2, value=1.0))
    assert j.refused['duplicate'] == 2
    j.offer('a', frame(1))  # the join goes on
    assert len(j.offer('b', frame(1, 2))) == 1


def test_stale_and_off_grid_frames() -> None:
    j = make()
    j.offer('a', frame(0))
    j.offer('b', frame(0, 2))
    j.offer('a', frame(1))
    j.offer('b', frame(1, 2))
    j.offer('a', Frame(first_sample=0 - 0, fs=FS, data=np.zeros((N, 1))))
    assert j.refused['stale'] == 1
    j.offer('a', Frame(first_sample=25, fs=FS, data=np.zeros((N, 1))))
    assert j.refused['gap'] == 1


def test_bounded_buffer_refuses_far_ahead_frames() -> None:
    j = make(max_pending=3)
    for k in range(3):
        j.offer('a', frame(k))
    j.offer('a', frame(3))
    assert j.refused['gap'] == 1 and j.pending_count() == 3


def test_resync_skips_lost_frames() -> None:
    j = make(max_pending=2, resync=True)
    j.offer('a', frame(0))                  # b's frame 0 is lost
    j.offer('a', frame(5))                  # buffered (a's frame 0 is still there)
    assert j.refused_total == 0 and j.next_first_sample == 0
    (k, _), = j.offer('b', frame(5, 2))     # complete ahead: frames 0..4 are lost
    assert k == 50 and j.skipped == 5 and j.resyncs == 1 and j.next_first_sample == 60
    assert j.pending_count() == 0
    j.offer('a', frame(6))
    assert [k for k, _ in j.offer('b', frame(6, 2))] == [60]
    assert j.resyncs == 1


def test_resync_follows_a_restarted_producer() -> None:
    seen = []
    j = make(max_pending=3, resync=True, on_resync=lambda *a: seen.append(a))
    for k in range(20):
        j.offer('a', frame(k))
        j.offer('b', frame(k, 2))
    assert j.next_first_sample == 200
    j.offer('a', frame(19, value=1.0))      # a late frame is still refused
    assert j.refused['duplicate'] + j.refused['stale'] == 1
    j.offer('a', frame(18))
    assert j.refused['stale'] == 1
    # both producers restart their numbering at 0
    assert j.offer('a', frame(0)) == []
    (k, _), = j.offer('b', frame(0, 2))
    assert k == 0 and j.resyncs == 1 and seen == [(200, 0, 'restart')]
    j.offer('b', frame(1, 2))
    assert [k for k, _ in j.offer('a', frame(1))] == [10]
    # a producer that jumps far ahead (continues from a device clock after a stall)
    j.offer('a', frame(1000))
    assert [k for k, _ in j.offer('b', frame(1000, 2))] == [10000]
    assert j.resyncs == 2 and seen[-1] == (20, 10000, 'ahead')


def test_resync_bounds_the_buffer_and_counts_evictions() -> None:
    j = make(max_pending=2, resync=True)
    for k in (0, 1, 2, 3):                   # b never sends: a's oldest arrivals are evicted
        j.offer('a', frame(k))
    assert j.pending_count() == 2 and j.refused['gap'] == 2
    assert 'evicted' in j.last_refusal


def test_take_for_paced_consumers() -> None:
    j = FrameJoin(frame_size=N, fs=FS, paced=True).add_input('drive', 1)
    j.offer('drive', frame(0))
    assert j.take(0) is not None
    assert j.take(10) is None               # a miss: the join moves on
    j.offer('drive', frame(1))              # too late
    assert j.refused['stale'] == 1
    j.offer('drive', frame(2))
    assert j.take(20) is not None


def test_optional_and_non_frame_inputs() -> None:
    j = FrameJoin(frame_size=N, fs=FS).add_input('x', 1).add_input('s_hat', None, required=False)
    est = PathEstimate(valid_from=0, fs=FS, taps=np.zeros((1, 1, 4)))
    j.offer('s_hat', est)
    (_, s), = j.offer('x', frame(0))
    assert s['s_hat'] is est
    (_, s), = j.offer('x', frame(1))
    assert 's_hat' not in s


def test_learns_frame_size_and_rate() -> None:
    j = FrameJoin().add_input('a', 1)
    j.offer('a', frame(0, n=7, fs=2000.0))
    assert j.frame_size == 7 and j.next_first_sample == 7
    j.offer('a', Frame(first_sample=7, fs=1000.0, data=np.zeros((7, 1))))
    assert j.refused['rate'] == 1


def test_unknown_input_is_a_programming_error() -> None:
    with pytest.raises(KeyError, match='unknown join input'):
        make().offer('c', frame(0))


def test_resync_restart_off_and_realign() -> None:
    j = make(max_pending=2, resync=True, restarts=False)
    for k in range(10):
        j.offer('a', frame(k))
        j.offer('b', frame(k, 2))
    j.offer('a', frame(0))                  # far behind: buffered, never a restart by itself
    assert j.offer('b', frame(0, 2)) == [] and j.resyncs == 0
    j.realign(0)                            # the node saw the producers restart
    j.offer('a', frame(0))
    assert [k for k, _ in j.offer('b', frame(0, 2))] == [0] and j.resyncs == 1


def test_pace_monitor() -> None:
    from avc_common.join import PaceMonitor
    pace = PaceMonitor(N, FS, run=3)       # period 1 ms
    t = 0.0
    got = []
    for k in range(6):
        got.append(pace.arrived(k * N, t))
        t += 1e-3
    assert got == [False, False, False, True, True, True]
    assert not pace.arrived(6 * N, t - 0.9e-3)  # a burst
    assert not pace.arrived(8 * N, t + 5e-3)    # a gap


def test_pace_monitor_ignores_a_resent_frame() -> None:
    from avc_common.join import PaceMonitor
    pace = PaceMonitor(N, FS, run=3)
    got = [pace.arrived(k * N, k * 1e-3) for k in range(4)]
    assert pace.arrived(3 * N, 3.1e-3)           # frame 3 again: still paced
    assert pace.arrived(4 * N, 4e-3)             # and the next one continues the run
    assert got == [False, False, False, True]


def test_a_resent_frame_is_dropped_as_a_repeat_not_refused() -> None:
    # the bridge re-sends a handshake frame until its drive comes: a consumer that got the
    # first send must join it once, and count the re-send as a repeat, not as a fault
    j = make()
    j.offer('a', frame(0, value=1.0))
    assert j.offer('a', frame(0, value=1.0)) == []            # held: a repeat
    assert len(j.offer('b', frame(0, 2))) == 1
    assert j.offer('a', frame(0, value=1.0)) == []            # already joined: a repeat
    assert j.offer('b', frame(0, 2)) == []
    assert j.repeats == 3 and j.refused_total == 0 and j.joined == 1
    assert j.status()['repeats'] == 3
    assert j.offer('a', frame(0, value=2.0)) == []            # other samples: a fault
    assert j.refused['duplicate'] == 1
    j.offer('a', frame(1))
    assert len(j.offer('b', frame(1, 2))) == 1                 # the stream goes on


def test_a_repeat_in_a_free_running_join_neither_evicts_nor_resyncs() -> None:
    j = make(resync=True)
    for _ in range(20):
        j.offer('a', frame(0, value=1.0))
    assert len(j.offer('b', frame(0, 2))) == 1
    assert j.repeats == 19 and j.refused_total == 0 and j.resyncs == 0
