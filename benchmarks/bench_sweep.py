"""Sweep benchmark: cases per minute with 1 and 2 workers, against the machine's own ceiling.

    python benchmarks/bench_sweep.py [--cases N] [--duration S] [--repeat R] [--pairs P]
                                     [--engine E] [--figures]

In the same run, alternating (the order flips every repeat, so that a change of the
machine's load falls on both sides):

- the sweep: `hvfc sweep` as a user runs it (its own process: the imports, the pool's
  start, results.csv and summary.md; the figures only with --figures), on N cases of the
  default scenario (assets/scenarios/default.toml, `vision = "project"`, law hvfc) that
  differ only in `seed` (the camera-noise seed; the default camera has no noise, so every
  case is the same run), with 1 worker and with 2, R times each; a figure is its whole
  wall time, from the command's start to its exit;
- the machine's ceiling: two independent `hvfc run` of one case (the same scenario, vision,
  law and duration), one after the other (series) and both at once (parallel), P times
  each per repeat. series / parallel is what two cores give two independent runs, imports
  and the cores' sharing included: the most a sweep's second worker can give.

Printed: per repeat each figure and the 1-minute load average after it, and the repeat's
own speedup, ceiling and efficiency (its sweeps and pairs ran within a minute); then the
medians:
cases per minute and one case's wall and CPU time inside a worker (`wall_s`, `cpu_s` of
results.csv; a run is single-threaded, so cpu_s / wall_s is the share of a core it got),
the sweep's speedup (2-worker / 1-worker cases per minute), the ceiling (series time /
parallel time) and the sweep's efficiency: speedup / ceiling, of the medians and the
median of the repeats' own (the steadier when other work comes and goes: a repeat's
figures share its minute's load).
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = """base = "default"
laws = ["hvfc"]
vision = "project"
duration = {duration}

