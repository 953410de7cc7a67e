"""The loop's robot backends: the MuJoCo plant (the default) or a real Franka through
pylibfranka (`franka://HOST`), with the real rig's sensors of the scenario's `[sensors] ft`
and `[camera] device`, `calibration` (`DeviceConfig`).

A real robot's camera model is its calibration (K, the pose): the law's image Jacobian,
the projected vision and target admission use it; the page's virtual camera (the
scenario's `[camera]` pose) still renders the plant that follows the robot.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ..rig.backend import WristForce, open_franka
from ..rig.camera import PinholeCamera
from ..rig.device import Robot
from ..rig.plant import Plant
from ..rig.reach import TargetAdmission
from ..rig.robot import PandaModel
from ..rig.sim_robot import SimRobot
from .controller import Controller
from .events import RunLog
from .log import ROW_WIDTH
from .scenario import Scenario
from .sensing import RigSources, Sensing
from .targets import check_targets


def build_loop(cls, scenario: Scenario, vision: str, law: str | None, plant: Plant | None,
               log: bool, readout: str, robot: str | Robot | None, dry_run: bool):
    """`cls` (the Loop) of `scenario` with its parts (`Loop.from_scenario`)."""
    plant = plant or Plant(scenario.scene)
    model = PandaModel(mass_scale=scenario.mass_scale)  # the controller's model
    arm, sources, device_camera = open_backend(scenario, plant, model, robot, dry_run)
    try:
        # the camera model: a real camera's calibration, else the scene's (exact)
        camera = device_camera or PinholeCamera.from_config(scenario.scene.camera)
        # Target admission (rig/reach.py), with a model of its own: a scenario's targets are
        # checked here; the page checks each click with it.
        admission = TargetAdmission(scenario.scene, camera)
        check_targets(scenario, admission)
        sensing = Sensing(scenario, plant, camera, plant.dt, vision, readout, sources)
        capacity = int(math.ceil(scenario.duration / plant.dt)) + 2 if log else None
        holder: list = []
        runlog = RunLog(lambda: (float(plant.data.time), holder[0].steps if holder else 0),
                        plant.dt, capacity)
        controller = Controller(scenario, model, camera, plant.dt, runlog.note, law)
        if sources is not None:  # the law's first call (its kernels loaded: ms) now, not
            _law_at_rest(controller, model, camera, plant.data.qpos.copy())  # on the robot
        loop = cls(scenario, plant, model, camera, admission, sensing, controller, runlog,
                   arm, robot_name(robot))
    except BaseException:
        if sources is not None:
            arm.close()
            sources.close()
        raise
    holder.append(loop)
    return loop


def _law_at_rest(controller: Controller, model: PandaModel, camera: PinholeCamera,
                 q: np.ndarray) -> None:
    """One law step at rest at q (its state then reset by the loop's reset)."""
    dq = np.zeros(7)
    terms = model.terms(q, dq)
    controller.reset(terms, model.tool_axis_terms()[0])
    p = camera.pixel(terms.x)
    row = np.full(ROW_WIDTH, np.nan)
    controller.step(0.0, terms, q, dq, p, True, np.zeros(3), dq, p, np.zeros(2), row)


def robot_name(robot: str | Robot | None) -> str:
    """The robot as a record names it: its URL, "mujoco", or a robot object's host."""
    if robot is None or isinstance(robot, str):
        return robot or "mujoco"
    host = getattr(robot, "host", None)
    return f"franka://{host}" if host else type(robot).__name__


SIMULATED_ONLY = ("disturbances", "occlusions", "surface_motions")  # scenario fields


def check_real_rig(scenario: Scenario) -> None:
    """A scenario a real robot can run: no scripted pushes, occlusions or surface motions
    (they act on the simulated world); ConfigError naming the table otherwise."""
    tables = {"disturbances": "[[disturbance]]", "occlusions": "[[occlusion]]",
              "surface_motions": "[[surface_motion]]"}
    for name in SIMULATED_ONLY:
        if getattr(scenario, name):
            raise ConfigError(f"{tables[name]}: acts on the simulated world; a run on a real "
                              "robot (--robot) has none: remove it from the scenario")


def open_backend(scenario: Scenario, plant: Plant, model: PandaModel,
                 robot: str | Robot | None, dry_run: bool = False
                 ) -> tuple[Robot, RigSources | None, PinholeCamera | None]:
    """(the robot, its sources, its camera model or None for the scenario's) for `robot`:
    None the MuJoCo plant, a URL (franka://HOST) a Franka, or a `Robot` made already (a
    test's, or a real one given its sources by the scenario)."""
    if robot is None:
        return SimRobot(plant), None, None
    check_real_rig(scenario)
    devices = scenario.devices
    sources = RigSources()
    camera = None
    try:
        if devices.ft is not None:
            from ..rig.netft import NetFTSensor

            sources.ft = NetFTSensor(devices.ft)
            sources.wrist = WristForce(model, plant.info.hand_mass)
        if devices.camera is not None:
            from ..rig.camera_device import OpenCVCamera

            cam = sources.camera = OpenCVCamera(devices.camera, devices.calibration)
            camera = PinholeCamera(np.asarray(cam.K, float), np.asarray(cam.cRb, float),
                                   np.asarray(cam.ctb, float), cam.width, cam.height)
        if isinstance(robot, str):
            robot = open_franka(robot, model, dry_run=dry_run)
    except BaseException:
        sources.close()
        raise
    return robot, sources, camera
