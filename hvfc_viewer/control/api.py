"""Bring your own law: the public controller interface.

A law is a class with a `name` and a `compute(u)` that returns the joint torque for one
tick (1 kHz). Everything around it stays the rig's: the Panda, camera, contact, the force
reference (F_d, shaped for a gentle touch), the safety layer and the torque guard after
it, the metrics, the page, records, experiments and sweeps.

    from hvfc_viewer.control.api import Law, LawResult

    class JointDamping(Law):
        name = "damping"

        def compute(self, u):
            return u.g + u.C @ u.dq - 2.0 * u.dq    # gravity, Coriolis, joint damping

Run it with `hvfc run default --law mypackage.mymodule:JointDamping`, with
`[controller] law = "mypackage.mymodule:JointDamping"` in a scenario, or register it under
the entry point group `hvfc_viewer.laws` (name = "package.module:Class") so that it
appears by its name in the page's law dropdown too. An exception raised in `compute` is a
safe stop showing its last line; the loop runs on.

`u` (`LawInputs`) holds, in SI units and the world frame {B}, refreshed every tick:
t, dt [s]; q [rad], dq [rad/s] (7,); M (7, 7), C (7, 7) (C dq the Coriolis torque), g (7,)
the model terms; J, dJ (3, 7) the tool tip's translational Jacobian and its derivative;
x [m] (3,) the tip; p [px] (2,) the marker's pixel as the camera last saw it (p_d until
it is first seen), `seen` whether the latest frame shows it, w [0..1] the vision weight
(fades to 0 while the marker is lost); p_d [px] (2,) the target and dp_d [px/s] its image
velocity; F_e [N] (3,) the force the tool applies to the environment, F_d [N] (3,) the
desired force (Remark 2, shaped), f_ref [N] its magnitude; tau_e [N m] (7,) the external
torque acting on the robot; zeta (3,) the line of sight through (p + p_d)/2 (Property 1);
q_d [rad] (7,) the nullspace rest posture; `gains` (K_s, K_v, K_I, k_f, B_d, K_d) and
`camera` (K, R = K cR_b, t = K ct_b, `project`, `ray`, ...). The arrays are views the loop
rewrites each tick: copy what you keep.

`control/reference.py` is the paper's law written against these names.
"""

from __future__ import annotations

import abc
import importlib
import importlib.metadata
import importlib.util
import os
import pathlib
import sys
from dataclasses import dataclass, field

import numpy as np

from .records import LAW_INPUTS, NQ, Packed

ENTRY_POINT_GROUP = "hvfc_viewer.laws"

_ARRAYS = tuple(n for n in LAW_INPUTS.names if LAW_INPUTS.fields[n][0].shape)
_SCALARS = tuple(n for n in LAW_INPUTS.names if not LAW_INPUTS.fields[n][0].shape)


class LawInputs:
    """What a law reads each tick (see the module's docstring): attributes that are views
    of one `LAW_INPUTS` record, plus `gains` and `camera`."""

    __slots__ = ("record", "gains", "camera", "_scalars", *LAW_INPUTS.names)

    def __init__(self, gains, camera, record: Packed | None = None) -> None:
        self.record = record if record is not None else Packed(LAW_INPUTS)
        self.gains, self.camera = gains, camera
        for name in _ARRAYS:  # views: the loop writes into them in place
            setattr(self, name, self.record.fields[name])
        # the scalars' places in the flat buffer, read by index (a record's attribute
        # access costs microseconds each)
        self._scalars = tuple((name, LAW_INPUTS.fields[name][1] // 8) for name in _SCALARS)
        self.refresh()

    def refresh(self) -> None:
        """Read the scalar fields again (the arrays are views, always current)."""
        buf = self.record.buf
        for name, index in self._scalars:
            setattr(self, name, float(buf[index]))
        self.seen = bool(self.seen)


@dataclass
class LawResult:
    """A law's torque [N m] (7,) (the full tau_c of eq. 8, gravity included) and, if it
    likes, named scalar terms the page plots and the log records. `F_net` [N] (3,), the
    designed part of its Cartesian force, lets the force-bound reflex pull back exactly;
    without it the reflex uses Lambda J M^-1 (tau - C dq - g)."""

    tau: np.ndarray
    terms: dict[str, float] = field(default_factory=dict)
    F_net: np.ndarray | None = None


class Law(abc.ABC):
    """A controller: `compute(u)` -> tau (7,) or a `LawResult`. `reset()` runs when the run
    starts and at every reset of the page."""

    name: str = ""

    def reset(self) -> None:  # noqa: B027 (optional: a stateless law has nothing to reset)
        """Forget any state kept between ticks."""

    @abc.abstractmethod
    def compute(self, u: LawInputs) -> np.ndarray | LawResult:
        """The joint torque for this tick."""


class LawError(ValueError):
    """A law name that does not resolve to a law (the message says why)."""


def check_result(result, law_name: str) -> LawResult:
    """A law's return value as a LawResult with a finite (7,) torque, or LawError naming
    the law and what is wrong."""
    if not isinstance(result, LawResult):
        result = LawResult(result)
    tau = np.asarray(result.tau, dtype=float)
    if tau.shape != (NQ,):
        raise LawError(f"law {law_name}: compute() returned a torque of shape {tau.shape}, "
                       f"expected ({NQ},)")
    result.tau = tau
    if result.F_net is not None:
        F_net = np.asarray(result.F_net, dtype=float)
        if F_net.shape != (3,):
            raise LawError(f"law {law_name}: F_net has shape {F_net.shape}, expected (3,)")
        result.F_net = F_net
    return result


def entry_point_laws() -> dict[str, str]:
    """The laws other installed packages register (entry point group `hvfc_viewer.laws`):
    their names -> "package.module:Class"."""
    return {ep.name: ep.value
            for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def load_law_class(spec: str) -> type[Law]:
    """The Law subclass that "package.module:Class" or "path/to/file.py:Class" names;
    LawError saying why not."""
    module_name, sep, class_name = spec.rpartition(":")
    if not sep or not module_name or not class_name:
        raise LawError(f"law {spec!r}: expected a built-in name or 'package.module:Class'")
    try:
        module = _import(module_name)
    except LawError:
        raise
    except Exception as exc:  # an error of the user's module, with its reason
        raise LawError(f"law {spec!r}: cannot import {module_name} "
                       f"({type(exc).__name__}: {exc})") from None
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, Law)):
        raise LawError(f"law {spec!r}: {module_name} has no Law subclass {class_name}")
    if cls.__abstractmethods__:
        raise LawError(f"law {spec!r}: {class_name} does not define "
                       f"{', '.join(sorted(cls.__abstractmethods__))}")
    return cls


def _import(module_name: str):
    """A module by its dotted name (found from the working folder too), or a .py file."""
    if module_name.endswith(".py"):
        path = pathlib.Path(module_name)
        if not path.is_file():
            raise LawError(f"law file {module_name}: no such file")
        name = f"hvfc_viewer_user_law_{path.stem}"
        if name not in sys.modules:
            spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
        return sys.modules[name]
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.append(os.getcwd())  # as `python -m` would find it
    return importlib.import_module(module_name)
