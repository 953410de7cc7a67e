"""The loop's one compiled call per tick: the law with its references, the marker-loss
handling and the safety layer, then the torque guard, and the tick's log record.

    zeta (Property 1) -> the force-bound reflex's state -> f_d shaped for a gentle touch
    -> F_d (Remark 2) -> the law (HVFC or PVFC, K_s scaled by the vision weight w;
    the extended law: HVFC + extended.py's terms) -> + the hold force (1 - w)
    -> + the reflexes (safety.py) -> the safe stop, if latched
    -> the torque guard -> the limits' counters

Marker lost: w fades from 1 to 0 over `safety.VISION_FADE_OUT_S` while the latest camera
frame does not show the marker, and back over `VISION_FADE_IN_S` once it does. The law's
vision stiffness is w K_s, and a Cartesian spring holds the tip's place across the image
plane, F_hold = -(1 - w) K_hold (I - zeta zeta^T)(x - x_hold), x_hold the tip's position
when w last was 1; along zeta the force loop runs on. With w = 1 (the marker seen) the
step is the paper's law exactly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .extended import (
    axis_hold_torque,
    extended_force,
    grazing_scale,
    touch_down_damping,
    touch_down_scale,
)
from .kernels import _solve_spd, desired_force, force_reference, guard, law, line_of_sight
from .layout import (
    A1,
    A2,
    F_BLEND,
    F_DIR,
    F_FD,
    G_KF,
    G_KS,
    KERNEL_OPTS,
    LAW_EXTENDED,
    LAW_PVFC,
    LIMIT_REFUSED,
    LIMIT_TORQUE,
    N_LIMITS,
    NQ,
    O_DX,
    O_FC,
    O_FNET,
    O_TAU,
    O_V,
    P_FADE_IN,
    P_FADE_OUT,
    P_KHOLD,
    R_DQ,
    R_F_D,
    R_F_D_REF,
    R_F_E,
    R_P_D,
    R_Q,
    R_SAFETY,
    R_TAU,
    R_TAU_CMD,
    R_TAU_E,
    R_TAU_H,
    R_V,
    R_W,
    R_ZETA,
    REASON_LAW_ERROR,
    S_CONTACT,
    S_FF,
    S_HOLD,
    S_PRESS,
    S_W,
    Z_STOP,
)
from .records import LAW_INPUTS
from .safety import count_limits, latch, reflexes, safe_stop, stop_torque, update_reflex

_OPTS = KERNEL_OPTS
_A1, _A2 = A1, A2
STOPPED_BIT = 1 << N_LIMITS  # in the log's `safety` column: the safe stop is latched

_STEP_ARGS = (_A2, _A2, _A2, _A2, _A1, _A1, _A2, _A1,  # J, M, C, dJ, g, x, J_w, the axis
              _A1, _A1, _A1, "boolean", _A1, _A1,  # q, dq, p, seen, F_e, tau_e
              _A1, _A1, _A1,  # p_d, dp_d, q_d
              _A1, _A1, "int64", _A1,  # gains, cam, law (LAW_*), the extended law's params
              _A1, _A1, _A1, _A1,  # force params, controller state, safety params, state
              _A1, _A1, "float64",  # guard: last, limits, max_delta
              _A1, _A1, "int64[:]")  # law out, row, cols


@njit(**_OPTS)
def _references(J, q, dq, x, p, seen, F_e, p_d, cam, gains, fparams, fstate, sparams, zeta,
                dx, F_d):
    """The law's references for this tick: the vision weight w (and the place held while it
    is below 1), zeta through eta = (p + p_d)/2, dx = J dq, the force-bound reflex's state,
    the shaped force reference (returned) and F_d (Remark 2) into `F_d`."""
    n = NQ
    w = fstate[S_W]  # the vision weight, and the place to hold while it is below 1
    w = min(1.0, w + sparams[P_FADE_IN]) if seen else max(0.0, w - sparams[P_FADE_OUT])
    fstate[S_W] = w
    if w >= 1.0:
        fstate[S_HOLD], fstate[S_HOLD + 1], fstate[S_HOLD + 2] = x[0], x[1], x[2]
    e0, e1 = 0.5 * (p[0] + p_d[0]), 0.5 * (p[1] + p_d[1])
    line_of_sight(cam, e0, e1, zeta)
    for r in range(3):
        dx[r] = 0.0
        for k in range(n):
            dx[r] += J[r, k] * dq[k]
    f_d = fparams[F_FD]
    update_reflex(sparams, fstate, F_e, f_d)
    f_ref = force_reference(fparams, fstate, F_e, zeta, dx, gains)
    desired_force(F_e, zeta, f_ref, fparams[F_DIR:F_DIR + 3], fparams[F_BLEND], F_d)
    return f_ref


@njit(**_OPTS)
def _safety_and_log(J, M, g, q, dq, x, F_e, tau_e, p_d, zeta, dx, F_d, f_ref, F_net, tau_cmd,
                    tau_law, V, fparams, fstate, sparams, zstate, last, limits, max_delta, row,
                    cols):
    """After the law: the place held while the marker is lost, the reflexes, the safe stop,
    the torque guard, the limits' counters, and the tick's log row. `tau_cmd` is the law's
    torque, changed in place; `tau_law` is logged as the law's. Returns whether the guard
    refused a non-finite command."""
    n = NQ
    w = fstate[S_W]
    if w < 1.0:  # hold the tip's place across the image plane
        k_h = (1.0 - w) * sparams[P_KHOLD]
        d0, d1, d2 = x[0] - fstate[S_HOLD], x[1] - fstate[S_HOLD + 1], x[2] - fstate[S_HOLD + 2]
        zd = zeta[0] * d0 + zeta[1] * d1 + zeta[2] * d2
        h0, h1, h2 = (-k_h * (d0 - zd * zeta[0]), -k_h * (d1 - zd * zeta[1]),
                      -k_h * (d2 - zd * zeta[2]))
        F_net[0], F_net[1], F_net[2] = F_net[0] + h0, F_net[1] + h1, F_net[2] + h2
        for k in range(n):
            tau_cmd[k] += J[0, k] * h0 + J[1, k] * h1 + J[2, k] * h2
    f_d = fparams[F_FD]
    active = reflexes(sparams, fstate, J, q, dq, dx, F_e, F_net, tau_cmd, f_d)
    stopped = safe_stop(sparams, zstate, q, dq, g)
    if stopped:
        stop_torque(sparams, M, dq, g, tau_cmd)
    for k in range(n):
        if not abs(tau_cmd[k]) <= limits[k]:
            active |= 1 << LIMIT_TORQUE
            break
    tau = np.empty(n)
    refused = guard(tau_cmd, last, limits, max_delta, tau)
    if refused:
        active |= 1 << LIMIT_REFUSED
    count_limits(sparams, zstate, active)

    for k in range(n):
        row[cols[R_Q] + k] = q[k]
        row[cols[R_DQ] + k] = dq[k]
        row[cols[R_TAU_E] + k] = tau_e[k]
        row[cols[R_TAU_CMD] + k] = tau_law[k]
        row[cols[R_TAU] + k] = tau[k]
        # tau_h = tau_e + J^T F_e, the interaction torque
        row[cols[R_TAU_H] + k] = tau_e[k] + J[0, k] * F_e[0] + J[1, k] * F_e[1] \
            + J[2, k] * F_e[2]
    for r in range(3):
        row[cols[R_F_E] + r] = F_e[r]
        row[cols[R_F_D] + r] = F_d[r]
        row[cols[R_ZETA] + r] = zeta[r]
    row[cols[R_P_D]], row[cols[R_P_D] + 1] = p_d[0], p_d[1]
    row[cols[R_V]] = V
    row[cols[R_F_D_REF]] = f_ref
    row[cols[R_W]] = w
    row[cols[R_SAFETY]] = float(active | (STOPPED_BIT if zstate[Z_STOP] > 0.0 else 0))
    return refused


@njit(f"boolean({', '.join(_STEP_ARGS)})", **_OPTS)
def controller_step(J, M, C, dJ, g, x, Jw, axis, q, dq, p, seen, F_e, tau_e, p_d, dp_d, q_d,
                    gains, cam, law_id, xparams, fparams, fstate, sparams, zstate, last,
                    limits, max_delta, out, row, cols):
    """One tick's control with a built-in law (see the module's docstring). `seen`: the
    latest camera frame shows the marker; `dp_d` [px/s] the target's image velocity, `Jw`
    and `axis` the tool's angular Jacobian and axis (the extended law's; read only for
    it). Writes the law's terms into `out`, the tick's record into `row` at `cols` (order
    R_*); returns whether the guard refused a non-finite command."""
    n = NQ
    zeta, dx, F_d = np.empty(3), np.empty(3), np.empty(3)
    f_ref = _references(J, q, dq, x, p, seen, F_e, p_d, cam, gains, fparams, fstate, sparams,
                        zeta, dx, F_d)
    w, f_d = fstate[S_W], fparams[F_FD]
    gains_w = gains.copy()
    k_s = w
    if law_id == LAW_EXTENDED:  # press, then slide; the force loop at grazing views
        k_s *= touch_down_scale(xparams, fstate[S_CONTACT], f_ref, f_d,
                                fstate[S_PRESS:S_PRESS + 1])
        gains_w[G_KF] *= grazing_scale(xparams, fstate[S_CONTACT], F_e, zeta)
    for r in range(3):
        gains_w[G_KS + r] *= k_s
    law(J, M, C, dJ, g, x, q, dq, p, F_e, tau_e, p_d, F_d, q_d, gains_w, cam,
        law_id != LAW_PVFC, zeta, out)
    if law_id == LAW_EXTENDED:  # HVFC plus its terms (extended.py), faded with the vision
        dF = np.empty(3)
        extended_force(xparams, x, p_d, dp_d, zeta, gains, cam, fstate[S_FF:S_FF + 3], dF)
        for r in range(3):
            dF[r] *= w
        # the touch-down damping (extended.py), not faded: the force loop runs on unseen
        touch_down_damping(xparams, fstate[S_CONTACT], f_ref, f_d, zeta, dx, dF)
        for r in range(3):
            out[O_FC + r] += dF[r]
            out[O_FNET + r] += dF[r]
        for k in range(n):
            out[O_TAU + k] += J[0, k] * dF[0] + J[1, k] * dF[1] + J[2, k] * dF[2]
        axis_hold_torque(xparams, M, J, Jw, axis, dq, out, out[O_TAU:O_TAU + n])
    return _safety_and_log(J, M, g, q, dq, x, F_e, tau_e, p_d, zeta, dx, F_d, f_ref,
                           out[O_FNET:O_FNET + 3].copy(), out[O_TAU:O_TAU + n].copy(),
                           out[O_TAU:O_TAU + n], out[O_V], fparams, fstate, sparams, zstate,
                           last, limits, max_delta, row, cols)


@njit(f"void({_A2}, {_A1}, {_A1}, {_A1}, boolean, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, "
      f"{_A1}, {_A1}, {_A1}, {_A1})", **_OPTS)
def prepare_law(J, q, dq, p, seen, F_e, p_d, cam, gains, fparams, fstate, sparams, out,
                inputs):
    """Before a user's law: the references of the tick (vision weight, zeta, the force
    reference and F_d) into its inputs record (control/api.py LAW_INPUTS: w, zeta, F_d,
    f_ref); the state they use is the built-in laws' own."""
    u = inputs.view(LAW_INPUTS)[0]
    x = np.empty(3)
    for r in range(3):  # the tip, from the model's kinematics the caller wrote
        x[r] = u.x[r]
    dx = out[O_DX:O_DX + 3]
    u.f_ref = _references(J, q, dq, x, p, seen, F_e, p_d, cam, gains, fparams, fstate,
                          sparams, u.zeta, dx, u.F_d)
    u.w = fstate[S_W]


