"""The camera view's picture: the camera image shown as an image of the page (an <img>
over the 3D canvas, letterboxed, at the page's own resolution), not as a WebGL texture.

Why: without a GPU the page draws WebGL in software, and every WebGL frame is then read
back for the page's (software) compositor: at the lighter page's pixel ratio a frame costs
~35 ms of the page's two cores whatever it shows, and the page draws frames back to back
as long as the scene changes (viser keeps drawing for 250 ms after each update). A camera
image as a texture needed two or three such frames before the next one could be shown. As
an <img> it needs none: in a camera view the 3D scene is paused (it draws nothing: what it
would show, the image already shows, with the overlays the server draws into it), and
the page shows each image as soon as it is decoded. Measured: benchmarks/bench_server.py.

How (per browser, `Picture`):
- the images travel as a GUI image of the panel (a message the page applies without a
  WebGL frame), which the page script below hides and copies into the picture;
- the page script answers each image it has shown (the `ack` input, hidden), so that the
  stream sends the next only then: a newer image never overtakes an older one's decode;
- a click on the picture goes back as the image pixel under the pointer (the `click`
  input, hidden: u, v and a count, so that two clicks on one pixel are two clicks);
- `enter` and `leave` switch the page between the picture and its 3D scene (which then
  draws again, from the viewpoint it had); the script, sent when the browser connects,
  waits for viser's canvas (a phone's page can make it later), and a camera view entered
  before then is entered once it is there.
Without the script (a page that runs no JavaScript, a headless client) the GUI image is
an ordinary image in the panel, and the stream sends one image per ACK_TIMEOUT.
"""

from __future__ import annotations

import json
import threading

import numpy as np
import viser
from viser._messages import RunJavascriptMessage

PICTURE_LABEL = "camera image (the camera view's picture)"
ACK_LABEL = "hvfc_viewer picture shown"
CLICK_LABEL = "hvfc_viewer picture click"
PICTURE_ORDER = 1e6 - 1  # the transport image: the panel's end (before the lighter-page note)
ACK_TIMEOUT = 2.0  # [s] a page that does not answer gets the next image anyway
DRAIN_PERIOD_MS = 30  # the paused scene's messages are applied this often
JPEG_QUALITY = 85
SETUP_PERIOD_MS, SETUP_TRIES = 100, 600  # the script waits up to 60 s for viser's canvas

PAGE_SCRIPT = """(() => {
  const CFG = %(cfg)s;
  let tries = 0;
  const setup = () => {
  const m = window.__viserMutable;
  if (!m || !m.canvas || !m.scene || !m.scene.__r3f) {  // viser's canvas not made yet
    if (tries++ < CFG.setupTries) setTimeout(setup, CFG.setupMs);
    return;
  }
  const root = m.scene.__r3f.root.getState();
  const old = window.__hvfcPicture;
  if (old && old.timer) clearInterval(old.timer);
  if (old && old.drain) clearInterval(old.drain);
  if (old && old.imgs) old.imgs.forEach((i) => i.remove());
  const P = window.__hvfcPicture = {shown: 0, clicks: 0, loading: false, source: null,
                                    active: false, drain: null, front: 0};
  // Two images, one shown: the next picture is decoded in the hidden one, then they swap
  // (a src changed in place may show nothing until it is decoded: a black flash).
  const host = m.canvas.parentElement.parentElement;
  P.imgs = [0, 1].map(() => {
    const img = document.createElement('img');
    img.dataset.hvfcCamera = '1';
    img.draggable = false;
    Object.assign(img.style, {position: 'absolute', left: '0', top: '0', width: '100%%',
      height: '100%%', objectFit: 'contain', background: '#000', zIndex: '1',
      display: 'none', cursor: 'crosshair', userSelect: 'none'});
    host.prepend(img);
    return img;
  });
  const send = (uuid, value) =>
    m.sendMessage({type: 'GuiUpdateMessage', uuid: uuid, updates: {value: value}});
  const show = () => P.imgs.forEach((img, k) =>
    img.style.display = P.active && k === P.front ? '' : 'none');
  const next = () => {
    if (P.loading || !P.source || !P.source.src) return;
    const back = P.imgs[1 - P.front];
    if (P.imgs[P.front].src === P.source.src) return;
    P.loading = true;
    back.src = P.source.src;
    back.decode().then(() => {
      P.front = 1 - P.front;
      show();
      P.shown += 1;
      send(CFG.ack, P.shown);
    }, () => {}).finally(() => { P.loading = false; next(); });
  };
  const watch = new MutationObserver(next);
  const find = () => {  // the transport: the GUI image under its label (hidden here)
    if (P.source && P.source.isConnected) return;
    for (const g of document.querySelectorAll('img')) {
      const box = g.parentElement && g.parentElement.parentElement;
      if (g.dataset.hvfcCamera || !box || !box.textContent.startsWith(CFG.label)) continue;
      box.style.display = 'none';
      P.source = g;
      watch.disconnect();
      watch.observe(g, {attributes: true, attributeFilter: ['src']});
      next();
      return;
    }
  };
  P.timer = setInterval(find, 500);
  find();
  P.imgs.forEach((img) => img.addEventListener('click', (e) => {  // the pixel clicked
    const W = img.naturalWidth, H = img.naturalHeight;
    if (!W || !H) return;
    const r = img.getBoundingClientRect();
    const s = Math.min(r.width / W, r.height / H);
    const u = (e.clientX - r.left - 0.5 * (r.width - s * W)) / s - 0.5;
    const v = (e.clientY - r.top - 0.5 * (r.height - s * H)) / s - 0.5;
    P.clicks += 1;
    send(CFG.click, [u, v, P.clicks]);
  }));
  P.enter = () => {
    if (P.active) return;
    P.active = true;
    show();
    m.canvas.style.visibility = 'hidden';
    root.setFrameloop('never');  // nothing drawn; the messages still applied:
    P.drain = setInterval(() => { if (m.drainMessageQueue) m.drainMessageQueue(); },
                          CFG.drainMs);
  };
  P.leave = () => {
    if (!P.active) return;
    P.active = false;
    clearInterval(P.drain);
    P.drain = null;
    show();
    m.canvas.style.visibility = '';
    root.setFrameloop('demand');
    m.requestRender();
  };
  if (window.__hvfcPictureActive) P.enter();  // asked for before the canvas was there
  };
  setup();
})()"""


