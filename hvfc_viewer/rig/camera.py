"""Pinhole model of the eye-to-hand camera: the paper's eqs. (1)-(5).

Vision convention for the camera frame {C}: +z forward, +x right, +y down; pixel u grows to
the right and v downward, in pixel-index coordinates (the centre of the top-left pixel is
(0, 0), so the principal point of a W x H image is ((W-1)/2, (H-1)/2)).

    p = (1/z)(R x + t),  R = K cR_b,  t = K ct_b,  z = r_3^T x + t_3        (2), (3)
    dp/dt = (1/z) A dx/dt,  A = R - p r_3^T                                  (4)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# MuJoCo cameras look along their local -z with +y up; vision frames look along +z, +y down.
MUJOCO_TO_VISION = np.diag([1.0, -1.0, -1.0])
# The camera as the compiled law reads it, `PinholeCamera.packed` (control/records.py CAMERA)
PACKED_RECORD = np.dtype([("R", np.float64, (3, 3)), ("t", np.float64, 3),
                          ("R_inv", np.float64, (3, 3))])


def intrinsics(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """K of a square-pixel pinhole with vertical field of view `fovy_deg` (as MuJoCo renders)."""
    f = 0.5 * height / np.tan(0.5 * np.deg2rad(fovy_deg))
    return np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


def look_at_rotation(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cR_b (world -> vision camera frame) for a camera at `position` looking at `target`,
    image rows horizontal (world z up)."""
    up = np.array([0.0, 0.0, 1.0])
    forward = np.asarray(target, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight up or down: any right vector will do
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.vstack([right, down, forward])


@dataclass(frozen=True)
class PinholeCamera:
    K: np.ndarray  # (3,3) intrinsics [px]
    cRb: np.ndarray  # (3,3) rotation world {B} -> camera {C}
    ctb: np.ndarray  # (3,) [m] translation world -> camera, x_C = cRb x_B + ctb
    width: int  # [px]
    height: int  # [px]
    R: np.ndarray = field(init=False, repr=False)
    t: np.ndarray = field(init=False, repr=False)
    R_inv: np.ndarray = field(init=False, repr=False)
    # The same as nested lists of floats, for the 1 kHz loop's per-component arithmetic.
    R_rows: list = field(init=False, repr=False)
    R_inv_rows: list = field(init=False, repr=False)
    t_list: list = field(init=False, repr=False)
    # R, t and R^-1 in one flat float64 array, for the compiled law (a PACKED_RECORD)
    packed: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        R = self.K @ self.cRb
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", self.K @ self.ctb)
        object.__setattr__(self, "R_inv", np.linalg.inv(R))
        object.__setattr__(self, "R_rows", self.R.tolist())
        object.__setattr__(self, "R_inv_rows", self.R_inv.tolist())
        object.__setattr__(self, "t_list", self.t.tolist())
        packed = np.empty(PACKED_RECORD.itemsize // 8)
        record = packed.view(PACKED_RECORD)[0]
        record["R"], record["t"], record["R_inv"] = self.R, self.t, self.R_inv
        object.__setattr__(self, "packed", packed)

    @classmethod
    def from_pose(cls, position, look_at, fovy_deg: float, width: int, height: int):
        cRb = look_at_rotation(np.asarray(position, float), np.asarray(look_at, float))
        return cls(intrinsics(fovy_deg, width, height), cRb, -cRb @ np.asarray(position, float),
                   width, height)

    @classmethod
    def from_config(cls, cam):
        """The camera a scene's `[camera]` table describes (a `scene.CameraConfig`: position,
        look_at, fovy_deg, width, height)."""
        return cls.from_pose(cam.position, cam.look_at, cam.fovy_deg, cam.width, cam.height)

    @classmethod
    def from_mujoco(cls, cam_xpos: np.ndarray, cam_xmat: np.ndarray, fovy_deg: float,
                    width: int, height: int):
        """From a MuJoCo camera's world pose (`data.cam_xpos`, `data.cam_xmat`)."""
        cRb = MUJOCO_TO_VISION @ np.asarray(cam_xmat, float).reshape(3, 3).T
        return cls(intrinsics(fovy_deg, width, height), cRb, -cRb @ np.asarray(cam_xpos, float),
                   width, height)

    @property
    def position(self) -> np.ndarray:
        """Optical centre in the world frame [m]."""
        return -self.cRb.T @ self.ctb

    @property
    def r3(self) -> np.ndarray:
        return self.R[2]

    def depth(self, x: np.ndarray) -> float:
        """z = r_3^T x + t_3 [m] (eq. 3)."""
        return float(self.R[2] @ x + self.t[2])

    def project(self, x: np.ndarray) -> np.ndarray:
        """Homogeneous pixel p = [u, v, 1] of a world point (eq. 2)."""
        h = self.R @ np.asarray(x, float) + self.t
        return h / h[2]

    def pixel(self, x: np.ndarray) -> np.ndarray:
        """(u, v) of world point x: `project(x)[:2]`, in floats (a fraction of its cost)."""
        (R0, R1, R2), (t0, t1, t2) = self.R_rows, self.t_list
        x0, x1, x2 = x.tolist()
        z = R2[0] * x0 + R2[1] * x1 + R2[2] * x2 + t2
        return np.array(((R0[0] * x0 + R0[1] * x1 + R0[2] * x2 + t0) / z,
                         (R1[0] * x0 + R1[1] * x1 + R1[2] * x2 + t1) / z))

    def image_jacobian(self, p: np.ndarray) -> np.ndarray:
        """Depth-independent image Jacobian A = R - p r_3^T (eq. 4)."""
        return self.R - np.outer(p, self.R[2])

    def ray(self, p) -> np.ndarray:
        """Unit direction in {B} of the ray through pixel p, pointing away from the camera:
        R^-1 [u, v, 1] normalised (in floats: the 1 kHz loop calls it)."""
        (a, b, c), (d, e, f), (g, h, i) = self.R_inv_rows
        u, v = float(p[0]), float(p[1])
        z0, z1, z2 = a * u + b * v + c, d * u + e * v + f, g * u + h * v + i
        n = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
        return np.array((z0 / n, z1 / n, z2 / n))

    def in_image(self, p: np.ndarray, margin: float = 0.0) -> bool:
        return bool(margin <= p[0] <= self.width - 1 - margin
                    and margin <= p[1] <= self.height - 1 - margin)

    def ray_plane_intersection(self, p: np.ndarray, point: np.ndarray,
                               normal: np.ndarray) -> np.ndarray | None:
        """Where the ray through pixel p meets the plane (point, normal); None if it never does."""
        d = self.ray(p)
        denom = float(normal @ d)
        if abs(denom) < 1e-9:
            return None
        s = float(normal @ (np.asarray(point, float) - self.position)) / denom
        return self.position + s * d if s > 0 else None
