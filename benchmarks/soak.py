"""Soak: a server left running, with a scripted user clicking a new target every 3 s.

    python benchmarks/soak.py --minutes M [--port P] [--period 3] [--scenario NAME]
                              [--seed 0] [--tolerance 3] [--verbose]

Starts `hvfc serve` in a process of its own (on port P; a free one by default) and
connects a headless websocket client (tests/viser_client.py) that keeps the camera image
streaming to it, as a browser would. Every `period` seconds the client clicks a new target:
the surface, in the 3D view, at the point whose camera pixel is the target, so the page
sets p_d to it. A target 2-6 px from the tool is within a centimetre or two of it, and the
page refuses a click that lands on the arm in front of the surface; so the client looks
from where the arm does not hide the point, as a user would orbit: a ray coming down at
20 deg, from the side away from the tool first, then turned about the surface's normal
until the arm (posed at the last target's admitted posture, rig/raycast.py) is not in
a 2 cm wide corridor in front of the point; a click the page still finds on the arm is
made again along the next ray (the target is then counted once, by the click taken).
Targets are a random walk, 2-6 px a step (STEP_PX), over pixels the target admission (the page's
own check, rig/reach.py) accepts; a click the page refuses anyway is counted apart.

Read from the page as a user reads it: the pixel error |p_true - p_d| and the real-time
factor (over the last second) from the status line, p_d from the target's ball on the
surface (its pixel). Only readings whose p_d is the clicked target count for it, from
STATUS_LAG_S of simulated time after the ball moved there (a status line is refreshed less
often than the scene). A target is reached when such a reading is below `tolerance`
before the next click, and held when the last one before the next click still is. The
server's resident memory is read from /proc: at the first click (the server up, the
client connected, the first frame streamed) and at the end.

The last line printed is a JSON object: targets, reached, held, refused, refusals (what the
page said to the first few), occluded_clicks (clicks the page refused as landing on the arm,
made again from elsewhere), misses (the
first few targets not reached, with their errors), rss_start_MB, rss_end_MB, rss_max_MB,
rtf_min, rtf_mean, pixel_error_max (over the targets' last readings) and minutes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))

import numpy as np  # noqa: E402
from viser_client import ViserTestClient, free_port  # noqa: E402

from hvfc_viewer.rig.camera import PinholeCamera  # noqa: E402
from hvfc_viewer.rig.plant import Plant  # noqa: E402
from hvfc_viewer.rig.raycast import RobotRaycast  # noqa: E402
from hvfc_viewer.rig.reach import TargetAdmission  # noqa: E402
from hvfc_viewer.sim.scenario import load_scenario  # noqa: E402

# [px] the random walk's step. With the paper's gains the image loop's time constant is
# about 1.5 s: after 3 s a step leaves about a fifth of itself plus what the last targets
# left. Measured over 395 targets (this script, steps 4-12 px): the error at the next click
# was at most 2.1 px after 4-6 px steps, 2.5 after 6-8, 2.8 after 8-10 and 3.25 after
# 10-12 (3 of 378 over 3 px). So the walk steps 2-6 px.
STEP_PX = (2.0, 6.0)
SAMPLE_S = 0.1  # [s] how often the status line is read
# Streams of state updates: applied to the client's view of the page, not kept in its log.
UNLOGGED = ("GuiUpdateMessage", "SceneNodeUpdateMessage", "SetPositionMessage",
            "SetOrientationMessage", "SetSceneNodeVisibilityMessage",
            "SetBackgroundImageMessage", "LocalStorageGetItemRequestMessage")
SAME_TARGET_PX = 0.2  # [px] the target ball's pixel is the clicked target
STATUS_LAG_S = 0.5  # [s] of simulated time: a status this soon after p_d moved may be older
MISSES_KEPT = 10
OCCLUDED = "lands on the robot"  # the page's word for a click on the arm
OCCLUDED_TRIES = 4  # rays tried for one target (as a user orbits and clicks again)
OCCLUDED_WAIT_S = 0.3  # [s] for the page to refuse a click
SETTLE_S = 2.0  # [s] of simulated time before the first click (the loop's first second)


def rss_mb(pid: int) -> float:
    """[MB] resident memory of process `pid`."""
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for process {pid}")


def wait_for_port(port: int, proc: subprocess.Popen, timeout: float = 180.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with code {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0):
                return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"the server did not listen on port {port} within {timeout} s")


class Targets:
    """A random walk over admitted pixels."""

    def __init__(self, scenario, seed: int) -> None:
        self.camera = PinholeCamera.from_config(scenario.scene.camera)
        self.surface = scenario.scene.surface
        self.admission = TargetAdmission(scenario.scene, self.camera)
        with Plant(scenario.scene) as plant:  # the arm as the page draws it
            self.raycast = RobotRaycast(plant.render_model)
        self.rng = np.random.default_rng(seed)
        self.q = np.radians(np.array(scenario.scene.q0_deg, float))
        start = scenario.target.pixel
        if start is None:
            start = (self.camera.width / 2, self.camera.height / 2)
        self.pixel = np.array(start, float)

    def next(self) -> np.ndarray:
        for _ in range(500):
            angle = self.rng.uniform(0.0, 2.0 * math.pi)
            step = self.rng.uniform(*STEP_PX)
            p = self.pixel + step * np.array([math.cos(angle), math.sin(angle)])
            a = self.admission.check(p, q_seed=self.q)
            if a.ok:
                self.pixel, self.q = p, a.q
                return p
        raise RuntimeError(f"no admitted pixel within {STEP_PX[1]} px of {self.pixel}")

    def surface_point(self, p: np.ndarray) -> np.ndarray:
        x = self.camera.ray_plane_intersection(p, self.surface.point, self.surface.normal)
        if x is None:
            raise RuntimeError(f"the ray through {p} misses the surface's plane")
        return x

    def click_rays(self, p: np.ndarray, last: np.ndarray, q_last: np.ndarray):
        """3D-view click rays that meet the surface's top face where pixel p sees it,
        coming down at 20 deg from the side away from the last target's point (where the
        tool is) and turned from it; first those whose 2 cm wide corridor the arm at
        `q_last` (a guess of its posture) leaves clear."""
        x, n = self.surface_point(p), np.asarray(self.surface.normal, float)
        away = x - self.surface_point(last)
        away -= (away @ n) * n
        if np.linalg.norm(away) < 1e-9:
            away = self.surface.rotation[:, 0]
        away /= np.linalg.norm(away)
        side = np.cross(n, away)
        clear, hidden = [], []
        for turn in np.radians([0, 20, -20, 40, -40, 60, -60, 90, -90, 120, -120, 180]):
            h = math.cos(turn) * away + math.sin(turn) * side
            origin = x + 0.3 * (math.cos(math.radians(20.0)) * h
                                + math.sin(math.radians(20.0)) * n)
            across = np.cross(n, h)
            free = all(self.raycast.distance(q_last, origin + w * across, x - origin)
                       > 0.3 + 1e-3 for w in (0.0, 0.01, -0.01))
            (clear if free else hidden).append((origin, x - origin))
        return clear + hidden


def status(client: ViserTestClient, camera: PinholeCamera
           ) -> tuple[float, float, float, np.ndarray] | None:
    """(pixel error [px], real-time factor, t [s], p_d [px]) as a user reads them: the
    first three from the status line, p_d from the target's ball (it sits where p_d's ray
    meets the surface, so the camera's pixel of it is p_d), or None."""
    shown = client.status()
    if shown is None:
        return None
    try:
        ball = client.scene_node("/target")
    except KeyError:
        return None
    p_d = camera.pixel(np.asarray(ball["position"], float))
    return shown["pixel_error"], shown["rtf"], shown["t"], p_d


