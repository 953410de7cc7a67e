"""Faults and real sensors on the closed loop: each degrades gracefully and recovers.

Each test runs the default scenario with one fault and asserts the errors once it is over
(the final 0.5 s): < 1 px and < 0.3 N, as a clean run gives.
"""

import numpy as np
import pytest
import tomllib

from hvfc_viewer.paths import SCENARIOS_DIR
from hvfc_viewer.rig.sensors import butterworth2
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.runner import compute_metrics
from hvfc_viewer.sim.scenario import scenario_from_dict

pytestmark = pytest.mark.slow
DEFAULT = tomllib.loads((SCENARIOS_DIR / "default.toml").read_text())


def run_default(seconds, vision="project", readout="full", **tables):
    doc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULT.items()}
    doc["duration"] = seconds
    for k, v in tables.items():
        if isinstance(v, dict):
            doc.setdefault(k, {}).update(v)
        else:
            doc[k] = v
    loop = Loop.from_scenario(scenario_from_dict(doc), vision=vision, readout=readout)
    try:
        for _ in range(int(round(seconds * 1000))):
            loop.tick()
        return loop, loop.log.arrays(), compute_metrics(loop, 1.0)
    finally:
        loop.plant.close()


def recovered(m):
    assert m["pixel_error_final_px"] < 1.0, m
    assert m["force_error_final_N"] < 0.3, m
    assert m["safety_stops"] == 0, m
    assert m["link_contact_fraction"] == 0.0, m  # only the tool touches


@pytest.mark.parametrize(("vision", "readout"), [("project", "full"), ("render", "full"),
                                               ("render", "window")])
def test_an_occluded_marker_fades_out_holds_and_resumes(vision, readout):
    """The marker hidden from 1.0 to 2.0 s, while the tip still moves to its target: the
    vision weight falls to 0, the tip holds its place across the image plane and its force,
    and servoing resumes once the marker is seen again."""
    loop, a, m = run_default(8.0, vision, readout, occlusion=[{"start": 1.0, "stop": 2.0}])
    t = a["t"]
    assert 28 <= m["marker_lost_frames"] <= 31  # 30 frames at 30 fps
    hidden = (t > 1.2) & (t < 2.0)
    assert np.all(a["w"][hidden] == 0.0) and np.all(a["w"][t > 2.5] == 1.0)
    assert np.all(np.isnan(a["p_meas"][(t > 1.05) & (t < 2.0)]))
    # held: the tip's pixel moves by less than 2 px while the marker is hidden (it was
    # moving ~8 px/s toward the target before)
    held = a["p_true"][hidden]
    assert np.linalg.norm(held[-1] - held[0]) < 2.0
    before = a["p_true"][(t > 0.2) & (t < 1.0)]
    assert np.linalg.norm(before[-1] - before[0]) > 4.0
    recovered(m)


def test_the_page_hiding_the_marker_renders_no_full_frame():
    """The page's occlusion toggle with the window readout: the occluder covers the marker
    wholly, so each camera frame's search is the window's (it used to render the full
    frame too, every frame: a tick ~3.5x a visible one's). OpenCV still looks and finds
    nothing; shown again, the marker is found at once."""
    doc = {**DEFAULT, "duration": 3.0}
    loop = Loop.from_scenario(scenario_from_dict(doc), vision="render", readout="window")
    renders = {"full": 0, "window": 0}
    full, window = loop.plant.render, loop.plant.render_window

    def counted(kind, render):
        def call(*args, **kw):
            renders[kind] += 1
            return render(*args, **kw)
        return call

    loop.plant.render = counted("full", full)
    loop.plant.render_window = counted("window", window)
    try:
        for _ in range(1000):
            loop.tick()
        assert loop.snapshot().vision_weight == 1.0 and loop.marker_lost_frames == 0
        seen = dict(renders)
        loop.set_marker_hidden(True)
        for _ in range(1000):
            loop.tick()
        assert renders["full"] == seen["full"]  # none while hidden
        assert renders["window"] - seen["window"] == 30  # one a camera frame (30 fps)
        assert loop.marker_lost_frames == 30 and loop.snapshot().vision_weight == 0.0
        loop.set_marker_hidden(False)
        for _ in range(100):
            loop.tick()
        snap = loop.snapshot()
        assert snap.p_meas is not None and np.linalg.norm(snap.p_meas - snap.p_true) < 0.5
        assert loop.marker_lost_frames == 30
    finally:
        loop.plant.close()


