"""The extended law against its formulas and its goals; the paper's laws unchanged by it; and
the loop's stability, from its linearisation at contact equilibria."""

import itertools
import json
import pathlib

import numpy as np
import pytest

from hvfc_viewer.control.extended import (
    GRAZE_MAX,
    ExtendedGains,
    axis_hold_torque,
    extended_force,
    grazing_scale,
    touch_down_damping,
    touch_down_scale,
)
from hvfc_viewer.control.law import Gains, Measurements, References, hvfc, pvfc
from hvfc_viewer.control.records import CONTROLLER_STATE, Packed
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.rig.camera import PACKED_RECORD as CAMERA_RECORD
from hvfc_viewer.rig.camera import PinholeCamera
from hvfc_viewer.rig.robot import MARKER_RADIUS, Q0_DEG, PandaModel
from hvfc_viewer.rig.scene import CameraConfig, rpy_matrix
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.runner import compute_metrics, force_errors_since_contact, run
from hvfc_viewer.sim.scenario import load_scenario, scenario_from_dict

CAM = CameraConfig()
CAMERA = PinholeCamera.from_config(CAM)
REFERENCE = pathlib.Path(__file__).parent / "data" / "paper_law_torques.json"


def test_the_papers_laws_are_unchanged(robot):
    """hvfc and pvfc at three fixed states give the torques the implementation gave before
    the extended law and the safety layer existed (tests/data), within 1e-12."""
    for case in json.loads(REFERENCE.read_text())["cases"]:
        q, dq = np.array(case["q"]), np.array(case["dq"])
        terms = robot.terms(q, dq)
        meas = Measurements(q, dq, np.array(case["p"]), np.array(case["F_e"]),
                            np.array(case["tau_e"]))
        ref = References(np.array(case["p_d"]), np.array(case["F_d"]), np.array(case["q_d"]))
        for law, name in ((hvfc, "hvfc"), (pvfc, "pvfc")):
            tau = law(terms, meas, ref, Gains.make(), CAMERA).tau
            np.testing.assert_allclose(tau, case[name], rtol=0, atol=1e-12)


def test_the_feed_forward_moves_the_image_as_the_target_moves(robot):
    """dx_d solves [a_1; a_2; zeta] dx_d = [z du_d; z dv_d; 0]: moving the tip by dx_d h moves
    its pixel by dp_d h (eq. 4) and not along the line of sight; F_ff is the damping it
    cancels, (K_v + (I - zeta zeta^T) K_I) dx_d."""
    q = np.deg2rad(Q0_DEG)
    x = robot.tool_position(q)
    p_d = CAMERA.project(x)[:2]
    dp_d = np.array([12.0, -7.0])  # [px/s]
    zeta = CAMERA.ray(p_d)
    gains = Gains.make(K_v=[9.0, 10.0, 11.0], K_I=[30.0, 34.0, 38.0])
    xp = ExtendedGains(K_ff=1.0, K_o=0.0, B_o=0.0).packed(np.array([0.0, 0.0, -1.0]),
                                                          0.001).fields
    xp.ff_rate = 1e9  # no rate limit here
    dF = np.empty(3)
    cam = CAMERA.packed.view(CAMERA_RECORD)[0]
    extended_force(xp, x, p_d, dp_d, zeta, gains.packed.fields, cam, np.zeros(3), dF)
    P = np.eye(3) - np.outer(zeta, zeta)
    # recover dx_d from dF: dF = (K_v + P K_I) dx_d
    dx_d = np.linalg.solve(np.diag(gains.K_v) + P @ np.diag(gains.K_I), dF)
    h = 1e-4
    moved = CAMERA.project(x + h * dx_d)[:2]
    np.testing.assert_allclose((moved - p_d) / h, dp_d, rtol=1e-3)
    assert abs(zeta @ dx_d) < 1e-12
    # rate-limited: from rest, at most FF_RATE dt a tick
    xp.ff_rate = 0.02
    last = np.zeros(3)
    extended_force(xp, x, p_d, dp_d, zeta, gains.packed.fields, cam, last, dF)
    assert np.abs(dF).max() == pytest.approx(0.02) and np.array_equal(last, dF)


