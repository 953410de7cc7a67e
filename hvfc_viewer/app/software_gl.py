"""A browser that draws without a GPU gets the lighter page by itself.

Chromium's software WebGL (SwiftShader), Mesa's llvmpipe and the like draw a 1280x800 page
in 26-37 ms on a 2-core machine (with the simulation beside it, 11-19 frames a second), and a
page shows about one camera image per two frames it draws. At pixel ratio 0.5 (viser's
`?fixedDpr=0.5`; viser's own adaptive ratio stops at 0.75) the same page draws 22-26 frames
a second and shows 9-11.7 camera images a second, where at 1 it showed 5.6-9
(`benchmarks/bench_server.py --browser`, README).

viser reads the pixel ratio from the page's URL when the page starts, and the server cannot
set it. So each browser, once connected, is sent a short script that asks its WebGL for the
renderer's name; a software renderer on a URL that names no `fixedDpr` reloads the page at
LIGHT_PAGE_QUERY. A browser with a GPU is left as it is, and a URL that names a pixel ratio
keeps it: `?fixedDpr=1` is the full resolution on any machine. The script leaves what it
found in `window.__hvfcGl` ({renderer, software, switching}), for tests and for a curious
user's console.
"""

from __future__ import annotations

import viser
from viser import _messages

LIGHT_PIXEL_RATIO = 0.5
LIGHT_PAGE_QUERY = f"?fixedDpr={LIGHT_PIXEL_RATIO:g}"
FULL_PAGE_QUERY = "?fixedDpr=1"
# Renderer names (WEBGL_debug_renderer_info) of rasterisers that run on the CPU.
SOFTWARE_RENDERERS = ("SwiftShader", "llvmpipe", "softpipe", "Software", "Basic Render")

SWITCH_JS = """(() => {
  const query = new URLSearchParams(location.search);
  let renderer = '';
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
  const software = /PATTERN/i.test(renderer);
  const switching = software && !query.has('fixedDpr');
  window.__hvfcGl = {renderer: renderer, software: software, switching: switching};
  if (switching) {
    query.set('fixedDpr', 'RATIO');
    location.replace(location.pathname + '?' + query.toString() + location.hash);
  }
})();""".replace("PATTERN", "|".join(SOFTWARE_RENDERERS)).replace("RATIO", f"{LIGHT_PIXEL_RATIO:g}")

LIGHT_PAGE_NOTE = (
    f"Without a GPU this page switches itself to pixel ratio {LIGHT_PIXEL_RATIO:g} (the "
    f"[lighter page]({LIGHT_PAGE_QUERY})): it shows the camera image more often. "
    f"[Full resolution]({FULL_PAGE_QUERY}) keeps every pixel.")


def lighten_if_software(client: viser.ClientHandle) -> bool:
    """Send `client` the script (module docstring); False where this viser has no way to
    send one (the page then stays as it is: the panel's links still offer both)."""
    connection = getattr(client, "_websock_connection", None)
    if connection is None:
        return False
    connection.queue_message(_messages.RunJavascriptMessage(source=SWITCH_JS))
    return True
