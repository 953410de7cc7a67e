"""The paper's law, readable: HVFC and its PVFC baseline in numpy, one block per equation.

This is the reference the compiled kernels (`kernels.law`) are held to in the tests; it
forms every matrix the paper writes, so it reads like the paper and costs ~40 us a call.
The equations are numbered as in the paper, with the fixes of its reading notes:

- (10) uses q~ = q - q_d (the paper's q_d - q is positive feedback);
- (13) projects the force error as k_f zeta zeta^T F~_e (the paper's k_f zeta^T F~_e is a
  scalar added to a 3-vector);
- Omega = Lambda (J M^-1 C - Jdot) M^-1 J^T Lambda, the operational-space Coriolis matrix;
- PVFC differs from HVFC only in its force term, -k_f F~_e, not projected (the paper's
  "+ Dbar^+ Dbar^T K_I dx" would be negative damping);
- F_e is the force the tool applies to the environment, tau_e the external torque acting
  on the robot, both in the world frame {B}.

`u` is any object with these attributes (the law interface's inputs have them all):
q, dq [rad, rad/s] (7,); M (7, 7), C (7, 7), g (7,) the model terms at (q, dq); J, dJ
(3, 7) the tool tip's translational Jacobian and its time derivative; p, p_d [px] (2,)
the marker's pixel and the target; F_e, F_d [N] (3,) the measured and desired contact
force; tau_e [N m] (7,); q_d [rad] (7,) the nullspace rest posture; `gains` with K_s,
K_v, K_I (3,), k_f, B_d, K_d (7,) (diagonals); `camera` with R = K cR_b (3, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PaperTerms:
    """The torque and the intermediate terms the paper names (all in {B})."""

    tau: np.ndarray  # (7,) [N m] tau_c, eq. (8)
    F_c: np.ndarray  # (3,) [N] the hybrid control force, eq. (13)
    tau_null: np.ndarray  # (7,) [N m] M N tau_n, the nullspace torque of eq. (8)
    zeta: np.ndarray  # (3,) the force loop's axis, Property 1
    D: np.ndarray  # (3, 3) Property 1
    Lambda: np.ndarray  # (3, 3) [kg] the task-space inertia of eq. (12)
    Omega: np.ndarray  # (3, 3) the operational-space Coriolis matrix of eq. (13)
    N: np.ndarray  # (7, 7) the nullspace projector
    dx: np.ndarray  # (3,) [m/s] the tip's velocity, eq. (7)
    F_tilde: np.ndarray  # (3,) [N] F_e - F_d


def hvfc(u) -> PaperTerms:
    """The paper's HVFC: eqs. (8), (10) and (13), the force error projected on zeta."""
    return _paper_law(u, project_force=True)


def pvfc(u) -> PaperTerms:
    """The Case 1 baseline (PVFC): the same law with the force error not projected."""
    return _paper_law(u, project_force=False)


def _paper_law(u, project_force: bool) -> PaperTerms:
    M, C, g, J, dJ = u.M, u.C, u.g, u.J, u.dJ
    q, dq = np.asarray(u.q, float), np.asarray(u.dq, float)
    G = u.gains
    K_s, K_v, K_I = np.diag(G.K_s), np.diag(G.K_v), np.diag(G.K_I)
    B_d, K_d = np.diag(G.B_d), np.diag(G.K_d)

    # (7) the tip's velocity
    dx = J @ dq

    # The nullspace projector of Section III-A: N = I - J^N J, J^N = M^-1 J^T Lambda
    M_inv = np.linalg.inv(M)
    Lambda = np.linalg.inv(J @ M_inv @ J.T)  # (12)
    J_N = M_inv @ J.T @ Lambda
    N = np.eye(len(q)) - J_N @ J

    # (10) the nullspace impedance, M_d = M, q_d constant (dq_d = ddq_d = 0)
    q_tilde = q - u.q_d
    tau_n = -np.linalg.inv(M) @ (B_d @ dq + K_d @ q_tilde)

    # (2)-(4) the camera: homogeneous pixels p, p_d; A = R - p r_3^T
    R = u.camera.R
    r_3 = R[2]
    p = np.r_[u.p, 1.0]
    p_tilde = p - np.r_[u.p_d, 1.0]
    A = R - np.outer(p, r_3)

    # Property 1: D = A^T + 1/2 r_3 p~^T, Z = [d_1, d_2, r_3], zeta the normalised 3rd row
    # of Z^-1; Dbar = [d_1, d_2], Dbar^+ = Dbar (Dbar^T Dbar)^-1
    D = A.T + 0.5 * np.outer(r_3, p_tilde)
    Z = np.column_stack([D[:, 0], D[:, 1], r_3])
    zeta = np.linalg.inv(Z)[2]
    zeta = zeta / np.linalg.norm(zeta)
    D_bar = D[:, :2]
    D_bar_plus = D_bar @ np.linalg.inv(D_bar.T @ D_bar)

    # Omega, the operational-space Coriolis matrix (the notes' reading of eq. 13)
    Omega = Lambda @ (J @ M_inv @ C - dJ) @ M_inv @ J.T @ Lambda

    # (13) the hybrid control force: model compensation, damping, force, vision
    F_tilde = np.asarray(u.F_e, float) - np.asarray(u.F_d, float)
    force_term = G.k_f * (np.outer(zeta, zeta) @ F_tilde if project_force else F_tilde)
    F_c = (-Lambda @ dJ @ dq - Lambda @ J @ M_inv @ u.tau_e
           - (K_v + Omega) @ dx
           - force_term
           - D @ K_s @ p_tilde
           - D_bar_plus @ D_bar.T @ K_I @ dx)

    # (8) the control torque
    tau_null = M @ N @ tau_n
    tau = J.T @ F_c + tau_null + C @ dq + g
    return PaperTerms(tau=tau, F_c=F_c, tau_null=tau_null, zeta=zeta, D=D, Lambda=Lambda,
                      Omega=Omega, N=N, dx=dx, F_tilde=F_tilde)


def desired_force(F_e, zeta, f_d: float, blend_N: float = 1.0) -> np.ndarray:
    """Remark 2: F_d = f_d F_e / ||F_e|| (the measured reading of the paper's two). Before
    contact F_e has no direction: below `blend_N` [N] the direction blends linearly into
    zeta (pushing along the line of sight, away from the camera)."""
    F_e, zeta = np.asarray(F_e, float), np.asarray(zeta, float)
    mag = float(np.linalg.norm(F_e))
    w = min(1.0, mag / blend_N)
    direction = w * F_e / mag + (1.0 - w) * zeta if mag > 1e-12 else zeta
    return f_d * direction / np.linalg.norm(direction)
