"""The closed loop linearised at a contact equilibrium, from the loop itself.

The loop as it runs (MuJoCo plant, sensors one tick old, the camera's frames at its frame
rate, the compiled law, the safety layer) is a sampled system. Over one period of the
camera, `ticks` ticks that hold a whole number of frames, it is a time-invariant map
z -> Phi(z) of the state z = (q_k, dq_k, q_{k-1}, dq_{k-1}): the present and the previous
step (the F/T and joint-torque readings the controller uses are the previous step's). At
an equilibrium z* = Phi(z*), central finite differences of that map give its Jacobian,
the monodromy matrix; the loop is (locally, asymptotically) stable there if and only if
every eigenvalue lies inside the unit circle.

The controller's discrete states are held: in contact, the force reference at f_d, the
marker seen, no limit acting (the equilibrium is checked to be one), and the torque-rate
limiter idle (a perturbation of `eps` moves no torque by 1 Nm in a tick).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from ..sim.loop import Loop

STATE_SIZE = 28  # q, dq now and one step before


@dataclass(frozen=True)
class Linearisation:
    Phi: np.ndarray  # (28, 28) the monodromy matrix over `ticks`
    eigenvalues: np.ndarray  # of Phi, largest modulus first
    ticks: int
    residual: float  # |Phi(z*) - z*|: how much of an equilibrium z* is


class _Snapshot:
    """Everything of a Loop that a tick reads and writes, copied."""

    def __init__(self, loop: Loop) -> None:
        self.data = copy.copy(loop.plant.data)
        self.controller = loop.controller.save_state()
        self.sensing = loop.sensing.save_state()

    def restore(self, loop: Loop) -> None:
        mujoco.mj_copyData(loop.plant.data, loop.plant.model, self.data)  # keeps the views
        loop.controller.restore_state(self.controller)
        loop.sensing.restore_state(self.sensing)


def _set_state(loop: Loop, base: _Snapshot, z: np.ndarray) -> None:
    """The loop as at `base`, with the plant at (q, dq) = z[:14] and its sensors read at the
    step before, z[14:]."""
    base.restore(loop)
    m, d = loop.plant.model, loop.plant.data
    d.qpos[:], d.qvel[:] = z[14:21], z[21:28]
    mujoco.mj_forward(m, d)  # the sensors, contacts and kinematics of the step before
    d.qpos[:], d.qvel[:] = z[0:7], z[7:14]
    d.time = base.data.time
    d.qacc_warmstart[:] = base.data.qacc_warmstart


def _run(loop: Loop, ticks: int) -> np.ndarray:
    d = loop.plant.data
    for _ in range(ticks - 1):
        loop.tick()
    before = np.concatenate([d.qpos, d.qvel])
    loop.tick()
    return np.concatenate([d.qpos, d.qvel, before])


def settle(loop: Loop, seconds: float, ticks: int) -> tuple[_Snapshot, np.ndarray]:
    """Run to t = `seconds` (rounded to a whole number of periods of `ticks`) and return the
    loop's state there and z."""
    n = int(round(seconds / loop.dt / ticks)) * ticks
    d = loop.plant.data
    for _ in range(n - 1):
        loop.tick()
    before = np.concatenate([d.qpos, d.qvel])
    loop.tick()
    z = np.concatenate([d.qpos, d.qvel, before])
    return _Snapshot(loop), z


def linearise(loop: Loop, settle_s: float = 10.0, ticks: int = 100,
              eps: float = 1e-7) -> Linearisation:
    """The monodromy matrix of `loop` over `ticks` ticks (a whole number of camera frames:
    100 ticks = 3 frames at 30 fps) at the equilibrium it settles to in `settle_s`."""
    frames = ticks * loop.dt * loop.scenario.scene.camera.fps
    if abs(frames - round(frames)) > 1e-9:
        raise ValueError(f"ticks: {ticks} ticks hold {frames:g} camera frames, not a whole "
                         "number")
    base, z0 = settle(loop, settle_s, ticks)
    if not (loop.controller.in_contact and not loop.controller.stopped):
        raise RuntimeError("not a contact equilibrium: out of contact or safe-stopped")
    _set_state(loop, base, z0)
    residual = float(np.linalg.norm(_run(loop, ticks) - z0))
    Phi = np.empty((STATE_SIZE, STATE_SIZE))
    for j in range(STATE_SIZE):
        dz = np.zeros(STATE_SIZE)
        dz[j] = eps
        _set_state(loop, base, z0 + dz)
        plus = _run(loop, ticks)
        _set_state(loop, base, z0 - dz)
        minus = _run(loop, ticks)
        Phi[:, j] = (plus - minus) / (2.0 * eps)
    base.restore(loop)
    eig = np.linalg.eigvals(Phi)
    return Linearisation(Phi, eig[np.argsort(-np.abs(eig))], ticks, residual)
