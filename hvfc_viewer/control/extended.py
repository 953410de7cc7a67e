"""The extended law (`law = "extended"`): the paper's HVFC plus terms that go beyond it.

Each term has its gain in the scenario's `[controller]` table and defaults to the value
measured to work (docs/extended.md, with the measurements and what was tried); with every
gain 0 the extended law is HVFC exactly.

- **Velocity feed-forward** (`K_ff`): the paper's law is a regulator whose damping resists
  the motion a moving target asks for. The target's image velocity dp_d gives the
  Cartesian velocity dx_d that moves the pixel so on the image plane and not along the
  line of sight, [a_1^T; a_2^T; zeta^T] dx_d = [z du_d; z dv_d; 0] (eq. 4), and the damping
  acts on dx - K_ff dx_d: F_ff = K_ff (K_v + Dbar^+ Dbar^T K_I) dx_d, its change limited
  to FF_RATE.
- **The tool's axis held, in the nullspace** (`K_o`, `B_o`): a spring-damper on the hand's
  axis a toward the axis a_0 it had at the start, tau_o = J_w^T (K_o (a x a_0) - B_o w),
  through the nullspace projector N^T, so the tip's task is untouched (eq. 9); without it
  the hand tilts as the tip slides until its edge touches the surface.
- **Press, then slide** (`press_first`, `T_press`): while the force reference ramps up
  after a touch, the vision stiffness is scaled by (f_ref / f_d)^2, falling from 1 no
  faster than 1 / T_press, so the tip presses before it slides (a soft frictional contact
  lifts a sliding tip).
- **Touch-down damping** (`B_t`): while the force ramps up in contact, extra damping along
  the line of sight, F_t = -B_t zeta zeta^T dx, against the impact's rebound; not faded
  with the vision weight (the force loop runs on unseen).
- **The force loop kept fast at grazing views** (`c_graze`): along zeta the force loop's
  gain falls as (zeta . n)^2; where c = |zeta . F_e| / ||F_e|| (no surface normal is
  known) is below `c_graze` in contact, k_f is scaled by (c_graze / c)^2, at most
  GRAZE_MAX.
- **Touching an unseen surface slowly** (`v_touch`): out of contact, the tip's speed above
  v_touch is damped (B_TOUCH): at an oblique view the image's motion, far from its target
  before the first touch, runs into the surface, and would strike it at its speed.
- **The force along the surface's normal** (`surface_frame`, off by default): in contact,
  the split HVFC makes along the line of sight is made along the surface's normal as the
  measured force shows it (`surface_normal`): the vision force slid along zeta into the
  surface's plane, the force loop along n, the feed-forward in the plane, and the tip's
  acceleration kept in it (`tangent_acceleration`). At oblique views it tracks and holds
  the force far better while it wipes, but loses the contact for a few ticks where the
  sliding starts or turns (docs/extended.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import ConfigError
from ..rig.scene import number
from .kernels import _solve_spd
from .layout import KERNEL_OPTS
from .records import EXTENDED_PARAMS, Packed

_OPTS = KERNEL_OPTS
FF_RATE = 20.0  # [N/s] the feed-forward force changes at most this fast
GRAZE_MAX = 25.0  # [-] the largest scale of k_f at grazing views (c down to c_graze / 5)
GRAZE_MIN_FORCE = 0.5  # [N] the force's direction is read only above this
SLIDE_MIN_SPEED = 1e-3  # [m/s] the friction taken out of F_e's direction above this speed
SLIDE_MIN_CHORD = 1e-4  # [m] the normal held across the tip's path above this length
B_TOUCH = 100.0  # [N s/m] the damping of the tip's speed above v_touch, out of contact
NORMAL_TIME = 0.1  # [s] the surface's normal low-passed over this
SURFACE_MIN_SIGHT = 0.1  # [-] |zeta . n| below it: the line of sight's frame, as HVFC's ...
SURFACE_FULL_SIGHT = 0.2  # [-] ... above it the surface's, blended linearly between


@dataclass(frozen=True)
class ExtendedGains:
    """The extended law's gains (scenario table `[controller]`)."""

    K_ff: float = 1.0  # [-] velocity feed-forward of the target's image motion
    K_o: float = 2.0  # [N m/rad] the tool's axis held in the nullspace ...
    B_o: float = 0.5  # [N m s/rad] ... with this damping
    press_first: bool = True  # [-] while the force ramps up after the touch, hold the slide
    T_press: float = 0.4  # [s] ... the vision scale falling from 1 no faster than 1 / T_press
    B_t: float = 5.0  # [N s/m] damping along the line of sight while the force ramps up
    c_graze: float = 0.1  # [-] below this |zeta . F_e| / ||F_e||, k_f scaled up (grazing)
    surface_frame: bool = False  # [-] in contact: force along the surface's normal (from F_e)
    v_touch: float = 0.05  # [m/s] out of contact, the tip's speed held to about this (0: off)

    def __post_init__(self) -> None:
        for key in ("press_first", "surface_frame"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"controller.{key}: expected true or false, got "
                                  f"{getattr(self, key)!r}")
        object.__setattr__(self, "K_ff", number("controller.K_ff", self.K_ff, 0.0, 1.5))
        object.__setattr__(self, "K_o", number("controller.K_o", self.K_o, 0.0, 100.0))
        object.__setattr__(self, "B_o", number("controller.B_o", self.B_o, 0.0, 10.0))
        object.__setattr__(self, "T_press", number("controller.T_press", self.T_press, 0.0,
                                                   5.0))
        object.__setattr__(self, "B_t", number("controller.B_t", self.B_t, 0.0, 100.0))
        object.__setattr__(self, "c_graze", number("controller.c_graze", self.c_graze, 0.0,
                                                   1.0))
        object.__setattr__(self, "v_touch", number("controller.v_touch", self.v_touch, 0.0,
                                                   1.0))

    def packed(self, axis0: np.ndarray, dt: float) -> Packed:
        """The parameters (an EXTENDED_PARAMS record), with the axis to hold [world]."""
        p = Packed(EXTENDED_PARAMS)
        f = p.fields
        f.K_ff, f.K_o, f.B_o = self.K_ff, self.K_o, self.B_o
        f.axis = axis0
        f.ff_rate = FF_RATE * dt
        f.press = float(self.press_first)
        f.B_t = self.B_t
        f.press_rate = dt / self.T_press if self.T_press > 0.0 else 1.0
        f.c_graze = self.c_graze
        f.surface_frame = float(self.surface_frame)
        f.v_touch = self.v_touch
        f.normal_rate = dt / NORMAL_TIME
        return p


