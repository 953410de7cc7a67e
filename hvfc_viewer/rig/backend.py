"""What a real rig's loop needs beside the devices themselves: the robot's address
(`franka://HOST`), the wrist F/T sensor's wrench as the loop's F_e, and the first move to
the scenario's start posture.

F_e from a wrist F/T sensor (`WristForce`): the loop's F_e is the force the tool applies to
the environment, in world axes, without the hand's weight, as the plant's wrist sensor
gives it (rig/plant.py `wrist_force`). A sensor mounted at the flange with its axes as the
plant's sensor site (the hand's) reads the load the tool puts on it (ATI's convention),
f_s = R^T (m g + f_env) [N, sensor axes]; so F_e = -f_env = R f_s - m g, with R the sensor's
axes in the world at the measured q (the controller's model) and m the hand's mass (hand,
fingers and marker, the same subtree the plant's sensor carries). The sensor is biased
once at the start (its offset then holds m g at the start posture, added back here), and
the hand's inertial force, which the plant's sensor removes with its accelerometer, is
neglected (below 0.1 N at the loop's tip speeds). Only the force is used: the laws take
no wrist torque.
"""

from __future__ import annotations

from urllib.parse import urlsplit

import numpy as np
import pinocchio as pin

from .robot import PandaModel

ROBOT_SCHEMES = ("franka",)
GRAVITY = np.array([0.0, 0.0, -9.81])  # [m/s^2] world
# The first move to the scenario's start posture: a joint impedance (libfranka's joint
# impedance example's stiffness, 0.4 x its damping: its own damping rings on franka-sim's
# start posture, joints 1 and 3 aligned) along a minimum-jerk path at most MOVE_SPEED fast.
MOVE_STIFFNESS = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])  # [N m/rad]
MOVE_DAMPING = np.array([20.0, 20.0, 20.0, 20.0, 12.0, 10.0, 6.0])  # [N m s/rad]
MOVE_SPEED = 0.5  # [rad/s] the largest joint speed of the path (a quarter of the limits)
MOVE_SETTLE = 1.0  # [s] held at the end before the scenario starts
MOVE_TOLERANCE = 0.01  # [rad] the start posture reached within this, per joint


def parse_robot_url(url: str) -> str:
    """The robot's host of "franka://HOST"; ValueError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme not in ROBOT_SCHEMES or not parts.hostname or parts.path not in ("", "/"):
        raise ValueError(f"a robot is given as franka://HOST (a Franka's FCI address), "
                         f"not {url!r}")
    if parts.port is not None:
        raise ValueError(f"{url}: libfranka's port is fixed (1337): give the host only")
    return parts.hostname


def open_franka(url: str, model: PandaModel, dry_run: bool = False):
    """A `FrankaRobot` at `url` (franka://HOST), gravity g(q) from `model` (the law's own
    model: what the law adds, the robot's side takes away again)."""
    from .franka import FrankaRobot

    host = parse_robot_url(url)
    pm, data = model.model, model.model.createData()
    return FrankaRobot(host, lambda q: pin.computeGeneralizedGravity(pm, data, q),
                       dry_run=dry_run)


class WristForce:
    """F_e [N, world] from a wrist F/T sensor's wrench (see the module)."""

    def __init__(self, model: PandaModel, hand_mass: float) -> None:
        self.model, self.data = model.model, model.model.createData()
        self.frame = model.model.getFrameId("panda_hand")
        self.weight = hand_mass * GRAVITY  # [N, world]
        self.offset = np.zeros(3)  # [N, sensor axes] the weight the bias took away

    def _rotation(self, q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.frame).rotation

    def biased(self, q: np.ndarray) -> None:
        """The sensor was biased (zeroed) at rest at posture q."""
        self.offset = self._rotation(q).T @ self.weight

    def __call__(self, wrench: np.ndarray, q: np.ndarray) -> np.ndarray:
        f_s = np.asarray(wrench, float)[:3] + self.offset
        return self._rotation(q) @ f_s - self.weight


class PostureMove:
    """A minimum-jerk joint path from q_start to q_goal, tracked by a joint impedance over
    gravity: `torque(t, q, dq, g)` is the full torque (gravity g included) at time t [s]
    since the move began; `done(t, q)` once settled at the goal."""

    def __init__(self, q_start: np.ndarray, q_goal: np.ndarray) -> None:
        self.q0 = np.asarray(q_start, float).copy()
        self.q1 = np.asarray(q_goal, float).copy()
        span = float(np.max(np.abs(self.q1 - self.q0)))
        self.duration = max(1.875 * span / MOVE_SPEED, 0.5)  # min-jerk's peak: 1.875 x mean

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = min(max(t / self.duration, 0.0), 1.0)
        shape = s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)
        rate = 30.0 * s * s * (1.0 - s) ** 2 / self.duration
        delta = self.q1 - self.q0
        return self.q0 + shape * delta, rate * delta

    def torque(self, t: float, q: np.ndarray, dq: np.ndarray, g: np.ndarray) -> np.ndarray:
        q_ref, dq_ref = self.reference(t)
        return g + MOVE_STIFFNESS * (q_ref - q) + MOVE_DAMPING * (dq_ref - dq)

    def done(self, t: float, q: np.ndarray) -> bool:
        return (t >= self.duration + MOVE_SETTLE
                and float(np.max(np.abs(q - self.q1))) < MOVE_TOLERANCE)
