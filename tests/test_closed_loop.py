"""The law on the real plant: regulation, nullspace compliance, Case 1, and the limits.

Vision is the exact projection of the tool tip at the camera's 30 fps (`project`) unless a
test says `render` (OpenCV on the rendered image).
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from hvfc_viewer.control.law import LAWS, Gains, Measurements, References
from hvfc_viewer.paths import ASSETS_DIR
from hvfc_viewer.rig.camera import PinholeCamera
from hvfc_viewer.rig.robot import PandaModel
from hvfc_viewer.rig.scene import rpy_matrix
from hvfc_viewer.sim.runner import run
from hvfc_viewer.sim.scenario import load_scenario, scenario_from_dict

BELOW_TIP = [0.58, 0.161, 0.257]  # [m] 4 cm below the tool tip at q0


def regulation(rpy, pixel=(370, 300), duration=10.0, **surface):
    return scenario_from_dict({"duration": duration, "target": {"pixel": list(pixel)},
                               "surface": {"rpy_deg": list(rpy), "point": BELOW_TIP, **surface}})


@pytest.mark.slow
@pytest.mark.parametrize("rpy", [(0, 0, 0), (-6, 8, 0), (-15, 10, 0)],
                         ids=["horizontal", "inclined", "steeper"])
def test_regulation_converges_on_frictionless_surfaces(rpy):
    m = run(regulation(rpy), vision="project")
    assert m["zeta_dot_n_min"] >= 0.65  # the range where convergence is claimed
    assert not m["diverged"]
    assert m["pixel_error_final_px"] < 1.0
    assert m["force_error_final_N"] < 0.3
    assert m["contact_fraction"] == 1.0
    assert m["tau_max_ratio"] < 0.8


@pytest.mark.slow
def test_regulation_with_rendered_vision(tmp_path):
    """The whole pipeline: rendered image, OpenCV detection at 30 fps."""
    m = run(load_scenario(ASSETS_DIR / "scenarios" / "default.toml"), vision="render",
            out=tmp_path)
    assert m["vision"] == "render" and m["marker_lost_frames"] == 0
    assert m["pixel_error_final_px"] < 1.0
    assert m["force_error_final_N"] < 0.3
    log = np.load(tmp_path / "log.npz")
    # the controller saw detections within a pixel of the true tip pixel
    seen = ~np.isnan(log["p_meas"][:, 0])
    assert seen.all()
    final = log["t"] > log["t"][-1] - 0.5
    assert np.max(np.linalg.norm(log["p_meas"][final] - log["p_true"][final], axis=1)) < 1.0


@pytest.mark.slow
def test_window_readout_runs_as_the_full_frames_do(monkeypatch):
    """Rendering only the window around the last detection changes nothing the controller
    sees: the detections agree with the full frames' to 0.05 px, and the full frame is
    rendered only until the marker was first seen (Case 1: a moving target)."""
    from hvfc_viewer.sim.loop import Loop

    sc = load_scenario(ASSETS_DIR / "scenarios" / "case1_ellipse.toml")
    logs, full_renders = {}, {}
    for readout in ("full", "window"):
        loop = Loop.from_scenario(sc, vision="render", readout=readout)
        count = {"n": 0}
        render = loop.plant.render

        def counted(render=render, count=count):
            count["n"] += 1
            return render()

        monkeypatch.setattr(loop.plant, "render", counted)
        try:
            for _ in range(3000):
                loop.tick()
            logs[readout], full_renders[readout] = loop.log.arrays(), count["n"]
        finally:
            loop.plant.close()
    assert full_renders == {"full": 90, "window": 1}
    a, b = logs["full"], logs["window"]
    assert np.isfinite(b["p_meas"][40:]).all()
    assert np.nanmax(np.abs(a["p_meas"] - b["p_meas"])) < 0.05
    assert np.max(np.abs(a["p_true"] - b["p_true"])) < 0.05


@pytest.mark.slow
def test_case2_push_on_link5_is_absorbed_in_the_nullspace(tmp_path):
    sc = load_scenario(ASSETS_DIR / "scenarios" / "case2_push.toml")
    m = run(sc, vision="project", out=tmp_path)
    log = np.load(tmp_path / "log.npz")
    t = log["t"]
    push = (t >= 4.0) & (t < 7.0)
    e_px = np.linalg.norm(log["p_true"] - log["p_d"], axis=1)
    e_f = np.abs(np.linalg.norm(log["F_e"], axis=1) - 8.0)
    assert e_px[push].max() < 5.0
    assert e_f[push].max() < 2.0
    tau_h = np.linalg.norm(log["tau_h"], axis=1)
    assert tau_h[push].min() > 1.0 and tau_h[t < 3.9].max() < 0.1  # the push is real
    # the joints yield: the arm moves while the tip holds
    q = log["q"]
    i4, i7 = np.searchsorted(t, 4.0), np.searchsorted(t, 6.99)
    assert np.rad2deg(np.abs(q[i7] - q[i4]).max()) > 3.0
    assert m["pixel_error_final_px"] < 1.0 and not m["diverged"]


@pytest.mark.slow
def test_case1_hvfc_tracks_the_ellipse_better_than_pvfc_with_friction():
    sc = load_scenario(ASSETS_DIR / "scenarios" / "case1_ellipse.toml")
    assert sc.scene.surface.friction == pytest.approx(0.3)
    h = run(sc, vision="project", law="hvfc")
    p = run(sc, vision="project", law="pvfc")
    assert h["pixel_error_rms_px"] < p["pixel_error_rms_px"]
    # both lag the moving target (regulators): tens of pixels, not hundreds
    assert 10.0 < h["pixel_error_rms_px"] < 60.0
    assert not h["diverged"] and not p["diverged"]


@pytest.mark.slow
def test_grazing_surface_is_reported_not_hidden():
    """|zeta . n| < 0.5: the paper's stability argument does not cover it (NOTES.md)."""
    m = run(regulation((15, -25, 0)), vision="project", duration=4.0)
    assert m["zeta_dot_n_min"] < 0.5
    assert m["grazing"] is True
    m_ok = run(regulation((0, 0, 0)), vision="project", duration=1.0)
    assert m_ok["grazing"] is False


