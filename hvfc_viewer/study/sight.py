"""The camera's view of a case, from its scene alone (no run): the quantities a robotics
reader thinks in when a sweep moves the camera or tilts the surface.

- `camera_elevation_deg`: the angle of the line from the camera's look-at point to the
  camera above the world's horizontal plane (90: looking straight down);
- `zeta_dot_n_min` / `zeta_dot_n_max`: the smallest and largest |zeta . n| over the case's
  target pixels, where zeta is the unit line of sight through the pixel (R^-1 p normalised:
  HVFC's force direction once p = p_d, the paper's Property 1) and n the surface's normal.
  The target pixels are the ellipse's samples (`sim.targets.ellipse_points`), the fixed
  pixel, or the tip's pixel at t = 0 when no pixel is given.

A run's own min |zeta . n| (`zeta_dot_n_min` in its metrics) is taken over its ticks, with
zeta through the mid pixel (p + p_d) / 2; it differs from these by the tracking error.
"""

from __future__ import annotations

import math

import numpy as np

from ..rig.camera import PinholeCamera
from ..rig.robot import PandaModel
from ..sim.targets import ellipse_points

SIGHT_COLUMNS = ("camera_elevation_deg", "zeta_dot_n_min_scene", "zeta_dot_n_max_scene")
SIGHT_LABELS = {
    "camera_elevation_deg": "camera elevation over the horizontal [deg]",
    "zeta_dot_n_min_scene": "min |ζ·n| over the target pixels [-]",
    "zeta_dot_n_max_scene": "max |ζ·n| over the target pixels [-]",
}


def camera_elevation_deg(position, look_at) -> float:
    """[deg] the elevation of the camera seen from its look-at point."""
    d = np.asarray(position, float) - np.asarray(look_at, float)
    return math.degrees(math.asin(float(np.clip(d[2] / np.linalg.norm(d), -1.0, 1.0))))


def target_pixels(scenario, robot: PandaModel | None = None) -> np.ndarray:
    """(k, 2) [px] the pixels the case's target takes (see the module docstring)."""
    tgt = scenario.target
    if tgt.is_ellipse:
        return ellipse_points(tgt)
    if tgt.pixel is not None:
        return np.array([tgt.pixel], float)
    cam = PinholeCamera.from_config(scenario.scene.camera)
    x0 = (robot or PandaModel()).tool_position(scenario.scene.q0)
    return np.array([cam.project(x0)[:2]])


def sight(scenario, robot: PandaModel | None = None) -> dict:
    """The `SIGHT_COLUMNS` of one scenario."""
    scene = scenario.scene
    cam = PinholeCamera.from_config(scene.camera)
    n = np.asarray(scene.surface.normal, float)
    dots = [abs(float(cam.ray(p) @ n)) for p in target_pixels(scenario, robot)]
    return {"camera_elevation_deg": camera_elevation_deg(scene.camera.position,
                                                         scene.camera.look_at),
            "zeta_dot_n_min_scene": min(dots), "zeta_dot_n_max_scene": max(dots)}
