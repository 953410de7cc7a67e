"""The Franka page's control ticks without a command while a browser streams the camera
image: franka-sim (tests/franka_sim.py) behind `hvfc serve --robot`, one page client
answering like a browser, the `free_space` scenario.

    .venv/bin/python benchmarks/franka_page.py [--seconds 15] [--size small|large]

Prints the ticks, the missed ones (`missed_deadlines`) and the images sent in the window,
counted once the robot is at the scenario's start posture.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")
REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

from franka_sim import FrankaSimProcess, ensure_venv, free_loopback_host  # noqa: E402
from test_app import connected  # noqa: E402
from viser_client import free_port  # noqa: E402

from hvfc_viewer.app.page import App  # noqa: E402
from hvfc_viewer.sim.scenario import load_scenario  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="the window [s] (15)")
    ap.add_argument("--size", choices=("small", "large"), default="small",
                    help="the page's camera image (small)")
    args = ap.parse_args()
    with FrankaSimProcess(free_loopback_host(), python=ensure_venv()) as sim, \
            tempfile.TemporaryDirectory() as records:
        app = App(load_scenario("free_space"), port=free_port(), records_root=records,
                  robot=f"franka://{sim.host}").start()
        try:
            with connected(app) as (client, view):
                if args.size != "small":
                    client.send_gui_value("camera image", args.size)
                t0 = time.monotonic()
                while app.loop.starting and not app.loop.robot_error \
                        and time.monotonic() - t0 < 60.0:
                    time.sleep(0.1)
                arm = app.loop.arm
                m0, s0, i0 = arm.missed_deadlines, app.loop.steps, view.images_sent
                time.sleep(args.seconds)
                m1, s1, i1 = arm.missed_deadlines, app.loop.steps, view.images_sent
            print(f"camera image {args.size}: {s1 - s0} ticks, {m1 - m0} missed, "
                  f"{i1 - i0} images in {args.seconds:g} s; robot error: "
                  f"{app.loop.robot_error}")
        finally:
            app.stop()


if __name__ == "__main__":
    main()