def test_the_surface_moved_mid_run_no_runaway():
    """The surface pulled away fast (6 cm at 0.3 m/s) at 4 s, then pushed back up 2 cm at
    5 cm/s at 8 s: contact is lost, the force reference returns to the approach within
    0.1 s, the tip follows at the approach speed (never near the 0.5 m/s limit), touches
    again and builds f_d; pushed into, the force stays below the bound."""
    loop, a, m = run_default(12.0, surface_motion=[
        {"start": 4.0, "stop": 4.2, "velocity": [0.0, 0.0, -0.3]},
        {"start": 8.0, "stop": 8.4, "velocity": [0.0, 0.0, 0.05]}])
    t = a["t"]
    np.testing.assert_allclose(a["surface_offset"][-1], [0.0, 0.0, -0.04], atol=1e-4)  # a tick
    lost = t[np.flatnonzero((a["contact"] == 0.0) & (t > 4.0))[0]]
    assert lost < 4.05
    approach = a["f_d_ref"][(t > lost + 0.1) & (t < 4.5)]
    assert np.allclose(approach, 0.3, atol=0.01)
    tip = np.array([loop.robot.tool_position(q) for q in a["q"]])
    speed = np.linalg.norm(np.diff(tip, axis=0), axis=1) / loop.dt
    assert speed.max() < 0.4
    assert speed[(t[1:] > lost + 0.5) & (t[1:] < 5.0)].max() < 1.5 * 0.03
    again = t[np.flatnonzero((a["contact"] == 1.0) & (t > lost))[0]]
    assert again < 6.5
    recovered(m)
    assert m["force_max_N"] < m["force_bound_N"]


def test_a_surface_that_slides_away_slowly_is_followed():
    """Pulled away at 5 cm/s for 1 s: the tip follows it in contact (the push along zeta
    outruns it), in contact the force within 2 N of f_d on average."""
    _, a, m = run_default(8.0, surface_motion=[
        {"start": 4.0, "stop": 5.0, "velocity": [0.0, 0.0, -0.05]}])
    moving = (a["t"] > 4.1) & (a["t"] < 5.0)
    assert a["contact"][moving].mean() > 0.75  # 83 % measured: it bounces as it follows
    touching = moving & (a["contact"] == 1.0)
    assert np.abs(np.linalg.norm(a["F_e_true"][touching], axis=1) - 8.0).mean() < 2.0
    recovered(m)


@pytest.mark.parametrize(("sensors", "force_error"), [
    ({"force_noise_N": 0.2}, 0.3),
    ({"force_noise_N": 0.2, "force_filter_hz": 100.0}, 0.3),
    ({"force_spike_rate_hz": 5.0}, 0.3),
    ({"force_spike_rate_hz": 5.0, "force_noise_N": 0.2, "force_filter_hz": 100.0}, 0.3),
], ids=["noise", "noise+filter", "spikes", "all"])
def test_ft_noise_spikes_and_the_driver_filter(sensors, force_error):
    """The true contact force settles within 0.3 N of f_d under F/T noise (0.2 N per axis),
    one-sample 20 N spikes at 5 Hz and a 100 Hz low-pass; no spike trips the force bound."""
    loop, a, m = run_default(10.0, sensors=sensors)
    recovered(m)
    assert m["force_error_final_N"] < force_error
    assert m["force_max_N"] < m["force_bound_N"]
    if "force_spike_rate_hz" in sensors:
        assert 30 < loop.sensing.force_sensor.spikes < 70  # ~50 in 10 s
        assert not np.any(a["safety"].astype(int) & 2)  # the force bound never acted


