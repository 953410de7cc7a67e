"""A peer to time the controller step against: an operational-space loop body on the Panda.

The math is that of the operational-space controller in mjctrl's `opspace.py` (Kevin
Zakka, github.com/kevinzakka/mjctrl, MIT licence), written again here from its equations,
on this project's MuJoCo Panda (the plant's own model and data) and its tool-tip site:

- the twist to the target pose: the position error and the orientation error (the
  quaternion difference as a rotation vector), each times its gain over the integration
  time step;
- the site's Jacobian (`mj_jacSite`) and the inverse mass matrix (`mj_solveM` on the
  identity);
- the task-space inertia Lambda = (J M^-1 J^T)^-1 (a pseudo-inverse when near singular);
- tau = J^T Lambda (Kp twist - Kd J dq), the nullspace joint PD through
  (I - J^T Jbar^T) with Jbar = M^-1 J^T Lambda, gravity and Coriolis from `qfrc_bias`,
  clipped to the actuators' range.

As in mjctrl, the body reads the model terms MuJoCo's last step left in `data` (qM,
qfrc_bias, the site's pose): what it costs is the Jacobian, the solve and the linear
algebra, not a dynamics pass. The gains are of the size mjctrl's example uses; they do
not change the cost.
"""

from __future__ import annotations

import mujoco
import numpy as np

INTEGRATION_DT = 1.0  # [s] the twist is the pose error per second
K_POS, K_ORI = 0.95, 0.95  # the share of the pose error the twist asks for
KP = np.array([100.0, 100.0, 100.0, 50.0, 50.0, 50.0])  # task stiffness: position, orientation
KD = 2.0 * np.sqrt(KP)  # damping ratio 1
KP_NULL = np.full(7, 75.0)
KD_NULL = 2.0 * np.sqrt(KP_NULL)
SINGULAR_DET = 1e-2  # below this |det(J M^-1 J^T)|, the pseudo-inverse


class OpSpaceBody:
    """One loop body: `__call__()` computes tau for the target pose and writes data.ctrl."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, site: str,
                 target_pos: np.ndarray, target_quat: np.ndarray, q_rest: np.ndarray) -> None:
        self.model, self.data = model, data
        self.site_id = model.site(site).id
        self.target_pos, self.target_quat = np.asarray(target_pos, float), target_quat
        self.q_rest = np.asarray(q_rest, float)
        nv = model.nv
        self.jac = np.zeros((6, nv))
        self.twist = np.zeros(6)
        self.site_quat = np.zeros(4)
        self.site_quat_conj = np.zeros(4)
        self.error_quat = np.zeros(4)
        self.M_inv = np.zeros((nv, nv))
        self.eye = np.eye(nv)
        self.low, self.high = model.actuator_ctrlrange.T.copy()

    def __call__(self) -> np.ndarray:
        m, d = self.model, self.data
        twist = self.twist
        twist[:3] = K_POS * (self.target_pos - d.site_xpos[self.site_id]) / INTEGRATION_DT
        mujoco.mju_mat2Quat(self.site_quat, d.site_xmat[self.site_id])
        mujoco.mju_negQuat(self.site_quat_conj, self.site_quat)
        mujoco.mju_mulQuat(self.error_quat, self.target_quat, self.site_quat_conj)
        mujoco.mju_quat2Vel(twist[3:], self.error_quat, 1.0)
        twist[3:] *= K_ORI / INTEGRATION_DT

        jac = self.jac
        mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self.site_id)
        mujoco.mj_solveM(m, d, self.M_inv, self.eye)
        Mx_inv = jac @ self.M_inv @ jac.T
        if abs(np.linalg.det(Mx_inv)) >= SINGULAR_DET:
            Mx = np.linalg.inv(Mx_inv)
        else:
            Mx = np.linalg.pinv(Mx_inv, rcond=SINGULAR_DET)
        dq, q = d.qvel, d.qpos
        tau = jac.T @ Mx @ (KP * twist - KD * (jac @ dq))
        Jbar = self.M_inv @ jac.T @ Mx
        ddq = KP_NULL * (self.q_rest - q) - KD_NULL * dq
        tau += (self.eye - jac.T @ Jbar.T) @ ddq
        tau += d.qfrc_bias
        np.clip(tau, self.low, self.high, out=tau)
        d.ctrl[:] = tau
        return tau