# The kernels below take `xparams`, an EXTENDED_PARAMS record, and `state`, a
# CONTROLLER_STATE record (records.py).
@njit(**_OPTS)
def touch_down_scale(xparams, state, f_ref, f_d):
    """The vision stiffness's scale (press, then slide): (f_ref / f_d)^2 while the reference
    ramps up in contact, else 1, reached from above no faster than `press_rate` a tick.
    `state.press` = 1 - the scale."""
    target = 0.0
    if xparams.press > 0.0 and state.contact > 0.0 and f_ref < f_d:
        r = f_ref / f_d
        target = 1.0 - r * r
    state.press = min(target, state.press + xparams.press_rate)
    return 1.0 - state.press


@njit(**_OPTS)
def touch_down_damping(xparams, in_contact, f_ref, f_d, zeta, dx, dF):
    """dF -= B_t zeta zeta^T dx while the reference ramps up in contact (see the module)."""
    b = xparams.B_t
    if b > 0.0 and in_contact > 0.0 and f_ref < f_d:
        v = zeta[0] * dx[0] + zeta[1] * dx[1] + zeta[2] * dx[2]
        for r in range(3):
            dF[r] -= b * v * zeta[r]


@njit(**_OPTS)
def grazing_scale(xparams, in_contact, F_e, zeta):
    """k_f's scale: (c_graze / c)^2 in contact where c = |zeta . F_e| / ||F_e|| < c_graze,
    at most GRAZE_MAX; else 1 (see the module)."""
    c0 = xparams.c_graze
    mag = math.sqrt(F_e[0] * F_e[0] + F_e[1] * F_e[1] + F_e[2] * F_e[2])
    if c0 <= 0.0 or in_contact <= 0.0 or mag < GRAZE_MIN_FORCE:
        return 1.0
    c = abs(zeta[0] * F_e[0] + zeta[1] * F_e[1] + zeta[2] * F_e[2]) / mag
    if c >= c0:
        return 1.0
    return min(GRAZE_MAX, (c0 / max(c, 1e-12)) ** 2)


