"""Your own law: the Python PVFC of examples/laws/pvfc.py beside the compiled pvfc.

    .venv/bin/python examples/05_own_law.py [--duration 2.0]

A law is a class with `compute(u)` (hvfc_viewer/control/api.py). `run(..., law=...)` takes
it as "path/to/file.py:Class" or "package.module:Class", like `hvfc run --law`; the force
reference, the safety layer and the guard after it are the rig's, so the two runs differ
only by rounding.
"""

from __future__ import annotations

import argparse
import os
import pathlib

os.environ.setdefault("MUJOCO_GL", "egl")

from hvfc_viewer.sim.runner import run  # noqa: E402
from hvfc_viewer.sim.scenario import load_scenario  # noqa: E402

PVFC_LAW = f"{pathlib.Path(__file__).parent / 'laws' / 'pvfc.py'}:PVFC"
SHOWN = ("pixel_error_final_px", "force_error_final_N", "tau_max_Nm", "real_time_factor")


def main(duration: float = 2.0) -> None:
    """Run the default scenario with each law and print their metrics side by side."""
    scenario = load_scenario("default")
    results = {name: run(scenario, vision="project", law=law, duration=duration)
               for name, law in (("pvfc", "pvfc"), ("python", PVFC_LAW))}
    print(f"{'metric':<24}{'pvfc (compiled)':>18}{'pvfc (Python)':>18}")
    for key in SHOWN:
        print(f"{key:<24}{results['pvfc'][key]:>18.6g}{results['python'][key]:>18.6g}")
    print(f"law = {results['python']['law']}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0, help="[s] simulated, per law")
    main(**vars(ap.parse_args()))
