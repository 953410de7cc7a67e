"""The safety layer and the touch: the kernels against their formulas, then the closed loop.

The three failures a new user found (a gentle touch never building force, a click off the
surface, a gain that drove kilonewtons into the surface) have a test each here.
"""

import dataclasses
import itertools
import json
import subprocess
import sys

import numpy as np
import pytest
from test_control import force_params, step_records, write_tick

from hvfc_viewer.control import kernels, layout
from hvfc_viewer.control.law import GAIN_MAX, PAPER_GAINS, Gains
from hvfc_viewer.control.records import CONTROLLER_STATE, LOG_ROW, Packed, size
from hvfc_viewer.control.safety import SafetyConfig
from hvfc_viewer.control.step import STOPPED_BIT, controller_step
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.rig.camera import PinholeCamera
from hvfc_viewer.rig.robot import MARKER_RADIUS, Q0_DEG, TORQUE_LIMITS, PandaModel
from hvfc_viewer.rig.scene import CameraConfig, rpy_matrix
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.runner import run
from hvfc_viewer.sim.scenario import scenario_from_dict

CAM = CameraConfig()
CAMERA = PinholeCamera.from_config(CAM)
Q0 = np.deg2rad(Q0_DEG)


class Step:
    """One call of the loop's compiled step at a chosen state, its inputs kept."""

    def __init__(self, robot, q=Q0, dq=None, F_e=(0.0, 0.0, 0.0), safety=None, f_d=8.0,
                 gains=None):
        self.robot = robot
        self.q, self.dq = np.array(q, float), np.zeros(7) if dq is None else np.array(dq, float)
        self.terms = robot.terms(self.q, self.dq)
        self.p = CAMERA.project(self.terms.x)[:2]
        self.F_e = np.array(F_e, float)
        self.gains = gains or Gains.make()
        sparams = (safety or SafetyConfig()).packed(robot.q_lower, robot.q_upper, 0.001, 300.0)
        self.params, self.state, self.tick = step_records(self.gains, sparams,
                                                          layout.LAW_HVFC, f_d=f_d)
        self.fstate, self.zstate = self.state.fields.controller, self.state.fields.safety
        self.fstate.w = 1.0
        self.last = self.terms.g.copy()

    def __call__(self, seen=True):
        t = self.terms
        self.row = np.full(size(LOG_ROW), np.nan)
        self.state.fields.last = self.last
        write_tick(self.tick, self.p, seen, self.F_e, np.zeros(7), self.p, np.zeros(2),
                   self.q)
        controller_step(t.J, t.M, t.C, t.dJ, t.g, t.x, self.q, self.dq, self.tick.buf,
                        self.params.buf, self.state.buf, self.row)
        self.out = self.tick.fields.law
        return self

    def field(self, name):
        return self.row.view(LOG_ROW)[0][name]

    @property
    def tau(self):
        return self.field("tau")

    @property
    def safety(self):
        return int(self.field("safety"))


# -- the touch -------------------------------------------------------------------------
def test_a_soft_touch_becomes_contact_a_moving_push_does_not():
    """Pressing along zeta by more than half the approach force for 20 ms with the tip
    stalled is contact, though ||F_e|| stays below the 1 N threshold; the same force while
    the tip still moves at the approach speed is not."""
    gains = Gains.make()
    zeta = np.array([0.0, 0.6, -0.8])
    f_a = 10.0 * 0.03 / 1.0  # 0.3 N
    fparams = force_params(8.0).fields
    pressing = 0.9 * f_a * zeta  # 0.27 N along zeta: below 1 N, above f_a / 2
    for moving, expect in ((0.03 * zeta, 0.0), (np.zeros(3), 1.0)):
        state = Packed(CONTROLLER_STATE).fields
        for _ in range(25):
            kernels.force_reference(fparams, state, pressing, zeta, moving,
                                    gains.packed.fields)
        assert state.contact == expect
    state = Packed(CONTROLLER_STATE).fields
    refs = [kernels.force_reference(fparams, state, pressing, zeta, np.zeros(3),
                                    gains.packed.fields) for _ in range(21)]
    assert refs[18] == pytest.approx(f_a) and refs[20] > f_a  # contact at 20 ms: the ramp