SURFACE_N = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])  # a tilted one


def _slide_on_surface(speed=0.05):
    """A tip sliding along the tilted surface SURFACE_N, pressed with 8 N, mu = 0.3: the
    tip's velocity [m/s] and the force it applies F_e [N] (normal and friction)."""
    slide = np.cross(SURFACE_N, [1.0, 0.0, 0.0])
    slide *= speed / np.linalg.norm(slide)
    return slide, -8.0 * SURFACE_N - 0.3 * 8.0 * slide / speed


def test_the_surface_s_normal_is_read_from_the_force_without_the_friction():
    """In contact, the normal starts as F_e's direction (tilted by the friction), then F_e
    without its part along the sliding: within 0.5 deg after 0.5 s of sliding; a weight 1
    seen from the front, 0 seen near edge-on; out of contact 0, and forgotten."""
    from hvfc_viewer.control.extended import SURFACE_MIN_SIGHT, surface_normal

    xp = ExtendedGains().packed(np.array([0.0, 0.0, -1.0]), 0.001).fields
    state = Packed(CONTROLLER_STATE).fields
    slide, F_e = _slide_on_surface()
    zeta, out = -SURFACE_N, np.empty(3)

    def tilt():
        return np.degrees(np.arccos(min(1.0, abs(out @ SURFACE_N))))

    x = np.array([0.5, 0.1, 0.3])
    assert surface_normal(xp, state, 1.0, F_e, x, slide, zeta, out) == 1.0
    assert tilt() == pytest.approx(np.degrees(np.arctan(0.3)), abs=1e-6)  # F_e's own
    for _ in range(500):
        x = x + slide * 0.001
        weight = surface_normal(xp, state, 1.0, F_e, x, slide, zeta, out)
    assert weight == 1.0 and tilt() < 0.5
    edge_on = np.cross(SURFACE_N, slide)
    edge_on = edge_on / np.linalg.norm(edge_on) + 0.5 * SURFACE_MIN_SIGHT * SURFACE_N
    assert surface_normal(xp, state, 1.0, F_e, x, slide, edge_on / np.linalg.norm(edge_on),
                          out) == 0.0
    assert surface_normal(xp, state, 0.0, F_e, x, slide, zeta, out) == 0.0
    assert np.all(np.asarray(state.normal) == 0.0)


def _tick_in_contact(rng, zeta):
    """A TICK record with the law's terms a surface-frame step reads, random."""
    from hvfc_viewer.control.records import TICK

    t = Packed(TICK).fields
    t.k_s, t.k_f = 0.7, 3.0  # (the press's and the grazing views' scales)
    t.law.zeta = zeta
    t.law.p_tilde, t.law.eta = rng.normal(0, 20, 2), rng.uniform(-0.3, 0.3, 2)
    t.law.dx, t.law.F_tilde = rng.normal(0, 0.05, 3), rng.normal(0, 2.0, 3)
    A = rng.normal(size=(3, 3))
    t.law.Lambda = A @ A.T + 2.0 * np.eye(3)
    return t


