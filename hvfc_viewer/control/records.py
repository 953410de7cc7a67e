"""The named records that cross the seam between the loop and the compiled controller.

Each record is a numpy structured dtype of float64 fields, defined once here. It lives in
a flat float64 buffer: numba's dispatch of a plain float array costs a fraction of a
structured one, and a kernel reads the buffer by field after `buf.view(DTYPE)[0]` (free:
no copy). Python reads and writes the same memory by name through `Packed.fields`.

Booleans and counters are stored as floats (0/1, ticks): every record's size is a whole
number of float64s, so one buffer type serves all of them.
"""

from __future__ import annotations

import numpy as np

NQ = 7  # the arm's joints


def _record(*fields) -> np.dtype:
    """A dtype of float64 fields: (name,) a scalar, (name, shape) an array."""
    return np.dtype([(f[0], np.float64) if len(f) == 1 else (f[0], np.float64, f[1])
                     for f in fields])


# The law's gains (diagonals): K_s [N/px^2 ... the paper's units], K_v [N s/m], K_I
# [N s/m], k_f [-], B_d [N m s/rad], K_d [N m/rad]
GAINS = _record(("K_s", 3), ("K_v", 3), ("K_I", 3), ("k_f",), ("B_d", NQ), ("K_d", NQ))

# The camera as the law reads it: R = K cR_b, t = K ct_b (eq. 2), and R^-1
CAMERA = _record(("R", (3, 3)), ("t", 3), ("R_inv", (3, 3)))

# The law's output: tau_c (8), F_c (13), M N tau_n, zeta, Lambda, dx = J dq, F~ = F_e - F_d,
# the vision Lyapunov function V, p~ = (du, dv), eta = (e0, e1), and F_net, the designed
# part of F_c (F_c without its model compensation): Lambda ddx = F_net (14)
LAW_TERMS = _record(("tau", NQ), ("F_c", 3), ("tau_null", NQ), ("zeta", 3),
                    ("Lambda", (3, 3)), ("dx", 3), ("F_tilde", 3), ("V",), ("p_tilde", 2),
                    ("eta", 2), ("F_net", 3))

# The force reference's parameters: f_d [N], the contact threshold [N], the approach speed
# [m/s], the ramp [N/s], dt [s], the time without contact before the approach resumes
# [s], the force below which Remark 2's direction blends into zeta [N], the fixed world
# direction of F_d (NaN: along the measured force), the share of the approach force a
# soft touch must press along zeta [-] and how long it must hold [s]
FORCE_PARAMS = _record(("f_d",), ("threshold",), ("approach_speed",), ("ramp",), ("dt",),
                       ("release",), ("blend",), ("direction", 3), ("touch",), ("touch_s",))

# The controller's state: in contact (0/1), ticks without contact, the shaped f_d, ticks a
# soft touch has held; the force-bound reflex (0/1) and the ticks in a row the bound has
# been passed; the vision weight w in [0, 1] and the point [m] that holds the tip's place
# while the marker is not seen; the extended law's feed-forward force [N] of the last tick
# and the share of the vision stiffness press-then-slide holds back
CONTROLLER_STATE = _record(("contact",), ("ticks",), ("f_ref",), ("touch",), ("reflex",),
                           ("over",), ("w",), ("hold", 3), ("ff", 3), ("press",))

N_LIMITS = 6  # the safety layer's limits (control/safety.py LIMITS)

# The safety layer's parameters: the force bound [N] (NaN: 3 f_d), the reflex's pull-back
# gain, the tool-tip speed limit [m/s] and its brake [N s/m], the ticks a limit may be held
# before a safe stop, the safe stop's damping [1/s] (x diag(M)), the joint speed limits
# [rad/s] and their brake [N m s/rad], the joint position limits [rad], the margin inside
# them [rad], the soft limit's stiffness [N m/rad] and damping [N m s/rad]; the marker-loss
# handling: the stiffness holding the tip's place [N/m] and the vision weight's change per
# tick when the marker is lost / seen again
SAFETY_PARAMS = _record(("f_max",), ("reflex_gain",), ("v_tip",), ("brake",), ("trip",),
                        ("b_stop",), ("dq_max", NQ), ("b_dq",), ("q_lo", NQ), ("q_hi", NQ),
                        ("q_margin",), ("k_q",), ("b_q",), ("k_hold",), ("fade_out",),
                        ("fade_in",))

# The safety layer's state: a safe stop latched (0/1), its reason (an index of REASONS),
# the safe stops so far, the limits active on the last tick (a bitmask), and per limit
# how long it has been held (ticks, with a leak)
SAFETY_STATE = _record(("stop",), ("reason",), ("stops",), ("active",), ("held", N_LIMITS))

# The extended law's parameters: the velocity feed-forward's gain, the tool-axis hold's
# stiffness [N m/rad] and damping [N m s/rad], the axis it holds (world, set at reset), the
# feed-forward force's rate limit [N per tick], press-then-slide (0/1), the touch-down
# damping [N s/m], press-then-slide's largest fall of the vision scale per tick, the
# grazing views' threshold c_graze
EXTENDED_PARAMS = _record(("K_ff",), ("K_o",), ("B_o",), ("axis", 3), ("ff_rate",),
                          ("press",), ("B_t",), ("press_rate",), ("c_graze",))

# The inputs of a law (control/api.py): the state, the model terms, the measurements and
# the references of one tick (their meaning: api.py's docstring)
LAW_INPUTS = _record(("t",), ("dt",), ("q", NQ), ("dq", NQ), ("M", (NQ, NQ)), ("C", (NQ, NQ)),
                     ("g", NQ), ("J", (3, NQ)), ("dJ", (3, NQ)), ("x", 3), ("p", 2),
                     ("seen",), ("w",), ("p_d", 2), ("dp_d", 2), ("F_e", 3), ("F_d", 3),
                     ("f_ref",), ("tau_e", NQ), ("zeta", 3), ("q_d", NQ))


def size(dtype: np.dtype) -> int:
    """The record's length in float64s."""
    return dtype.itemsize // 8


class Packed:
    """A record in a flat float64 buffer: `buf` for the kernels, `fields` to read and
    write it by name from Python (views of the same memory)."""

    __slots__ = ("buf", "fields", "dtype")

    def __init__(self, dtype: np.dtype, fill: float = 0.0) -> None:
        self.dtype = dtype
        self.buf = np.full(size(dtype), fill)
        self.fields = self.buf.view(dtype).view(np.recarray)[0]

    def __getitem__(self, name: str) -> np.ndarray | float:
        return self.fields[name]

    def __setitem__(self, name: str, value) -> None:
        self.fields[name] = value

    def copy(self) -> Packed:
        other = Packed(self.dtype)
        other.buf[:] = self.buf
        return other
