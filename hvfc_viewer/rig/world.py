"""The simulated world, built: the Panda in MuJoCo from the same URDF as the controller's
model, posed in the world of `assets/scene.xml` from a `SceneConfig`.

`build_model` turns example-robot-data's URDF into an MJCF world: the arm's collision
meshes, its coloured visual meshes (`meshes.py`), the hand kept as its own body behind a
wrist force/torque site, the red marker ball at the tool tip Q, seven torque motors with
the Panda's limits, and the world of `assets/scene.xml` (floor, lights, the contact
surface, the eye-to-hand camera). `check_scene` refuses scenes the rig cannot run.
The running plant is `plant.Plant`.
"""

from __future__ import annotations

import pathlib
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np

from ..errors import ConfigError
from ..paths import ASSETS_DIR, panda_description_dir
from .camera import MUJOCO_TO_VISION, PinholeCamera, look_at_rotation
from .robot import (
    ARM_JOINTS,
    FINGER_JOINTS,
    MARKER_RADIUS,
    TOOL_OFFSET,
    TORQUE_LIMITS,
    PandaModel,
)
from .scene import SceneConfig

CAMERA = "eth_camera"
SURFACE = "surface"
FLOOR = "floor"
HAND = "panda_hand"
FLANGE = "panda_link8"
PAYLOAD = "payload"
MARKER = "marker"
TOOL_SITE = "tool_tip"
FT_SITE = "ft_sensor"
HAND_COM_SITE = "hand_com"
SURFACE_THICKNESS = 0.01  # [m]
CONTACT_IMPEDANCE = 0.9  # MuJoCo solimp d, constant over the penetration
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
GROUP_WORLD, GROUP_MARKER, GROUP_VISUAL, GROUP_COLLISION = 0, 1, 2, 3
REACH = 0.855  # [m] Panda's reach from the shoulder (joint 2) to the flange
SHOULDER = np.array([0.0, 0.0, 0.333])  # [m] joint 2's axis point in the world
VISUAL_LINKS = {f"link{i}": f"panda_link{i}" for i in range(8)} | {"hand": HAND}
FINGERS = {"panda_leftfinger": 0.0, "panda_rightfinger": np.pi}  # finger mesh yaw [rad]