def test_the_same_low_pass_on_tau_e_is_what_keeps_the_contact_quiet():
    """The law uses F_e and tau_e together: a 100 Hz low-pass on F_e alone makes the contact
    ring (~90 Hz); the same low-pass on both does not."""
    ringing = {}
    for tau_hz in (0.0, 100.0):
        _, a, m = run_default(5.0, sensors={"force_filter_hz": 100.0,
                                            "tau_e_filter_hz": tau_hz})
        F = np.linalg.norm(a["F_e_true"], axis=1)[-1000:]
        ringing[tau_hz] = float(F.std())
    assert ringing[0.0] > 1.0 and ringing[100.0] < 0.05, ringing


def test_butterworth_gain_and_phase_at_the_cutoff():
    from hvfc_viewer.rig.sensors import LowPass

    f = LowPass(1, 100.0, 0.001)
    t = np.arange(3000) * 1e-3
    x = np.sin(2 * np.pi * 100.0 * t)
    y = np.array([f(np.array([v]))[0] for v in x])
    z = np.exp(-2j * np.pi * 100.0 * t[1000:])
    h = np.sum(y[1000:] * z) / np.sum(x[1000:] * z)
    assert abs(h) == pytest.approx(2 ** -0.5, abs=2e-3)
    assert np.angle(h, deg=True) == pytest.approx(-90.0, abs=0.5)
    assert butterworth2(100.0, 0.001)[:3].sum() / (1 + butterworth2(100.0, 0.001)[3:].sum()) \
        == pytest.approx(1.0)  # unit DC gain


def test_the_momentum_observer_estimates_tau_e():
    """tau_e from the momentum observer (applied torque, q, dq, the Pinocchio model) against
    the simulator's exact one on the default run and on Case 2's push: its error is the
    first-order lag it is built to have (bandwidth K_O = 100 1/s), and the loop converges
    on it."""
    loop, a, m = run_default(10.0, sensors={"tau_e": "observer"}, disturbance=[
        {"link": 5, "force": [0.0, 13.0, 0.0], "start": 5.0, "stop": 7.0}])
    recovered(m)
    err = np.linalg.norm(a["tau_e"] - a["tau_e_true"], axis=1)
    t = a["t"]
    steady = ((t > 3.0) & (t < 5.0)) | (t > 7.5)
    assert err[steady].max() < 0.05  # [Nm] in steady contact
    push = (t > 5.2) & (t < 7.0)
    size = np.linalg.norm(a["tau_e_true"][push], axis=1)
    assert np.median(err[push] / size) < 0.02  # 2 % while the push is held
    assert m["tau_e_error_rms_Nm"] < 0.3


def test_model_mismatch_is_absorbed_by_the_observed_tau_e():
    """The controller's model 20 % heavier than the plant: with tau_e from the momentum
    observer (which sees the mismatch as an external torque, and the law cancels it in the
    task space, -Lambda J M^-1 tau_e) the loop converges, only the tool touching."""
    _, _, m = run_default(12.0, sensors={"tau_e": "observer"}, model={"mass_scale": 1.2})
    recovered(m)


def test_without_the_observer_a_small_mismatch_is_not_absorbed():
    """tau_e exact (the simulator's contacts only): 5 % heavier links in the model, and the
    soft vision loop (K_s: ~29 N/m) cannot hold the arm up to the surface; reported."""
    _, _, m = run_default(12.0, model={"mass_scale": 1.05})
    assert m["pixel_error_final_px"] > 10.0 and m["contact_fraction"] < 0.5


@pytest.mark.parametrize("model", [{"mass_scale": 0.8}, {"payload_kg": 1.0}],
                         ids=["lighter", "payload"])
def test_unmodelled_weight_sags_in_the_nullspace_and_it_is_reported(model):
    """The model 20 % lighter, or a 1 kg payload it does not know, tau_e observed: the task
    converges (pixel and force), but in the nullspace, where the law is compliant
    (K_d = 4 N m/rad) and tau_e is not cancelled (eq. 17), the unmodelled weight pulls
    the arm down until other links or the hand rest on the surface. The metrics say so."""
    _, _, m = run_default(12.0, sensors={"tau_e": "observer"}, model=model)
    assert m["pixel_error_final_px"] < 1.0 and m["force_error_final_N"] < 0.3
    assert m["link_contact_fraction"] > 0.5
