"""Physics that fails is never a silent reset: an unstable MuJoCo step freezes the plant
(its time still running), latches a safe stop "simulation unstable", marks a headless run
diverged, and `reset` recovers fully. Disturbances are bounded where they come in (a
scenario, the page's gizmo) by DISTURBANCE_MAX_N, at which the physics stays sound."""

import dataclasses
import json

import numpy as np
import pytest

from hvfc_viewer.errors import ConfigError
from hvfc_viewer.rig.plant import DISTURBANCE_MAX_N, Plant
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.runner import compute_metrics, run
from hvfc_viewer.sim.scenario import Disturbance, scenario_from_dict

PUSH_AT = 0.3  # [s]


def billion_newton_push(duration=0.6):
    """The default scenario with a 1e9 N push on link 5 from PUSH_AT, past the file's
    validation (a scenario file refuses it: see below), as a bug elsewhere could send."""
    sc = scenario_from_dict({"duration": duration})
    return dataclasses.replace(sc, disturbances=(
        Disturbance(link=5, force=(0.0, 1e9, 0.0), start=PUSH_AT, stop=duration),))


def test_a_scenario_push_beyond_the_maximum_is_refused_naming_the_key():
    for force in ([0.0, 1e9, 0.0], [0.0, 0.0, -DISTURBANCE_MAX_N * 1.01], [80.0, 80.0, 0.0]):
        with pytest.raises(ConfigError, match=r"disturbance\[0\]\.force: at most 100 N"):
            scenario_from_dict({"disturbance": [{"force": force}]})
    for profile in ("constant", "sine"):  # at the maximum: admitted
        sc = scenario_from_dict({"disturbance": [
            {"force": [0.0, DISTURBANCE_MAX_N, 0.0], "profile": profile}]})
        assert np.linalg.norm(sc.disturbances[0].force) == DISTURBANCE_MAX_N


def test_the_plant_refuses_a_non_finite_force():
    with Plant(visuals=False) as plant:
        for bad in ([np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]):
            with pytest.raises(ValueError, match="disturbance force must be finite"):
                plant.set_disturbance("panda_link5", np.array(bad))
        assert plant.disturbance() is None


def test_a_billion_newton_push_is_a_safe_stop_not_a_reset():
    """Before: MuJoCo reset itself (time back to 0, the arm at its zero pose), the safe
    stop named the overspeed and the run had "diverged": false."""
    loop = Loop.from_scenario(billion_newton_push(), vision="project")
    try:
        for _ in range(int(round(PUSH_AT / loop.dt))):
            loop.tick()
        assert loop.plant.unstable is None and not loop.stopped
        before = {k: v.copy() for k, v in loop.log.arrays().items()}
        for _ in range(300):
            loop.tick()
        a = loop.log.arrays()
        t = a["t"]
        np.testing.assert_allclose(np.diff(t), loop.dt, rtol=1e-9)  # never back to 0
        assert loop.plant.time == pytest.approx(0.6)
        assert loop.stopped and loop.safety_reason == "simulation unstable"
        assert loop.safety_stops == 1
        assert "acceleration" in loop.plant.unstable
        frozen = np.flatnonzero(t > PUSH_AT + 0.01)
        assert np.all(a["q"][frozen] == a["q"][frozen[0]])  # held, not at MuJoCo's zero pose
        assert np.all(a["dq"][frozen] == 0.0)
        for name in ("q", "dq", "tau", "F_e", "tau_e", "F_d"):
            assert np.all(np.isfinite(a[name])), name
        stops = [e for e in loop.events if e["kind"] == "safe_stop"]
        assert stops[-1]["reason"] == "simulation unstable"
        assert "MuJoCo" in stops[-1]["detail"]
        m = compute_metrics(loop, 1.0)
        assert m["diverged"] is True and m["safety_reason"] == "simulation unstable"
        assert "acceleration" in m["simulation_unstable"]
        json.dumps(m)  # a record's metrics.json

        loop.reset()  # recovers fully: the same run as from a fresh start
        assert loop.plant.unstable is None and not loop.stopped and loop.plant.time == 0.0
        for _ in range(int(round(PUSH_AT / loop.dt))):
            loop.tick()
        again = loop.log.arrays()
        for name in ("t", "q", "dq", "tau", "F_e"):
            np.testing.assert_array_equal(again[name], before[name])
        assert not loop.stopped and loop.safety_stops == 1
    finally:
        loop.plant.close()


def test_the_headless_run_reports_it_diverged_and_the_command_exits_1(monkeypatch, capsys,
                                                                    tmp_path):
    from hvfc_viewer import cli
    from hvfc_viewer.sim.record import load_record

    m = run(billion_newton_push(0.4), vision="project", out=tmp_path / "run")
    assert m["diverged"] is True and m["safety_reason"] == "simulation unstable"
    assert m["steps"] == 400
    record = load_record(tmp_path / "run")  # its record is a record like any other
    assert record.metrics["simulation_unstable"] == m["simulation_unstable"]
    assert [e["reason"] for e in record.events if e["kind"] == "safe_stop"][-1] == \
        "simulation unstable"
    monkeypatch.setattr("hvfc_viewer.sim.scenario.load_scenario",
                        lambda _name: billion_newton_push(0.4))
    assert cli.main(["run", "default", "--vision", "project"]) == 1
    err = capsys.readouterr().err
    assert "hvfc run: the simulation went unstable (MuJoCo: NaN, infinite or huge" in err


def test_a_velocity_no_physics_can_integrate_freezes_the_plant_at_rest():
    """MuJoCo's check of the state before a step (a velocity of 1e12 rad/s): frozen at
    that pose, at rest; its time runs on; reset clears it."""
    with Plant(visuals=False) as plant:
        for _ in range(10):
            plant.step(np.zeros(7))
        q = plant.q
        plant.data.qvel[3] = 1e12
        plant.step(np.zeros(7))
        assert "velocity" in plant.unstable and "t = 0.010 s" in plant.unstable
        np.testing.assert_array_equal(plant.q, q)
        assert np.all(plant.dq == 0.0)
        for k in range(5):
            plant.step(np.full(7, 50.0))
            assert plant.time == pytest.approx(0.012 + 0.001 * k)
            np.testing.assert_array_equal(plant.q, q)
        assert np.all(np.isfinite(plant.wrist_force()))
        plant.reset()
        assert plant.unstable is None and plant.time == 0.0
        plant.step(np.zeros(7))
        assert plant.unstable is None and plant.time == pytest.approx(0.001)


@pytest.mark.slow
def test_ten_times_the_maximum_on_every_link_keeps_the_physics_sound():
    """1000 N on each robot link, sideways then down, 0.4 s: MuJoCo never warns (the
    safety layer may stop the arm, which is its job); the bound leaves a margin of 10."""
    loop = Loop.from_scenario(scenario_from_dict({"duration": 0.4}), vision="project",
                              log=False)
    plant = loop.plant
    links = [plant.model.body(i).name for i in sorted(plant._robot_bodies)][1:]
    assert len(links) == 12  # links 1-8, the hand, its tool-tip frame and the fingers
    try:
        for link in links:
            loop.reset()
            for k in range(400):
                side = (k // 100) % 2 == 0
                force = 10 * DISTURBANCE_MAX_N * np.array([0.0, 1.0, 0.0] if side
                                                          else [0.0, 0.0, -1.0])
                plant.set_disturbance(link, force)
                loop.tick()
            assert plant.unstable is None, link
            assert loop.safety_reason != "simulation unstable", link
    finally:
        plant.close()
