"""The plant: the Panda in MuJoCo, built from the same URDF as the controller's model.

`build_model` turns example-robot-data's URDF into an MJCF world: the arm's collision
meshes, its coloured visual meshes (`meshes.py`), the hand kept as its own body behind a
wrist force/torque site, the red marker ball at the tool tip Q, seven torque motors with
the Panda's limits, and the world of `assets/scene.xml` (floor, lights, the contact
surface, the eye-to-hand camera) posed from a `SceneConfig`.

`Plant` owns the MjData: it steps the physics, applies the disturbance force, and reads
the sensors in the conventions of the paper's notes:

- F_e: the force the tool applies to the environment, world frame, from the wrist sensor
  with the hand's weight and inertial force removed;
- tau_e: the external joint torques acting on the robot (contacts and disturbances).

Both describe the last completed physics step (MuJoCo computes sensors before it
integrates), i.e. they are one tick (1 ms) old, like a real 1 kHz sensor.
"""

from __future__ import annotations

import pathlib
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np

from .camera import MUJOCO_TO_VISION, PinholeCamera, look_at_rotation
from .paths import ASSETS_DIR, panda_description_dir
from .robot import (
    ARM_JOINTS,
    FINGER_JOINTS,
    MARKER_RADIUS,
    TOOL_OFFSET,
    TORQUE_LIMITS,
    PandaModel,
)
from .scene import ConfigError, SceneConfig

