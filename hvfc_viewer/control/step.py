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
    surface_frame_force,
    surface_normal,
    tangent_acceleration,
    touch_down_damping,
    touch_down_scale,
    touch_speed_limit,
)
from .kernels import _solve_spd, desired_force, force_reference, guard, line_of_sight, run_law
from .layout import (
    A1,
    A2,
    KERNEL_OPTS,
    LAW_EXTENDED,
    LAW_PVFC,
    LIMIT_REFUSED,
    LIMIT_TORQUE,
    N_LIMITS,
    NQ,
)
from .records import CONTROLLER, CONTROLLER_PARAMS, LAW_INPUTS, LOG_ROW, STEP_STATE, TICK
from .safety import count_limits, reflexes, safe_stop, stop_torque, update_reflex

_OPTS = KERNEL_OPTS
_A1, _A2 = A1, A2
STOPPED_BIT = 1 << N_LIMITS  # in the log's `safety` column: the safe stop is latched

# The step's arguments: the model terms J, M, C, dJ, g, x and the state q, dq (plain
# arrays, as Pinocchio and the plant give them), then flat buffers of records: the tick
# (TICK), the parameters (CONTROLLER_PARAMS), the state (STEP_STATE), the log row (LOG_ROW)
_STEP_SIG = f"boolean({_A2}, {_A2}, {_A2}, {_A2}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, " \
    f"{_A1}, {_A1})"


@njit(**_OPTS)
def _references(J, x, dq, t, P, S):
    """The law's references for this tick: the vision weight w (and the place held while it
    is below 1), zeta through eta = (p + p_d)/2 and dx = J dq (into `t.law`), the
    force-bound reflex's state, the shaped force reference (returned) and F_d (Remark 2,
    into `t.refs`)."""
    n = NQ
    c, sp, m = S.controller, P.safety, t.meas
    w = c.w  # the vision weight, and the place to hold while it is below 1
    w = min(1.0, w + sp.fade_in) if m.seen > 0.0 else max(0.0, w - sp.fade_out)
    c.w = w
    if w >= 1.0:
        c.hold[0], c.hold[1], c.hold[2] = x[0], x[1], x[2]
    p, p_d = m.p, t.refs.p_d
    e0, e1 = 0.5 * (p[0] + p_d[0]), 0.5 * (p[1] + p_d[1])
    zeta, dx = t.law.zeta, t.law.dx
    line_of_sight(P.camera, e0, e1, zeta)
    for r in range(3):
        dx[r] = 0.0
        for k in range(n):
            dx[r] += J[r, k] * dq[k]
    f = P.force
    update_reflex(sp, c, m.F_e, f.f_d)
    f_ref = force_reference(f, c, m.F_e, zeta, dx, P.gains)
    # Remark 2 reads F_d along the measured force; Case 1's text along the control force,
    # of the tick before (this tick's F_c depends on F_d)
    along = c.F_c_last if f.along_control > 0.0 else m.F_e
    desired_force(along, zeta, f_ref, f.direction, f.blend, t.refs.F_d)
    return f_ref


@njit(**_OPTS)
def _hold_place(J, x, t, P, S, F_net, tau_cmd):
    """While the marker is lost (w < 1): hold the tip's place across the image plane,
    F_hold = -(1 - w) K_hold (I - zeta zeta^T)(x - x_hold), added to F_net and tau_cmd."""
    c = S.controller
    w = c.w
    if w >= 1.0:
        return
    zeta, hold = t.law.zeta, c.hold
    k_h = (1.0 - w) * P.safety.k_hold
    d0, d1, d2 = x[0] - hold[0], x[1] - hold[1], x[2] - hold[2]
    zd = zeta[0] * d0 + zeta[1] * d1 + zeta[2] * d2
    h0, h1, h2 = (-k_h * (d0 - zd * zeta[0]), -k_h * (d1 - zd * zeta[1]),
                  -k_h * (d2 - zd * zeta[2]))
    F_net[0], F_net[1], F_net[2] = F_net[0] + h0, F_net[1] + h1, F_net[2] + h2
    for k in range(NQ):
        tau_cmd[k] += J[0, k] * h0 + J[1, k] * h1 + J[2, k] * h2


