"""Sweeps: many headless runs of one spec (sweep_spec.py), on a process pool or on Ray.

Both engines submit the same pure function, `run_case(case_spec) -> row` (or another
top-level function of the same shape, `run_sweep(run=...)`), one task per case and law.
Every row carries the case's view from its scene (`sight.SIGHT_COLUMNS`: the camera's
elevation, min |zeta . n| over its target pixels) after its parameters. Rows are appended
to DIR/results.csv as they finish, and the file is rewritten in case order (then law
order) at the end, so its order never depends on which run finished first. `--resume`
skips the (case, law) pairs already in the file.

The process engine's workers (`sweep_pool.WorkerPool`) can be started first: the command
starts them before it reads the spec, so that their imports overlap the parent's; each
runs case after case (no per-case import). The figures are drawn after the runs (matplotlib
imported on a thread meanwhile), or not at all (`figures=False`).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import importlib
import os
import pathlib
import sys
import threading
import time
from collections.abc import Callable, Iterable

from ..errors import ConfigError
from .sight import SIGHT_COLUMNS, sight
from .sweep_pool import WorkerPool, check_workers
from .sweep_spec import Case, SweepSpec, succeeded

ENGINES = ("process", "ray")
RAY_OBJECT_STORE_BYTES = 100 * 1024**2  # a local Ray's object store: rows are small
HEAD = ("case", "case_id", "law")  # results.csv's first columns, then the case's parameters
# and its sight (SIGHT_COLUMNS),
TAIL = ("success", "refused", "error", "wall_s", "cpu_s")  # then the metrics, then these
RESULTS = "results.csv"


def is_timing_column(name: str) -> bool:
    """Columns that measure the machine, not the run: they differ between two runs of the
    same spec (`real_time_factor`, the loop's compute per tick `compute_*`, and every name
    ending in `_s`)."""
    return name == "real_time_factor" or name.startswith("compute_") or name.endswith("_s")


def case_sight(case: Case) -> dict:
    """The case's view from its scene (`sight.sight`): its SIGHT_COLUMNS."""
    from ..sim.scenario import scenario_from_dict

    return sight(scenario_from_dict(case.doc))


def case_specs(spec: SweepSpec) -> list[dict]:
    """One plain dict per run (case x law) of the cases the rig does not refuse, in case
    order then law order: what `run_case` needs, picklable for any engine."""
    specs = []
    for c in spec.cases:
        if c.refused:
            continue
        view = case_sight(c)
        specs += [{"case": c.index, "case_id": c.case_id, "law": law, "vision": spec.vision,
                   "params": c.params, "sight": view, "doc": c.doc} for law in spec.laws]
    return specs


def refused_rows(spec: SweepSpec) -> list[dict]:
    """The results.csv rows of the cases the rig refuses at their start (never run): no
    metrics, `refused` = the rig's reason."""
    return [{"case": c.index, "case_id": c.case_id, "law": law, **c.params, **case_sight(c),
             "success": False, "refused": c.refused, "error": ""}
            for c in spec.cases if c.refused for law in spec.laws]


def case_row(case_spec: dict) -> dict:
    """A row's first columns: case, case_id, law, the parameters and the sight."""
    return {"case": case_spec["case"], "case_id": case_spec["case_id"],
            "law": case_spec["law"], **case_spec["params"], **case_spec.get("sight", {})}


def run_case(case_spec: dict) -> dict:
    """Run one case with one law headless; its results.csv row: case, case_id, law, the
    case's parameters, every metric of `sim.runner.compute_metrics`, success, error (empty,
    or the exception a run raised: the sweep goes on), wall_s and cpu_s [s] (the worker's
    wall and CPU time for the case, set-up included)."""
    from ..sim.runner import run
    from ..sim.scenario import scenario_from_dict

    return case_result(case_spec, lambda spec: run(scenario_from_dict(spec["doc"]),
                                                   vision=spec["vision"], law=spec["law"]))


