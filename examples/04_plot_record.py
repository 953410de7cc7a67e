"""Reading a record and plotting it: the pixel error and the contact force over time.

    .venv/bin/python examples/04_plot_record.py [--record DIR] [--png FILE] [--duration 2]

A record is a run's folder (`hvfc run --out DIR`, `hvfc experiment`, the page's record
button; docs/records.md). Without --record this makes one first, beside the figure.
`load_record` checks every field it reads and gives the 1 kHz log as arrays by name
(sim/log.py's columns).
"""

from __future__ import annotations

import argparse
import os
import pathlib

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib  # noqa: E402

matplotlib.use("Agg")  # no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hvfc_viewer.sim.record import load_record  # noqa: E402
from hvfc_viewer.sim.runner import run  # noqa: E402
from hvfc_viewer.sim.scenario import load_scenario  # noqa: E402


def main(record: str | None = None, png: str = "/tmp/hvfc_record.png",
         duration: float = 2.0) -> None:
    """Plot `record` (or a fresh run of the default scenario) into `png`."""
    if record is None:
        record = str(pathlib.Path(png).parent / "hvfc_record")
        run(load_scenario("default"), vision="project", duration=duration, out=record)
    rec = load_record(record)
    log = rec.log
    t = log["t"]
    pixel_error = np.linalg.norm(log["p_true"] - log["p_d"], axis=1)
    force = np.linalg.norm(log["F_e_true"], axis=1)
    fig, (a, b) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    a.plot(t, pixel_error)
    a.set_ylabel("pixel error [px]")
    b.plot(t, force, label="|F_e|")
    b.plot(t, np.linalg.norm(log["F_d"], axis=1), "--", label="|F_d|")
    b.set_ylabel("force [N]")
    b.set_xlabel("t [s]")
    b.legend()
    fig.tight_layout()
    pathlib.Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=80)
    plt.close(fig)
    print(f"ticks = {rec.ticks}, partial = {rec.partial}")
    print(f"pixel_error_last_px = {pixel_error[-1]:.4g}, force_last_N = {force[-1]:.4g}")
    print(f"figure: {png}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", default=None, help="a record's folder (default: run one)")
    ap.add_argument("--png", default="/tmp/hvfc_record.png", help="the figure's file")
    ap.add_argument("--duration", type=float, default=2.0,
                    help="[s] simulated, of the run made without --record")
    main(**vars(ap.parse_args()))
