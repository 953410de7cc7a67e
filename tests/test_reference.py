"""The compiled law held to the readable one (control/reference.py), as Pinocchio holds one
algorithm to another: on random states, on the fixed states of tests/data, and on the
ticks of logged runs; and the three built-in laws' torques on short runs held to the ones
recorded in tests/data/law_torques_runs.npz.

That file was written by this module on the code before the controller's records were
named (commit ad9f088), with

    .venv/bin/python tests/test_reference.py --write

for each of hvfc, pvfc and extended on the default and case1_ellipse scenarios, vision
"project": 1.0 s (the touch-down included: contact at 0.58 s and 0.71 s) of `tau_cmd`
(the law's torque) and `tau` (the torque sent) per tick, under the keys
"<scenario>/<law>/tau_cmd" and "<scenario>/<law>/tau".
"""

import dataclasses
import json
import pathlib
import sys
import types

import numpy as np
import pytest
from test_control import CAMERA, random_case

from hvfc_viewer.control import reference
from hvfc_viewer.control.law import Gains, hvfc, pvfc
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.scenario import load_scenario

REL_TOL = 1e-12  # the compiled law against the reference: max |difference| / max |tau|
PAPER_TORQUES = pathlib.Path(__file__).parent / "data" / "paper_law_torques.json"
RUN_TORQUES = pathlib.Path(__file__).parent / "data" / "law_torques_runs.npz"
RUN_SCENARIOS, RUN_LAWS = ("default", "case1_ellipse"), ("hvfc", "pvfc", "extended")
RUN_SECONDS = 1.0
LAWS = {"hvfc": (hvfc, reference.hvfc), "pvfc": (pvfc, reference.pvfc)}


def inputs(terms, q, dq, p, F_e, tau_e, p_d, F_d, q_d, gains, camera=CAMERA):
    """The reference's named inputs, from the model terms and the measurements."""
    return types.SimpleNamespace(M=terms.M, C=terms.C, g=terms.g, J=terms.J, dJ=terms.dJ,
                                 q=q, dq=dq, p=p, F_e=F_e, tau_e=tau_e, p_d=p_d, F_d=F_d,
                                 q_d=q_d, gains=gains, camera=camera)


