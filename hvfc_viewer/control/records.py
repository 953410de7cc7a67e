"""The named records that cross the seam between the loop and the compiled controller.

Each record is a numpy structured dtype of float64 fields, defined once here. It lives in
a flat float64 buffer: numba's dispatch of a plain float array costs a fraction of a
structured one, and a kernel reads the buffer by field after `buf.view(DTYPE)[0]` (free:
no copy). Python reads and writes the same memory by name through `Packed.fields` (and,
where a tick's Python must be quick, through the plain array views `Packed.at` gives).
A record may nest records (CONTROLLER_PARAMS, STEP_STATE, TICK): one buffer, one
argument, for several; the kernels pass the nested records on to one another by field.

Booleans and counters are stored as floats (0/1, ticks): every record's size is a whole
number of float64s, so one buffer type serves all of them. The model terms (J, M, C, dJ,
g, x) and the state (q, dq) stay plain arrays, as Pinocchio and the plant give them
(copying them would cost more than passing them).
"""

from __future__ import annotations

import numpy as np

from ..rig.camera import PACKED_RECORD
from .layout import N_LIMITS, NQ


def _record(*fields) -> np.dtype:
    """A dtype of fields: (name,) a float64, (name, shape) a float64 array, (name, dtype)
    a nested record."""
    def one(f):
        if len(f) == 1:
            return (f[0], np.float64)
        if isinstance(f[1], np.dtype):
            return f
        return (f[0], np.float64, f[1])

    return np.dtype([one(f) for f in fields])


# The law's gains (diagonals): K_s [N/px^2 ... the paper's units], K_v [N s/m], K_I
# [N s/m], k_f [-], B_d [N m s/rad], K_d [N m/rad]
GAINS = _record(("K_s", 3), ("K_v", 3), ("K_I", 3), ("k_f",), ("B_d", NQ), ("K_d", NQ))

# The camera as the law reads it: R = K cR_b, t = K ct_b (eq. 2), and R^-1 (defined with
# the camera that fills it, rig/camera.py: `PinholeCamera.packed`)
CAMERA = PACKED_RECORD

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
# soft touch must press along zeta [-] and how long it must hold [s]; `along_control` (0/1):
# F_d along the control force F_c of the tick before (Case 1's text), not the measured one
FORCE_PARAMS = _record(("f_d",), ("threshold",), ("approach_speed",), ("ramp",), ("dt",),
                       ("release",), ("blend",), ("direction", 3), ("touch",), ("touch_s",),
                       ("along_control",))

# The controller's state: in contact (0/1), ticks without contact, the shaped f_d, ticks a
# soft touch has held; the force-bound reflex (0/1) and the ticks in a row the bound has
# been passed; the vision weight w in [0, 1] and the point [m] that holds the tip's place
# while the marker is not seen; the extended law's feed-forward force [N] of the last tick
# and the share of the vision stiffness press-then-slide holds back; the last tick's
# control force F_c [N] (a user's law: its F_net), the direction of F_d along F_c; the
# extended law's surface normal (world; 0 until a contact shows it) and the tip's position
# low-passed while in contact [m]
CONTROLLER_STATE = _record(("contact",), ("ticks",), ("f_ref",), ("touch",), ("reflex",),
                           ("over",), ("w",), ("hold", 3), ("ff", 3), ("press",),
                           ("F_c_last", 3), ("normal", 3), ("slide", 3))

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
# grazing views' threshold c_graze, the force along the surface's normal in contact (0/1), the
# speed [m/s] out of contact, the share of a tick's normal taken into the held one
EXTENDED_PARAMS = _record(("K_ff",), ("K_o",), ("B_o",), ("axis", 3), ("ff_rate",),
                          ("press",), ("B_t",), ("press_rate",), ("c_graze",),
                          ("surface_frame",), ("v_touch",), ("normal_rate",))

# The inputs of a law (control/api.py): the state, the model terms, the measurements and
# the references of one tick (their meaning: api.py's docstring)
LAW_INPUTS = _record(("t",), ("dt",), ("q", NQ), ("dq", NQ), ("M", (NQ, NQ)), ("C", (NQ, NQ)),
                     ("g", NQ), ("J", (3, NQ)), ("dJ", (3, NQ)), ("x", 3), ("p", 2),
                     ("seen",), ("w",), ("p_d", 2), ("dp_d", 2), ("F_e", 3), ("F_d", 3),
                     ("f_ref",), ("tau_e", NQ), ("zeta", 3), ("q_d", NQ))


# The simulated plant's wrist sensor as the simulated tick reads it off MjData's sensordata
# (rig/plant.py `Plant.wrist_force`): the addresses of the flange's force sensor and of the
# accelerometer at the hand's centre of mass, and the hand's mass [kg]
PLANT_SENSORS = _record(("force_adr",), ("acc_adr",), ("hand_mass",))

# The compiled step's parameters, one record: the law (LAW_* of layout.py), its gains and
# the camera, the force reference's, the safety layer's and the extended law's parameters,
# the torque guard's: the torque limits [N m] and the largest change per tick [N m]; and the
# simulated plant's wrist sensor (read only by `step.simulated_step`)
CONTROLLER_PARAMS = _record(("law",), ("gains", GAINS), ("camera", CAMERA),
                            ("force", FORCE_PARAMS), ("safety", SAFETY_PARAMS),
                            ("extended", EXTENDED_PARAMS), ("limits", NQ), ("max_delta",),
                            ("plant", PLANT_SENSORS))

