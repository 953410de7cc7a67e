"""The control loop: one tick at 1 kHz of simulated time, and the log it writes.

    plant --q, dq, F_e, tau_e--> sensors (noise, filter, observer) --> controller
    plant --image @ fps--> vision (faults: occlusion) --> p
    model (Pinocchio) --M, C, g, J, Jdot--> law (pure) --> safety --> guard --tau--> plant

The loop alone owns the plant. Other threads talk to it through `submit(command)`: a
command is a function of the loop, applied at the start of the next tick. `snapshot()`
returns an immutable summary of the last tick for displays.

Choices the paper leaves open (README, "Choices"): the force reference is shaped for a
gentle touch (`control.kernels.force_reference`); while the marker is lost the vision terms
fade out and the tip's place is held (`control.step`); the safety layer acts after the law
(`control.safety`).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable

import numpy as np

from ..control import layout as lay
from ..control.law import TorqueGuard
from ..control.safety import stop_unstable
from ..control.step import controller_step
from ..rig.camera import PinholeCamera
from ..rig.plant import Plant
from ..rig.reach import TargetAdmission
from ..rig.robot import (
    MARKER_RADIUS,
    TOOL_OFFSET,
    TOOL_PARENT_FRAME,
    TORQUE_LIMITS,
    TORQUE_RATE_LIMIT,
    PandaModel,
)
from ..rig.sensors import ForceSensor, LowPass, MomentumObserver
from ..rig.vision import (
    NOT_FOUND,
    CameraStream,
    Detection,
    detect_in_window,
    detect_marker,
    search_window,
)
from .faults import occluded, paint_occluder, surface_velocity
from .log import LOG_COLUMNS, ROW_WIDTH, Log, column
from .record import Recording
from .scenario import Scenario
from .settings import Settings
from .snapshot import LIMIT_NAMES, Snapshot
from .targets import check_targets

VISION_MODES = ("render", "project")
READOUTS = ("full", "window")  # rendered vision: the whole frame, or a window around the
WINDOW_PX = 81  # last detection (rig/readout.py), this wide and high
Command = Callable[["Loop"], None]
CONTACT_RELEASE = 0.05  # [s] without contact before the force reference returns to the approach
DIRECTION_BLEND = 1.0  # [N] below it F_d's direction blends from the measured force into zeta
SOFT_TOUCH = 0.5  # a touch pressing along zeta by this share of the approach force, the tip
SOFT_TOUCH_S = 0.02  # stalled, for this long [s], is contact (kernels.force_reference)
_STILL = np.zeros(2)  # [px/s] a fixed target's velocity


# The fields control.step.controller_step writes, in its order (layout.R_*)
_STEP_FIELDS = ("q", "dq", "p_d", "F_e", "F_d", "tau_e", "tau_cmd", "tau", "zeta", "V",
                "f_d_ref", "tau_h", "w", "safety")
(_T, _P_MEAS, _P_TRUE, _Q, _P_D, _F_E, _F_D, _TAU_H, _TAU, _ZETA, _V, _CONTACT, _W, _SAFETY,
 _F_E_TRUE, _TAU_E_TRUE, _SURFACE, _LINK_CONTACT) = (
    column(k) for k in ("t", "p_meas", "p_true", "q", "p_d", "F_e", "F_d", "tau_h", "tau",
                        "zeta", "V", "contact", "w", "safety", "F_e_true", "tau_e_true",
                        "surface_offset", "link_contact"))


class Loop(Settings, Recording):
    """The tick, the references, and the command/snapshot pair."""

    def __init__(self, scenario: Scenario, vision: str = "render", law: str | None = None,
                 plant: Plant | None = None, log: bool = True, readout: str = "full") -> None:
        if vision not in VISION_MODES:
            raise ValueError(f"vision: expected one of {VISION_MODES}, got {vision!r}")
        if readout not in READOUTS:
            raise ValueError(f"readout: expected one of {READOUTS}, got {readout!r}")
        self.readout = readout
        # What happened, for a record (sim/record.py): every change of a reference, a gain,
        # the law or the set point, pushes, resets, safe stops; and each camera frame's time
        self.events: list[dict] = []
        self.frames: list[tuple] = []  # (index, t_exposure, t_delivery, found, u, v)
        self.law_name = law or scenario.law  # validated
        self.scenario = scenario
        self.vision = vision
        self.plant = plant or Plant(scenario.scene)
        self.robot = PandaModel(mass_scale=scenario.mass_scale)  # the controller's model
        self.dt = self.plant.dt
        # The controller's calibration of the camera (here: exact).
        self.camera = PinholeCamera.from_config(scenario.scene.camera)
        # Target admission (rig/reach.py), with a model of its own (not the loop's data): a
        # scenario's targets are checked here; the page checks each click with it.
        self.admission = TargetAdmission(scenario.scene, self.camera)
        check_targets(scenario, self.admission)
        self.gains = scenario.gains
        self.q_d = np.array(scenario.q_d, float)
        # The compiled step's parameters (control/layout.py): the force reference's, the
        # safety layer's.
        fc = scenario.force
        self._fparams = np.full(lay.F_SIZE, np.nan)
        self._fparams[:lay.F_DIR] = (fc.f_d, fc.contact_threshold, fc.approach_speed, fc.ramp,
                                   self.dt, CONTACT_RELEASE, DIRECTION_BLEND)
        if fc.direction is not None:
            self._fparams[lay.F_DIR:lay.F_DIR + 3] = fc.direction
        self._fparams[lay.F_TOUCH], self._fparams[lay.F_TOUCH_S] = SOFT_TOUCH, SOFT_TOUCH_S
        self._no_axis = (np.zeros(3), np.zeros((3, 7)))  # (axis, J_w), for the paper's laws
        self._sparams = scenario.safety.packed(self.robot.q_lower, self.robot.q_upper, self.dt,
                                               scenario.hold_stiffness)
        self._cols = np.array([LOG_COLUMNS[k].start for k in _STEP_FIELDS], np.int64)
        self._row = np.full(ROW_WIDTH, np.nan)  # when there is no log
        self._law_out = np.zeros(lay.O_SIZE)
        sensors = scenario.sensors
        self.force_sensor = (None if sensors.ideal_force
                             else ForceSensor(sensors, self.dt, seed=scenario.seed))
        self.observer = (MomentumObserver(sensors.observer_gain, self.dt)
                         if sensors.tau_e == "observer" else None)
        self.tau_e_filter = (LowPass(7, sensors.tau_e_filter_hz, self.dt)
                             if sensors.tau_e_filter_hz > 0.0 else None)
        self._commands: collections.deque[Command] = collections.deque()
        self.marker_hidden = False  # the page's occlusion toggle (kept across resets)
        self.log = Log(int(math.ceil(scenario.duration / self.dt)) + 2) if log else None
        self.reset()
        self.recording = False
        self.note("law", law=self.law_name)  # (noted before the log existed: not kept)
        self.note("gains", **self.gains.as_dict())
        self.note("start", f_d=self.f_d, pixel=self.p_d_fixed.tolist(),
                  ellipse=None if self.ellipse is None else self._ellipse_dict(self.ellipse))

    # -- commands ------------------------------------------------------------------------
    def submit(self, command: Command) -> None:
        """Queue `command(loop)` for the start of the next tick (thread-safe)."""
        self._commands.append(command)

    def apply_commands(self) -> None:
        """Apply the queued commands now (the tick does this first)."""
        while self._commands:
            self._commands.popleft()(self)

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the scenario's start (plant, camera, sensors, references, guard, safety)."""
        self.plant.reset()
        self.stream = CameraStream(self.scenario.scene.camera, seed=self.scenario.seed)
        t0 = self.robot.terms(self.plant.data.qpos, self.plant.data.qvel)
        # the extended law's gains, and the tool's axis at the start (it holds it)
        self._xparams = self.scenario.extended.packed(self.robot.tool_axis_terms()[0], self.dt)
        self.guard = TorqueGuard(TORQUE_LIMITS, TORQUE_RATE_LIMIT, self.dt, t0.g)
        tgt = self.scenario.target
        start_pixel = self.camera.project(t0.x)[:2]
        self.p_d_fixed = np.array(tgt.pixel if tgt.pixel is not None else start_pixel, float)
        self.ellipse = tgt if tgt.is_ellipse else None
        self._p_last: np.ndarray | None = None
        self.marker_lost_frames = 0
        self._stopped_seen = False
        if hasattr(self, "steps"):
            self.note("reset")
        self._last_frame_index = -1
        self._fstate = np.zeros(lay.S_SIZE)  # contact, the shaped f_d, reflex, vision weight
        self._fstate[lay.S_HOLD:lay.S_HOLD + 3] = t0.x  # hold the start until the marker is seen
        self._stops_before = getattr(self, "_stops_before", 0) + (
            int(self._zstate[lay.Z_STOPS]) if hasattr(self, "_zstate") else 0)
        self._zstate = np.zeros(lay.Z_SIZE)
        if self.force_sensor is not None:
            self.force_sensor.reset()
        if self.observer is not None:
            self.observer.reset()
        if self.tau_e_filter is not None:
            self.tau_e_filter.reset()
        self.steps = 0
        self._tick_state = None
        if self.log is not None and not getattr(self, "recording", False):
            self.log.n = 0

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

    def _detect_rendered(self, occluded_at: np.ndarray | None) -> Detection:
        """The marker in the rendered camera image. With the window readout, only the window
        around the last detection is rendered; the full frame only when the marker is not
        wholly inside it. Either way the search starts around the last detection.
        `occluded_at`: the marker's true pixel, painted over first (a fault: the page's
        toggle or a scripted occlusion). The occluder covers the marker wholly, so an
        occluded frame holds no marker outside the window either: the window's search is
        the frame's, and no full frame is rendered to learn what is known (one each camera
        frame made an occluded tick ~3.5x a visible one: the page's RTF 0.5-0.7)."""
        W, H = self.camera.width, self.camera.height
        radius = self._marker_radius_px() if occluded_at is not None else 0.0
        near = self._p_last
        if self.readout == "window" and near is not None:
            window = search_window(near, W, H, WINDOW_PX)
            if window is not None:
                x0, y0, size = window
                img = self.plant.render_window(x0, y0, size)
                if occluded_at is not None:
                    img = paint_occluder(img, occluded_at, radius, x0, y0)
                det = detect_in_window(img, x0, y0, W, H)
                if det is not None:
                    return det
                if occluded_at is not None:
                    return NOT_FOUND
                near = None  # not in the window: search the whole frame
        img = self.plant.render()
        if occluded_at is not None:
            img = self.plant.last_image = paint_occluder(img, occluded_at, radius)
        return detect_marker(img, near=near)

    def _marker_radius_px(self) -> float:
        x = self.plant.tool_position()
        return float(self.camera.K[1, 1] * MARKER_RADIUS / self.camera.depth(x))

    # -- the tick ------------------------------------------------------------------------
    def tick(self) -> None:
        if self._commands:
            self.apply_commands()
        plant, robot, camera, sc = self.plant, self.robot, self.camera, self.scenario
        data = plant.data
        t = float(data.time)
        if sc.disturbances:
            self._apply_disturbances(t)
        if sc.surface_motions:
            v = surface_velocity(sc.surface_motions, t)
            if v is not None:
                plant.set_surface_offset(plant.surface_offset() + v * self.dt)
        q, dq = data.qpos.copy(), data.qvel.copy()
        F_true = plant.wrist_force()
        F_e = F_true if self.force_sensor is None else self.force_sensor.read(F_true)
        terms = robot.terms(q, dq)
        tau_true = plant.external_torque()
        tau_e = tau_true if self.observer is None else self.observer.update(
            terms.M, terms.C, terms.g, dq, self.guard.last)
        if self.tau_e_filter is not None:
            tau_e = self.tau_e_filter(tau_e)
        p_true = camera.pixel(terms.x)  # the tool tip's true pixel

        if self.stream.due(t):
            hidden = self.marker_hidden or (sc.occlusions and occluded(sc.occlusions, t))
            if self.vision == "render":
                det = self._detect_rendered(p_true if hidden else None)
            else:
                det = NOT_FOUND if hidden else Detection(True, p_true.copy())
            frame_ = self.stream.submit(t, det)
            px = frame_.detection.pixel
            if self.log is not None:  # kept only while logging (see Recording.note)
                self.frames.append((frame_.index, frame_.t_exposure, frame_.t_delivery,
                                    frame_.detection.found,
                                    *(px if px is not None else (np.nan, np.nan))))
        frame = self.stream.latest(t)
        p_meas, seen = None, False
        if frame is not None:
            if frame.detection.found:
                p_meas = frame.detection.pixel
                seen = True
                if self._p_last is None:  # the first sight: servoing starts at once
                    self._fstate[lay.S_W] = 1.0
                self._p_last = p_meas
            elif frame.index != self._last_frame_index:
                self.marker_lost_frames += 1
            self._last_frame_index = frame.index
        p_d = self.target(t)
        dp_d = self.target_velocity(t) if self.ellipse is not None else _STILL
        p = self._p_last if self._p_last is not None else p_d  # no sight yet: no vision term

        # The law with its references, the marker-loss handling, the safety layer and the
        # guard, in one compiled call (control/step.py); it writes the tick's record into
        # the log row.
        guard, log = self.guard, self.log
        row = log.next_row() if log is not None else self._row
        axis, Jw = (robot.tool_axis_terms() if self._law_id == lay.LAW_EXTENDED
                    else self._no_axis)
        refused = controller_step(
            terms.J, terms.M, terms.C, terms.dJ, terms.g, terms.x, Jw, axis, q, dq, p, seen,
            F_e, tau_e,
            p_d, dp_d, self.q_d, self.gains.packed, camera.packed, self._law_id,
            self._xparams, self._fparams, self._fstate, self._sparams, self._zstate,
            guard.last, guard.limits, guard.max_delta, self._law_out, row, self._cols)
        if refused:
            guard.rejected += 1
        plant.step(row[_TAU])
        if plant.unstable is not None and self._zstate[lay.Z_REASON] != lay.REASON_UNSTABLE:
            stop_unstable(self._zstate)  # the plant froze: never a silent reset
            self._stopped_seen = True
            self.note("safe_stop", reason=self.safety_reason, detail=plant.unstable)
        row[_T] = t
        row[_P_MEAS] = p_meas if p_meas is not None else np.nan
        row[_P_TRUE] = p_true
        row[_CONTACT] = plant.in_contact()
        row[_LINK_CONTACT] = plant.link_contact()
        row[_F_E_TRUE] = F_true
        row[_TAU_E_TRUE] = tau_true
        row[_SURFACE] = plant.surface_offset() if sc.surface_motions else 0.0
        self.steps += 1
        self._tick_state = (row, terms, frame, p_meas)
        if self._zstate[lay.Z_STOP] and not self._stopped_seen:
            self._stopped_seen = True
            self.note("safe_stop", reason=self.safety_reason)

    def snapshot(self) -> Snapshot | None:
        """A summary of the last tick (built on demand, so the 1 kHz tick stays lean)."""
        if self._tick_state is None:
            return None
        row, terms, frame, p_meas = self._tick_state
        bits = int(row[_SAFETY])
        return Snapshot(
            t=float(row[_T]), q=row[_Q].copy(), p_meas=None if p_meas is None else p_meas.copy(),
            p_true=row[_P_TRUE].copy(), p_d=row[_P_D].copy(), F_e=row[_F_E].copy(),
            F_d=row[_F_D].copy(), tau_h=row[_TAU_H].copy(), tau=row[_TAU].copy(),
            zeta=row[_ZETA].copy(), V=float(row[_V]), x=terms.x,
            in_contact=bool(self._fstate[lay.S_CONTACT]),
            frame_index=-1 if frame is None else frame.index, law=self.law_name,
            gains=self.gains, f_d=self.f_d, refused_commands=self.guard.rejected,
            vision_weight=float(row[_W]),
            safety_active=tuple(name for name, k in LIMIT_NAMES.items() if bits & (1 << k)),
            stopped=self.stopped, safety_reason=self.safety_reason,
            surface_offset=row[_SURFACE].copy())

    def meta(self) -> dict:
        """Everything needed to recompute tau_cmd from the log."""
        cam, sc = self.camera, self.scenario
        return dict(
            K=cam.K.tolist(), cRb=cam.cRb.tolist(), ctb=cam.ctb.tolist(),
            width=cam.width, height=cam.height, gains=self.gains.as_dict(),
            q_d=self.q_d.tolist(), law=self.law_name, f_d=self.f_d, dt=self.dt,
            urdf=str(self.robot.urdf), tool_parent_frame=TOOL_PARENT_FRAME,
            tool_offset=TOOL_OFFSET.tolist(), vision=self.vision, readout=self.readout,
            fps=sc.scene.camera.fps, latency_frames=sc.scene.camera.latency_frames,
            force_direction=sc.force.direction,
            surface_point=list(sc.scene.surface.point),
            surface_normal=sc.scene.surface.normal.tolist(),
            friction=sc.scene.surface.friction, stiffness=sc.scene.surface.stiffness,
            mass_scale=sc.mass_scale, payload_kg=sc.scene.payload_kg,
            force_bound=self.force_bound, safety_stops=self.safety_stops,
            safety_reason=self.safety_reason)
