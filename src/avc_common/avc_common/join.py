"""The frame join: the one mechanism by which every node aligns its inputs (pure Python).

Inputs are registered by name with their expected channel count and sample rate. Frames are
keyed by ``first_sample``; a join *fires* when every required input has its frame for the next
expected ``first_sample``, strictly in sequence order (frame k never before frame k - 1), and the
join then expects ``first_sample + N``. Frames that do not fit are refused and counted per reason
(:data:`avc_common.frames.REASONS`):

* ``channels``, ``length``, ``rate``, ``non-finite``: the frame's shape, rate or values;
* ``duplicate``: a second frame for a ``first_sample`` already held (or already joined),
  with other samples;
* ``stale``: a frame older than the next expected one (out of order, or too late: a paced
  consumer already moved on with :meth:`FrameJoin.take`);
* ``gap``: a frame not on the grid ``start + k N``, or too far ahead to be buffered (the frames in
  between are lost).

Repeats: a frame equal to the one already held or last joined for its ``first_sample`` (same
samples) is a producer's re-send, not a fault: it is dropped and counted as ``repeats``, never
refused. The hardware bridge re-sends each frame of its start-up handshake until that frame's
drive arrives (a reader whose side of a DDS match completed after the first send never got
it); a consumer that did get it joins it once.

Resync (``resync=True``: free-running graphs only; lock-step keeps the default, refuse, and is
unchanged). A free-running producer is paced by a clock that does not wait: after a stall, a
lost frame, or a restarted producer (whose ``first_sample`` restarts at 0, or jumps ahead) the
frames no longer meet the next expected one. The rule, relying on each input having one writer
that delivers in order (reliable QoS):

* every well-formed frame is buffered, far ahead or far behind alike, at most ``max_pending``
  per input (the oldest *arrival* is evicted first and counted as a gap: it never completed);
* a complete set at the next expected ``first_sample`` fires as usual;
* otherwise a complete set *ahead* of it proves the frames in between lost (each input's earlier
  frames arrived before its later ones): the join re-aligns on it, counts the frames between as
  ``skipped`` and one ``resyncs``;
* a complete set more than ``max_pending`` frames *behind* is a producer that restarted its
  numbering: the join re-aligns on the oldest such set and counts one ``resyncs``. A frame only
  a little behind is a late frame and still refused as ``stale``.

``on_resync(expected, new, kind)`` ('ahead' or 'restart') lets the node re-align its own
bookkeeping before the set fires. A node that learns of a restart from elsewhere (the driver,
from the plant side's references: a far-behind control frame may just be a late one, replayed
after a link came back) makes the join with ``restarts=False`` and calls :meth:`realign`.

:class:`PaceMonitor` tells a free-running node whether a frame came paced by the device clock
(one frame period after the one before it) or in a burst (a backlog replayed after a stall or a
link outage: its drive was never applied, so its errors must not adapt a filter).

Buffering is bounded: at most ``max_pending`` frames ahead of the next expected one per input.
N is given or learned from the first accepted frame. The join never imports rclpy; nodes feed it
messages (decoded here) or decoded :class:`~avc_common.frames.Frame` objects.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from avc_common.frames import RATE_RTOL, REASONS, Frame, FrameError, check_frame, decode_frame

#: Called with the first_sample and {input name: frame} of each complete set.
JoinCallback = Callable[[int, dict[str, Any]], None]
#: Called with (input name, reason, message) for each refused frame.
RefuseCallback = Callable[[str, str, str], None]
#: Called with (next expected first_sample, first_sample re-aligned on, 'ahead' | 'restart').
ResyncCallback = Callable[[int, int, str], None]
#: Called with (input name, first_sample) for each repeat (a re-sent frame, dropped).
RepeatCallback = Callable[[str, int], None]


@dataclass
class JoinInput:
    """One registered input of a join.

    :param name: input name (used as key of the joined set and in messages).
    :param channels: expected channel count, or None for payloads that are not frames.
    :param fs: expected sample rate [Hz], or None (any; the join's rate if it has one).
    :param required: whether a join waits for it; optional inputs are included when present.
    :param pending: frames held, by first_sample.
    :param last: (first_sample, frame) of the frame it gave to the last complete set.
    """

    name: str
    channels: int | None
    fs: float | None
    required: bool = True
    pending: dict[int, Any] = field(default_factory=dict)
    last: tuple[int, Any] | None = None


def same_frame(a: Any, b: Any) -> bool:
    """Whether two frames (or payloads) of one first_sample carry the same samples: a re-send."""
    if a is b:
        return True
    data_a, data_b = getattr(a, 'data', None), getattr(b, 'data', None)
    if data_a is None or data_b is None:
        return False
    try:
        return bool(np.array_equal(np.asarray(data_a), np.asarray(data_b)))
    except (TypeError, ValueError):
        return False


class FrameJoin:
    """Seq-aligned join of named frame streams; see the module docstring."""

    def __init__(self, frame_size: int | None = None, fs: float | None = None, start: int = 0,
                 max_pending: int = 8, resync: bool = False, paced: bool = False,
                 restarts: bool = True,
                 on_join: JoinCallback | None = None,
                 on_refuse: RefuseCallback | None = None,
                 on_resync: ResyncCallback | None = None,
                 on_repeat: RepeatCallback | None = None) -> None:
        """Create an empty join.

        :param frame_size: N, or None to learn it from the first accepted frame.
        :param fs: sample rate [Hz] every frame input must have (None: per input, or any).
        :param start: first_sample of the first frame to join.
        :param max_pending: frames buffered ahead of the next expected one, per input (>= 1).
        :param resync: free-running: re-align on the newest complete set after a gap or a
            producer's restart (module docstring) instead of refusing far frames.
        :param restarts: with ``resync``: re-align on a far-behind complete set (a producer's
            restart); False: only :meth:`realign` does (the node detects restarts itself).
        :param paced: never fire from :meth:`offer`; the consumer calls :meth:`take` on its own
            schedule (free-running plant, hardware bridge).
        :param on_join: callback for each complete set, in sequence order.
        :param on_refuse: callback for each refused frame (for a throttled log line).
        :param on_resync: callback for each re-alignment (``resync=True`` only).
        :param on_repeat: callback for each repeat (a re-sent frame; dropped, not refused).
        """
        if frame_size is not None and frame_size < 1:
            raise ValueError(f'frame_size must be >= 1, got {frame_size}')
        if max_pending < 1:
            raise ValueError(f'max_pending must be >= 1, got {max_pending}')
        self.frame_size = frame_size
        self.fs = fs
        self.start = start
        self.next_first_sample = start
        self.max_pending = max_pending
        self.resync = resync
        self.restarts = restarts
        self.paced = paced
        self.on_join = on_join
        self.on_refuse = on_refuse
        self.on_resync = on_resync
        self.on_repeat = on_repeat
        self.inputs: dict[str, JoinInput] = {}
        self.refused: Counter[str] = Counter({reason: 0 for reason in REASONS})
        self.joined = 0
        self.skipped = 0
        self.resyncs = 0
        self.repeats = 0  # re-sent frames dropped (same first_sample, same samples)
        self.last_refusal = ''
        self._last_joined: int | None = None

    # -- set-up ---------------------------------------------------------------------------
    def add_input(self, name: str, channels: int | None, fs: float | None = None,
                  required: bool = True) -> FrameJoin:
        """Register an input; return self so that registrations chain.

        :param name: input name (unique).
        :param channels: expected C, or None for a non-frame payload with ``first_sample``.
        :param fs: expected sample rate [Hz] (default: the join's).
        :param required: whether a join waits for this input.
        """
        if name in self.inputs:
            raise ValueError(f'input {name!r} is already registered')
        self.inputs[name] = JoinInput(name, channels, fs if fs is not None else self.fs, required)
        return self

    # -- feeding --------------------------------------------------------------------------
    def offer(self, name: str, frame: Any) -> list[tuple[int, dict[str, Any]]]:
        """Offer one frame (a SignalFrame message, a Frame, or a payload with first_sample).

        :param name: the registered input it arrived on.
        :param frame: the message or decoded frame.
        :return: the sets completed by it, in order, as (first_sample, {name: frame}); each is
            also passed to ``on_join``. Empty if it completed none or was refused.
        """
        inp = self.inputs.get(name)
        if inp is None:
            raise KeyError(f'unknown join input {name!r}; registered: {", ".join(self.inputs)}')
        try:
            frame = self._validate(inp, frame)
            placed = self._place(inp, frame)
        except FrameError as err:
            self._refuse(name, err.reason, str(err))
            return []
        return [] if self.paced or not placed else self._fire()

    def take(self, first_sample: int) -> dict[str, Any] | None:
        """Paced consumers: take the set for ``first_sample`` now, complete or not.

        Meant for a join made with ``paced=True`` (otherwise :meth:`offer` fires first).

        Frames older than it are dropped and the join moves on to the next frame, so a frame of
        ``first_sample`` that arrives later is refused as stale.

        :param first_sample: the frame the caller is due to process.
        :return: the complete set, or None if a required input is missing (a miss).
        """
        if first_sample < self.next_first_sample:
            raise ValueError(f'take({first_sample}) after frame {self.next_first_sample} was '
                             'already expected')
        self._drop_before(first_sample)
        self.next_first_sample = first_sample
        found = self._pop_if_complete(first_sample, force=True)
        return found

    def refuse(self, name: str, err: FrameError) -> None:
        """Count a frame of input ``name`` that the caller decoded itself and found unfit."""
        self._refuse(name, err.reason, str(err))

    def realign(self, first_sample: int) -> None:
        """Restart at ``first_sample`` (the producers restarted their numbering there): forget
        every buffered frame and expect it next, even if it is behind. Counted as a resync."""
        for i in self.inputs.values():
            i.pending.clear()
            i.last = None
        self.resyncs += 1
        self.last_refusal = (f'resync (restart): expected first_sample {self.next_first_sample}'
                             f', re-aligned on {first_sample}')
        self.start = self.next_first_sample = first_sample
        self._last_joined = None

    def skip_to(self, first_sample: int) -> None:
        """Forget everything before ``first_sample`` and expect it next."""
        self._drop_before(first_sample)
        self.next_first_sample = max(self.next_first_sample, first_sample)

    # -- status ---------------------------------------------------------------------------
    @property
    def refused_total(self) -> int:
        """Number of refused frames, all reasons."""
        return sum(self.refused.values())

    def pending_count(self) -> int:
        """Number of frames buffered over all inputs."""
        return sum(len(i.pending) for i in self.inputs.values())

    def status(self) -> dict[str, int]:
        """Counters for diagnostics: joined, skipped, resyncs, repeats, pending,
        refused/<reason>."""
        out = {'joined': self.joined, 'skipped': self.skipped, 'resyncs': self.resyncs,
               'repeats': self.repeats, 'pending': self.pending_count(),
               'next_first_sample': self.next_first_sample}
        out.update({f'refused/{r}': n for r, n in self.refused.items()})
        return out

    # -- internals ------------------------------------------------------------------------
    def _validate(self, inp: JoinInput, frame: Any) -> Any:
        if inp.channels is None:
            if not hasattr(frame, 'first_sample'):
                raise TypeError(f'input {inp.name!r} needs a payload with a first_sample')
            return frame
        if isinstance(frame, Frame):
            check_frame(frame, inp.channels, inp.fs, self.frame_size)
        else:
            frame = decode_frame(frame, inp.channels, inp.fs, self.frame_size)
        if inp.fs is None and self.fs is None:
            inp.fs = frame.fs  # learn the rate from the first frame: later ones must match
        elif inp.fs is None and not math.isclose(frame.fs, self.fs, rel_tol=RATE_RTOL):
            raise FrameError('rate', f'sample rate {frame.fs} Hz, expected {self.fs} Hz')
        if self.frame_size is None:
            self.frame_size = frame.length
        return frame

    def _place(self, inp: JoinInput, frame: Any) -> bool:
        """Buffer a validated frame; False for a repeat (dropped), FrameError to refuse."""
        k = int(frame.first_sample)
        held = inp.pending.get(k, inp.last[1] if inp.last and inp.last[0] == k else None)
        if held is not None and same_frame(held, frame):
            self.repeats += 1
            if self.on_repeat is not None:
                self.on_repeat(inp.name, k)
            return False
        nxt = self.next_first_sample
        if k == self._last_joined:
            raise FrameError('duplicate', f'a second frame with first_sample {k} (already joined)')
        n = self.frame_size
        far_behind = self.resync and n is not None and k < nxt - self.max_pending * n
        if k < nxt and not far_behind:
            raise FrameError('stale', f'first_sample {k} is older than the next expected {nxt}')
        if n is not None and (k - self.start) % n:
            raise FrameError('gap', f'first_sample {k} is off the frame grid {self.start} + k*{n}')
        if k in inp.pending:
            raise FrameError('duplicate', f'a second frame with first_sample {k}')
        ahead = (k - nxt) // n if n else 0
        if self.resync:
            if len(inp.pending) >= self.max_pending:  # bounded: evict the oldest arrival
                old = next(iter(inp.pending))
                del inp.pending[old]
                self._refuse(inp.name, 'gap', f'first_sample {old} evicted unjoined (no '
                             'complete set for it)')
        elif ahead >= self.max_pending:
            raise FrameError('gap', f'first_sample {k} is {ahead} frames ahead of the next '
                             f'expected {nxt} (frames lost in between?)')
        inp.pending[k] = frame
        return True

    def _realign(self) -> bool:
        """resync: re-align on a complete set that is not the next expected one (see the
        module docstring); return whether it did."""
        required = [i for i in self.inputs.values() if i.required]
        if not required or self.frame_size is None:
            return False
        n, nxt = self.frame_size, self.next_first_sample
        complete = set(required[0].pending).intersection(*(i.pending for i in required[1:]))
        behind = sorted(k for k in complete if k < nxt - self.max_pending * n
                        and self.restarts)
        ahead = sorted(k for k in complete if k > nxt)
        if behind:  # a restarted producer: its numbering went back
            k, kind = behind[0], 'restart'
        elif ahead:  # the frames before the oldest complete set are lost
            k, kind = ahead[0], 'ahead'
            self.skipped += (k - nxt) // n
        else:
            return False
        self.resyncs += 1
        self.last_refusal = f'resync ({kind}): expected first_sample {nxt}, re-aligned on {k}'
        if self.on_resync is not None:
            self.on_resync(nxt, k, kind)
        # forget the frames before k and, after a restart, the old numbering's (>= nxt)
        old_from = nxt if kind == 'restart' else math.inf
        for i in self.inputs.values():
            for key in [key for key in i.pending if key < k or key >= old_from]:
                del i.pending[key]
        for i in self.inputs.values():
            i.last = None
        self.start = k  # the grid follows the producer (a restart may change it)
        self.next_first_sample = k
        self._last_joined = None
        return True

    def _fire(self) -> list[tuple[int, dict[str, Any]]]:
        done = []
        while True:
            k = self.next_first_sample
            found = self._pop_if_complete(k)
            if found is None and self.resync and self._realign():
                continue
            if found is None:
                return done
            done.append((k, found))
            if self.on_join is not None:
                self.on_join(k, found)

    def _pop_if_complete(self, k: int, force: bool = False) -> dict[str, Any] | None:
        if not self.inputs:
            return None
        if not all(k in i.pending for i in self.inputs.values() if i.required):
            if force:  # take(): the set is lost, the join moves on
                for i in self.inputs.values():
                    i.pending.pop(k, None)
                self._advance(k)
            return None
        found = {name: i.pending.pop(k) for name, i in self.inputs.items() if k in i.pending}
        for name, frame in found.items():
            self.inputs[name].last = (k, frame)
        self.joined += 1
        self._last_joined = k
        self._advance(k)
        return found

    def _advance(self, k: int) -> None:
        if self.frame_size is not None:
            self.next_first_sample = k + self.frame_size

    def _drop_before(self, first_sample: int) -> None:
        for i in self.inputs.values():
            for key in [key for key in i.pending if key < first_sample]:
                del i.pending[key]

    def _refuse(self, name: str, reason: str, message: str) -> None:
        self.refused[reason] += 1
        self.last_refusal = f'{name}: {message}'
        if self.on_refuse is not None:
            self.on_refuse(name, reason, message)


class PaceMonitor:
    """Free-running: did the frames of one stream come paced by the device clock?

    A frame is paced if it continues the one before it (``first_sample`` + N) and arrived at
    least half a frame period after it. :meth:`arrived` is true once the last ``run`` frames
    were all paced: the error of a frame depends on the drive of the frames before it (the I/O
    delay, the path's length), and a frame of a burst (a replayed backlog) was never driven.
    """

    def __init__(self, frame_size: int, fs: float, run: int = 3) -> None:
        """:param run: consecutive paced frames needed."""
        self.n, self.period = frame_size, frame_size / fs
        self.run = run
        self._last: tuple[int, float] | None = None
        self._count = 0

    def arrived(self, first_sample: int, now: float) -> bool:
        """Register a frame arriving at ``now`` [s, monotonic]; return whether it may adapt.

        A second arrival of the frame registered last (a re-send) changes nothing.
        """
        last = self._last
        if last is not None and first_sample == last[0]:
            return self._count >= self.run
        paced = (last is not None and first_sample == last[0] + self.n
                 and now - last[1] >= 0.5 * self.period)
        self._count = self._count + 1 if paced else 0
        self._last = (first_sample, now)
        return self._count >= self.run
