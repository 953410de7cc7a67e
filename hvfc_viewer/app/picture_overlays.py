"""The 3D overlays of the scene drawn into the camera view's picture: the target ball on
the surface, the tool tip's sphere, the line of sight zeta (seen end-on from the camera: a
dot on the tip), the F_e arrow and the push. They are projected with the camera model that
rendered the image, so they are in register with it by construction; a part of an overlay
that the image's depth shows something in front of (the arm, the surface) is not drawn.

The colours are the 3D scene's (scene_nodes): the page's legend holds for both views.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..rig.camera import PinholeCamera
from .scene_nodes import FORCE_ARROW_SCALE

OCCLUSION_SLACK = 0.02  # [m] an overlay point this far behind the depth shown still counts
SEGMENT_SAMPLES = 24  # points along a segment tested against the depth
TARGET_RADIUS, TIP_RADIUS = 0.01, 0.014  # [m] the 3D scene's balls
PUSH_ARROW_SCALE = 0.01  # [m/N] as the 3D scene draws it
TARGET_RGB, TIP_RGB, ZETA_RGB = (255, 220, 0), (230, 20, 20), (60, 140, 255)
FORCE_RGB, PUSH_RGB = (255, 120, 0), (200, 0, 200)
SUB = 4  # cv2 drawing with 2 bits of sub-pixel precision
SHIFT = 2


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


def _pt(p) -> tuple[int, int]:
    return int(round(p[0] * SUB)), int(round(p[1] * SUB))


def draw_segment(out: np.ndarray, proj: Projector, a, b, rgb, thickness: int = 2,
                 head: bool = False) -> None:
    """Segment a -> b [m, world], its visible stretches only; an arrowhead at b if asked
    and b is visible."""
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
        if n > 4.0:
            d /= n
            for side in (1.0, -1.0):
                w = q - 7.0 * d + side * 4.0 * np.array([-d[1], d[0]])
                cv2.line(out, _pt(q), _pt(w), rgb, thickness, cv2.LINE_AA, shift=SHIFT)


def draw_scene_overlays(image: np.ndarray, camera: PinholeCamera, depth: np.ndarray | None,
                        x, F_e, target=None, push=None) -> np.ndarray:
    """The image with the overlays of one state: the tip at x [m], the contact force F_e
    [N], the target ball at `target` [m] (None: not on the surface) and the push (grab
    point [m], force [N]) if the gizmo pulls. Copies the image."""
    out = image.copy()
    proj = Projector(camera, depth)
    x = np.asarray(x, float)
    if target is not None and proj.visible(target):
        cv2.circle(out, _pt(proj.pixel(target)), int(round(SUB * proj.radius(target,
                   TARGET_RADIUS))), TARGET_RGB, -1, cv2.LINE_AA, shift=SHIFT)
    F_e = np.asarray(F_e, float)
    if np.linalg.norm(F_e) > 1e-6:
        draw_segment(out, proj, x, x + FORCE_ARROW_SCALE * F_e, FORCE_RGB, head=True)
    if push is not None:
        grab, force = (np.asarray(c, float) for c in push)
        if np.linalg.norm(force) > 1e-9:
            draw_segment(out, proj, grab, grab + PUSH_ARROW_SCALE * force, PUSH_RGB,
                         head=True)
    if proj.visible(x):  # last: on top of the arrows that start there
        p = proj.pixel(x)
        cv2.circle(out, _pt(p), int(round(SUB * proj.radius(x, TIP_RADIUS))), TIP_RGB, 1,
                   cv2.LINE_AA, shift=SHIFT)
        cv2.circle(out, _pt(p), 3 * SUB, ZETA_RGB, -1, cv2.LINE_AA, shift=SHIFT)
    return out