def test_the_surface_frame_splits_along_the_normal_what_hvfc_splits_along_zeta():
    """HVFC's F_net plus the surface frame's dF: the vision force slid along zeta into the
    surface's plane (the same force across zeta, none along n), the force loop along n with
    k_f unscaled, K_I's damping across n; and the tangent acceleration: what is not the
    force loop or the damping along n accelerates the tip in the surface's plane only."""
    from hvfc_viewer.control.extended import surface_frame_force, tangent_acceleration

    rng = np.random.default_rng(7)
    zeta = CAMERA.ray(np.array([300.0, 250.0]))
    n = SURFACE_N
    gains = Gains.make(K_v=[9.0, 10.0, 11.0], K_I=[30.0, 34.0, 38.0], k_f=0.8)
    g, cam = gains.packed.fields, CAMERA.packed.view(CAMERA_RECORD)[0]
    t = _tick_in_contact(rng, zeta)
    o = t.law
    Ks = np.asarray(gains.K_s)[:2] * t.k_s
    Ksp = Ks * np.asarray(o.p_tilde)
    R = CAMERA.R
    V = R[0] * Ksp[0] + R[1] * Ksp[1] - R[2] * (np.asarray(o.eta) @ Ksp)  # Property 1
    KI, Ft, dx = np.asarray(gains.K_I), np.asarray(o.F_tilde), np.asarray(o.dx)
    Z, N = np.outer(zeta, zeta), np.outer(n, n)
    hvfc_net = -(np.asarray(gains.K_v) * dx + V + 0.8 * 3.0 * Z @ Ft + (np.eye(3) - Z) @ (KI * dx))
    dF = np.zeros(3)
    surface_frame_force(t, g, cam, n, 1.0, dF)
    vision = hvfc_net + dF + np.asarray(gains.K_v) * dx + 0.8 * N @ Ft + (np.eye(3) - N) @ (KI * dx)
    assert abs(n @ vision) < 1e-12  # presses on nothing
    np.testing.assert_allclose((np.eye(3) - Z) @ -vision, (np.eye(3) - Z) @ V, atol=1e-12)
    half = np.zeros(3)
    surface_frame_force(t, g, cam, n, 0.5, half)
    np.testing.assert_allclose(half, 0.5 * dF, atol=1e-15)
    o.F_net = hvfc_net
    tangent_acceleration(t, g, n, 1.0, np.asarray(o.F_net), dF)
    normal = -(0.8 * (n @ Ft) + n @ (np.asarray(gains.K_v) * dx))
    rest = hvfc_net + dF - normal * n
    assert abs(n @ np.linalg.solve(np.asarray(o.Lambda), rest)) < 1e-12


def test_in_contact_the_feed_forward_slides_in_the_surface_s_plane(robot):
    """With the surface's normal n for zeta, dx_d solves [a_1; a_2; n] dx_d = [z du_d;
    z dv_d; 0]: the tip's pixel moves by dp_d and the tip stays on the surface."""
    q = np.deg2rad(Q0_DEG)
    x = robot.tool_position(q)
    p_d = CAMERA.project(x)[:2]
    dp_d = np.array([12.0, -7.0])  # [px/s]
    zeta = CAMERA.ray(p_d)
    n = SURFACE_N
    gains = Gains.make(K_v=[9.0, 10.0, 11.0], K_I=[30.0, 34.0, 38.0])
    xp = ExtendedGains(K_ff=1.0, K_o=0.0, B_o=0.0).packed(np.array([0.0, 0.0, -1.0]),
                                                          0.001).fields
    xp.ff_rate = 1e9
    cam = CAMERA.packed.view(CAMERA_RECORD)[0]
    dF = np.empty(3)
    extended_force(xp, x, p_d, dp_d, n, gains.packed.fields, cam, np.zeros(3), dF)
    P = np.eye(3) - np.outer(n, n)
    v = np.linalg.solve(np.diag(gains.K_v) + P @ np.diag(gains.K_I), dF)
    h = 1e-4
    np.testing.assert_allclose((CAMERA.project(x + h * v)[:2] - p_d) / h, dp_d, rtol=1e-3)
    assert abs(n @ v) < 1e-12 and abs(zeta @ v) > 1e-4  # on the surface, off zeta's plane


def test_out_of_contact_the_tip_reaches_the_surface_no_faster_than_v_touch():
    """Out of contact, the speed above v_touch is damped (B_TOUCH): none below it, none in
    contact, none with v_touch = 0."""
    from hvfc_viewer.control.extended import B_TOUCH, touch_speed_limit

    xp = ExtendedGains(v_touch=0.05).packed(np.array([0.0, 0.0, -1.0]), 0.001).fields
    fast, slow = np.array([0.06, -0.08, 0.0]), np.array([0.03, 0.0, -0.02])
    dF = np.zeros(3)
    touch_speed_limit(xp, 0.0, fast, dF)
    np.testing.assert_allclose(dF, -B_TOUCH * (1.0 - 0.05 / 0.1) * fast, rtol=1e-12)
    for in_contact, dx in ((0.0, slow), (1.0, fast)):
        dF = np.zeros(3)
        touch_speed_limit(xp, in_contact, dx, dF)
        assert np.all(dF == 0.0)
    xp.v_touch = 0.0
    touch_speed_limit(xp, 0.0, fast, dF)
    assert np.all(dF == 0.0)


