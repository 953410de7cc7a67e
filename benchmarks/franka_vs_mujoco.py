"""The free-space scenario on both backends: the MuJoCo plant and franka-sim through
pylibfranka (libfranka's protocol on loopback), their pixel error and joint angles over
time in one figure (docs/figures/franka_vs_mujoco.png, docs/franka.md).

    python benchmarks/franka_vs_mujoco.py [--duration 20] [--out docs/figures/franka_vs_mujoco.png]

franka-sim runs from its own venv (tests/franka_sim.py makes it on first use). Prints one
JSON line: each backend's final pixel error, the robot's missed deadlines, the compute per
tick and the largest torque rate.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from hvfc_viewer.sim.record import load_record  # noqa: E402
from hvfc_viewer.sim.runner import run  # noqa: E402
from hvfc_viewer.sim.scenario import load_scenario  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parent.parent
SCENARIO = "free_space"
FIGURE = REPO / "docs" / "figures" / "franka_vs_mujoco.png"
FIGURES = ("pixel_error_final_px", "missed_deadlines", "compute_p99_ms",
           "compute_cpu_p99_ms", "torque_rate_max_Nm_s", "robot_error")


def run_both(out: pathlib.Path, duration: float, host: str | None = None) -> dict:
    """Both runs' records in out/mujoco and out/franka; {backend: metrics}."""
    sys.path.insert(0, str(REPO / "tests"))
    from franka_sim import FrankaSimProcess, free_loopback_host

    scenario = load_scenario(SCENARIO)
    metrics = {"mujoco": run(scenario, vision="project", duration=duration,
                             out=out / "mujoco")}
    with FrankaSimProcess(host or free_loopback_host()) as sim:
        metrics["franka"] = run(scenario, vision="project", duration=duration,
                                out=out / "franka", robot=f"franka://{sim.host}")
    return metrics


def figure(mujoco_record: pathlib.Path, franka_record: pathlib.Path,
           out: pathlib.Path) -> pathlib.Path:
    """The pixel error |p - p_d| and q over time of both records, in one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = {"MuJoCo plant": load_record(mujoco_record),
               "franka-sim (pylibfranka)": load_record(franka_record)}
    fig, (ax_px, ax_q) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for (name, rec), style in zip(records.items(), ("-", "--"), strict=True):
        t = rec.log["t"]
        error = np.linalg.norm(rec.log["p_true"] - rec.log["p_d"], axis=1)
        ax_px.semilogy(t, np.maximum(error, 1e-4), style, label=name)
        for k in range(7):
            ax_q.plot(t, rec.log["q"][:, k], style, color=f"C{k}",
                      label=f"q{k + 1}" if style == "-" else None)
    ax_px.axhline(1.0, color="grey", lw=0.8)
    ax_px.set_ylabel("pixel error |p - p_d| [px]")
    ax_px.legend()
    ax_q.set_ylabel("q [rad] (solid: MuJoCo, dashed: franka-sim)")
    ax_q.set_xlabel("t [s] (the robot's clock)")
    ax_q.legend(ncol=7, fontsize=7, loc="upper center")
    fig.suptitle("free_space.toml: the tip servoed to a pixel, the force loop holding")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="[s] of each run")
    ap.add_argument("--out", type=pathlib.Path, default=FIGURE, help="the figure's PNG")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        folder = pathlib.Path(folder)
        metrics = run_both(folder, args.duration)
        figure(folder / "mujoco", folder / "franka", args.out)
    print(json.dumps({name: {k: m[k] for k in FIGURES} for name, m in metrics.items()}))


if __name__ == "__main__":
    main()
