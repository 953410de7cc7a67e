"""A headless run from Python: the default scenario, its metrics, and the loop tick by tick.

    .venv/bin/python examples/01_headless_run.py [--duration 2.0] [--vision project]

`sim.runner.run` is what `hvfc run` calls: it builds the loop, runs it as fast as the
machine allows and returns the metrics (docs/headless.md says what each one means).
`Loop.from_scenario` gives the loop itself, to step and read as you like.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on the CPU

from hvfc_viewer.sim.loop import Loop  # noqa: E402
from hvfc_viewer.sim.runner import run  # noqa: E402
from hvfc_viewer.sim.scenario import load_scenario  # noqa: E402


def main(duration: float = 2.0, vision: str = "project") -> None:
    """Run the default scenario for `duration` [s] simulated, then step a loop by hand."""
    scenario = load_scenario("default")
    metrics = run(scenario, vision=vision, duration=duration)
    for key in ("pixel_error_final_px", "force_error_final_N", "first_contact_t",
                "real_time_factor"):
        print(f"{key} = {metrics[key]:.4g}")

    loop = Loop.from_scenario(scenario, vision=vision)
    try:
        for _ in range(int(round(0.5 / loop.dt))):  # half a second at 1 kHz
            loop.tick()
        s = loop.snapshot()
        print(f"after {s.t:.3f} s: tip x = {s.x.round(4).tolist()} m, "
              f"pixel {s.p_true.round(1).tolist()} px, in contact: {s.in_contact}")
    finally:
        loop.plant.close()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0, help="[s] simulated")
    ap.add_argument("--vision", choices=("project", "render"), default="project",
                    help="project: the exact projection; render: OpenCV on the rendered image")
    main(**vars(ap.parse_args()))
