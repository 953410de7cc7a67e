"""A sweep from Python: two surface pitches, one law, one second each, on two workers.

    .venv/bin/python examples/03_sweep.py [--out /tmp/hvfc_sweep] [--workers 2]

A spec is the TOML file `hvfc sweep` reads (docs/sweeps.md); this one is written into OUT
and read back with `load_spec`, which checks every case before any runs. `run_sweep`
writes OUT/results.csv (a row per case and law), OUT/summary.md and the figures, and
returns the rows.
"""

from __future__ import annotations

import argparse
import os
import pathlib

os.environ.setdefault("MUJOCO_GL", "egl")

from hvfc_viewer.study.sweep import run_sweep  # noqa: E402
from hvfc_viewer.study.sweep_spec import load_spec  # noqa: E402

SPEC = """
base = "default"
laws = ["hvfc"]
vision = "project"
duration = 1.0                      # [s] simulated, per run

[grid]
"surface.rpy_deg.1" = [0.0, 15.0]   # [deg] the surface's pitch
"""


def main(out: str = "/tmp/hvfc_sweep", workers: int = 2) -> None:
    """Run the tiny spec and print each row's pitch and final errors."""
    path = pathlib.Path(out) / "spec.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(SPEC)
    spec = load_spec(path)
    result = run_sweep(spec, out, workers=workers, progress=False)
    for row in result.rows:
        print(f"pitch {row['surface.rpy_deg.1']:5.1f} deg: "
              f"pixel_error_final_px = {row['pixel_error_final_px']:.4g}, "
              f"force_error_final_N = {row['force_error_final_N']:.4g}")
    print(f"results: {result.out / 'results.csv'}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/hvfc_sweep", help="the sweep's folder")
    ap.add_argument("--workers", type=int, default=2, help="parallel runs")
    main(**vars(ap.parse_args()))
