"""The paper's law compiled (numba): the law, F_d, the force reference, the torque guard.

`law.py` holds the public, documented API (`hvfc`, `pvfc`, `desired_force`,
`TorqueGuard`) and calls these kernels; `step.py` composes them, with the safety layer,
into the one call per tick that `sim/loop.py` makes. They are the paper's formulas (eqs.
8, 10, 13 as fixed by its notes, Property 1, Remark 2) with every product written as loops
over the 3 Cartesian and 7 joint components: a numpy call costs ~0.5 us however small its
arrays, and a tick made of some hundred of them could not keep 15x real time.
`tests/test_control.py` holds the kernels to the literal formulas (every matrix formed
with numpy) within 1e-9.

Parameters, state and a tick's terms are named records (`records.py`): the kernels read
and write them by field, and hand nested records on to each other. The entry points that
Python calls with flat float64 buffers (`law`, and the step's in step.py) have explicit
signatures ('A' layout: any strides), so they are compiled once, at import; the kernels
taking records are compiled for the record types they meet (once: the types are fixed).
All are cached on disk (`__pycache__`); the first import on a machine takes ~10 s.
Every kernel releases the GIL: the viewer's threads run while the loop computes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import A1, A2, KERNEL_OPTS, NQ
from .records import CAMERA, GAINS, TICK

LAMBDA_EIG_MIN = 1e-3  # [1/kg] smallest eigenvalue of J M^-1 J^T kept: below it (J near
# singular) the task inertia is damped, (J M^-1 J^T + delta I)^-1, never infinite

_A1, _A2 = A1, A2
_OPTS = KERNEL_OPTS


def _sig(ret: str, *args: str) -> str:
    return f"{ret}({', '.join(args)})"


@njit(**_OPTS)
def _solve_spd(M, B, X):
    """X = M^-1 B^T (n x m) for symmetric positive definite M (n x n) and B (m x n), by
    Cholesky M = L L^T and two triangular solves per row of B (a non-positive M gives NaN)."""
    n, m = M.shape[0], B.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s) if s > 0.0 else np.nan
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(n)
    for c in range(m):
        for i in range(n):  # L y = b
            s = B[c, i]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):  # L^T x = y
            s = y[i]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]


@njit(**_OPTS)
def line_of_sight(cam, e0, e1, zeta):
    """zeta of Property 1: the unit ray R^-1 eta through eta = (e0, e1, 1), away from the
    camera (the normalised third row of [d_1 d_2 r_3]^-1; see law.py). `cam`: a CAMERA
    record."""
    Ri = cam.R_inv
    z0 = Ri[0, 0] * e0 + Ri[0, 1] * e1 + Ri[0, 2]
    z1 = Ri[1, 0] * e0 + Ri[1, 1] * e1 + Ri[1, 2]
    z2 = Ri[2, 0] * e0 + Ri[2, 1] * e1 + Ri[2, 2]
    n = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    zeta[0], zeta[1], zeta[2] = z0 / n, z1 / n, z2 / n


@njit(_sig("void", _A1, _A1, "float64", _A1, "float64", _A1), **_OPTS)
def desired_force(F_e, zeta, f_d, direction, blend, F_d):
    """Remark 2: F_d = f_d F_e / ||F_e||; below `blend` [N] the direction blends into zeta
    (defined before contact); a finite `direction` (unit, world) overrides the measurement."""
    if not math.isnan(direction[0]):
        for i in range(3):
            F_d[i] = f_d * direction[i]
        return
    mag = math.sqrt(F_e[0] * F_e[0] + F_e[1] * F_e[1] + F_e[2] * F_e[2])
    if mag > 1e-12:  # u = (w / mag) F_e + (1 - w) zeta,  w = min(1, mag / blend)
        w = min(1.0, mag / blend)
        a, b = w / mag, 1.0 - w
        u0, u1, u2 = a * F_e[0] + b * zeta[0], a * F_e[1] + b * zeta[1], a * F_e[2] + b * zeta[2]
    else:
        u0, u1, u2 = zeta[0], zeta[1], zeta[2]
    n = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    F_d[0], F_d[1], F_d[2] = f_d * u0 / n, f_d * u1 / n, f_d * u2 / n


@njit(**_OPTS)
def force_reference(params, state, F_e, zeta, dx, gains):
    """f_d shaped for a gentle touch (see Loop); updates `state` (a CONTROLLER_STATE
    record), returns the shaped f_d. `params`: FORCE_PARAMS, `gains`: GAINS records.

    Before contact the push along zeta is at most f_a = zeta^T K_v zeta v_approach / k_f
    (terminal speed v_approach). A touch becomes contact when ||F_e|| exceeds the threshold
    (an impact), or when it presses along zeta by more than `touch` f_a while the tip has
    stalled (zeta^T dx below v_approach / 2) for `touch_s` seconds: a touch so soft that it
    settles at f_a, below the threshold. In contact, ||F_e|| above min(threshold, touch f_a)
    keeps it; the reference rises to f_d at `ramp` N/s; contact lost for `release` s
    returns to the approach. While the force-bound reflex is on (`reflex`) the reference is
    0 and the contact is forgotten: it is found again, and ramped again, once released.
    """
    f_d, dt, v_a = params.f_d, params.dt, params.approach_speed
    Kv = gains.K_v
    k_v = zeta[0] * (Kv[0] * zeta[0]) + zeta[1] * (Kv[1] * zeta[1]) + zeta[2] * (Kv[2] * zeta[2])
    f_approach = min(f_d, k_v * v_a / gains.k_f)
    soft = params.touch * f_approach
    mag = math.sqrt(F_e[0] * F_e[0] + F_e[1] * F_e[1] + F_e[2] * F_e[2])
    if state.reflex > 0.0:
        state.contact, state.ticks, state.touch, state.f_ref = 0.0, 0.0, 0.0, 0.0
        return 0.0
    if state.contact > 0.0:
        if mag > min(params.threshold, soft):
            state.ticks = 0.0
        else:
            state.ticks += 1.0
            if state.ticks * dt > params.release:
                state.contact, state.touch = 0.0, 0.0
    else:
        push = zeta[0] * F_e[0] + zeta[1] * F_e[1] + zeta[2] * F_e[2]
        v_zeta = zeta[0] * dx[0] + zeta[1] * dx[1] + zeta[2] * dx[2]
        if push > soft and v_zeta < 0.5 * v_a:
            state.touch += 1.0
        else:
            state.touch = 0.0
        if mag > params.threshold or state.touch * dt >= params.touch_s:
            state.contact, state.ticks = 1.0, 0.0
    if state.contact == 0.0:
        state.f_ref = f_approach
    else:
        state.f_ref = min(f_d, max(state.f_ref, f_approach) + params.ramp * dt)
    return state.f_ref


@njit(_sig("boolean", _A1, _A1, _A1, "float64", _A1), **_OPTS)
def guard(tau_cmd, last, limits, max_delta, tau):
    """tau = min(max(tau_cmd, lo), hi), lo = max(last - max_delta, -limit),
    hi = min(last + max_delta, limit), per joint; `last` becomes tau. A non-finite command
    is refused: tau = last, unchanged. Returns whether it was refused."""
    n = tau_cmd.shape[0]
    for i in range(n):
        if not math.isfinite(tau_cmd[i]):
            for j in range(n):
                tau[j] = last[j]
            return True
    for i in range(n):
        lo, hi = last[i] - max_delta, last[i] + max_delta
        if lo < -limits[i]:
            lo = -limits[i]
        if hi > limits[i]:
            hi = limits[i]
        x = tau_cmd[i]
        tau[i] = lo if x < lo else (hi if x > hi else x)
        last[i] = tau[i]
    return False


@njit("float64(float64, float64, float64, float64, float64, float64)", **_OPTS)
def _smallest_eigenvalue(a, b, c, e, f, i):
    """The smallest eigenvalue of the symmetric 3x3 [[a, b, c], [b, e, f], [c, f, i]]
    (closed form, O. K. Smith 1961); NaN in, NaN out."""
    p1 = b * b + c * c + f * f
    q = (a + e + i) / 3.0
    p2 = (a - q) ** 2 + (e - q) ** 2 + (i - q) ** 2 + 2.0 * p1
    if not p2 > 1e-300:  # a multiple of I (or NaN)
        return q
    p = math.sqrt(p2 / 6.0)
    b00, b11, b22 = (a - q) / p, (e - q) / p, (i - q) / p
    b01, b02, b12 = b / p, c / p, f / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
               + b02 * (b01 * b12 - b11 * b02))
    r = min(1.0, max(-1.0, r))
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)


@njit(**_OPTS)
def _task_inertia(J, M, X, Lam):
    """X = M^-1 J^T, and Lambda = (J M^-1 J^T)^-1 into `Lam` (3, 3) by the adjugate
    (symmetric), damped where J is near singular."""
    n = NQ
    _solve_spd(M, J, X)  # M^-1 J^T
    A = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            s = 0.0
            for k in range(n):
                s += J[r, k] * X[k, c]
            A[r, c] = s
    a, b, c_, e, f, i_ = A[0, 0], 0.5 * (A[0, 1] + A[1, 0]), 0.5 * (A[0, 2] + A[2, 0]), \
        A[1, 1], 0.5 * (A[1, 2] + A[2, 1]), A[2, 2]
    delta = LAMBDA_EIG_MIN - _smallest_eigenvalue(a, b, c_, e, f, i_)
    if delta > 0.0:  # J near singular: damp (Nakamura-Hanafusa), Lambda stays bounded
        a, e, i_ = a + delta, e + delta, i_ + delta
    c00, c01, c02 = e * i_ - f * f, c_ * f - b * i_, b * f - c_ * e
    c11, c12, c22 = a * i_ - c_ * c_, b * c_ - a * f, a * e - b * b
    s = 1.0 / (a * c00 + b * c01 + c_ * c02)
    Lam[0, 0], Lam[0, 1], Lam[0, 2] = c00 * s, c01 * s, c02 * s
    Lam[1, 0], Lam[1, 1], Lam[1, 2] = c01 * s, c11 * s, c12 * s
    Lam[2, 0], Lam[2, 1], Lam[2, 2] = c02 * s, c12 * s, c22 * s


@njit(**_OPTS)
def _compensation(J, C, dJ, dq, tau_e, X, JN, dx, u):
    """u = Jdot (dq - w) + X^T (tau_e + C w), w = J_N dx: Lambda u is the model
    compensation Lambda Jdot dq + Lambda J M^-1 tau_e + Omega dx of (13)."""
    n = NQ
    w = np.empty(n)  # J_N dx
    for k in range(n):
        w[k] = JN[k, 0] * dx[0] + JN[k, 1] * dx[1] + JN[k, 2] * dx[2]
    bvec = np.empty(n)
    for k in range(n):
        s = tau_e[k]
        for j in range(n):
            s += C[k, j] * w[j]
        bvec[k] = s
    for r in range(3):
        s = 0.0
        for k in range(n):
            s += dJ[r, k] * (dq[k] - w[k]) + X[k, r] * bvec[k]
        u[r] = s


@njit(**_OPTS)
def _control_force(t, gains, cam, project_force, u):
    """F_c (13) and F_net into the law's terms `t.law`, from dx, Lambda and u = the model
    compensation over Lambda: Property 1 with p~ = (du, dv, 0), eta = (e0, e1, 1)."""
    o, m, ref = t.law, t.meas, t.refs
    p, p_d, dx, Lam, R = m.p, ref.p_d, o.dx, o.Lambda, cam.R
    du, dv = p[0] - p_d[0], p[1] - p_d[1]
    e0, e1 = 0.5 * (p[0] + p_d[0]), 0.5 * (p[1] + p_d[1])
    z = o.zeta
    if math.isnan(z[0]):
        line_of_sight(cam, e0, e1, z)
    Ks, Kv, KI, k_f = gains.K_s, gains.K_v, gains.K_I, gains.k_f * t.k_f
    Ksp0, Ksp1 = (Ks[0] * t.k_s) * du, (Ks[1] * t.k_s) * dv  # K_s p~
    eta_Ksp = e0 * Ksp0 + e1 * Ksp1
    Ft = o.F_tilde
    for r in range(3):
        Ft[r] = m.F_e[r] - ref.F_d[r]
    zKIdx = z[0] * KI[0] * dx[0] + z[1] * KI[1] * dx[1] + z[2] * KI[2] * dx[2]
    zFt = z[0] * Ft[0] + z[1] * Ft[1] + z[2] * Ft[2]
    Fc, Fnet = o.F_c, o.F_net
    for r in range(3):
        lam_u = Lam[r, 0] * u[0] + Lam[r, 1] * u[1] + Lam[r, 2] * u[2]
        DKsp = R[0, r] * Ksp0 + R[1, r] * Ksp1 - R[2, r] * eta_Ksp
        if project_force:  # k_f zeta zeta^T F~ + (I - zeta zeta^T) K_I dx
            proj = KI[r] * dx[r] + (k_f * zFt - zKIdx) * z[r]
        else:  # PVFC: k_f F~ + (I - zeta zeta^T) K_I dx
            proj = k_f * Ft[r] + KI[r] * dx[r] - zKIdx * z[r]
        Fnet[r] = -(Kv[r] * dx[r] + DKsp + proj)
        Fc[r] = Fnet[r] - lam_u  # (13)
    o.p_tilde[0], o.p_tilde[1], o.eta[0], o.eta[1] = du, dv, e0, e1


@njit(**_OPTS)
def _torque(J, C, g, q, dq, t, gains, JN):
    """tau (8) and M N tau_n (10, M_d = M: J^T (J_N^T h) - h, h = B_d dq + K_d (q - q_d))
    into the law's terms, from F_c."""
    n = NQ
    o = t.law
    Bd, Kd, q_d, Fc = gains.B_d, gains.K_d, t.refs.q_d, o.F_c
    h = np.empty(n)
    for k in range(n):
        h[k] = Bd[k] * dq[k] + Kd[k] * (q[k] - q_d[k])
    jh0, jh1, jh2 = 0.0, 0.0, 0.0  # J_N^T h
    for k in range(n):
        jh0 += JN[k, 0] * h[k]
        jh1 += JN[k, 1] * h[k]
        jh2 += JN[k, 2] * h[k]
    tau, tn = o.tau, o.tau_null
    for k in range(n):
        tn[k] = J[0, k] * jh0 + J[1, k] * jh1 + J[2, k] * jh2 - h[k]
        s = J[0, k] * Fc[0] + J[1, k] * Fc[1] + J[2, k] * Fc[2] + tn[k] + g[k]
        for j in range(n):
            s += C[k, j] * dq[j]
        tau[k] = s  # (8)


