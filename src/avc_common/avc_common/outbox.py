"""Outbox: a device loop's publishes made by a thread of their own (pure Python).

A DDS publish can block for as long as a reader is frozen. Seen here (Fast DDS, its default
shared-memory transport): with the controller stopped by SIGSTOP, the hardware bridge's device
thread sat in ``publish`` of ``plant/reference`` (the controller is one of its readers) for the
whole second the test waited (faulthandler's stack of the bridge, test_hardware_loopback's E-stop
test; 1 run in 6 with a CPU hog, once in CI). A device loop that publishes directly stops stepping
the device meanwhile: no output frame is written, the bridge's miss policy cannot act. With an
outbox the device loop only appends (a deque and a notify: it never waits for DDS); one worker
thread makes the calls in their order. If the worker is stuck for longer than the outbox holds,
the oldest calls are dropped and counted (``dropped``): the loop stays on time and the
subscribers see a gap, which their joins detect.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any


class Outbox:
    """FIFO of calls made by one worker thread; see the module docstring."""

    def __init__(self, capacity: int, name: str = 'outbox') -> None:
        """:param capacity: calls held at most (then the oldest is dropped), >= 1.
        :param name: the worker thread's name."""
        if capacity < 1:
            raise ValueError(f'capacity must be >= 1, got {capacity}')
        self.capacity = capacity
        self._calls: deque[tuple[Callable[..., Any], tuple[Any, ...]]] = deque()
        self._cv = threading.Condition()
        self._closed = False
        self._busy = False
        self.dropped = 0  # calls dropped unmade (the worker was stuck)
        self.made = 0
        self.longest_call_s = 0.0  # the longest single call (a blocked publish shows here)
        self.errors: list[str] = []  # the first calls that raised (type: message)
        self._worker = threading.Thread(target=self._run, name=name, daemon=True)
        self._worker.start()

    def put(self, fn: Callable[..., Any], *args: Any) -> None:
        """Queue ``fn(*args)``; never waits for the worker."""
        with self._cv:
            if self._closed:
                return
            self._calls.append((fn, args))
            if len(self._calls) > self.capacity:
                self._calls.popleft()
                self.dropped += 1
            self._cv.notify_all()

    def flush(self, timeout: float) -> bool:
        """Wait until every queued call was made; False after ``timeout`` seconds."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._calls and not self._busy, timeout)

    def close(self, timeout: float = 2.0) -> bool:
        """Make the queued calls (for up to ``timeout``), drop the rest, stop the worker;
        return whether it ended (a call stuck in DDS keeps it: it is a daemon thread)."""
        self.flush(timeout)
        with self._cv:
            self._closed = True
            self.dropped += len(self._calls)
            self._calls.clear()
            self._cv.notify_all()
        self._worker.join(timeout=0.5)
        return not self._worker.is_alive()

    @property
    def pending(self) -> int:
        """Calls queued now."""
        return len(self._calls)

    def status(self) -> dict[str, Any]:
        """Counters for diagnostics."""
        return {'outbox_made': self.made, 'outbox_dropped': self.dropped,
                'outbox_pending': self.pending,
                'outbox_longest_call_ms': round(self.longest_call_s * 1e3, 3)}

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._calls or self._closed)
                if self._closed:
                    return
                fn, args = self._calls.popleft()
                self._busy = True
            t0 = time.perf_counter()
            try:
                fn(*args)
            except Exception as err:  # a publish after shutdown, ...: counted, never fatal
                if len(self.errors) < 5:
                    self.errors.append(f'{type(err).__name__}: {err}')
            dt = time.perf_counter() - t0
            with self._cv:
                self._busy = False
                self.made += 1
                self.longest_call_s = max(self.longest_call_s, dt)
                self._cv.notify_all()
