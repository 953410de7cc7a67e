"""The extended law (`law = "extended"`): the paper's HVFC plus terms that go beyond it.

Each term is named here, has its gain in the scenario's `[controller]` table and defaults to
the value measured to work (README, "The extended law"); with every gain 0 the extended law
is HVFC exactly.

- **Velocity feed-forward** (`K_ff`, default 1): the paper's law is a regulator: its
  damping -(K_v + Dbar^+ Dbar^T K_I) dx resists the motion a moving target asks for, and
  the soft vision spring (~29 N/m) pays for it with tens of pixels of lag. The target's
  image velocity dp_d gives the Cartesian velocity that produces it on the image plane,
  dx_d: [a_1^T; a_2^T; zeta^T] dx_d = [z du_d; z dv_d; 0] (eq. 4: dp = A dx / z, with A at
  the target pixel, and no motion along the line of sight, which the force loop owns),
  and the damping acts on dx - K_ff dx_d instead of dx:
      F_ff = K_ff (K_v + Dbar^+ Dbar^T K_I) dx_d,
  its change limited to `FF_RATE` (20 N/s): a target that starts to move at once (the
  Case 1 ellipse, the page's ellipse button) is taken up within ~0.2 s, not as a jolt.
- **The tool's axis held, in the nullspace** (`K_o`, `B_o`): the paper's law controls the
  tip's three translations and leaves the hand's orientation to the joint-space impedance
  about q_d; as the tip slides over the surface the hand tilts until its edge touches the
  surface (Case 1: in ~3-5 % of the wiping's ticks, each a force error of several N at the
  wrist). A spring-damper on the hand's axis a (its z) toward the axis a_0 it had at the
  start, tau_o = J_w^T (K_o (a x a_0) - B_o w), w = J_w dq, acts through the nullspace
  projector, N^T tau_o = tau_o - J^T Lambda J M^-1 tau_o: it leaves the tip's task
  untouched (eq. 9: J M^-1 N^T = 0).
- **Press, then slide** (`press_first`, default on; `T_press`, default 0.4 s): while the
  force reference ramps up after a touch, the vision stiffness is scaled by (f_ref / f_d)^2,
  so the tip does not slide fast before it presses (MuJoCo's soft frictional contact lifts
  a sliding tip by ~mu 2 timeconst dampratio^2 v_t, README: at a fraction of f_d a slide
  of a few cm/s lifts it off; squared, the scale stays low further into the ramp than
  f_ref / f_d, which let a 25 % slower ramp lift off). The scale falls from 1 no faster
  than 1 / T_press: cut at once, at the touch, the vision force that was carrying the tip
  across the image goes into the contact (Case 1: 3.3 N against a reference of 0.4 N);
  T_press = 0 cuts at once.
  (Holding the slide from the start as well, so that the tip comes down along the line of
  sight, gave a softer Case 1 touch-down, 4.0 N of error instead of 6.3, but at grazing
  views the line of sight meets the surface far away: it lost the slopes sweep's case at
  |zeta . n| = 0.1 that HVFC converges in. Not kept.)
- **Touch-down damping** (`B_t`, default 5 N s/m): while the force reference ramps up in
  contact, extra damping along the line of sight, F_t = -B_t zeta zeta^T dx, on top of
  the paper's K_v (10 N s/m). The impact leaves the contact's penetration ringing (the
  soft contact's own dampratio 0.3) while the tip still slides; the damping lowers the
  rebound that lifts it off before the force has built up. Not faded with the
  vision weight: the force loop runs on while the marker is unseen. Its price is a bias
  of B_t zeta^T dx on the force while the tip slides along the surface, so it stays small.
- **The force loop kept fast at grazing views** (`c_graze`, default 0.1): along zeta the
  paper's force loop sees the contact through its normal: a push along zeta presses by
  (zeta . n) per metre, and zeta^T F_e is (zeta . n) of the normal force, so the loop's gain
  falls as (zeta . n)^2 (Remark 2's grazing warning): at |zeta . n| = 0.016 the force takes
  ~8 s to settle (the grazing sweep). Where c = |zeta . F_e| / ||F_e||, the measured force's
  direction (no surface normal is known), is below `c_graze` in contact, k_f is scaled by
  (c_graze / c)^2, at most GRAZE_MAX: the loop is then as fast as the paper's at
  |zeta . n| = c_graze, down to |zeta . n| = c_graze / sqrt(GRAZE_MAX) = 0.02, and 25 times
  the paper's below. (A larger scale lost the contact at |zeta . n| < 0.01: a push along a
  line of sight that nearly grazes the surface slides the tip along it, off its edge.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..rig.scene import ConfigError, number
from .kernels import _solve_spd
from .layout import KERNEL_OPTS
from .records import EXTENDED_PARAMS, Packed

_OPTS = KERNEL_OPTS
FF_RATE = 20.0  # [N/s] the feed-forward force changes at most this fast
GRAZE_MAX = 25.0  # [-] the largest scale of k_f at grazing views (c down to c_graze / 5)
GRAZE_MIN_FORCE = 0.5  # [N] the force's direction is read only above this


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

    def __post_init__(self) -> None:
        if not isinstance(self.press_first, bool):
            raise ConfigError(f"controller.press_first: expected true or false, got "
                              f"{self.press_first!r}")
        object.__setattr__(self, "K_ff", number("controller.K_ff", self.K_ff, 0.0, 1.5))
        object.__setattr__(self, "K_o", number("controller.K_o", self.K_o, 0.0, 100.0))
        object.__setattr__(self, "B_o", number("controller.B_o", self.B_o, 0.0, 10.0))
        object.__setattr__(self, "T_press", number("controller.T_press", self.T_press, 0.0,
                                                   5.0))
        object.__setattr__(self, "B_t", number("controller.B_t", self.B_t, 0.0, 100.0))
        object.__setattr__(self, "c_graze", number("controller.c_graze", self.c_graze, 0.0,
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
def extended_force(xparams, x, p_d, dp_d, zeta, gains, cam, last, dF):
    """dF [N]: the extended law's Cartesian force, added to the paper's F_c (see module);
    `last` (3) holds the previous tick's, and becomes this one's (the rate limit).
    `gains`, `cam`: GAINS and CAMERA records."""
    dF[0], dF[1], dF[2] = 0.0, 0.0, 0.0
    k_ff = xparams.K_ff
    if k_ff != 0.0 and (dp_d[0] != 0.0 or dp_d[1] != 0.0):
        R, t = cam.R, cam.t
        z = R[2, 0] * x[0] + R[2, 1] * x[1] + R[2, 2] * x[2] + t[2]
        # rows of the 3x3 system [a_1; a_2; zeta] dx_d = [z du; z dv; 0], a_i = R_i - p_i r_3
        m00, m01, m02 = (R[0, 0] - p_d[0] * R[2, 0], R[0, 1] - p_d[0] * R[2, 1],
                         R[0, 2] - p_d[0] * R[2, 2])
        m10, m11, m12 = (R[1, 0] - p_d[1] * R[2, 0], R[1, 1] - p_d[1] * R[2, 1],
                         R[1, 2] - p_d[1] * R[2, 2])
        m20, m21, m22 = zeta[0], zeta[1], zeta[2]
        det = (m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20)
               + m02 * (m10 * m21 - m11 * m20))
        b0, b1 = z * dp_d[0], z * dp_d[1]  # (Cramer's rule, third entry of b is 0)
        v0 = (b0 * (m11 * m22 - m12 * m21) - m01 * (b1 * m22) + m02 * (b1 * m21)) / det
        v1 = (m00 * (b1 * m22) - b0 * (m10 * m22 - m12 * m20) - m02 * (b1 * m20)) / det
        v2 = (-m00 * b1 * m21 + m01 * b1 * m20 + b0 * (m10 * m21 - m11 * m20)) / det
        Kv, KI = gains.K_v, gains.K_I
        # K_v dx_d + (I - zeta zeta^T) K_I dx_d
        k0, k1, k2 = KI[0] * v0, KI[1] * v1, KI[2] * v2
        zk = zeta[0] * k0 + zeta[1] * k1 + zeta[2] * k2
        dF[0] += k_ff * (Kv[0] * v0 + k0 - zk * zeta[0])
        dF[1] += k_ff * (Kv[1] * v1 + k1 - zk * zeta[1])
        dF[2] += k_ff * (Kv[2] * v2 + k2 - zk * zeta[2])
    step = xparams.ff_rate
    for r in range(3):
        dF[r] = min(last[r] + step, max(last[r] - step, dF[r]))
        last[r] = dF[r]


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