[grid]
seed = {seeds}
"""
HVFC = [sys.executable, "-m", "hvfc_viewer.cli"]


def load() -> float:
    return os.getloadavg()[0]


def one_sweep(spec_path: Path, out: Path, workers: int, engine: str, figures: bool) -> dict:
    """`hvfc sweep` once: cases per minute over its whole wall time, the mean wall and CPU
    time of one case inside a worker [s], the load after it, and the wall time beyond its
    cases' (their wall times summed over the workers: imports, the pool's start, spec,
    files and figures) [s]."""
    cmd = [*HVFC, "sweep", str(spec_path), "--out", str(out), "--workers", str(workers),
           "--engine", engine, *([] if figures else ["--no-figures"])]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {done.returncode}: {done.stderr[-2000:]}")
    with (out / "results.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    case_wall = [float(r["wall_s"]) for r in rows]
    return {"cpm": 60.0 * len(rows) / wall, "wall_s": statistics.mean(case_wall),
            "cpu_s": statistics.mean(float(r["cpu_s"]) for r in rows), "load": load(),
            "overhead_s": wall - sum(case_wall) / workers}


def two_runs(duration: float, parallel: bool) -> float:
    """The wall time [s] of two independent `hvfc run` of one case, in series or at once."""
    cmd = [*HVFC, "run", "default", "--vision", "project", "--law", "hvfc",
           "--duration", f"{duration:g}"]
    t0 = time.perf_counter()
    if parallel:
        procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                 for _ in range(2)]
        codes = [p.wait() for p in procs]
    else:
        codes = [subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode for _ in range(2)]
    if any(codes):
        raise RuntimeError(f"{' '.join(cmd)} exited {codes}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=40, help="cases per sweep (default 40)")
    ap.add_argument("--duration", type=float, default=10.0,
                    help="[s] simulated per case (default 10, the default scenario's)")
    ap.add_argument("--repeat", type=int, default=3, help="sweeps per worker count (3)")
    ap.add_argument("--pairs", type=int, default=3,
                    help="series and parallel pairs of hvfc run per repeat (3)")
    ap.add_argument("--engine", choices=("process", "ray"), default="process")
    ap.add_argument("--figures", action="store_true",
                    help="let the sweeps draw their figures (default: --no-figures)")
    args = ap.parse_args()

    sweeps: dict[int, list[dict]] = {1: [], 2: []}
    times: dict[bool, list[float]] = {False: [], True: []}
    efficiencies: list[float] = []  # each repeat's, from its own sweeps and pairs
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "bench.toml"
        spec_path.write_text(SPEC.format(duration=args.duration,
                                         seeds=list(range(args.cases))))
        for rep in range(args.repeat):
            flip = rep % 2 == 1
            for workers in (2, 1) if flip else (1, 2):
                f = one_sweep(spec_path, Path(tmp) / f"w{workers}_{rep}", workers,
                              args.engine, args.figures)
                sweeps[workers].append(f)
                print(f"  repeat {rep + 1}, sweep, {workers} worker(s): {f['cpm']:.1f} "
                      f"cases/min; one case {f['wall_s']:.3f} s wall, {f['cpu_s']:.3f} s "
                      f"CPU; overhead {f['overhead_s']:.2f} s; load {f['load']:.2f}",
                      flush=True)
            for _ in range(args.pairs):
                for parallel in (True, False) if flip else (False, True):
                    t = two_runs(args.duration, parallel)
                    times[parallel].append(t)
                    print(f"  repeat {rep + 1}, two hvfc run "
                          f"{'in parallel' if parallel else 'in series'}: {t:.2f} s; "
                          f"load {load():.2f}", flush=True)
            mine = {par: statistics.median(times[par][-args.pairs:]) for par in times}
            rep_speedup = sweeps[2][-1]["cpm"] / sweeps[1][-1]["cpm"]
            rep_ceiling = mine[False] / mine[True]
            efficiencies.append(rep_speedup / rep_ceiling)
            print(f"  repeat {rep + 1}: speedup {rep_speedup:.3f}x, ceiling {rep_ceiling:.3f}x, "
                  f"efficiency {100 * efficiencies[-1]:.1f} %", flush=True)

    med = {w: {k: statistics.median(f[k] for f in sweeps[w]) for k in sweeps[w][0]}
           for w in sweeps}
    series, parallel = statistics.median(times[False]), statistics.median(times[True])
    speedup = med[2]["cpm"] / med[1]["cpm"]
    ceiling = series / parallel
    print(f"\nhvfc sweep, {args.engine} engine, figures {'on' if args.figures else 'off'}: "
          f"{args.cases} cases of the default scenario, {args.duration:g} s simulated each, "
          f"vision project, law hvfc; median of {args.repeat} (hvfc run pairs: of "
          f"{args.repeat * args.pairs}); os.cpu_count() = {os.cpu_count()}")
    print("| workers | cases per minute | one case: wall [s] | CPU [s] | core share | load "
          "| overhead [s] |")
    print("|---|---|---|---|---|---|---|")
    for w in (1, 2):
        m = med[w]
        print(f"| {w} | {m['cpm']:.1f} | {m['wall_s']:.3f} | {m['cpu_s']:.3f} | "
              f"{m['cpu_s'] / m['wall_s']:.2f} | {m['load']:.2f} | {m['overhead_s']:.2f} |")
    print(f"sweep speedup, 2 workers / 1 worker: {speedup:.3f}x")
    print(f"machine ceiling, two hvfc run in series / in parallel: {series:.2f} s / "
          f"{parallel:.2f} s = {ceiling:.3f}x")
    print(f"efficiency, speedup / ceiling: {100 * speedup / ceiling:.1f} % of the medians; "
          f"{100 * statistics.median(efficiencies):.1f} % the median of the repeats' own "
          f"({', '.join(f'{100 * e:.1f}' for e in efficiencies)} %); goal >= 90 %; load at "
          f"the end {load():.2f}")


if __name__ == "__main__":
    main()