def test_the_axis_hold_acts_in_the_nullspace_only(robot):
    """N^T J_w^T (K_o (a x a_0) - B_o w) leaves the tip's acceleration untouched:
    J M^-1 tau_o = 0."""
    rng = np.random.default_rng(3)
    q = np.deg2rad(Q0_DEG) + rng.uniform(-0.2, 0.2, 7)
    dq = rng.normal(0, 0.3, 7)
    terms = robot.terms(q, dq)
    axis, Jw = robot.tool_axis_terms()
    Lam = hvfc(terms, Measurements(q, dq, np.zeros(2), np.zeros(3), np.zeros(7)),
               References(np.zeros(2), np.zeros(3), q), Gains.make(), CAMERA).Lambda
    xp = ExtendedGains(K_o=5.0, B_o=1.0).packed(axis + np.array([0.1, -0.05, 0.0]),
                                                0.001).fields
    tau = np.zeros(7)
    axis_hold_torque(xp, terms.M, terms.J, Jw, axis, dq, Lam, tau)
    assert np.linalg.norm(tau) > 0.05
    np.testing.assert_allclose(terms.J @ np.linalg.solve(terms.M, tau), 0.0, atol=1e-12)


def test_the_touch_down_terms_act_only_while_the_force_ramps_up():
    """Press, then slide: the vision scale (f_ref / f_d)^2 while the reference ramps up in
    contact, reached from 1 at 1 / T_press at most, back to 1 at once; the touch-down
    damping -B_t zeta zeta^T dx over the same span."""
    dt = 0.001
    xp = ExtendedGains(T_press=0.4, B_t=5.0).packed(np.array([0.0, 0.0, -1.0]), dt).fields
    state = Packed(CONTROLLER_STATE).fields  # its `press` is 1 - the scale
    assert touch_down_scale(xp, state, 0.3, 8.0) == 1.0  # no contact yet
    state.contact = 1.0
    scales = [touch_down_scale(xp, state, 0.3, 8.0) for _ in range(500)]
    np.testing.assert_allclose(np.diff(scales[:100]), -dt / 0.4, rtol=1e-9)
    assert scales[-1] == pytest.approx(1.0 - (1.0 - (0.3 / 8.0) ** 2))
    assert touch_down_scale(xp, state, 8.0, 8.0) == 1.0  # f_d reached
    off = ExtendedGains(press_first=False).packed(np.zeros(3), dt).fields
    fresh = Packed(CONTROLLER_STATE).fields
    fresh.contact = 1.0
    assert touch_down_scale(off, fresh, 0.3, 8.0) == 1.0
    zeta, dx = np.array([0.0, 0.6, 0.8]), np.array([0.01, -0.02, 0.03])
    dF = np.zeros(3)
    touch_down_damping(xp, 1.0, 4.0, 8.0, zeta, dx, dF)
    np.testing.assert_allclose(dF, -5.0 * (zeta @ dx) * zeta, rtol=1e-12)
    for contact, f_ref in ((0.0, 4.0), (1.0, 8.0)):
        dF = np.zeros(3)
        touch_down_damping(xp, contact, f_ref, 8.0, zeta, dx, dF)
        assert not dF.any()


def test_with_its_terms_off_the_extended_law_is_hvfc():
    sc = scenario_from_dict({"duration": 1.0, "controller": {
        "K_ff": 0.0, "K_o": 0.0, "B_o": 0.0, "press_first": False, "B_t": 0.0,
        "c_graze": 0.0, "surface_frame": False, "v_touch": 0.0}})
    logs = {}
    for law in ("hvfc", "extended"):
        loop = Loop.from_scenario(sc, vision="project", law=law)
        try:
            for _ in range(1000):
                loop.tick()
        finally:
            loop.plant.close()
        logs[law] = loop.log.arrays()
    np.testing.assert_array_equal(logs["hvfc"]["tau"], logs["extended"]["tau"])