# -- the reflexes ----------------------------------------------------------------------
def test_the_force_bound_backs_off_and_pulls_back(robot):
    """||F_e|| above F_max = 3 f_d for 3 ticks: f_d's reference goes to 0 and the designed
    force along u = F_e/||F_e|| is clipped to -gain (||F_e|| - F_max/2), through J^T."""
    quiet = SafetyConfig(max_tip_speed=2.0, joint_margin_deg=1e-9)
    u = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])
    F_e = 30.0 * u  # > 24 N
    s = Step(robot, F_e=F_e, safety=quiet)
    s.fstate.contact, s.fstate.f_ref = 1.0, 8.0
    s()
    s()
    assert s.fstate.reflex == 0.0  # two ticks: not yet (a spike is not a force)
    s()
    assert s.fstate.reflex == 1.0
    assert s.field("f_d_ref") == 0.0
    assert s.safety & (1 << layout.LIMIT_FORCE)
    F_net = s.out.F_net
    a, a_max = F_net @ u, -2.0 * (30.0 - 12.0)
    assert a > a_max  # the law alone still pushes harder than the reflex allows
    expected = s.out.tau + s.terms.J.T @ ((a_max - a) * u)
    np.testing.assert_allclose(s.tau, np.clip(expected, -TORQUE_LIMITS, TORQUE_LIMITS),
                               atol=1e-9)
    # released below F_max / 2: the touch is found again and ramped again
    s.F_e = 11.0 * u
    s()
    assert s.fstate.reflex == 0.0 and s.fstate.contact == 1.0


def test_tip_speed_joint_speed_and_joint_position_reflexes_equal_their_formulas(robot):
    cfg = SafetyConfig()
    dq = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0])  # joint 6 past 2.61 rad/s
    s = Step(robot, dq=dq, safety=cfg)()
    dx = s.terms.J @ dq
    speed = np.linalg.norm(dx)
    assert speed > cfg.max_tip_speed
    brake = -cfg.tip_brake * (speed - cfg.max_tip_speed) * dx / speed
    law_tau = s.out.tau
    expected = law_tau + s.terms.J.T @ brake
    expected[5] -= cfg.joint_brake * (3.0 - 2.61)
    np.testing.assert_allclose(s.tau, np.clip(expected, -TORQUE_LIMITS, TORQUE_LIMITS),
                               atol=1e-9)
    assert s.safety == (1 << layout.LIMIT_TIP_SPEED) | (1 << layout.LIMIT_JOINT_SPEED) | (
        (1 << layout.LIMIT_TORQUE) if np.any(np.abs(expected) > TORQUE_LIMITS) else 0)
    # a joint inside its soft-limit margin is pushed back by the spring
    q = Q0.copy()
    q[5] = robot.q_upper[5] - np.deg2rad(2.0)  # 3 deg into the 5 deg margin
    s2 = Step(robot, q=q, safety=SafetyConfig(max_tip_speed=2.0))()
    push = -cfg.joint_stiffness * np.deg2rad(3.0)
    np.testing.assert_allclose(s2.tau[5] - s2.out.tau[5], push, atol=1e-9)


def test_a_limit_held_trips_a_safe_stop_that_holds(robot):
    """Joint 7 held past its speed limit for more than trip_ms: a safe stop, latched, whose
    torque is gravity compensation plus joint damping; a lone hit never trips."""
    cfg = SafetyConfig(trip_ms=50.0)
    dq = np.zeros(7)
    dq[6] = 3.0  # joint 7 turns the tool about its axis: the tip does not move
    soft = Gains.make(B_d=0.1, K_d=0.1)  # no torque near its limit
    s = Step(robot, dq=dq, safety=cfg, gains=soft)
    for _ in range(50):
        s()
    assert s.zstate.stop == 0.0
    s()
    assert s.zstate.stop == 1.0
    assert layout.REASONS[int(s.zstate.reason)] == "joint speed limit held"
    s()
    stop = s.terms.g - cfg.stop_damping * np.diag(s.terms.M) * dq
    np.testing.assert_allclose(s.tau, np.clip(stop, -TORQUE_LIMITS, TORQUE_LIMITS), atol=1e-12)
    assert s.safety & STOPPED_BIT
    # one hit, then quiet: the count leaks away, no stop
    s = Step(robot, dq=dq, safety=cfg, gains=soft)
    s()
    s.dq[:] = 0.0
    s.terms = robot.terms(s.q, s.dq)
    for _ in range(200):
        s()
    assert s.zstate.stop == 0.0 and s.zstate.held[3] == 0.0


