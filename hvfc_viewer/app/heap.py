"""The server's memory kept to its size while browsers come and go.

A browser that leaves leaves cyclic garbage behind in viser's and websockets' teardown:
the tracebacks of its cancelled tasks, the frames of viser's message producer, message
buffers. Python's collector takes cycles back only in a full pass, and with the startup
heap in its reach (the model, the compiled kernels, the page's handles: ~180,000 objects)
a full pass is rare and holds the interpreter's lock for tens of ms.

- `freeze_startup_heap` moves the heap the server starts with out of the collector's
  reach (`gc.freeze`). Full passes then walk only what came after, so they run often and
  take a few ms. `thaw_heap` gives it back when the server stops.
- `MemoryTrim` hands the memory freed after a browser left back to the system (glibc's
  `malloc_trim`), which otherwise keeps it in its per-thread arenas. It runs on a thread
  of its own, at most once per `TRIM_PERIOD`, and the call does not hold the
  interpreter's lock (ctypes releases it), so the loop keeps ticking.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import threading

TRIM_DELAY = 1.0  # [s] after a browser leaves: its teardown's garbage is collected first
TRIM_PERIOD = 5.0  # [s] at most one trim in this time


def freeze_startup_heap() -> None:
    """Collect, then move every object alive now out of the collector's reach."""
    gc.collect()
    gc.freeze()
    gc.collect()  # an empty old generation: the next full passes are due soon, and cheap


def thaw_heap() -> None:
    """Give the frozen objects back to the collector (those of a stopped server among them)."""
    gc.unfreeze()


def _malloc_trim():
    """glibc's `malloc_trim`, or None where the C library has none (macOS, musl)."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


class MemoryTrim:
    """Returns freed memory to the system a moment after each `request` (module docstring)."""

    def __init__(self) -> None:
        self._trim = _malloc_trim()
        self._wanted = threading.Event()
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None
        self._starting = threading.Lock()  # (browsers leave on several of viser's threads)
        self.trims = 0  # trims done

    @property
    def can_trim(self) -> bool:
        """Whether this C library trims (glibc does)."""
        return self._trim is not None

    def request(self) -> None:
        """Ask for a trim (a browser has left); requests within a period make one trim."""
        if not self.can_trim or self._stopped.is_set():
            return
        with self._starting:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="hvfc-memory-trim",
                                                daemon=True)
                self._thread.start()
        self._wanted.set()

    def _run(self) -> None:
        while not self._stopped.is_set():
            if not self._wanted.wait(0.5):
                continue
            if self._stopped.wait(TRIM_DELAY):
                return
            self._wanted.clear()
            self._trim(0)
            self.trims += 1
            self._stopped.wait(TRIM_PERIOD - TRIM_DELAY)

    def stop(self) -> None:
        self._stopped.set()
        with self._starting:
            thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(2.0)