@njit(**_OPTS)
def surface_normal(xparams, state, in_contact, F_e, x, dx, zeta, out):
    """Into `out`: the surface's normal as the measured force shows it, held in
    `state.normal` and low-passed over NORMAL_TIME: F_e's direction at the touch, then F_e
    without its part along the tip's recent path (the sliding friction opposes it). The
    path is the chord from the tip's position low-passed over NORMAL_TIME (`state.slide`)
    to x: unlike the velocity, it cannot run off the surface by more than the contact's
    penetration, so a drift off the surface does not tilt the normal toward itself. Returns
    the surface frame's weight: 0 out of contact, below GRAZE_MIN_FORCE, or with |zeta . n|
    at most SURFACE_MIN_SIGHT (seen near edge-on: the frame's split divides by zeta . n),
    1 from SURFACE_FULL_SIGHT on, linear between."""
    m, p = state.normal, state.slide
    if in_contact <= 0.0:
        m[0] = m[1] = m[2] = 0.0  # (a new touch: read afresh)
        return 0.0
    n0, n1, n2 = F_e[0], F_e[1], F_e[2]
    if math.sqrt(n0 * n0 + n1 * n1 + n2 * n2) < GRAZE_MIN_FORCE:
        return 0.0
    known = m[0] * m[0] + m[1] * m[1] + m[2] * m[2] > 0.5
    a = xparams.normal_rate
    if known:
        for r in range(3):
            p[r] += a * (x[r] - p[r])
    else:
        p[0], p[1], p[2] = x[0], x[1], x[2]
    if known:  # the sliding friction: along the velocity across the normal so far
        v0, v1, v2 = dx[0], dx[1], dx[2]
        k = m[0] * v0 + m[1] * v1 + m[2] * v2
        v0, v1, v2 = v0 - k * m[0], v1 - k * m[1], v2 - k * m[2]
        vv = v0 * v0 + v1 * v1 + v2 * v2
        if vv > SLIDE_MIN_SPEED * SLIDE_MIN_SPEED:
            k = (n0 * v0 + n1 * v1 + n2 * v2) / vv
            n0, n1, n2 = n0 - k * v0, n1 - k * v1, n2 - k * v2
        c0, c1, c2 = x[0] - p[0], x[1] - p[1], x[2] - p[2]  # the path lies on the surface
        cc = c0 * c0 + c1 * c1 + c2 * c2
        if cc > SLIDE_MIN_CHORD * SLIDE_MIN_CHORD:
            k = (n0 * c0 + n1 * c1 + n2 * c2) / cc
            n0, n1, n2 = n0 - k * c0, n1 - k * c1, n2 - k * c2
    mag = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if mag < GRAZE_MIN_FORCE:
        return 0.0
    n0, n1, n2 = n0 / mag, n1 / mag, n2 / mag
    if known:
        if n0 * m[0] + n1 * m[1] + n2 * m[2] < 0.0:
            n0, n1, n2 = -n0, -n1, -n2
        n0, n1, n2 = m[0] + a * (n0 - m[0]), m[1] + a * (n1 - m[1]), m[2] + a * (n2 - m[2])
        mag = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        n0, n1, n2 = n0 / mag, n1 / mag, n2 / mag
    m[0], m[1], m[2] = n0, n1, n2
    sight = abs(n0 * zeta[0] + n1 * zeta[1] + n2 * zeta[2])
    if sight <= SURFACE_MIN_SIGHT:
        return 0.0
    out[0], out[1], out[2] = n0, n1, n2
    return min(1.0, (sight - SURFACE_MIN_SIGHT) / (SURFACE_FULL_SIGHT - SURFACE_MIN_SIGHT))


