"""The simulated rig: the two robot models agree, the camera and sensors are right."""

import mujoco
import numpy as np
import pytest
from conftest import press

from hvfc_viewer.rig.camera import PinholeCamera
from hvfc_viewer.rig.plant import Plant
from hvfc_viewer.rig.robot import MARKER_RADIUS, TORQUE_LIMITS
from hvfc_viewer.rig.scene import CameraConfig, SceneConfig, SurfaceConfig
from hvfc_viewer.rig.vision import detect_marker
from hvfc_viewer.rig.world import HAND, TOOL_SITE


def random_states(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        dq = rng.normal(0.0, 1.0, 7)
        yield q, dq


def mujoco_terms(plant, q, dq):
    m, d = plant.model, plant.data
    d.qpos[:], d.qvel[:] = q, dq
    mujoco.mj_forward(m, d)
    M = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, M)
    h = d.qfrc_bias.copy()
    site = m.site(TOOL_SITE).id
    J = np.zeros((3, 7))
    mujoco.mj_jacSite(m, d, J, None, site)
    Jdot = np.zeros((3, 7))
    mujoco.mj_jacDot(m, d, Jdot, None, d.site_xpos[site], m.body(HAND).id)
    x = d.site_xpos[site].copy()
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    g = d.qfrc_bias.copy()
    return M, h, g, J, Jdot, x


def test_pinocchio_matches_mujoco_at_random_states(plant, robot):
    worst = {k: 0.0 for k in ("M", "g", "Cdq+g", "x", "J", "Jdot", "Jdot dq")}
    for q, dq in random_states(robot, 60):
        M, h, g, J, dJ, x = mujoco_terms(plant, q, dq)
        t = robot.terms(q, dq)
        for key, a, b in (("M", t.M, M), ("g", t.g, g), ("Cdq+g", t.C @ dq + t.g, h),
                          ("x", t.x, x), ("J", t.J, J), ("Jdot", t.dJ, dJ),
                          ("Jdot dq", t.dJdq, dJ @ dq)):
            worst[key] = max(worst[key], float(np.max(np.abs(a - b))))
        np.testing.assert_allclose(t.Minv @ M, np.eye(7), atol=1e-8)
    assert max(worst.values()) < 1e-8, worst
    plant.reset()


def test_plant_has_panda_limits(plant, robot):
    m = plant.model
    assert m.nu == 7 and m.nq == 7
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], TORQUE_LIMITS)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 0], -TORQUE_LIMITS)
    np.testing.assert_allclose(m.jnt_range[:, 0], robot.q_lower)
    np.testing.assert_allclose(m.jnt_range[:, 1], robot.q_upper)
    assert m.jnt_limited.all()
    # the hand is its own body between the wrist sensor and the tool
    assert m.body_parentid[m.body(HAND).id] == m.body("panda_link8").id
    assert plant.info.mesh_triangles > 5000  # the Panda's visual meshes, not boxes


def test_camera_model_matches_mujoco_pose(plant):
    cfg = plant.scene.camera
    a = plant.camera_model()
    b = PinholeCamera.from_pose(cfg.position, cfg.look_at, cfg.fovy_deg, cfg.width, cfg.height)
    np.testing.assert_allclose(a.cRb, b.cRb, atol=1e-9)
    np.testing.assert_allclose(a.ctb, b.ctb, atol=1e-9)
    np.testing.assert_allclose(a.position, cfg.position, atol=1e-9)
    assert a.cRb @ a.cRb.T == pytest.approx(np.eye(3), abs=1e-12)


@pytest.mark.slow
def test_detected_marker_matches_projection(plant, robot):
    rng = np.random.default_rng(3)
    errors, tried = [], 0
    while len(errors) < 12 and tried < 80:
        tried += 1
        q = np.clip(plant.scene.q0 + rng.uniform(-0.3, 0.3, 7), robot.q_lower, robot.q_upper)
        plant.data.qpos[:] = q
        mujoco.mj_forward(plant.model, plant.data)
        if plant.marker_visible_fraction() < 0.95:  # marker hidden by the arm: skip
            continue
        det = detect_marker(plant.render())
        assert det.found, f"visible marker not found at q={q}"
        # the projection of Pinocchio's tool tip, independent of MuJoCo's site
        p = plant.camera_model().project(robot.tool_position(q))[:2]
        errors.append(np.linalg.norm(det.pixel - p))
    plant.reset()
    assert len(errors) >= 10, f"only {len(errors)} of {tried} configurations showed the marker"
    assert max(errors) <= 1.0, errors


