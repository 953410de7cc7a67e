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
The step regroups further, with exact identities only (the same test holds the torque to
the literal formulas within 1e-9):

    J_N^T = Lambda J M^-1  (M^-1, Lambda symmetric), so N^T h = h - J^T (J_N^T h) and
    Omega dx = Lambda (J M^-1 C - Jdot) w,  w = J_N dx;
    D K_s p~ = R^T K_s p~ - r_3 (eta^T K_s p~)  (D = R^T - r_3 eta^T);
    k_f zeta zeta^T F~ + (I - zeta zeta^T) K_I dx = K_I dx + (k_f zeta^T F~ - zeta^T K_I dx) zeta.

The arithmetic runs compiled, in `kernels.law` (M^-1 J^T by a Cholesky solve, every
product as loops over the 3 and 7 components); this module is its documented interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from ..rig.camera import PinholeCamera
from ..rig.robot import NQ, DynamicsTerms
from ..rig.scene import number
from . import kernels as kn
from .records import GAINS, LAW_TERMS, MEASUREMENTS, REFERENCES, TICK, Packed, size, span

PAPER_GAINS = dict(K_s=0.00012, K_v=10.0, K_I=34.0, k_f=1.0,
                   B_d=(8.0, 8.0, 8.0, 8.0, 8.0, 5.0, 5.0), K_d=(4.0, 4.0, 4.0, 4.0, 2.0, 2.0, 2.0))


# The documented range of each gain, (0, max] (per joint for B_d, K_d): above it a
# scenario file is refused by name. The page's sliders end there too, and the safety layer
# is tested at their ends (tests/test_safety.py). Measured on the default scenario at
# 1 kHz: k_f = 3 bounces on the surface without building force (the F/T reading's one-tick
# delay against K_v's light damping) while 2 converges; B_d at 2.5x the paper's limit-
# cycles and at 4x diverges (the wrist's damping passes the discrete-time limit) while 2x
# converges; with K_s = 0.5 the vision term alone asks for kilonewtons.
GAIN_MAX = dict(K_s=2e-3, K_v=100.0, K_I=100.0, k_f=2.0,
                B_d=tuple(2.0 * b for b in PAPER_GAINS["B_d"]),
                K_d=tuple(5.0 * k for k in PAPER_GAINS["K_d"]))
# [N] the force set point's admissible range, in a scenario file and on the page alike: the
# safety layer's force bound (3 f_d unless fixed) is derived only from an admitted f_d.
F_D_RANGE = (0.5, 30.0)
# |zeta . n| below this the line of sight grazes the surface: the force loop acts along zeta,
# nearly tangent to it, so the contact force is barely controlled and may flutter or be
# lost (the paper's Remark 2, its notes); the runner flags such a view, the page warns
GRAZING = 0.5


def _diag(name: str, value, n: int, hi=None) -> np.ndarray:
    """A positive diagonal from a number (x I) or a list of n numbers, each <= hi (a number,
    or one per entry)."""
    if not isinstance(hi, tuple):
        hi_scalar, hi = hi, (hi,) * n
    else:
        hi_scalar = None
    his = hi
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value, dtype=object).ravel()
        if arr.size != n:
            raise ConfigError(f"{name}: expected a number or {n} numbers, got {arr.size}")
        vals = [number(f"{name}[{i}]", v, 0.0, his[i], lo_open=True)
                for i, v in enumerate(arr)]
        return np.array(vals, dtype=float)
    v = number(name, value, 0.0, hi_scalar, lo_open=True)
    for i, h in enumerate(his):
        if h is not None and v > h:
            raise ConfigError(f"{name}: must be <= {h} (joint {i + 1}), got {v!r}")
    return np.full(n, v)


