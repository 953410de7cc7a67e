"""The control law against the paper's formulas, identities and properties."""

import numpy as np
import pinocchio as pin
import pytest

from hvfc_viewer.control.law import (
    Gains,
    Measurements,
    References,
    TorqueGuard,
    desired_force,
    hvfc,
    pvfc,
)
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.rig.camera import PinholeCamera
from hvfc_viewer.rig.robot import TORQUE_LIMITS, TORQUE_RATE_LIMIT
from hvfc_viewer.rig.scene import CameraConfig

CAM = CameraConfig()
CAMERA = PinholeCamera.from_config(CAM)


def random_case(robot, rng, scale=0.3):
    q = np.clip(np.deg2rad([105, 35, -95, -130, 80, 140, 10]) + rng.uniform(-scale, scale, 7),
                robot.q_lower, robot.q_upper)
    dq = rng.normal(0, 0.5, 7)
    terms = robot.terms(q, dq)
    p = CAMERA.project(terms.x)[:2] + rng.normal(0, 5, 2)
    meas = Measurements(q=q, dq=dq, p=p, F_e=rng.normal(0, 5, 3), tau_e=rng.normal(0, 2, 7))
    ref = References(p_d=p + rng.normal(0, 40, 2), F_d=rng.normal(0, 8, 3),
                     q_d=q + rng.normal(0, 0.2, 7))
    return terms, meas, ref


def literal_law(terms, meas, ref, gains, cam, project_force):
    """Eqs. (8), (10), (13) written out with every matrix formed, as in the paper."""
    M, C, g, J, dJ = terms.M, terms.C, terms.g, terms.J, terms.dJ
    Minv = np.linalg.inv(M)
    Lam = np.linalg.inv(J @ Minv @ J.T)
    J_N = Minv @ J.T @ Lam
    N = np.eye(7) - J_N @ J
    M_d = M
    q_tilde = meas.q - ref.q_d
    tau_n = -np.linalg.inv(M_d) @ (np.diag(gains.B_d) @ meas.dq + np.diag(gains.K_d) @ q_tilde)
    Omega = Lam @ (J @ Minv @ C - dJ) @ Minv @ J.T @ Lam
    R, r3 = cam.R, cam.R[2]
    p = np.r_[meas.p, 1.0]
    p_tilde = p - np.r_[ref.p_d, 1.0]
    A = R - np.outer(p, r3)
    D = A.T + 0.5 * np.outer(r3, p_tilde)
    Z = np.column_stack([D[:, 0], D[:, 1], r3])
    zeta = np.linalg.inv(Z)[2]
    zeta /= np.linalg.norm(zeta)
    Dbar = D[:, :2]
    Dbar_plus = Dbar @ np.linalg.inv(Dbar.T @ Dbar)
    dx = J @ meas.dq
    F_tilde = meas.F_e - ref.F_d
    force = gains.k_f * (np.outer(zeta, zeta) @ F_tilde if project_force else F_tilde)
    F_c = (-Lam @ dJ @ meas.dq - Lam @ J @ Minv @ meas.tau_e
           - (np.diag(gains.K_v) + Omega) @ dx - force - D @ np.diag(gains.K_s) @ p_tilde
           - Dbar_plus @ Dbar.T @ np.diag(gains.K_I) @ dx)
    return J.T @ F_c + M @ N @ tau_n + C @ meas.dq + g, dict(N=N, D=D, zeta=zeta, Z=Z,
                                                             Omega=Omega, Lam=Lam)


