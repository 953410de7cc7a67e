"""What each browser sees of the camera image: its own picture-in-picture panel in the orbit
view, or the camera view (it looks through the eye-to-hand camera, the image filling the
canvas), with its own view controls, and its own paced image stream.

Pacing: a page that draws with software WebGL takes in new messages once per frame and
decodes an image asynchronously; images sent faster than it shows them overtake one
another and the picture freezes. So each browser gets the newest camera frame only once it
could show the previous one: in the orbit view after PING_ROUND_TRIPS round trips through
the page's message queue (a localStorage read the page answers in the frame that takes it
in); in the camera view, which shows a picture rather than a texture (camera_picture: the
image with the 3D overlays drawn into it by the server, picture_overlays), once the page
says it has shown the last one. In both, no sooner than MIN_IMAGE_PERIOD after the last
image. The measurements behind these choices: docs/page.md.

Each browser asks the loop for the frame it will show next (`wanted`): in the 3D view at
the smallest resolution still as tall as its panel is drawn, in the camera view the full
frame and its depth image; a hidden panel asks for none. A frame that cannot go out is
recorded in `stream_error`, and the stream goes on while the browser is connected.
"""

from __future__ import annotations

import math
import threading
import time
import warnings
from collections.abc import Callable

import numpy as np
import viser
import viser.transforms as vtf

from ..rig.camera import PinholeCamera
from ..sim.realtime import DISPLAY_SCALES
from .camera_frames import CameraFrame, ScenePicture
from .camera_picture import Picture
from .camera_view import ImagePanel, Letterbox, ViewerPose, camera_pose, pip_panel, pose_matches
from .labels import CAMERA_VIEW_LABEL, ORBIT_VIEW_LABEL
from .pip_place import (
    PIP_CORNERS_TALL,
    PIP_CORNERS_WIDE,
    PIP_SIZES,
    PIP_TIP_CLEARANCE,
    pip_hides,
    pip_in_corner,
    pip_share,
)
from .software_gl import LIGHT_PAGE_NOTE, lighten_if_software

# A browser can leave while its stream thread is sending to it; viser drops what is sent
# then and warns once per connection. Expected here: not worth a warning.
warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection",
                        category=UserWarning)

__all__ = ["CAMERA_VIEW_LABEL", "ORBIT_VIEW_LABEL", "PIP_SIZES", "ClientView", "display_scale"]

IMAGE_NODE = "/camera_image"
PIP_CHOICES = ("small", "large", "hidden")
PING_KEY = "hvfc_viewer.ping"
PING_TIMEOUT = 2.0  # [s] a browser that does not answer gets the next frame anyway
PING_ROUND_TRIPS = 1  # frames a page draws between two images (its frames paced: software_gl)
MIN_IMAGE_PERIOD = 1.0 / 15.0  # [s] and at least this long (a fast page, a slow decode)
JPEG_QUALITY = 85
LIGHT_PAGE_ORDER = 1e6  # the lighter page's note: after every folder of the panel
SNAP_BACK_PERIOD = 0.25  # [s] a camera view puts a moved camera back at most this often


def display_scale(drawn_height: float, height: int) -> int:
    """The coarsest display scale (`realtime.DISPLAY_SCALES`) whose frame, `height` / scale
    pixels tall, is still at least `drawn_height` [px] tall: the panel is then drawn from a
    frame no smaller than it (downscaled, never upscaled)."""
    return max(s for s in DISPLAY_SCALES if s == 1 or height / s >= drawn_height)