@njit(**_OPTS)
def extended_force(xparams, x, p_d, dp_d, s, gains, cam, last, dF):
    """dF [N]: the feed-forward force, in the frame whose normal is `s` (zeta, or the
    surface's normal: `surface_frame`): dx_d solves [a_1; a_2; s] dx_d = [z du; z dv; 0]
    and F_ff = K_ff (K_v + (I - s s^T) K_I) dx_d (see the module); `last` (3) holds the
    previous tick's, and becomes this one's (the rate limit). `gains`, `cam`: GAINS and
    CAMERA records."""
    dF[0], dF[1], dF[2] = 0.0, 0.0, 0.0
    k_ff = xparams.K_ff
    if k_ff != 0.0 and (dp_d[0] != 0.0 or dp_d[1] != 0.0):
        R, t = cam.R, cam.t
        z = R[2, 0] * x[0] + R[2, 1] * x[1] + R[2, 2] * x[2] + t[2]
        # rows of the 3x3 system [a_1; a_2; s] dx_d = [z du; z dv; 0], a_i = R_i - p_i r_3
        m00, m01, m02 = (R[0, 0] - p_d[0] * R[2, 0], R[0, 1] - p_d[0] * R[2, 1],
                         R[0, 2] - p_d[0] * R[2, 2])
        m10, m11, m12 = (R[1, 0] - p_d[1] * R[2, 0], R[1, 1] - p_d[1] * R[2, 1],
                         R[1, 2] - p_d[1] * R[2, 2])
        m20, m21, m22 = s[0], s[1], s[2]
        det = (m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20)
               + m02 * (m10 * m21 - m11 * m20))
        b0, b1 = z * dp_d[0], z * dp_d[1]  # (Cramer's rule, third entry of b is 0)
        v0 = (b0 * (m11 * m22 - m12 * m21) - m01 * (b1 * m22) + m02 * (b1 * m21)) / det
        v1 = (m00 * (b1 * m22) - b0 * (m10 * m22 - m12 * m20) - m02 * (b1 * m20)) / det
        v2 = (-m00 * b1 * m21 + m01 * b1 * m20 + b0 * (m10 * m21 - m11 * m20)) / det
        Kv, KI = gains.K_v, gains.K_I
        # K_v dx_d + (I - s s^T) K_I dx_d
        k0, k1, k2 = KI[0] * v0, KI[1] * v1, KI[2] * v2
        sk = s[0] * k0 + s[1] * k1 + s[2] * k2
        dF[0] += k_ff * (Kv[0] * v0 + k0 - sk * s[0])
        dF[1] += k_ff * (Kv[1] * v1 + k1 - sk * s[1])
        dF[2] += k_ff * (Kv[2] * v2 + k2 - sk * s[2])
    step = xparams.ff_rate
    for r in range(3):
        dF[r] = min(last[r] + step, max(last[r] - step, dF[r]))
        last[r] = dF[r]


@njit(**_OPTS)
def touch_speed_limit(xparams, in_contact, dx, dF):
    """dF -= B_TOUCH (1 - v_touch / ||dx||) dx out of contact while ||dx|| > v_touch: the
    tip reaches an unseen surface no faster than about v_touch, whatever the vision asks
    (at an oblique view the image's motion runs into the surface)."""
    v_max = xparams.v_touch
    if v_max <= 0.0 or in_contact > 0.0:
        return
    speed = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    if speed > v_max:
        k = B_TOUCH * (1.0 - v_max / speed)
        for r in range(3):
            dF[r] -= k * dx[r]


@njit(**_OPTS)
def surface_frame_force(t, gains, cam, n, weight, dF):
    """dF += `weight` x what turns HVFC's split along the line of sight zeta into one along
    the surface's normal n: F_net = -(K_v dx + V + k_f zeta zeta^T F~ + (I - zeta zeta^T)
    K_I dx) becomes -(K_v dx + V_n + k_f n n^T F~ + (I - n n^T) K_I dx). V = D K_s p~ is
    the vision force (Property 1, as the law has it in `t.law`); V_n = V - zeta (n . V) /
    (n . zeta) the same force slid along zeta into the surface's plane: it moves the pixel
    as V does, and presses on nothing. k_f without the grazing views' scale (it makes up
    for zeta . n, which this frame does without)."""
    o = t.law
    z, R = o.zeta, cam.R
    Ks, KI = gains.K_s, gains.K_I
    Ksp0, Ksp1 = (Ks[0] * t.k_s) * o.p_tilde[0], (Ks[1] * t.k_s) * o.p_tilde[1]
    eta_Ksp = o.eta[0] * Ksp0 + o.eta[1] * Ksp1
    nV, nF, zF, nK, zK, nz = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for r in range(3):
        V = R[0, r] * Ksp0 + R[1, r] * Ksp1 - R[2, r] * eta_Ksp
        KIdx = KI[r] * o.dx[r]
        nV += n[r] * V
        nF += n[r] * o.F_tilde[r]
        zF += z[r] * o.F_tilde[r]
        nK += n[r] * KIdx
        zK += z[r] * KIdx
        nz += n[r] * z[r]
    k_f, k_fz = gains.k_f, gains.k_f * t.k_f
    for r in range(3):
        dF[r] += weight * ((nK - k_f * nF) * n[r] + (nV / nz + k_fz * zF - zK) * z[r])


