"""Measuring the page in a real browser: how often it draws, and how often the camera image
that the user sees changes.

`install(page)` puts a probe into a loaded viser page (window.__hvfcProbe):
- `frames`: WebGL frames the page drew (three.js `scene.onAfterRender`);
- `rafs`: browser frames (`requestAnimationFrame` callbacks);
- `changes`: distinct camera images shown. A frame counts as showing a new image when the
  image under the camera-image source differs from the one shown last: for a WebGL source
  (the panel's texture, the background image) the texture's uuid at the end of a WebGL
  frame; for a DOM <img> its decoded `src` at a browser frame.
`read(page)` returns those counts and the elapsed time; `rates(a, b)` turns two readings
into per-second figures. `open_page(page, url)` loads a page and waits until it has chosen
its pixel ratio (without a GPU it takes a lower one: app/software_gl.py).
"""

from __future__ import annotations

import os
import shutil
import time

import numpy as np

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]

PROBE_JS = """(imageNode) => {
  if (window.__hvfcProbe) return true;
  const m = window.__viserMutable;
  if (!m || !m.scene) return false;
  const P = window.__hvfcProbe = {frames: 0, rafs: 0, changes: 0, glKey: null, domKey: null,
                                  lastKey: null};
  const glKey = () => {
    const bg = m.backgroundMaterial;
    if (bg && bg.uniforms.enabled.value && bg.uniforms.colorMap.value)
      return 'bg:' + bg.uniforms.colorMap.value.uuid;
    const node = m.nodeRefFromName[imageNode];
    let key = null;
    if (node && node.visible) node.traverse(o => {
      if (o.type === 'Mesh' && o.material && o.material.map) key = 'tex:' + o.material.map.uuid;
    });
    return key;
  };
  const domKey = () => {
    for (const img of document.querySelectorAll('img[data-hvfc-camera], img[src^="blob:"]')) {
      if (img.complete && img.naturalWidth > 0 && img.offsetParent !== null)
        return 'img:' + img.src;
    }
    return null;
  };
  const seen = (key) => {
    if (key !== null && key !== P.lastKey) { P.changes++; P.lastKey = key; }
  };
  const prev = m.scene.onAfterRender;
  m.scene.onAfterRender = function (...args) {
    P.frames++;
    seen(glKey());
    if (prev) prev.apply(this, args);
  };
  // The browser's own frames, also where the page's head script paces the page's frames
  // (a software renderer, app/software_gl.py): an <img> is shown at those.
  const frame = window.__hvfcNativeRaf || window.requestAnimationFrame.bind(window);
  const raf = () => { P.rafs++; seen(domKey()); frame(raf); };
  frame(raf);
  return true;
}"""

READ_JS = """() => {
  const P = window.__hvfcProbe;
  return P ? {frames: P.frames, rafs: P.rafs, changes: P.changes, t: performance.now() / 1000}
           : null;
}"""


def launch(pw, **kwargs):
    """Debian's chromium, headless, through playwright (no downloaded browser)."""
    if CHROMIUM is None:
        raise RuntimeError("no chromium on this machine (Debian package `chromium`)")
    return pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True, **kwargs)


def install(page, image_node: str, timeout_ms: float = 30000) -> None:
    """Wait for the viser scene in `page`, then install the probe."""
    page.wait_for_function(f"() => ({PROBE_JS})({image_node!r})", timeout=timeout_ms)


GL_STATE_JS = "() => window.__hvfcGl || null"

# -- the page's geometry and drawing, read in the page (tests/test_browser.py) ----------
# The canvas's rectangle on the page [CSS px]: left, top, width, height.
CANVAS_RECT_JS = """() => {
  const r = window.__viserMutable.canvas.getBoundingClientRect();
  return [r.left, r.top, r.width, r.height];
}"""

# Screen point [CSS px] of a world point (viser's frame): through the scene root's transform
# (viser's world is z-up inside three.js's y-up), the page camera, the canvas rectangle.
WORLD_TO_SCREEN_JS = """([x, y, z]) => {
  const m = window.__viserMutable, root = m.nodeRefFromName[''];
  root.updateWorldMatrix(true, false);
  const p = m.camera.position.clone().set(x, y, z).applyMatrix4(root.matrixWorld);
  p.project(m.camera);
  const r = m.canvas.getBoundingClientRect();
  return [r.left + (p.x + 1) / 2 * r.width, r.top + (1 - p.y) / 2 * r.height];
}"""