def test_marker_not_found_is_a_result(plant):
    img = plant.render()
    img[:] = (40, 40, 40)
    det = detect_marker(img)
    assert det.found is False and det.pixel is None
    with pytest.raises(ValueError, match="RGB image"):
        detect_marker(img[..., 0])


def test_image_jacobian_matches_finite_differences(plant):
    cam = plant.camera_model()
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = plant.tool_position() + rng.uniform(-0.2, 0.2, 3)
        p, z = cam.project(x), cam.depth(x)
        A = cam.image_jacobian(p)
        eps = 1e-6
        fd = np.column_stack([(cam.project(x + eps * e) - cam.project(x - eps * e)) / (2 * eps)
                              for e in np.eye(3)])
        np.testing.assert_allclose(A / z, fd, atol=1e-5 * np.abs(fd).max())
        # eq. (5): dz/dx = r_3
        fdz = [(cam.depth(x + eps * e) - cam.depth(x - eps * e)) / (2 * eps) for e in np.eye(3)]
        np.testing.assert_allclose(cam.r3, fdz, rtol=1e-7)
        # eq. (2) with the third row: z is the depth in the camera frame
        assert z == pytest.approx((cam.cRb @ x + cam.ctb)[2] * 1.0, rel=1e-12)
        # the ray through p passes through x
        ray = cam.ray(p)
        assert np.linalg.norm(np.cross(ray, x - cam.position)) < 1e-9


def tool_contact_force(plant: Plant) -> np.ndarray:
    """Summed contact force the environment applies to the hand subtree [N, world]."""
    m = plant.model
    hand = m.body(HAND).id
    hand_subtree = {hand} | {i for i in range(m.nbody) if m.body_parentid[i] == hand}
    total = np.zeros(3)
    for bid, f, _ in plant.contact_forces():
        if bid in hand_subtree:
            total += f
    return total


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (-6.0, 8.0, 0.0)], ids=["flat", "inclined"])
def test_wrist_force_matches_contact_force(robot, rpy):
    # a critically damped contact, so that the open-loop push below is at rest in 1.5 s (the
    # shipped dampratio, 0.3, leaves the arm ringing slowly under a push with no feedback)
    scene = SceneConfig(surface=SurfaceConfig(rpy_deg=rpy, point=(0.62, 0.17, 0.258),
                                              damping_ratio=1.0))
    with Plant(scene, visuals=False) as plant:
        press(plant, robot, 10.0, 1.5)
        assert plant.in_contact()
        n = scene.surface.normal
        F_e = plant.wrist_force()
        F_contact = -tool_contact_force(plant)  # the tool's force on the surface
        np.testing.assert_allclose(F_e, F_contact, atol=0.05)
        assert F_e @ n < -9.0  # into the surface
        assert np.linalg.norm(F_e) == pytest.approx(10.0, abs=0.3)
        # tau_e = -J^T F_e (frictionless: the contact force passes through Q)
        J = robot.terms(plant.data.qpos, np.zeros(7)).J
        np.testing.assert_allclose(plant.external_torque(), -J.T @ F_e, atol=0.02)


def test_wrist_force_compensates_hand_weight_while_moving(robot):
    low = SceneConfig(surface=SurfaceConfig(point=(0.62, 0.17, 0.05)))
    with Plant(low, visuals=False) as plant:
        phase = np.random.default_rng(0).uniform(0, 2 * np.pi, 7)
        amplitude = np.array([3.0, 3.0, 3.0, 3.0, 1.0, 1.0, 1.0])
        worst = 0.0
        for k in range(800):  # free motion, no contact: F_e must stay ~0
            t = robot.terms(plant.data.qpos, plant.data.qvel)
            tau = t.g + t.C @ plant.data.qvel + amplitude * np.sin(6 * k * plant.dt + phase)
            plant.step(tau)
            assert not plant.in_contact()
            worst = max(worst, np.linalg.norm(plant.wrist_force()))
        assert np.linalg.norm(plant.data.qvel) > 0.1
        assert worst < 0.05


def test_contact_stiffness_matches_parameter(robot):
    scene = SceneConfig(surface=SurfaceConfig(rpy_deg=(0.0, 0.0, 0.0), stiffness=5000.0))
    n = scene.surface.normal
    with Plant(scene, visuals=False) as plant:
        depth = []
        for f in (5.0, 15.0):
            press(plant, robot, f, 1.5)
            x = plant.tool_position()
            depth.append(-(n @ (x - np.array(scene.surface.point)) - 0.012))
        k = 10.0 / (depth[1] - depth[0])
        assert k == pytest.approx(5000.0, rel=0.15), (k, depth)


