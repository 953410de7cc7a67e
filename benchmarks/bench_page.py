"""Where a browser's time goes when it draws the page: the cost of one WebGL frame of the page
in headless chromium (software WebGL here), with parts of the scene hidden in turn.

    python benchmarks/bench_page.py [--viewport 1280 800] [--frames 30] [--repeats 3]
                                    [--fixed-dpr 0.75] [--dpr 1.0 0.5]

The simulation is paused, so the scene stands still; the page is made to draw frame after
frame (each frame's end asks for the next), and the median time between frames is its cost;
beside it, the CPU time per frame of chromium's renderer (the page's JavaScript) and of its
GPU process (where SwiftShader rasterises the WebGL calls, on several threads).
Each variant changes the page from the server (visibility of shared nodes, the lights'
shadows, the environment map, the camera view) as a user's page would get it. The page
is loaded with viser's `?fixedDpr=0.75` so that every variant draws the same pixels
(viser lowers a slow page's pixel ratio by itself, to 0.75 here, at a moment of its
choosing); `--dpr` adds the page as served at other pixel ratios (which the server cannot
set). At the end, each ratio is measured twice: as served (on a software renderer the page
makes its canvas without multisampling: app/software_gl.py) and with `?msaa=1`, the
canvas multisampled as viser makes it. Prints one line per variant, with the machine's
load average: other work on the same cores slows every figure.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))

import page_probe  # noqa: E402
from viser_client import free_port  # noqa: E402

from hvfc_viewer.app.page import IMAGE_NODE, App  # noqa: E402
from hvfc_viewer.app.software_gl import MSAA_QUERY  # noqa: E402
from hvfc_viewer.app.views import CAMERA_VIEW_LABEL  # noqa: E402

# Median time between WebGL frames while the page draws continuously.
FRAME_COST_JS = """async (n) => {
  const m = window.__viserMutable, scene = m.scene;
  const times = []; let last = null;
  await new Promise(resolve => {
    const t0 = performance.now(), prev = scene.onAfterRender;
    scene.onAfterRender = function (...a) {
      if (prev) prev.apply(this, a);
      const t = performance.now();
      if (last !== null) times.push(t - last);
      last = t;
      if (times.length >= n || t - t0 > 20000) { scene.onAfterRender = prev; resolve(); }
      else m.requestRender();
    };
    m.requestRender();
  });
  times.sort((a, b) => a - b);
  return times[times.length >> 1];
}"""

BUFFER_JS = "() => [window.__viserMutable.canvas.width, window.__viserMutable.canvas.height]"

SHARED = ("/robot", "/floor", "/surface", "/eth_camera", "/gizmo", "/tool_tip", "/target",
          "/force", "/line_of_sight")


def node(app: App, name: str):
    """A shared scene node's handle: a robot body frame list for /robot."""
    if name == "/robot":
        return list(app.mirror._frames.values())
    return [app.server.scene._handle_from_node_name[name]]


def set_visible(app: App, names, visible: bool) -> None:
    for name in names:
        for h in node(app, name):
            h.visible = visible


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--viewport", type=int, nargs=2, default=[1280, 800], metavar=("W", "H"))
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fixed-dpr", type=float, default=0.75,
                    help="the pixel ratio of the variants (viser's ?fixedDpr=)")
    ap.add_argument("--dpr", type=float, nargs="*", default=[1.0, 0.5],
                    help="other pixel ratios to try the page as served at (none: skip)")
    args = ap.parse_args()

    from playwright.sync_api import sync_playwright

    app = App(port=free_port()).start()
    app.runner.set_paused(True)
    W, H = args.viewport
    try:
        with sync_playwright() as pw:
            browser = page_probe.launch(pw)

            def open_page(query: str = ""):
                ctx = browser.new_context(viewport={"width": W, "height": H})
                page = ctx.new_page()
                page.goto(f"http://127.0.0.1:{app.port}/{query}")
                page_probe.install(page, IMAGE_NODE)
                page.wait_for_function("() => window.__hvfcProbe.changes > 0", timeout=60000)
                time.sleep(1.0)
                return ctx, page

            def cost(page) -> tuple[float, dict, list]:
                """Median ms between frames; CPU ms per frame by chromium process type; the
                canvas's drawing buffer [px] (viser lowers its pixel ratio on slow pages)."""
                c0 = page_probe.chromium_cpu_seconds()
                ms = statistics.median(page.evaluate(FRAME_COST_JS, args.frames)
                                       for _ in range(args.repeats))
                c1 = page_probe.chromium_cpu_seconds()
                n = args.frames * args.repeats
                buffer = page.evaluate(BUFFER_JS)
                return ms, {k: 1e3 * (c1[k] - c0.get(k, 0.0)) / n for k in c1}, buffer

            def report(label: str, result: tuple[float, dict, list]) -> None:
                ms, cpu, (bw, bh) = result
                print(f"{W}x{H} {label:40s} {ms:6.1f} ms/frame ({1000.0 / ms:5.1f} frames/s),"
                      f" CPU ms/frame: renderer {cpu.get('renderer', 0.0):5.1f}, "
                      f"GPU process {cpu.get('gpu-process', 0.0):6.1f}; {bw}x{bh} px drawn; "
                      f"load average {page_probe.load_average():.2f}", flush=True)

            ctx, page = open_page(f"?fixedDpr={args.fixed_dpr}")
            view = app.views.all()[0]
            cost(page)  # warm-up: the first frames after loading are slower
            report("the page as served", cost(page))
            for name in SHARED:
                set_visible(app, [name], False)
                time.sleep(0.5)
                report(f"without {name}", cost(page))
                set_visible(app, [name], True)
            view.pip_choice.value = "hidden"
            time.sleep(0.5)
            report("without the picture-in-picture image", cost(page))
            set_visible(app, SHARED, False)
            time.sleep(0.5)
            report("nothing drawn (all hidden)", cost(page))
            set_visible(app, SHARED, True)
            view.pip_choice.value = "small"
            time.sleep(0.5)
            report("the page as served (again)", cost(page))
            app.server.scene.configure_default_lights(enabled=True, cast_shadow=True)
            time.sleep(0.5)
            report("with the default lights' shadows", cost(page))
            app.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
            app.server.scene.configure_environment_map()  # viser's default lighting
            time.sleep(1.0)
            report("with viser's default environment map", cost(page))
            app.server.scene.configure_environment_map(hdri=None)
            page.get_by_role("button", name=CAMERA_VIEW_LABEL).click()
            time.sleep(2.0)  # the camera view is a picture: the 3D scene is not drawn at all
            f0 = page_probe.read(page)["frames"]
            time.sleep(2.0)
            print(f"{W}x{H} camera view: {page_probe.read(page)['frames'] - f0} WebGL frames "
                  f"in 2 s (the 3D scene paused under the picture)", flush=True)
            ctx.close()
            for dpr in [args.fixed_dpr, *args.dpr]:
                for query in (f"?fixedDpr={dpr}", f"?fixedDpr={dpr}&{MSAA_QUERY}"):
                    ctx, page = open_page(query)
                    cost(page)  # warm-up
                    report(f"the page as served, {query}", cost(page))
                    ctx.close()
            browser.close()
    finally:
        app.stop()


if __name__ == "__main__":
    main()