# Screen point of pixel (u, v) of an image node: its world matrix times the local point.
IMAGE_POINT_JS = """([name, u, v, W, H]) => {
  const m = window.__viserMutable, node = m.nodeRefFromName[name];
  let mesh = null;
  node.traverse(o => { if (o.isMesh) mesh = o; });
  const g = mesh.geometry.parameters;
  mesh.updateWorldMatrix(true, false);
  // the mesh is the plane turned by pi about x: image v grows along the plane's -y
  const p = m.camera.position.clone().set(((u + 0.5) / W - 0.5) * g.width,
                                          -((v + 0.5) / H - 0.5) * g.height, 0.0);
  p.applyMatrix4(mesh.matrixWorld).project(m.camera);
  const r = m.canvas.getBoundingClientRect();
  return [r.left + (p.x + 1) / 2 * r.width, r.top + (1 - p.y) / 2 * r.height];
}"""

# The page camera's position and look direction, in viser's frame.
CAMERA_POSE_JS = """() => {
  const m = window.__viserMutable, root = m.nodeRefFromName[''];
  root.updateWorldMatrix(true, false);
  const inv = root.matrixWorld.clone().invert();
  const p = m.camera.position.clone().applyMatrix4(inv);
  const d = m.camera.getWorldDirection(m.camera.position.clone()).transformDirection(inv);
  return [p.toArray(), d.toArray()];
}"""

# World position (viser's frame) of a scene node as the page has it.
NODE_POSITION_JS = """(name) => {
  const m = window.__viserMutable, root = m.nodeRefFromName[''], node = m.nodeRefFromName[name];
  root.updateWorldMatrix(true, false);
  node.updateWorldMatrix(true, false);
  const p = m.camera.position.clone().setFromMatrixPosition(node.matrixWorld);
  return p.applyMatrix4(root.matrixWorld.clone().invert()).toArray();
}"""

# The camera view's picture as the page shows it: visible, its image's size, its rectangle.
# (The page keeps two, and shows the one it has decoded the newest picture in.)
PICTURE_JS = """() => {
  const all = [...document.querySelectorAll('img[data-hvfc-camera]')];
  const i = all.find((x) => getComputedStyle(x).display !== 'none');
  const canvas = getComputedStyle(window.__viserMutable.canvas).visibility;
  if (!i) return {shown: false, count: all.length, canvas};
  const r = i.getBoundingClientRect();
  return {shown: true, count: all.length, W: i.naturalWidth, H: i.naturalHeight,
          rect: [r.left, r.top, r.width, r.height], canvas};
}"""

# Text cut by its box: every visible button, label, and a button's label span, whose
# content is wider than its box ([text, scrollWidth, clientWidth] of each; [] when none).
CLIPPED_JS = """() => {
  const out = [];
  for (const el of document.querySelectorAll(
      'button, label, .mantine-Button-label, .mantine-InputWrapper-label')) {
    if (el.offsetParent === null || el.clientWidth === 0) continue;
    if (el.scrollWidth > el.clientWidth + 1)
      out.push([(el.textContent || '').trim().slice(0, 60), el.scrollWidth, el.clientWidth]);
  }
  return out;
}"""

# The panels over or beside the canvas [left, top, right, bottom] (CSS px): viser's docked
# panel column(s), its bottom sheet on a phone, the notifications shown, the page's bar.
PANELS_JS = """() => {
  const out = [];
  const add = (kind, el) => {
    const r = el.getBoundingClientRect();
    if (r.width > 0 && r.height > 0 && getComputedStyle(el).visibility !== 'hidden')
      out.push({kind: kind, rect: [r.left, r.top, r.right, r.bottom]});
  };
  document.querySelectorAll('[data-dock-region]').forEach((el) => add('dock', el));
  document.querySelectorAll('.mantine-Paper-root').forEach((el) => {
    if (getComputedStyle(el).position === 'fixed') add('sheet', el);
  });
  document.querySelectorAll('.mantine-Notification-root').forEach((el) => add('notice', el));
  const bar = document.getElementById('hvfc-phone-bar');
  if (bar) add('bar', bar);
  return out;
}"""

