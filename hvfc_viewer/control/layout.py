"""The layouts of the packed float arrays that the compiled controller reads and writes.

The 1 kHz step passes its parameters and state as flat float64 arrays (a numba call with
a few arrays costs a fraction of one with many objects); these are the named slots. Each
`*_SIZE` is the array's length.
"""

from __future__ import annotations

NQ = 7

# numba's options for every kernel of this wing, and the array types of their signatures
# ('A' layout: any strides)
KERNEL_OPTS = dict(cache=True, nogil=True, error_model="numpy")
A1, A2 = "float64[:]", "float64[:, :]"

# Gains.packed: K_s, K_v, K_I (diagonals), k_f, B_d, K_d (diagonals)
G_KS, G_KV, G_KI, G_KF, G_BD, G_KD, G_SIZE = 0, 3, 6, 9, 10, 17, 24
# PinholeCamera.packed: R = K cR_b (row-major), t = K ct_b, R^-1 (row-major)
C_R, C_T, C_RINV, C_SIZE = 0, 9, 12, 21
# The law's output: tau, F_c, M N tau_n, zeta, Lambda (row-major), dx, F~, V, the pixel
# terms (du, dv, e0, e1): p~ = (du, dv, 0), eta = (p + p_d)/2 = (e0, e1, 1), and F_net,
# the designed part of F_c (F_c without its model compensation -Lambda (Jdot dq +
# J M^-1 tau_e) - Omega dx): the force that accelerates the tip, Lambda ddx = F_net (14)
O_TAU, O_FC, O_TAU_NULL, O_ZETA, O_LAMBDA, O_DX, O_FT, O_V, O_PIX, O_FNET, O_SIZE = (
    0, 7, 10, 17, 20, 29, 32, 35, 36, 40, 43)

# The force reference's parameters: f_d [N], contact threshold [N], approach speed [m/s],
# ramp [N/s], dt [s], time without contact before the approach resumes [s], the force below
# which Remark 2's direction blends into zeta [N], the fixed world direction of F_d (3; NaN:
# along the measured force), the share of the approach force that a soft touch must press
# along zeta [-] and how long [s] it must hold (the tip stalled) to count as contact, so
# that a touch however soft becomes contact.
(F_FD, F_THRESHOLD, F_APPROACH, F_RAMP, F_DT, F_RELEASE, F_BLEND, F_DIR, F_TOUCH, F_TOUCH_S,
 F_SIZE) = (0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12)

# The controller's state: in contact (0/1), ticks without contact, the shaped f_d, ticks a
# soft touch has held; the force-bound reflex (0/1) and the ticks in a row the bound has
# been passed; the vision weight w in [0, 1] (1: the marker is seen) and the point [m]
# that holds the tip's place across the image plane while it is not; the extended law's
# feed-forward force [N] of the last tick (it is rate-limited), and the share of the vision
# stiffness that press-then-slide holds back (it rises at a limited rate).
S_CONTACT, S_TICKS, S_FREF, S_TOUCH, S_REFLEX, S_OVER, S_W, S_HOLD, S_FF, S_PRESS, S_SIZE = (
    0, 1, 2, 3, 4, 5, 6, 7, 10, 13, 14)

# The safety layer's parameters (control/safety.py): the force bound [N] (NaN: 3 f_d), the
# reflex's pull-back gain [-], the tool-tip speed limit [m/s] and its brake [N s/m], the
# ticks a limit may be held before a safe stop, the safe stop's damping [1/s] (x diag(M)),
# the joint velocity limits [rad/s] (7) and their brake [N m s/rad], the joint position
# limits [rad] (7 + 7), the margin inside them where the soft limit acts [rad], its
# stiffness [N m/rad] and damping [N m s/rad]; then the marker-loss handling: the
# Cartesian stiffness holding the tip's place [N/m] and the vision weight's change per
# tick when the marker is lost / seen again.
(P_FMAX, P_REFLEX_GAIN, P_VTIP, P_BRAKE, P_TRIP, P_BSTOP, P_DQMAX, P_BDQ, P_QLO, P_QHI,
 P_QMARGIN, P_KQ, P_BQ, P_KHOLD, P_FADE_OUT, P_FADE_IN, P_SIZE) = (
    0, 1, 2, 3, 4, 5, 6, 13, 14, 21, 28, 29, 30, 31, 32, 33, 34)

# The safety layer's state: safe stop latched (0/1), its reason (REASON_*), safe stops so
# far, the reflexes active on the last tick (a bitmask of LIMIT_*), and per limit how
# long it has been held (safety.count_limits: ticks, with a leak).
Z_STOP, Z_REASON, Z_STOPS, Z_ACTIVE, Z_HELD, Z_SIZE = 0, 1, 2, 3, 4, 10

# The limits (bit k of Z_ACTIVE, counter Z_HELD + k) and the safe stop's reasons.
(LIMIT_TORQUE, LIMIT_FORCE, LIMIT_TIP_SPEED, LIMIT_JOINT_SPEED, LIMIT_JOINT_POSITION,
 LIMIT_REFUSED, N_LIMITS) = range(7)
LEAK = 0.1  # a limit's held count falls by this for each tick it does not act
OVERSPEED = 1.5  # a joint this many times faster than its speed limit stops at once
REASON_NONE, REASON_NON_FINITE = 0, 1  # then 2 + LIMIT_k: that limit held too long
REASON_OVERSPEED = 2 + N_LIMITS
REASON_UNSTABLE = REASON_OVERSPEED + 1  # the plant's physics failed (rig/plant.py)
REASON_LAW_ERROR = REASON_UNSTABLE + 1  # a user's law raised (sim/controller.py)
REASONS = ("none", "non-finite state", "torque limit held", "force bound held",
           "tool-tip speed limit held", "joint speed limit held",
           "joint position limit held", "non-finite commands held",
           "a joint at 1.5 times its speed limit", "simulation unstable", "the law raised")

# The extended law's parameters (control/extended.py): the velocity feed-forward's gain,
# the nullspace tool-axis hold's stiffness [N m/rad] and damping [N m s/rad], and the axis
# it holds (3, world; set at reset)
# the feed-forward force's rate limit [N per tick], press-then-slide (0/1), the touch-down
# damping [N s/m], press-then-slide's largest fall of the vision scale per tick [-], the
# grazing views' force-loop threshold c_graze [-]
X_FF, X_KO, X_BO, X_AXIS, X_FF_RATE, X_PRESS, X_BT, X_PRESS_RATE, X_GRAZE, X_SIZE = (
    0, 1, 2, 3, 6, 7, 8, 9, 10, 11)
# The laws, by their id in the compiled step, and their names
LAW_HVFC, LAW_PVFC, LAW_EXTENDED = 0, 1, 2
LAW_NAMES = ("hvfc", "pvfc", "extended")

# controller_step's record, written into a row at the columns `cols` gives, in this order
(R_Q, R_DQ, R_P_D, R_F_E, R_F_D, R_TAU_E, R_TAU_CMD, R_TAU, R_ZETA, R_V, R_F_D_REF,
 R_TAU_H, R_W, R_SAFETY, R_SIZE) = range(15)
