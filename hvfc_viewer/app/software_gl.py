"""A browser that draws without a GPU gets the lighter page by itself.

Software WebGL (Chromium's SwiftShader, Mesa's llvmpipe) draws a full page in tens of
milliseconds on a 2-core machine beside the simulation, and shows fewer camera images the
more frames it draws. So on a software renderer the page takes pixel ratio 0.5 (viser's
`?fixedDpr=0.5`), a 3D canvas without multisampling (`?msaa=1` keeps it) and at most
SOFTWARE_FPS frames a second (`?fps=N` sets the cap, `?fps=0` lifts it); a browser with a
GPU, or a URL that names these, is left as it is. The measurements behind each choice are
in docs/page.md and docs/benchmarks.md.

The pages this package serves (`viser_server`) run a script of ours before viser's client
starts (HEAD_JS, first in the page's `<head>`), which sets all three without a reload and
leaves what it found in `window.__hvfcGl` ({renderer, software, fps, early}); the page's
own script (keys, layout, viser's notice closed: page_script.py) comes right after it.
`window.__hvfcNativeRaf` is the browser's own `requestAnimationFrame`, for a probe that
counts the browser's frames (tests/page_probe.py). A page served without the head script
gets a connect-time script that can only reload it at LIGHT_PAGE_QUERY.

The same servers decode every message a browser sends through the pages' input funnel
(inputs.py) before viser handles it.
"""

from __future__ import annotations

import atexit
import logging
import pathlib
import shutil
import tempfile
import threading

import viser
from viser import _messages

from .inputs import InputFunnel, Refused
from .page_script import page_js

LIGHT_PIXEL_RATIO = 0.5
LIGHT_PAGE_QUERY = f"?fixedDpr={LIGHT_PIXEL_RATIO:g}"
FULL_PAGE_QUERY = "?fixedDpr=1"
SOFTWARE_FPS = 15  # [1/s] a software renderer's page draws at most this often (`?fps=N`)
FRAME_SLACK_MS = 8  # [ms] half a 60 Hz browser frame: a paced frame is asked for that early
FPS_QUERY = "fps=0"  # a page that draws as often as the browser lets it
# Renderer names (WEBGL_debug_renderer_info) of rasterisers that run on the CPU.
SOFTWARE_RENDERERS = ("SwiftShader", "llvmpipe", "softpipe", "Software", "Basic Render")

# Sets `renderer` (the WebGL renderer's name, from a throwaway canvas) and `software`.
RENDERER_JS = """  let renderer = '';
  try {
    const canvas = document.createElement('canvas');
    const gl = canvas.getContext('webgl2') || canvas.getContext('webgl');
    if (gl) {
      const info = gl.getExtension('WEBGL_debug_renderer_info');
      renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
      const lose = gl.getExtension('WEBGL_lose_context');
      if (lose) lose.loseContext();
    }
  } catch (err) { renderer = ''; }
  const software = /PATTERN/i.test(renderer);""".replace("PATTERN", "|".join(SOFTWARE_RENDERERS))

SWITCH_JS = """(() => {
  if (window.__hvfcGl && window.__hvfcGl.early) return;  // HEAD_JS has seen to it
  const query = new URLSearchParams(location.search);
RENDERER
  const switching = software && !query.has('fixedDpr');
  window.__hvfcGl = {renderer: renderer, software: software, switching: switching};
  if (switching) {
    query.set('fixedDpr', 'RATIO');
    location.replace(location.pathname + '?' + query.toString() + location.hash);
  }
})();""".replace("RENDERER", RENDERER_JS).replace("RATIO", f"{LIGHT_PIXEL_RATIO:g}")

# Run in the page's <head>, before viser's client: the pixel ratio set in the URL without a
# reload, and a WebGL canvas without multisampling, on a software renderer.
HEAD_JS = """(() => {
  const query = new URLSearchParams(location.search);
RENDERER
  const msaa = !software || query.get('msaa') === '1';
  if (software && !query.has('fixedDpr')) {
    query.set('fixedDpr', 'RATIO');
    history.replaceState(history.state, '',
                         location.pathname + '?' + query.toString() + location.hash);
  }
  if (!msaa) {
    const getContext = HTMLCanvasElement.prototype.getContext;
    HTMLCanvasElement.prototype.getContext = function (type, attributes) {
      if (type === 'webgl2' || type === 'webgl') {
        attributes = Object.assign({}, attributes, {antialias: false});
      }
      return getContext.call(this, type, attributes);
    };
  }
  // The page's frames paced (the module docstring): requestAnimationFrame's callbacks run
  // together in one browser frame, at most `fps` such frames a second.
  const asked = query.has('fps') ? Number(query.get('fps')) : NaN;
  const fps = Number.isFinite(asked) && asked >= 0 ? asked : (software ? FPS : 0);
  if (fps > 0) {
    const nativeRaf = window.__hvfcNativeRaf = window.requestAnimationFrame.bind(window);
    const period = 1000 / fps;
    let queue = new Map(), nextId = 1, pending = false, last = -Infinity;
    const run = (t) => {
      pending = false;
      last = performance.now();
      const due = queue;
      queue = new Map();
      for (const cb of due.values()) {  // one that throws does not stop the others
        try { cb(t); } catch (err) { setTimeout(() => { throw err; }); }
      }
    };
    const schedule = () => {
      if (pending) return;
      pending = true;
      const wait = last + period - performance.now() - SLACK;  // the browser frame after it
      if (wait > 0) setTimeout(() => nativeRaf(run), wait); else nativeRaf(run);
    };
    window.requestAnimationFrame = (cb) => {
      const id = nextId++;
      queue.set(id, cb);
      schedule();
      return id;
    };
    window.cancelAnimationFrame = (id) => { queue.delete(id); };
  }
  window.__hvfcGl = {renderer: renderer, software: software, switching: false,
                     msaa: msaa, early: true, fps: fps};
})();""".replace("RENDERER", RENDERER_JS).replace("RATIO", f"{LIGHT_PIXEL_RATIO:g}") \
    .replace("FPS", f"{SOFTWARE_FPS:g}").replace("SLACK", f"{FRAME_SLACK_MS:g}")
