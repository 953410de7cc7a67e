"""The public law interface (control/api.py): a user's Python law runs on the rig like a
built-in one, with the same references, safety layer, guard and log."""

import dataclasses
import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hvfc_viewer.control.api import Law, LawError, LawResult
from hvfc_viewer.control.laws import available_laws, resolve_law
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.scenario import load_scenario, scenario_from_dict

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE = f"{ROOT / 'examples' / 'laws' / 'pvfc.py'}:PVFC"


def run(law: str, seconds: float = 0.6, scenario: str = "default") -> Loop:
    sc = dataclasses.replace(load_scenario(scenario), duration=seconds)
    loop = Loop.from_scenario(sc, vision="project", law=law)
    for _ in range(int(round(seconds / loop.dt))):
        loop.tick()
    return loop


def test_the_example_pvfc_in_python_is_the_compiled_pvfc():
    """The example law (examples/laws/pvfc.py), run through the interface, gives the
    compiled PVFC's torques tick by tick: the same references (w, zeta, F_d) reach it and
    its torque goes through the same safety layer and guard."""
    python, compiled = run(EXAMPLE), run("pvfc")
    a, b = python.log.arrays(), compiled.log.arrays()
    assert len(a["t"]) == len(b["t"]) == 600
    scale = np.abs(b["tau_cmd"]).max()
    assert np.abs(a["tau_cmd"] - b["tau_cmd"]).max() <= 1e-9 * scale
    assert np.abs(a["tau"] - b["tau"]).max() <= 1e-9 * scale
    np.testing.assert_allclose(a["q"], b["q"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a["F_d"], b["F_d"], rtol=0, atol=1e-9)
    assert python.law_name == EXAMPLE and not python.stopped


class Raises(Law):
    name = "raises"

    def compute(self, u):
        if u.t > 0.1:
            raise ZeroDivisionError("a law's bug\nits last line")
        return u.g + u.C @ u.dq - 2.0 * u.dq


class WrongShape(Law):
    name = "wrong shape"

    def compute(self, u):
        return np.zeros(3)


def test_a_law_that_raises_is_a_safe_stop_naming_it_and_the_loop_runs_on():
    loop = run(f"{__name__}:Raises", seconds=0.3)
    assert loop.stopped
    assert loop.safety_reason == "the law raised: ZeroDivisionError: its last line"
    a = loop.log.arrays()
    assert len(a["t"]) == 300 and np.isfinite(a["tau"]).all()  # it ran on, held
    stops = [e for e in loop.events if e["kind"] == "safe_stop"]
    assert len(stops) == 1 and stops[0]["t"] == pytest.approx(0.101, abs=2e-3)
    loop.reset()  # a reset clears it
    assert not loop.stopped


def test_a_torque_of_the_wrong_shape_is_a_safe_stop_saying_so():
    loop = run(f"{__name__}:WrongShape", seconds=0.05)
    assert loop.stopped and "shape (3,)" in loop.safety_reason


class Counting(Law):
    name = "counting"

    def __init__(self):
        self.ticks, self.resets = 0, 0

    def reset(self):
        self.resets += 1

    def compute(self, u):
        self.ticks += 1
        return LawResult(u.g.copy(), terms={"ticks": float(self.ticks)})


def test_a_laws_reset_runs_at_the_start_and_at_every_reset():
    loop = run(f"{__name__}:Counting", seconds=0.01)
    law = loop.controller._user_law
    assert law.ticks == 10 and law.resets == 1
    loop.reset()
    assert law.resets == 2


@pytest.mark.parametrize("name,says", [
    ("lqr", "expected one of ('hvfc', 'pvfc', 'extended') or 'package.module:Class'"),
    ("nosuchmodule:Law", "cannot import nosuchmodule"),
    ("hvfc_viewer.control.api:Nope", "has no Law subclass Nope"),
    ("hvfc_viewer.control.api:Law", "does not define compute"),
    ("missing/file.py:Law", "no such file"),
    (3, "expected one of"),
])
def test_a_law_that_does_not_resolve_is_refused_saying_why(name, says):
    with pytest.raises(LawError, match=None) as exc:
        resolve_law(name)
    assert says in str(exc.value)
    with pytest.raises(ConfigError, match="controller.law"):
        scenario_from_dict({"controller": {"law": name}})


def test_a_scenario_names_a_users_law():
    sc = scenario_from_dict({"duration": 0.1, "controller": {"law": EXAMPLE}})
    assert sc.law == EXAMPLE
    loop = Loop.from_scenario(sc, vision="project")
    loop.tick()
    assert loop.law_name == EXAMPLE


def test_the_built_in_laws_resolve_to_the_compiled_step():
    assert available_laws()[:3] == ("hvfc", "pvfc", "extended")
    assert all(resolve_law(n) is None for n in ("hvfc", "pvfc", "extended"))


def test_an_installed_packages_law_is_found_by_its_entry_point(tmp_path):
    """A package that registers a law under `hvfc_viewer.laws` is offered by name."""
    (tmp_path / "mylaws.py").write_text(textwrap.dedent("""
        from hvfc_viewer.control.api import Law

        class Hold(Law):
            name = "hold"
            def compute(self, u):
                return u.g + u.C @ u.dq - 3.0 * u.dq
    """))
    info = tmp_path / "mylaws-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mylaws\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[hvfc_viewer.laws]\nhold = mylaws:Hold\n")
    code = ("from hvfc_viewer.control.laws import available_laws, resolve_law; "
            "print(available_laws()); print(resolve_law('hold').__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"},
                         check=True).stdout.splitlines()
    assert out == ["('hvfc', 'pvfc', 'extended', 'hold')", "Hold"]