def test_force_on_link5_gives_jacobian_transpose_torque(robot):
    with Plant(visuals=False) as plant:
        f = np.array([0.0, 25.0, -10.0])
        plant.set_disturbance("panda_link5", f)
        t = robot.terms(plant.data.qpos, np.zeros(7))
        plant.step(t.g)  # one step: the sensors describe the state it started from
        J5 = robot.point_jacobian(plant.scene.q0, "panda_link5", robot.link_com("panda_link5"))
        np.testing.assert_allclose(plant.external_torque(), J5.T @ f, atol=1e-9)
        assert np.linalg.norm(J5.T @ f) > 1.0
        plant.set_disturbance(None)
        plant.step(t.g)
        np.testing.assert_allclose(plant.external_torque(), 0.0, atol=1e-12)
        with pytest.raises(ValueError, match="unknown link 'panda_link9'"):
            plant.set_disturbance("panda_link9", f)
        with pytest.raises(ValueError, match="finite"):
            plant.set_disturbance("panda_link5", [np.nan, 0, 0])


def test_gravity_compensation_holds_the_arm(robot):
    with Plant(visuals=False) as plant:
        x0 = robot.tool_position(plant.data.qpos)
        for _ in range(2000):
            plant.step(robot.terms(plant.data.qpos, plant.data.qvel).g)
        drift = np.linalg.norm(robot.tool_position(plant.data.qpos) - x0)
        assert plant.time == pytest.approx(2.0)
        assert drift < 1e-3, drift


def test_camera_that_does_not_see_the_tip_is_refused():
    away = CameraConfig(position=(1.45, 0.65, 1.30), look_at=(2.5, 2.0, 1.3))
    with pytest.raises(ValueError, match="camera: does not see the tool tip"):
        Plant(SceneConfig(camera=away), visuals=False)
    behind = CameraConfig(position=(0.58, 0.16, 0.2), look_at=(0.58, 0.16, -1.0))
    with pytest.raises(ValueError, match="camera: does not see the tool tip.*behind"):
        Plant(SceneConfig(camera=behind), visuals=False)


def test_surface_out_of_reach_is_refused():
    far = SurfaceConfig(point=(2.5, 0.0, 0.2))
    with pytest.raises(ValueError, match="surface: out of reach"):
        Plant(SceneConfig(surface=far), visuals=False)
    inside = SurfaceConfig(point=(0.58, 0.16, 0.30))
    with pytest.raises(ValueError, match="surface: the tool tip starts .* inside"):
        Plant(SceneConfig(surface=inside), visuals=False)


