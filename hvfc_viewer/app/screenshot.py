"""The screenshot button: the camera view's picture (the camera image with the marks the
page draws on it and the 3D scene's overlays, as the camera view shows it: mirror.py's
`camera_frame` and `picture_frame`, drawn at one screen pixel per image pixel) as a PNG of
the camera's size, sent to the browser that pressed it.

The loop renders display frames at the size the browsers draw them, so a full-size frame
with its depth image is asked for first (`want_frame(True, 1)`) and awaited for at most
FULL_FRAME_WAIT_S; a loop too busy to render one by then gives the newest frame scaled up
(said in the file's name).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import time

import cv2
import numpy as np
import viser

from ..sim.realtime import Published, RealtimeRunner
from .mirror import SceneMirror

SCREENSHOT_LABEL = "screenshot of the camera view (PNG)"
FULL_FRAME_WAIT_S = 3.0  # [s] wall time a full-size frame is waited for


def _full_frame(runner: RealtimeRunner, timeout: float) -> Published | None:
    """A publication, after this call, whose display frame is full size (None: none in
    `timeout` seconds)."""
    before = runner.latest()
    seq0 = -1 if before is None else before.seq
    runner.want_frame(True, 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub = runner.latest()
        if pub is not None and pub.seq > seq0 and pub.image is not None \
                and pub.image_scale == 1:
            return pub
        time.sleep(0.005)
    return None


def camera_picture(runner: RealtimeRunner, mirror: SceneMirror, width: int, height: int,
                   timeout: float = FULL_FRAME_WAIT_S) -> tuple[np.ndarray, bool] | None:
    """(the camera view's picture, RGB height x width, whether it is full size) of the
    newest frame, or None before the first frame."""
    pub = _full_frame(runner, timeout)
    full = pub is not None
    pub = pub or runner.latest()
    if pub is None or pub.image is None:
        return None
    for _ in range(3):  # (the publisher may add to the tip's path meanwhile)
        try:
            frame = mirror.camera_frame(pub)
            break
        except RuntimeError:
            continue
    else:
        return None
    if frame.image.shape[:2] != (height, width):  # (not full size: scaled up)
        frame = dataclasses.replace(frame, scale=1, image=cv2.resize(
            frame.image, (width, height), interpolation=cv2.INTER_LINEAR))
    return mirror.picture_frame(pub, frame).draw(1.0), full


def png(image: np.ndarray) -> bytes:
    """An RGB image as PNG bytes."""
    ok, data = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("the picture could not be encoded as PNG")
    return data.tobytes()


class Screenshot:
    """The screenshot button (module docstring)."""

    def __init__(self, gui: viser.GuiApi, runner: RealtimeRunner, mirror: SceneMirror,
                 width: int, height: int, refuse) -> None:
        self.runner, self.mirror, self.size, self._refuse = runner, mirror, (width, height), \
            refuse
        self.button = gui.add_button(SCREENSHOT_LABEL, icon=viser.Icon.CAMERA,
                                     hint="The camera image with its marks and overlays, "
                                          "as the camera view shows it, as a PNG file")
        self.button.on_click(self._on_click)

    def _on_click(self, event) -> None:
        """(A plain callback: it runs on viser's thread pool, and may wait for a frame.)"""
        client = event.client
        if client is None:
            return
        try:
            shot = camera_picture(self.runner, self.mirror, *self.size)
            if shot is None:
                self._refuse("screenshot: no camera image yet", client)
                return
            picture, full = shot
            data = png(picture)
        except Exception as exc:  # noqa: BLE001  (the page runs on; the browser is told)
            self._refuse(f"screenshot: {type(exc).__name__}: {exc}", client)
            return
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        name = f"hvfc-camera-{stamp}" + ("" if full else "-upscaled") + ".png"
        client.send_file_download(name, data, save_immediately=True)