@pytest.mark.parametrize("law,project", [(hvfc, True), (pvfc, False)], ids=["hvfc", "pvfc"])
def test_law_equals_the_literal_formulas(robot, law, project):
    rng = np.random.default_rng(0)
    gains = Gains.make(K_s=[1e-4, 2e-4, 3e-4], K_v=[10, 12, 9], K_I=34, k_f=1.3)
    for _ in range(30):
        terms, meas, ref = random_case(robot, rng)
        out = law(terms, meas, ref, gains, CAMERA)
        tau, lit = literal_law(terms, meas, ref, gains, CAMERA, project)
        np.testing.assert_allclose(out.tau, tau, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(out.N, lit["N"], atol=1e-10)
        np.testing.assert_allclose(out.Omega, lit["Omega"], atol=1e-9)
        np.testing.assert_allclose(out.zeta, lit["zeta"], atol=1e-12)


def test_the_two_laws_differ_only_in_the_force_term(robot):
    rng = np.random.default_rng(5)
    gains = Gains.make()
    terms, meas, ref = random_case(robot, rng)
    a, b = hvfc(terms, meas, ref, gains, CAMERA), pvfc(terms, meas, ref, gains, CAMERA)
    zeta, Ft = a.zeta, a.F_tilde
    np.testing.assert_allclose(a.F_c - b.F_c, gains.k_f * (Ft - zeta * (zeta @ Ft)), atol=1e-10)


def test_property_1(robot):
    rng = np.random.default_rng(1)
    for _ in range(50):
        terms, meas, ref = random_case(robot, rng)
        out = hvfc(terms, meas, ref, Gains.make(), CAMERA)
        D, zeta = out.D, out.zeta
        Z = np.column_stack([D[:, 0], D[:, 1], CAMERA.r3])
        assert np.linalg.matrix_rank(D) == 2
        assert np.linalg.matrix_rank(Z) == 3
        assert np.abs(D[:, 2]).max() < 1e-9 * np.abs(D).max()  # 3rd column of D is 0
        np.testing.assert_allclose(zeta @ D, 0.0, atol=1e-9 * np.abs(D).max())
        assert np.linalg.norm(zeta) == pytest.approx(1.0, abs=1e-14)
        # zeta is the camera ray through the mid pixel eta = (p + p_d) / 2
        eta = 0.5 * (meas.p + ref.p_d)
        np.testing.assert_allclose(zeta, CAMERA.ray(eta), atol=1e-12)
        # Dbar^+ Dbar^T, the vision-subspace projector, is I - zeta zeta^T
        Dbar = D[:, :2]
        P = Dbar @ np.linalg.inv(Dbar.T @ Dbar) @ Dbar.T
        np.testing.assert_allclose(P, np.eye(3) - np.outer(zeta, zeta), atol=1e-10)


def test_nullspace_projector_properties(robot):
    rng = np.random.default_rng(2)
    for _ in range(50):
        terms, meas, ref = random_case(robot, rng, scale=1.0)
        out = hvfc(terms, meas, ref, Gains.make(), CAMERA)
        N, J, M = out.N, terms.J, terms.M
        Minv = np.linalg.inv(M)
        np.testing.assert_allclose(J @ N, 0.0, atol=1e-10)
        np.testing.assert_allclose(N @ Minv @ J.T, 0.0, atol=1e-10)
        np.testing.assert_allclose(N @ N, N, atol=1e-10)
        np.testing.assert_allclose(M @ N, N.T @ M, atol=1e-10)
        # the nullspace torque never reaches the tool: J M^-1 tau_null = 0
        np.testing.assert_allclose(J @ Minv @ out.tau_null, 0.0, atol=1e-10)


def test_lambda_dot_minus_two_omega_is_skew_symmetric(robot):
    rng = np.random.default_rng(3)
    gains = Gains.make()
    for _ in range(20):
        terms, meas, ref = random_case(robot, rng, scale=1.0)
        q, dq = meas.q, meas.dq
        eps = 1e-6

        def lam(qq):
            t = robot.terms(qq, np.zeros(7))
            return np.linalg.inv(t.J @ np.linalg.solve(t.M, t.J.T))

        Lam_dot = (lam(q + eps * dq) - lam(q - eps * dq)) / (2 * eps)
        Omega = hvfc(terms, meas, ref, gains, CAMERA).Omega
        S = Lam_dot - 2 * Omega
        scale = np.abs(Lam_dot).max() + np.abs(Omega).max()
        np.testing.assert_allclose(S + S.T, 0.0, atol=1e-6 * scale)
        assert np.abs(S).max() > 1e-3 * scale  # not trivially zero


def test_jacobian_time_variation_matches_finite_differences(robot):
    rng = np.random.default_rng(4)
    for _ in range(10):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        dq = rng.normal(0, 1, 7)
        eps = 1e-6
        fd = (robot.terms(q + eps * dq, dq).J - robot.terms(q - eps * dq, dq).J) / (2 * eps)
        np.testing.assert_allclose(robot.terms(q, dq).dJ, fd, atol=1e-6)


def test_terms_equal_the_separate_pinocchio_passes(robot):
    """robot.terms reads J, Jdot and x off computeCoriolisMatrix's forward pass and takes
    Jdot dq for the classical acceleration: the same numbers as the dedicated calls."""
    m, f, lwa = robot.model, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED
    rng = np.random.default_rng(6)
    for _ in range(50):
        q, dq = rng.uniform(robot.q_lower, robot.q_upper), rng.normal(0, 1, 7)
        t = robot.terms(q, dq)
        d = m.createData()
        np.testing.assert_array_equal(t.M, pin.crba(m, d, q))
        np.testing.assert_allclose(t.Minv, pin.computeMinverse(m, d, q), rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(t.C, pin.computeCoriolisMatrix(m, d, q, dq))
        np.testing.assert_array_equal(t.g, pin.computeGeneralizedGravity(m, d, q))
        pin.computeJointJacobiansTimeVariation(m, d, q, dq)
        pin.forwardKinematics(m, d, q, dq, np.zeros(7))
        np.testing.assert_array_equal(t.x, pin.updateFramePlacement(m, d, f).translation)
        np.testing.assert_array_equal(t.J, pin.getFrameJacobian(m, d, f, lwa)[:3])
        np.testing.assert_array_equal(t.dJ, pin.getFrameJacobianTimeVariation(m, d, f, lwa)[:3])
        np.testing.assert_allclose(t.dJdq, pin.getFrameClassicalAcceleration(m, d, f, lwa).linear,
                                   rtol=0, atol=1e-12)


def test_terms_own_their_arrays(robot):
    """Pinocchio returns by value: a later call must not change earlier terms."""
    q0 = np.deg2rad([105, 35, -95, -130, 80, 140, 10])
    a = robot.terms(q0, np.full(7, 0.3))
    kept = {k: getattr(a, k).copy() for k in ("M", "Minv", "C", "g", "J", "dJ", "dJdq", "x")}
    robot.terms(q0 + 0.2, np.full(7, -0.5))
    for k, v in kept.items():
        np.testing.assert_array_equal(getattr(a, k), v, err_msg=k)


def test_the_law_with_the_loops_zeta_is_the_same_law(robot):
    from hvfc_viewer.control.law import line_of_sight

    rng = np.random.default_rng(7)
    gains = Gains.make()
    for law in (hvfc, pvfc):
        for _ in range(10):
            terms, meas, ref = random_case(robot, rng)
            a = law(terms, meas, ref, gains, CAMERA)
            b = law(terms, meas, ref, gains, CAMERA, zeta=line_of_sight(CAMERA, meas.p, ref.p_d))
            np.testing.assert_array_equal(a.tau, b.tau)
            np.testing.assert_array_equal(a.zeta, b.zeta)


def test_torque_guard_equals_its_formula():
    """tau = min(max(tau_cmd, lo), hi), lo = max(last - r dt, -limit), hi = min(last + r dt,
    limit): the guard's per-joint arithmetic gives exactly these numbers."""
    rng = np.random.default_rng(8)
    guard = TorqueGuard(TORQUE_LIMITS, TORQUE_RATE_LIMIT, 0.001, np.zeros(7))
    last = guard.last.copy()
    md = TORQUE_RATE_LIMIT * 0.001
    for k in range(3000):
        cmd = last + rng.normal(0, 0.5 if k % 3 else 30.0, 7)
        expected = np.minimum(np.maximum(cmd, np.maximum(last - md, -TORQUE_LIMITS)),
                              np.minimum(last + md, TORQUE_LIMITS))
        tau, refused = guard(cmd)
        assert not refused
        np.testing.assert_array_equal(tau, expected)
        last = expected


def test_desired_force_direction():
    zeta = np.array([0.0, 0.6, -0.8])
    # in contact: along the measured force
    F = desired_force(np.array([0.0, 0.0, -5.0]), zeta, 8.0)
    np.testing.assert_allclose(F, [0, 0, -8.0])
    # before contact: along zeta, away from the camera
    np.testing.assert_allclose(desired_force(np.zeros(3), zeta, 8.0), 8.0 * zeta)
    # in between: a unit direction, magnitude f_d
    assert np.linalg.norm(desired_force(np.array([0.3, 0, -0.2]), zeta, 8.0)) == pytest.approx(8)
    # fixed world direction
    np.testing.assert_allclose(desired_force(np.ones(3), zeta, 8.0, np.array([0, 0, -1.0])),
                               [0, 0, -8.0])


def test_torque_guard_limits_rate_and_nan():
    guard = TorqueGuard(TORQUE_LIMITS, TORQUE_RATE_LIMIT, 0.001, np.zeros(7))
    tau, refused = guard(np.full(7, 500.0))
    assert not refused
    np.testing.assert_allclose(tau, 1.0)  # 1000 Nm/s x 1 ms
    for _ in range(200):
        tau, _ = guard(np.full(7, 500.0))
    np.testing.assert_allclose(tau, TORQUE_LIMITS)
    held, refused = guard(np.array([np.nan, 0, 0, 0, 0, 0, 0]))
    assert refused and guard.rejected == 1
    np.testing.assert_allclose(held, TORQUE_LIMITS)
    held, refused = guard(np.full(7, np.inf))
    assert refused and guard.rejected == 2 and np.all(np.isfinite(held))


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(K_s=-1.0), "controller.K_s: must be > 0"),
    (dict(K_v=[10, 10]), "controller.K_v: expected a number or 3 numbers, got 2"),
    (dict(K_I=float("nan")), "controller.K_I: must be finite"),
    (dict(k_f="one"), "controller.k_f: expected a number"),
    (dict(B_d=[8] * 6), "controller.B_d: expected a number or 7 numbers"),
    (dict(K_d=[4, 4, 4, 4, 2, 2, 0.0]), r"controller.K_d\[6\]: must be > 0"),
])
def test_bad_gains_are_named(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        Gains.make(**kwargs)


def test_inputs_of_the_wrong_shape_are_refused(robot):
    """The compiled law reads exactly 7, 3 or 2 entries: other shapes are refused by name."""
    rng = np.random.default_rng(11)
    terms, meas, ref = random_case(robot, rng)
    with pytest.raises(ValueError, match=r"q: expected shape \(7,\), got \(6,\)"):
        Measurements(q=meas.q[:6], dq=meas.dq, p=meas.p, F_e=meas.F_e, tau_e=meas.tau_e)
    with pytest.raises(ValueError, match=r"p_d: expected shape \(2,\), got \(3,\)"):
        References(p_d=np.zeros(3), F_d=ref.F_d, q_d=ref.q_d)
    with pytest.raises(ValueError, match="zeta: expected shape"):
        hvfc(terms, meas, ref, Gains.make(), CAMERA, zeta=np.ones(2))
    with pytest.raises(ValueError, match="tau_cmd: expected shape"):
        TorqueGuard(TORQUE_LIMITS, TORQUE_RATE_LIMIT, 0.001, np.zeros(7))(np.zeros(8))
    # lists are taken as arrays
    m = Measurements(q=meas.q.tolist(), dq=list(meas.dq), p=[1, 2], F_e=[0, 0, 1],
                     tau_e=[0] * 7)
    assert m.p.dtype == np.float64 and m.tau_e.shape == (7,)


def force_params(f_d=8.0):
    """The force reference's parameters the loop uses (a FORCE_PARAMS record)."""
    from hvfc_viewer.control.records import FORCE_PARAMS, Packed

    fparams = Packed(FORCE_PARAMS)
    f = fparams.fields
    f.f_d, f.threshold, f.approach_speed, f.ramp, f.dt, f.release, f.blend = (
        f_d, 1.0, 0.03, 20.0, 0.001, 0.05, 1.0)
    f.direction, f.touch, f.touch_s = np.nan, 0.5, 0.02
    return fparams


def step_records(gains, safety, law=0, f_d=8.0, limits=TORQUE_LIMITS, max_delta=1e9,
                 camera=CAMERA):
    """The compiled step's parameters, state and tick (records.CONTROLLER_PARAMS,
    STEP_STATE, TICK) as the loop builds them; `safety` a SafetyConfig.packed."""
    from hvfc_viewer.control.records import CONTROLLER_PARAMS, STEP_STATE, TICK, Packed

    params = Packed(CONTROLLER_PARAMS)
    params.part("gains").buf[:] = gains.packed.buf
    params.part("camera").buf[:] = camera.packed
    params.part("force").buf[:] = force_params(f_d).buf
    params.part("safety").buf[:] = safety.buf
    params.fields.law, params.fields.limits, params.fields.max_delta = law, limits, max_delta
    return params, Packed(STEP_STATE), Packed(TICK)


def write_tick(tick, p, seen, F_e, tau_e, p_d, dp_d, q_d):
    """A tick's measurements and references into its TICK record."""
    m, r = tick.fields.meas, tick.fields.refs
    m.p, m.seen, m.F_e, m.tau_e = p, float(seen), F_e, tau_e
    r.p_d, r.dp_d, r.q_d = p_d, dp_d, q_d


def quiet_safety(robot):
    """The safety layer's parameters with no reflex that random states would trip: no tip
    speed limit in reach, no soft joint-limit margin."""
    from hvfc_viewer.control.safety import SafetyConfig

    return SafetyConfig(max_tip_speed=2.0, joint_margin_deg=1e-9).packed(
        robot.q_lower - 1.0, robot.q_upper + 1.0, 0.001, 300.0)


def test_the_loops_fused_step_is_the_public_functions_composed(robot):
    """step.controller_step (the loop's one call), with the marker seen and no limit
    reached, = line_of_sight, desired_force, the law and the guard called one after the
    other: the paper's law, the safety layer idle."""
    from hvfc_viewer.control import layout
    from hvfc_viewer.control.law import line_of_sight
    from hvfc_viewer.control.records import LOG_ROW, size
    from hvfc_viewer.control.step import controller_step

    rng = np.random.default_rng(12)
    gains = Gains.make(K_v=[9.0, 10.0, 11.0])
    sparams = quiet_safety(robot)
    for project, law in ((True, hvfc), (False, pvfc)):
        for _ in range(10):
            terms, meas, ref = random_case(robot, rng)
            guard = TorqueGuard(TORQUE_LIMITS, TORQUE_RATE_LIMIT, 0.001, rng.normal(0, 5, 7))
            params, state, tick = step_records(
                gains, sparams, layout.LAW_HVFC if project else layout.LAW_PVFC,
                limits=guard.limits, max_delta=guard.max_delta)
            state.fields.last = guard.last
            # in contact, the reference already at f_d: F_d = f_d along F_e (Remark 2); the
            # marker seen (w = 1)
            c = state.fields.controller
            c.contact, c.f_ref, c.w = 1.0, 8.0, 1.0
            row = np.full(size(LOG_ROW), np.nan)
            F_e = meas.F_e * (2.0 / np.linalg.norm(meas.F_e))  # above the 1 N threshold
            meas = Measurements(meas.q, meas.dq, meas.p, F_e, meas.tau_e)
            write_tick(tick, meas.p, True, meas.F_e, meas.tau_e, ref.p_d, np.zeros(2),
                       ref.q_d)
            refused = controller_step(
                terms.J, terms.M, terms.C, terms.dJ, terms.g, terms.x, meas.q, meas.dq,
                tick.buf, params.buf, state.buf, row)
            zeta = line_of_sight(CAMERA, meas.p, ref.p_d)
            F_d = desired_force(meas.F_e, zeta, 8.0)
            expected = law(terms, meas, References(ref.p_d, F_d, ref.q_d), gains, CAMERA)
            tau, held = guard(expected.tau)
            assert refused is held is False
            field = row.view(LOG_ROW)[0]
            np.testing.assert_allclose(field["zeta"], zeta, rtol=0, atol=1e-15)
            np.testing.assert_allclose(field["F_d"], F_d, rtol=0, atol=1e-12)
            np.testing.assert_allclose(tick.at("law"), expected.values, rtol=0, atol=1e-9)
            np.testing.assert_allclose(field["tau_cmd"], expected.tau, rtol=0, atol=1e-9)
            np.testing.assert_allclose(field["tau"], tau, rtol=0, atol=1e-9)
            np.testing.assert_allclose(state.fields.last, tau, rtol=0, atol=1e-9)
            np.testing.assert_allclose(field["tau_h"], meas.tau_e + terms.J.T @ meas.F_e,
                                       rtol=0, atol=1e-12)
            assert field["V"] == pytest.approx(expected.V, abs=1e-12)
            assert field["f_d_ref"] == 8.0 and field["w"] == 1.0
            # no limit acted, apart from torques the random state saturates (bit 0)
            assert int(field["safety"]) & ~1 == 0
            assert (int(field["safety"]) & 1) == bool(np.any(np.abs(expected.tau)
                                                             > TORQUE_LIMITS))
            np.testing.assert_array_equal(field["q"], meas.q)
            np.testing.assert_array_equal(field["p_d"], ref.p_d)


def test_force_reference_approach_bound_ramp_and_release():
    """Before contact f_d is capped at zeta^T K_v zeta v_approach / k_f; after contact it
    rises at `ramp` N/s to f_d; 50 ms without contact returns to the approach."""
    from hvfc_viewer.control import kernels
    from hvfc_viewer.control.records import CONTROLLER_STATE, Packed

    gains = Gains.make(K_v=[10.0, 20.0, 30.0], k_f=2.0).packed.fields
    fparams = force_params(f_d=8.0).fields
    zeta = np.array([0.0, 0.6, -0.8])
    bound = (20.0 * 0.36 + 30.0 * 0.64) * 0.03 / 2.0  # 0.396 N
    state = Packed(CONTROLLER_STATE).fields
    moving = 0.03 * zeta  # approaching at v_approach: not stalled
    f = kernels.force_reference(fparams, state, np.zeros(3), zeta, moving, gains)
    assert f == pytest.approx(bound) and state.contact == 0.0
    touching = np.array([0.0, 0.0, -1.5])
    refs = [kernels.force_reference(fparams, state, touching, zeta, np.zeros(3), gains)
            for _ in range(500)]
    np.testing.assert_allclose(np.diff(refs[:100]), 20.0 * 0.001, rtol=1e-9)  # 20 N/s
    assert refs[-1] == 8.0 and max(refs) == 8.0
    free = [kernels.force_reference(fparams, state, np.zeros(3), zeta, moving, gains)
            for _ in range(60)]
    assert free[48] == 8.0  # still in contact after 49 ms without
    assert free[-1] == pytest.approx(bound) and state.contact == 0.0
