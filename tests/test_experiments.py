"""The paper's experiments as commands (`hvfc experiment`): shortened Case 1 and Case 2 runs
against the paper's bounds where we meet them, their figures and metrics, the contact study's
diagnosis, the report, and the pieces they are built of."""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from matplotlib import image as mpimg

from hvfc_viewer.errors import ConfigError
from hvfc_viewer.rig import world
from hvfc_viewer.sim.scenario import scenario_from_dict
from hvfc_viewer.study import contact, experiments, map_report, report, signals


@pytest.fixture(scope="module")
def run_keys():
    """The keys `hvfc run` writes (its metrics, whatever they are today)."""
    from hvfc_viewer.sim.runner import run
    from hvfc_viewer.sim.scenario import load_scenario

    return set(run(load_scenario("default"), vision="project", duration=0.05))


def hvfc(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def assert_picture(path, width, height):
    """A PNG of the expected size that is not blank (its pixels vary)."""
    img = mpimg.imread(path)
    assert img.shape[:2] == (height, width), img.shape
    rgb = img[..., :3]
    assert float(np.var(rgb)) > 0.01
    # not one flat colour on any quarter of it either
    for q in (rgb[: height // 2, : width // 2], rgb[height // 2:, width // 2:]):
        assert float(np.var(q)) > 0.001


# -- the pieces ---------------------------------------------------------------------------
def test_lowpass_is_a_2nd_order_butterworth_at_its_cutoff():
    dt = 1e-3
    t = np.arange(0.0, 2.0, dt)
    gain = {}
    for f in (5.0, 100.0, 300.0):
        y = signals.lowpass(np.sin(2 * np.pi * f * t), 100.0, dt)
        gain[f] = float(np.max(np.abs(y[1000:])))
    assert gain[5.0] == pytest.approx(1.0, abs=1e-3)
    assert gain[100.0] == pytest.approx(1 / math.sqrt(2), abs=2e-3)  # -3 dB at the cut-off
    assert gain[300.0] < 0.06  # an ideal 2nd-order roll-off gives 1/sqrt(1 + 3^4) = 0.110
    # per axis, and at rest on the first sample
    x = np.column_stack([np.full(50, 8.0), np.full(50, -2.0)])
    np.testing.assert_allclose(signals.lowpass(x, 100.0, dt), x, atol=1e-12)
    with pytest.raises(ValueError, match="cutoff_hz: must be in"):
        signals.lowpass(x, 600.0, dt)


def test_force_error_and_contact_losses_count_from_the_first_contact():
    t = np.arange(0.0, 1.0, 1e-3)
    contact_ = np.zeros(len(t))
    contact_[100:] = 1.0
    contact_[[400, 600, 800]] = 0.0  # three single-tick losses
    F_e = np.zeros((len(t), 3))
    F_e[100:, 2] = -8.0
    F_e[[401, 601, 801], 2] = 0.0  # the wrist reads them a tick later
    F_d = np.tile([0.0, 0.0, -8.0], (len(t), 1))
    log = dict(t=t, contact=contact_, F_e=F_e, F_d=F_d)
    assert signals.first_contact_index(log) == 100
    after = signals.after_first_contact(log)
    assert not after[:100].any() and after[100:].all()
    e = signals.force_norm_error(log)
    assert e[after].max() == pytest.approx(8.0) and e[~after].max() == pytest.approx(8.0)
    assert signals.contact_losses_per_s(log, start=0.2) == pytest.approx(3 / 0.8)
    # through the 100 Hz low-pass a one-tick dip of 8 N reads as ~2.3 N
    assert signals.force_norm_error(log, filtered=True)[after][10:].max() == \
        pytest.approx(2.26, abs=0.05)
    assert signals.first_contact_index(dict(t=t, contact=np.zeros(len(t)))) is None


def test_sine_disturbance_pulls_reverses_and_ends_and_bad_profiles_are_named():
    sc = scenario_from_dict({"disturbance": [{"profile": "sine", "force": [0, 13, 0],
                                              "start": 4.0, "stop": 7.0}]})
    d = sc.disturbances[0]
    np.testing.assert_allclose(d.force_at(4.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(d.force_at(4.75), [0, 13, 0], atol=1e-12)
    np.testing.assert_allclose(d.force_at(6.25), [0, -13, 0], atol=1e-12)
    assert d.force_at(5.5)[1] == pytest.approx(0.0, abs=1e-9)
    const = scenario_from_dict({"disturbance": [{"force": [0, 13, 0]}]}).disturbances[0]
    assert const.profile == "constant" and const.force_at(5.0) == (0.0, 13.0, 0.0)
    with pytest.raises(ConfigError, match=r"disturbance\[0\]\.profile: expected one of "
                                          r"\('constant', 'sine'\), got 'ramp'"):
        scenario_from_dict({"disturbance": [{"profile": "ramp"}]})


def test_the_critical_speed_is_where_the_predicted_lift_equals_the_still_penetration():
    """v_crit (a closed form) against lift_per_speed (from the solref rig.world computes)."""
    m_eff, dt = 3.73, 1e-3
    for K, d_imp, zeta, mu, f_d in [(5000.0, 0.9, 1.0, 0.3, 8.0), (20000.0, 0.5, 0.7, 0.5, 20.0)]:
        saved = world.CONTACT_IMPEDANCE
        world.CONTACT_IMPEDANCE = d_imp
        try:
            tc, z = world.contact_solref(K, zeta, m_eff, dt)
        finally:
            world.CONTACT_IMPEDANCE = saved
        v = contact.critical_speed(f_d, K, m_eff, mu, d_imp, zeta)
        assert contact.lift_per_speed(tc, z, mu) * v == pytest.approx(f_d / K, rel=1e-12)
    assert contact.critical_speed(8.0, 5000.0, m_eff, 0.0, 0.9, 1.0) == math.inf
    with pytest.raises(ValueError, match="impedance: must be in"):
        with contact.contact_impedance(1.0):
            pass


def test_bounds_are_met_or_not_by_the_numbers():
    c1 = {"hvfc": dict(force_error_max_filtered_N=1.2, force_error_max_N=2.0,
                       force_error_max_filtered_from_metrics_start_N=0.7,
                       force_error_max_from_metrics_start_N=1.4, pixel_error_rms_px=24.0),
          "pvfc": dict(force_error_max_filtered_N=1.6, force_error_max_N=2.5,
                       force_error_max_filtered_from_metrics_start_N=0.9,
                       force_error_max_from_metrics_start_N=1.6, pixel_error_rms_px=31.0)}
    c2 = dict(u_deviation_max_px=1.0, v_deviation_max_px=5.5, F_z_deviation_max_N=0.1,
              tau_h_max_Nm=7.9)
    rows = report.bounds(c1, c2)
    # force from the first contact, over the wiping, much closer (24 / 31 = 0.77 <= 0.8);
    # u and v, F_z, tau_h
    assert [b.met for b in rows] == [False, True, True, False, True, True]
    c1["pvfc"]["force_error_max_filtered_N"] = 1.5
    c1["pvfc"]["pixel_error_rms_px"] = 29.0  # closer, but not by 20 %: 24 / 29 = 0.83
    assert [b.met for b in report.bounds(c1, c2)][:3] == [True, True, False]
    table = report.bounds_markdown(rows).splitlines()
    assert table[0] == "| case | the paper's claim | paper | ours | met |" and len(table) == 8
    assert table[5].endswith("| u 1.000 px, v 5.500 px | no |")
    assert "ratio 0.774; 22.6 % closer" in table[4]


def test_case2_waits_for_the_regulation_to_settle_and_measures_from_the_settled_values():
    """settled_at: from when the pixel error stays < 0.5 px and the force within 0.1 N of
    f_d until the push (None when not settled by then); the deviations during the push are
    from the means over the 0.5 s before it, not from the desired values."""
    t = np.arange(0.0, 12.0, 1e-3)
    n = len(t)
    p_d = np.tile([330.0, 290.0], (n, 1))
    p = p_d + np.outer(np.exp(-t), [4.0, 2.0])  # the start-up error decaying
    p[:, 0] += 0.2  # a settled offset (a detection's quantisation)
    push = (t >= 7.0) & (t < 10.0)
    p[push, 1] += 1.5 * np.sin(np.pi * (t[push] - 7.0) / 3.0)
    F_e = np.tile([0.0, 0.0, -8.0], (n, 1))
    F_e[t < 1.0, 2] = -8.0 * t[t < 1.0]  # the touch-down ramp
    F_e[push, 2] -= 0.4
    log = dict(t=t, p_true=p, p_d=p_d, F_e=F_e, contact=np.ones(n), q=np.zeros((n, 7)),
               tau_h=np.zeros((n, 7)))
    # |e| = |(4 exp(-t) + 0.2, 2 exp(-t))| < 0.5 px from t = 2.66 s; the force from 1 s
    t_s = experiments.settled_at(log, 8.0, until=7.0)
    assert t_s == pytest.approx(2.66, abs=0.005)
    e_px = np.linalg.norm(p - p_d, axis=1)
    assert e_px[(t >= t_s) & (t < 7.0)].max() < 0.5 and e_px[np.searchsorted(t, t_s) - 1] >= 0.5
    assert experiments.settled_at(log, 8.0, until=2.0) is None  # not yet at 2 s
    m = experiments.case2_metrics({}, log, (7.0, 10.0), f_zd=8.0, f_d=8.0)
    assert m["settled_u_error_px"] == pytest.approx(0.2, abs=0.01)
    assert m["u_deviation_max_px"] == pytest.approx(0.0, abs=0.01)  # the offset is not the push
    assert m["v_deviation_max_px"] == pytest.approx(1.5, abs=0.01)
    assert m["F_z_deviation_max_N"] == pytest.approx(0.4, abs=1e-9)
    assert m["u_error_max_px"] == pytest.approx(0.2, abs=0.01)  # against u_d
    assert m["settled_at_s"] == pytest.approx(t_s)
    sc = experiments.case2_scenario()
    hand = sc.disturbances[0]
    assert (hand.start, hand.stop, hand.profile, sc.duration) == (7.0, 10.0, "sine", 13.0)


def test_experiment_refuses_bad_input_by_name(tmp_path):
    r = hvfc("experiment", "case2", "--duration", "8", "--out", str(tmp_path))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "duration: case 2 must last until the hand lets go (10 s" in r.stderr
    r = hvfc("experiment", "case1", "--duration", "3", "--out", str(tmp_path))
    assert r.returncode == 2 and "duration: case 1 must run past its metrics.start (5 s)" \
        in r.stderr
    r = hvfc("experiment", "case3")
    assert r.returncode == 2 and "invalid choice: 'case3'" in r.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written


# -- the experiments, shortened -----------------------------------------------------------
@pytest.mark.slow
def test_case1_shortened_hvfc_tracks_the_ellipse_closer_than_pvfc(tmp_path, run_keys):
    """18 s with rendered vision (a lap and a half of the ellipse, errors from 5 s)."""
    r = experiments.run_case1(tmp_path, duration=18.0, vision="render")
    h, p = r.metrics["hvfc"], r.metrics["pvfc"]
    assert h["pixel_error_rms_px"] < p["pixel_error_rms_px"]  # the paper's Fig. 4(a)
    assert not h["diverged"] and not p["diverged"] and h["marker_lost_frames"] == 0
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert set(saved) == {"hvfc", "pvfc"}
    extra = {"force_error_max_at_s", "force_error_max_filtered_at_s",
             "force_error_max_from_metrics_start_N", "force_lowpass_hz",
             "contact_fraction_after_first_contact",
             "force_error_max_filtered_from_metrics_start_N"}
    for law in ("hvfc", "pvfc"):
        assert set(saved[law]) == run_keys | extra and saved[law]["law"] == law
        assert saved[law]["vision"] == "render"
        assert {f.name for f in (tmp_path / law).iterdir()} == {  # each run a record
            "log.npz", "log.csv", "metrics.json", "events.json", "frames.csv"}
        # the error counted from the first contact covers what hvfc run counts from 5 s
        assert saved[law]["force_error_max_N"] >= \
            saved[law]["force_error_max_from_metrics_start_N"] - 1e-9
        assert 0.5 < saved[law]["first_contact_t"] < 1.0
    # the same metrics as hvfc run would give: recomputed from the log
    assert h["pixel_error_rms_px"] == pytest.approx(float(np.sqrt(np.mean(np.linalg.norm(
        r.runs["hvfc"].log["p_true"] - r.runs["hvfc"].log["p_d"], axis=1)[
        r.runs["hvfc"].log["t"] >= 5.0] ** 2))), rel=1e-12)
    assert_picture(r.figure, 1600, 950)
    assert r.frame.shape == (480, 640, 3) and float(np.var(r.frame)) > 10.0


@pytest.mark.slow
def test_case2_shortened_meets_the_papers_bounds_during_the_drag(tmp_path, run_keys):
    r = experiments.run_case2(tmp_path, duration=10.5, vision="render")
    m = json.loads((tmp_path / "metrics.json").read_text())
    # the hand came after the regulation settled, and what it does stays within the bounds
    assert m["settled_at_s"] < 7.0 and m["push_moved_from_s"] is None
    assert m["u_deviation_max_px"] <= 5.0 and m["v_deviation_max_px"] <= 5.0  # the paper: 5 px
    assert m["pixel_error_max_px"] <= 5.0
    assert m["F_z_deviation_max_N"] <= 2.0 and m["force_error_max_N"] <= 2.0  # the paper: 2 N
    assert m["tau_h_max_Nm"] < 8.0  # the paper: < 8 Nm
    # settled: the start-up error is gone before the hand (below 0.5 px from the desired)
    assert abs(m["settled_u_error_px"]) < 0.5 and abs(m["settled_v_error_px"]) < 0.5
    # the hand is real and the arm yields to it, then comes back
    assert m["tau_h_max_Nm"] > 6.0 and m["joint_displacement_max_deg"] > 5.0
    assert m["joint_displacement_final_deg"] < 0.5 * m["joint_displacement_max_deg"]
    assert m["contact_fraction"] == 1.0 and not m["diverged"]
    assert set(m) >= run_keys | {"u_deviation_max_px", "v_deviation_max_px",
                                 "F_z_deviation_max_N", "settled_u_px", "u_error_max_px",
                                 "F_z_error_max_N", "joint_displacement_max_deg",
                                 "push_window_s"}
    assert m["push_window_s"] == [7.0, 10.0]
    assert_picture(r.figure, 1600, 1100)
    labels = [label for label, _, _ in r.snapshots]
    assert labels == ["before", "pulling away", "pulling back", "after"]
    before, away = r.snapshots[0][2], r.snapshots[1][2]
    assert before.shape == away.shape and float(np.var(before)) > 10.0
    assert np.mean(np.any(before != away, axis=2)) > 0.005  # the arm moved between them


@pytest.mark.slow
def test_contact_losses_come_from_the_rig_not_the_law():
    """The rig alone, no HVFC: with the contact critically damped (dampratio 1, the rig as
    it was) a dragged tip lifts as predicted and loses contact above v_crit, not below it;
    a lower impedance, or the shipped dampratio 0.3, raises v_crit above the same speed."""
    slow, fast = contact.drag(0.02, damping_ratio=1.0), contact.drag(0.06, damping_ratio=1.0)
    assert slow["critical_speed_m_s"] == pytest.approx(0.031, abs=0.002)
    assert slow["contact_fraction"] == 1.0
    assert slow["lift_um"] == pytest.approx(slow["predicted_lift_um"], rel=0.1)
    assert fast["contact_fraction"] < 0.97 and fast["contact_losses_per_s"] > 20.0
    fixed = contact.drag(0.04, impedance=0.5, damping_ratio=1.0)
    assert fixed["critical_speed_m_s"] > 0.06
    assert fixed["contact_fraction"] == 1.0
    assert fixed["lift_um"] == pytest.approx(fixed["predicted_lift_um"], rel=0.15)
    shipped = contact.drag(0.06)
    assert shipped["critical_speed_m_s"] > 0.09 and shipped["contact_fraction"] == 1.0


@pytest.mark.slow
def test_all_writes_the_report_with_its_table(tmp_path):
    variants = [contact.variant_by_label("Case 1 on the rig before (dampratio 1), HVFC"),
                contact.variant_by_label("solref dampratio 0.3 (the shipped rig)")]
    r = report.run_all(tmp_path, vision="project", duration=10.5, study_duration=8.0,
                       speeds=(0.01, 0.06), variants=variants, case1_map=False)
    text = (tmp_path / "report.md").read_text()
    assert "| case | the paper's claim | paper | ours | met |" in text
    rows = [line for line in text.splitlines() if line.startswith("| 1 |")
            or line.startswith("| 2 |")]
    assert len(rows) == 6 and all(line.endswith(("| yes |", "| no |")) for line in rows)
    for b, line in zip(r.bounds, rows, strict=True):
        assert line.endswith("| yes |" if b.met else "| no |")
    for name in ("case1/case1.png", "case2/case2.png", "contact/contact.png",
                 "contact/case1_dampratio_1/case1.png"):
        assert f"]({name})" in text and (tmp_path / name).is_file()
    assert_picture(tmp_path / "contact" / "contact.png", 1600, 900)
    study = json.loads((tmp_path / "contact" / "contact.json").read_text())
    base, fix = study["variants"]
    assert base["contact_losses_per_s"] > 10.0 and fix["contact_losses_per_s"] == 0.0
    assert base["sliding_speed_median_m_s"] > base["critical_speed_m_s"]
    assert fix["sliding_speed_median_m_s"] < fix["critical_speed_m_s"]
    assert world.CONTACT_IMPEDANCE == 0.9  # the study left the rig's default alone
    assert r.case1.metrics["hvfc"]["contact_fraction"] == 1.0  # as shipped: no losses
    # the losses are said of the rig as it was, and as shipped there are none
    assert "On the rig as it was (the contact's dampratio 1)" in text
    assert "On the rig as shipped it does not open at all while it wipes." in text
    assert " 0 times a second" not in text
    assert "a link touching the surface on" in text  # the raw bursts explained


def test_the_force_error_counts_from_the_first_contact():
    """The run's force error (sim.runner) on a synthetic log: from the first contact, not
    from metrics.start, against ||F_d|| as the law got it; case1_metrics adds when and the
    wiping's share."""
    from hvfc_viewer.sim.runner import force_errors_since_contact

    t = np.arange(0.0, 6.0, 1e-3)
    contact_ = (t >= 1.0).astype(float)
    ramp = np.clip((t - 1.0) * 20.0, 0.0, 8.0)  # the shaped reference: 20 N/s from the touch
    F_d = np.column_stack([0 * t, 0 * t, -ramp])
    F_e = F_d.copy()
    F_e[(t > 2.0) & (t < 2.01), 2] = -11.0  # 3 N over, before metrics.start
    log = dict(t=t, contact=contact_, F_e=F_e, F_e_true=F_e, F_d=F_d)
    raw, filtered, since = force_errors_since_contact(log, 1e-3)
    assert since.argmax() == 1000 and raw[since].max() == pytest.approx(3.0)
    # a 10 ms step passes the 100 Hz low-pass (with the Butterworth's 4 % overshoot)
    assert filtered[since].max() == pytest.approx(3.0 * 1.04, rel=0.02)
    run_metrics = {"force_error_max_N": float(raw[since].max()), "pixel_error_rms_px": 1.0}
    m = experiments.case1_metrics(run_metrics, log, metrics_start=5.0)
    assert m["pixel_error_rms_px"] == 1.0 and m["force_error_max_from_metrics_start_N"] == 0.0
    assert m["force_error_max_N"] == pytest.approx(3.0)
    assert 2.0 < m["force_error_max_at_s"] < 2.01
    assert m["contact_fraction_after_first_contact"] == 1.0


# -- the Case 1 map -----------------------------------------------------------------------
def _cam(hvfc_rms, pvfc_rms, hvfc_f, pvfc_f, hvfc_w, pvfc_w, ext=None, zn=0.5):
    from hvfc_viewer.study.case1_map import Camera

    def row(law, rms, f, w):
        return {"law": law, "pixel_error_rms_px": str(rms), "force_error_max_filtered_N": str(f),
                "force_error_max_wiping_filtered_N": str(w), "refused": "", "error": ""}

    rows = {"hvfc": row("hvfc", hvfc_rms, hvfc_f, hvfc_w),
            "pvfc": row("pvfc", pvfc_rms, pvfc_f, pvfc_w)}
    for r in rows.values():
        r["contact_fraction_after_first_contact"] = "1.0"
    if ext is not None:
        rms, f, w, c = ext
        rows["extended"] = {**row("extended", rms, f, w), "force_error_max_N": str(f),
                            "force_error_max_wiping_N": str(w),
                            "contact_fraction_after_first_contact": str(c)}
    return Camera("case1_map", (1.0, 0.5, 0.6), 20.0, zn, zn + 0.1, "measured", "run", "",
                  rows)


def test_the_case1_claim_is_much_closer_by_20_percent_and_both_laws_within_1_5_N():
    from hvfc_viewer.study import case1_map as cm

    k = cm.claim(_cam(24.0, 31.0, 1.4, 1.5, 0.8, 0.9))  # 0.774: much closer; 1.5 N: within
    assert k["closer"] and k["holds_first"] and k["holds_wiping"]
    assert k["rms_ratio"] == pytest.approx(24 / 31) and k["force_first_N"] == 1.5
    k = cm.claim(_cam(35.1, 36.0, 5.0, 5.1, 0.7, 0.8))  # the shipped Case 1: 2.5 % closer
    assert not k["closer"] and not k["holds_first"] and not k["holds_wiping"]
    k = cm.claim(_cam(27.7, 36.9, 18.0, 6.1, 4.6, 2.6))  # closer, but HVFC's force 18 N
    assert k["closer"] and not k["force_first_ok"] and not k["force_wiping_ok"]
    k = cm.claim(_cam(20.0, 30.0, 5.0, 5.0, 1.0, 1.2))  # the touch-down only: wiping holds
    assert not k["holds_first"] and k["holds_wiping"]
    lifted = _cam(20.0, 30.0, 1.0, 1.0, 0.3, 1.0)  # HVFC lifts off: its error is no measure
    lifted.rows["hvfc"]["contact_fraction_after_first_contact"] = "0.03"
    k = cm.claim(lifted)
    assert k["closer"] and not k["contact_kept"] and not k["holds_first"]
    assert not k["holds_wiping"]
    refused = dataclasses.replace(_cam(1, 2, 0, 0, 0, 0), status="refused", reason="off")
    assert cm.claim(refused) == {} and cm.extended_goals(refused) == {}
    g = cm.extended_goals(_cam(30, 31, 1, 1, 1, 1, ext=(2.2, 5.78, 1.49, 1.0), zn=0.59))
    assert g["applies"] and g["rms_ok"] and not g["force_ok"] and g["contact_ok"]
    assert not g["met"]
    g = cm.extended_goals(_cam(30, 31, 1, 1, 1, 1, ext=(1.9, 1.17, 0.8, 0.994), zn=0.25))
    assert not g["applies"] and not g["contact_ok"] and not g["met"]


def test_the_wiping_starts_after_the_touch_down_transient():
    from hvfc_viewer.study import case1_map as cm

    t = np.arange(0.0, 10.0, 1e-3)
    contact_ = (t >= 0.7).astype(float)
    F_d = np.tile([0.0, 0.0, -8.0], (len(t), 1))
    F_e = F_d.copy()
    F_e[(t > 0.9) & (t < 1.0), 2] = -14.0  # the touch-down's 6 N
    F_e[(t > 6.0) & (t < 6.1), 2] = -9.0  # 1 N while it wipes
    link = ((t > 6.0) & (t < 6.2)).astype(float)
    log = dict(t=t, contact=contact_, F_e=F_e, F_e_true=F_e, F_d=F_d, link_contact=link)
    assert cm.wiping_start(log, 5.0) == 5.0
    assert cm.wiping_start(dict(log, contact=(t >= 2.5).astype(float)), 5.0) == \
        pytest.approx(5.5)
    assert cm.wiping_start(dict(log, contact=np.zeros(len(t))), 5.0) == 5.0
    m = cm.map_metrics(log, 5.0)
    assert m["force_error_max_wiping_N"] == pytest.approx(1.0)
    assert 0.9 < m["force_error_max_at_s"] < 1.0
    assert m["link_contact_fraction_wiping"] == pytest.approx(0.2 / 5.0, abs=1e-3)
    assert m["contact_fraction_after_first_contact"] == 1.0


def test_a_reading_the_controller_does_not_know_is_listed_not_yet_available(monkeypatch):
    from hvfc_viewer.study import case1_map as cm

    monkeypatch.setattr(cm, "reading_available", lambda r: r == "measured")
    specs, missing = cm.map_specs(duration=6.0)
    assert missing == ["control"] and [s.path.stem for s in specs] == list(cm.MAP_SPECS)
    main = specs[0]
    assert {c.doc["force"]["direction"] for c in main.cases} == {"measured"}
    assert len(main.cases) == 17 and sum(bool(c.refused) for c in main.cases) == 1
    assert all(c.doc["duration"] == 6.0 for c in main.cases)
    cams = cm.collect(specs, {}, missing)
    waiting = [c for c in cams if c.status == "not yet available"]
    assert len(waiting) == 18 and {c.reading for c in waiting} == {"control"}
    measured = sorted(c.zeta_dot_n_min for c in cams if c.reading == "measured")
    assert measured[0] < 0.3 and measured[-1] > 0.9  # the map spans 0.3 .. 0.9 and beyond
    assert cm.reading_available("measured")


@pytest.mark.slow
def test_the_case1_map_runs_each_law_and_draws_its_figure(tmp_path):
    """Two cameras of the map (one refused) with the three laws, shortened to 6 s."""
    from hvfc_viewer.study import case1_map as cm
    from hvfc_viewer.study.sweep_figures import num

    spec = tmp_path / "mini.toml"
    spec.write_text('base = "case1_ellipse"\nlaws = ["hvfc", "pvfc", "extended"]\n'
                    'vision = "project"\nduration = 6.0\n[set]\n'
                    '"camera.look_at" = [0.55, 0.15, 0.28]\n[grid]\n'
                    '"force.direction" = ["measured"]\n'
                    '"camera.position" = [[1.4328, 0.6146, 0.3498], [1.2279, 0.5068, 0.9228]]\n')
    r = map_report.run_map(tmp_path / "out", paths=[spec], progress=False)
    run = [c for c in r.cameras if c.status == "run"]
    assert len(run) == 1 and sum(c.status == "refused" for c in r.cameras) == 1
    cam = run[0]
    assert cam.elevation_deg == pytest.approx(40.0, abs=0.01)
    assert set(cam.rows) == {"hvfc", "pvfc", "extended"}
    for row in cam.rows.values():
        assert row["error"] == "" and float(row["wiping_start_s"]) == 5.0
        assert float(row["force_error_max_wiping_N"]) <= float(row["force_error_max_N"])
    k = cm.claim(cam)
    assert 0.8 < k["rms_ratio"] < 1.1  # near-parallel line of sight: the laws nearly agree
    assert_picture(r.figure, 800 * len({c.reading for c in r.cameras}), 1200)  # a column each
    text = (tmp_path / "out" / "map.md").read_text()
    assert "refused" in text and "40.0 deg" in text
    again = map_report.run_map(tmp_path / "out", paths=[spec], progress=False)  # resumed: nothing
    (same,) = [c for c in again.cameras if c.status == "run"]
    assert num(same.rows["hvfc"], "pixel_error_rms_px") == \
        num(cam.rows["hvfc"], "pixel_error_rms_px")