@njit(**_OPTS)
def tangent_acceleration(t, gains, n, weight, F_net, dF):
    """dF += `weight` x what makes the tip's acceleration from F_net (+ dF) lie in the
    surface's plane: the closed loop is Lambda ddx = F_net, and a force across a
    non-isotropic Lambda accelerates the tip off the surface as well (the contact cannot
    pull it back: a sliding tip lifts). F_net's part other than the force loop and the
    damping along n, T, becomes Lambda (I - n n^T) Lambda^-1 T."""
    o = t.law
    Kv = gains.K_v
    nF = n[0] * o.F_tilde[0] + n[1] * o.F_tilde[1] + n[2] * o.F_tilde[2]
    nd = n[0] * Kv[0] * o.dx[0] + n[1] * Kv[1] * o.dx[1] + n[2] * Kv[2] * o.dx[2]
    normal = -(gains.k_f * nF + nd)  # the force loop and the damping, along n
    T = np.empty(3)
    for r in range(3):
        T[r] = F_net[r] + dF[r] - normal * n[r]
    a = np.empty(3)
    _solve_spd(o.Lambda, T.reshape(1, 3), a.reshape(3, 1))  # Lambda^-1 T
    na = n[0] * a[0] + n[1] * a[1] + n[2] * a[2]
    for r in range(3):
        a[r] -= na * n[r]
    Lam = o.Lambda
    for r in range(3):
        Ta = Lam[r, 0] * a[0] + Lam[r, 1] * a[1] + Lam[r, 2] * a[2]
        dF[r] += weight * (Ta - T[r])


@njit(**_OPTS)
def axis_hold_torque(xparams, M, J, Jw, axis, dq, Lam, tau):
    """tau += N^T J_w^T (K_o (a x a_0) - B_o J_w dq): the tool's axis held in the nullspace
    (see the module); `Lam` (3, 3) the law's Lambda."""
    k_o, b_o = xparams.K_o, xparams.B_o
    if k_o == 0.0 and b_o == 0.0:
        return
    n = 7
    a0 = xparams.axis
    e0 = axis[1] * a0[2] - axis[2] * a0[1]  # a x a_0: the rotation bringing a onto a_0
    e1 = axis[2] * a0[0] - axis[0] * a0[2]
    e2 = axis[0] * a0[1] - axis[1] * a0[0]
    m = np.empty(3)
    for r in range(3):
        w = 0.0
        for k in range(n):
            w += Jw[r, k] * dq[k]
        m[r] = k_o * (e0 if r == 0 else (e1 if r == 1 else e2)) - b_o * w
    t_o = np.empty(n)
    for k in range(n):
        t_o[k] = Jw[0, k] * m[0] + Jw[1, k] * m[1] + Jw[2, k] * m[2]
    X = np.empty((n, 3))
    _solve_spd(M, J, X)  # M^-1 J^T: J M^-1 t_o = X^T t_o
    y0, y1, y2 = 0.0, 0.0, 0.0
    for k in range(n):
        y0 += X[k, 0] * t_o[k]
        y1 += X[k, 1] * t_o[k]
        y2 += X[k, 2] * t_o[k]
    l0 = Lam[0, 0] * y0 + Lam[0, 1] * y1 + Lam[0, 2] * y2
    l1 = Lam[1, 0] * y0 + Lam[1, 1] * y1 + Lam[1, 2] * y2
    l2 = Lam[2, 0] * y0 + Lam[2, 1] * y1 + Lam[2, 2] * y2
    for k in range(n):
        tau[k] += t_o[k] - (J[0, k] * l0 + J[1, k] * l1 + J[2, k] * l2)