def test_the_grazing_scale_is_the_papers_loop_gain_at_c_graze():
    """k_f's scale is (c_graze / c)^2, c = |zeta . F_e| / ||F_e||, below c_graze and in
    contact, at most GRAZE_MAX; 1 elsewhere: out of contact, above c_graze, with no force
    to read a direction from, or with c_graze = 0."""
    xp = ExtendedGains(c_graze=0.1).packed(np.array([0.0, 0.0, -1.0]), 0.001).fields
    zeta = np.array([np.cos(0.04), 0.0, -np.sin(0.04)])  # 0.04 rad above the surface
    F_e = np.array([0.0, 0.0, -8.0])  # normal to it: c = sin(0.04)
    c = np.sin(0.04)
    assert grazing_scale(xp, 1.0, F_e, zeta) == pytest.approx((0.1 / c) ** 2, rel=1e-12)
    flat = np.array([1.0, 0.0, -0.001])
    assert grazing_scale(xp, 1.0, F_e, flat / np.linalg.norm(flat)) == GRAZE_MAX
    assert grazing_scale(xp, 0.0, F_e, zeta) == 1.0  # not in contact
    assert grazing_scale(xp, 1.0, np.array([0.0, 0.0, -0.2]), zeta) == 1.0  # no force
    steep = np.array([0.0, 0.6, -0.8])
    assert grazing_scale(xp, 1.0, F_e, steep) == 1.0  # c = 0.8
    off = ExtendedGains(c_graze=0.0).packed(np.array([0.0, 0.0, -1.0]), 0.001).fields
    assert grazing_scale(off, 1.0, F_e, zeta) == 1.0


def test_extended_gains_are_validated_by_name():
    with pytest.raises(ConfigError, match="controller.K_ff: must be <= 1.5"):
        scenario_from_dict({"controller": {"K_ff": 3.0}})
    with pytest.raises(ConfigError, match="controller.press_first: expected true or false"):
        scenario_from_dict({"controller": {"press_first": 1}})
    with pytest.raises(ConfigError, match="controller.B_t: must be <= 100"):
        scenario_from_dict({"controller": {"B_t": 500.0}})
    with pytest.raises(ConfigError, match="controller.T_press"):
        scenario_from_dict({"controller": {"T_press": -1.0}})
    with pytest.raises(ConfigError, match="controller.c_graze: must be <= 1"):
        scenario_from_dict({"controller": {"c_graze": 2.0}})


# -- grazing views (the grazing sweep's lowest cameras) ------------------------------------
def grazing_scene(elevation_deg: float) -> dict:
    """The grazing sweep's case: the camera 1.415 m from the touch-down point at this
    elevation above a horizontal surface (|zeta . n| = sin(elevation))."""
    c = np.array([0.583, 0.162, 0.257 + MARKER_RADIUS])
    u = np.array([1.45 - 0.583, 0.65 - 0.162, 0.0])
    u /= np.linalg.norm(u)
    e = np.radians(elevation_deg)
    return {"duration": 20.0, "surface": {"point": [0.583, 0.162, 0.257], "rpy_deg": [0, 0, 0]},
            "camera": {"look_at": c.tolist(),
                       "position": (c + 1.415 * (np.cos(e) * u + [0, 0, np.sin(e)])).tolist()},
            "target": {"pixel": [345.0, 239.5]}}


@pytest.mark.slow
@pytest.mark.parametrize("rpy", [(10, -40), (20, -30), (10, -30), (30, -20)],
                         ids=lambda r: f"roll{r[0]}_pitch{r[1]}")