def case_result(case_spec: dict, measure: Callable[[dict], dict]) -> dict:
    """The row of one (case, law): `case_row`, then the metrics `measure(case_spec)` gives
    (its "law" is the row's own) and success; a run that raises is a row with its error,
    and the sweep goes on; wall_s and cpu_s [s] the worker's time, set-up included."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    row = case_row(case_spec)
    try:
        metrics = measure(case_spec)
        metrics.pop("law", None)
        row.update(metrics)
        row.update(success=succeeded(metrics), refused="", error="")
    except Exception as exc:  # noqa: BLE001  a run that raises is a result, not the end
        row.update(success=False, refused="", error=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - t0
    row["cpu_s"] = time.process_time() - cpu0
    return row


# -- engines ------------------------------------------------------------------------------
FIGURE_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg")  # 0.4 s here


def _import_meanwhile(modules: Iterable[str]) -> threading.Thread:
    """Import `modules` on a thread of their own, started as the runs start: the parent only
    waits for rows then, so that the figures drawn after the runs do not wait for them."""
    def load() -> None:
        with contextlib.suppress(ImportError):  # drawing raises it again, and says why
            for name in modules:
                importlib.import_module(name)

    thread = threading.Thread(target=load, name="import-figures", daemon=True)
    thread.start()
    return thread


def _run_process(specs: list[dict], pool: WorkerPool | None, workers: int,
                 on_row: Callable[[dict], None], run: Callable[[dict], dict] = run_case) -> None:
    """On `pool`, or on a pool of `workers` started here and closed after."""
    if pool is not None:
        pool.run(specs, run, on_row)
        return
    with WorkerPool(workers) as own:
        own.run(specs, run, on_row)


def _run_ray(specs: list[dict], workers: int, address: str | None,
             on_row: Callable[[dict], None], run: Callable[[dict], dict] = run_case) -> None:
    """Ray tasks: an existing cluster at `address`, or a local Ray of `workers` CPUs started
    here (no dashboard, a small object store) and shut down after."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--engine ray needs Ray, the optional extra: "
                          "pip install 'hvfc_viewer[cluster]'") from None
    started = not ray.is_initialized()
    if started and address:
        ray.init(address=address)
    elif started:
        ray.init(num_cpus=workers, object_store_memory=RAY_OBJECT_STORE_BYTES,
                 include_dashboard=False)
    try:
        task = ray.remote(num_cpus=1)(run)
        pending = [task.remote(s) for s in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                on_row(ray.get(ref))
    finally:
        if started:
            ray.shutdown()


# -- results.csv --------------------------------------------------------------------------
def _cell(value) -> str:
    return "" if value is None else str(value)  # str(float) is the shortest exact repr


class ResultsFile:
    """DIR/results.csv: rows appended as runs finish (the whole file rewritten when a row
    brings new columns), and rewritten in case order by `finish`."""

    def __init__(self, path: pathlib.Path, spec: SweepSpec, resume: bool) -> None:
        self.path, self.spec = path, spec
        self.rows: list[dict] = []
        self.columns: list[str] = []
        if path.exists():
            if not resume:
                raise ConfigError(f"{path} exists: pass --resume to continue that sweep, "
                                  f"or give another --out")
            self._read()

    def _read(self) -> None:
        with self.path.open(newline="") as f:
            reader = csv.DictReader(f)
            self.columns = list(reader.fieldnames or [])
            self.rows = list(reader)
        missing = [c for c in (*HEAD, *self.spec.param_columns, *TAIL) if c not in self.columns]
        if missing:
            raise ConfigError(f"{self.path} lacks the columns {missing} of this spec: it was "
                              f"written by another spec; give another --out")
        ids = {c.case_id for c in self.spec.cases}
        foreign = sorted({r["case_id"] for r in self.rows} - ids)
        if foreign:
            raise ConfigError(f"{self.path} holds {len(foreign)} cases that are not in this spec "
                              f"(e.g. case_id {foreign[0]}): it was written by another spec or "
                              f"base scenario; give another --out")

    def done(self) -> set[tuple[str, str]]:
        """(case_id, law) of the rows already there without an error."""
        return {(r["case_id"], r["law"]) for r in self.rows if not r["error"]}

    def _write_all(self, rows: Iterable[dict]) -> None:
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for r in rows:
                w.writerow([_cell(r.get(c)) for c in self.columns])
        os.replace(tmp, self.path)

    def add(self, row: dict) -> None:
        self.rows.append(row)
        new = [c for c in row if c not in self.columns]
        if new or not self.path.exists():
            self.columns = _ordered(self.columns + new, self.spec.param_columns)
            self._write_all(self.rows)
            return
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([_cell(row.get(c)) for c in self.columns])

    def finish(self) -> list[dict]:
        """Rewrite the file: one row per (case, law), the last one run, in case order then
        law order. Returns those rows."""
        index = {c.case_id: c.index for c in self.spec.cases}
        laws = {law: i for i, law in enumerate(self.spec.laws)}
        last = {}
        for r in self.rows:
            last[(r["case_id"], r["law"])] = r
        rows = sorted(last.values(), key=lambda r: (index[r["case_id"]], laws.get(r["law"], 99)))
        for r in rows:  # the case's index in this spec (a resumed file keeps its ids)
            r["case"] = index[r["case_id"]]
        self.columns = _ordered(self.columns, self.spec.param_columns)
        self._write_all(rows)
        self.rows = rows
        return rows


def _ordered(columns: list[str], params: tuple[str, ...]) -> list[str]:
    head = [*HEAD, *params, *(c for c in SIGHT_COLUMNS if c in columns)]
    middle = [c for c in columns if c not in head and c not in TAIL]
    return head + middle + list(TAIL)


# -- progress -----------------------------------------------------------------------------
def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


class Progress:
    """A progress bar with the elapsed time and an ETA, on stderr: redrawn in place on a
    terminal, a line at most every 10 s (and at the end) otherwise."""

    def __init__(self, total: int, stream=None, width: int = 30) -> None:
        self.total, self.done, self.failed, self.width = total, 0, 0, width
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = self._last = time.monotonic()

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        frac = self.done / self.total if self.total else 1.0
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        bar = "#" * int(frac * self.width) + "." * (self.width - int(frac * self.width))
        failed = f", {self.failed} raised" if self.failed else ""
        eta_text = _clock(eta) if self.done else "?"
        return (f"[{bar}] {self.done}/{self.total} runs{failed}  {100 * frac:3.0f} %  "
                f"elapsed {_clock(elapsed)}  ETA {eta_text}")

    def step(self, row: dict) -> None:
        self.done += 1
        self.failed += bool(row.get("error"))
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line())
            if self.done == self.total:
                self.stream.write("\n")
        elif now - self._last >= 10.0 or self.done == self.total:
            self.stream.write(self.line() + "\n")
            self._last = now
        self.stream.flush()


