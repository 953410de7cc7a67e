"""What the plant's eye-to-hand camera sees: its pinhole model at the current pose, and its
renders of the plant's state (RGB, depth, segmentation, and a window of the RGB image), each
by a MuJoCo renderer of its own made on first use. A mixin of `plant.Plant`, which owns the
state (`data`, `render_model`, `scene`)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .camera import PinholeCamera
from .robot import MARKER_RADIUS
from .world import MARKER


def check_display_scale(width: int, height: int, scale) -> None:
    """A display scale must be a whole divisor of the camera's resolution; ValueError else."""
    if not (type(scale) is int and scale >= 1 and width % scale == 0
            and height % scale == 0):
        raise ValueError(f"display scale: expected a whole divisor of the camera's "
                         f"{width}x{height}, got {scale!r}")


def make_renderer(model: mujoco.MjModel, kind: str, width: int, height: int,
                  scale: int) -> mujoco.Renderer:
    """A MuJoCo renderer of `kind` ("rgb", "depth" or "segmentation") at 1/`scale`."""
    r = mujoco.Renderer(model, height // scale, width // scale)
    if kind == "depth":
        r.enable_depth_rendering()
    elif kind == "segmentation":
        r.enable_segmentation_rendering()
    return r


def pose(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray,
         mocap_pos: np.ndarray) -> None:
    """`data` at joint positions `qpos` and the surface at `mocap_pos`, as a render needs."""
    data.qpos[:] = qpos
    data.mocap_pos[:] = mocap_pos
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)


@dataclass(frozen=True)
class Posture:
    """What a render needs of the plant's state, copied (safe to hand to another thread)."""

    time: float  # [s] simulated
    qpos: np.ndarray
    mocap_pos: np.ndarray  # the surface's pose


class PostureRenders:
    """The camera's RGB and depth renders of a `Posture`, with a MjData and MuJoCo
    renderers of their own: for a thread other than the plant's owner (a renderer's GL
    context belongs to the thread that made it: make, use and `close` them on one)."""

    def __init__(self, render_model: mujoco.MjModel, camera: int,
                 scene_option: mujoco.MjvOption, width: int, height: int) -> None:
        self.model, self.camera, self.scene_option = render_model, camera, scene_option
        self.width, self.height = width, height
        self._data = mujoco.MjData(render_model)
        self._renderers: dict[tuple[str, int], mujoco.Renderer] = {}  # (kind, scale)

    def render(self, posture: Posture, kind: str = "rgb", scale: int = 1) -> np.ndarray:
        """The camera's `kind` image ("rgb" or "depth" [m]) of `posture` at 1/`scale` of
        its resolution (as `CameraRenders.render_display` and `render_depth`)."""
        check_display_scale(self.width, self.height, scale)
        r = self._renderers.get((kind, scale))
        if r is None:
            r = self._renderers[(kind, scale)] = make_renderer(
                self.model, kind, self.width, self.height, scale)
        pose(self.model, self._data, posture.qpos, posture.mocap_pos)
        r.update_scene(self._data, self.camera, self.scene_option)
        return r.render().copy()  # (the renderer's own buffer: the next render's)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()


class CameraRenders:
    """The camera's model and renders, for a `Plant` (see the module docstring)."""

    _renderers: dict
    _window_renderer: object

    def camera_model(self) -> PinholeCamera:
        d = self.data
        cam = self.scene.camera
        return PinholeCamera.from_mujoco(d.cam_xpos[self._camera], d.cam_xmat[self._camera],
                                         cam.fovy_deg, cam.width, cam.height)

    def posture(self) -> Posture:
        """The plant's state as a render needs it, copied (for `PostureRenders`)."""
        d = self.data
        return Posture(float(d.time), d.qpos.copy(), d.mocap_pos.copy())

    def posture_renders(self) -> PostureRenders:
        """Renders of the camera of this plant's scene for another thread (`Posture`)."""
        cam = self.scene.camera
        return PostureRenders(self.render_model, self._camera, self._scene_option,
                              cam.width, cam.height)

    def _render_state(self) -> mujoco.MjData:
        """The render model's data at the plant's current joint positions."""
        rd = self._render_data
        if rd is not self.data:
            pose(self.render_model, rd, self.data.qpos, self.data.mocap_pos)
        return rd

    def _render(self, kind: str = "rgb", scale: int = 1) -> np.ndarray:
        """The eye-to-hand camera's `kind` image ("rgb", "depth" or "segmentation") at
        1/`scale` of its resolution (the same projection), at the current joint positions."""
        r = self._renderers.get((kind, scale))
        if r is None:
            cam = self.scene.camera
            r = self._renderers[(kind, scale)] = make_renderer(
                self.render_model, kind, cam.width, cam.height, scale)
        r.update_scene(self._render_state(), self._camera, self._scene_option)
        return r.render()

    def render(self) -> np.ndarray:
        """The eye-to-hand camera's RGB image (H, W, 3) uint8 at the current joint positions
        (with visuals=False: of the last computed kinematics)."""
        self.last_image = self._render()  # kept for displays: the frame vision saw
        return self.last_image

    def render_display(self, scale: int = 1) -> np.ndarray:
        """The camera's RGB image for a display: (H // scale, W // scale, 3) uint8, the same
        projection at 1/`scale` of the resolution (a page that draws the image small need
        not pay for the full one: at half resolution it costs about 0.6 of it); at scale 1,
        `render()`. `last_image` (the frame vision saw) changes only at scale 1."""
        cam = self.scene.camera
        check_display_scale(cam.width, cam.height, scale)
        if scale == 1:
            return self.render()
        return self._render("rgb", scale)

    def render_depth(self, scale: int = 1) -> np.ndarray:
        """The camera's depth image [m], (H // scale, W // scale) float32: each pixel's
        distance along the optical axis (what a viewer's depth buffer holds), of the scene
        the RGB image shows; at 1/`scale` of the resolution, rendered on its own."""
        return self._render("depth", scale)

    def render_window(self, x0: int, y0: int, size: int) -> np.ndarray:
        """The camera image's `size` x `size` window whose top-left pixel is (x0, y0), at
        the current joint positions: `render()[y0:y0 + size, x0:x0 + size]`, rendered on
        its own (a region-of-interest readout, `readout.py`); `last_image` is unchanged."""
        from .readout import WindowRenderer

        w = self._window_renderer
        if w is None or w.size != size:
            if w is not None:
                w.close()
            cam = self.scene.camera
            w = self._window_renderer = WindowRenderer(self.render_model, self._camera,
                                                       cam.width, cam.height, size,
                                                       self._scene_option)
        return w.render(self._render_state(), int(x0), int(y0))

    def marker_visible_fraction(self) -> float:
        """Share of the marker's projected disc that the camera sees (segmentation render).

        A diagnostic, independent of the colour detector: 1 = fully visible, 0 = hidden.
        """
        seg = self._render("segmentation")
        marker = self.render_model.geom(MARKER).id  # ids differ between the two models
        visible = np.count_nonzero((seg[..., 0] == marker)
                                   & (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM))
        pin_cam = self.camera_model()
        radius_px = pin_cam.K[1, 1] * MARKER_RADIUS / pin_cam.depth(self.tool_position())
        return min(1.0, visible / (np.pi * radius_px**2))

    def close_renderers(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
        if self._window_renderer is not None:
            self._window_renderer.close()
            self._window_renderer = None