@njit(**_OPTS)
def _designed_force(J, M, C, g, dq, tau, F_net):
    """F_net = Lambda J M^-1 (tau - C dq - g): the part of a law's torque that accelerates
    the tip (eq. 12 without the external torque), for a law that does not say its own."""
    n = NQ
    X = np.empty((n, 3))
    _solve_spd(M, J, X)  # M^-1 J^T
    A = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            s = 0.0
            for k in range(n):
                s += J[r, k] * X[k, c]
            A[r, c] = s
    b = np.empty(n)
    for k in range(n):
        s = tau[k] - g[k]
        for j in range(n):
            s -= C[k, j] * dq[j]
        b[k] = s
    y = np.empty(3)
    for r in range(3):
        s = 0.0
        for k in range(n):
            s += X[k, r] * b[k]
        y[r] = s
    # Lambda y = (J M^-1 J^T)^-1 y, by the adjugate (Cramer's rule)
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c02 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c10 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c12 = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c20 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    c21 = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    det = A[0, 0] * c00 + A[0, 1] * c10 + A[0, 2] * c20
    F_net[0] = (c00 * y[0] + c01 * y[1] + c02 * y[2]) / det
    F_net[1] = (c10 * y[0] + c11 * y[1] + c12 * y[2]) / det
    F_net[2] = (c20 * y[0] + c21 * y[1] + c22 * y[2]) / det