@njit(**_OPTS)
def _safety(J, M, g, q, dq, t, P, S, F_net, tau_cmd, tau):
    """The reflexes, the safe stop, the torque guard (`tau`: the torque to send) and the
    limits' counters; returns the bitmask of the limits that acted."""
    n = NQ
    sp, z = P.safety, S.safety
    active = reflexes(sp, S.controller, J, q, dq, t.law.dx, t.meas.F_e, F_net, tau_cmd,
                      P.force.f_d)
    if safe_stop(sp, z, q, dq):
        stop_torque(sp, M, dq, g, tau_cmd)
    limits = P.limits
    for k in range(n):
        if not abs(tau_cmd[k]) <= limits[k]:
            active |= 1 << LIMIT_TORQUE
            break
    if guard(tau_cmd, S.last, limits, P.max_delta, tau):
        active |= 1 << LIMIT_REFUSED
    count_limits(sp, z, active)
    return active


@njit(**_OPTS)
def _log(J, q, dq, t, S, tau, active, row):
    """The tick's fields of the log row (a LOG_ROW record)."""
    r, m, o = row.view(LOG_ROW)[0], t.meas, t.law
    F_e, tau_e = m.F_e, m.tau_e
    for k in range(NQ):
        r.q[k] = q[k]
        r.dq[k] = dq[k]
        r.tau_e[k] = tau_e[k]
        r.tau_cmd[k] = o.tau[k]
        r.tau[k] = tau[k]
        # tau_h = tau_e + J^T F_e, the interaction torque
        r.tau_h[k] = tau_e[k] + J[0, k] * F_e[0] + J[1, k] * F_e[1] + J[2, k] * F_e[2]
    for i in range(3):
        r.F_e[i] = F_e[i]
        r.F_d[i] = t.refs.F_d[i]
        r.zeta[i] = o.zeta[i]
    r.p_d[0], r.p_d[1] = t.refs.p_d[0], t.refs.p_d[1]
    r.V = o.V
    r.f_d_ref = S.controller.f_ref
    r.w = S.controller.w
    r.safety = float(active | (STOPPED_BIT if S.safety.stop > 0.0 else 0))


@njit(**_OPTS)
def _after_law(J, M, g, x, q, dq, t, P, S, row):
    """After the law (its torque and F_net in `t.law`, which stay as it gave them): the
    place held while the marker is lost, the safety layer and the guard, and the tick's log
    row. Returns whether the guard refused a non-finite command."""
    F_net, tau_cmd, tau = t.law.F_net.copy(), t.law.tau.copy(), np.empty(NQ)
    for r in range(3):  # for the next tick's F_d, when it reads along F_c
        S.controller.F_c_last[r] = t.law.F_c[r]
    _hold_place(J, x, t, P, S, F_net, tau_cmd)
    active = _safety(J, M, g, q, dq, t, P, S, F_net, tau_cmd, tau)
    _log(J, q, dq, t, S, tau, active, row)
    return (active >> LIMIT_REFUSED) & 1 == 1