def test_overspeed_and_non_finite_states_stop_at_once(robot):
    dq = np.zeros(7)
    dq[4] = 1.6 * 2.61
    s = Step(robot, dq=dq)()
    assert layout.REASONS[int(s.zstate.reason)] == "a joint at 1.5 times its speed limit"
    q = Q0.copy()
    s = Step(robot, q=q)
    s.q[2] = np.nan
    s()
    assert s.zstate.stop == 1.0
    assert layout.REASONS[int(s.zstate.reason)] == "non-finite state"
    assert np.all(np.isfinite(s.tau))


def test_a_singular_jacobian_is_damped_never_nan(robot):
    """J of rank 2 (a row duplicated): Lambda stays bounded by 1 / LAMBDA_EIG_MIN and the
    torque is finite; a well-conditioned J is untouched (the law equals its formulas,
    tests/test_control.py)."""
    s = Step(robot)
    t = s.terms
    J = t.J.copy()
    J[2] = J[1]
    tick = s.tick
    write_tick(tick, s.p, True, np.zeros(3), np.zeros(7), s.p, np.zeros(2), s.q)
    tick.fields.refs.F_d = (0.0, 0.0, 8.0)
    tick.fields.k_s, tick.fields.k_f = 1.0, 1.0
    tick.fields.law.zeta = np.nan
    kernels.law(J, t.M, t.C, t.dJ, t.g, t.x, s.q, s.dq, tick.buf, Gains.make().packed.buf,
                CAMERA.packed, True)
    out = tick.at("law")
    assert np.all(np.isfinite(out))
    Lam = tick.fields.law.Lambda
    assert np.linalg.eigvalsh(Lam).max() <= 1.0 / kernels.LAMBDA_EIG_MIN * (1 + 1e-9)
    assert kernels._smallest_eigenvalue(2.0, 0.0, 0.0, 3.0, 0.0, 4.0) == pytest.approx(2.0)
    A = np.array([[2.0, 0.3, -0.1], [0.3, 1.0, 0.2], [-0.1, 0.2, 0.5]])
    assert kernels._smallest_eigenvalue(2.0, 0.3, -0.1, 1.0, 0.2, 0.5) == pytest.approx(
        np.linalg.eigvalsh(A).min(), abs=1e-12)


# -- gains and targets from files ------------------------------------------------------
def hvfc_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(("toml", "message"), [
    ("[controller]\nK_s = 0.5\n", "controller.K_s: must be <= 0.002, got 0.5"),
    ("[controller]\nk_f = 3\n", "controller.k_f: must be <= 2.0, got 3"),
    ("[controller]\nB_d = 40\n", "controller.B_d: must be <= 16.0 (joint 1), got 40"),
    ("[target]\npixel = [20, 20]\n", "target.pixel: pixel (20, 20) is off the surface"),
    ("[target]\nellipse_p1 = [200, 260]\nellipse_p2 = [560, 330]\n",
     "target.ellipse_p1, target.ellipse_p2: the ellipse leaves the admissible set"),
    ("[safety]\nmax_force_N = 9\n", "force.f_d: 8 N is too close to safety.max_force_N"),
    ("[force]\nf_d = 200\n", "force.f_d: must be <= 30.0, got 200 (admissible: 0.5 to 30 N)"),
    ("[safety]\nmax_force_N = 1e308\n", "safety.max_force_N: must be <= 90.0, got 1e+308"),
    ("[[disturbance]]\nforce = [0, 1e9, 0]\n", "disturbance[0].force: at most 100 N"),
    ("[sensors]\ntau_e = \"guess\"\n", "sensors.tau_e: expected one of ('exact', 'observer')"),
    ("[[occlusion]]\nstart = 2\nstop = 1\n", "occlusion[0].stop: must be after start"),
    ("[surface]\npoint = [0.5826, 0.1577, 0.2800]\nrpy_deg = [-20, 0, 0]\n",
     "surface: it cuts through the robot at q0 (panda_hand starts"),
])
def test_bad_gains_targets_and_keys_exit_2_naming_them(tmp_path, toml, message):
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    r = hvfc_cli("run", str(f), "--vision", "project", "--duration", "0.1")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert message in r.stderr, r.stderr