@njit(f"boolean({_A2}, {_A2}, {_A2}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, "
      f"boolean, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, float64, {_A1}, {_A1}, {_A1}, "
      f"int64[:])", **_OPTS)
def finish_law(J, M, C, g, q, dq, F_e, tau_e, tau_law, F_net, failed, fparams, fstate,
               sparams, zstate, last, limits, max_delta, out, inputs, row, cols):
    """After a user's law: its torque `tau_law` through the same safety layer, guard and log
    as a built-in law's. `F_net` NaN: derived from the torque (`_designed_force`).
    `failed`: the law raised, a safe stop (REASON_LAW_ERROR). Returns whether the guard
    refused a non-finite command."""
    n = NQ
    u = inputs.view(LAW_INPUTS)[0]
    if failed:
        latch(zstate, float(REASON_LAW_ERROR))
    F = F_net.copy()
    if math.isnan(F[0]):
        _designed_force(J, M, C, g, dq, tau_law, F)
    for k in range(n):
        out[O_TAU + k] = tau_law[k]
    x, zeta, dx, F_d = u.x.copy(), u.zeta.copy(), out[O_DX:O_DX + 3].copy(), u.F_d.copy()
    return _safety_and_log(J, M, g, q, dq, x, F_e, tau_e, u.p_d, zeta, dx, F_d, u.f_ref, F,
                           tau_law.copy(), tau_law, np.nan, fparams, fstate, sparams, zstate,
                           last, limits, max_delta, row, cols)
