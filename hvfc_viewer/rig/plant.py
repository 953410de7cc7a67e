"""The running plant: the simulated Panda of `world.build_model`, stepped, disturbed,
sensed and rendered.

`Plant` owns the MjData: it steps the physics, applies the disturbance force, and reads
the sensors in the conventions of the paper's notes:

- F_e: the force the tool applies to the environment, world frame, from the wrist sensor
  with the hand's weight and inertial force removed;
- tau_e: the external joint torques acting on the robot (contacts and disturbances).

Both describe the last completed physics step (MuJoCo computes sensors before it
integrates), i.e. they are one tick (1 ms) old, like a real 1 kHz sensor.

A plant may instead FOLLOW a real robot (`follow`): its joints set to the measured q, dq
and its kinematics computed (mj_kinematics and mj_camlight: the poses a page draws and the
virtual camera renders; 4 us a tick where mj_forward's dynamics and sensors cost 40 us),
never stepped.

An unstable step (MuJoCo's warning of a NaN, infinite or huge position, velocity or
acceleration) never resets the simulation behind its users' backs, as MuJoCo's auto-reset
would (time back to 0, the arm at MuJoCo's zero pose): the plant freezes at the state
before that step, at rest, its time still running, and says so (`unstable`) until `reset`.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .renders import CameraRenders
from .robot import joint_friction
from .scene import SceneConfig
from .world import (
    CAMERA,
    FT_SITE,
    GROUP_MARKER,
    GROUP_VISUAL,
    GROUP_WORLD,
    MARKER,
    SURFACE,
    TOOL_SITE,
    build_model,
)

_ELLIPTIC = int(mujoco.mjtCone.mjCONE_ELLIPTIC)
# [N] the largest disturbance force a scenario or the page's gizmo may apply to a link:
# about what a person pushes a Panda's link with (ISO/TS 15066 allows 140-160 N quasi-
# static on the hand and arm), above what the arm's motors resist (87 Nm at ~0.5-0.8 m:
# 110-170 N at the tool), and far below what the physics cannot integrate at 1 kHz
# (the default scene stays stable at 10x this on every link: tests/test_unstable.py).
DISTURBANCE_MAX_N = 100.0
# MuJoCo's warnings of an unstable step (mjData.warning counters), and their descriptions
_UNSTABLE_WARNINGS = {int(mujoco.mjtWarning.mjWARN_BADQPOS): "position",
                      int(mujoco.mjtWarning.mjWARN_BADQVEL): "velocity",
                      int(mujoco.mjtWarning.mjWARN_BADQACC): "acceleration"}


class _SensorViews:
    """Numpy views into a Plant's MjData (valid for its lifetime: MuJoCo allocates the
    fixed-size arrays once) and model facts, for the sensor methods (a binding attribute
    access costs ~0.2 us)."""

    __slots__ = ("data", "ctrl", "sensordata", "ft_xmat", "force_adr", "acc_adr", "hand_mass",
                 "geom_body", "nv", "qfrc_constraint", "point_contacts", "qpos", "qpos_before",
                 "warnings", "unstable_warnings")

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
        self.qpos = d.qpos
        self.qpos_before = np.empty_like(d.qpos)  # the state before the step, to freeze at
        # Every warning's counter (a live view: mj_resetData zeroes them), and the unstable
        # step's warnings among them
        self.warnings = d.warning.number
        self.unstable_warnings = tuple(_UNSTABLE_WARNINGS)
        # No contact has torsional or rolling friction rows (condim <= 3): each contact's
        # rows are its force, so J^T of all contact rows is the contacts' joint torque.
        self.point_contacts = bool(m.geom_condim.max(initial=1) <= 3
                                   and m.pair_dim.max(initial=1) <= 3)
        if m.opt.cone != _ELLIPTIC or mujoco.mj_isSparse(m):
            raise ValueError("plant: tau_e is read off the constraint rows, which needs "
                             "MuJoCo's elliptic friction cone and a dense constraint Jacobian "
                             "(assets/scene.xml: <option cone=\"elliptic\"/>)")


class Plant(CameraRenders):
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
        self._tool_site = m.site(TOOL_SITE).id
        self._ft_site = m.site(FT_SITE).id
        self._force_adr = m.sensor_adr[m.sensor("ft_force").id]
        self._acc_adr = m.sensor_adr[m.sensor("hand_acc").id]
        self._camera = m.camera(CAMERA).id
        self._surface_geom = m.geom(SURFACE).id
        self._surface_mocap = int(m.body_mocapid[m.body(SURFACE).id])
        self._surface_home = m.body_pos[m.body(SURFACE).id].copy()
        self._marker_geom = m.geom(MARKER).id
        self._contact_pair = sorted((self._marker_geom, self._surface_geom))
        self._robot_bodies = {m.body(f"panda_link{i}").id for i in range(8)}
        self._robot_bodies |= {i for i in range(m.nbody)
                               if m.body_rootid[i] == m.body("panda_link0").id}
        self._disturbance: tuple[int, np.ndarray, np.ndarray] | None = None
        self._friction = self.scene.joint_friction == "identified"
        self._renderers: dict[tuple[str, int], mujoco.Renderer] = {}  # (kind, scale)
        self.last_image: np.ndarray | None = None
        self._window_renderer = None  # readout.WindowRenderer, made on first use
        self._scene_option = mujoco.MjvOption()
        for g in range(6):
            self._scene_option.geomgroup[g] = g in (GROUP_WORLD, GROUP_MARKER, GROUP_VISUAL)
            self._scene_option.sitegroup[g] = 0
        # Never MuJoCo's silent reset of an unstable step: `step` freezes instead
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        self.unstable: str | None = None  # why and when the physics went unstable
        self._v = _SensorViews(self)  # the arrays the 1 kHz sensor methods read
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self, q0: np.ndarray | None = None) -> None:
        """Back to rest at q0 (default: the scene's), zero torques, no disturbance."""
        q0 = self.scene.q0 if q0 is None else np.asarray(q0, float)
        mujoco.mj_resetData(self.model, self.data)  # the surface back home, too
        self.data.qpos[:] = q0
        self.set_disturbance(None)
        self.unstable = None
        mujoco.mj_forward(self.model, self.data)

    # -- the surface ---------------------------------------------------------------------
    def surface_offset(self) -> np.ndarray:
        """[m, world] the surface's displacement from its scenario pose."""
        return self.data.mocap_pos[self._surface_mocap] - self._surface_home

    def set_surface_offset(self, offset: np.ndarray) -> None:
        """Move the surface rigidly to its scenario pose + `offset` [m, world] (a kinematic
        body: it moves however hard the tool presses)."""
        off = np.asarray(offset, float).reshape(3)
        if not np.all(np.isfinite(off)):
            raise ValueError(f"surface offset must be finite, got {off}")
        self.data.mocap_pos[self._surface_mocap] = self._surface_home + off

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def dq(self) -> np.ndarray:
        return self.data.qvel.copy()

    def follow(self, t: float, q: np.ndarray, dq: np.ndarray, kinematics: bool = True) -> None:
        """Follower mode: the state of a real robot, measured at time t [s] (q [rad], dq
        [rad/s]), set and its kinematics computed (bodies, sites, camera; `kinematics=False`
        leaves that to `follow_kinematics`, after the tick's command); never stepped (its
        sensors and contacts are not computed: a real robot has no simulated truth)."""
        d = self.data
        d.qpos[:] = q
        d.qvel[:] = dq
        d.time = t
        if kinematics:
            self.follow_kinematics()

    def follow_kinematics(self) -> None:
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def step(self, tau: np.ndarray) -> None:
        """One physics step with joint torques `tau` [Nm] (the motors clip to the limits),
        and the joints' identified friction if the scene has it. Once unstable (`unstable`),
        only the time advances: the state stays frozen until `reset`."""
        v = self._v
        d = v.data
        if self.unstable is not None:
            d.time += self.dt
            return
        v.ctrl[:] = tau
        if self._friction:
            d.qfrc_applied[:] = -joint_friction(d.qvel)
        if self._disturbance is not None:
            self._apply_disturbance()
        np.copyto(v.qpos_before, v.qpos)
        mujoco.mj_step(self.model, d)
        w, (pos, vel, acc) = v.warnings, v.unstable_warnings
        if w[pos] or w[vel] or w[acc]:
            self._freeze(d.time - self.dt)

    def _freeze(self, t: float) -> None:
        """The step from `t` was unstable: back to the state before it, at rest, no applied
        force or torque (the sensors then read a resting arm), the time at t + dt."""
        d = self.data
        what = [f"{name} (DOF {d.warning[k].lastinfo})"
                for k, name in _UNSTABLE_WARNINGS.items() if d.warning[k].number]
        self.unstable = f"MuJoCo: NaN, infinite or huge {', '.join(what)} at t = {t:.3f} s"
        d.qpos[:] = self._v.qpos_before
        d.qvel[:] = 0.0
        d.ctrl[:] = 0.0
        d.qfrc_applied[:] = 0.0
        d.xfrc_applied[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        d.time = t
        mujoco.mj_forward(self.model, d)
        d.time = t + self.dt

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
        if not np.all(np.isfinite(f)):  # (its size: the inputs' limit, DISTURBANCE_MAX_N)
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
    def wrist_sensor(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[int, int, float]]:
        """The wrist sensor as a compiled tick reads it: (MjData's sensordata, the sensor
        frame's rotation (9,)), live views for the plant's life; (the force's and the hand
        accelerometer's addresses in sensordata, the hand's mass [kg]) (`wrist_force`)."""
        v = self._v
        return (v.sensordata, v.ft_xmat), (v.force_adr, v.acc_adr, v.hand_mass)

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

    def external_torque(self, out: np.ndarray | None = None) -> np.ndarray:
        """tau_e [Nm]: joint torques of the contacts on the robot plus the disturbance
        (into `out` if given: the compiled tick's record)."""
        m, d, v = self.model, self.data, self._v
        tau = np.empty(m.nv) if out is None else out
        if not d.ncon:
            tau[:] = 0.0
        elif v.point_contacts and not (d.ne or d.nf or d.nl):
            # Every constraint row is a contact's (no equality, friction-loss or joint-limit
            # row is active), every contact touches the robot (the world's geoms are all on
            # the world body, which does not collide with itself) and every row is a force
            # row: the constraint torque J^T f is the contacts' (equal to _contact_torque to
            # ~1e-15, tests/test_rig.py).
            tau[:] = v.qfrc_constraint
        else:
            tau[:] = self._contact_torque()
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

    def contact_truth(self) -> tuple[bool, bool]:
        """(whether the marker touches the surface, whether any other part of the robot
        touches the world, the surface or the floor: a collision the task did not ask for),
        the simulator's truth, in one pass over the contacts."""
        d = self.data
        if d.ncon == 0:
            return False, False
        body, robot, marker = self._v.geom_body, self._robot_bodies, self._marker_geom
        (a, b), touch, link = self._contact_pair, False, False
        for g1, g2 in d.contact.geom.tolist():
            if marker == g1 or marker == g2:
                touch = touch or (g1 == a and g2 == b) or (g1 == b and g2 == a)
            elif (body[g1] in robot) != (body[g2] in robot):
                link = True
        return touch, link

    def in_contact(self) -> bool:
        """Whether the marker touches the surface (`contact_truth`)."""
        return self.contact_truth()[0]

    def link_contact(self) -> bool:
        """Whether another part of the robot touches the world (`contact_truth`)."""
        return self.contact_truth()[1]

    def close(self) -> None:
        self.close_renderers()

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