def soak(minutes: float, port: int, period: float, scenario_name: str, seed: int,
         tolerance: float, verbose: bool = False) -> dict:
    scenario = load_scenario(scenario_name)
    targets = Targets(scenario, seed)
    records = tempfile.mkdtemp(prefix="hvfc-soak-")
    cmd = [sys.executable, "-m", "hvfc_viewer.cli", "serve", "--port", str(port),
           "--scenario", scenario_name, "--records", records]
    log = open(pathlib.Path(records) / "server.log", "w")  # noqa: SIM115 (closed below)
    # (a child of a background job inherits SIGINT ignored: give it back, so that SIGINT
    # stops the server as Ctrl-C does)
    server = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        wait_for_port(port, server)
        with ViserTestClient(port, timeout=60.0, unlogged=UNLOGGED) as client:
            t_wait = time.monotonic()
            while (s := status(client, targets.camera)) is None or s[2] < SETTLE_S:
                if time.monotonic() - t_wait > 60.0:
                    raise TimeoutError(f"the page's status line did not reach t = "
                                       f"{SETTLE_S} s within 60 s")
                time.sleep(SAMPLE_S)
            n_targets = n_reached = n_held = n_refused = n_occluded = 0
            finals, rtfs, rss_samples, misses, refusals = [], [], [], [], []
            rss_start = None
            t_end = time.monotonic() + 60.0 * minutes
            t_report = time.monotonic() + 60.0
            while time.monotonic() < t_end:
                before = targets.pixel, targets.q
                p = targets.next()
                mark, hidden = client.mark(), False
                t_click = time.monotonic()  # (the period counts from the first click)
                for ray in targets.click_rays(p, before[0], before[1])[:OCCLUDED_TRIES]:
                    client.click_scene(*ray)  # the arm hides the point: look from elsewhere
                    try:
                        note = client.wait_for("NotificationShowMessage", since=mark,
                                               timeout=OCCLUDED_WAIT_S)
                    except TimeoutError:
                        break  # taken
                    if OCCLUDED not in note["props"]["body"]:
                        break  # refused for another reason: counted below
                    n_occluded += 1
                    mark = client.mark()
                else:  # every ray tried lands on the arm: the target stays refused
                    hidden = True
                if rss_start is None:
                    rss_start = rss_mb(server.pid)
                errors = []  # the readings for this target
                t_moved = None  # [s] the status's time when the ball first was at p
                while time.monotonic() - t_click < period:
                    time.sleep(SAMPLE_S)
                    s = status(client, targets.camera)
                    if s is not None:
                        rtfs.append(s[1])
                        if np.linalg.norm(s[3] - p) < SAME_TARGET_PX:
                            t_moved = s[2] if t_moved is None else t_moved
                            if s[2] >= t_moved + STATUS_LAG_S:
                                errors.append(s[0])
                told = client.messages("NotificationShowMessage", since=mark)
                if told or hidden:
                    n_refused += 1
                    if len(refusals) < MISSES_KEPT:
                        refusals.append(told[0]["props"]["body"] if told else
                                        f"every ray tried {OCCLUDED}")
                    targets.pixel, targets.q = before  # p_d stayed where it was
                    continue
                n_targets += 1
                final = errors[-1] if errors else math.inf
                reached = bool(errors) and min(errors) < tolerance
                finals.append(final)
                n_reached += int(reached)
                n_held += int(final < tolerance)
                if not reached and len(misses) < MISSES_KEPT:
                    misses.append({"target": n_targets, "pixel": [round(float(x), 1) for x in p],
                                   "readings": len(errors),
                                   "min_px": round(min(errors), 2) if errors else None,
                                   "last_px": round(final, 2) if errors else None})
                if verbose:
                    print(f"target {n_targets} ({p[0]:.1f}, {p[1]:.1f}): min "
                          f"{min(errors, default=math.inf):.2f} px, last {final:.2f} px",
                          flush=True)
                if time.monotonic() >= t_report:
                    t_report += 60.0
                    rss_samples.append(rss_mb(server.pid))
                    print(f"{(time.monotonic() - t_end) / 60 + minutes:6.1f} min: "
                          f"{n_reached}/{n_targets} reached, {n_held} held, {n_refused} "
                          f"refused, rss {rss_samples[-1]:.0f} MB, rtf min {min(rtfs):.3f}",
                          flush=True)
            rss_end = rss_mb(server.pid)
        if server.poll() is not None:
            raise RuntimeError(f"the server exited with code {server.returncode}; its "
                               f"output: {log.name}")
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGINT)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
        log.close()
    return {
        "targets": n_targets, "reached": n_reached, "held": n_held, "refused": n_refused,
        "refusals": refusals, "occluded_clicks": n_occluded,
        "misses": misses,
        "rss_start_MB": round(rss_start, 1), "rss_end_MB": round(rss_end, 1),
        "rss_max_MB": round(max(rss_samples + [rss_start, rss_end]), 1),
        "rtf_min": round(min(rtfs), 3), "rtf_mean": round(float(np.mean(rtfs)), 4),
        "pixel_error_max": round(max(finals), 2) if finals else None,
        "minutes": minutes,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, required=True)
    ap.add_argument("--port", type=int, default=None, help="default: a free port")
    ap.add_argument("--period", type=float, default=3.0, help="[s] between clicks")
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tolerance", type=float, default=3.0, help="[px] reached within")
    ap.add_argument("--verbose", action="store_true", help="print each target's error")
    args = ap.parse_args(argv)
    if not args.minutes > 0:
        ap.error("--minutes must be positive")
    result = soak(args.minutes, args.port or free_port(), args.period, args.scenario,
                  args.seed, args.tolerance, args.verbose)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
