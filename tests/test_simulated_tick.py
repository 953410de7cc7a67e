"""The simulated plant's compiled tick (control.compiled.simulated_step: F_e off the wrist
sensor, the row's truth, the law in one call) against the loop's general tick, which reads
the plant through the robot interface and the sensing in Python: the same log, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import tomllib

from hvfc_viewer.paths import SCENARIOS_DIR
from hvfc_viewer.sim.log import split_rows
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.scenario import Scenario, load_scenario, scenario_from_dict


def _faults() -> Scenario:
    """The default scenario with the marker hidden for 0.3 s and the surface moved."""
    doc = tomllib.loads((SCENARIOS_DIR / "default.toml").read_text())
    doc["occlusion"] = [{"start": 1.2, "stop": 1.5}]
    doc["surface_motion"] = [{"start": 1.8, "stop": 2.2, "velocity": [0.0, 0.0, -0.02]}]
    return scenario_from_dict(doc)


def _log(name: str, law: str | None, compiled: bool, ticks: int) -> np.ndarray:
    scenario = _faults() if name == "faults" else load_scenario(name)
    loop = Loop.from_scenario(scenario, vision="project", law=law)
    try:
        assert loop._sensors is not None  # ideal sensors on the plant: the compiled tick
        if not compiled:
            loop._sensors = None  # the general tick
        for _ in range(ticks):
            loop.tick()
        return loop.log.rows[:loop.log.n].copy()
    finally:
        loop.close()


@pytest.mark.parametrize(("name", "law", "ticks"), [
    ("default", None, 2500),  # the approach, the touch, pressing
    ("case2_push", None, 4300),  # a push on link 5 from 4 s: tau_e with the disturbance's
    ("case1_ellipse", "extended", 1500),  # a moving target; the tool's axis
    ("faults", None, 2500),  # the marker lost and seen again; the surface moving
])
def test_the_compiled_tick_logs_what_the_general_tick_logs(name, law, ticks):
    compiled, general = _log(name, law, True, ticks), _log(name, law, False, ticks)
    assert compiled.shape == general.shape == (ticks, compiled.shape[1])
    np.testing.assert_array_equal(compiled, general)
    a = split_rows(compiled)
    assert np.isfinite(a["q"]).all() and np.isfinite(a["dq"]).all()
    if name == "faults":  # the faults did happen: the vision faded, the surface moved
        assert a["w"].min() < 0.5 and np.isnan(a["p_meas"][1300]).all()
        assert a["surface_offset"][-1, 2] == pytest.approx(-0.008, abs=1e-6)


def test_sensor_models_keep_the_general_tick():
    sc = load_scenario("default")
    noisy = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, force_noise_N=0.1))
    loop = Loop.from_scenario(noisy, vision="project")
    try:
        assert loop._sensors is None
        loop.tick()
        assert loop.log.n == 1
    finally:
        loop.close()
