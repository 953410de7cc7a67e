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