@dataclass(frozen=True)
class Gains:
    """Controller gains; diagonal matrices are stored as their diagonals."""

    K_s: np.ndarray  # (3,) [N m / px^2] vision stiffness
    K_v: np.ndarray  # (3,) [N s / m] Cartesian damping
    K_I: np.ndarray  # (3,) [N s / m] extra damping of the vision subspace
    k_f: float  # [-] force gain
    B_d: np.ndarray  # (7,) [N m s / rad] nullspace damping
    K_d: np.ndarray  # (7,) [N m / rad] nullspace stiffness
    # All of them in one record, for the compiled law (records.GAINS).
    packed: Packed = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        packed = Packed(GAINS)
        for name in GAINS.names:
            value = np.asarray(getattr(self, name), dtype=np.float64)
            want = GAINS.fields[name][0].shape
            if value.shape != want and not (value.size == 1 and want == ()):
                raise ConfigError(f"gains: {name} expected {want or 'a number'}, got shape "
                                  f"{value.shape}")
            packed.fields[name] = value
        object.__setattr__(self, "packed", packed)

    @classmethod
    def make(cls, K_s=PAPER_GAINS["K_s"], K_v=PAPER_GAINS["K_v"], K_I=PAPER_GAINS["K_I"],
             k_f=PAPER_GAINS["k_f"], B_d=PAPER_GAINS["B_d"], K_d=PAPER_GAINS["K_d"]) -> Gains:
        """Validated gains: each a positive number (x I) or a list (the diagonal), within
        its documented range (0, GAIN_MAX]."""
        m = GAIN_MAX
        return cls(K_s=_diag("controller.K_s", K_s, 3, m["K_s"]),
                   K_v=_diag("controller.K_v", K_v, 3, m["K_v"]),
                   K_I=_diag("controller.K_I", K_I, 3, m["K_I"]),
                   k_f=number("controller.k_f", k_f, 0.0, m["k_f"], lo_open=True),
                   B_d=_diag("controller.B_d", B_d, NQ, m["B_d"]),
                   K_d=_diag("controller.K_d", K_d, NQ, m["K_d"]))

    def replace(self, **changes) -> Gains:
        current = dict(K_s=self.K_s, K_v=self.K_v, K_I=self.K_I, k_f=self.k_f, B_d=self.B_d,
                       K_d=self.K_d)
        current.update(changes)
        return Gains.make(**current)

    def as_dict(self) -> dict:
        return dict(K_s=self.K_s.tolist(), K_v=self.K_v.tolist(), K_I=self.K_I.tolist(),
                    k_f=self.k_f, B_d=self.B_d.tolist(), K_d=self.K_d.tolist())


def _vector(name: str, value, n: int) -> np.ndarray:
    """`value` as a float array of shape (n,) (the kernels read exactly n entries)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    return arr


# The law's inputs are plain classes with __slots__, checked on construction: the compiled
# law reads exactly the entries of these shapes. Treat them as immutable.
def _in_record(dtype: np.dtype, values: dict[str, np.ndarray]) -> tuple[np.ndarray, dict]:
    """A record's flat buffer holding `values` (the other fields 0), and views of them."""
    buf = np.zeros(size(dtype))
    views = {}
    for name, value in values.items():
        where, _ = span(dtype, name)
        buf[where] = value
        views[name] = buf[where]
    return buf, views


class Measurements:
    """q [rad], dq [rad/s] (7,); p [px] (2,) the marker's pixel as the camera saw it; F_e
    [N] (3,) the force the tool applies to the environment, world; tau_e [Nm] (7,) the
    external joint torques. p, F_e and tau_e are views of a MEASUREMENTS record (`record`),
    the law's own input."""

    __slots__ = ("q", "dq", "p", "F_e", "tau_e", "record")

    def __init__(self, q: np.ndarray, dq: np.ndarray, p: np.ndarray, F_e: np.ndarray,
                 tau_e: np.ndarray) -> None:
        self.q = _vector("q", q, NQ)
        self.dq = _vector("dq", dq, NQ)
        self.record, views = _in_record(MEASUREMENTS, dict(
            p=_vector("p", p, 2), F_e=_vector("F_e", F_e, 3), tau_e=_vector("tau_e", tau_e, NQ),
            seen=np.ones(1)))
        self.p, self.F_e, self.tau_e = views["p"], views["F_e"], views["tau_e"]