HEAD_MARK = 'data-hvfc="software-gl"'  # the script tag's attribute: tests look for it
PAGE_MARK = 'data-hvfc="page"'  # the page script's (keys, layout: page_script.py)
MSAA_QUERY = "msaa=1"  # keeps a software renderer's multisampling

# The page's own note, one line, in place of viser's notice (page_script closes that one).
LIGHT_PAGE_NOTE = (
    f"No GPU? The [lighter page]({LIGHT_PAGE_QUERY}) (pixel ratio {LIGHT_PIXEL_RATIO:g}, "
    f"{SOFTWARE_FPS:g} frames/s) shows more camera images; [full resolution]"
    f"({FULL_PAGE_QUERY}), [unpaced](?{FPS_QUERY}).")


def lighten_if_software(client: viser.ClientHandle) -> bool:
    """Send `client` the script (module docstring); False where this viser has no way to
    send one (the page then stays as it is: the panel's links still offer both)."""
    connection = getattr(client, "_websock_connection", None)
    if connection is None:
        return False
    connection.queue_message(_messages.RunJavascriptMessage(source=SWITCH_JS))
    return True


_patch_lock = threading.RLock()  # the page folder's making, and viser's class swapped
_client_root: pathlib.Path | None = None


def client_root() -> pathlib.Path | None:
    """A folder holding viser's client page with HEAD_JS first in its `<head>`, or None
    where that page has no `<head>`. The folder is this process's own (made private by
    `tempfile.mkdtemp`, written once, removed at exit): no other user's file is served."""
    global _client_root
    with _patch_lock:
        if _client_root is not None and (_client_root / "index.html").is_file():
            return _client_root
        stock = pathlib.Path(viser.__file__).parent / "client" / "build" / "index.html"
        html = stock.read_text(encoding="utf-8")
        if "<head>" not in html:
            return None
        root = pathlib.Path(tempfile.mkdtemp(prefix="hvfc_viewer-client-"))
        atexit.register(shutil.rmtree, root, True)
        page = html.replace("<head>", f"<head><script {HEAD_MARK}>{HEAD_JS}</script>"
                            f"<script {PAGE_MARK}>{page_js()}</script>", 1)
        (root / "index.html").write_text(page, encoding="utf-8")
        _client_root = root
        return root


class _AbortedHandshakes(logging.Filter):
    """A connection closed before its HTTP request ends is the client's doing, not an error
    of the server: websockets logs it with a traceback, which viser hides only once its
    first page has been asked for; hidden from the start here (as viser does)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.getMessage() != "opening handshake failed"


def _quiet_aborted_handshakes() -> None:
    websockets_log = logging.getLogger("websockets.server")
    if not any(isinstance(f, _AbortedHandshakes) for f in websockets_log.filters):
        websockets_log.addFilter(_AbortedHandshakes())


def viser_server(host: str, port: int, inputs: InputFunnel | None = None) -> viser.ViserServer:
    """A `viser.ViserServer` whose page is viser's own with HEAD_JS run first, and whose
    every incoming message passes `inputs` (a new funnel if None; `inputs.server` is
    then this server) before viser handles it (app/inputs.py).

    viser serves its client from a folder it names when it builds its websocket server and
    has no option for another, nor for a filter of what browsers send; so, while this
    builds the server, viser's websocket server class is a subclass that names
    `client_root()` instead (where that page can be made: else viser's page as it is, and
    the connect-time script still lowers the pixel ratio), decodes each message with the
    funnel and hands a refused one to the funnel instead of viser's handlers."""
    root = client_root()
    inputs = InputFunnel() if inputs is None else inputs
    _quiet_aborted_handshakes()
    with _patch_lock:  # (another thread's server may be building: its swap is undone first)
        stock = viser.infra.WebsockServer

        class _Funnelled(stock):
            def __init__(self, *args, **kwargs):
                if root is not None and kwargs.get("http_server_root") is not None:
                    kwargs["http_server_root"] = root
                kwargs["message_class"] = inputs  # its `deserialize` checks each message
                super().__init__(*args, **kwargs)

            async def _handle_incoming_message(self, client_id, message) -> None:
                if isinstance(message, Refused):
                    inputs.refused_from(client_id, message)
                    return
                await super()._handle_incoming_message(client_id, message)

        viser.infra.WebsockServer = _Funnelled
        try:
            server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            viser.infra.WebsockServer = stock
    inputs.attach(server)
    return server