def _urdf_for_mujoco(urdf: pathlib.Path) -> str:
    """The URDF, readable by MuJoCo: absolute mesh paths, no visuals, fingers welded."""
    root = ET.parse(urdf).getroot()
    pkg_root = panda_description_dir()
    for link in root.iter("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for mesh in link.iter("mesh"):
            name = mesh.get("filename")
            mesh.set("filename", str(pkg_root / "meshes" / "collision" / pathlib.Path(name).name))
    for joint in root.iter("joint"):
        if joint.get("name") in FINGER_JOINTS:  # locked closed, as in the Pinocchio model
            joint.set("type", "fixed")
    extra = ET.SubElement(root, "mujoco")
    ET.SubElement(extra, "compiler", fusestatic="false", discardvisual="true",
                  strippath="false", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


def contact_solref(stiffness: float, damping_ratio: float, effective_mass: float,
                   timestep: float) -> tuple[float, float]:
    """MuJoCo solref (timeconst, dampratio) giving a static contact stiffness [N/m].

    With a constant impedance d, MuJoCo's soft contact under a steady load settles where
    the force is a_ref / R with a_ref = k d r (r the penetration, k = 1 / (d^2 tc^2 zeta^2))
    and the regulariser R = (1 - d) / d * A0, A0 being MuJoCo's approximation of the
    contact's inverse inertia: the hand body's `body_invweight0`, a model constant. So the
    force is K r with K = k d^2 / ((1 - d) A0) = m_eff / ((1 - d) tc^2 zeta^2),
    m_eff = 1 / A0, whatever the arm's configuration.
    """
    d = CONTACT_IMPEDANCE
    tc = np.sqrt(effective_mass / (stiffness * (1.0 - d))) / damping_ratio
    if tc < 2.0 * timestep:
        k_max = effective_mass / ((1.0 - d) * (2.0 * timestep * damping_ratio) ** 2)
        raise ConfigError(f"surface.stiffness: {stiffness:g} N/m is too stiff for a "
                          f"{timestep * 1e3:g} ms step; at most {k_max:.3g} N/m")
    return float(tc), float(damping_ratio)


def _quietly(action):
    """Run `action`, silencing only MuJoCo's notice that the robot is attached without a name
    prefix (deliberate: the robot keeps its URDF names). Other warnings pass through."""
    previous = mujoco.get_mju_user_warning()
    notice = "Attaching a spec with an empty prefix"

    def on_warning(msg: str) -> None:
        if notice not in msg:
            warnings.warn(f"MuJoCo: {msg}", stacklevel=2)

    mujoco.set_mju_user_warning(on_warning)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=notice)
            return action()
    finally:
        mujoco.set_mju_user_warning(previous)


@dataclass(frozen=True)
class ModelInfo:
    """Facts about the compiled world that other parts need."""

    hand_mass: float  # [kg] hand subtree (hand, fingers, marker)
    contact_effective_mass: float  # [kg] 1 / MuJoCo's inverse-weight of the hand body
    solref: tuple[float, float]
    mesh_triangles: int  # visual triangles in the robot


def surface_closest_point(scene: SceneConfig, x: np.ndarray) -> np.ndarray:
    """The point of the surface's top face (a rectangle) closest to x [m, world]."""
    surf = scene.surface
    R = surf.rotation
    local = R.T @ (np.asarray(x, float) - np.array(surf.point))
    half = np.array(surf.size) / 2
    local_clamped = np.array([np.clip(local[0], -half[0], half[0]),
                              np.clip(local[1], -half[1], half[1]), 0.0])
    return np.array(surf.point) + R @ local_clamped


def check_scene(scene: SceneConfig, robot: PandaModel) -> None:
    """Refuse scenes the rig cannot run: ConfigError naming the offending parameter."""
    q0 = scene.q0
    for i, (q, lo, hi) in enumerate(zip(q0, robot.q_lower, robot.q_upper, strict=True)):
        if not lo <= q <= hi:
            raise ConfigError(f"robot.q0_deg[{i}]: {np.rad2deg(q):.1f} deg is outside joint "
                              f"{i + 1}'s limits [{np.rad2deg(lo):.1f}, {np.rad2deg(hi):.1f}]")
    x0 = robot.tool_position(q0)
    pin_cam = PinholeCamera.from_config(scene.camera)
    z, p = pin_cam.depth(x0), pin_cam.project(x0)
    if z <= 0.05 or not pin_cam.in_image(p, margin=10.0):
        where = "behind the camera" if z <= 0.05 else f"at pixel ({p[0]:.0f}, {p[1]:.0f})"
        raise ConfigError(
            f"camera: does not see the tool tip at q0 ({where}; the image is "
            f"{pin_cam.width}x{pin_cam.height} px): change camera.position / camera.look_at / "
            f"camera.fovy_deg")
    closest = surface_closest_point(scene, SHOULDER)
    reach = REACH + 0.107 + TOOL_OFFSET[2]  # shoulder-flange + flange-hand + hand-tip
    if np.linalg.norm(closest - SHOULDER) > reach:
        raise ConfigError(
            f"surface: out of reach: its nearest point {np.round(closest, 3).tolist()} is "
            f"{np.linalg.norm(closest - SHOULDER):.2f} m from the shoulder, the tool reaches "
            f"{reach:.2f} m; move surface.point")
    local = scene.surface.rotation.T @ (x0 - np.array(scene.surface.point))
    over_face = np.all(np.abs(local[:2]) <= np.array(scene.surface.size) / 2)
    gap = local[2] - MARKER_RADIUS  # [m] from the ball to the top face
    if over_face and -SURFACE_THICKNESS - 2 * MARKER_RADIUS < gap < 0.0:
        raise ConfigError(f"surface: the tool tip starts {-gap * 1e3:.1f} mm inside the "
                          "surface at q0; move surface.point")


def _check_start_clear(model: mujoco.MjModel, scene: SceneConfig) -> None:
    """Refuse a scene whose surface cuts through the robot at q0 (a tilted surface can meet
    the hand before the tool): ConfigError naming the link and the depth."""
    data = mujoco.MjData(model)
    data.qpos[:] = scene.q0
    mujoco.mj_forward(model, data)
    surface = model.geom(SURFACE).id
    for c in data.contact[:data.ncon]:
        g1, g2 = int(c.geom[0]), int(c.geom[1])
        if surface in (g1, g2) and c.dist < 0.0:
            other = g2 if g1 == surface else g1
            link = model.body(model.geom_bodyid[other]).name
            raise ConfigError(f"surface: it cuts through the robot at q0 ({link} starts "
                              f"{-1e3 * c.dist:.1f} mm inside it); move surface.point or "
                              "change surface.rpy_deg")


def _add_visuals(spec: mujoco.MjSpec, mesh_fraction: float) -> int:
    from .meshes import load_visual_meshes

    meshes = load_visual_meshes(fraction=mesh_fraction)
    triangles = 0
    placements = [(VISUAL_LINKS[k], k, 0.0) for k in VISUAL_LINKS]
    placements += [(body, "finger", yaw) for body, yaw in FINGERS.items()]
    for body_name, key, yaw in placements:
        body = spec.body(body_name)
        for vm in meshes[key]:
            mesh_name = f"{body_name}_{vm.name}"
            spec.add_mesh(name=mesh_name, uservert=vm.vertices.ravel().tolist(),
                           userface=vm.faces.ravel().tolist(),
                           inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_name,
                          rgba=list(vm.rgba), group=GROUP_VISUAL, contype=0, conaffinity=0,
                          mass=0.0, quat=_quat(np.array([[np.cos(yaw), -np.sin(yaw), 0],
                                                         [np.sin(yaw), np.cos(yaw), 0],
                                                         [0, 0, 1.0]])))
            triangles += len(vm.faces)
    return triangles


def build_model(scene: SceneConfig | None = None, mesh_fraction: float = 0.10,
                visuals: bool = True) -> tuple[mujoco.MjModel, mujoco.MjModel, ModelInfo]:
    """Compile the world for `scene`: (physics model, render model, info).

    The render model is the physics model plus the robot's visual meshes (massless,
    collision-free geoms): the physics never pays for them. `visuals=False` skips them
    (tests); the two models are then one.
    """
    scene = scene or SceneConfig()
    panda = PandaModel()
    check_scene(scene, panda)
    robot = mujoco.MjSpec.from_string(_urdf_for_mujoco(panda.urdf))
    for j in robot.joints:  # the same rigid-body model as Pinocchio: no damping, no armature
        j.damping = [0.0, 0.0, 0.0]
        j.armature = 0.0
        j.frictionloss = 0.0
    for g in robot.geoms:
        g.group, g.contype, g.conaffinity = GROUP_COLLISION, ROBOT_CONTYPE, ROBOT_CONAFFINITY
        g.rgba = [0.5, 0.5, 0.5, 1.0]

    if scene.payload_kg > 0.0:  # unknown to the controller's model: at the flange, above
        # the wrist sensor (a tool changer, an adapter), a 6 cm solid sphere's inertia
        i = 0.4 * scene.payload_kg * 0.03**2
        robot.body(FLANGE).add_body(name=PAYLOAD, pos=[0.0, 0.0, 0.0], mass=scene.payload_kg,
                                    inertia=[i, i, i])

    # The hand subtree's mass and centre of mass, for the F/T compensation.
    m0 = robot.compile()
    d0 = mujoco.MjData(m0)
    mujoco.mj_forward(m0, d0)
    hid = m0.body(HAND).id
    hand_mass = float(m0.body_subtreemass[hid])
    R_hand = d0.xmat[hid].reshape(3, 3)
    com_in_hand = R_hand.T @ (d0.subtree_com[hid] - d0.xpos[hid])

    m_eff = 1.0 / float(m0.body_invweight0[hid, 0])  # see contact_solref
    solref = contact_solref(scene.surface.stiffness, scene.surface.damping_ratio, m_eff,
                            m0.opt.timestep)
    solimp = [CONTACT_IMPEDANCE, CONTACT_IMPEDANCE, 0.001, 0.5, 2.0]
    mu = scene.surface.friction
    condim = 3 if mu > 0 else 1

    hand = robot.body(HAND)
    hand.add_site(name=FT_SITE, pos=[0, 0, 0], size=[0.005, 0, 0], group=4)
    hand.add_site(name=HAND_COM_SITE, pos=com_in_hand, size=[0.005, 0, 0], group=4)
    hand.add_site(name=TOOL_SITE, pos=TOOL_OFFSET, size=[0.004, 0, 0], group=4)
    hand.add_geom(name=MARKER, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[MARKER_RADIUS, 0, 0],
                  pos=TOOL_OFFSET, rgba=[0.9, 0.02, 0.02, 1.0], group=GROUP_MARKER,
                  contype=ROBOT_CONTYPE, conaffinity=ROBOT_CONAFFINITY, condim=1,
                  friction=[0.0, 0.0, 0.0], solref=list(solref), solimp=solimp, mass=0.0)
    robot.add_sensor(name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE,
                     objtype=mujoco.mjtObj.mjOBJ_SITE, objname=FT_SITE)
    robot.add_sensor(name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE,
                     objtype=mujoco.mjtObj.mjOBJ_SITE, objname=FT_SITE)
    robot.add_sensor(name="hand_acc", type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
                     objtype=mujoco.mjtObj.mjOBJ_SITE, objname=HAND_COM_SITE)
    for name, limit in zip(ARM_JOINTS, TORQUE_LIMITS, strict=True):
        robot.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                           gaintype=mujoco.mjtGain.mjGAIN_FIXED, gainprm=[1.0] + [0.0] * 9,
                           biastype=mujoco.mjtBias.mjBIAS_NONE,
                           ctrlrange=[-limit, limit], ctrllimited=True)

    world = mujoco.MjSpec.from_file(str(ASSETS_DIR / "scene.xml"))
    _quietly(lambda: world.worldbody.add_frame().attach_body(robot.body("panda_link0"), "", ""))

    surf = scene.surface
    body = world.body(SURFACE)
    body.pos, body.quat = list(surf.point), _quat(surf.rotation)
    body.mocap = True  # moved by the plant (surface motion faults); static otherwise
    geom = world.geom(SURFACE)
    geom.size = [surf.size[0] / 2, surf.size[1] / 2, SURFACE_THICKNESS / 2]
    geom.pos = [0.0, 0.0, -SURFACE_THICKNESS / 2]
    geom.solref, geom.solimp = list(solref), solimp
    geom.friction = [mu, 0.005, 0.0001]
    geom.condim = condim

    cam = scene.camera
    cRb = look_at_rotation(np.array(cam.position), np.array(cam.look_at))
    cspec = world.camera(CAMERA)
    cspec.pos = list(cam.position)
    cspec.quat = _quat(cRb.T @ MUJOCO_TO_VISION)  # columns: right, up, back
    cspec.fovy = cam.fovy_deg
    world.visual.global_.offwidth = max(cam.width, 640)
    world.visual.global_.offheight = max(cam.height, 480)

    model = _quietly(world.compile)
    _check_start_clear(model, scene)
    triangles, render_model = 0, model
    if visuals:
        triangles = _add_visuals(world, mesh_fraction)
        # MuJoCo draws a plane as a fine grid of quads; the same floor drawn as a thin box
        # gives the same image ~25 % faster on llvmpipe (the render model never steps).
        floor = world.geom(FLOOR)
        half = floor.size[:2].tolist()
        floor.type, floor.size, floor.pos = mujoco.mjtGeom.mjGEOM_BOX, half + [0.001], \
            [0.0, 0.0, -0.001]
        render_model = _quietly(world.compile)
    return model, render_model, ModelInfo(hand_mass=hand_mass, contact_effective_mass=m_eff,
                                          solref=solref, mesh_triangles=triangles)


