"""What a run keeps for its record: the 1 kHz log, the events and the camera frames.

A headless run logs from its start; the page logs only while it records (its record
button): an unrecorded page left running for hours keeps nothing. While recording, a
writer drains what was kept since its last look (`drain`), so the record streams to disk
(sim/record.py `RecordStream`) and a crash loses at most the last moments.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .log import ROW_WIDTH, Log

TIMED_TICKS = 1 << 16  # the loop's compute per tick is kept for this many last ticks
CPU_EVERY = 16  # ... and timed on the CPU clock one tick in this many (TickTimes)
RECORD_CHUNK_S = 60.0  # [s] a page record's log grows by this much at a time
Clock = Callable[[], "tuple[float, int]"]  # (the plant's time [s], the loop's tick)


class RunLog:
    """The log, the events and the camera frames of a run, while it is logged."""

    def __init__(self, clock: Clock, dt: float, capacity: int | None) -> None:
        """`capacity`: ticks to allocate for a headless run's log; None: no log until
        `start` (the page)."""
        self._clock, self.dt = clock, dt
        self.log: Log | None = Log(capacity) if capacity is not None else None
        self.events: list[dict] = []
        self.frames: list[tuple] = []  # (index, t_exposure, t_delivery, found, u, v)
        self.recording = False  # the page's recording is under way
        self._drained = (0, 0, 0)

    @property
    def logging(self) -> bool:
        return self.log is not None

    def note(self, kind: str, **data) -> None:
        """An event `kind` with its data, at the plant's time and tick (only while logging)."""
        if self.log is None:
            return
        t, tick = self._clock()
        self.events.append({"t": t, "tick": tick, "kind": kind, **data})

    def start(self) -> None:
        """Log from the next tick on, with the events and frames afresh (a reset while
        recording does not clear the log: the record goes on)."""
        self.log = Log(int(round(RECORD_CHUNK_S / self.dt)))
        self.events, self.frames = [], []
        self.recording = True
        self._drained = (0, 0, 0)

    def stop(self) -> tuple[Log, list, list]:
        """Stop logging; returns what was logged (the log, the events, the frames)."""
        parts = (self.log, self.events, self.frames)
        self.log, self.recording = None, False
        self.events, self.frames = [], []
        return parts

    def drain(self) -> tuple[np.ndarray, list, list]:
        """The log rows (a copy), events and frames kept since the last drain (nothing
        before the first logged tick)."""
        log = self.log
        if not self.recording or log is None or log.n == 0:
            return np.empty((0, ROW_WIDTH)), [], []
        n_rows, n_events, n_frames = self._drained
        self._drained = (log.n, len(self.events), len(self.frames))
        return log.rows_since(n_rows), self.events[n_events:], self.frames[n_frames:]

    def restart(self) -> None:
        """A reset: a headless run's log starts again (a recording goes on)."""
        if self.log is not None and not self.recording:
            self.log.n = 0


class TickTimes:
    """The loop's own compute per tick [s] (a robot's read() returned to its write()), for
    the run's metrics: on the wall clock (what a robot waits for), every tick, and on the
    loop thread's CPU clock (the work itself, without the time other processes took the
    CPU), every CPU_EVERY-th tick only: reading that clock is a system call (1-6 us here,
    against 0.06 us for the wall clock), and a sample of one tick in CPU_EVERY estimates
    the same percentiles. The last TIMED_TICKS ticks' (65 s at 1 kHz)."""

    def __init__(self) -> None:
        self._wall, self._cpu = np.zeros(TIMED_TICKS), np.zeros(TIMED_TICKS // CPU_EVERY)
        self.ticks = 0  # timed so far
        self._cpu_ticks = 0  # of which on the CPU clock too

    def cpu_start(self) -> float:
        """The thread's CPU clock [s] if this tick is one to time on it, else -1."""
        return time.thread_time() if self.ticks % CPU_EVERY == 0 else -1.0

    def add(self, wall: float, cpu_began: float) -> None:
        """This tick's wall time [s]; `cpu_began`: what `cpu_start` returned."""
        k = self.ticks % TIMED_TICKS
        self._wall[k] = wall
        self.ticks += 1
        if cpu_began >= 0.0:
            self._cpu[self._cpu_ticks % len(self._cpu)] = time.thread_time() - cpu_began
            self._cpu_ticks += 1

    def times(self, cpu: bool = False) -> np.ndarray:
        """[s] oldest first: the wall clock's (each tick), or the CPU's (its sample)."""
        s, n = (self._cpu, self._cpu_ticks) if cpu else (self._wall, self.ticks)
        if n <= len(s):
            return s[:n].copy()
        k = n % len(s)
        return np.concatenate([s[k:], s[:k]])