class References:
    """p_d [px] (2,) the target pixel, F_d [N] (3,) the desired contact force, world, q_d
    [rad] (7,) the nullspace rest posture (dq_d = ddq_d = 0): views of a REFERENCES record
    (`record`)."""

    __slots__ = ("p_d", "F_d", "q_d", "record")

    def __init__(self, p_d: np.ndarray, F_d: np.ndarray, q_d: np.ndarray) -> None:
        self.record, views = _in_record(REFERENCES, dict(
            p_d=_vector("p_d", p_d, 2), F_d=_vector("F_d", F_d, 3), q_d=_vector("q_d", q_d, NQ)))
        self.p_d, self.F_d, self.q_d = views["p_d"], views["F_d"], views["q_d"]


def _view(name: str, doc: str) -> property:
    """A read-only attribute: the law term `name` (records.LAW_TERMS) of LawOutput.values."""
    where, shape = span(LAW_TERMS, name)

    def get(self) -> np.ndarray:
        return self.values[where].reshape(shape)

    return property(get, doc=doc)


class LawOutput:
    """The torque and the law's intermediate terms (for plots, logs and tests): views into
    the kernel's output, a LAW_TERMS record (`values`, flat).

    D, p_tilde, J_N, N and Omega, which no step of the torque needs as matrices, are built
    on demand.
    """

    __slots__ = ("values", "_terms", "_camera")

    def __init__(self, values: np.ndarray, terms: DynamicsTerms, camera: PinholeCamera) -> None:
        self.values = values  # a LAW_TERMS record's flat buffer
        self._terms = terms
        self._camera = camera

    def __repr__(self) -> str:
        return f"LawOutput(tau={self.tau!r}, F_c={self.F_c!r}, V={self.V!r})"

    tau = _view("tau", "(7,) [Nm] tau_c of eq. (8), before any limit.")
    F_c = _view("F_c", "(3,) [N] hybrid control force, eq. (13).")
    tau_null = _view("tau_null", "(7,) [Nm] M N tau_n.")
    zeta = _view("zeta", "(3,) unit line of sight of the force loop.")
    Lambda = _view("Lambda", "(3,3) task-space inertia (J M^-1 J^T)^-1.")
    dx = _view("dx", "(3,) [m/s] tool-tip velocity J dq.")
    F_tilde = _view("F_tilde", "(3,) [N] F_e - F_d.")
    _V = _view("V", "")
    _p_tilde = _view("p_tilde", "")
    _eta = _view("eta", "")

    @property
    def V(self) -> float:
        """[J] vision-subspace Lyapunov function 1/2 dx^T Lambda dx + 1/2 z p~^T K_s p~."""
        return float(self._V)

    @property
    def p_tilde(self) -> np.ndarray:
        """(3,) [px] p - p_d (third entry 0)."""
        du, dv = self._p_tilde
        return np.array((du, dv, 0.0))

    @property
    def D(self) -> np.ndarray:
        """(3,3) D = A^T + 1/2 r_3 p~^T = R^T - r_3 eta^T of Property 1 (3rd column 0)."""
        e0, e1 = self._eta
        R = self._camera.R
        return R.T - np.outer(R[2], (e0, e1, 1.0))

    @property
    def J_N(self) -> np.ndarray:
        """Dynamically consistent pseudo-inverse M^-1 J^T Lambda (7,3)."""
        return self._terms.Minv @ self._terms.J.T @ self.Lambda

    @property
    def N(self) -> np.ndarray:
        """Nullspace projector I - J^N J (7,7)."""
        return np.eye(NQ) - self.J_N @ self._terms.J

    @property
    def Omega(self) -> np.ndarray:
        """Operational-space Coriolis matrix Lambda (J M^-1 C - Jdot) M^-1 J^T Lambda."""
        t, Minv = self._terms, self._terms.Minv
        return self.Lambda @ (t.J @ Minv @ t.C - t.dJ) @ Minv @ t.J.T @ self.Lambda


def line_of_sight(camera: PinholeCamera, p, p_d) -> np.ndarray:
    """zeta of Property 1 for pixels p, p_d: the unit ray R^-1 eta through eta = (p + p_d)/2,
    pointing away from the camera (= camera.ray(eta); the law computes it the same way)."""
    e0, e1 = 0.5 * (float(p[0]) + float(p_d[0])), 0.5 * (float(p[1]) + float(p_d[1]))
    return camera.ray((e0, e1))