# The compiled step's state, one record: the controller's, the safety layer's, and the
# torque guard's last torque [N m] (`TorqueGuard.last` is a view of it)
STEP_STATE = _record(("controller", CONTROLLER_STATE), ("safety", SAFETY_STATE),
                     ("last", NQ))

# A tick's measurements: the marker's pixel p [px] as the camera last saw it, whether the
# latest frame shows it (0/1), the force the tool applies F_e [N] and the external joint
# torque tau_e [N m]
MEASUREMENTS = _record(("p", 2), ("seen",), ("F_e", 3), ("tau_e", NQ))

# A tick's references: the target p_d [px] and its image velocity dp_d [px/s], the desired
# force F_d [N] (the step derives it: Remark 2, shaped), the nullspace rest posture q_d
REFERENCES = _record(("p_d", 2), ("dp_d", 2), ("F_d", 3), ("q_d", NQ))

# The tool's axis (the hand's z, world) and its angular Jacobian J_w: the extended law's
TOOL_AXIS = _record(("axis", 3), ("J_w", (3, NQ)))

# One tick across the seam: what the caller measured and asks for, the tool's axis, the
# scales of K_s and k_f the step applies this tick (the vision weight, press-then-slide,
# the grazing views; 1 and 1 for the paper's law as written), and the law's terms. A
# caller of the law alone (law.py) sets `law.zeta` to the line of sight, or NaN to have
# the law compute it.
TICK = _record(("meas", MEASUREMENTS), ("refs", REFERENCES), ("tool", TOOL_AXIS),
               ("k_s",), ("k_f",), ("law", LAW_TERMS))

# The controller's records in one buffer, the simulated tick's one argument for them: the
# tick, the parameters, the state (sim/controller.py keeps each as a view of its part)
CONTROLLER = _record(("tick", TICK), ("params", CONTROLLER_PARAMS), ("state", STEP_STATE))

# The run's log, one row per tick (sim/log.py: its columns; the step writes the fields from
# q to safety, the loop the others): the time [s]; the state and measurements the
# controller used (F_e, tau_e after the sensor models, F_e_true, tau_e_true the
# simulator's exact values; p_meas the latest detection, NaN when lost; p_true the tip's
# true pixel); its references (f_d_ref the shaped force reference) and outputs (tau_cmd the
# law's torque, eq. 8, with K_s scaled by the vision weight w; tau the torque sent, after
# the hold force, the safety layer and the guard; tau_h = tau_e + J^T F_e); `safety` (a
# bitmask: bit k the limit LIMIT_k acted, bit N_LIMITS a safe stop is latched); the
# simulator's truth of the marker's `contact` with the surface and of any other part of
# the robot touching the world (`link_contact`); the surface's displacement [m]
LOG_ROW = _record(("t",), ("q", NQ), ("dq", NQ), ("p_meas", 2), ("p_true", 2), ("p_d", 2),
                  ("F_e", 3), ("F_d", 3), ("tau_e", NQ), ("tau_cmd", NQ), ("tau", NQ),
                  ("zeta", 3), ("V",), ("f_d_ref",), ("tau_h", NQ), ("contact",), ("w",),
                  ("safety",), ("F_e_true", 3), ("tau_e_true", NQ), ("surface_offset", 3),
                  ("link_contact",))


def size(dtype: np.dtype) -> int:
    """The record's length in float64s."""
    return dtype.itemsize // 8


def field_span(dtype: np.dtype, path: str) -> tuple[np.dtype, int]:
    """The dtype of a (dotted: "safety.stop") field and its offset [float64s]."""
    offset = 0
    for name in path.split("."):
        if dtype.names is None or name not in dtype.names:
            raise KeyError(f"{path}: no field {name!r} (fields: {dtype.names})")
        dtype, at = dtype.fields[name][:2]
        offset += at
    return dtype, offset // 8


def span(dtype: np.dtype, path: str) -> tuple[slice, tuple]:
    """Where a (dotted) field sits in the record's flat buffer, and its shape (() for a
    scalar): for Python that reads or writes one field of many buffers quickly."""
    sub, offset = field_span(dtype, path)
    if sub.names is not None:
        return slice(offset, offset + size(sub)), (size(sub),)
    n = int(np.prod(sub.shape, dtype=int)) if sub.shape else 1
    return slice(offset, offset + n), sub.shape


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

    def at(self, path: str) -> np.ndarray:
        """A plain float64 view of a (dotted) field: shape () for a scalar, the field's
        shape for an array, (size,) for a nested record (quicker to read and write than
        `fields`, in a tick's Python)."""
        where, shape = span(self.dtype, path)
        return self.buf[where].reshape(shape)

    def part(self, name: str) -> Packed:
        """A nested record (a dotted path) as a Packed of its own over the same memory."""
        dtype, offset = field_span(self.dtype, name)
        if dtype.names is None:
            raise KeyError(f"{name}: not a record")
        return Packed.over(self.buf[offset:offset + size(dtype)], dtype)

    @classmethod
    def over(cls, buf: np.ndarray, dtype: np.dtype) -> Packed:
        """A Packed over an existing float64 buffer of the record's size (no copy)."""
        if buf.dtype != np.float64 or buf.shape != (size(dtype),):
            raise ValueError(f"a {size(dtype)}-float64 buffer expected, got {buf.dtype} "
                             f"{buf.shape}")
        self = cls.__new__(cls)
        self.dtype, self.buf = dtype, buf
        self.fields = buf.view(dtype).view(np.recarray)[0]
        return self
