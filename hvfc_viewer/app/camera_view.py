"""Geometry of the camera image on the page, per browser: the picture-in-picture panel of the
orbit view, and the camera view's letterbox.

- `ImagePanel`: where an image of W x H pixels sits in the 3D scene (a rectangle), and
  pixel <-> world for clicks on it.
- `pip_panel`: the picture-in-picture panel for one viewer camera: it faces the viewer, at
  a fixed share of the canvas height, in the canvas's lower-left corner.
- `Letterbox`: the camera image fitted to the canvas (centred, aspect kept: the page's
  `object-fit: contain`), the viewer's field of view that looks through the camera onto
  the whole canvas, and canvas point <-> image pixel.
- `camera_pose`: the viewer pose that looks through the eye-to-hand camera.

Frames: world {B} (z up); camera frames in the vision / OpenCV convention (x right, y down,
z forward), which is also viser's `client.camera.wxyz` (R_world_camera). Pixels are in
pixel-index coordinates (the centre of the top-left pixel is (0, 0)); canvas points are
viser's `screen_pos`, 0..1 across the canvas from its top-left corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rig.camera import PinholeCamera

PIP_DISTANCE = 0.05  # [m] in front of the viewer: nearer than anything the user looks at
PIP_MARGIN = 0.02  # share of the canvas height between the panel and the canvas edges


@dataclass(frozen=True)
class ImagePanel:
    """An image of W x H pixels drawn in 3D as a rectangle: centre [m, world], rotation R
    (columns: image right, image down, away from the viewer), size [m]."""

    W: int
    H: int
    center: np.ndarray
    R: np.ndarray
    render_width: float
    render_height: float

    def pixel_from_ray(self, origin, direction) -> np.ndarray | None:
        """Pixel (u, v) where a click ray meets the image, or None if it misses it."""
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        if o.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(o))
                                                       and np.all(np.isfinite(d))):
            return None
        n = self.R[:, 2]
        denom = float(d @ n)
        if abs(denom) < 1e-12:
            return None
        s = float((self.center - o) @ n) / denom
        if s <= 0:
            return None
        local = self.R.T @ (o + s * d - self.center)
        # viser draws the image over [-w/2, w/2] x [-h/2, h/2], v growing along local +y;
        # pixel-index coordinates put the centre of pixel 0 half a pixel in.
        u = (local[0] / self.render_width + 0.5) * self.W - 0.5
        v = (local[1] / self.render_height + 0.5) * self.H - 0.5
        if not (-0.5 <= u <= self.W - 0.5 and -0.5 <= v <= self.H - 0.5):
            return None
        return np.array([min(max(u, 0.0), self.W - 1.0), min(max(v, 0.0), self.H - 1.0)])

    def world_from_pixel(self, u: float, v: float) -> np.ndarray:
        local = np.array([((u + 0.5) / self.W - 0.5) * self.render_width,
                          ((v + 0.5) / self.H - 0.5) * self.render_height, 0.0])
        return self.center + self.R @ local

    def ray_through_pixel(self, u: float, v: float,
                          distance: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
        """A click ray (origin, unit direction) through pixel (u, v), from `distance` in
        front of the panel: what a browser sends for a click there."""
        origin = self.center - distance * self.R[:, 2]
        d = self.world_from_pixel(u, v) - origin
        return origin, d / np.linalg.norm(d)


def pip_panel(W: int, H: int, position, R_world_viewer: np.ndarray, fov_y: float,
              aspect: float, share: float) -> ImagePanel:
    """The picture-in-picture panel for a viewer at `position` [m] with rotation
    `R_world_viewer` (OpenCV axes), vertical field of view `fov_y` [rad] and canvas aspect
    (width / height): it faces the viewer, `share` of the canvas height tall (less if the
    canvas is too narrow for it), in the lower-left corner, PIP_DISTANCE in front."""
    if not (0.0 < share <= 1.0 and 0.0 < fov_y < math.pi and aspect > 0.0):
        raise ValueError(f"pip_panel: share {share!r}, fov_y {fov_y!r}, aspect {aspect!r}")
    half_h = PIP_DISTANCE * math.tan(0.5 * fov_y)  # [m] half the view's height there
    half_w = half_h * aspect
    margin = 2.0 * half_h * PIP_MARGIN
    ph = min(2.0 * half_h * share, (2.0 * half_w - 2.0 * margin) * H / W)
    pw = ph * W / H
    local = np.array([-half_w + margin + 0.5 * pw, half_h - margin - 0.5 * ph, PIP_DISTANCE])
    R = np.asarray(R_world_viewer, float)
    return ImagePanel(W, H, np.asarray(position, float) + R @ local, R.copy(), pw, ph)


@dataclass(frozen=True)
class Letterbox:
    """The W x H camera image centred in a frame of the canvas's aspect (padded_W x
    padded_H image pixels, not whole numbers in general): the frame fills the canvas."""

    W: int
    H: int
    padded_W: float
    padded_H: float

    @classmethod
    def fit(cls, W: int, H: int, canvas_aspect: float) -> Letterbox:
        """Pad to `canvas_aspect` (width / height), sideways or above and below."""
        if not (math.isfinite(canvas_aspect) and canvas_aspect > 0.0):
            raise ValueError(f"canvas aspect must be a positive number, got {canvas_aspect!r}")
        if canvas_aspect >= W / H:
            return cls(W, H, max(float(W), H * canvas_aspect), float(H))
        return cls(W, H, float(W), max(float(H), W / canvas_aspect))

    @property
    def left(self) -> float:
        return 0.5 * (self.padded_W - self.W)

    @property
    def top(self) -> float:
        return 0.5 * (self.padded_H - self.H)

    def fov_y(self, camera_fovy: float) -> float:
        """The viewer's vertical field of view [rad] that shows the padded frame when the
        camera's own is `camera_fovy` [rad]."""
        return 2.0 * math.atan(math.tan(0.5 * camera_fovy) * self.padded_H / self.H)

    def pixel_from_screen(self, x: float, y: float) -> np.ndarray | None:
        """Image pixel (u, v) under canvas point (x, y) (0..1), or None in the padding."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return None
        u = x * self.padded_W - self.left - 0.5
        v = y * self.padded_H - self.top - 0.5
        if not (-0.5 <= u <= self.W - 0.5 and -0.5 <= v <= self.H - 0.5):
            return None
        return np.array([min(max(u, 0.0), self.W - 1.0), min(max(v, 0.0), self.H - 1.0)])

    def screen_from_pixel(self, u: float, v: float) -> tuple[float, float]:
        """Canvas point (0..1) of image pixel (u, v)."""
        return ((u + 0.5 + self.left) / self.padded_W, (v + 0.5 + self.top) / self.padded_H)


@dataclass(frozen=True)
class ViewerPose:
    """A browser's orbit camera: what `client.camera` holds and takes."""

    position: np.ndarray  # [m]
    look_at: np.ndarray  # [m]
    up: np.ndarray
    fov: float  # [rad] vertical

    @classmethod
    def of(cls, camera) -> ViewerPose:
        """The pose of a viser `CameraHandle` (copies)."""
        return cls(np.array(camera.position, float), np.array(camera.look_at, float),
                   np.array(camera.up_direction, float), float(camera.fov))

    def apply(self, camera) -> None:
        """Set a viser `CameraHandle` to this pose (call inside `client.atomic()`)."""
        camera.fov = self.fov
        camera.position = self.position  # moves look_at along; then set it
        camera.look_at = self.look_at
        camera.up_direction = self.up


def camera_pose(camera: PinholeCamera, fov_y: float, look_distance: float = 1.0) -> ViewerPose:
    """The viewer pose that looks through `camera`: its centre, its optical axis, its
    image up, and the vertical field of view `fov_y` [rad] (the letterbox's)."""
    forward, down = camera.cRb[2], camera.cRb[1]
    c = camera.position
    return ViewerPose(c.copy(), c + look_distance * forward, -down.copy(), float(fov_y))


def pose_matches(a: ViewerPose, b: ViewerPose, tol_m: float = 1e-3,
                 tol_rad: float = 1e-3) -> bool:
    """Whether two viewer poses look the same way from the same place (within tolerances)."""
    def unit(v):
        return v / np.linalg.norm(v)

    da, db = unit(a.look_at - a.position), unit(b.look_at - b.position)
    return bool(np.linalg.norm(a.position - b.position) < tol_m
                and math.acos(min(1.0, float(da @ db))) < tol_rad
                and abs(a.fov - b.fov) < tol_rad)
