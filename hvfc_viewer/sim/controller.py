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
from ..control.compiled import controller_step, finish_law, prepare_law, simulated_step
from ..control.law import TorqueGuard
from ..control.laws import BUILTIN_LAWS, resolve_law
from ..control.records import CONTROLLER, Packed
from ..control.safety import stop_law_error, stop_unstable
from ..rig.camera import PinholeCamera
from ..rig.robot import TORQUE_LIMITS, TORQUE_RATE_LIMIT, DynamicsTerms, PandaModel
from .log import LOG_COLUMNS
from .scenario import Scenario, force_set_point

CONTACT_RELEASE = 0.05  # [s] without contact before the force reference returns to the approach
DIRECTION_BLEND = 1.0  # [N] below it F_d's direction blends from the measured force into zeta
SOFT_TOUCH = 0.5  # a touch pressing along zeta by this share of the approach force, the tip
SOFT_TOUCH_S = 0.02  # stalled, for this long [s], is contact (kernels.force_reference)
TAU = LOG_COLUMNS["tau"]  # the torque sent, in the log row the step writes
Note = Callable[..., None]  # note(kind, **data): an event for the record


class Controller:
    """The law, its gains and references, the safety layer and the guard (one job: the
    torque of each tick)."""

    def __init__(self, scenario: Scenario, model: PandaModel, camera: PinholeCamera,
                 dt: float, note: Note, law: str | None = None) -> None:
        self.scenario, self.model, self.camera, self.dt = scenario, model, camera, dt
        self._note: Note = lambda kind, **data: None  # the start is noted by the loop
        # the compiled step's records in one buffer: the tick it is given, its parameters,
        # its state (each a Packed view of its part)
        self._records = Packed(CONTROLLER)
        self._tick, self._params, self._state = (self._records.part(name)
                                                 for name in ("tick", "params", "state"))
        self._params.part("camera").buf[:] = camera.packed
        self._set_force_params(scenario.force)
        self._params.part("safety").buf[:] = scenario.safety.packed(
            model.q_lower, model.q_upper, dt, scenario.hold_stiffness).buf
        self._tick.at("refs.q_d")[:] = scenario.q_d
        self.q_d = self._tick.at("refs.q_d")  # [rad] the nullspace rest posture
        self._views()
        self._stops_before = 0
        self.law_error: str | None = None  # the last exception a user's law raised
        self.robot_error: str | None = None  # a real robot's error that stopped it
        self._user_law: Law | None = None
        self.gains = scenario.gains
        self.law_name = law or scenario.law
        self._note = note

    def _set_force_params(self, fc) -> None:
        """The force reference's parameters (a scenario's `[force]`, and the module's)."""
        f = self._params.part("force").fields
        f.f_d, f.threshold, f.approach_speed, f.ramp = (fc.f_d, fc.contact_threshold,
                                                        fc.approach_speed, fc.ramp)
        f.dt, f.release, f.blend = self.dt, CONTACT_RELEASE, DIRECTION_BLEND
        f.along_control = 1.0 if fc.direction == "control" else 0.0
        f.direction = np.nan if fc.direction in (None, "control") else fc.direction
        f.touch, f.touch_s = SOFT_TOUCH, SOFT_TOUCH_S

    def _views(self) -> None:
        """Plain array views of the fields a tick's Python reads or writes (quicker than
        the records' `fields`)."""
        tick, state, params = self._tick, self._state, self._params
        self._inputs_views = tuple(tick.at(name) for name in (
            "meas.p", "meas.F_e", "meas.tau_e", "refs.p_d", "refs.dp_d"))
        self._seen = tick.at("meas.seen")
        self._axis, self._J_w = tick.at("tool.axis"), tick.at("tool.J_w")
        self._f_d = params.at("force.f_d")
        self._stop, self._reason = state.at("safety.stop"), state.at("safety.reason")
        self._stops = state.at("safety.stops")
        self._contact = state.at("controller.contact")
        self._written: tuple = (None, None, None)  # p, p_d, dp_d as last written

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
        self._params.fields.law = max(self._law_id, 0)
        self._user_law: Law | None = None if self._law_id >= 0 else law()
        if self._user_law is not None:
            self._inputs = u = LawInputs(self.gains, self.camera)
            m, r = self._tick.fields.meas, self._tick.fields.refs
            # the inputs the tick record holds, as pairs of views (copied each tick; a
            # record's attribute costs microseconds, a view's copy a fraction of one)
            self._from_tick = ((u.p, m.p), (u.p_d, r.p_d), (u.dp_d, r.dp_d), (u.F_e, m.F_e),
                               (u.tau_e, m.tau_e), (u.q_d, r.q_d))
            index = dict(u._scalars)
            self._scalar_t, self._scalar_dt = index["t"], index["dt"]
            self._scalar_seen = index["seen"]
            self._law_tau, self._law_F_net = self._tick.fields.law.tau, self._tick.fields.law.F_net
            meas = self._tick.part("meas")
            self._seen = meas.buf[meas.dtype.fields["seen"][1] // 8:][:1]  # a view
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
        self._params.part("gains").buf[:] = gains.packed.buf
        if self._user_law is not None:
            self._inputs.gains = gains
        self._note("gains", **gains.as_dict())

    @property
    def f_d(self) -> float:
        """[N] the force set point (the shaped reference rises to it after contact)."""
        return float(self._f_d)

    @f_d.setter
    def f_d(self, value: float) -> None:
        value = force_set_point("f_d", value)  # the range of the scenario's force.f_d
        self.scenario.safety.check_set_point(value)
        self._f_d[()] = value
        self._note("f_d", f_d=value)

    # -- the safety layer's state ----------------------------------------------------------
    @property
    def force_bound(self) -> float:
        """[N] the safety layer's force bound (safety.max_force_N, or 3 f_d)."""
        return self.scenario.safety.force_bound(self.f_d)

    @property
    def stopped(self) -> bool:
        """A safe stop is latched (cleared by `reset`)."""
        return bool(self._stop)

    @property
    def safety_reason(self) -> str:
        if self.robot_error is not None:
            return f"robot stopped: {self.robot_error}"
        reason = lay.REASONS[int(self._reason)]
        if self._reason == lay.REASON_LAW_ERROR and self.law_error:
            return f"{reason}: {self.law_error}"
        return reason

    @property
    def safety_stops(self) -> int:
        """Safe stops since the loop was made (a reset clears the stop, not the count)."""
        return int(self._stops_before + self._stops)

    @property
    def in_contact(self) -> bool:
        """The force reference's view of the contact."""
        return bool(self._contact)

    def stop_unstable(self) -> bool:
        """Latch the safe stop "simulation unstable" (once); whether it was latched now."""
        if self._reason == lay.REASON_UNSTABLE:
            return False
        stop_unstable(self._state.fields.safety)
        return True

    def stop_robot(self, error: str) -> bool:
        """Latch the safe stop "robot stopped: `error`" (a real robot's own error or lost
        connection, a stalled loop: sim/real_rig.py), once; whether it was latched now."""
        if self.robot_error is not None:
            return False
        self.robot_error = error
        if not self._stop:  # (a stop latched before keeps its count)
            self._stop[()], self._stops[()] = 1.0, self._stops + 1.0
        return True

    # -- the run -------------------------------------------------------------------------
    def reset(self, start: DynamicsTerms, axis0: np.ndarray) -> None:
        """Back to the start: the state at rest at the start posture `start`, the tool's
        axis `axis0` (the extended law holds it)."""
        params, state = self._params, self._state
        params.part("extended").buf[:] = self.scenario.extended.packed(axis0, self.dt).buf
        guard = TorqueGuard(TORQUE_LIMITS, TORQUE_RATE_LIMIT, self.dt, start.g)
        params.fields.limits, params.fields.max_delta = guard.limits, guard.max_delta
        self._stops_before += int(self._stops)
        state.buf[:] = 0.0  # at rest: no contact, no reflex, no stop; the vision weight 0
        state.fields.controller.hold = start.x  # hold the start until seen
        state.fields.last = guard.last
        guard.last = state.at("last")  # the guard's last torque is the step's state
        self.guard = guard
        self.law_error = self.robot_error = None
        if self._user_law is not None:
            self._user_law.reset()

    def save_state(self) -> np.ndarray:
        """A copy of the state a tick reads and writes (a study that replays ticks)."""
        return self._state.buf.copy()

    def restore_state(self, saved: np.ndarray) -> None:
        self._state.buf[:] = saved

    def first_sight(self) -> None:
        """The marker seen for the first time: servoing starts at once (w = 1)."""
        self._state.fields.controller.w = 1.0

    def use_plant_sensors(self, force_adr: int, acc_adr: int, hand_mass: float) -> None:
        """The simulated plant's wrist sensor (its force and accelerometer addresses in
        MjData's sensordata, the hand's mass [kg]), for `step_simulated`."""
        f = self._params.part("plant").fields
        f.force_adr, f.acc_adr, f.hand_mass = force_adr, acc_adr, hand_mass

    @property
    def tau_e_input(self) -> np.ndarray:
        """The tick's tau_e [N m] (a view of the TICK record), for `step_simulated`'s
        caller to write the plant's exact tau_e into."""
        return self._inputs_views[2]

    def step_simulated(self, terms: DynamicsTerms, q, dq, p, seen: bool, p_d, dp_d,
                       sensors: tuple[np.ndarray, np.ndarray], row: np.ndarray) -> np.ndarray:
        """`step` for a built-in law on the simulated plant with ideal sensors, in one
        compiled call (`control.compiled.simulated_step`): F_e read off the plant's wrist
        sensor (`sensors`: MjData's sensordata and the sensor frame's rotation), tau_e as
        written into `tau_e_input`, the row's truth columns written too."""
        # p, p_d, dp_d are written only when they are other arrays than the tick before's:
        # the loop's pixels are replaced when they change, never changed in place (a fixed
        # target's p_d and the latest detection stay the same arrays for many ticks)
        v_p, _, _, v_p_d, v_dp_d = self._inputs_views
        last_p, last_p_d, last_dp_d = self._written
        if p is not last_p:
            v_p[:] = p
        if p_d is not last_p_d:
            v_p_d[:] = p_d
        if dp_d is not last_dp_d:
            v_dp_d[:] = dp_d
        self._written = (p, p_d, dp_d)
        self._seen[()] = seen
        if self._law_id == lay.LAW_EXTENDED:
            self._axis[:], self._J_w[:] = self.model.tool_axis_terms()
        sensordata, ft_xmat = sensors
        if simulated_step(terms.J, terms.M, terms.C, terms.dJ, terms.g, terms.x, q, dq,
                          sensordata, ft_xmat, self._records.buf, row):
            self.guard.rejected += 1
        return row[TAU]

    def _write_tick(self, p, seen: bool, F_e, tau_e, p_d, dp_d) -> None:
        """The tick's measurements and references into the step's TICK record."""
        self._written = (None, None, None)  # (`step_simulated`'s: written anew there)
        v_p, v_F_e, v_tau_e, v_p_d, v_dp_d = self._inputs_views
        v_p[:], v_F_e[:], v_tau_e[:], v_p_d[:], v_dp_d[:] = p, F_e, tau_e, p_d, dp_d
        self._seen[()] = seen
        if self._law_id == lay.LAW_EXTENDED:
            self._axis[:], self._J_w[:] = self.model.tool_axis_terms()

    def step(self, t: float, terms: DynamicsTerms, q, dq, p, seen: bool, F_e, tau_e, p_d,
             dp_d, row: np.ndarray) -> np.ndarray:
        """The torque to send for this tick (a view of the log row's `tau`); writes the
        controller's fields of the row (records.LOG_ROW)."""
        self._write_tick(p, seen, F_e, tau_e, p_d, dp_d)
        if self._user_law is None:
            refused = controller_step(terms.J, terms.M, terms.C, terms.dJ, terms.g, terms.x,
                                      q, dq, self._tick.buf, self._params.buf,
                                      self._state.buf, row)
        else:
            refused = self._user_step(t, terms, q, dq, row)
        if refused:
            self.guard.rejected += 1
        return row[TAU]

    def _user_step(self, t, terms, q, dq, row) -> bool:
        """A user's law between the compiled references and the compiled safety layer."""
        u, tick = self._inputs, self._tick
        rec = u.record.buf
        rec[self._scalar_t], rec[self._scalar_dt] = t, self.dt
        rec[self._scalar_seen] = self._seen[0]
        for view, value in ((u.q, q), (u.dq, dq), (u.M, terms.M), (u.C, terms.C),
                            (u.g, terms.g), (u.J, terms.J), (u.dJ, terms.dJ), (u.x, terms.x),
                            *self._from_tick):
            view[...] = value
        prepare_law(terms.J, terms.x, dq, tick.buf, self._params.buf, self._state.buf, rec)
        u.refresh()
        tau, F_net = self._law_tau, self._law_F_net  # views of the tick's law terms
        tau[:], F_net[:] = 0.0, np.nan
        if not self.stopped:
            try:
                result = check_result(self._user_law.compute(u), self._law_name)
                tau[:] = result.tau
                if result.F_net is not None:
                    F_net[:] = result.F_net
            except Exception as exc:  # a user's law must not stop the loop: a safe stop
                last = (str(exc).strip().splitlines() or [""])[-1]
                self.law_error = f"{type(exc).__name__}: {last}" if last else type(exc).__name__
                tau[:] = 0.0
                stop_law_error(self._state.fields.safety)
        return finish_law(terms.J, terms.M, terms.C, terms.g, terms.x, q, dq, tick.buf,
                          self._params.buf, self._state.buf, row)
