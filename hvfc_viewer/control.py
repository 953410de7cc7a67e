"""The control law: hybrid vision-force control with nullspace impedance (HVFC), and the
parallel vision-force baseline (PVFC), as in the paper with the fixes of its notes.

    tau_c = J^T F_c + M N tau_n + C dq + g                                           (8)
    tau_n = ddq_d - M_d^-1 (B_d (dq - dq_d) + K_d (q - q_d)),   M_d = M              (10)
    F_c   = -Lambda Jdot dq - Lambda J M^-1 tau_e - (K_v + Omega) dx
            - k_f zeta zeta^T F~_e - D K_s p~ - Dbar^+ Dbar^T K_I dx                 (13)
    Omega = Lambda (J M^-1 C - Jdot) M^-1 J^T Lambda
    D = A^T + 1/2 r_3 p~^T,  zeta = normalised 3rd row of [d_1 d_2 r_3]^-1  (Property 1)

PVFC replaces the force term by -k_f F~_e (not projected). The law is a pure function of
model terms, measurements, references and gains; it never reads the simulator.

Two identities keep the step cheap (tests/test_control.py checks both against the literal
formulas): M N M^-1 = N^T = I - J^T Lambda J M^-1, so with M_d = M the nullspace torque is
M N tau_n = N^T (M ddq_d - B_d dq~ - K_d q~); and Dbar^+ Dbar^T is the orthogonal projector
onto span(d_1, d_2), whose unit normal is zeta: Dbar^+ Dbar^T = I - zeta zeta^T.
The step regroups further, with exact identities only (the same test holds the torque to
the literal formulas within 1e-9):

    J_N^T = Lambda J M^-1  (M^-1, Lambda symmetric), so N^T h = h - J^T (J_N^T h) and
    Omega dx = Lambda (J M^-1 C - Jdot) w,  w = J_N dx;
    D K_s p~ = R^T K_s p~ - r_3 (eta^T K_s p~)  (D = R^T - r_3 eta^T);
    k_f zeta zeta^T F~ + (I - zeta zeta^T) K_I dx = K_I dx + (k_f zeta^T F~ - zeta^T K_I dx) zeta.

Quantities of three numbers (pixels, the camera's rows, the gains' diagonals, the sums of
(13)) are handled as floats: a numpy call costs ~0.3 us, however small its arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .camera import PinholeCamera
from .robot import NQ, DynamicsTerms
from .scene import ConfigError, number

PAPER_GAINS = dict(K_s=0.00012, K_v=10.0, K_I=34.0, k_f=1.0,
                   B_d=(8.0, 8.0, 8.0, 8.0, 8.0, 5.0, 5.0), K_d=(4.0, 4.0, 4.0, 4.0, 2.0, 2.0, 2.0))


def _diag(name: str, value, n: int) -> np.ndarray:
    """A positive diagonal from a number (x I) or a list of n numbers."""
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value, dtype=object).ravel()
        if arr.size != n:
            raise ConfigError(f"{name}: expected a number or {n} numbers, got {arr.size}")
        vals = [number(f"{name}[{i}]", v, 0.0, None, lo_open=True) for i, v in enumerate(arr)]
        return np.array(vals, dtype=float)
    return np.full(n, number(name, value, 0.0, None, lo_open=True))


@dataclass(frozen=True)
class Gains:
    """Controller gains; diagonal matrices are stored as their diagonals."""

    K_s: np.ndarray  # (3,) [N m / px^2] vision stiffness
    K_v: np.ndarray  # (3,) [N s / m] Cartesian damping
    K_I: np.ndarray  # (3,) [N s / m] extra damping of the vision subspace
    k_f: float  # [-] force gain
    B_d: np.ndarray  # (7,) [N m s / rad] nullspace damping
    K_d: np.ndarray  # (7,) [N m / rad] nullspace stiffness
    # The 3-vector diagonals as floats, for the law's per-component arithmetic.
    _diag3: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        K_s, K_v, K_I = (tuple(float(x) for x in np.ravel(k)) for k in (self.K_s, self.K_v,
                                                                          self.K_I))
        object.__setattr__(self, "_diag3", (K_s, K_v, K_I))

    @classmethod
    def make(cls, K_s=PAPER_GAINS["K_s"], K_v=PAPER_GAINS["K_v"], K_I=PAPER_GAINS["K_I"],
             k_f=PAPER_GAINS["k_f"], B_d=PAPER_GAINS["B_d"], K_d=PAPER_GAINS["K_d"]) -> Gains:
        """Validated gains: each a positive number (x I) or a list (the diagonal)."""
        return cls(K_s=_diag("controller.K_s", K_s, 3), K_v=_diag("controller.K_v", K_v, 3),
                   K_I=_diag("controller.K_I", K_I, 3),
                   k_f=number("controller.k_f", k_f, 0.0, None, lo_open=True),
                   B_d=_diag("controller.B_d", B_d, NQ), K_d=_diag("controller.K_d", K_d, NQ))

    def replace(self, **changes) -> Gains:
        current = dict(K_s=self.K_s, K_v=self.K_v, K_I=self.K_I, k_f=self.k_f, B_d=self.B_d,
                       K_d=self.K_d)
        current.update(changes)
        return Gains.make(**current)

    def as_dict(self) -> dict:
        return dict(K_s=self.K_s.tolist(), K_v=self.K_v.tolist(), K_I=self.K_I.tolist(),
                    k_f=self.k_f, B_d=self.B_d.tolist(), K_d=self.K_d.tolist())


# The law's inputs and output are plain classes with __slots__: they are built at 1 kHz,
# where a frozen dataclass costs several microseconds each. Treat them as immutable.
class Measurements:
    __slots__ = ("q", "dq", "p", "F_e", "tau_e")

    def __init__(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, F_e: np.ndarray,
                 tau_e: np.ndarray) -> None:
        self.q = q  # (7,) [rad]
        self.dq = dq  # (7,) [rad/s]
        self.p = p  # (2,) [px] the marker's pixel as the camera saw it
        self.F_e = F_e  # (3,) [N] force the tool applies to the environment, world
        self.tau_e = tau_e  # (7,) [Nm] external joint torques on the robot


class References:
    __slots__ = ("p_d", "F_d", "q_d")

    def __init__(self, p_d: np.ndarray, F_d: np.ndarray, q_d: np.ndarray) -> None:
        self.p_d = p_d  # (2,) [px] target pixel
        self.F_d = F_d  # (3,) [N] desired contact force, world
        self.q_d = q_d  # (7,) [rad] nullspace rest posture (dq_d = ddq_d = 0)


class LawOutput:
    """The torque and the law's intermediate terms (for plots, logs and tests).

    D, p_tilde, J_N, N and Omega, which no step of the torque needs as matrices or arrays
    (the law works with D K_s p~ and the components of p~), are built on demand.
    """

    __slots__ = ("tau", "F_c", "tau_null", "zeta", "Lambda", "dx", "F_tilde", "V", "_J",
                 "_terms", "_camera", "_pixels")

    def __init__(self, tau: np.ndarray, F_c: np.ndarray, tau_null: np.ndarray,
                 zeta: np.ndarray, Lambda: np.ndarray, dx: np.ndarray, F_tilde: np.ndarray,
                 V: float, J: np.ndarray, terms: DynamicsTerms, camera: PinholeCamera,
                 pixels: tuple[float, float, float, float]) -> None:
        self.tau = tau  # (7,) [Nm] tau_c of eq. (8), before any limit
        self.F_c = F_c  # (3,) [N] hybrid control force, eq. (13)
        self.tau_null = tau_null  # (7,) [Nm] M N tau_n
        self.zeta = zeta  # (3,) unit line of sight of the force loop
        self.Lambda = Lambda  # (3,3) task-space inertia
        self.dx = dx  # (3,) [m/s] tool-tip velocity J dq
        self.F_tilde = F_tilde  # (3,) [N] F_e - F_d
        self.V = V  # [J] vision-subspace Lyapunov function 1/2 dx^T Lambda dx + 1/2 z p~^T K_s p~
        self._J = J
        self._terms = terms
        self._camera = camera
        self._pixels = pixels  # (du, dv, e0, e1): p~ = (du, dv, 0), eta = (e0, e1, 1)

    def __repr__(self) -> str:
        return f"LawOutput(tau={self.tau!r}, F_c={self.F_c!r}, V={self.V!r})"

    @property
    def p_tilde(self) -> np.ndarray:
        """(3,) [px] p - p_d (third entry 0)."""
        du, dv, _, _ = self._pixels
        return np.array((du, dv, 0.0))

    @property
    def D(self) -> np.ndarray:
        """(3,3) D = A^T + 1/2 r_3 p~^T = R^T - r_3 eta^T of Property 1 (3rd column 0)."""
        _, _, e0, e1 = self._pixels
        R = self._camera.R
        return R.T - np.outer(R[2], (e0, e1, 1.0))

    @property
    def J_N(self) -> np.ndarray:
        """Dynamically consistent pseudo-inverse M^-1 J^T Lambda (7,3)."""
        return self._terms.Minv @ self._J.T @ self.Lambda

    @property
    def N(self) -> np.ndarray:
        """Nullspace projector I - J^N J (7,7)."""
        return np.eye(NQ) - self.J_N @ self._J

    @property
    def Omega(self) -> np.ndarray:
        """Operational-space Coriolis matrix Lambda (J M^-1 C - Jdot) M^-1 J^T Lambda."""
        t, Minv = self._terms, self._terms.Minv
        return self.Lambda @ (self._J @ Minv @ t.C - t.dJ) @ Minv @ self._J.T @ self.Lambda


def inv_sym3(A: np.ndarray) -> tuple[np.ndarray, tuple[float, ...]]:
    """Inverse of a symmetric 3x3 matrix, from its upper triangle, by the adjugate:
    A^-1 = adj(A) / det(A) (the exact closed form; ~2x faster than np.linalg.inv on one
    3x3). Returns it as an array and as its nine entries (row-major floats)."""
    a, b, c, _, e, f, _, _, i = A.ravel().tolist()  # A = [[a b c] [b e f] [c f i]]
    c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e  # cofactors (adj(A) = its
    c11, c12, c22 = a * i - c * c, b * c - a * f, a * e - b * b  # cofactor matrix, symmetric)
    s = 1.0 / (a * c00 + b * c01 + c * c02)  # 1 / det(A)
    inv = (c00 * s, c01 * s, c02 * s, c01 * s, c11 * s, c12 * s, c02 * s, c12 * s, c22 * s)
    return np.array(inv).reshape(3, 3), inv


def line_of_sight(camera: PinholeCamera, p, p_d) -> np.ndarray:
    """zeta of Property 1 for pixels p, p_d: the unit ray R^-1 eta through eta = (p + p_d)/2,
    pointing away from the camera (= camera.ray(eta); the law computes it the same way)."""
    e0, e1 = 0.5 * (float(p[0]) + float(p_d[0])), 0.5 * (float(p[1]) + float(p_d[1]))
    return camera.ray((e0, e1))


def _law(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera, project_force: bool, zeta: np.ndarray | None) -> LawOutput:
    # Products with 7-dof quantities in numpy; the camera geometry, the gains' diagonals and
    # the 3-vector sums per component, in floats (a numpy call costs ~0.3 us even on 3
    # numbers, a float operation ~0.03 us).
    J, Minv, C, dq = terms.J, terms.Minv, terms.C, meas.dq
    JT = J.T
    JMinv = J.dot(Minv)  # J M^-1 (3,7)
    Lam, L = inv_sym3(JMinv.dot(JT))  # Lambda = (J M^-1 J^T)^-1
    JNT = Lam.dot(JMinv)  # J_N^T = Lambda J M^-1, J_N = M^-1 J^T Lambda (both symmetric)
    dx = J.dot(dq)  # (3,) tool-tip velocity

    # Property 1, from its proof: D = A^T + 1/2 r_3 p~^T = R^T - r_3 eta^T, eta = (p + p_d)/2;
    # zeta, the normalised 3rd row of [d_1 d_2 r_3]^-1, is the unit ray R^-1 eta.
    R, t = camera.R_rows, camera.t_list
    r3 = R[2]
    u, v = float(meas.p[0]), float(meas.p[1])
    ud, vd = float(ref.p_d[0]), float(ref.p_d[1])
    du, dv = u - ud, v - vd  # p~ = (du, dv, 0)
    e0, e1 = 0.5 * (u + ud), 0.5 * (v + vd)  # eta = (e0, e1, 1)
    if zeta is None:
        zeta = camera.ray((e0, e1))
    z = zeta.tolist()

    # Terms premultiplied by Lambda: Jdot dq, J M^-1 tau_e and Omega dx, where
    # Omega dx = Lambda (J M^-1 C - Jdot) w,  w = M^-1 J^T Lambda dx = J_N dx; together
    # Lambda Jdot (dq - w) + Lambda J M^-1 (tau_e + C w)
    w = dx.dot(JNT)  # J_N dx
    lam_dJ = Lam.dot(terms.dJdq - terms.dJ.dot(w))  # Lambda Jdot (dq - w)
    lam_JMinv = JNT.dot(meas.tau_e + C.dot(w))  # Lambda J M^-1 (tau_e + C w)

    # The other terms of (13), per component. The force term k_f zeta zeta^T F~ and the
    # vision damping Dbar^+ Dbar^T K_I dx = (I - zeta zeta^T) K_I dx share the direction zeta:
    #   k_f zeta zeta^T F~ + (I - zeta zeta^T) K_I dx = K_I dx + c zeta,
    #   c = k_f zeta.F~ - zeta.K_I dx,
    # and D K_s p~ = R^T K_s p~ - r_3 (eta . K_s p~)   (exact, see the module docstring).
    F_tilde = meas.F_e - ref.F_d
    K_s, K_v, K_I = gains._diag3
    k_f = gains.k_f
    l1, l2, dxl, Ftl = lam_dJ.tolist(), lam_JMinv.tolist(), dx.tolist(), F_tilde.tolist()
    Ksp0, Ksp1 = K_s[0] * du, K_s[1] * dv  # K_s p~ (3rd entry 0)
    eta_Ksp = e0 * Ksp0 + e1 * Ksp1
    D_Ksp = (R[0][0] * Ksp0 + R[1][0] * Ksp1 - r3[0] * eta_Ksp,
             R[0][1] * Ksp0 + R[1][1] * Ksp1 - r3[1] * eta_Ksp,
             R[0][2] * Ksp0 + R[1][2] * Ksp1 - r3[2] * eta_Ksp)
    zeta_KI_dx = z[0] * (K_I[0] * dxl[0]) + z[1] * (K_I[1] * dxl[1]) + z[2] * (K_I[2] * dxl[2])
    # F_c = -Lambda (Jdot dq + J M^-1 tau_e) - (K_v + Omega) dx - k_f zeta zeta^T F~
    #       - D K_s p~ - Dbar^+ Dbar^T K_I dx                                          (13)
    #     = -(lam_dJ + lam_JMinv + (K_v + K_I) dx + D K_s p~ + c zeta)
    if project_force:
        c = k_f * (z[0] * Ftl[0] + z[1] * Ftl[1] + z[2] * Ftl[2]) - zeta_KI_dx
        F_c = [-(l1[i] + l2[i] + (K_v[i] + K_I[i]) * dxl[i] + D_Ksp[i] + c * z[i])
               for i in (0, 1, 2)]
    else:  # PVFC: -k_f F~ instead of -k_f zeta zeta^T F~
        F_c = [-(l1[i] + l2[i] + (K_v[i] + K_I[i]) * dxl[i] + k_f * Ftl[i] + D_Ksp[i]
                 - zeta_KI_dx * z[i]) for i in (0, 1, 2)]
    F_c = np.array(F_c)

    # (10) with q~ = q - q_d, M_d = M, dq_d = ddq_d = 0:  M N tau_n = -N^T (B_d dq + K_d q~),
    # N^T = I - J^T J_N^T
    h = gains.B_d * dq + gains.K_d * (meas.q - ref.q_d)
    tau_null = JT.dot(JNT.dot(h)) - h

    tau = JT.dot(F_c) + tau_null + C.dot(dq) + terms.g  # (8)

    # V = 1/2 dx^T Lambda dx + 1/2 z p~^T K_s p~,  z = r_3^T x + t_3 (the tip's depth)
    x = terms.x.tolist()
    depth = r3[0] * x[0] + r3[1] * x[1] + r3[2] * x[2] + t[2]
    d0, d1, d2 = dxl
    L00, L01, L02, _, L11, L12, _, _, L22 = L
    dx_Lam_dx = (d0 * (L00 * d0 + L01 * d1 + L02 * d2) + d1 * (L01 * d0 + L11 * d1 + L12 * d2)
                 + d2 * (L02 * d0 + L12 * d1 + L22 * d2))
    V = 0.5 * dx_Lam_dx + 0.5 * depth * (du * Ksp0 + dv * Ksp1)
    return LawOutput(tau, F_c, tau_null, zeta, Lam, dx, F_tilde, V, J, terms, camera,
                     (du, dv, e0, e1))


def hvfc(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera, *, zeta: np.ndarray | None = None) -> LawOutput:
    """The paper's HVFC: force error projected on the line of sight zeta.

    `zeta`: the caller's `line_of_sight(camera, meas.p, ref.p_d)`, if it has it already.
    """
    return _law(terms, meas, ref, gains, camera, True, zeta)


def pvfc(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera, *, zeta: np.ndarray | None = None) -> LawOutput:
    """The Case 1 baseline: the same law with the force error not projected."""
    return _law(terms, meas, ref, gains, camera, False, zeta)


LAWS = {"hvfc": hvfc, "pvfc": pvfc}


def desired_force(F_e: np.ndarray, zeta: np.ndarray, f_d: float,
                  direction: np.ndarray | None = None, blend_N: float = 1.0) -> np.ndarray:
    """F_d of Remark 2: f_d along the measured force F_e / ||F_e||.

    Before contact the measured direction is undefined; below `blend_N` it blends into
    zeta (along the line of sight, away from the camera). A fixed world `direction`
    (unit vector) overrides the measurement.
    """
    if direction is not None:
        return f_d * direction
    (F0, F1, F2), (z0, z1, z2) = F_e.tolist(), zeta.tolist()  # per component, in floats
    mag = math.sqrt(F0 * F0 + F1 * F1 + F2 * F2)
    w = min(1.0, mag / blend_N)
    if mag > 1e-12:  # u = (w / mag) F_e + (1 - w) zeta
        a, b = w / mag, 1.0 - w
        u0, u1, u2 = a * F0 + b * z0, a * F1 + b * z1, a * F2 + b * z2
    else:
        u0, u1, u2 = z0, z1, z2
    n = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    return np.array((f_d * u0 / n, f_d * u1 / n, f_d * u2 / n))


class TorqueGuard:
    """After the law: the Panda's torque limits, its torque-rate limit, and a NaN guard.

    A non-finite command is never sent: the last safe torque is held and reported.
    """

    def __init__(self, limits: np.ndarray, rate_limit: float, dt: float,
                 initial: np.ndarray) -> None:
        self.limits = np.asarray(limits, float)
        self.max_delta = rate_limit * dt
        self._limits = self.limits.tolist()
        self.last = np.clip(np.asarray(initial, float), -self.limits, self.limits)
        self.rejected = 0  # non-finite commands so far

    def __call__(self, tau_cmd: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to apply, whether the command was refused as non-finite)."""
        if not math.isfinite(tau_cmd.dot(tau_cmd)):  # any NaN or inf
            self.rejected += 1
            return self.last.copy(), True
        # Per joint, in floats (seven numbers: cheaper than six numpy calls):
        # tau = min(max(tau_cmd, lo), hi),  lo = max(last - max_delta, -limit),
        # hi = min(last + max_delta, limit)
        md = self.max_delta
        tau = []
        for x, last, lim in zip(tau_cmd.tolist(), self.last.tolist(), self._limits,
                                strict=True):
            lo, hi = last - md, last + md
            if lo < -lim:
                lo = -lim
            if hi > lim:
                hi = lim
            tau.append(lo if x < lo else hi if x > hi else x)
        self.last = np.array(tau)
        return np.array(tau), False
