"""Parameters of the simulated world: the contact surface and the eye-to-hand camera.

Frozen dataclasses validated on construction; every bad value raises `ConfigError` naming
the parameter. Units: metres, degrees, N/m, frames per second (simulated time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from .robot import Q0_DEG

JOINT_FRICTION = ("none", "identified")



def vector(name: str, value, n: int) -> tuple[float, ...]:
    """`value` as a tuple of n finite floats, or ConfigError."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ConfigError(f"{name}: expected a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ConfigError(f"{name}: expected {n} numbers, got {len(value)}: {list(value)!r}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ConfigError(f"{name}[{i}]: expected a number, got {v!r}")
        if not math.isfinite(v):
            raise ConfigError(f"{name}[{i}]: must be finite, got {v!r}")
        out.append(float(v))
    return tuple(out)


def number(name: str, value, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, integer: bool = False) -> float:
    """`value` as a finite number within [lo, hi] (or (lo, hi] with lo_open), or ConfigError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{name}: must be finite, got {value!r}")
    if integer and float(value) != int(value):
        raise ConfigError(f"{name}: expected an integer, got {value!r}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ConfigError(f"{name}: must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{name}: must be <= {hi}, got {value!r}")
    return int(value) if integer else float(value)


def rpy_matrix(rpy_deg) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), angles in degrees (the URDF convention)."""
    r, p, y = np.deg2rad(rpy_deg)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@dataclass(frozen=True)
class SurfaceConfig:
    """A rigid planar slab; `point` is the centre of its top face, whose normal is R(rpy) z."""

    point: tuple[float, float, float] = (0.62, 0.17, 0.258)  # [m] world
    rpy_deg: tuple[float, float, float] = (-6.0, 8.0, 0.0)  # [deg] roll, pitch, yaw
    size: tuple[float, float] = (0.6, 0.6)  # [m] edge lengths of the top face
    stiffness: float = 5000.0  # [N/m] normal contact stiffness felt by the tool
    damping_ratio: float = 0.3  # [-] MuJoCo's solref dampratio (README: below 1, a sliding
    # tool does not lift off: MuJoCo's soft frictional contact lifts it by ~mu 2 tc z^2 v)
    friction: float = 0.0  # [-] Coulomb coefficient; 0 = frictionless

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", vector("surface.point", self.point, 3))
        object.__setattr__(self, "rpy_deg", vector("surface.rpy_deg", self.rpy_deg, 3))
        size = vector("surface.size", self.size, 2)
        for i, s in enumerate(size):
            number(f"surface.size[{i}]", s, 0.0, 5.0, lo_open=True)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "stiffness",
                           number("surface.stiffness", self.stiffness, 100.0, 1e6))
        object.__setattr__(self, "damping_ratio",
                           number("surface.damping_ratio", self.damping_ratio, 0.0, 10.0, True))
        object.__setattr__(self, "friction", number("surface.friction", self.friction, 0.0, 2.0))

    @property
    def rotation(self) -> np.ndarray:
        return rpy_matrix(self.rpy_deg)

    @property
    def normal(self) -> np.ndarray:
        """Unit outward normal of the top face, world frame."""
        return self.rotation[:, 2]


@dataclass(frozen=True)
class CameraConfig:
    """The fixed eye-to-hand camera: pose, optics and timing."""

    position: tuple[float, float, float] = (1.45, 0.65, 1.30)  # [m] world
    look_at: tuple[float, float, float] = (0.45, 0.10, 0.30)  # [m] world
    fovy_deg: float = 45.0  # [deg] vertical field of view
    width: int = 640  # [px]
    height: int = 480  # [px]
    fps: float = 30.0  # [1/s] frames per simulated second
    latency_frames: int = 0  # frames between exposure and delivery to the controller
    noise_px: float = 0.0  # [px] std of Gaussian noise added to the detected centre

    def __post_init__(self) -> None:
        pos = vector("camera.position", self.position, 3)
        tgt = vector("camera.look_at", self.look_at, 3)
        if np.linalg.norm(np.subtract(tgt, pos)) < 1e-3:
            raise ConfigError("camera.look_at: must differ from camera.position")
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "look_at", tgt)
        object.__setattr__(self, "fovy_deg", number("camera.fovy_deg", self.fovy_deg, 1.0, 170.0))
        object.__setattr__(self, "width", number("camera.width", self.width, 16, 4096,
                                                 integer=True))
        object.__setattr__(self, "height", number("camera.height", self.height, 16, 4096,
                                                  integer=True))
        object.__setattr__(self, "fps", number("camera.fps", self.fps, 0.0, 1000.0, True))
        object.__setattr__(self, "latency_frames",
                           number("camera.latency_frames", self.latency_frames, 0, 100,
                                  integer=True))
        object.__setattr__(self, "noise_px", number("camera.noise_px", self.noise_px, 0.0, 100.0))


@dataclass(frozen=True)
class SceneConfig:
    """Everything the plant needs: start configuration, surface, camera, and a payload the
    plant carries that the controller's model does not know (model mismatch)."""

    q0_deg: tuple[float, ...] = Q0_DEG
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    payload_kg: float = 0.0  # [kg] at the flange, above the wrist F/T sensor
    joint_friction: str = "none"  # or "identified": the Panda's (robot.joint_friction)

    def __post_init__(self) -> None:
        object.__setattr__(self, "q0_deg", vector("robot.q0_deg", self.q0_deg, 7))
        if self.joint_friction not in JOINT_FRICTION:
            raise ConfigError(f"robot.joint_friction: expected one of {JOINT_FRICTION}, got "
                              f"{self.joint_friction!r}")
        object.__setattr__(self, "payload_kg",
                           number("model.payload_kg", self.payload_kg, 0.0, 3.0))
        if not isinstance(self.surface, SurfaceConfig):
            raise ConfigError(f"surface: expected SurfaceConfig, got {type(self.surface)}")
        if not isinstance(self.camera, CameraConfig):
            raise ConfigError(f"camera: expected CameraConfig, got {type(self.camera)}")

    @property
    def q0(self) -> np.ndarray:
        return np.deg2rad(np.array(self.q0_deg))
