"""The control loop: one tick at 1 kHz, from its parts.

    robot.read() --q, dq--> model (Pinocchio: M, C, g, J, Jdot, x)
    robot.read() --F/T, tau_e--, camera --> sensing (sensor models, vision) --> F_e, tau_e, p
    references (the target p_d, dp_d) + the above --> controller (law, safety, guard) --> tau
    tau --> robot.write(); the tick's row --> the run's log (events, frames: `events.RunLog`)
    (the MuJoCo plant, ideal sensors, a built-in law: the plant's wrist sensor read in the
    law's one compiled call, `_tick_simulated`; the same log)

The robot (rig/device.py `Robot`) is the MuJoCo plant (`SimRobot`, the default) or a real
Franka (`robot="franka://HOST"`); nothing above it knows which. On a real robot the plant
follows it (`real_rig.RealRig`: the page draws it, the virtual camera sees it), the log's
truth columns are NaN, and a robot error (a reflex, a lost connection) is a safe stop
naming it (`robot_error`): the robot is left alone until `reset` recovers it.

The loop owns the plant and its parts (`Loop.from_scenario` builds them); other threads
talk to it through `submit(command)`: a command is a function of the loop, applied at the
start of the next tick. `snapshot()` returns an immutable summary of the last tick.

Choices the paper leaves open (docs, "Conventions and choices"): the force reference is
shaped for a gentle touch (`control.kernels.force_reference`); while the marker is lost the
vision terms fade out and the tip's place is held (`control.step`); the safety layer acts
after the law (`control.safety`).
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable

import numpy as np

from ..rig.camera import PinholeCamera
from ..rig.device import DeviceError, Robot
from ..rig.plant import Plant
from ..rig.reach import TargetAdmission
from ..rig.robot import PandaModel
from ..rig.sim_robot import SimRobot
from .backends import build_loop
from .controller import Controller
from .events import RunLog, TickTimes
from .faults import surface_velocity
from .log import ROW_WIDTH, column
from .loop_summary import ellipse_dict, meta_of, snapshot_of
from .real_rig import RealRig
from .scenario import Scenario
from .sensing import READOUTS, VISION_MODES, WINDOW_PX, Sensing
from .snapshot import Snapshot

__all__ = ["READOUTS", "VISION_MODES", "WINDOW_PX", "Loop"]

Command = Callable[["Loop"], None]
_STILL = np.zeros(2)  # [px/s] a fixed target's velocity
(_T, _P_MEAS, _P_TRUE, _F_E_TRUE, _TAU_E_TRUE, _CONTACT, _SURFACE, _LINK_CONTACT) = (
    column(k) for k in ("t", "p_meas", "p_true", "F_e_true", "tau_e_true", "contact",
                        "surface_offset", "link_contact"))


def _controller_setting(name: str) -> property:
    """The loop's face of the controller's setting `name`: read and set on the controller."""
    return property(lambda self: getattr(self.controller, name),
                    lambda self, value: setattr(self.controller, name, value))


class Loop:
    """The tick, the references, and the command/snapshot pair, over its parts: the plant,
    the controller's model, the sensing, the controller, the run's log."""

    def __init__(self, scenario: Scenario, plant: Plant, model: PandaModel,
                 camera: PinholeCamera, admission: TargetAdmission, sensing: Sensing,
                 controller: Controller, runlog: RunLog, arm: Robot | None = None,
                 robot_url: str = "mujoco") -> None:
        """`arm`: the robot read and commanded (default: the plant's `SimRobot`), named by
        `robot_url` in the record. (`robot` is the controller's model.)"""
        self.scenario, self.plant, self.robot, self.camera = scenario, plant, model, camera
        self.admission, self.sensing, self.controller = admission, sensing, controller
        self.runlog, self.robot_url = runlog, robot_url
        self.arm: Robot = arm if arm is not None else SimRobot(plant)
        self.simulated = isinstance(self.arm, SimRobot)
        self.dry_run = bool(getattr(self.arm, "dry_run", False))
        self.dt = plant.dt if self.simulated else self.arm.dt
        self._row = np.full(ROW_WIDTH, np.nan)  # when there is no log
        self._commands: collections.deque[Command] = collections.deque()
        self.compute = TickTimes()  # [s] each tick's, from read() returning to write()
        self.robot_error: str | None = None  # the robot's error that stopped the loop
        self.rig = None if self.simulated else RealRig(
            self.arm, plant, model, camera, scenario.scene.q0,
            start=lambda q, dq: self._start(q, dq, note=True), stop=self._robot_stopped,
            safe_stop=self._safe_stop)
        arrays, layout = plant.wrist_sensor()
        self._sensors = arrays if self.simulated and sensing.ideal else None
        self._tau_e = controller.tau_e_input  # (a view: the plant's tau_e written into it)
        controller.use_plant_sensors(*layout)
        self.steps = 0
        self.reset(note=False)
        self._note_start()

    @classmethod
    def from_scenario(cls, scenario: Scenario, vision: str = "render", law: str | None = None,
                      plant: Plant | None = None, log: bool = True,
                      readout: str = "full", robot: str | Robot | None = None,
                      dry_run: bool = False) -> Loop:
        """The loop of `scenario` with its parts. `log`: from the start (a headless run),
        or only while recording (the page). `law`: the scenario's if None. `robot`: None
        the MuJoCo plant, "franka://HOST" (`dry_run`: never commanded), or a `Robot`."""
        return build_loop(cls, scenario, vision, law, plant, log, readout, robot, dry_run)

    def close(self) -> None:
        """Let go of the robot (a real one ends its motion), its sensors, the renderers."""
        if self.rig is not None:
            self.arm.close()
            self.sensing.sources.close()
        self.plant.close()

    # -- the parts' faces -----------------------------------------------------------------
    vision = property(lambda self: self.sensing.vision)
    readout = property(lambda self: self.sensing.readout)
    marker_lost_frames = property(lambda self: self.sensing.marker_lost_frames)
    marker_hidden = property(lambda self: self.sensing.marker_hidden)
    guard = property(lambda self: self.controller.guard)
    q_d = property(lambda self: self.controller.q_d)
    force_bound = property(lambda self: self.controller.force_bound)
    stopped = property(lambda self: self.controller.stopped)
    safety_reason = property(lambda self: self.controller.safety_reason)
    safety_stops = property(lambda self: self.controller.safety_stops)
    log = property(lambda self: self.runlog.log)
    events = property(lambda self: self.runlog.events)
    frames = property(lambda self: self.runlog.frames)
    recording = property(lambda self: self.runlog.recording)

    law_name = _controller_setting("law_name")
    gains = _controller_setting("gains")
    f_d = _controller_setting("f_d")

    def note(self, kind: str, **data) -> None:
        """An event for the record (kept only while logging)."""
        self.runlog.note(kind, **data)

    # -- commands ------------------------------------------------------------------------
    def submit(self, command: Command) -> None:
        """Queue `command(loop)` for the start of the next tick (thread-safe)."""
        self._commands.append(command)

    def apply_commands(self) -> None:
        """Apply the queued commands now (the tick does this first)."""
        while self._commands:
            self._commands.popleft()(self)

    def set_target_pixel(self, u: float, v: float) -> None:
        """A fixed target p_d = (u, v) [px] (leaves the ellipse)."""
        self.p_d_fixed = np.array([u, v], float)
        self.ellipse = None
        self.note("target", pixel=[float(u), float(v)])

    def set_ellipse(self, ellipse) -> None:
        """Follow an ellipse (a TargetConfig with ellipse_p1/p2), or None to hold its point."""
        if ellipse is None:
            if self.ellipse is not None:
                self.set_target_pixel(*self.target(self.plant.time))
            return
        self.ellipse = ellipse
        self.note("ellipse", **ellipse_dict(ellipse))

    def set_marker_hidden(self, hidden: bool) -> None:
        """Hide the marker from the camera until shown again (as `[[occlusion]]` does)."""
        if not isinstance(hidden, bool):
            raise ValueError(f"marker hidden: expected true or false, got {hidden!r}")
        self.sensing.marker_hidden = hidden
        self.note("occlusion", hidden=hidden)

    # -- recording (the page's record button; headless runs always log) --------------------
    def start_recording(self) -> None:
        """From the next tick, log every tick and keep the events and frames afresh."""
        self.runlog.start()
        self.sensing.frames = self.runlog.frames
        self._note_start()

    def stop_recording(self):
        """Stop logging; returns what was recorded (the log, the events, the frames)."""
        parts = self.runlog.stop()
        self.sensing.frames = None
        return parts

    def drain_recording(self):
        """The log rows (a copy), events and frames recorded since the last drain."""
        return self.runlog.drain()

    def _note_start(self) -> None:
        self.sensing.frames = self.runlog.frames if self.runlog.logging else None
        self.note("law", law=self.law_name)
        self.note("gains", **self.gains.as_dict())
        self.note("start", f_d=self.f_d, pixel=self.p_d_fixed.tolist(),
                  ellipse=None if self.ellipse is None else ellipse_dict(self.ellipse))

    # -- state ---------------------------------------------------------------------------
    def reset(self, note: bool = True) -> None:
        """Back to the scenario's start (plant, camera, sensors, references, guard, safety).
        A real robot: its error recovered first (DeviceError if it cannot be), then moved
        to the scenario's start posture by the next ticks (a dry run starts where it is)."""
        self.plant.reset()
        if self.rig is not None:
            if self.robot_error is not None:
                self.arm.recover()
                self.robot_error = None
            self.rig.reset()
        self._start(self.plant.data.qpos, self.plant.data.qvel, note)

    def _start(self, q: np.ndarray, dq: np.ndarray, note: bool) -> None:
        """The scenario's start at the posture (q, dq)."""
        start = self.robot.terms(q, dq)
        self.controller.reset(start, self.robot.tool_axis_terms()[0])
        self.sensing.reset()
        tgt = self.scenario.target
        start_pixel = self.camera.project(start.x)[:2]
        self.p_d_fixed = np.array(tgt.pixel if tgt.pixel is not None else start_pixel, float)
        self.ellipse = tgt if tgt.is_ellipse else None
        self._stopped_seen = False
        if note:
            self.note("reset")
        self.steps = 0
        self._tick_state = None
        self.runlog.restart()

    def target(self, t: float) -> np.ndarray:
        return self.ellipse.ellipse(t) if self.ellipse is not None else self.p_d_fixed

    def target_velocity(self, t: float) -> np.ndarray:
        """[px/s] dp_d/dt (0 for a fixed target)."""
        return self.ellipse.ellipse_velocity(t) if self.ellipse is not None else _STILL

    def _apply_disturbances(self, t: float) -> None:
        active = [d for d in self.scenario.disturbances if d.start <= t < d.stop]
        if active:
            d = active[-1]
            self.plant.set_disturbance(d.link_name, np.array(d.force_at(t)))
        elif self.scenario.disturbances:
            self.plant.set_disturbance(None)

    def _move_surface(self, t: float) -> None:
        v = surface_velocity(self.scenario.surface_motions, t)
        if v is not None:
            self.plant.set_surface_offset(self.plant.surface_offset() + v * self.dt)

    # -- a real robot's stop and pause ---------------------------------------------------
    def _robot_stopped(self, message: str) -> None:
        """The robot stopped (its error, a lost connection): a safe stop naming it; the
        loop leaves the robot alone until `reset`."""
        self.robot_error = message
        self._safe_stop(message)

    def _safe_stop(self, message: str) -> None:
        if self.controller.stop_robot(message):
            self._stopped_seen = True
            self.note("safe_stop", reason=self.safety_reason)

    @property
    def starting(self) -> bool:
        """A real robot is on its way to the scenario's start posture."""
        return self.rig is not None and self.rig.starting

    def hold_tick(self) -> None:
        """The page's pause on a real robot (it must hear from the loop every tick): read,
        followed, held (`Robot.hold`: gravity and joint damping), the law's state kept."""
        if self._commands:
            self.apply_commands()
        if self.robot_error is not None or self.rig is None:
            return
        try:
            self.rig.hold()
        except DeviceError as exc:
            self._robot_stopped(str(exc))

    # -- the tick ------------------------------------------------------------------------
    def tick(self) -> None:
        """One control period: the queued commands, read, sense, the law, write, the row."""
        if self._commands:
            self.apply_commands()
        if self.robot_error is not None:
            return  # stopped: nothing to command until reset
        plant, sc, controller, arm = self.plant, self.scenario, self.controller, self.arm
        if sc.disturbances or sc.surface_motions:  # (a simulated scene's only)
            t = float(plant.data.time)
            if sc.disturbances:
                self._apply_disturbances(t)
            if sc.surface_motions:
                self._move_surface(t)
        if self._sensors is not None and controller.compiled:
            self._tick_simulated(plant, controller)
            return
        try:
            state = arm.read()
        except DeviceError as exc:
            self._robot_stopped(str(exc))
            return
        compute = self.compute
        began, began_cpu = time.perf_counter(), compute.cpu_start()
        if self.rig is None:
            t = state.t
        else:
            t, moving = self.rig.before_law(state, self._row, self.dt)
            if t is None:
                self._tick_state = moving or self._tick_state
                return
        q, dq = state.q, state.dq
        terms = self.robot.terms(q, dq)
        F_true, F_e, tau_true, tau_e = self.sensing.forces(state, terms, dq,
                                                           controller.guard.last)
        p_true = self.camera.pixel(terms.x)  # the tool tip's true pixel
        frame, p_meas, seen, first = self.sensing.look(t, terms.x)
        if first:
            controller.first_sight()
        p_d = self.target(t)
        dp_d = self.target_velocity(t) if self.ellipse is not None else _STILL
        p_last = self.sensing.p_last
        p = p_last if p_last is not None else p_d  # no sight yet: no vision term

        log = self.runlog.log
        row = log.next_row() if log is not None else self._row
        tau = controller.step(t, terms, q, dq, p, seen, F_e, tau_e, p_d, dp_d, row)
        compute.add(time.perf_counter() - began, began_cpu)
        failed = self._write(tau)
        self._after_write(row)
        row[_T] = t
        row[_P_MEAS] = p_meas if p_meas is not None else np.nan
        row[_P_TRUE] = p_true
        row[_F_E_TRUE] = F_true
        row[_TAU_E_TRUE] = tau_true
        self._ticked(row, terms, frame, p_meas, failed)

    def _tick_simulated(self, plant: Plant, controller: Controller) -> None:
        """`tick` on the simulated plant with ideal sensors and a built-in law: F_e off the
        wrist sensor, the law, safety, guard and the row in one compiled call; tau_e, the
        camera, the step and the contact's truth around it (q a view: read before the step)."""
        data, sensing, compute = plant.data, self.sensing, self.compute
        t, q, dq = data.time, data.qpos, data.qvel.copy()
        began, began_cpu = time.perf_counter(), compute.cpu_start()
        terms = self.robot.terms(q, dq)
        plant.external_torque(out=self._tau_e)
        frame, p_meas, seen, first = sensing.look(t, terms.x)
        if first:
            controller.first_sight()
        p_d = self.target(t)
        dp_d = self.target_velocity(t) if self.ellipse is not None else _STILL
        p = sensing.p_last if sensing.p_last is not None else p_d  # no sight yet: no vision
        log = self.runlog.log
        row = log.next_row() if log is not None else self._row
        tau = controller.step_simulated(terms, q, dq, p, seen, p_d, dp_d, self._sensors, row)
        compute.add(time.perf_counter() - began, began_cpu)
        self.arm.write(tau)
        self._after_write(row, surface=bool(self.scenario.surface_motions))
        row[_T] = t
        self._ticked(row, terms, frame, p_meas, None)

    def _ticked(self, row, terms, frame, p_meas, failed: str | None) -> None:
        """The tick done: its state kept for `snapshot`, a robot's error or a new safe stop
        noted."""
        self.steps += 1
        self._tick_state = (row, terms, frame, p_meas)
        if failed is not None:
            self._robot_stopped(failed)
        if self.controller.stopped and not self._stopped_seen:
            self._stopped_seen = True
            self.note("safe_stop", reason=self.safety_reason)

    def _write(self, tau: np.ndarray) -> str | None:
        """Command tau (a dry run: hold); the robot's error, if it raised one (else None)."""
        try:
            if self.dry_run:
                self.arm.hold()  # (a dry run's hold sends nothing: the robot holds itself)
            else:
                self.arm.write(tau)
        except DeviceError as exc:
            return str(exc)
        return None

    def _after_write(self, row: np.ndarray, surface: bool = True) -> None:
        """The plant after the command: a safe stop if its physics failed, and the row's
        truth of contact and of the surface's offset (`surface`: False when the compiled
        tick wrote it); a real robot: the rig follows it."""
        if self.simulated:
            plant = self.plant
            if plant.unstable is not None and self.controller.stop_unstable():
                self._stopped_seen = True  # the plant froze: never a silent reset
                self.note("safe_stop", reason=self.safety_reason, detail=plant.unstable)
            row[_CONTACT], row[_LINK_CONTACT] = plant.contact_truth()
            if surface:
                row[_SURFACE] = plant.surface_offset() if self.scenario.surface_motions else 0.0
        else:  # a real robot: no truth of contact; the page's view of its posture
            self.rig.after_write()
            row[_CONTACT] = row[_LINK_CONTACT] = np.nan
            row[_SURFACE] = 0.0

    def snapshot(self) -> Snapshot | None:
        """A summary of the last tick (built on demand, so the 1 kHz tick stays lean)."""
        return None if self._tick_state is None else snapshot_of(self, *self._tick_state)

    def meta(self) -> dict:
        """Everything needed to recompute tau_cmd from the log."""
        return meta_of(self)