@njit(**_OPTS)
def _extended_terms(J, M, x, dq, t, P, S, f_ref):
    """The extended law's terms on top of HVFC (extended.py): in contact, the split along
    the surface's normal; the feed-forward force, faded with the vision weight, the
    touch-down damping (not faded: the force loop runs on unseen), into F_c, F_net and
    tau; then the tool's axis held in the nullspace."""
    n = NQ
    c, xp, o = S.controller, P.extended, t.law
    dF = np.empty(3)
    s = np.empty(3)  # the frame's normal: the surface's, else the line of sight
    weight = 0.0
    if xp.surface_frame > 0.0:
        weight = surface_normal(xp, c, c.contact, t.meas.F_e, x, o.dx, o.zeta, s)
    if weight == 0.0:
        s[0], s[1], s[2] = o.zeta[0], o.zeta[1], o.zeta[2]
    extended_force(xp, x, t.refs.p_d, t.refs.dp_d, s, P.gains, P.camera, c.ff, dF)
    for r in range(3):
        dF[r] *= c.w
    if weight > 0.0:
        surface_frame_force(t, P.gains, P.camera, s, weight, dF)
    touch_down_damping(xp, c.contact, f_ref, P.force.f_d, s, o.dx, dF)
    touch_speed_limit(xp, c.contact, o.dx, dF)
    if weight > 0.0:
        tangent_acceleration(t, P.gains, s, weight, o.F_net, dF)
    for r in range(3):
        o.F_c[r] += dF[r]
        o.F_net[r] += dF[r]
    for k in range(n):
        o.tau[k] += J[0, k] * dF[0] + J[1, k] * dF[1] + J[2, k] * dF[2]
    axis_hold_torque(xp, M, J, t.tool.J_w, t.tool.axis, dq, o.Lambda, o.tau)


@njit(**_OPTS)
def _control(J, M, C, dJ, g, x, q, dq, t, P, S, row):
    """The tick's control with a built-in law, from its records (`controller_step`)."""
    c = S.controller
    f_ref = _references(J, x, dq, t, P, S)
    law_id = int(P.law)
    t.k_s, t.k_f = c.w, 1.0
    if law_id == LAW_EXTENDED:  # press, then slide; the force loop at grazing views
        t.k_s *= touch_down_scale(P.extended, c, f_ref, P.force.f_d)
        t.k_f = grazing_scale(P.extended, c.contact, t.meas.F_e, t.law.zeta)
    run_law(J, M, C, dJ, g, x, q, dq, t, P.gains, P.camera, law_id != LAW_PVFC)
    if law_id == LAW_EXTENDED:  # HVFC plus its terms (extended.py)
        _extended_terms(J, M, x, dq, t, P, S, f_ref)
    return _after_law(J, M, g, x, q, dq, t, P, S, row)


@njit(_STEP_SIG, **_OPTS)
def controller_step(J, M, C, dJ, g, x, q, dq, tick, params, state, row):
    """One tick's control with a built-in law (see the module's docstring). `tick` holds
    the tick's measurements and references (`meas.seen`: the latest camera frame shows the
    marker; `refs.dp_d` [px/s] the target's image velocity; `tool` the tool's axis and
    angular Jacobian, read only by the extended law); the law's terms go into its `law`,
    the tick's record into `row`. Returns whether the guard refused a non-finite command."""
    t, P, S = tick.view(TICK)[0], params.view(CONTROLLER_PARAMS)[0], \
        state.view(STEP_STATE)[0]
    return _control(J, M, C, dJ, g, x, q, dq, t, P, S, row)