def test_the_extended_law_converges_where_hvfc_does_on_the_slopes_grid(rpy):
    """Goal: converge wherever the sweep finds the paper's law converging. The slopes
    sweep's four HVFC successes nearest to grazing (|zeta . n| = 0.107-0.27), its 20 s runs:
    both laws succeed (final < 1 px and < 0.3 N, not diverged, no safety stop)."""
    from hvfc_viewer.study.sweep import run_case
    from hvfc_viewer.study.sweep_spec import load_spec

    spec = load_spec("slopes")
    case = next(c for c in spec.cases if (c.params["surface.rpy_deg.0"],
                                          c.params["surface.rpy_deg.1"]) == rpy)
    rows = {law: run_case({"case": case.index, "case_id": case.case_id, "law": law,
                           "params": case.params, "doc": case.doc, "vision": spec.vision})
            for law in ("hvfc", "extended")}
    for law, row in rows.items():
        assert row["error"] == "" and row["success"], (law, row)
    assert rows["extended"]["zeta_dot_n_min"] < 0.28


@pytest.mark.slow
@pytest.mark.parametrize("elevation", [1.0, 0.3])
def test_the_extended_law_converges_at_grazing_views_where_hvfc_does_not(elevation):
    """Goal: converge further toward |zeta . n| -> 0 than the paper's law. At 1 deg and
    0.3 deg (|zeta . n| 0.016 and 0.004) the paper's force loop is still ~0.75 and 2.3 N off
    after 20 s; the extended law's (c_graze) is within 0.3 N, the tip on its pixel."""
    sc = scenario_from_dict(grazing_scene(elevation))
    paper, ext = (run(sc, vision="project", law=law) for law in ("hvfc", "extended"))
    assert ext["zeta_dot_n_min"] < 0.02 and ext["link_contact_fraction"] == 0.0
    assert ext["force_error_final_N"] < 0.3 and ext["pixel_error_final_px"] < 1.0, ext
    assert paper["force_error_final_N"] > 0.5, paper


# -- the goals, on the Case 1 ellipse (slow) --------------------------------------------
@pytest.fixture(scope="module")
def case1_runs():
    """Case 1 (mu = 0.3), 16 s (the ellipse from 2 s, errors from 5 s), project vision."""
    out = {}
    for law in ("hvfc", "extended"):
        loop = Loop.from_scenario(scenario_from_dict({**load_scenario("case1_ellipse").doc,
                                        "duration": 16.0}), vision="project", law=law)
        try:
            for _ in range(16000):
                loop.tick()
        finally:
            loop.plant.close()
        out[law] = (compute_metrics(loop, 1.0), loop.log.arrays())
    return out


@pytest.mark.slow
def test_the_extended_law_tracks_the_ellipse(case1_runs):
    """Goal: <= 3 px RMS (the paper's law: ~35 px)."""
    ext, paper = case1_runs["extended"][0], case1_runs["hvfc"][0]
    assert ext["pixel_error_rms_px"] <= 3.0 and paper["pixel_error_rms_px"] > 30.0


@pytest.mark.slow
def test_the_extended_law_wipes_in_contact(case1_runs):
    """Goal: contact >= 99.5 % of the ticks; the raw force-norm error over the wiping
    (from metrics.start, 5 s) <= 1.5 N, only the tool touching. (From the first contact on,
    the touch-down included: the next test.)"""
    m, log = case1_runs["extended"]
    assert m["contact_fraction"] >= 0.995 and m["link_contact_fraction"] == 0.0
    raw, _, _ = force_errors_since_contact(log, 0.001)
    assert raw[log["t"] >= 5.0].max() <= 1.5


@pytest.mark.slow
def test_the_extended_law_holds_the_force_from_the_first_contact_on(case1_runs):
    """Goal (the paper's bound): the raw force-norm error <= 1.5 N from the first contact on,
    the touch-down's impact and force ramp included: no lift-off while the tip slides to
    the ellipse's start (press, then slide; the touch-down damping). HVFC's touch-down
    loses the contact for a tick (~5 N)."""
    m, log = case1_runs["extended"]
    raw, _, since = force_errors_since_contact(log, 0.001)
    assert since.any() and m["force_error_max_N"] <= 1.5 and raw[since].max() <= 1.5
    touched = np.flatnonzero(log["contact"] > 0.5)
    assert np.all(log["contact"][touched[0]:] > 0.5)
    assert case1_runs["hvfc"][0]["force_error_max_N"] > 1.5