def test_no_force_bound_is_above_three_times_the_largest_admissible_f_d():
    """f_d = 200 N or 1e308 from the page used to be taken, and 3 f_d with it (|F_e|
    reached 111-114 N): now the set point is refused outside F_D_RANGE, in a file and
    from the page alike, and a fixed bound is at most 3 x its top."""
    from hvfc_viewer.control.law import F_D_RANGE
    from hvfc_viewer.control.safety import FORCE_BOUND_FACTOR, MAX_FORCE_BOUND_N

    assert MAX_FORCE_BOUND_N == FORCE_BOUND_FACTOR * F_D_RANGE[1] == 90.0
    for value in (F_D_RANGE[0] - 1e-9, F_D_RANGE[1] * (1 + 1e-12), 200.0, 1e308, -8.0,
                  0.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=r"^force\.f_d: .* \(admissible: 0.5 to 30 N\)"):
            scenario_from_dict({"force": {"f_d": value}})
    with pytest.raises(ConfigError, match="safety.max_force_N: must be <= 90.0"):
        SafetyConfig(max_force_N=90.001)
    loop = Loop.from_scenario(scenario_from_dict({"duration": 0.01}), vision="project", log=False)
    try:
        for value in (200.0, 1e308, 0.49, "8", True):
            with pytest.raises(ConfigError, match=r"^f_d: .* \(admissible: 0.5 to 30 N\)"):
                loop.f_d = value
        assert loop.f_d == 8.0
        for value in F_D_RANGE:
            loop.f_d = value
            assert loop.force_bound == FORCE_BOUND_FACTOR * value <= MAX_FORCE_BOUND_N
    finally:
        loop.plant.close()
    assert SafetyConfig(max_force_N=90.0).force_bound(F_D_RANGE[1]) == 90.0


def test_the_gain_ranges_are_the_sliders():
    from hvfc_viewer.app.controls import BD_SCALE_MAX, KD_SCALE_MAX

    assert BD_SCALE_MAX == 2.0 and KD_SCALE_MAX == 5.0
    Gains.make(**{k: v for k, v in GAIN_MAX.items()})  # the ends themselves are valid
    with pytest.raises(ConfigError, match="controller.K_v: must be <= 100.0"):
        Gains.make(K_v=101.0)


# -- the closed loop (slow) ------------------------------------------------------------
@pytest.mark.slow
def test_a_gentle_touch_builds_the_force():
    """The issue's example: the surface 2 cm below the tip, horizontal; the touch lands
    below 1 N. It used to rest at 0.3-1 N for ever (7.6 N error at 12 s)."""
    sc = scenario_from_dict({"duration": 12.0, "surface": {"point": [0.58, 0.161, 0.277],
                                                           "rpy_deg": [0, 0, 0]}})
    m = run(sc, vision="project")
    assert m["force_error_final_N"] < 0.3
    assert m["contact_fraction"] == 1.0 and m["impact_force_max_N"] < 9.0


TIP0 = PandaModel().tool_position(Q0)
CAMERAS = {"default": {}, "left": {"position": [1.2, -0.55, 1.25], "look_at": [0.45, 0.12, 0.3]}}
# Rolls beyond -10 deg cut through the hand at a 2 mm gap: refused by the scene check (above)
TILTS = ((0, 0, 0), (20, 0, 0), (-10, 0, 0), (0, 20, 0), (0, -20, 0))


@pytest.mark.slow
@pytest.mark.parametrize("camera", CAMERAS)
def test_every_touch_reaches_f_d(camera):
    """Surfaces 2-20 mm below the tip, horizontal, rolled or pitched, two camera poses:
    | ||F_e|| - f_d | < 0.3 N from f_d / ramp + 2 s after the first touch on."""
    failures = []
    for gap, rpy in itertools.product((0.002, 0.005, 0.01, 0.02), TILTS):
        n = rpy_matrix(rpy)[:, 2]
        point = TIP0 - (MARKER_RADIUS + gap) * n
        sc = scenario_from_dict({"duration": 5.0, "camera": CAMERAS[camera],
                                 "surface": {"point": point.tolist(), "rpy_deg": list(rpy)}})
        loop = Loop.from_scenario(sc, vision="project")
        try:
            for _ in range(5000):
                loop.tick()
        finally:
            loop.plant.close()
        a = loop.log.arrays()
        touched = np.flatnonzero(a["contact"] > 0.5)
        assert touched.size, (gap, rpy)
        deadline = a["t"][touched[0]] + 8.0 / 20.0 + 2.0
        err = np.abs(np.linalg.norm(a["F_e_true"], axis=1) - 8.0)[a["t"] >= deadline]
        assert err.size > 900
        if err.max() >= 0.3:
            failures.append((gap, rpy, float(err.max())))
    assert not failures