class Picture:
    """One browser's camera-view picture (module docstring): `send` an image, `wait_shown`
    for the page to show it, `enter` / `leave`; clicks go to `on_click(u, v)`."""

    def __init__(self, client: viser.ClientHandle, on_click) -> None:
        self.client = client
        self._on_click = on_click
        self._cond = threading.Condition()
        self.sent = 0  # images sent
        self.shown = 0  # images the page says it has shown
        self._shown_at_send = 0
        self._clicks = 0
        blank = np.zeros((2, 2, 3), np.uint8)
        self.transport = client.gui.add_image(blank, label=PICTURE_LABEL, format="jpeg",
                                              jpeg_quality=JPEG_QUALITY, order=PICTURE_ORDER)
        self._ack = client.gui.add_number(ACK_LABEL, 0, visible=False)
        self._click = client.gui.add_vector3(CLICK_LABEL, (0.0, 0.0, 0.0), visible=False)
        self._ack.on_update(self._on_ack)
        self._click.on_update(self._on_click_input)
        cfg = {"label": PICTURE_LABEL, "ack": self._ack._impl.uuid,
               "click": self._click._impl.uuid,
               "drainMs": DRAIN_PERIOD_MS, "setupMs": SETUP_PERIOD_MS,
               "setupTries": SETUP_TRIES}
        self._run(PAGE_SCRIPT % {"cfg": json.dumps(cfg)})

    def _run(self, source: str) -> None:
        self.client._websock_connection.queue_message(RunJavascriptMessage(source=source))

    def enter(self) -> None:
        self._run("window.__hvfcPictureActive = true; "
                  "window.__hvfcPicture && window.__hvfcPicture.enter()")

    def leave(self) -> None:
        self._run("window.__hvfcPictureActive = false; "
                  "window.__hvfcPicture && window.__hvfcPicture.leave()")

    def send(self, image: np.ndarray) -> None:
        with self._cond:
            self._shown_at_send = self.shown
            self.sent += 1
        self.transport.image = image

    def wait_shown(self, timeout: float = ACK_TIMEOUT) -> bool:
        """Wait until the page has shown an image since the last `send` (True; the page
        shows the newest it has, so this is that one or a later one), or `timeout` [s]."""
        with self._cond:
            return self._cond.wait_for(lambda: self.shown > self._shown_at_send, timeout)

    async def _on_ack(self, _event) -> None:
        with self._cond:
            self.shown = max(self.shown, int(self._ack.value))
            self._cond.notify_all()

    async def _on_click_input(self, _event) -> None:
        u, v, n = self._click.value
        if n == self._clicks:
            return
        self._clicks = n
        self._on_click(float(u), float(v))
