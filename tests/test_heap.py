"""The server's heap: the startup heap frozen out of the collector's reach and given back,
and the memory trim after browsers leave (one per period, on its own thread)."""

from __future__ import annotations

import gc
import time
import weakref

import pytest

from hvfc_viewer.app import heap


class Node:
    def __init__(self) -> None:
        self.other: Node | None = None


def cycle() -> weakref.ref:
    """A reference cycle nobody holds (as a browser's teardown leaves), and a weak ref to it."""
    a, b = Node(), Node()
    a.other, b.other = b, a
    return weakref.ref(a)


@pytest.fixture
def frozen():
    heap.freeze_startup_heap()
    yield
    heap.thaw_heap()
    gc.collect()


def test_the_startup_heap_is_frozen_and_given_back(frozen):
    assert gc.get_freeze_count() > 1000
    heap.thaw_heap()
    assert gc.get_freeze_count() == 0


def test_garbage_made_after_the_freeze_is_collected(frozen):
    gone = cycle()
    assert gone() is not None
    gc.collect()
    assert gone() is None


def test_garbage_frozen_with_the_startup_heap_waits_for_the_thaw():
    held = cycle()
    node = held()
    heap.freeze_startup_heap()
    try:
        del node
        gc.collect()
        assert held() is not None  # frozen: out of the collector's reach
    finally:
        heap.thaw_heap()
    gc.collect()
    assert held() is None


def test_requests_within_a_period_make_one_trim(monkeypatch):
    monkeypatch.setattr(heap, "TRIM_DELAY", 0.05)
    monkeypatch.setattr(heap, "TRIM_PERIOD", 0.5)
    trims = []
    trim = heap.MemoryTrim()
    trim._trim = trims.append  # records the call instead of trimming
    try:
        for _ in range(20):
            trim.request()
        deadline = time.monotonic() + 5.0
        while not trims and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # within the period: no second trim
        assert trims == [0] and trim.trims == 1
        trim.request()
        deadline = time.monotonic() + 5.0
        while len(trims) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert trims == [0, 0]
    finally:
        trim.stop()
    assert trim._thread is None
    trim.request()  # a stopped trim takes no more requests
    assert trim._thread is None


def test_the_trim_runs_where_the_c_library_has_it():
    trim = heap.MemoryTrim()
    try:
        if not trim.can_trim:
            pytest.skip("this C library has no malloc_trim")
        trim.request()
        deadline = time.monotonic() + heap.TRIM_DELAY + 5.0
        while trim.trims == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert trim.trims == 1
    finally:
        trim.stop()
