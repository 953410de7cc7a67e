"""The devices the loop runs against, simulated or real: a torque-controlled arm, a wrist
force/torque sensor and a camera, each a small protocol (typing.Protocol, so the plant's
adapter and a hardware driver need no common base class).

Conventions (the project's, whichever backend):
- tau_ext [N m]: the external joint torque acting ON the robot (a tool contact F_e gives
  tau_ext = -J^T F_e); O_F_ext [N]: the force the tool applies to the environment, world
  axes (the plant's F_e).
- Robot.write takes the control law's full joint torque, gravity included (the paper's
  eq. 8); a backend whose robot compensates gravity itself (a Franka) subtracts it, and
  every backend keeps the command within the torque and torque-rate limits
  (`limit_torque`).
- One tick: read() (a real robot blocks until its next control tick), then exactly one
  write() or hold().
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from hvfc_viewer.rig.robot import NQ, TORQUE_LIMITS, TORQUE_RATE_LIMIT


class DeviceError(RuntimeError):
    """A device refused or failed; `name` is the short machine-readable reason (for a
    robot its own error or reflex name, e.g. "joint_position_limits_violation")."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(f"{name}: {message}")
        self.name = name


class DeviceLostError(DeviceError):
    """The connection to a device is gone (no answer within its timeout)."""


def _vector(name: str, value, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise ValueError(f"RobotState.{name} must have shape ({size},), got {array.shape}")
    return array


@dataclass(frozen=True)
class RobotState:
    """One tick's measurement: t [s], q [rad] (7), dq [rad/s] (7), tau_ext [N m] (7, acting
    on the robot), O_F_ext [N] (3, the tool on the environment; None where unknown)."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau_ext: np.ndarray
    O_F_ext: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _vector("q", self.q, NQ))
        object.__setattr__(self, "dq", _vector("dq", self.dq, NQ))
        object.__setattr__(self, "tau_ext", _vector("tau_ext", self.tau_ext, NQ))
        if self.O_F_ext is not None:
            object.__setattr__(self, "O_F_ext", _vector("O_F_ext", self.O_F_ext, 3))


@runtime_checkable
class Robot(Protocol):
    """A torque-controlled 7-joint arm at a fixed control period `dt` [s]."""

    dt: float
    missed_deadlines: int  # control ticks the robot saw without a fresh command

    def read(self) -> RobotState:
        """This tick's state (a real robot: blocks until its next control tick)."""
        ...

    def write(self, tau_cmd: np.ndarray) -> None:
        """Command the law's full joint torque [N m] (7), gravity included."""
        ...

    def hold(self) -> None:
        """Pause for this tick: gravity compensation and joint damping only."""
        ...

    def recover(self) -> None:
        """Clear the robot's error (reflex) so that control can go on."""
        ...

    @property
    def error(self) -> str | None:
        """The robot's own error or reflex name, None while it runs."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class ForceTorqueSensor(Protocol):
    def read(self) -> np.ndarray:
        """The newest wrench (6): force [N], torque [N m], in the sensor frame."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class CameraDevice(Protocol):
    """A calibrated camera: pinhole K [px], distortion `dist` (OpenCV's order), the pose
    x_C = cRb x_B + ctb, the image size [px]."""

    K: np.ndarray
    dist: np.ndarray
    cRb: np.ndarray
    ctb: np.ndarray
    width: int
    height: int

    def read(self) -> tuple[float, np.ndarray] | None:
        """(time [s], BGR image) of a frame not returned before, or None if none is new."""
        ...

    def close(self) -> None: ...


def limit_torque(tau: np.ndarray, last: np.ndarray, dt: float,
                 limits: np.ndarray = TORQUE_LIMITS,
                 rate: float = TORQUE_RATE_LIMIT,
                 also: np.ndarray | None = None) -> np.ndarray:
    """`tau` clipped to +-`limits` and then moved at most (`rate` - 1e-3) * `dt` from `last`
    (libfranka's limitRate margin, so that a limited command never meets the robot's own
    check exactly), and from `also` too where the two are within two such steps (a robot
    whose check may difference against either). `last` (and `also`) must be within the
    limits; the result then is too."""
    step = (rate - 1e-3) * dt
    lo, hi = last - step, last + step
    if also is not None:
        both_lo, both_hi = np.maximum(lo, also - step), np.minimum(hi, also + step)
        meet = both_lo <= both_hi
        lo, hi = np.where(meet, both_lo, lo), np.where(meet, both_hi, hi)
    return np.clip(np.clip(tau, -limits, limits), lo, hi)