@pytest.mark.slow
def test_log_holds_enough_to_recompute_the_command(tmp_path):
    run(regulation((-6, 8, 0), duration=1.5), vision="project", out=tmp_path)
    log = np.load(tmp_path / "log.npz")
    meta = json.loads(str(log["meta"]))
    robot = PandaModel(meta["urdf"])
    assert meta["tool_parent_frame"] == "panda_hand"
    cam = PinholeCamera(np.array(meta["K"]), np.array(meta["cRb"]), np.array(meta["ctb"]),
                        meta["width"], meta["height"])
    gains = Gains.make(**meta["gains"])
    law = LAWS[meta["law"]]
    p_used = log["p_meas"].copy()
    for i in range(1, len(p_used)):  # the controller holds the last detection
        if np.isnan(p_used[i, 0]):
            p_used[i] = p_used[i - 1]
    for i in (0, 10, 400, 800, len(log["t"]) - 1):
        terms = robot.terms(log["q"][i], log["dq"][i])
        out = law(terms, Measurements(log["q"][i], log["dq"][i], p_used[i], log["F_e"][i],
                                      log["tau_e"][i]),
                  References(log["p_d"][i], log["F_d"][i], np.array(meta["q_d"])), gains, cam)
        np.testing.assert_allclose(out.tau, log["tau_cmd"][i], rtol=1e-9, atol=1e-9)
    csv_header = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    assert csv_header[:3] == ["t", "q_0", "q_1"] and "tau_cmd_6" in csv_header
    assert json.loads((tmp_path / "metrics.json").read_text())["steps"] == 1500


def hvfc_cli(*args):
    return subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_runs_a_scenario_and_prints_metrics_last(tmp_path):
    r = hvfc_cli("run", str(ASSETS_DIR / "scenarios" / "default.toml"), "--vision", "project",
                 "--duration", "0.5", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    assert metrics["steps"] == 500 and metrics["vision"] == "project"
    assert {p.name for p in tmp_path.iterdir()} == {"metrics.json", "log.npz", "log.csv",
                                                    "events.json", "frames.csv"}


@pytest.mark.parametrize(("toml", "message"), [
    ("[camera]\nzoom = 2\n", "unknown key 'zoom' in [camera]; valid keys: position, look_at"),
    ("colour = 1\n", "unknown key 'colour' in the scenario; valid keys: duration"),
    ("[surface]\nfriction = \"high\"\n", "surface.friction: expected a number"),
    ("[controller]\nK_v = -3\n", "controller.K_v: must be > 0"),
    ("[controller]\nlaw = \"pid\"\n", "controller.law: expected one of"),
    ("[camera]\nwidth = 10\n", "camera.width: must be >= 16"),
    ("[target]\npixel = [900, 10]\n", "target.pixel: [900.0, 10.0] is outside"),
    ("[[disturbance]]\nlink = 9\n", "disturbance[0].link: must be <= 7"),
    ("duration = [1]\n", "duration: expected a number"),
    ("[force\n", "not valid TOML"),
])
def test_bad_scenario_files_exit_nonzero_with_a_named_error(tmp_path, toml, message):
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    r = hvfc_cli("run", str(f), "--vision", "project", "--duration", "0.1")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert message in r.stderr, r.stderr


def test_surface_normal_follows_rpy():
    np.testing.assert_allclose(rpy_matrix((0, 0, 0))[:, 2], [0, 0, 1])
    np.testing.assert_allclose(rpy_matrix((0, 90, 0))[:, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rpy_matrix((-90, 0, 0))[:, 2], [0, 1, 0], atol=1e-12)


@pytest.mark.slow
def test_a_non_finite_command_is_never_sent_and_is_reported():
    """A NaN from the sensors for 5 ticks: the guard holds the last safe torque, counts
    the refusals, and the loop runs on and recovers."""
    from hvfc_viewer.sim.loop import Loop

    sc = regulation((0, 0, 0), duration=2.0)
    reference = run(sc, vision="project", duration=1.501)
    loop = Loop.from_scenario(sc, vision="project")
    try:
        force = loop.plant.wrist_sensor()[1][0]  # the F/T force's address in sensordata
        for _ in range(500):
            loop.tick()

        def broken_tick():  # the wrist sensor reads NaN for this tick
            loop.plant.data.sensordata[force:force + 3] = np.nan
            loop.tick()

        held = loop.guard.last.copy()
        broken_tick()
        np.testing.assert_array_equal(loop.log.arrays()["tau"][-1], held)
        for k in range(1000):
            broken_tick() if k < 4 else loop.tick()
        a = loop.log.arrays()
        assert loop.guard.rejected == 5 and loop.snapshot().refused_commands == 5
        assert np.isnan(a["tau_cmd"][500:505]).any(axis=1).all()
        assert np.all(np.isfinite(a["tau"]))
        # and it recovers: 1 s later it is where the run without the fault is
        e = np.linalg.norm(a["p_true"][-500:] - a["p_d"][-500:], axis=1).mean()
        assert abs(e - reference["pixel_error_final_px"]) < 0.5, (e, reference)
        assert loop.plant.in_contact()
    finally:
        loop.plant.close()
