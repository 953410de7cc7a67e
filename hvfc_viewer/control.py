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


@dataclass(frozen=True)
class Measurements:
    q: np.ndarray  # (7,) [rad]
    dq: np.ndarray  # (7,) [rad/s]
    p: np.ndarray  # (2,) [px] the marker's pixel as the camera saw it
    F_e: np.ndarray  # (3,) [N] force the tool applies to the environment, world
    tau_e: np.ndarray  # (7,) [Nm] external joint torques on the robot


@dataclass(frozen=True)
class References:
    p_d: np.ndarray  # (2,) [px] target pixel
    F_d: np.ndarray  # (3,) [N] desired contact force, world
    q_d: np.ndarray  # (7,) [rad] nullspace rest posture (dq_d = ddq_d = 0)


@dataclass(frozen=True)
class LawOutput:
    """The torque and the law's intermediate terms (for plots, logs and tests)."""

    tau: np.ndarray  # (7,) [Nm] tau_c of eq. (8), before any limit
    F_c: np.ndarray  # (3,) [N] hybrid control force, eq. (13)
    tau_null: np.ndarray  # (7,) [Nm] M N tau_n
    D: np.ndarray  # (3,3)
    zeta: np.ndarray  # (3,) unit line of sight of the force loop
    Lambda: np.ndarray  # (3,3) task-space inertia
    dx: np.ndarray  # (3,) [m/s] tool-tip velocity J dq
    p_tilde: np.ndarray  # (3,) [px] p - p_d (third entry 0)
    F_tilde: np.ndarray  # (3,) [N] F_e - F_d
    V: float  # [J] vision-subspace Lyapunov function 1/2 dx^T Lambda dx + 1/2 z p~^T K_s p~
    _J: np.ndarray = field(repr=False)
    _terms: DynamicsTerms = field(repr=False)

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


def _law(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera, project_force: bool) -> LawOutput:
    J, Minv, C, dq = terms.J, terms.Minv, terms.C, meas.dq
    JMinv = J @ Minv
    Lam = np.linalg.inv(JMinv @ J.T)  # Lambda = (J M^-1 J^T)^-1
    dx = J @ dq  # (7)

    # Property 1, from its proof: D = A^T + 1/2 r_3 p~^T = R^T - r_3 eta^T, eta = (p + p_d)/2;
    # zeta, the normalised 3rd row of [d_1 d_2 r_3]^-1, is the unit ray R^-1 eta.
    r3 = camera.R[2]
    u, v = float(meas.p[0]), float(meas.p[1])
    ud, vd = float(ref.p_d[0]), float(ref.p_d[1])
    p_tilde = np.array([u - ud, v - vd, 0.0])
    eta = np.array([0.5 * (u + ud), 0.5 * (v + vd), 1.0])
    D = camera.R.T - r3[:, None] * eta
    zeta = camera.R_inv @ eta
    zeta /= math.sqrt(float(zeta @ zeta))

    # Terms premultiplied by Lambda: Jdot dq, J M^-1 tau_e and Omega dx, where
    # Omega dx = Lambda (J M^-1 C - Jdot) w,  w = M^-1 J^T Lambda dx
    Lam_dx = Lam @ dx
    w = Minv @ (J.T @ Lam_dx)
    lam_terms = Lam @ (terms.dJdq - terms.dJ @ w + JMinv @ (meas.tau_e + C @ w))

    F_tilde = meas.F_e - ref.F_d
    force_term = gains.k_f * (zeta * (zeta @ F_tilde) if project_force else F_tilde)
    KI_dx = gains.K_I * dx
    vision_damping = KI_dx - zeta * (zeta @ KI_dx)  # Dbar^+ Dbar^T K_I dx
    F_c = (-lam_terms - gains.K_v * dx - force_term - D @ (gains.K_s * p_tilde)
           - vision_damping)  # (13)

    # (10) with q~ = q - q_d, M_d = M, dq_d = ddq_d = 0:  M N tau_n = -N^T (B_d dq + K_d q~)
    h = gains.B_d * dq + gains.K_d * (meas.q - ref.q_d)
    tau_null = J.T @ (Lam @ (JMinv @ h)) - h

    tau = J.T @ F_c + tau_null + C @ dq + terms.g  # (8)

    z = float(r3 @ terms.x) + float(camera.t[2])
    V = 0.5 * float(dx @ Lam_dx) + 0.5 * z * float(p_tilde @ (gains.K_s * p_tilde))
    return LawOutput(tau=tau, F_c=F_c, tau_null=tau_null, D=D, zeta=zeta, Lambda=Lam, dx=dx,
                     p_tilde=p_tilde, F_tilde=F_tilde, V=V, _J=J, _terms=terms)


def hvfc(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera) -> LawOutput:
    """The paper's HVFC: force error projected on the line of sight zeta."""
    return _law(terms, meas, ref, gains, camera, project_force=True)


def pvfc(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera) -> LawOutput:
    """The Case 1 baseline: the same law with the force error not projected."""
    return _law(terms, meas, ref, gains, camera, project_force=False)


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
    mag = math.sqrt(float(F_e @ F_e))
    w = min(1.0, mag / blend_N)
    u = (w / mag) * F_e + (1.0 - w) * zeta if mag > 1e-12 else zeta
    return f_d * u / math.sqrt(float(u @ u))


class TorqueGuard:
    """After the law: the Panda's torque limits, its torque-rate limit, and a NaN guard.

    A non-finite command is never sent: the last safe torque is held and reported.
    """

    def __init__(self, limits: np.ndarray, rate_limit: float, dt: float,
                 initial: np.ndarray) -> None:
        self.limits = np.asarray(limits, float)
        self.max_delta = rate_limit * dt
        self._neg_limits = -self.limits
        self.last = np.clip(np.asarray(initial, float), -self.limits, self.limits)
        self.rejected = 0  # non-finite commands so far

    def __call__(self, tau_cmd: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to apply, whether the command was refused as non-finite)."""
        if not math.isfinite(float(tau_cmd @ tau_cmd)):  # any NaN or inf
            self.rejected += 1
            return self.last.copy(), True
        lo = np.maximum(self.last - self.max_delta, self._neg_limits)
        hi = np.minimum(self.last + self.max_delta, self.limits)
        tau = np.minimum(np.maximum(tau_cmd, lo), hi)
        self.last = tau
        return tau.copy(), False