def test_hvfc_run_takes_a_users_law_and_refuses_a_bad_one(tmp_path):
    hvfc = [sys.executable, "-m", "hvfc_viewer.cli"]
    ok = subprocess.run([*hvfc, "run", "default", "--law", EXAMPLE, "--vision", "project",
                         "--duration", "0.2"], capture_output=True, text=True, cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert '"law": "' + EXAMPLE + '"' in ok.stdout
    bad = subprocess.run([*hvfc, "run", "default", "--law", "nope:Nope"], capture_output=True,
                         text=True, cwd=tmp_path)
    assert bad.returncode == 2 and "argument --law: law 'nope:Nope': cannot import" in bad.stderr


def test_the_page_offers_a_users_law_and_runs_it(tmp_path):
    """A scenario that names a user's law: the page's dropdown lists it beside the built-in
    laws, the loop runs it, and a browser switches between it and a built-in law."""
    from conftest import wait_until
    from viser_client import ViserTestClient, free_port

    from hvfc_viewer.app.page import App

    sc = scenario_from_dict({"duration": 60.0, "controller": {"law": EXAMPLE}})
    app = App(sc, port=free_port(), records_root=tmp_path).start()
    try:
        assert app.controls.law.options == ("hvfc", "pvfc", "extended", EXAMPLE)
        wait_until(lambda: app.runner.latest() is not None
                   and app.runner.latest().snapshot.t > 0.5, what="the loop to run the law")
        assert app.loop.law_name == EXAMPLE and not app.loop.stopped
        with ViserTestClient(app.port) as client:
            client.send_gui_value("law", "hvfc")
            wait_until(lambda: app.loop.law_name == "hvfc", what="the built-in law")
            client.send_gui_value("law", EXAMPLE)
            wait_until(lambda: app.loop.law_name == EXAMPLE, what="the user's law again")
            t = app.runner.latest().snapshot.t
            wait_until(lambda: app.runner.latest().snapshot.t > t + 0.3, what="it to run on")
        assert not app.loop.stopped and not app.runner.errors
    finally:
        app.stop()
