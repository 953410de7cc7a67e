"""Where each browser's picture-in-picture panel sits on its canvas (views.py): its size,
a share of the canvas height that a narrow canvas (a tall window, a phone) caps by its
width, and its corner: the first of the canvas's order that does not hide the tool tip,
so that zooming in onto the tip never puts it behind the panel.

Geometry as in camera_view.py: the panel faces the viewer PIP_DISTANCE ahead; world frame
{B}, the viewer's rotation R in OpenCV axes (x right, y down, z forward).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .camera_view import PIP_DISTANCE, PIP_MARGIN, ImagePanel

PIP_SIZES = {"small": 0.36, "large": 0.72}  # share of the canvas height
PIP_WIDTHS = {"small": 0.5, "large": 0.9}  # and at most this share of its width
# The corners the panel may take, in order, the first that does not hide the tool tip: a
# wide canvas has the control panel beside it; a tall one (a phone) has viser's bottom
# sheet over its lower edge
PIP_CORNERS_WIDE = ("lower-left", "upper-left", "lower-right", "upper-right")
PIP_CORNERS_TALL = ("upper-left", "upper-right", "lower-left", "lower-right")
PIP_TIP_CLEARANCE = 0.04  # share of the canvas height kept between the tip and the panel


def pip_share(size: str, aspect: float, W: int, H: int) -> float:
    """The share of the canvas height a picture-in-picture panel of `size` takes: PIP_SIZES's,
    less on a canvas (width / height `aspect`) too narrow for it to stay within PIP_WIDTHS
    of its width."""
    return min(PIP_SIZES[size], PIP_WIDTHS[size] * aspect * H / W)


def pip_in_corner(panel: ImagePanel, corner: str, R: np.ndarray, fov_y: float,
                  aspect: float) -> ImagePanel:
    """The lower-left panel of `pip_panel` moved to `corner` ("upper-right", ...) of the
    view (the viewer's rotation R, vertical field of view fov_y [rad], canvas aspect)."""
    half_h = PIP_DISTANCE * math.tan(0.5 * fov_y)
    margin = 2.0 * half_h * PIP_MARGIN
    dx = 2.0 * half_h * aspect - 2.0 * margin - panel.render_width if "right" in corner else 0.0
    dy = -(2.0 * half_h - 2.0 * margin - panel.render_height) if "upper" in corner else 0.0
    return dataclasses.replace(panel, center=panel.center + np.asarray(R, float) @ [dx, dy, 0.0])


def pip_hides(panel: ImagePanel, point, position, fov_y: float, clearance: float) -> bool:
    """Whether `panel` covers world point `point` [m] for a viewer at `position`, or comes
    within `clearance` (a share of the canvas height) of it."""
    p = panel.R.T @ (np.asarray(point, float) - np.asarray(position, float))
    if p[2] <= 1e-9:
        return False  # behind the viewer: not on the canvas
    q = p[:2] * PIP_DISTANCE / p[2]
    c = panel.R.T @ (panel.center - np.asarray(position, float))
    pad = clearance * 2.0 * PIP_DISTANCE * math.tan(0.5 * fov_y)
    return bool(abs(q[0] - c[0]) < 0.5 * panel.render_width + pad
                and abs(q[1] - c[1]) < 0.5 * panel.render_height + pad)
