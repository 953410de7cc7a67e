"""The loop's controller: the law with its parameters and state, the force reference, the
safety layer and the torque guard, from one tick's inputs to the torque sent.

A built-in law (`hvfc`, `pvfc`, `extended`) runs in one compiled call per tick
(`control.step.controller_step`). A user's law (`control.api.Law`, a Python class) runs
between two compiled calls that surround it with the same references and the same safety
layer (`control.step.prepare_law`, `finish_law`); an exception it raises is a safe stop
that names the exception, and the loop runs on.

Every setter raises ValueError naming what is wrong, so that a bad command from another
thread is recorded and the loop runs on (`RealtimeRunner.submit`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..control import layout as lay
from ..control.api import Law, LawInputs, check_result
from ..control.law import TorqueGuard
from ..control.laws import BUILTIN_LAWS, resolve_law
from ..control.safety import stop_unstable
from ..control.step import controller_step, finish_law, prepare_law
from ..rig.camera import PinholeCamera
from ..rig.robot import TORQUE_LIMITS, TORQUE_RATE_LIMIT, DynamicsTerms, PandaModel
from .log import LOG_COLUMNS
from .scenario import Scenario, force_set_point

CONTACT_RELEASE = 0.05  # [s] without contact before the force reference returns to the approach
DIRECTION_BLEND = 1.0  # [N] below it F_d's direction blends from the measured force into zeta
SOFT_TOUCH = 0.5  # a touch pressing along zeta by this share of the approach force, the tip
SOFT_TOUCH_S = 0.02  # stalled, for this long [s], is contact (kernels.force_reference)
# The fields the compiled step writes into the log row, in its order (layout.R_*)
STEP_FIELDS = ("q", "dq", "p_d", "F_e", "F_d", "tau_e", "tau_cmd", "tau", "zeta", "V",
               "f_d_ref", "tau_h", "w", "safety")
Note = Callable[..., None]  # note(kind, **data): an event for the record


class Controller:
    """The law, its gains and references, the safety layer and the guard (one job: the
    torque of each tick)."""

    def __init__(self, scenario: Scenario, model: PandaModel, camera: PinholeCamera,
                 dt: float, note: Note, law: str | None = None) -> None:
        self.scenario, self.model, self.camera, self.dt = scenario, model, camera, dt
        self._note: Note = lambda kind, **data: None  # the start is noted by the loop
        self.q_d = np.array(scenario.q_d, float)
        fc = scenario.force
        self._fparams = np.full(lay.F_SIZE, np.nan)
        self._fparams[:lay.F_DIR] = (fc.f_d, fc.contact_threshold, fc.approach_speed, fc.ramp,
                                     dt, CONTACT_RELEASE, DIRECTION_BLEND)
        if fc.direction is not None:
            self._fparams[lay.F_DIR:lay.F_DIR + 3] = fc.direction
        self._fparams[lay.F_TOUCH], self._fparams[lay.F_TOUCH_S] = SOFT_TOUCH, SOFT_TOUCH_S
        self._sparams = scenario.safety.packed(model.q_lower, model.q_upper, dt,
                                               scenario.hold_stiffness)
        self._no_axis = (np.zeros(3), np.zeros((3, 7)))  # (axis, J_w), for the paper's laws
        self._cols = np.array([LOG_COLUMNS[k].start for k in STEP_FIELDS], np.int64)
        self._law_out = np.zeros(lay.O_SIZE)
        self._stops_before = 0
        self._zstate = np.zeros(lay.Z_SIZE)
        self.law_error: str | None = None  # the last exception a user's law raised
        self._user_law: Law | None = None
        self.gains = scenario.gains
        self.law_name = law or scenario.law
        self._note = note

    # -- settings ------------------------------------------------------------------------
    @property
    def law_name(self) -> str:
        """A built-in law ("hvfc", "pvfc", "extended"), or a user's law by its name."""
        return self._law_name

    @law_name.setter
    def law_name(self, name: str) -> None:
        law = resolve_law(name)  # LawError (a ValueError) naming what is wrong
        self._law_name = name
        self._law_id = BUILTIN_LAWS.get(name, -1)
        self._user_law: Law | None = None if self._law_id >= 0 else law()
        if self._user_law is not None:
            self._inputs = LawInputs(self.gains, self.camera)
        self._note("law", law=name)

    @property
    def compiled(self) -> bool:
        """The law runs in one compiled call (a built-in law)."""
        return self._law_id >= 0

    @property
    def uses_tool_axis(self) -> bool:
        return self._law_id == lay.LAW_EXTENDED

    @property
    def gains(self):
        return self._gains

    @gains.setter
    def gains(self, gains) -> None:
        from ..control.law import Gains

        if not isinstance(gains, Gains):
            raise ValueError(f"gains: expected Gains, got {type(gains).__name__}")
        self._gains = gains
        if self._user_law is not None:
            self._inputs.gains = gains
        self._note("gains", **gains.as_dict())

    @property
    def f_d(self) -> float:
        """[N] the force set point (the shaped reference rises to it after contact)."""
        return float(self._fparams[lay.F_FD])

    @f_d.setter
    def f_d(self, value: float) -> None:
        value = force_set_point("f_d", value)  # the range of the scenario's force.f_d
        self.scenario.safety.check_set_point(value)
        self._fparams[lay.F_FD] = value
        self._note("f_d", f_d=value)

    # -- the safety layer's state ----------------------------------------------------------
    @property
    def force_bound(self) -> float:
        """[N] the safety layer's force bound (safety.max_force_N, or 3 f_d)."""
        return self.scenario.safety.force_bound(self.f_d)

    @property
    def stopped(self) -> bool:
        """A safe stop is latched (cleared by `reset`)."""
        return bool(self._zstate[lay.Z_STOP])

    @property
    def safety_reason(self) -> str:
        reason = lay.REASONS[int(self._zstate[lay.Z_REASON])]
        if self._zstate[lay.Z_REASON] == lay.REASON_LAW_ERROR and self.law_error:
            return f"{reason}: {self.law_error}"
        return reason

    @property
    def safety_stops(self) -> int:
        """Safe stops since the loop was made (a reset clears the stop, not the count)."""
        return int(self._stops_before + self._zstate[lay.Z_STOPS])

    @property
    def in_contact(self) -> bool:
        """The force reference's view of the contact."""
        return bool(self._fstate[lay.S_CONTACT])

    def stop_unstable(self) -> bool:
        """Latch the safe stop "simulation unstable" (once); whether it was latched now."""
        if self._zstate[lay.Z_REASON] == lay.REASON_UNSTABLE:
            return False
        stop_unstable(self._zstate)
        return True

    # -- the run -------------------------------------------------------------------------
    def reset(self, start: DynamicsTerms, axis0: np.ndarray) -> None:
        """Back to the start: the state at rest at the start posture `start`, the tool's
        axis `axis0` (the extended law holds it)."""
        self._xparams = self.scenario.extended.packed(axis0, self.dt)
        self.guard = TorqueGuard(TORQUE_LIMITS, TORQUE_RATE_LIMIT, self.dt, start.g)
        self._fstate = np.zeros(lay.S_SIZE)  # contact, shaped f_d, reflex, vision weight
        self._fstate[lay.S_HOLD:lay.S_HOLD + 3] = start.x  # hold the start until seen
        self._stops_before += int(self._zstate[lay.Z_STOPS])
        self._zstate = np.zeros(lay.Z_SIZE)
        self.law_error = None
        if self._user_law is not None:
            self._user_law.reset()

    def save_state(self) -> tuple:
        """Copies of the state a tick reads and writes (a study that replays ticks)."""
        return self._fstate.copy(), self._zstate.copy(), self.guard.last.copy()

    def restore_state(self, saved: tuple) -> None:
        self._fstate[:], self._zstate[:], self.guard.last[:] = saved

    def first_sight(self) -> None:
        """The marker seen for the first time: servoing starts at once (w = 1)."""
        self._fstate[lay.S_W] = 1.0

    def step(self, t: float, terms: DynamicsTerms, q, dq, p, seen: bool, F_e, tau_e, p_d,
             dp_d, row: np.ndarray) -> np.ndarray:
        """The torque to send for this tick (a view of the log row's `tau`); writes the
        law's fields of the row (STEP_FIELDS)."""
        axis, Jw = self.model.tool_axis_terms() if self.uses_tool_axis else self._no_axis
        guard = self.guard
        if self._user_law is None:
            refused = controller_step(
                terms.J, terms.M, terms.C, terms.dJ, terms.g, terms.x, Jw, axis, q, dq, p,
                seen, F_e, tau_e, p_d, dp_d, self.q_d, self._gains.packed, self.camera.packed,
                self._law_id, self._xparams, self._fparams, self._fstate, self._sparams,
                self._zstate, guard.last, guard.limits, guard.max_delta, self._law_out, row,
                self._cols)
        else:
            refused = self._user_step(t, terms, q, dq, p, seen, F_e, tau_e, p_d, dp_d, row)
        if refused:
            guard.rejected += 1
        return row[self._cols[lay.R_TAU]:self._cols[lay.R_TAU] + 7]

    def _user_step(self, t, terms, q, dq, p, seen, F_e, tau_e, p_d, dp_d, row) -> bool:
        """A user's law between the compiled references and the compiled safety layer."""
        u = self._inputs
        f, rec = u.record.fields, u.record.buf
        f.t, f.dt, f.seen = t, self.dt, float(seen)
        f.q, f.dq, f.M, f.C, f.g, f.J, f.dJ, f.x = (q, dq, terms.M, terms.C, terms.g, terms.J,
                                                    terms.dJ, terms.x)
        f.p, f.p_d, f.dp_d, f.F_e, f.tau_e, f.q_d = p, p_d, dp_d, F_e, tau_e, self.q_d
        prepare_law(terms.J, q, dq, p, seen, F_e, p_d, self.camera.packed, self._gains.packed,
                    self._fparams, self._fstate, self._sparams, self._law_out, rec)
        u.refresh()
        tau_law, F_net, failed = np.zeros(7), np.full(3, np.nan), False
        if not self.stopped:
            try:
                result = check_result(self._user_law.compute(u), self._law_name)
                tau_law[:] = result.tau
                if result.F_net is not None:
                    F_net[:] = result.F_net
            except Exception as exc:  # a user's law must not stop the loop: a safe stop
                failed = True
                last = (str(exc).strip().splitlines() or [""])[-1]
                self.law_error = f"{type(exc).__name__}: {last}" if last else type(exc).__name__
        guard = self.guard
        return finish_law(terms.J, terms.M, terms.C, terms.g, q, dq, F_e, tau_e, tau_law,
                          F_net, failed, self._fparams, self._fstate, self._sparams,
                          self._zstate, guard.last, guard.limits, guard.max_delta,
                          self._law_out, rec, row, self._cols)