@njit(**_OPTS)
def _lyapunov(x, t, gains, cam):
    """V = 1/2 dx^T Lambda dx + 1/2 z_depth p~^T K_s p~, z_depth = r_3^T x + t_3."""
    o = t.law
    R, dx, Lam = cam.R, o.dx, o.Lambda
    du, dv = o.p_tilde[0], o.p_tilde[1]
    Ksp0, Ksp1 = (gains.K_s[0] * t.k_s) * du, (gains.K_s[1] * t.k_s) * dv
    depth = R[2, 0] * x[0] + R[2, 1] * x[1] + R[2, 2] * x[2] + cam.t[2]
    dLd = 0.0
    for r in range(3):
        dLd += dx[r] * (Lam[r, 0] * dx[0] + Lam[r, 1] * dx[1] + Lam[r, 2] * dx[2])
    o.V = 0.5 * dLd + 0.5 * depth * (du * Ksp0 + dv * Ksp1)


@njit(**_OPTS)
def run_law(J, M, C, dJ, g, x, q, dq, t, gains, cam, project_force):
    """HVFC (project_force) or PVFC at the tick `t` (a TICK record): tau_c and its terms
    into `t.law`, K_s and k_f scaled by `t.k_s`, `t.k_f`; `t.law.zeta` the line of sight,
    or NaN to compute it here. The steps, with the identities of law.py's docstring
    (exact; the tests hold them to the literal formulas):

        X = M^-1 J^T,  Lambda = (J X)^-1,  J_N = X Lambda,  dx = J dq,  w = J_N dx
        -Lambda Jdot dq - Lambda J M^-1 tau_e - Omega dx
            = -Lambda [Jdot (dq - w) + X^T (tau_e + C w)]          (Omega dx, 13)
        D K_s p~ = R^T K_s p~ - r_3 (eta^T K_s p~)                   (Property 1)
        k_f zeta zeta^T F~ + Dbar^+ Dbar^T K_I dx = K_I dx + (k_f zeta^T F~ - zeta^T K_I dx) zeta
        M N tau_n = J^T (J_N^T h) - h,  h = B_d dq + K_d (q - q_d)   (10)
        tau = J^T F_c + M N tau_n + C dq + g                          (8)
    """
    n = NQ
    o = t.law
    X = np.empty((n, 3))
    Lam = o.Lambda
    _task_inertia(J, M, X, Lam)
    JN = np.empty((n, 3))  # J_N = M^-1 J^T Lambda
    for k in range(n):
        for cc in range(3):
            JN[k, cc] = X[k, 0] * Lam[0, cc] + X[k, 1] * Lam[1, cc] + X[k, 2] * Lam[2, cc]
    dx = o.dx
    for r in range(3):
        s = 0.0
        for k in range(n):
            s += J[r, k] * dq[k]
        dx[r] = s
    u = np.empty(3)
    _compensation(J, C, dJ, dq, t.meas.tau_e, X, JN, dx, u)
    _control_force(t, gains, cam, project_force, u)
    _torque(J, C, g, q, dq, t, gains, JN)
    _lyapunov(x, t, gains, cam)


@njit(_sig("void", _A2, _A2, _A2, _A2, _A1, _A1, _A1, _A1, _A1, _A1, _A1, "boolean"),
      **_OPTS)
def law(J, M, C, dJ, g, x, q, dq, tick, gains, cam, project_force):
    """`run_law` from flat buffers: `tick` a TICK record, `gains` GAINS, `cam` CAMERA."""
    run_law(J, M, C, dJ, g, x, q, dq, tick.view(TICK)[0], gains.view(GAINS)[0],
            cam.view(CAMERA)[0], project_force)
