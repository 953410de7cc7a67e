"""Your own law: the paper's PVFC baseline, written against hvfc_viewer's law interface.

    hvfc run default --law examples/laws/pvfc.py:PVFC
    hvfc serve --scenario case1_ellipse        (then pick it in the page: --law on serve too)

PVFC is HVFC (the paper's eqs. 8, 10, 13) with the force error not projected on the line of
sight: -k_f F~_e instead of -k_f zeta zeta^T F~_e. Everything else is the rig's: the force
reference F_d, the safety layer and the torque guard after this law, the log and metrics.
"""

import numpy as np

from hvfc_viewer.control.api import Law, LawResult


class PVFC(Law):
    name = "pvfc (Python)"

    def compute(self, u):
        G = u.gains
        M_inv = np.linalg.inv(u.M)
        Lambda = np.linalg.inv(u.J @ M_inv @ u.J.T)  # task-space inertia (12)
        J_N = M_inv @ u.J.T @ Lambda
        N = np.eye(7) - J_N @ u.J  # nullspace projector
        dx = u.J @ u.dq  # (7)

        # Property 1: the image terms at the pixel p and the target p_d
        R = u.camera.R
        p, p_tilde = np.r_[u.p, 1.0], np.r_[u.p - u.p_d, 0.0]
        D = (R - np.outer(p, R[2])).T + 0.5 * np.outer(R[2], p_tilde)
        D_bar = D[:, :2]
        P_vision = D_bar @ np.linalg.inv(D_bar.T @ D_bar) @ D_bar.T  # = I - zeta zeta^T
        K_s = np.diag(G.K_s) * u.w  # the vision stiffness fades while the marker is lost

        Omega = Lambda @ (u.J @ M_inv @ u.C - u.dJ) @ M_inv @ u.J.T @ Lambda
        F_net = (-(np.diag(G.K_v)) @ dx - G.k_f * (u.F_e - u.F_d)  # not projected
                 - D @ K_s @ p_tilde - P_vision @ np.diag(G.K_I) @ dx)
        F_c = F_net - Lambda @ u.dJ @ u.dq - Lambda @ u.J @ M_inv @ u.tau_e - Omega @ dx  # (13)

        tau_n = -M_inv @ (np.diag(G.B_d) @ u.dq + np.diag(G.K_d) @ (u.q - u.q_d))  # (10)
        tau = u.J.T @ F_c + u.M @ N @ tau_n + u.C @ u.dq + u.g  # (8)
        return LawResult(tau, F_net=F_net)
