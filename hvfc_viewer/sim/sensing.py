"""The loop's sensing: what the controller measures of the robot each tick.

    robot.read() --F_e, tau_e--> sensor models (noise, filter, observer) --> F_e, tau_e
    plant --camera image @ fps--> vision (faults: occlusion; latency) --> the marker's pixel

One job: measurements from the robot and its camera, with the sensors' and the camera's
imperfections, never the simulator's truth (the loop logs that beside them).

On the MuJoCo backend (`SimRobot`) the robot's state is the simulator's truth: the sensor
models above make the measurement of it. On a real robot (`RigSources`) the measurement
is the device's and there is no truth (NaN in the log): F_e from a wrist F/T sensor
(`rig.backend.WristForce`) or the robot's own estimate O_F_ext_hat_K, tau_e the robot's
estimate (tau_ext_hat_filtered) or the momentum observer, through the driver's low-pass
(`[sensors]` force_filter_hz, tau_e_filter_hz; the noise and spike models are a
simulation's only); the marker from a calibrated camera device (`[camera] device`), or, if
none is attached, from the virtual camera, which renders or projects the plant that
follows the measured posture.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from ..rig.backend import WristForce
from ..rig.camera import PinholeCamera
from ..rig.device import CameraDevice, ForceTorqueSensor, RobotState
from ..rig.plant import Plant
from ..rig.robot import MARKER_RADIUS
from ..rig.sensors import ForceSensor, LowPass, MomentumObserver
from ..rig.vision import (
    NOT_FOUND,
    CameraStream,
    Detection,
    Frame,
    detect_in_window,
    detect_marker,
    search_window,
)
from .faults import occluded, paint_occluder
from .scenario import Scenario

VISION_MODES = ("render", "project")
READOUTS = ("full", "window")  # rendered vision: the whole frame, or a window around the
WINDOW_PX = 81  # last detection (rig/readout.py), this wide and high
_UNKNOWN_3, _UNKNOWN_7 = np.full(3, np.nan), np.full(7, np.nan)  # a real robot's truth


@dataclass
class RigSources:
    """A real robot's measurement sources beyond the robot itself (each None: the robot's
    estimate, or the virtual camera)."""

    ft: ForceTorqueSensor | None = None  # a wrist F/T sensor's wrench (sensor axes)
    wrist: WristForce | None = None  # ... made the loop's F_e
    camera: CameraDevice | None = None  # a calibrated camera (`undistort_pixels`)

    def close(self) -> None:
        for device in (self.ft, self.camera):
            if device is not None:
                device.close()


class Sensing:
    """The F/T sensor and tau_e models, and the camera's vision of the marker."""

    def __init__(self, scenario: Scenario, plant: Plant, camera: PinholeCamera, dt: float,
                 vision: str = "render", readout: str = "full",
                 sources: RigSources | None = None) -> None:
        """`sources`: None on the MuJoCo backend (the robot's state is the truth, measured
        through the sensor models); a real robot's sources otherwise."""
        if vision not in VISION_MODES:
            raise ValueError(f"vision: expected one of {VISION_MODES}, got {vision!r}")
        if readout not in READOUTS:
            raise ValueError(f"readout: expected one of {READOUTS}, got {readout!r}")
        self.scenario, self.plant, self.camera = scenario, plant, camera
        self.vision, self.readout = vision, readout
        self.sources = sources
        self.simulated = sources is None
        sensors = scenario.sensors
        self.force_sensor = (None if sensors.ideal_force or not self.simulated
                             else ForceSensor(sensors, dt, seed=scenario.seed))
        self.force_filter = (LowPass(3, sensors.force_filter_hz, dt)
                             if not self.simulated and sensors.force_filter_hz > 0.0 else None)
        self.observer = (MomentumObserver(sensors.observer_gain, dt)
                         if sensors.tau_e == "observer" else None)
        self.tau_e_filter = (LowPass(7, sensors.tau_e_filter_hz, dt)
                             if sensors.tau_e_filter_hz > 0.0 else None)
        self.marker_hidden = False  # the page's occlusion toggle (kept across resets)
        self.frames: list[tuple] | None = None  # each frame, while a record keeps them
        self.reset()

    def reset(self) -> None:
        config = self.scenario.scene.camera
        if self.sources is not None and self.sources.camera is not None:
            config = dataclasses.replace(config, latency_frames=0, noise_px=0.0)  # its own
        self.stream = CameraStream(config, seed=self.scenario.seed)
        self.p_last: np.ndarray | None = None  # the latest detection [px]
        self.marker_lost_frames = 0
        self._last_frame_index = -1
        self._looked: tuple = (None, None, False, False)  # the last tick's `look`
        for part in (self.force_sensor, self.force_filter, self.observer, self.tau_e_filter):
            if part is not None:
                part.reset()

    def save_state(self) -> tuple:
        """Copies of the vision's state (a study that replays ticks)."""
        return (copy.deepcopy(self.stream), None if self.p_last is None else self.p_last.copy(),
                self._last_frame_index)

    def restore_state(self, saved: tuple) -> None:
        stream, p_last, index = saved
        self.stream = copy.deepcopy(stream)
        self.p_last = None if p_last is None else p_last.copy()
        self._last_frame_index = index
        self._looked = (None, None, False, False)

    # -- forces --------------------------------------------------------------------------
    def forces(self, state: RobotState, terms, dq: np.ndarray, tau_last: np.ndarray):
        """(F_true, F_e, tau_true, tau_e): the contact force [N] and the external torque
        [N m], as the simulator has them (NaN on a real robot) and as the controller
        measures them (`state` the robot's reading of this tick; `terms`, the model at
        this tick, feed the momentum observer; `tau_last` the torque it sent)."""
        if self.simulated:
            F_true = state.O_F_ext
            F_e = F_true if self.force_sensor is None else self.force_sensor.read(F_true)
            tau_true = tau_meas = state.tau_ext
        else:
            F_true, tau_true, tau_meas = _UNKNOWN_3, _UNKNOWN_7, state.tau_ext
            F_e = self._measured_force(state)
        tau_e = tau_meas if self.observer is None else self.observer.update(
            terms.M, terms.C, terms.g, dq, tau_last)
        if self.tau_e_filter is not None:
            tau_e = self.tau_e_filter(tau_e)
        return F_true, F_e, tau_true, tau_e

    def _measured_force(self, state: RobotState) -> np.ndarray:
        """A real robot's F_e [N, world]: the wrist sensor's, else the robot's estimate."""
        src = self.sources
        if src.ft is not None:
            F_e = src.wrist(src.ft.read(), state.q)
        elif state.O_F_ext is not None:
            F_e = np.array(state.O_F_ext, float)
        else:
            F_e = np.zeros(3)
        return F_e if self.force_filter is None else self.force_filter(F_e)

    # -- vision --------------------------------------------------------------------------
    def look(self, t: float, x: np.ndarray) -> tuple[Frame | None, np.ndarray | None,
                                                     bool, bool]:
        """(the latest delivered frame, its detection [px] or None, whether it shows the
        marker, whether this is the first sight) at time t; `x` [m, world] the tool tip,
        whose true pixel the projected vision sees and where an occluder is painted."""
        device = self.sources.camera if self.sources is not None else None
        if device is not None:
            got = device.read()
            if got is not None:
                self._take(t, self._detect_device(device, got[1]))
        elif self.stream.due(t):
            sc = self.scenario
            hidden = self.marker_hidden or (sc.occlusions and occluded(sc.occlusions, t))
            p_true = self.camera.pixel(x)
            if self.vision == "render":
                det = self._detect_rendered(p_true if hidden else None)
            else:
                det = NOT_FOUND if hidden else Detection(True, p_true)
            self._take(t, det)
        frame = self.stream.latest(t)
        if frame is self._looked[0] and frame is not None:
            return self._looked  # the same frame as the tick before: nothing new
        p_meas, seen, first = None, False, False
        if frame is not None:
            if frame.detection.found:
                p_meas, seen = frame.detection.pixel, True
                first = self.p_last is None
                self.p_last = p_meas
            elif frame.index != self._last_frame_index:
                self.marker_lost_frames += 1
            self._last_frame_index = frame.index
        self._looked = (frame, p_meas, seen, False)  # (not the first sight again)
        return frame, p_meas, seen, first

    @property
    def ideal(self) -> bool:
        """The simulated plant measured as it is: no sensor model, observer or filter
        between the simulator's F_e, tau_e and the controller's."""
        return self.simulated and not any((self.force_sensor, self.force_filter,
                                           self.observer, self.tau_e_filter))

    def _take(self, t: float, det: Detection) -> None:
        """A frame exposed at t with its detection, into the stream (and the record)."""
        frame_ = self.stream.submit(t, det)
        if self.frames is not None:
            px = frame_.detection.pixel
            self.frames.append((frame_.index, frame_.t_exposure, frame_.t_delivery,
                                frame_.detection.found,
                                *(px if px is not None else (np.nan, np.nan))))

    def _detect_device(self, device: CameraDevice, image_bgr: np.ndarray) -> Detection:
        """The marker in a camera device's raw frame, its centre undistorted to the
        pinhole's pixel (the frame's exposure taken as the loop's time it arrived: the
        camera's latency is not compensated)."""
        det = detect_marker(cv2.cvtColor(image_bgr, cv2.COLOR_BGR2RGB))
        if not det.found:
            return det
        pixel = np.asarray(device.undistort_pixels(det.pixel[None, :]), float).reshape(2)
        return dataclasses.replace(det, pixel=pixel)

    def _detect_rendered(self, occluded_at: np.ndarray | None) -> Detection:
        """The marker in the rendered camera image. With the window readout, only the window
        around the last detection is rendered; the full frame only when the marker is not
        wholly inside it. Either way the search starts around the last detection.
        `occluded_at`: the marker's true pixel, painted over first (a fault). The occluder
        covers the marker wholly, so an occluded frame holds no marker outside the window
        either: no full frame is rendered to learn what is known."""
        W, H = self.camera.width, self.camera.height
        radius = self._marker_radius_px() if occluded_at is not None else 0.0
        near = self.p_last
        plant = self.plant
        if self.readout == "window" and near is not None:
            window = search_window(near, W, H, WINDOW_PX)
            if window is not None:
                x0, y0, size = window
                img = plant.render_window(x0, y0, size)
                if occluded_at is not None:
                    img = paint_occluder(img, occluded_at, radius, x0, y0)
                det = detect_in_window(img, x0, y0, W, H)
                if det is not None:
                    return det
                if occluded_at is not None:
                    return NOT_FOUND
                near = None  # not in the window: search the whole frame
        img = plant.render()
        if occluded_at is not None:
            img = plant.last_image = paint_occluder(img, occluded_at, radius)
        return detect_marker(img, near=near)

    def _marker_radius_px(self) -> float:
        x = self.plant.tool_position()
        return float(self.camera.K[1, 1] * MARKER_RADIUS / self.camera.depth(x))
