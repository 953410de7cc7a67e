"""A real robot's part of the loop (one job: what a tick does before the law on a robot
that is not the simulator): the plant follows the measured posture; after a reset the
robot is moved to the scenario's start posture (`rig.backend.PostureMove`, not logged:
the scenario's time starts once it is there; a dry run starts where the robot is); a
stall (more than STALL_TICKS of the robot's control ticks without a command at once) is
a safe stop.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..rig.backend import PostureMove
from ..rig.camera import PinholeCamera
from ..rig.device import DeviceError, Robot, RobotState
from ..rig.plant import Plant
from ..rig.robot import PandaModel
from .log import column

STALL_TICKS = 50  # a real robot's control ticks missed at once: the loop stalled
MOVE_TIMEOUT = 10.0  # [s] the move to the start posture may take this much longer than planned
_T, _Q, _P_TRUE, _P_D, _TAU = (column(k) for k in ("t", "q", "p_true", "p_d", "tau"))


class RealRig:
    """The start, the stall check and the following of a real robot `arm`. `start(q, dq)`
    starts the scenario at that posture; `stop(message)` is the robot's failure (the loop
    leaves it alone), `safe_stop(message)` the loop's own safe stop (commands go on)."""

    def __init__(self, arm: Robot, plant: Plant, model: PandaModel, camera: PinholeCamera,
                 q_start: np.ndarray, start: Callable, stop: Callable,
                 safe_stop: Callable) -> None:
        self.arm, self.plant, self.model, self.camera = arm, plant, model, camera
        self.q_start = np.asarray(q_start, float)
        self._start, self._stop, self._safe_stop = start, stop, safe_stop
        self.dry_run = bool(getattr(arm, "dry_run", False))
        self.reset()

    def reset(self) -> None:
        self.move: PostureMove | None = None
        self.awaiting = True  # the next tick plans the move from where the robot is
        self._missed_seen = self.arm.missed_deadlines
        self.t0 = 0.0  # [s] the robot's time at the scenario's (or the move's) start

    @property
    def starting(self) -> bool:
        return self.awaiting or self.move is not None

    def follow(self, state: RobotState, kinematics: bool = True) -> float:
        """The plant at the robot's posture (its kinematics now, or by `after_write`); the
        scenario's time [s]."""
        t = state.t - self.t0
        self.plant.follow(t, state.q, state.dq, kinematics)
        return t

    def after_write(self) -> None:
        """The plant's kinematics at this tick's posture, once the robot has its command
        (for the page and the next tick's renders: off the robot's read-to-write path)."""
        self.plant.follow_kinematics()

    def before_law(self, state: RobotState, row: np.ndarray, dt: float
                   ) -> tuple[float | None, tuple | None]:
        """(the scenario's time [s], None) when the law is to run this tick; (None, the
        tick's state for the page) while the robot moves to its start posture."""
        arm = self.arm
        if self.awaiting:
            self.awaiting = False
            self.t0 = state.t
            if self.dry_run:  # never commanded: the scenario starts where the robot is
                self._start(state.q, state.dq)
            else:
                self.move = PostureMove(state.q, self.q_start)
        missed = arm.missed_deadlines - self._missed_seen
        self._missed_seen = arm.missed_deadlines
        if missed > STALL_TICKS:
            self._safe_stop(f"the loop stalled: {missed} of the robot's control ticks "
                            f"({missed * dt * 1e3:.0f} ms) passed without a command")
        if self.move is None:
            return self.follow(state, kinematics=False), None
        t = self.follow(state)
        return None, self._moving(t, state, row, dt)

    def _moving(self, t: float, state: RobotState, row: np.ndarray, dt: float) -> tuple:
        move = self.move
        terms = self.model.terms(state.q, state.dq)
        tau = move.torque(t, state.q, state.dq, terms.g)
        try:
            self.arm.write(tau)
        except DeviceError as exc:
            self._stop(str(exc))
            return None
        p = self.camera.pixel(terms.x)  # the page's view of the move: no law, no log
        row[:] = 0.0
        row[_T], row[_Q], row[_P_TRUE], row[_P_D], row[_TAU] = t - move.duration, state.q, p, p, tau
        if move.done(t, state.q):  # there: the scenario starts with the next tick
            self.move = None
            self.t0 = state.t + dt
            self._start(state.q, state.dq)
        elif t > move.duration + MOVE_TIMEOUT:
            far = float(np.max(np.abs(state.q - move.q1)))
            self._stop(f"start_posture_not_reached: the robot is {far:.3f} rad from the "
                       f"scenario's start posture {MOVE_TIMEOUT:g} s after its move")
        return (row, terms, None, None)

    def hold(self) -> None:
        """A paused tick: read, followed, held (`Robot.hold`); DeviceError passes."""
        state = self.arm.read()
        self.follow(state)
        self.arm.hold()
