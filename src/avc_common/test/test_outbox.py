"""Outbox: the device loop's calls never wait for a stuck worker; order, drops, flush."""

from __future__ import annotations

import threading
import time

import pytest

from avc_common.outbox import Outbox


def test_calls_are_made_in_order() -> None:
    box, got = Outbox(100), []
    for i in range(50):
        box.put(got.append, i)
    assert box.flush(5.0)
    assert got == list(range(50)) and box.made == 50 and box.dropped == 0
    assert box.close()


def test_a_stuck_call_never_blocks_put_and_the_oldest_are_dropped() -> None:
    """A publish that waits for a frozen reader: put() returns at once, the outbox keeps the
    newest ``capacity`` calls, and once the call returns they are made in order."""
    release, got = threading.Event(), []
    box = Outbox(10)
    box.put(release.wait)  # the worker is stuck in this call
    time.sleep(0.05)
    t0 = time.perf_counter()
    for i in range(100):
        box.put(got.append, i)
    assert time.perf_counter() - t0 < 0.05  # (100 appends; a blocking put would take forever)
    assert box.pending == 10 and box.dropped == 90
    assert not box.flush(0.05)
    release.set()
    assert box.flush(5.0)
    assert got == list(range(90, 100))
    assert box.longest_call_s >= 0.05
    assert box.close()


def test_a_failing_call_is_counted_not_fatal() -> None:
    box, got = Outbox(10), []

    def boom() -> None:
        raise RuntimeError('publisher destroyed')

    box.put(boom)
    box.put(got.append, 1)
    assert box.flush(5.0) and got == [1]
    assert box.errors == ['RuntimeError: publisher destroyed']
    assert box.status()['outbox_made'] == 2
    assert box.close()


def test_close_drops_what_a_stuck_worker_cannot_make() -> None:
    release = threading.Event()
    box = Outbox(10)
    box.put(release.wait)
    box.put(print, 'never')
    assert not box.close(timeout=0.05)  # the worker is still in its call (a daemon thread)
    assert box.dropped == 1
    box.put(print, 'after close')  # ignored
    assert box.pending == 0
    release.set()


def test_capacity_must_be_positive() -> None:
    with pytest.raises(ValueError, match='capacity must be >= 1'):
        Outbox(0)
