"""Server benchmark: real-time factor and loop jitter with 1 and 4 headless clients, click ->
p_d latency, camera-image frame rate at a client; with --browser, a real chromium page too,
in its 3D view and in its camera view, with the page's own frame rate and the rate at which
the camera image it shows changes.

    python benchmarks/bench_server.py [--seconds 10] [--clients 1 4] [--browser]
                                      [--viewport 1280 800] [--views orbit camera] [--nice N]
                                      [--browser-clients 0] [--query '?fixedDpr=0.5']
                                      [--round-trips N] [--threads]

Clients are headless websocket clients speaking viser's protocol (tests/viser_client.py).
The chromium page (Debian's, headless, software WebGL) is measured in the page itself
(tests/page_probe.py): WebGL frames drawn per second, and displayed image changes per
second, i.e. frames that show a camera image other than the one shown before. While the
browser is measured the target follows the ellipse, so the image changes all the time.
The machine's load average is printed beside the figures: other work on the same cores
changes them. `--nice N` runs chromium's threads at niceness N, so that the simulation,
at the default priority, comes first on the shared cores. Without a GPU the page at the
plain URL reloads itself at the lighter page's pixel ratio (app/software_gl.py); the line
says which URL was measured, and `--query '?fixedDpr=1'` measures every pixel; the page
there also draws at most 15 frames a second, and `--query '?fps=0'` lifts that cap.
`--round-trips N` sets the round trips a stream waits for after each image in the 3D view
(app/views.py, PING_ROUND_TRIPS; before the cap it needed 2). In the
camera view the page shows a picture (app/camera_picture.py) and draws no WebGL frame: its
"frames/s" is 0 there. The first line gives what one image costs the server. `--threads`
splits the server's CPU by thread: the loop (hvfc-loop), the publisher, the image streams
(hvfc-image), viser's event loop and the rest.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import resource
import sys
import threading
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))

import numpy as np  # noqa: E402
import page_probe  # noqa: E402
from viser_client import ViserTestClient, free_port  # noqa: E402

from hvfc_viewer.app import views  # noqa: E402
from hvfc_viewer.app.controls import start_ellipse  # noqa: E402
from hvfc_viewer.app.page import IMAGE_NODE, App  # noqa: E402
from hvfc_viewer.app.views import CAMERA_VIEW_LABEL  # noqa: E402

VIEWPORT = [1280, 800]  # [px] of the chromium page


def thread_cpu_seconds() -> dict[str, float]:
    """CPU seconds each of this process's threads has used so far, by thread name (the
    image streams summed as "hvfc-image"; threads Python did not start: "other")."""
    tick = os.sysconf("SC_CLK_TCK")
    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for task in pathlib.Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        name = names.get(int(task.name), "other")
        name = "hvfc-image" if name.startswith("hvfc-image") else name
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def click_latency(app: App, client: ViserTestClient, client_id: int,
                  n: int = 20) -> np.ndarray:
    """[ms] from a click on the picture-in-picture image to p_d in the loop."""
    view = app.views.get(client_id)
    lat = []
    for k in range(n):
        u, v = 300.0 + (k % 5) * 7.0, 260.0 + (k % 3) * 9.0
        o, d = view.panel.ray_through_pixel(u, v)
        t0 = time.perf_counter()
        client.click_scene(o, d)
        while np.linalg.norm(app.loop.p_d_fixed - [u, v]) > 0.5:
            if time.perf_counter() - t0 > 2.0:
                break
            time.sleep(0.0005)
        lat.append((time.perf_counter() - t0) * 1e3)
        time.sleep(0.1)
    return np.array(lat)


def measure(n_clients: int, seconds: float, view: str | None = None, nice: int = 0,
            query: str = "", threads: bool = False, law: str | None = None,
            occlusion: bool = False) -> None:
    """One run: `n_clients` headless clients, plus a chromium page in `view` ("orbit" or
    "camera") if given, its threads at niceness `nice`, loaded with the URL `query`; with
    `threads`, the CPU each of the server's threads used too; `law`: the default scenario
    run with this law instead of its own; `occlusion`: the marker hidden throughout, as the
    page's occlusion checkbox hides it (every frame then a full-frame search)."""
    scenario = None
    if law is not None:
        import dataclasses

        from hvfc_viewer.sim.scenario import load_scenario

        scenario = dataclasses.replace(load_scenario("default"), law=law)
    app = App(scenario, port=free_port()).start()
    if occlusion:
        app.runner.submit(lambda loop: loop.set_marker_hidden(True))
    pw = chromium = page = None
    if view is not None:  # a real page too: Debian's chromium, headless, software WebGL
        from playwright.sync_api import sync_playwright

        app.runner.submit(start_ellipse)
        pw = sync_playwright().start()
        chromium = page_probe.launch(pw)
        viewport = {"width": VIEWPORT[0], "height": VIEWPORT[1]}
        page = chromium.new_context(viewport=viewport).new_page()
        page_probe.open_page(page, f"http://127.0.0.1:{app.port}/{query}")
        query = page.url.split("/")[-1]  # without a GPU the plain URL reloads itself
        page_probe.install(page, IMAGE_NODE)
        if view == "camera":
            page.get_by_role("button", name=CAMERA_VIEW_LABEL).click()
        if nice:
            page_probe.renice_chromium(nice)
        time.sleep(3.0)
    browser_ids = {v.client.client_id for v in app.views.all()}
    clients = [ViserTestClient(app.port) for _ in range(n_clients)]
    try:
        time.sleep(1.0)  # settle
        marks = [c.mark() for c in clients]
        app.runner.tick_lag.clear()
        sent0 = {v.client.client_id: v.images_sent for v in app.views.all()}
        probe0 = page_probe.read(page) if page is not None else None
        cpu0, own0 = page_probe.chromium_cpu_seconds(), resource.getrusage(resource.RUSAGE_SELF)
        threads0 = thread_cpu_seconds()
        w0, s0 = time.perf_counter(), app.runner.latest().snapshot.t
        time.sleep(seconds)
        w1, s1 = time.perf_counter(), app.runner.latest().snapshot.t
        cpu1, own1 = page_probe.chromium_cpu_seconds(), resource.getrusage(resource.RUSAGE_SELF)
        threads1 = thread_cpu_seconds()
        probe1 = page_probe.read(page) if page is not None else None
        sent1 = {v.client.client_id: v.images_sent for v in app.views.all()}
        load = page_probe.load_average()
        lag = np.array(app.runner.tick_lag) * 1e3
        frames = [sum(1 for m in c.messages("SceneNodeUpdateMessage", since=mk)
                      if m["name"] == IMAGE_NODE and "_data" in m["updates"])
                  for c, mk in zip(clients, marks, strict=True)]
        rt = f", {views.PING_ROUND_TRIPS} round trip(s) per image"
        who = ("marker hidden, " if occlusion else "") + " + ".join(
            ([f"{n_clients} client(s)"] if n_clients else [])
            + ([f"chromium {VIEWPORT[0]}x{VIEWPORT[1]} ({view} view"
                f"{f', nice {nice}' if nice else ''}{f', {query}' if query else ''}"
                f"{rt if view == 'orbit' else ''})"] if view else []))
        line = (f"{who}: real-time factor {(s1 - s0) / (w1 - w0):.3f}, "
                f"tick lateness p50 {np.percentile(lag, 50):.2f} ms, "
                f"p99 {np.percentile(lag, 99):.2f} ms, max {lag.max():.2f} ms")
        if clients:
            first_headless = min(set(sent1) - browser_ids)  # clients[0]: they connect in turn
            lat = click_latency(app, clients[0], first_headless)
            line += (f"; image at client {np.mean(frames) / (w1 - w0):.1f} fps; click -> "
                     f"p_d median {np.median(lat):.1f} ms, max {lat.max():.1f} ms")
        if page is not None:
            r = page_probe.rates(probe0, probe1)
            sent = sum(sent1[i] - sent0.get(i, 0) for i in browser_ids) / (w1 - w0)
            browser_cores = (sum(cpu1.values()) - sum(cpu0.values())) / (w1 - w0)
            line += (f"; page draws {r['frames']:.1f} frames/s, shows a new camera image "
                     f"{r['changes']:.1f} times/s (sent {sent:.1f}/s); CPU: chromium "
                     f"{browser_cores:.2f} cores")
        server = (own1.ru_utime + own1.ru_stime - own0.ru_utime - own0.ru_stime) / (w1 - w0)
        line += f", server and clients {server:.2f} cores"
        print(line + f"; load average {load:.2f}", flush=True)
        if threads:
            per = {k: (v - threads0.get(k, 0.0)) / (w1 - w0) for k, v in threads1.items()}
            print("  server threads [cores]: " + ", ".join(
                f"{k} {v:.2f}" for k, v in sorted(per.items(), key=lambda kv: -kv[1])
                if v >= 0.005), flush=True)
    finally:
        for c in clients:
            c.close()
        if chromium is not None:
            chromium.close()
            pw.stop()
        app.stop()


