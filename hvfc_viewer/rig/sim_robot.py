"""The MuJoCo plant as a `Robot` (rig/device.py): the loop's default backend, a thin adapter
that changes no number of a simulated run.

`read()` is the plant's state and its sensors as they are (q, dq, the wrist sensor's F_e
and the contacts' and disturbance's tau_e: the simulator's truth, `simulated = True`, which
the loop logs as such and passes through its sensor models); `write(tau)` is one physics
step with the law's full torque (MuJoCo has no gravity compensation of its own; its
motors clip to the torque limits); `hold()` steps with the plant's own bias torque
(gravity and Coriolis) less a joint damping. The simulated clock is the loop's to pace
(`paces_itself = False`); the plant's errors (an unstable step) are the loop's concern
(`Plant.unstable`), not a robot error: `error` is always None.
"""

from __future__ import annotations

import numpy as np

from .device import RobotState
from .plant import Plant

HOLD_DAMPING = np.array([10.0, 10.0, 10.0, 10.0, 3.0, 3.0, 3.0])  # [N m s/rad] hold()


class SimRobot:
    """`Robot` over a `Plant` (one owner, the loop's thread)."""

    simulated = True  # read() is the simulator's truth
    paces_itself = False  # read() returns at once: the runner paces the loop
    missed_deadlines = 0  # the plant waits for every command
    error = None

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.dt = plant.dt
        self._new = object.__new__  # a RobotState without the checks: the plant's arrays
        self._set = object.__setattr__  # have their shapes (the 1 kHz tick: ~4 us saved)

    def read(self) -> RobotState:
        plant = self.plant
        data = plant.data
        state = self._new(RobotState)
        for name, value in (("t", float(data.time)), ("q", data.qpos.copy()),
                            ("dq", data.qvel.copy()), ("tau_ext", plant.external_torque()),
                            ("O_F_ext", plant.wrist_force())):
            self._set(state, name, value)
        return state

    def write(self, tau_cmd: np.ndarray) -> None:
        self.plant.step(tau_cmd)

    def hold(self) -> None:
        data = self.plant.data
        self.plant.step(data.qfrc_bias - HOLD_DAMPING * data.qvel)

    def recover(self) -> None:
        """Nothing to clear (the loop's reset resets the plant)."""

    def close(self) -> None:
        """The plant is the loop's: closed with it."""