class ClientView:
    """One browser's view of the camera image (see the module docstring). Callbacks run on
    viser's event loop; the stream thread sends images; `_lock` guards the view state."""

    def __init__(self, client: viser.ClientHandle, camera: PinholeCamera, fovy: float,
                 gui_order: float, connected: Callable[[], bool] = lambda: True,
                 refuse: Callable[[str, viser.ClientHandle], None] | None = None,
                 want_frame: Callable[[bool, int], None] = lambda depth, scale: None,
                 on_pixel: Callable[[float, float, viser.ClientHandle], None] | None = None
                 ) -> None:
        self.client, self.camera, self.fovy = client, camera, fovy  # fovy [rad]
        self._connected = connected
        self._refuse = refuse
        self._want_frame = want_frame
        self._on_pixel = on_pixel
        self.W, self.H = camera.width, camera.height
        self._lock = threading.Lock()
        self._cond = threading.Condition()
        self._frame: np.ndarray | None = None
        self._picture: np.ndarray | None = None
        self._frame_seq = 0
        self._closed = False
        self.mode = "orbit"  # or "camera"
        self.pip_size = "small"
        self.pip_corner = PIP_CORNERS_WIDE[0]
        self._tip: np.ndarray | None = None  # [m] the tool tip, as last offered
        self.saved: ViewerPose | None = None  # the orbit pose to return to
        self.letterbox = Letterbox.fit(self.W, self.H, self._aspect())
        self.images_sent = 0
        self.stream_error: str | None = None  # the last frame that could not go out, why
        self._snapped = 0.0  # [s] monotonic time the camera view last put the camera back
        with client.gui.add_folder("View", order=gui_order):
            self.camera_button = client.gui.add_button(
                CAMERA_VIEW_LABEL, hint="Look through the eye-to-hand camera; click the "
                "image to set the target pixel p_d.")
            self.orbit_button = client.gui.add_button(
                ORBIT_VIEW_LABEL, hint="Back to your orbit view.", disabled=True)
            self.pip_choice = client.gui.add_dropdown(
                "camera image", PIP_CHOICES, initial_value=self.pip_size,
                hint="The camera image in the 3D view: small, large or hidden.")
        client.gui.add_markdown(LIGHT_PAGE_NOTE, order=LIGHT_PAGE_ORDER)  # the panel's end
        lighten_if_software(client)  # no GPU: the page reloads at a lower pixel ratio
        self.picture = Picture(client, self._on_picture_click)
        self.panel = self._pip_panel()
        blank = np.zeros((self.H, self.W, 3), np.uint8)
        self.image = client.scene.add_image(
            IMAGE_NODE, blank, self.panel.render_width, self.panel.render_height,
            format="jpeg", jpeg_quality=JPEG_QUALITY, position=self.panel.center,
            wxyz=vtf.SO3.from_matrix(self.panel.R).wxyz, cast_shadow=False,
            receive_shadow=False)
        self.camera_button.on_click(self._on_camera_button)
        self.orbit_button.on_click(self._on_orbit_button)
        self.pip_choice.on_update(self._on_pip_choice)
        client.camera.on_update(self._on_camera_update)
        self._thread = threading.Thread(target=self._stream, daemon=True,
                                        name=f"hvfc-image-{client.client_id}")
        self._thread.start()

    # -- geometry ------------------------------------------------------------------------
    def _aspect(self) -> float:
        c = self.client.camera
        return c.aspect if c.image_height > 0 and c.image_width > 0 else 4.0 / 3.0

    def _pip_panel(self) -> ImagePanel:
        """The panel for the browser's camera now, in the first corner (of its canvas's
        order) that keeps clear of the tool tip; the corner it had while that one still
        does (a tip on the border does not make it jump to and fro)."""
        c = self.client.camera
        R = vtf.SO3(np.asarray(c.wxyz, float)).as_matrix()
        size = self.pip_size if self.pip_size in PIP_SIZES else "small"
        aspect, fov = self._aspect(), float(c.fov)
        base = pip_panel(self.W, self.H, c.position, R, fov, aspect,
                         pip_share(size, aspect, self.W, self.H))
        order = PIP_CORNERS_WIDE if aspect >= 1.0 else PIP_CORNERS_TALL
        if self._tip is None:
            self.pip_corner = order[0]
            return pip_in_corner(base, order[0], R, fov, aspect)
        current = self.pip_corner if self.pip_corner in order else order[0]
        for k, corner in enumerate(order):
            panel = pip_in_corner(base, corner, R, fov, aspect)
            earlier = k < order.index(current)  # back to it only once the tip is well clear
            clear = PIP_TIP_CLEARANCE * (2.0 if earlier else 1.0)
            if not pip_hides(panel, self._tip, c.position, fov, clear):
                self.pip_corner = corner
                return panel
        return pip_in_corner(base, current, R, fov, aspect)  # every corner hides it: stay

    def _screen_scale(self) -> float:
        """Screen px per camera px of the camera view's picture, at least: the canvas's
        drawing pixels (never more than the screen's) over the letterboxed image's."""
        c = self.client.camera
        if c.image_width <= 0 or c.image_height <= 0:
            return 1.0
        return min(c.image_width / self.W, c.image_height / self.H)

    def _camera_pose(self) -> ViewerPose:
        return camera_pose(self.camera, self.letterbox.fov_y(self.fovy))

    def pixel_from_click(self, event) -> tuple[np.ndarray | None, str]:
        """The image pixel (u, v) a scene click lands on, and where: (pixel, "camera") in
        the camera view (pixel None on the letterbox's padding), (pixel, "pip") on the
        picture-in-picture panel, or (None, "scene") when the click misses the panel (or
        it is hidden) in the orbit view."""
        with self._lock:
            if self.mode == "camera":
                x, y = (float(c) for c in event.screen_pos)
                return self.letterbox.pixel_from_screen(x, y), "camera"
            if self.pip_size != "hidden":
                px = self.panel.pixel_from_ray(event.ray_origin, event.ray_direction)
                if px is not None:
                    return px, "pip"
        return None, "scene"

    # -- switching views -----------------------------------------------------------------
    def enter_camera_view(self) -> None:
        with self._lock:
            if self.mode == "camera":
                return
            self.saved = ViewerPose.of(self.client.camera)
            self.mode = "camera"
            self.letterbox = Letterbox.fit(self.W, self.H, self._aspect())
            pose = self._camera_pose()
        with self.client.atomic():
            pose.apply(self.client.camera)
            self.image.visible = False
            self.camera_button.disabled = True
            self.orbit_button.disabled = False
            self.picture.enter()
        self._wake()

    def leave_camera_view(self) -> None:
        with self._lock:
            if self.mode != "camera":
                return
            self.mode = "orbit"
            saved, self.saved = self.saved, None
        with self.client.atomic():
            self.picture.leave()
            if saved is not None:
                saved.apply(self.client.camera)
            self.camera_button.disabled = False
            self.orbit_button.disabled = True
        self._follow_camera()
        self._wake()

    def _on_picture_click(self, u: float, v: float) -> None:
        """A click on the camera view's picture, at image pixel (u, v) (the page's)."""
        if not (math.isfinite(u) and math.isfinite(v)):
            self._refuse_click(f"click on the camera image: ({u!r}, {v!r}) is not a pixel")
            return
        if not (-0.5 <= u <= self.W - 0.5 and -0.5 <= v <= self.H - 0.5):
            self._refuse_click("click outside the camera image (on the letterbox)")
            return
        if self._on_pixel is not None:
            self._on_pixel(min(max(u, 0.0), self.W - 1.0), min(max(v, 0.0), self.H - 1.0),
                           self.client)

    def _refuse_click(self, reason: str) -> None:
        if self._refuse is not None:
            self._refuse(reason, self.client)

    async def _on_camera_button(self, _event) -> None:
        self.enter_camera_view()

    async def _on_orbit_button(self, _event) -> None:
        self.leave_camera_view()

    async def _on_pip_choice(self, _event) -> None:
        choice = self.pip_choice.value  # (one of PIP_CHOICES: the page's input funnel)
        with self._lock:
            self.pip_size = choice
        self._follow_camera()
        self._wake()

    async def _on_camera_update(self, _camera) -> None:
        self._follow_camera()

    def _follow_camera(self) -> None:
        """The browser's camera moved (or its canvas changed size): keep the camera view
        looking through the camera, or move the picture-in-picture panel along."""
        with self._lock:
            mode = self.mode
            if mode == "camera":
                box = Letterbox.fit(self.W, self.H, self._aspect())
                resized = box != self.letterbox
                self.letterbox = box
                pose = self._camera_pose()
            else:
                self.panel = self._pip_panel()
                panel, visible = self.panel, self.pip_size != "hidden"
        if mode == "camera":
            now = time.monotonic()
            moved = not pose_matches(ViewerPose.of(self.client.camera), pose)
            if resized or (moved and now - self._snapped > SNAP_BACK_PERIOD):
                self._snapped = now  # (a page that cannot take the pose exactly: no storm)
                with self.client.atomic():
                    pose.apply(self.client.camera)
                if resized:
                    self._wake()
            return
        with self.client.atomic():
            self.image.position = panel.center
            self.image.wxyz = vtf.SO3.from_matrix(panel.R).wxyz
            self.image.render_width = panel.render_width
            self.image.render_height = panel.render_height
            self.image.visible = visible

    # -- the image stream ----------------------------------------------------------------
    def offer(self, frame: CameraFrame, picture: ScenePicture | None = None) -> None:
        """The newest camera frame (its marks drawn at this browser's size when sent) and
        the camera view's picture of it (with the 3D overlays too), if there is one: the
        stream thread sends one of them when this browser has taken the previous one (it
        asks for the next with `want_frame`, with the depth the picture needs in a camera
        view)."""
        with self._cond:
            self._frame, self._picture = frame, picture
            self._frame_seq += 1
            self._cond.notify()

    def _wake(self) -> None:
        """Send the current frame again (the view changed)."""
        with self._cond:
            self._frame_seq += 1
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()

    def _drawn_height(self, size: str) -> float:
        """[px] how tall the picture-in-picture panel of `size` is drawn on the canvas."""
        return pip_share(size, self._aspect(), self.W, self.H) * max(
            1, self.client.camera.image_height)

    def wanted(self) -> tuple[bool, int] | None:
        """What this browser's next image needs of the loop: (depth image, display scale),
        or None when it shows none (a hidden panel). The camera view: the depth image and
        the full frame (its picture takes clicks to the pixel); the panel: the frame at
        the smallest resolution still as tall as the panel is drawn."""
        with self._lock:
            return self._wanted_now()

    def _wanted_now(self) -> tuple[bool, int] | None:  # (`wanted`, with `_lock` held)
        if self.mode == "camera":
            return True, 1
        if self.pip_size == "hidden":
            return None
        return False, display_scale(self._drawn_height(self.pip_size), self.H)

    def _ask_for_next_frame(self) -> None:
        """Ask the loop for the frame this browser shows next, if any: read and asked
        under `_lock`, so a panel hidden meanwhile never gets a frame asked for after."""
        with self._lock:
            want = None if self._closed else self._wanted_now()
            if want is not None:
                self._want_frame(*want)

    def _stream(self) -> None:
        sent = 0
        while True:
            self._ask_for_next_frame()  # ready for the next one (a browser gone: none)
            with self._cond:
                if not self._closed and (self._frame is None or self._frame_seq == sent):
                    self._cond.wait(0.5)
                if self._closed:
                    return
                if self._frame is None or self._frame_seq == sent:
                    continue  # none yet: ask again
                frame, picture, sent = self._frame, self._picture, self._frame_seq
            if not self._connected():  # gone (its disconnect callback may still be coming)
                return
            t_sent = time.monotonic()
            try:
                shown = self._show(frame, picture)
                if shown is None:
                    continue
                self.images_sent += 1
                if shown == "picture":
                    self.picture.wait_shown()  # (a page that does not say: ACK_TIMEOUT)
                else:
                    for _ in range(PING_ROUND_TRIPS):
                        self.client.local_storage.get_item(PING_KEY, timeout=PING_TIMEOUT)
            except TimeoutError:
                continue
            except Exception as exc:  # noqa: BLE001
                self.stream_error = f"{type(exc).__name__}: {exc}"
                if not self._connected():  # the browser left: its view ends with it
                    return
                time.sleep(PING_TIMEOUT)  # a frame that could not go out: the next one may
                continue
            # The next image is asked for now, not after the rest: the loop renders it at
            # its next publication while this browser still decodes the last one, so the
            # rest, not the publications' phase, paces the stream (one browser gets as
            # many images as eight: bench_server.py --clients 1 8).
            self._ask_for_next_frame()
            rest = MIN_IMAGE_PERIOD - (time.monotonic() - t_sent)
            if rest > 0.0:  # a page that draws fast still gets the time to decode it
                time.sleep(rest)

    def _show(self, frame: CameraFrame, picture: ScenePicture | None = None) -> str | None:
        """Send the image this browser shows now: "picture" (a camera view), "panel" (the
        picture-in-picture panel) or None (it shows none)."""
        with self._lock:
            mode, size = self.mode, self.pip_size
            self._tip = frame.tip
            moved = mode == "orbit" and size != "hidden" and pip_hides(
                self.panel, frame.tip, self.client.camera.position, float(self.client.camera.fov),
                PIP_TIP_CLEARANCE)
        if mode == "camera":
            if picture is None:  # a frame from before the camera view: the next has one
                return None
            self.picture.send(picture.draw(self._screen_scale()))
            return "picture"
        if size == "hidden":
            return None
        if moved:  # the tip went behind the panel (a zoom, an orbit): another corner
            self._follow_camera()
        # The panel is drawn `share` of the canvas tall: send it at that size, not more,
        # and its marks drawn at that size (lines LINE_PX wide on the canvas).
        drawn_h = self._drawn_height(size)
        rows = frame.shape[0]
        h = max(16, int(math.ceil(drawn_h))) if drawn_h < 0.9 * rows else rows
        w = max(16, int(round(h * self.W / self.H))) if h != rows else frame.shape[1]
        self.image.image = frame.marked((w, h), screen=max(1.0, drawn_h / h))
        return "panel"
