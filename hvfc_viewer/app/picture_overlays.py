"""The marks the page draws on the camera image, and the page's legend of them.

- The 2D marks (`draw_marks`), on the picture-in-picture image and the camera view's
  picture: the detected marker (a green ring), the target pixel p_d (a yellow cross, open
  in its middle) and the tip's path over the last PATH_SECONDS (a black line).
- The 3D overlays of the scene (`draw_scene_overlays`), on the camera view's picture: the
  target ball on the surface, the tool tip's sphere (a red ring), the line of sight zeta
  (seen end-on from the camera: a blue dot on the tip), the F_e arrow and the push. They
  are projected with the camera model that rendered the image, so they are in register
  with it by construction; a part that the image's depth shows something in front of (the
  arm, the surface) is not drawn.

Sizes are in screen pixels at the size the image is drawn on the page (`screen`: screen
pixels per image pixel), so that a mark reads whatever the panel's size: lines LINE_PX
wide, and marks that sit on one point when the tip has settled (the dot, the ball's ring,
the detection's ring, the cross) at radii apart from one another. The colours are the 3D
scene's (scene_nodes): LEGEND names each mark in its colour, for both views.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..rig.camera import PinholeCamera
from .scene_nodes import FORCE_RGB, PUSH_RGB, TARGET_RGB, TIP_RGB, ZETA_RGB, force_arrow

OCCLUSION_SLACK = 0.02  # [m] an overlay point this far behind the depth shown still counts
SEGMENT_SAMPLES = 24  # points along a segment tested against the depth
TARGET_RADIUS, TIP_RADIUS = 0.01, 0.014  # [m] the 3D scene's balls
PUSH_ARROW_SCALE = 0.01  # [m/N] as the 3D scene draws it
CROSS_RGB, RING_RGB, TRAIL_RGB = (255, 220, 0), (40, 230, 40), (10, 10, 10)
# [screen px] at the size the image is drawn
LINE_PX = 2.0  # every line's width
DOT_PX = 3.0  # zeta's dot (radius)
RING_MIN_PX = 7.0  # the detection's ring (radius), at least
TIP_RING_MIN_PX = DOT_PX + 2.0 * LINE_PX  # the tip ball's ring (the camera view), at least
DETECTION_RADIUS = 14.0  # [camera px, full resolution]: outside the tip ball (~8 px)
CROSS_ARM_PX = 7.0  # the cross's arms, from a gap as wide as the ring
HEAD_PX = (8.0, 5.0)  # an arrowhead's length and half-width
SUB = 4  # cv2 drawing with 2 bits of sub-pixel precision
SHIFT = 2

# (colour, mark, what it means): the legend, in the order a newcomer meets them
MARKS = (
    (TIP_RGB, "red ball", "the tool tip (its marker)"),
    (RING_RGB, "green ring", "the marker as the camera detects it"),
    (CROSS_RGB, "yellow cross", "the target pixel p_d (a yellow ball on the surface in 3D)"),
    (TRAIL_RGB, "black line", "the tip's path over the last 3 s"),
    (ZETA_RGB, "blue line", "zeta, the camera's line of sight to the tip (a dot in the "
                            "camera view)"),
    (FORCE_RGB, "orange arrow", "F_e, the contact force"),
    (PUSH_RGB, "magenta arrow", "your push: drag the gizmo's arrows on the arm"),
)


def _swatch(rgb) -> str:
    r, g, b = rgb
    return (f"<span style='color:#{r:02x}{g:02x}{b:02x};text-shadow:0 0 1px #000'>"
            f"&#9632;</span>")


LEGEND = " &nbsp; ".join(f"{_swatch(rgb)} **{name}** {meaning}" for rgb, name, meaning
                         in MARKS) + ". Click the camera image or the surface to set p_d."


def line_width(screen: float) -> int:
    """[image px] a line LINE_PX screen pixels wide, for `screen` screen px per image px."""
    return max(1, math.ceil(LINE_PX / max(screen, 1e-6) - 1e-9))


def _pt(p) -> tuple[int, int]:
    return int(round(p[0] * SUB)), int(round(p[1] * SUB))


def _r(radius: float) -> int:
    return max(1, int(round(radius * SUB)))


def draw_marks(image: np.ndarray, p_meas, p_d, path, scale: float = 1.0,
               screen: float = 1.0, around: float = 0.0) -> np.ndarray:
    """The image with the 2D marks of one state (pixels of the camera's full resolution:
    the detection p_meas (None: none), the target p_d, the tip's recent path), the image
    being `scale` of that resolution (0.5: half as wide) and drawn `screen` screen px per
    image px on the page; the detection's ring outside a ring of radius `around` [image
    px] on it (the tip ball's, in the camera view). Copies the image."""
    out = image.copy()
    px = 1.0 / screen  # [image px] per screen px
    width = line_width(screen)

    def at(p) -> np.ndarray:  # a camera pixel's place in this image (pixel-index centres)
        return (np.asarray(p, float) + 0.5) * scale - 0.5

    if len(path) > 1:
        pts = np.round(at(np.asarray(path, float)) * SUB).astype(np.int32)
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], False, TRAIL_RGB, width, cv2.LINE_AA,
                      shift=SHIFT)
    ring = max(RING_MIN_PX * px, DETECTION_RADIUS * scale, around + 2.0 * LINE_PX * px)
    if p_meas is not None:
        cv2.circle(out, _pt(at(p_meas)), _r(ring), RING_RGB, width, cv2.LINE_AA, shift=SHIFT)
    c = at(p_d)
    gap = ring + 2.0 * LINE_PX * px  # outside the ring: the ring shows in the cross's middle
    arm = gap + CROSS_ARM_PX * px
    for du, dv in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        d = np.array([du, dv]) / math.sqrt(2.0)
        cv2.line(out, _pt(c + gap * d), _pt(c + arm * d), CROSS_RGB, width, cv2.LINE_AA,
                 shift=SHIFT)
    return out


