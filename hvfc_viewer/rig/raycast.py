"""Where a ray first meets the robot: the page's test of whether a click in its 3D view
lands on the arm (in front of the surface) rather than on the surface.

The ray is cast (MuJoCo's `mj_ray`) against the arm as it is drawn: the visual meshes of a
`Plant`'s render model (its collision geometry when it has none), posed at given joint
positions, on an MjData of its own, so that any thread may ask while the loop owns the
plant's. Not against the floor, the surface or the marker ball: a click on the tool's
marker means the surface under it.
"""

from __future__ import annotations

import math
import threading

import mujoco
import numpy as np

from .world import GROUP_COLLISION, GROUP_VISUAL


class RobotRaycast:
    """Distances along rays to the robot of `model` (a `Plant`'s `render_model`)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._data = mujoco.MjData(model)
        self._lock = threading.Lock()
        self._groups = np.zeros(mujoco.mjNGROUP, np.uint8)
        visual = bool(np.any(model.geom_group == GROUP_VISUAL))
        self._groups[GROUP_VISUAL if visual else GROUP_COLLISION] = 1
        self._geom = np.zeros(1, np.int32)

    def distance(self, q: np.ndarray, origin, direction) -> float:
        """[m] along the ray from `origin` (world) in `direction` to the first robot geom
        at joint positions `q`; inf when the ray misses the robot."""
        d = np.asarray(direction, float)
        norm = float(np.linalg.norm(d))
        if not (math.isfinite(norm) and norm > 0.0):
            raise ValueError(f"ray direction {direction!r} is not a finite nonzero vector")
        with self._lock:
            self._data.qpos[:] = np.asarray(q, float)
            mujoco.mj_kinematics(self.model, self._data)
            s = mujoco.mj_ray(self.model, self._data, np.asarray(origin, float), d / norm,
                              self._groups, 1, -1, self._geom)
        return s if s >= 0.0 else math.inf