CAMERA = "eth_camera"
SURFACE = "surface"
FLOOR = "floor"
HAND = "panda_hand"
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
_ELLIPTIC = int(mujoco.mjtCone.mjCONE_ELLIPTIC)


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
    cam = scene.camera
    pin_cam = PinholeCamera.from_pose(cam.position, cam.look_at, cam.fovy_deg, cam.width,
                                      cam.height)
    z, p = pin_cam.depth(x0), pin_cam.project(x0)
    if z <= 0.05 or not pin_cam.in_image(p, margin=10.0):
        where = "behind the camera" if z <= 0.05 else f"at pixel ({p[0]:.0f}, {p[1]:.0f})"
        raise ConfigError(
            f"camera: does not see the tool tip at q0 ({where}; the image is "
            f"{cam.width}x{cam.height} px): change camera.position / camera.look_at / "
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


class _SensorViews:
    """Numpy views into a Plant's MjData (valid for its lifetime: MuJoCo allocates the
    fixed-size arrays once) and model facts, for the sensor methods (a binding attribute
    access costs ~0.2 us)."""

    __slots__ = ("data", "ctrl", "sensordata", "ft_xmat", "force_adr", "acc_adr", "hand_mass",
                 "geom_body", "nv", "qfrc_constraint", "point_contacts")

    def __init__(self, plant: Plant) -> None:
        m, d = plant.model, plant.data
        self.data = d
        self.ctrl = d.ctrl
        self.sensordata = d.sensordata
        self.ft_xmat = d.site_xmat[plant._ft_site]  # (9,) row-major rotation
        self.force_adr, self.acc_adr = int(plant._force_adr), int(plant._acc_adr)
        self.hand_mass = plant.info.hand_mass
        self.geom_body = m.geom_bodyid.tolist()
        self.nv = m.nv
        self.qfrc_constraint = d.qfrc_constraint
        # No contact has torsional or rolling friction rows (condim <= 3): each contact's
        # rows are its force, so J^T of all contact rows is the contacts' joint torque.
        self.point_contacts = bool(m.geom_condim.max(initial=1) <= 3
                                   and m.pair_dim.max(initial=1) <= 3)
        if m.opt.cone != _ELLIPTIC or mujoco.mj_isSparse(m):
            raise ValueError("plant: tau_e is read off the constraint rows, which needs "
                             "MuJoCo's elliptic friction cone and a dense constraint Jacobian "
                             "(assets/scene.xml: <option cone=\"elliptic\"/>)")


class Plant:
    """The simulated rig. One owner (one thread) at a time: it holds the only MjData."""

    def __init__(self, scene: SceneConfig | None = None, mesh_fraction: float = 0.10,
                 visuals: bool = True) -> None:
        self.scene = scene or SceneConfig()
        self.model, self.render_model, self.info = build_model(self.scene, mesh_fraction,
                                                               visuals)
        self.data = mujoco.MjData(self.model)
        self._render_data = (self.data if self.render_model is self.model
                             else mujoco.MjData(self.render_model))
        m = self.model
        self.dt = float(m.opt.timestep)
        self._hand = m.body(HAND).id
        self._tool_site = m.site(TOOL_SITE).id
        self._ft_site = m.site(FT_SITE).id
        self._force_adr = m.sensor_adr[m.sensor("ft_force").id]
        self._acc_adr = m.sensor_adr[m.sensor("hand_acc").id]
        self._camera = m.camera(CAMERA).id
        self._surface_geom = m.geom(SURFACE).id
        self._marker_geom = m.geom(MARKER).id
        self._contact_pair = sorted((self._marker_geom, self._surface_geom))
        self._robot_bodies = {m.body(f"panda_link{i}").id for i in range(8)}
        self._robot_bodies |= {i for i in range(m.nbody)
                               if m.body_rootid[i] == m.body("panda_link0").id}
        self._disturbance: tuple[int, np.ndarray, np.ndarray] | None = None
        self._renderer: mujoco.Renderer | None = None
        self.last_image: np.ndarray | None = None
        self._seg_renderer: mujoco.Renderer | None = None
        self._window_renderer = None  # readout.WindowRenderer, made on first use
        self._scene_option = mujoco.MjvOption()
        for g in range(6):
            self._scene_option.geomgroup[g] = g in (GROUP_WORLD, GROUP_MARKER, GROUP_VISUAL)
            self._scene_option.sitegroup[g] = 0
        self._v = _SensorViews(self)  # the arrays the 1 kHz sensor methods read
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self, q0: np.ndarray | None = None) -> None:
        """Back to rest at q0 (default: the scene's), zero torques, no disturbance."""
        q0 = self.scene.q0 if q0 is None else np.asarray(q0, float)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = q0
        self.set_disturbance(None)
        mujoco.mj_forward(self.model, self.data)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def dq(self) -> np.ndarray:
        return self.data.qvel.copy()

    def step(self, tau: np.ndarray) -> None:
        """One physics step with joint torques `tau` [Nm] (the motors clip to the limits)."""
        v = self._v
        v.ctrl[:] = tau
        if self._disturbance is not None:
            self._apply_disturbance()
        mujoco.mj_step(self.model, v.data)

    # -- disturbance ---------------------------------------------------------------------
    def set_disturbance(self, link: str | None, force: np.ndarray | None = None,
                        point_in_link: np.ndarray | None = None) -> None:
        """Apply `force` [N, world] at a point of `link` (default: its centre of mass).

        The force is held until changed; `link=None` removes it. The point moves with the
        link.
        """
        self.data.xfrc_applied[:] = 0.0
        if link is None:
            self._disturbance = None
            return
        try:
            bid = self.model.body(link).id
        except KeyError:
            names = [self.model.body(i).name for i in sorted(self._robot_bodies)]
            raise ValueError(f"unknown link {link!r}; valid: {names}") from None
        if bid not in self._robot_bodies:
            names = [self.model.body(i).name for i in sorted(self._robot_bodies)]
            raise ValueError(f"{link!r} is not a robot link; valid: {names}")
        f = np.asarray(force, float).reshape(3)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"disturbance force must be finite, got {f}")
        lever = (np.zeros(3) if point_in_link is None
                 else np.asarray(point_in_link, float).reshape(3) - self.model.body_ipos[bid])
        self._disturbance = (bid, f, lever)
        self._apply_disturbance()

    def _apply_disturbance(self) -> None:
        """xfrc_applied acts at the body's centre of mass; a point elsewhere adds a moment."""
        if self._disturbance is None:
            return
        bid, f, lever = self._disturbance
        R = self.data.ximat[bid].reshape(3, 3)
        self.data.xfrc_applied[bid, :3] = f
        self.data.xfrc_applied[bid, 3:] = np.cross(R @ lever, f)

    def disturbance(self) -> tuple[str, np.ndarray, np.ndarray] | None:
        """(link, force [N, world], world point of application [m]) or None."""
        if self._disturbance is None:
            return None
        bid, f, lever = self._disturbance
        point = self.data.xipos[bid] + self.data.ximat[bid].reshape(3, 3) @ lever
        return self.model.body(bid).name, f.copy(), point

    # -- sensors -------------------------------------------------------------------------
    def tool_position(self) -> np.ndarray:
        """Q in the world [m], as of the last computed kinematics."""
        return self.data.site_xpos[self._tool_site].copy()

    def wrist_force(self) -> np.ndarray:
        """F_e [N, world]: force the tool applies to the environment, from the wrist sensor.

        The sensor gives the force the flange applies to the hand subtree; Newton's law for
        that subtree, f_flange + m g + f_env = m a, gives F_e = -f_env = f_flange - m (a - g),
        and a - g is what the accelerometer at the subtree's centre of mass reads.
        """
        # Per component, in floats (3-vectors: cheaper than numpy calls, same arithmetic).
        v = self._v
        sd, fa, aa, m = v.sensordata.tolist(), v.force_adr, v.acc_adr, v.hand_mass
        f0, f1, f2 = (sd[fa + k] - m * sd[aa + k] for k in (0, 1, 2))  # f_flange - m (a - g):
        # both sites share the hand's axes; R = the sensor frame's axes in the world
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = v.ft_xmat.tolist()
        return np.array((R00 * f0 + R01 * f1 + R02 * f2, R10 * f0 + R11 * f1 + R12 * f2,
                         R20 * f0 + R21 * f1 + R22 * f2))

    def contact_forces(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(robot body id, world force on that body [N], world point [m]) per robot contact."""
        m, d = self.model, self.data
        out: list[tuple[int, np.ndarray, np.ndarray]] = []
        ncon = d.ncon
        if ncon == 0:
            return out
        con = d.contact  # the ncon active contacts, field by field
        robot, geom_body = self._robot_bodies, m.geom_bodyid
        frames, points = con.frame, con.pos
        f6 = np.empty(6)
        for i, (g1, g2) in enumerate(con.geom.tolist()):
            b1, b2 = int(geom_body[g1]), int(geom_body[g2])
            on_robot1, on_robot2 = b1 in robot, b2 in robot
            if not (on_robot1 or on_robot2):
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            # frame^T f: the frame's rows are the contact axes in the world (normal first);
            # geom1 pushes geom2 along +normal
            on_b2 = f6[:3].dot(frames[i].reshape(3, 3))
            if on_robot2:
                out.append((b2, on_b2, points[i].copy()))
            if on_robot1:
                out.append((b1, -on_b2, points[i].copy()))
        return out

    def tool_contact_force(self) -> np.ndarray:
        """Summed contact force the environment applies to the hand subtree [N, world]."""
        hand_subtree = {self._hand} | {i for i in range(self.model.nbody)
                                       if self.model.body_parentid[i] == self._hand}
        total = np.zeros(3)
        for bid, f, _ in self.contact_forces():
            if bid in hand_subtree:
                total += f
        return total

    def external_torque(self) -> np.ndarray:
        """tau_e [Nm]: joint torques of the contacts on the robot plus the disturbance."""
        m, d, v = self.model, self.data, self._v
        if not d.ncon:
            tau = np.zeros(m.nv)
        elif v.point_contacts and not (d.ne or d.nf or d.nl):
            # Every constraint row is a contact's (no equality, friction-loss or joint-limit
            # row is active), every contact touches the robot (the world's geoms are all on
            # the world body, which does not collide with itself) and every row is a force
            # row: the constraint torque J^T f is the contacts' (equal to _contact_torque to
            # ~1e-15, tests/test_rig.py).
            tau = v.qfrc_constraint.copy()
        else:
            tau = self._contact_torque()
        if self._disturbance is not None:
            bid = self._disturbance[0]
            xfrc = d.xfrc_applied[bid]
            mujoco.mj_applyFT(m, d, xfrc[:3].copy(), xfrc[3:].copy(), d.xipos[bid], bid, tau)
        return tau

    def _contact_torque(self) -> np.ndarray:
        """Sum of J^T f over the robot's contacts (the forces of `contact_forces`).

        With elliptic cones and a dense constraint Jacobian (this rig: cone="elliptic",
        nv = 7), a contact's first rows (normal, then the two tangents) hold f in the contact
        frame and their rows of efc_J are those frame axes applied to the contact point's
        translational Jacobian (body 2's minus body 1's), so J^T f is efc_force . efc_J over
        those rows: the same sum as mj_applyFT of each contact force (equal to ~1e-15, see
        tests/test_rig.py), without rebuilding the world forces and the point Jacobians.
        """
        d, v = self.data, self._v
        con = d.contact
        robot, geom_body = self._robot_bodies, v.geom_body
        efc_J = d.efc_J.reshape(d.nefc, v.nv)
        efc_force = d.efc_force
        tau = None
        for (g1, g2), adr, dim in zip(con.geom.tolist(), con.efc_address.tolist(),
                                      con.dim.tolist(), strict=True):
            if adr < 0 or not (geom_body[g1] in robot or geom_body[g2] in robot):
                continue  # not in the constraint set, or not touching the robot
            rows = slice(adr, adr + min(dim, 3))  # forces only, as in contact_forces
            tau_i = efc_force[rows].dot(efc_J[rows])
            tau = tau_i if tau is None else tau + tau_i
        return np.zeros(v.nv) if tau is None else tau

    def in_contact(self) -> bool:
        """Whether the marker touches the surface (the simulator's truth)."""
        d = self.data
        if d.ncon == 0:
            return False
        a, b = self._contact_pair
        geoms = d.contact.geom.tolist()  # [geom1, geom2] per contact
        return [a, b] in geoms or [b, a] in geoms

    # -- camera --------------------------------------------------------------------------
    def camera_model(self) -> PinholeCamera:
        d = self.data
        cam = self.scene.camera
        return PinholeCamera.from_mujoco(d.cam_xpos[self._camera], d.cam_xmat[self._camera],
                                         cam.fovy_deg, cam.width, cam.height)

    def _render_state(self) -> mujoco.MjData:
        """The render model's data at the plant's current joint positions."""
        rd = self._render_data
        if rd is not self.data:
            rd.qpos[:] = self.data.qpos
            mujoco.mj_kinematics(self.render_model, rd)
            mujoco.mj_camlight(self.render_model, rd)
        return rd

    def render(self) -> np.ndarray:
        """The eye-to-hand camera's RGB image (H, W, 3) uint8 at the current joint positions
        (with visuals=False: of the last computed kinematics)."""
        if self._renderer is None:
            cam = self.scene.camera
            self._renderer = mujoco.Renderer(self.render_model, cam.height, cam.width)
        self._renderer.update_scene(self._render_state(), self._camera, self._scene_option)
        self.last_image = self._renderer.render()  # kept for displays: the frame vision saw
        return self.last_image

    def render_window(self, x0: int, y0: int, size: int) -> np.ndarray:
        """The camera image's `size` x `size` window whose top-left pixel is (x0, y0), at
        the current joint positions: `render()[y0:y0 + size, x0:x0 + size]`, rendered on
        its own (a region-of-interest readout, `readout.py`); `last_image` is unchanged."""
        from .readout import WindowRenderer

        w = self._window_renderer
        if w is None or w.size != size:
            if w is not None:
                w.close()
            cam = self.scene.camera
            w = self._window_renderer = WindowRenderer(self.render_model, self._camera,
                                                       cam.width, cam.height, size,
                                                       self._scene_option)
        return w.render(self._render_state(), int(x0), int(y0))

    def marker_visible_fraction(self) -> float:
        """Share of the marker's projected disc that the camera sees (segmentation render).

        A diagnostic, independent of the colour detector: 1 = fully visible, 0 = hidden.
        """
        cam = self.scene.camera
        if self._seg_renderer is None:
            self._seg_renderer = mujoco.Renderer(self.render_model, cam.height, cam.width)
            self._seg_renderer.enable_segmentation_rendering()
        self._seg_renderer.update_scene(self._render_state(), self._camera, self._scene_option)
        seg = self._seg_renderer.render()
        marker = self.render_model.geom(MARKER).id  # ids differ between the two models
        visible = np.count_nonzero((seg[..., 0] == marker)
                                   & (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM))
        pin_cam = self.camera_model()
        radius_px = pin_cam.K[1, 1] * MARKER_RADIUS / pin_cam.depth(self.tool_position())
        return min(1.0, visible / (np.pi * radius_px**2))

    def close(self) -> None:
        for r in (self._renderer, self._seg_renderer):
            if r is not None:
                r.close()
        self._renderer = self._seg_renderer = None
        if self._window_renderer is not None:
            self._window_renderer.close()
            self._window_renderer = None

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
