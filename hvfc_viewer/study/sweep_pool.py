"""The process engine's workers, started before anything else a sweep's parent does.

A sweep's fixed time is mostly imports: the parent's (to read and check the spec) and each
worker's (a spawned process imports the package anew, about 1 s here). `WorkerPool`
starts every worker at once, in the background, and this module imports none of the
simulator, so that the command (`hvfc sweep`) starts the pool first and the workers'
imports overlap the parent's. Each worker warms once as it starts (`warm_worker`) and then
runs case after case: no per-case import.
"""

from __future__ import annotations

import atexit
import contextlib
import os
from collections.abc import Callable

from ..errors import ConfigError

WARM_UP_S = 0.01  # [s] simulated by a worker's warm-up run: 10 ticks


def check_workers(workers) -> None:
    """An integer >= 1, or ConfigError naming `workers`."""
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ConfigError(f"workers: expected an integer >= 1, got {workers!r}")


def warm_worker() -> None:
    """A worker's warm-up: the modules every case needs (study.sweep, the runner), then one
    10-tick run of the default scenario (projected vision), which imports what a first run
    imports (the meshes, numpy.ma) and fills numba's dispatch caches, so that no case pays
    for them. A case's result does not depend on it (tested). A warm-up that fails leaves
    the cases to say why."""
    from ..sim.runner import run
    from ..sim.scenario import load_scenario
    from . import sweep  # noqa: F401  (run_case's module: the sight, the spec's success)

    with contextlib.suppress(Exception):
        run(load_scenario("default"), vision="project", duration=WARM_UP_S)


def _start_worker(warm: bool) -> None:
    """A worker's start (the pool's initializer): warmed if `warm`; and its exit made quick:
    once multiprocessing has finished with it, the interpreter ends without tearing its
    modules down (numba's, MuJoCo's: 0.3 s a worker here), which nothing needs."""
    atexit.register(os._exit, 0)
    if warm:
        warm_worker()


def _started() -> None:
    """The task that makes a worker start: the executor spawns a process per task submitted."""


class WorkerPool:
    """`workers` spawned processes (no fork of a process that may hold threads or a GL
    context), each warmed once as it starts (`warm_worker`; `warm=False`: not) and kept for
    every case. All start here, at once, and import in the background. A context manager:
    closed at its end, or ended at once (`abort`) when it ends by an exception;
    `sweep.run_sweep(pool=...)` uses it and leaves it open."""

    def __init__(self, workers: int, warm: bool = True) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        check_workers(workers)
        self.workers = workers
        self.executor = ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_worker, initargs=(warm,))
        for _ in range(workers):
            self.executor.submit(_started)

    def run(self, specs: list[dict], run: Callable[[dict], dict],
            on_row: Callable[[dict], None]) -> None:
        """`run(spec)` for every spec on the workers, `on_row` called with each row as it
        comes. A failure or an interrupt ends the pool (`abort`) and is raised."""
        from concurrent.futures import as_completed

        try:
            for fut in as_completed([self.executor.submit(run, s) for s in specs]):
                on_row(fut.result())
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """End the workers now: the queued cases cancelled, the running ones stopped."""
        processes = list((getattr(self.executor, "_processes", None) or {}).values())
        self.executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()

    def close(self) -> None:
        """Let the workers finish what they run, and exit."""
        self.executor.shutdown(wait=True)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()


def start_pool(engine: str, workers: int) -> WorkerPool | contextlib.nullcontext:
    """What to start before anything else: a `WorkerPool` for the process engine; for Ray,
    nothing (a context manager giving None)."""
    return WorkerPool(workers) if engine == "process" else contextlib.nullcontext()
