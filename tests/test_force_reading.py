"""The paper's two readings of F_d: along the measured force (Remark 2, Fig. 4's caption)
and along the control force F_c (Case 1's text), the latter without a circular dependency:
this tick's F_d is along the previous tick's F_c."""

import dataclasses

import numpy as np
import pytest

from hvfc_viewer.errors import ConfigError
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.scenario import load_scenario, scenario_from_dict


def test_f_d_along_the_control_force_of_the_tick_before():
    sc = load_scenario("default")
    doc = {**sc.doc, "duration": 1.5, "force": {**sc.doc.get("force", {}),
                                                 "direction": "control"}}
    loop = Loop.from_scenario(scenario_from_dict(doc), vision="project")
    F_c_before = None
    compared = 0
    for _ in range(1500):
        loop.tick()
        row = loop.log.arrays()
        F_d = row["F_d"][-1]
        if F_c_before is not None and np.linalg.norm(F_c_before) > 2.0:  # past the blend
            np.testing.assert_allclose(F_d / np.linalg.norm(F_d),
                                       F_c_before / np.linalg.norm(F_c_before), atol=1e-12)
            assert np.linalg.norm(F_d) == pytest.approx(row["f_d_ref"][-1], rel=1e-12)
            compared += 1
        F_c_before = loop.controller._tick.fields.law.F_c.copy()
    a = loop.log.arrays()
    assert compared > 500 and a["contact"].any()
    # in contact F_c and F_e point the same way (the tool pushes into the surface)
    touching = a["contact"] > 0.5
    cos = np.einsum("ij,ij->i", a["F_d"][touching], a["F_e_true"][touching]) / (
        np.linalg.norm(a["F_d"][touching], axis=1) * np.linalg.norm(a["F_e_true"][touching],
                                                                    axis=1))
    assert np.median(cos) > 0.9


def test_the_measured_reading_is_the_default_and_a_bad_one_is_refused():
    default = dataclasses.replace(load_scenario("default"), duration=0.2)
    assert default.force.direction is None
    with pytest.raises(ConfigError, match='force.direction: expected "measured", "control"'):
        scenario_from_dict({"force": {"direction": "normal"}})
