"""A custom scenario built in code: a steeper surface, a target pixel, a firmer press.

    .venv/bin/python examples/02_custom_scenario.py [--pitch-deg 15] [--f-d 10] [--duration 3]

`scenario_from_dict` takes the same table as a scenario file (docs/scenarios.md lists
every key): what is not given keeps its default, and a bad value raises `ConfigError`
naming the key.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from hvfc_viewer.errors import ConfigError  # noqa: E402
from hvfc_viewer.sim.runner import run  # noqa: E402
from hvfc_viewer.sim.scenario import scenario_from_dict  # noqa: E402


def main(pitch_deg: float = 15.0, f_d: float = 10.0, duration: float = 3.0) -> None:
    """Build the scenario, show a refused one, and run it headless."""
    doc = {
        "duration": duration,
        "surface": {"rpy_deg": [-6.0, pitch_deg, 0.0]},
        "target": {"pixel": [340, 290]},
        "force": {"f_d": f_d},
    }
    scenario = scenario_from_dict(doc)
    print(f"surface normal = {scenario.scene.surface.normal.round(3).tolist()}")
    try:
        scenario_from_dict({"force": {"f_d": -1.0}})
    except ConfigError as exc:
        print(f"refused: {exc}")
    metrics = run(scenario, vision="project")
    print(f"surface_tilt_deg = {metrics['surface_tilt_deg']:.2f}")
    print(f"pixel_error_final_px = {metrics['pixel_error_final_px']:.4g}")
    print(f"force_error_final_N = {metrics['force_error_final_N']:.4g}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pitch-deg", type=float, default=15.0, help="[deg] the surface's pitch")
    ap.add_argument("--f-d", type=float, default=10.0, help="[N] the desired force")
    ap.add_argument("--duration", type=float, default=3.0, help="[s] simulated")
    main(**vars(ap.parse_args()))