@njit(**_OPTS)
def _plant_readings(x, sensordata, ft_xmat, t, P, row):
    """The simulated plant's measurements, as the simulator has them (ideal sensors): F_e
    [N, world] off the wrist sensor (rig/plant.py `Plant.wrist_force`'s arithmetic: the
    flange's force less the hand's m (a - g), turned into the world), into `t.meas.F_e`;
    the row's truth columns (F_e, tau_e as measured, the tip's true pixel by eq. 2, the
    latest detection or NaN, the surface's offset 0)."""
    ps, m, r = P.plant, t.meas, row.view(LOG_ROW)[0]
    fa, aa, mass = int(ps.force_adr), int(ps.acc_adr), ps.hand_mass
    f0 = sensordata[fa] - mass * sensordata[aa]
    f1 = sensordata[fa + 1] - mass * sensordata[aa + 1]
    f2 = sensordata[fa + 2] - mass * sensordata[aa + 2]
    R = ft_xmat  # (9,) row-major: the sensor frame's axes in the world
    m.F_e[0] = R[0] * f0 + R[1] * f1 + R[2] * f2
    m.F_e[1] = R[3] * f0 + R[4] * f1 + R[5] * f2
    m.F_e[2] = R[6] * f0 + R[7] * f1 + R[8] * f2
    for i in range(3):
        r.F_e_true[i] = m.F_e[i]
    for k in range(NQ):
        r.tau_e_true[k] = m.tau_e[k]
    cR, ct = P.camera.R, P.camera.t  # p = (R x + t) / z (rig/camera.py `pixel`)
    x0, x1, x2 = x[0], x[1], x[2]
    z = cR[2, 0] * x0 + cR[2, 1] * x1 + cR[2, 2] * x2 + ct[2]
    r.p_true[0] = (cR[0, 0] * x0 + cR[0, 1] * x1 + cR[0, 2] * x2 + ct[0]) / z
    r.p_true[1] = (cR[1, 0] * x0 + cR[1, 1] * x1 + cR[1, 2] * x2 + ct[1]) / z
    seen = m.seen > 0.0
    r.p_meas[0] = m.p[0] if seen else np.nan
    r.p_meas[1] = m.p[1] if seen else np.nan
    for i in range(3):  # the surface where the scene put it (the caller writes a moved one)
        r.surface_offset[i] = 0.0


@njit(f"boolean({_A2}, {_A2}, {_A2}, {_A2}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, "
      f"{_A1}, {_A1})", **_OPTS)
def simulated_step(J, M, C, dJ, g, x, q, dq, sensordata, ft_xmat, controller, row):
    """One tick on the simulated plant with ideal sensors, in one call: F_e read off the
    plant's wrist sensor (`sensordata` and the sensor frame's rotation `ft_xmat`, views of
    MjData), the row's truth columns, then `controller_step`'s control. `controller` is a
    CONTROLLER buffer (its tick's `meas.tau_e` the plant's exact tau_e, written by the
    caller; `meas.p`, `meas.seen` and `refs` as for `controller_step`). Returns whether
    the guard refused a non-finite command."""
    rec = controller.view(CONTROLLER)[0]
    t, P, S = rec.tick, rec.params, rec.state
    _plant_readings(x, sensordata, ft_xmat, t, P, row)
    return _control(J, M, C, dJ, g, x, q, dq, t, P, S, row)


@njit(f"void({_A2}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1})", **_OPTS)
def prepare_law(J, x, dq, tick, params, state, inputs):
    """Before a user's law: the references of the tick (vision weight, zeta, dx, the force
    reference and F_d, from the tick's measurements and references) into `tick` and into
    its inputs record (control/api.py LAW_INPUTS: w, zeta, F_d, f_ref); the state they use
    is the built-in laws' own."""
    t, P, S = tick.view(TICK)[0], params.view(CONTROLLER_PARAMS)[0], \
        state.view(STEP_STATE)[0]
    u = inputs.view(LAW_INPUTS)[0]
    u.f_ref = _references(J, x, dq, t, P, S)
    u.w = S.controller.w
    for r in range(3):
        u.zeta[r] = t.law.zeta[r]
        u.F_d[r] = t.refs.F_d[r]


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
      f"{_A1})", **_OPTS)
def finish_law(J, M, C, g, x, q, dq, tick, params, state, row):
    """After a user's law: its torque, written into `tick.law.tau` (and its F_net into
    `tick.law.F_net`, NaN: derived from the torque by `_designed_force`), through the same
    safety layer, guard and log as a built-in law's. Returns whether the guard refused a
    non-finite command."""
    t, P, S = tick.view(TICK)[0], params.view(CONTROLLER_PARAMS)[0], \
        state.view(STEP_STATE)[0]
    o = t.law
    if math.isnan(o.F_net[0]):
        _designed_force(J, M, C, g, dq, o.tau, o.F_net)
    for r in range(3):  # a user's law's control force, as far as the rig knows it
        o.F_c[r] = o.F_net[r]
    o.V = np.nan
    return _after_law(J, M, g, x, q, dq, t, P, S, row)