_NO_ZETA = np.full(3, np.nan)  # the law computes zeta itself


def _tick_template() -> np.ndarray:
    """A TICK record for the law alone: K_s and k_f unscaled, zeta for the law to compute."""
    tick = Packed(TICK)
    tick.fields.k_s, tick.fields.k_f = 1.0, 1.0
    tick.at("law.zeta")[:] = np.nan
    return tick.buf


# A TICK record is its measurements, its references, then the rest: the law's call joins
# a Measurements' record, a References' and the rest of the template in one copy
_MEAS, _REFS = span(TICK, "meas")[0], span(TICK, "refs")[0]
assert _MEAS.start == 0 and _REFS.start == _MEAS.stop, "TICK: meas, refs first"
_TICK_REST = _tick_template()[_REFS.stop:]
_ZETA, _TERMS = span(TICK, "law.zeta")[0], span(TICK, "law")[0]


def _law(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera, project_force: bool, zeta: np.ndarray | None) -> LawOutput:
    tick = np.concatenate((meas.record, ref.record, _TICK_REST))
    if zeta is not None:
        tick[_ZETA] = _vector("zeta", zeta, 3)
    kn.law(terms.J, terms.M, terms.C, terms.dJ, terms.g, terms.x, meas.q, meas.dq, tick,
           gains.packed.buf, camera.packed, project_force)
    return LawOutput(tick[_TERMS], terms, camera)


def hvfc(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera, *, zeta: np.ndarray | None = None) -> LawOutput:
    """The paper's HVFC: force error projected on the line of sight zeta.

    `zeta`: the caller's `line_of_sight(camera, meas.p, ref.p_d)`, if it has it already.
    """
    return _law(terms, meas, ref, gains, camera, True, zeta)


def pvfc(terms: DynamicsTerms, meas: Measurements, ref: References, gains: Gains,
         camera: PinholeCamera, *, zeta: np.ndarray | None = None) -> LawOutput:
    """The Case 1 baseline: the same law with the force error not projected."""
    return _law(terms, meas, ref, gains, camera, False, zeta)


LAWS = {"hvfc": hvfc, "pvfc": pvfc}  # the paper's two (the extended law: extended.py)


def desired_force(F_e: np.ndarray, zeta: np.ndarray, f_d: float,
                  direction: np.ndarray | None = None, blend_N: float = 1.0) -> np.ndarray:
    """F_d of Remark 2: f_d along the measured force F_e / ||F_e||.

    Before contact the measured direction is undefined; below `blend_N` it blends into
    zeta (along the line of sight, away from the camera). A fixed world `direction`
    (unit vector) overrides the measurement.
    """
    F_d = np.empty(3)
    kn.desired_force(_vector("F_e", F_e, 3), _vector("zeta", zeta, 3), float(f_d),
                    _NO_ZETA if direction is None else _vector("direction", direction, 3),
                    float(blend_N), F_d)
    return F_d


class TorqueGuard:
    """After the law: the Panda's torque limits, its torque-rate limit, and a NaN guard.

    A non-finite command is never sent: the last safe torque is held and reported.
    tau = min(max(tau_cmd, lo), hi), lo = max(last - rate dt, -limit),
    hi = min(last + rate dt, limit), per joint (`kernels.guard`).
    """

    def __init__(self, limits: np.ndarray, rate_limit: float, dt: float,
                 initial: np.ndarray) -> None:
        self.limits = np.asarray(limits, float)
        self.max_delta = float(rate_limit * dt)
        self.last = np.clip(np.asarray(initial, float), -self.limits, self.limits)
        self.rejected = 0  # non-finite commands so far

    def __call__(self, tau_cmd: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to apply, whether the command was refused as non-finite)."""
        tau = np.empty(len(self.limits))
        refused = kn.guard(_vector("tau_cmd", tau_cmd, len(self.limits)), self.last,
                          self.limits, self.max_delta, tau)
        if refused:
            self.rejected += 1
        return tau, refused