TIP0 = PandaModel().tool_position(np.deg2rad(Q0_DEG))


@pytest.mark.slow
def test_every_touch_down_peaks_below_2_f_d():
    """Goal: an impact peak <= 2 f_d from start gaps 0-20 mm on surfaces tilted up to 35 deg
    (those the rig can start: steeper rolls cut through the hand at q0 and are refused)."""
    peaks, refused = [], 0
    for roll, pitch, gap in itertools.product((-35, 0, 35), (-35, 0, 35), (0.0, 0.01, 0.02)):
        n = rpy_matrix((roll, pitch, 0))[:, 2]
        sc = scenario_from_dict({"duration": 3.0, "surface": {
            "point": (TIP0 - (MARKER_RADIUS + gap) * n).tolist(), "rpy_deg": [roll, pitch, 0]}})
        try:
            m = run(sc, vision="project", law="extended")
        except ConfigError as exc:
            assert "cuts through the robot" in str(exc) or "target.pixel" in str(exc)
            refused += 1
            continue
        peaks.append(m["impact_force_max_N"])
    assert len(peaks) >= 10 and max(peaks) <= 16.0, (peaks, refused)


# -- stability -----------------------------------------------------------------------------
BELOW_TIP = [0.58, 0.161, 0.257]


@pytest.mark.slow
@pytest.mark.parametrize("rpy", [(0, 0, 0), (-6, 8, 0), (20, -30, 0)],
                         ids=["horizontal", "default", "grazing"])
def test_the_loop_linearised_at_contact_is_stable(rpy):
    """The monodromy matrix of the loop over three camera frames (study/stability.py), at
    the contact equilibrium each law settles to: every eigenvalue inside the unit circle,
    for the three laws, down to |zeta . n| = 0.2. And the linearisation is the loop: a
    perturbation along an eigenvector decays as lambda^k in the simulation."""
    from hvfc_viewer.study import stability as st

    sc = scenario_from_dict({"duration": 30.0, "target": {"pixel": [370, 300]},
                             "surface": {"rpy_deg": list(rpy), "point": BELOW_TIP}})
    for law in ("hvfc", "pvfc", "extended"):
        loop = Loop.from_scenario(sc, vision="project", law=law, log=False)
        try:
            lin = st.linearise(loop, settle_s=12.0)
            assert np.abs(lin.eigenvalues).max() < 1.0, (law, lin.eigenvalues[:3])
            if law == "hvfc":
                again = Loop.from_scenario(sc, vision="project", law=law, log=False)
                base, z0 = st.settle(again, 12.0, 100)
                lam = lin.eigenvalues[np.argmin(np.abs(np.imag(lin.eigenvalues)) > 1e-9)]
                w, V = np.linalg.eig(lin.Phi)
                v = np.real(V[:, np.argmin(np.abs(w - lam))])
                st._set_state(loop, base, z0)
                ref = [st._run(loop, 100) for _ in range(5)]
                st._set_state(loop, base, z0 + 1e-5 * v / np.linalg.norm(v))
                per = [st._run(loop, 100) for _ in range(5)]
                d = np.linalg.norm(per[-1] - ref[-1]) / 1e-5
                assert d == pytest.approx(abs(np.real(lam)) ** 5, rel=0.02)
        finally:
            loop.plant.close()


def test_the_default_scenario_file_gives_the_extended_laws_defaults():
    """default.toml lists every gain of the extended law at its default (the file is the
    reference of the keys): its [controller] values equal ExtendedGains()'s."""
    import dataclasses

    import tomllib

    from hvfc_viewer.paths import SCENARIOS_DIR

    table = tomllib.loads((SCENARIOS_DIR / "default.toml").read_text())["controller"]
    for f in dataclasses.fields(ExtendedGains):
        assert table[f.name] == getattr(ExtendedGains(), f.name), f.name