@pytest.mark.parametrize(("make", "message"), [
    (lambda: SurfaceConfig(stiffness=-5.0), "surface.stiffness: must be >= 100"),
    (lambda: SurfaceConfig(point=(0.6, 0.2)), "surface.point: expected 3 numbers"),
    (lambda: SurfaceConfig(friction="high"), "surface.friction: expected a number"),
    (lambda: SurfaceConfig(rpy_deg=(0.0, float("nan"), 0.0)), r"surface.rpy_deg\[1\]: must be"),
    (lambda: CameraConfig(fovy_deg=0.0), "camera.fovy_deg: must be >= 1"),
    (lambda: CameraConfig(width=640.5), "camera.width: expected an integer"),
    (lambda: CameraConfig(fps=0), "camera.fps: must be > 0"),
    (lambda: CameraConfig(look_at=(1.45, 0.65, 1.30)), "camera.look_at: must differ"),
    (lambda: SceneConfig(q0_deg=(0, 0, 0)), "robot.q0_deg: expected 7 numbers"),
    (lambda: Plant(SceneConfig(q0_deg=(105, 35, -95, 10, 80, 140, 10)), visuals=False),
     r"robot.q0_deg\[3\]: 10.0 deg is outside joint 4's limits"),
    (lambda: SurfaceConfig(stiffness=2e6), "surface.stiffness: must be <= 1000000"),
])
def test_malformed_parameters_are_named(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_external_torque_equals_the_contact_forces_applied_at_their_points(robot):
    """The constraint-row route of external_torque is the sum of mj_applyFT of each force of
    contact_forces (frictional contact: normal and tangential rows)."""
    scene = SceneConfig(surface=SurfaceConfig(rpy_deg=(-6.0, 8.0, 0.0), point=(0.62, 0.17, 0.258),
                                              friction=0.3))
    with Plant(scene, visuals=False) as plant:
        m, d = plant.model, plant.data
        press(plant, robot, 10.0, 1.0, direction=np.array([0.3, 0.2, -1.0]) / np.sqrt(1.13))
        assert plant.in_contact() and d.contact.dim[0] == 3
        for _ in range(20):
            press(plant, robot, 10.0, 0.005, direction=np.array([0.3, 0.2, -1.0]) / np.sqrt(1.13))
            expected = np.zeros(7)
            for bid, f, point in plant.contact_forces():
                mujoco.mj_applyFT(m, d, f, np.zeros(3), point, bid, expected)
            assert d.ne == d.nf == d.nl == 0  # the qfrc_constraint route applies here
            np.testing.assert_allclose(plant.external_torque(), expected, rtol=0, atol=1e-12)
            # the per-contact route (taken when other constraint rows are active) agrees
            np.testing.assert_allclose(plant._contact_torque(), expected, rtol=0, atol=1e-12)
        assert np.linalg.norm(expected) > 1.0


def test_external_torque_excludes_joint_limit_forces(robot):
    """In contact at a joint limit the constraint torque holds the limit's force too: tau_e
    must not (the per-contact route is taken then)."""
    with Plant(SceneConfig(), visuals=False) as plant:
        m, d = plant.model, plant.data
        press(plant, robot, 8.0, 1.0)
        assert plant.in_contact()
        q1 = float(d.qpos[0])
        m.jnt_range[0] = (q1 - 1.0, q1 - 0.01)  # joint 1 now 0.01 rad past its upper limit
        press(plant, robot, 8.0, 0.01)
        assert d.ncon >= 1 and d.nl >= 1
        limit_torque = d.qfrc_constraint - plant._contact_torque()
        assert abs(limit_torque[0]) > 1.0 and np.allclose(limit_torque[1:], 0.0, atol=1e-9)
        np.testing.assert_array_equal(plant.external_torque(), plant._contact_torque())


@pytest.mark.parametrize("corner", ["tip", "top-left", "bottom-right"])
def test_window_readout_is_the_full_frames_window(plant, corner):
    """render_window(x0, y0, s) = render()[y0:y0+s, x0:x0+s] up to llvmpipe's rounding
    (one grey level, in under 1 % of the pixels: 0.4 % in the textured floor), and the
    marker found in it is the full frame's."""
    from hvfc_viewer.rig.vision import detect_in_window

    plant.reset()
    full = plant.render().copy()
    W, H, s = full.shape[1], full.shape[0], 81
    det = detect_marker(full)
    x0, y0 = {"tip": (int(det.pixel[0]) - 40, int(det.pixel[1]) - 40), "top-left": (0, 0),
              "bottom-right": (W - s, H - s)}[corner]
    window = plant.render_window(x0, y0, s)
    crop = full[y0:y0 + s, x0:x0 + s].astype(int)
    diff = np.abs(window.astype(int) - crop)
    assert diff.max() <= 1 and np.count_nonzero(diff.max(axis=2)) <= 0.01 * s * s
    np.testing.assert_array_equal(plant.last_image, full)  # the full frame is kept
    if corner == "tip":
        found = detect_in_window(window, x0, y0, W, H)
        assert found is not None
        np.testing.assert_allclose(found.pixel, det.pixel, atol=0.05)
    for bad in ((-1, 0), (W - s + 1, 0), (0, H - s + 1)):
        with pytest.raises(ValueError, match="leaves the 640x480 image"):
            plant.render_window(*bad, s)


def test_the_window_draws_only_what_it_sees(plant):
    """The window renderer leaves out the geoms whose bounds project outside the window;
    its pixels are those of the same window drawn with every geom, exactly, at the tip, in
    the corners and with the arm moved."""
    plant.reset()
    W, H, s = 640, 480, 81
    tip = detect_marker(plant.render()).pixel
    plant.render_window(0, 0, s)
    renderer = plant._window_renderer
    try:
        for q_shift in (0.0, 0.3):
            plant.data.qpos[:7] += q_shift
            for x0, y0 in ((int(tip[0]) - 40, int(tip[1]) - 40), (0, 0), (W - s, H - s),
                           (W // 2, 0)):
                renderer.cull = False
                every = plant.render_window(x0, y0, s)
                renderer.cull = True
                culled = plant.render_window(x0, y0, s)
                np.testing.assert_array_equal(culled, every)
                assert renderer.culled > 0
    finally:
        renderer.cull = True
        plant.reset()


@pytest.mark.parametrize("scale", [1, 2])
def test_depth_render_matches_the_camera_models_geometry(plant, robot, scale):
    """The depth image (what the camera view composites the 3D overlays against) holds each
    pixel's distance along the optical axis: at the tool tip's pixel, the marker sphere's
    front point on the ray through its centre (Pinocchio's tip, the camera model's pose);
    at pixels of the surface, where their rays meet its plane."""
    cam = plant.camera_model()
    depth = plant.render_depth(scale)
    assert depth.shape == (cam.height // scale, cam.width // scale)
    c = robot.tool_position(plant.data.qpos[:7].copy())
    z_c, dist = cam.depth(c), float(np.linalg.norm(c - cam.position))
    u, v = cam.pixel(c)
    at = depth[int((v + 0.5) / scale), int((u + 0.5) / scale)]
    assert abs(at - z_c * (1.0 - MARKER_RADIUS / dist)) < 1e-3 * scale  # (sampled off-centre)
    surface = plant.scene.surface
    for du, dv in ((60, 40), (-60, 50), (80, -30)):  # beside the tip, on the surface
        j, i = int((u + du) / scale), int((v + dv) / scale)  # a pixel of the depth image
        centre = (np.array([j, i]) + 0.5) * scale - 0.5  # its centre in the camera's pixels
        hit = cam.ray_plane_intersection(centre, np.array(surface.point), surface.normal)
        assert hit is not None
        assert abs(depth[i, j] - cam.depth(hit)) < 1e-4, (centre, depth[i, j], cam.depth(hit))


def test_a_ray_meets_the_robot_where_the_camera_sees_it(plant):
    """RobotRaycast against MuJoCo's renderer, at q0: through pixels where the segmentation
    render shows the arm's visual meshes, the camera's ray meets the robot at the depth
    render's distance; through pixels showing the surface or the marker ball (not the
    robot, for a click), nothing of the robot is in front of what the camera sees there;
    a bad ray is an error."""
    from hvfc_viewer.rig.raycast import RobotRaycast

    rc = RobotRaycast(plant.render_model)
    q = plant.data.qpos.copy()
    cam = plant.camera_model()
    m = plant.render_model
    seg = plant._render("segmentation")
    depth = plant.render_depth()
    geom = seg[..., 0]
    is_geom = seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM
    arm = is_geom & np.isin(geom, np.flatnonzero(m.geom_group == 2))
    rest = is_geom & np.isin(geom, [m.geom("surface").id, m.geom("marker").id])
    rng = np.random.default_rng(0)
    checked = {"arm": 0, "rest": 0}
    for name, mask in (("arm", arm), ("rest", rest)):
        vs, us = np.nonzero(mask)
        for k in rng.choice(len(us), size=20, replace=False):
            u, v = float(us[k]), float(vs[k])
            d = cam.ray(np.array([u, v]))
            # interior pixels only: a ray at a silhouette's edge may graze either side
            if not mask[int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2].all():
                continue
            s = rc.distance(q, cam.position, d)
            seen = depth[int(v), int(u)] / (d @ cam.cRb[2])  # [m] along the ray
            if name == "arm":
                assert s == pytest.approx(seen, abs=2e-3)
            else:
                assert s > seen + 1e-3, (u, v, s, seen)
            checked[name] += 1
    assert checked["arm"] >= 10 and checked["rest"] >= 10, checked
    with pytest.raises(ValueError, match="not a finite nonzero vector"):
        rc.distance(q, cam.position, [0.0, 0.0, 0.0])


def test_a_display_frame_at_half_resolution_is_the_full_frame_drawn_smaller(plant):
    """render_display(2): the same projection at half the resolution. The marker found in
    it lands on the full frame's detection (pixel centres: (p + 0.5) * 2 - 0.5), the image
    is the full one averaged 2x2 up to edge aliasing (mean difference under 2 grey levels),
    and the frame vision saw (`last_image`) is left as it was."""
    import cv2

    plant.reset()
    full = plant.render().copy()
    half = plant.render_display(2)
    assert half.shape == (240, 320, 3)
    np.testing.assert_array_equal(plant.last_image, full)
    found = detect_marker(half, min_area=1.0)  # the ball covers a quarter of the pixels
    assert found.found
    np.testing.assert_allclose((found.pixel + 0.5) * 2 - 0.5, detect_marker(full).pixel,
                               atol=0.5)
    averaged = cv2.resize(full, (320, 240), interpolation=cv2.INTER_AREA)
    assert np.abs(averaged.astype(int) - half.astype(int)).mean() < 2.0
    assert plant.render_display(4).shape == (120, 160, 3)
    np.testing.assert_array_equal(plant.render_display(1), full)  # scale 1: render()
    for bad in (0, 3, 7, 2.0, True, "2"):
        with pytest.raises(ValueError, match="display scale"):
            plant.render_display(bad)