def renders(n: int = 30) -> None:
    """What one image costs the server: the display frame and its depth image (rendered in
    the loop's thread), the camera view's picture overlays, the JPEG encode [ms]."""
    import cv2

    from hvfc_viewer.app.picture_overlays import draw_scene_overlays
    from hvfc_viewer.sim.loop import Loop
    from hvfc_viewer.sim.scenario import load_scenario

    loop = Loop.from_scenario(load_scenario("default"), log=False)
    for _ in range(50):
        loop.tick()
    plant, s = loop.plant, loop.snapshot()
    image, depth = plant.render(), plant.render_depth(4)

    def ms(f) -> float:
        f()
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        return (time.perf_counter() - t0) / n * 1e3

    parts = {"display frame 640x480": ms(plant.render),
             "1/2 (320x240)": ms(lambda: plant.render_display(2)),
             "depth 1/2": ms(lambda: plant.render_depth(2)),
             "depth 1/4": ms(lambda: plant.render_depth(4)),
             "picture overlays": ms(lambda: draw_scene_overlays(
                 image, loop.camera, depth, s.x, s.F_e + [4.0, 0.0, 0.0], s.x)),
             "JPEG q85": ms(lambda: cv2.imencode(".jpg", image,
                                                 [cv2.IMWRITE_JPEG_QUALITY, 85]))}
    print("renders [ms]: " + ", ".join(f"{k} {v:.2f}" for k, v in parts.items()), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--clients", type=int, nargs="*", default=[1, 4])
    ap.add_argument("--browser", action="store_true",
                    help="also measure with one chromium page open")
    ap.add_argument("--browser-clients", type=int, default=0,
                    help="headless clients beside the chromium page (default none)")
    ap.add_argument("--viewport", type=int, nargs=2, default=VIEWPORT, metavar=("W", "H"))
    ap.add_argument("--views", nargs="+", default=["orbit", "camera"],
                    choices=["orbit", "camera"], help="the page's views to measure")
    ap.add_argument("--nice", type=int, default=0, help="chromium's niceness (0: as is)")
    ap.add_argument("--query", default="",
                    help="the page's URL query, e.g. '?fixedDpr=0.5' (viser's pixel ratio)")
    ap.add_argument("--round-trips", type=int, default=views.PING_ROUND_TRIPS,
                    help="round trips a 3D view's stream waits for after each image "
                         f"(default {views.PING_ROUND_TRIPS})")
    ap.add_argument("--threads", action="store_true",
                    help="also print the CPU each of the server's threads used")
    ap.add_argument("--law", default=None,
                    help="the law the page runs (default: the scenario's), e.g. a user's "
                         "examples/laws/pvfc.py:PVFC")
    ap.add_argument("--occlusion", action="store_true",
                    help="the marker hidden throughout (the page's occlusion checkbox)")
    args = ap.parse_args()
    if args.round_trips < 1:
        ap.error(f"--round-trips must be at least 1, not {args.round_trips}")
    VIEWPORT[:] = args.viewport
    views.PING_ROUND_TRIPS = args.round_trips
    renders()
    for n in args.clients:
        measure(n, args.seconds, threads=args.threads, law=args.law, occlusion=args.occlusion)
    if args.browser:
        for view in args.views:
            measure(args.browser_clients, args.seconds, view=view, nice=args.nice,
                    query=args.query, threads=args.threads, law=args.law,
                    occlusion=args.occlusion)


if __name__ == "__main__":
    main()