def relative_error(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


@pytest.mark.parametrize("name", LAWS)
def test_the_compiled_law_equals_the_reference_on_random_states(robot, name):
    compiled, readable = LAWS[name]
    rng = np.random.default_rng(11)
    gains = Gains.make(K_s=[1e-4, 2e-4, 3e-4], K_v=[10, 12, 9], K_I=[30, 34, 38], k_f=1.3,
                       B_d=np.linspace(4, 9, 7), K_d=np.linspace(1, 8, 7))
    for _ in range(100):
        terms, meas, ref = random_case(robot, rng)
        out = compiled(terms, meas, ref, gains, CAMERA)
        paper = readable(inputs(terms, meas.q, meas.dq, meas.p, meas.F_e, meas.tau_e,
                                ref.p_d, ref.F_d, ref.q_d, gains))
        assert relative_error(out.tau, paper.tau) <= REL_TOL
        assert relative_error(out.F_c, paper.F_c) <= REL_TOL
        assert relative_error(out.tau_null, paper.tau_null) <= REL_TOL
        np.testing.assert_allclose(out.zeta, paper.zeta, rtol=0, atol=1e-14)
        np.testing.assert_allclose(out.Lambda, paper.Lambda, rtol=1e-12)


def test_the_reference_gives_the_recorded_paper_torques(robot):
    """tests/data holds tau_c at three fixed states from before the extended law existed."""
    for case in json.loads(PAPER_TORQUES.read_text())["cases"]:
        q, dq = np.array(case["q"]), np.array(case["dq"])
        u = inputs(robot.terms(q, dq), q, dq, np.array(case["p"]), np.array(case["F_e"]),
                   np.array(case["tau_e"]), np.array(case["p_d"]), np.array(case["F_d"]),
                   np.array(case["q_d"]), Gains.make())
        for name in LAWS:
            assert relative_error(LAWS[name][1](u).tau, case[name]) <= REL_TOL


def test_the_reference_properties_hold(robot):
    """Property 1 (zeta^T D = 0, |zeta| = 1) and the nullspace projector's (J N = 0,
    N N = N, M N = N^T M), as the paper states them."""
    rng = np.random.default_rng(3)
    terms, meas, ref = random_case(robot, rng)
    paper = reference.hvfc(inputs(terms, meas.q, meas.dq, meas.p, meas.F_e, meas.tau_e,
                                  ref.p_d, ref.F_d, ref.q_d, Gains.make()))
    scale = np.abs(paper.D).max()
    np.testing.assert_allclose(paper.zeta @ paper.D, 0.0, atol=1e-12 * scale)
    assert np.linalg.norm(paper.zeta) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(terms.J @ paper.N, 0.0, atol=1e-12)
    np.testing.assert_allclose(paper.N @ paper.N, paper.N, atol=1e-12)
    np.testing.assert_allclose(terms.M @ paper.N, paper.N.T @ terms.M, atol=1e-12)


@pytest.mark.parametrize("scenario,law", [("default", "hvfc"), ("default", "pvfc"),
                                          ("case1_ellipse", "hvfc")])
def test_the_logged_torques_are_the_references(robot, scenario, law):
    """A logged run's every tick (after the marker is first seen): the law's torque
    (`tau_cmd`) is the reference's at the logged inputs, with K_s scaled by the vision
    weight `w` as the loop applies it."""
    sc = dataclasses.replace(load_scenario(scenario), duration=0.4)
    loop = Loop.from_scenario(sc, vision="project", law=law)
    for _ in range(int(round(sc.duration / loop.dt))):
        loop.tick()
    a = loop.log.arrays()
    seen = np.flatnonzero(np.isfinite(a["p_meas"][:, 0]))
    assert seen.size > 200
    compared = 0
    for k in seen[::7]:
        q, dq = a["q"][k], a["dq"][k]
        gains = loop.gains.replace(K_s=loop.gains.K_s * a["w"][k])
        u = inputs(robot.terms(q, dq), q, dq, a["p_meas"][k], a["F_e"][k], a["tau_e"][k],
                   a["p_d"][k], a["F_d"][k], loop.q_d, gains, loop.camera)
        assert relative_error(a["tau_cmd"][k], LAWS[law][1](u).tau) <= REL_TOL
        compared += 1
    assert compared > 30


def test_remark_2s_direction_matches_the_compiled_one():
    from hvfc_viewer.control.law import desired_force

    rng = np.random.default_rng(4)
    for _ in range(50):
        F_e = rng.normal(0, rng.choice([0.1, 1.0, 10.0]), 3)
        zeta = rng.normal(size=3)
        zeta /= np.linalg.norm(zeta)
        np.testing.assert_allclose(reference.desired_force(F_e, zeta, 8.0),
                                   desired_force(F_e, zeta, 8.0), rtol=1e-14, atol=1e-14)



def logged_torques(scenario: str, law: str) -> dict[str, np.ndarray]:
    """`tau_cmd` and `tau` of every tick of RUN_SECONDS of the scenario under the law."""
    sc = dataclasses.replace(load_scenario(scenario), duration=RUN_SECONDS)
    loop = Loop.from_scenario(sc, vision="project", law=law)
    for _ in range(int(round(sc.duration / loop.dt))):
        loop.tick()
    a = loop.log.arrays()
    return {"tau_cmd": a["tau_cmd"].copy(), "tau": a["tau"].copy()}


@pytest.mark.parametrize("scenario", RUN_SCENARIOS)
@pytest.mark.parametrize("law", RUN_LAWS)
def test_the_laws_torques_on_logged_runs_are_the_recorded_ones(scenario, law):
    recorded = np.load(RUN_TORQUES)
    for key, values in logged_torques(scenario, law).items():
        before = recorded[f"{scenario}/{law}/{key}"]
        assert values.shape == before.shape == (1000, 7)
        assert relative_error(values, before) <= REL_TOL, f"{scenario}/{law}/{key}"


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    arrays = {f"{s}/{law}/{k}": v for s in RUN_SCENARIOS for law in RUN_LAWS
              for k, v in logged_torques(s, law).items()}
    np.savez_compressed(RUN_TORQUES, **arrays)
    print(f"wrote {RUN_TORQUES} ({len(arrays)} arrays)")