# -- the sweep ----------------------------------------------------------------------------
@dataclasses.dataclass
class SweepResult:
    rows: list[dict]  # results.csv's rows, in its order
    ran: int  # runs made now (the rest were in results.csv already)
    errors: int  # rows whose run raised
    refused: int  # rows of cases the rig refuses at their start (not run)
    out: pathlib.Path
    figures: list[pathlib.Path]


def run_sweep(spec: SweepSpec, out: str | pathlib.Path, workers: int | None = None,
              engine: str = "process", address: str | None = None, resume: bool = False,
              progress: bool = True, run: Callable[[dict], dict] = run_case,
              figures: bool = True, pool: WorkerPool | None = None) -> SweepResult:
    """Run every (case, law) of `spec` not yet in OUT/results.csv on `engine`, then write
    OUT/summary.md and, unless `figures` is False, the figures (sweep_figures.py), after
    the runs. `run`: the task, a top-level function (picklable) of a case spec to its row,
    `run_case` or one of its shape. `pool`: the process engine's workers, started earlier
    (`WorkerPool`; left open); `workers` is then the pool's, and otherwise 2 by default."""
    from .sweep_figures import write_figures, write_summary

    if engine not in ENGINES:
        raise ConfigError(f"engine: expected one of {ENGINES}, got {engine!r}")
    if pool is not None and engine != "process":
        raise ConfigError("a WorkerPool is the process engine's: pass none with engine ray")
    if pool is not None and workers not in (None, pool.workers):
        raise ConfigError(f"workers: {workers!r}, but the pool has {pool.workers}")
    workers = pool.workers if pool is not None else 2 if workers is None else workers
    check_workers(workers)
    if address and engine != "ray":
        raise ConfigError("--address is for --engine ray")
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = ResultsFile(out / RESULTS, spec, resume)
    done = results.done()
    refused = refused_rows(spec)
    for row in refused:
        if (row["case_id"], row["law"]) not in done:
            results.add(row)
    todo = [s for s in case_specs(spec) if (s["case_id"], s["law"]) not in done]
    n_all = len(spec.cases) * len(spec.laws)
    where = f"Ray at {address}" if address else f"{workers} workers, {engine} engine"
    if progress:
        print(f"hvfc sweep: {len(spec.cases)} cases x {len(spec.laws)} laws = {n_all} rows: "
              f"{len(refused)} refused by the rig at their start (not run), "
              f"{n_all - len(refused) - len(todo)} in {results.path} already, {len(todo)} to "
              f"run; {where}", file=sys.stderr)
    bar = Progress(len(todo)) if progress else None
    t0 = time.perf_counter()

    def on_row(row: dict) -> None:
        results.add(row)
        if bar is not None:
            bar.step(row)

    meanwhile = _import_meanwhile(FIGURE_MODULES) if figures and todo else None
    if todo:
        if engine == "process":
            _run_process(todo, pool, workers, on_row, run)
        else:
            _run_ray(todo, workers, address, on_row, run)
    rows = results.finish()
    wall = time.perf_counter() - t0
    errors = sum(1 for r in rows if r["error"])
    if meanwhile is not None:
        meanwhile.join()
    drawn = write_figures(spec, rows, out) if figures else []
    write_summary(spec, rows, out, drawn, ran=len(todo), wall_s=wall, engine=where)
    return SweepResult(rows=rows, ran=len(todo), errors=errors, refused=len(refused), out=out,
                       figures=drawn)