SLIDER_ENDS = {"K_s": (1e-5, GAIN_MAX["K_s"]), "K_v": (1.0, GAIN_MAX["K_v"]),
               "K_I": (1.0, GAIN_MAX["K_I"]), "k_f": (0.1, GAIN_MAX["k_f"]),
               "B_d": (0.1, 2.0), "K_d": (0.1, 5.0)}


def _slider_cases():
    cases = [{k: v} for k, ends in SLIDER_ENDS.items() for v in ends]
    cases.append({k: ends[1] for k, ends in SLIDER_ENDS.items()})
    cases.append({k: ends[0] for k, ends in SLIDER_ENDS.items()})
    cases.append({"K_s": GAIN_MAX["K_s"], "K_v": 1.0, "K_I": 1.0})  # a limit cycle
    return cases


@pytest.mark.slow
def test_the_force_never_passes_the_bound_with_the_sliders_at_their_ends():
    """Every slider at either end, alone and all together (f_d = 8 N): the contact force
    stays below safety.max_force_N (3 f_d = 24 N), and a run either converges or the safety
    layer stops it."""
    outcomes = []
    for case in _slider_cases():
        ctrl = {k: (np.array(PAPER_GAINS[k]) * v).tolist() if k in ("B_d", "K_d") else v
                for k, v in case.items()}
        m = run(scenario_from_dict({"duration": 6.0, "controller": ctrl}), vision="project")
        outcomes.append((json.dumps(case), m["force_max_N"], m["safety_stops"],
                         m["pixel_error_final_px"], m["force_error_final_N"]))
        assert m["force_max_N"] < m["force_bound_N"] == 24.0, outcomes[-1]
        converged = m["pixel_error_final_px"] < 1.0 and m["force_error_final_N"] < 0.3
        assert converged or m["safety_stops"] == 1, outcomes[-1]
    # the under-damped corner (K_s at its top, K_v and K_I at their bottoms) limit-cycles
    # against the tip speed limit: the safety layer stops it
    assert outcomes[-1][2] == 1


@pytest.mark.slow
def test_a_safe_stop_holds_the_arm_is_counted_and_reset_clears_it():
    """A push that drives the arm past a speed limit for longer than trip_ms (the largest
    a scenario admits, DISTURBANCE_MAX_N = 100 N, on link 4) trips a safe stop: the arm
    comes to rest under gravity compensation and damping, the metrics count it, and reset
    clears it (the loop runs on)."""
    sc = scenario_from_dict({"duration": 6.0, "disturbance": [
        {"link": 4, "force": [0.0, -100.0, 0.0], "start": 3.0, "stop": 3.6}]})
    loop = Loop.from_scenario(sc, vision="project")
    try:
        for _ in range(5500):
            loop.tick()
        assert loop.stopped and loop.safety_reason.endswith("held")
        a = loop.log.arrays()
        stop = np.argmax(a["safety"].astype(int) & STOPPED_BIT)
        assert 3.0 < a["t"][stop] < 3.6
        dq_end = np.abs(a["dq"][-200:]).max()
        assert dq_end < 0.01  # at rest, holding (1.7 s after the push ended)
        s = loop.snapshot()
        assert s.stopped and s.safety_reason == loop.safety_reason
        loop.reset()
        assert not loop.stopped and loop.safety_stops == 1
        for _ in range(500):
            loop.tick()
        assert not loop.stopped and loop.steps == 500
    finally:
        loop.plant.close()


@pytest.mark.slow
def test_unstable_gains_beyond_the_range_are_caught():
    """Built past the validation (Gains' constructor takes any arrays): the nullspace damping
    at 6x the paper's (the wrist past its discrete-time limit) and K_s = 0.5 (the file that
    once gave 26 kN) both end in a safe stop, with no kilonewtons."""
    sc = scenario_from_dict({"duration": 4.0})
    base = sc.gains
    for gains in (dataclasses.replace(base, B_d=np.array(PAPER_GAINS["B_d"]) * 6.0),
                  dataclasses.replace(base, K_s=np.full(3, 0.5))):
        m = run(dataclasses.replace(sc, gains=gains), vision="project")
        assert m["safety_stops"] == 1 and m["force_max_N"] < 24.0, m
