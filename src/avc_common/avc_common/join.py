"""The frame join: the one mechanism by which every node aligns its inputs (pure Python).

Inputs are registered by name with their expected channel count and sample rate. Frames are
keyed by ``first_sample``; a join *fires* when every required input has its frame for the next
expected ``first_sample``, strictly in sequence order (frame k never before frame k - 1), and the
join then expects ``first_sample + N``. Frames that do not fit are refused and counted per reason
(:data:`avc_common.frames.REASONS`):

* ``channels``, ``length``, ``rate``, ``non-finite``: the frame's shape, rate or values;
* ``duplicate``: a second frame for a ``first_sample`` already held (or already joined);
* ``stale``: a frame older than the next expected one (out of order, or too late: a paced
  consumer already moved on with :meth:`FrameJoin.take`);
* ``gap``: a frame not on the grid ``start + k N``, or too far ahead to be buffered (the frames in
  between are lost). With ``resync=True`` a far-ahead frame instead declares the missing frames
  lost (each counted as a gap) and the join moves on; lock-step graphs keep the default (refuse).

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

from avc_common.frames import RATE_RTOL, REASONS, Frame, FrameError, check_frame, decode_frame

#: Called with the first_sample and {input name: frame} of each complete set.
JoinCallback = Callable[[int, dict[str, Any]], None]
#: Called with (input name, reason, message) for each refused frame.
RefuseCallback = Callable[[str, str, str], None]


@dataclass
class JoinInput:
    """One registered input of a join.

    :param name: input name (used as key of the joined set and in messages).
    :param channels: expected channel count, or None for payloads that are not frames.
    :param fs: expected sample rate [Hz], or None (any; the join's rate if it has one).
    :param required: whether a join waits for it; optional inputs are included when present.
    :param pending: frames held, by first_sample.
    """

    name: str
    channels: int | None
    fs: float | None
    required: bool = True
    pending: dict[int, Any] = field(default_factory=dict)


class FrameJoin:
    """Seq-aligned join of named frame streams; see the module docstring."""

    def __init__(self, frame_size: int | None = None, fs: float | None = None, start: int = 0,
                 max_pending: int = 8, resync: bool = False, paced: bool = False,
                 on_join: JoinCallback | None = None,
                 on_refuse: RefuseCallback | None = None) -> None:
        """Create an empty join.

        :param frame_size: N, or None to learn it from the first accepted frame.
        :param fs: sample rate [Hz] every frame input must have (None: per input, or any).
        :param start: first_sample of the first frame to join.
        :param max_pending: frames buffered ahead of the next expected one, per input (>= 1).
        :param resync: on a frame too far ahead, skip the missing frames instead of refusing it.
        :param paced: never fire from :meth:`offer`; the consumer calls :meth:`take` on its own
            schedule (free-running plant, hardware bridge).
        :param on_join: callback for each complete set, in sequence order.
        :param on_refuse: callback for each refused frame (for a throttled log line).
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
        self.paced = paced
        self.on_join = on_join
        self.on_refuse = on_refuse
        self.inputs: dict[str, JoinInput] = {}
        self.refused: Counter[str] = Counter({reason: 0 for reason in REASONS})
        self.joined = 0
        self.skipped = 0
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
            self._place(inp, frame)
        except FrameError as err:
            self._refuse(name, err.reason, str(err))
            return []
        return [] if self.paced else self._fire()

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
        """Counters for diagnostics: joined, skipped, pending, refused/<reason>."""
        out = {'joined': self.joined, 'skipped': self.skipped, 'pending': self.pending_count(),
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

    def _place(self, inp: JoinInput, frame: Any) -> None:
        k = int(frame.first_sample)
        nxt = self.next_first_sample
        if k == self._last_joined:
            raise FrameError('duplicate', f'a second frame with first_sample {k} (already joined)')
        if k < nxt:
            raise FrameError('stale', f'first_sample {k} is older than the next expected {nxt}')
        n = self.frame_size
        if n is not None and (k - self.start) % n:
            raise FrameError('gap', f'first_sample {k} is off the frame grid {self.start} + k*{n}')
        if k in inp.pending:
            raise FrameError('duplicate', f'a second frame with first_sample {k}')
        ahead = (k - nxt) // n if n else 0
        if ahead >= self.max_pending:
            if not self.resync:
                raise FrameError('gap', f'first_sample {k} is {ahead} frames ahead of the next '
                                 f'expected {nxt} (frames lost in between?)')
            new_next = k - (self.max_pending - 1) * n
            lost = (new_next - nxt) // n
            self.refused['gap'] += lost
            self.skipped += lost
            self.last_refusal = f'{inp.name}: skipped {lost} incomplete frame(s) before {new_next}'
            self.skip_to(new_next)
        inp.pending[k] = frame

    def _fire(self) -> list[tuple[int, dict[str, Any]]]:
        done = []
        while True:
            k = self.next_first_sample
            found = self._pop_if_complete(k)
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