class Projector:
    """Pixels and visibility of world points for one image and its depth image [m] (at
    1/k of the image's resolution), or with no depth (everything visible)."""

    def __init__(self, camera: PinholeCamera, depth: np.ndarray | None) -> None:
        self.camera, self.depth = camera, depth
        self.scale = 1 if depth is None else camera.height // depth.shape[0]

    def pixel(self, x) -> np.ndarray | None:
        """(u, v) of world point x if it is in front of the camera, else None."""
        x = np.asarray(x, float)
        if self.camera.depth(x) <= 1e-6:
            return None
        return self.camera.pixel(x)

    def visible(self, x) -> bool:
        """Whether world point x is in the image and not behind what the image shows."""
        p = self.pixel(x)
        if p is None or not self.camera.in_image(p):
            return False
        if self.depth is None:
            return True
        j, i = (int(c + 0.5) // self.scale for c in p)
        i, j = min(i, self.depth.shape[0] - 1), min(j, self.depth.shape[1] - 1)
        return self.camera.depth(np.asarray(x, float)) <= self.depth[i, j] + OCCLUSION_SLACK

    def radius(self, x, r: float) -> float:
        """[px] the radius of a ball of radius r [m] at world point x."""
        return float(self.camera.K[1, 1]) * r / self.camera.depth(np.asarray(x, float))


def draw_segment(out: np.ndarray, proj: Projector, a, b, rgb, thickness: int = 2,
                 head: bool = False, screen: float = 1.0) -> None:
    """Segment a -> b [m, world], its visible stretches only; an arrowhead at b if asked
    and b is visible (HEAD_PX on the screen)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ts = np.linspace(0.0, 1.0, SEGMENT_SAMPLES + 1)
    seen = [proj.visible(a + t * (b - a)) for t in ts]
    run = None
    for k, vis in enumerate(seen + [False]):
        if vis and run is None:
            run = k
        elif not vis and run is not None:
            if k - 1 > run:
                p, q = proj.pixel(a + ts[run] * (b - a)), proj.pixel(a + ts[k - 1] * (b - a))
                cv2.line(out, _pt(p), _pt(q), rgb, thickness, cv2.LINE_AA, shift=SHIFT)
            run = None
    if head and seen[-1]:
        p, q = proj.pixel(a), proj.pixel(b)
        d = q - p
        n = float(np.linalg.norm(d))
        length, half = (h / screen for h in HEAD_PX)
        if n > 0.5 * length:
            d /= n
            for side in (1.0, -1.0):
                w = q - length * d + side * half * np.array([-d[1], d[0]])
                cv2.line(out, _pt(q), _pt(w), rgb, thickness, cv2.LINE_AA, shift=SHIFT)


def tip_ring(camera: PinholeCamera, x, screen: float = 1.0) -> float:
    """[image px] the radius of the tip ball's ring at tip x [m] in the camera view's
    picture (full resolution, `screen` screen px per image px)."""
    return max(Projector(camera, None).radius(x, TIP_RADIUS), TIP_RING_MIN_PX / screen)


def draw_scene_overlays(image: np.ndarray, camera: PinholeCamera, depth: np.ndarray | None,
                        x, F_e, target=None, push=None, screen: float = 1.0) -> np.ndarray:
    """The image (the camera's full resolution) with the overlays of one state: the tip at
    x [m], the contact force F_e [N], the target ball at `target` [m] (None: not on the
    surface) and the push (grab point [m], force [N]) if the gizmo pulls; drawn `screen`
    screen px per image px on the page. Copies the image."""
    out = image.copy()
    proj = Projector(camera, depth)
    width = line_width(screen)
    px = 1.0 / screen
    x = np.asarray(x, float)
    if target is not None and proj.visible(target):
        cv2.circle(out, _pt(proj.pixel(target)), _r(max(proj.radius(target, TARGET_RADIUS),
                   3.0 * px)), TARGET_RGB, -1, cv2.LINE_AA, shift=SHIFT)
    F_e = np.asarray(F_e, float)
    if np.linalg.norm(F_e) > 1e-6:
        draw_segment(out, proj, *force_arrow(x, F_e), FORCE_RGB, width, True, screen)
    if push is not None:
        grab, force = (np.asarray(c, float) for c in push)
        if np.linalg.norm(force) > 1e-9:
            draw_segment(out, proj, grab, grab + PUSH_ARROW_SCALE * force, PUSH_RGB, width,
                         True, screen)
    if proj.visible(x):  # last: on top of the arrows that end there
        p = proj.pixel(x)
        dot, tip = DOT_PX * px, tip_ring(camera, x, screen)
        cv2.circle(out, _pt(p), _r(tip), TIP_RGB, width, cv2.LINE_AA, shift=SHIFT)
        cv2.circle(out, _pt(p), _r(dot), ZETA_RGB, -1, cv2.LINE_AA, shift=SHIFT)
    return out