CANVAS_RATIO_JS = """() => { const c = window.__viserMutable.canvas;
  return c.width / c.getBoundingClientRect().width; }"""


CANVAS_MSAA_JS = """() => { const c = window.__viserMutable.canvas;
  const gl = c.getContext('webgl2') || c.getContext('webgl');
  return gl.getContextAttributes().antialias; }"""

# The page's frames [1/s]: callbacks of the page's own requestAnimationFrame, over `ms`.
PAGE_FRAMES_JS = """(ms) => new Promise((done) => {
  let n = 0, t0 = null;
  const f = (t) => { if (t0 === null) t0 = performance.now(); else n++;
    if (performance.now() - t0 < ms) requestAnimationFrame(f);
    else done({perSecond: 1000 * n / (performance.now() - t0),
               paced: !/native code/.test(String(window.requestAnimationFrame))}); };
  requestAnimationFrame(f);
})"""


def open_page(page, url: str, timeout_s: float = 60.0) -> dict:
    """Load `url` and wait until the page has settled on its pixel ratio: the page's head
    script has looked at its WebGL renderer and, on a software one with no `fixedDpr` in
    the URL, put the lighter page's in it (a page without that script is reloaded by the
    server's connect-time one). Returns what the script found ({renderer, software,
    switching, msaa, early})."""
    from playwright.sync_api import Error as PlaywrightError

    page.goto(url)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            state = page.evaluate(GL_STATE_JS)
        except PlaywrightError:  # the page is navigating: its context is gone
            state = None
        if state is not None and not state["switching"]:
            page.wait_for_load_state()
            return state
        if time.monotonic() > deadline:
            raise TimeoutError(f"{url}: the page did not settle on its pixel ratio "
                               f"in {timeout_s:.0f} s (last seen: {state})")
        time.sleep(0.1)


def read(page) -> dict:
    return page.evaluate(READ_JS)


def rates(a: dict, b: dict) -> dict:
    """Per-second figures between two readings: drawn frames, browser frames, images shown."""
    dt = b["t"] - a["t"]
    return {k: (b[k] - a[k]) / dt for k in ("frames", "rafs", "changes")} | {"seconds": dt}


def load_average() -> float:
    """The machine's 1-minute load average (other work shares the cores)."""
    return os.getloadavg()[0]


def chromium_cpu_seconds() -> dict[str, float]:
    """CPU time [s] used so far by the chromium processes on this machine, summed by
    process type ("browser", "renderer", "gpu-process", ...), from /proc (Linux)."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        words = b" ".join(argv).split()  # children rewrite their argv into one string
        if not words or not os.path.basename(words[0]).startswith(b"chrom"):
            continue
        kind = "browser"
        for word in words:
            if word.startswith(b"--type="):
                kind = word[7:].decode()
        fields = stat.rsplit(")", 1)[1].split()
        out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def renice_chromium(niceness: int) -> int:
    """Lower the scheduling priority of every thread of the chromium processes on this
    machine to `niceness` (Linux nice is per thread); returns the number of threads."""
    n = 0
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                words = f.read().replace(b"\0", b" ").split()
            if not words or not os.path.basename(words[0]).startswith(b"chrom"):
                continue
            for tid in os.listdir(f"/proc/{entry}/task"):
                os.setpriority(os.PRIO_PROCESS, int(tid), niceness)
                n += 1
        except OSError:
            continue
    return n


def screen_colour(page, x, y) -> np.ndarray:
    """RGB the page shows at screen point (x, y) [CSS px] (a screenshot of that pixel)."""
    import cv2

    png = page.screenshot(clip={"x": x - 0.5, "y": y - 0.5, "width": 1, "height": 1})
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return bgr[0, 0, ::-1].astype(float)


def camera_is(page, position, look_at, atol: float = 1e-3) -> bool:
    """The page's camera is at `position`, looking at `look_at` (viser's frame) [m]."""
    shown, direction = (np.array(x) for x in page.evaluate(CAMERA_POSE_JS))
    look = np.asarray(look_at, float) - position
    return bool(np.allclose(shown, position, atol=atol)
                and np.allclose(direction, look / np.linalg.norm(look), atol=atol))
