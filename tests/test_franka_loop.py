"""The project's loop on a Franka through pylibfranka, end to end on loopback: franka-sim
(libfranka's protocol over MuJoCo, tests/franka_sim.py) on 127.0.0.x runs the free-space
scenario (assets/scenarios/free_space.toml: the tip servoed to a pixel of the virtual
camera, vision "project", the force loop holding: franka-sim senses no contact) for 20 s
of the robot's clock; the same scenario on the MuJoCo plant; a run whose server is killed
mid-run; the page served with the robot, seen and clicked through the test client.

Skipped where franka-sim's venv cannot be made (no package index); under CI=true that
fails instead. The figures print with `pytest -s`.
"""

import pathlib
import re
import sys

import numpy as np
import pinocchio as pin
import pytest
from conftest import measure_slowness, scaled, wait_until
from franka_sim import FrankaSimProcess, franka_sim_python, free_loopback_host

from hvfc_viewer.rig.backend import open_franka
from hvfc_viewer.rig.robot import LWA, TORQUE_LIMITS, TORQUE_RATE_LIMIT, PandaModel
from hvfc_viewer.sim.record import load_record
from hvfc_viewer.sim.runner import run
from hvfc_viewer.sim.scenario import load_scenario

pytestmark = pytest.mark.slow

REPO = pathlib.Path(__file__).resolve().parent.parent
SCENARIO = "free_space"
DURATION = 20.0  # [s] of the robot's clock
PIXEL_TOLERANCE = 1.0  # [px] the tip at its target pixel
NULLSPACE_TOLERANCE = 0.1  # [rad] |N (q - q_d)| at the end (measured 0.063)
HELD_S, DRIFT_TOLERANCE = 5.0, 0.005  # [s], [rad] the posture still over the last 5 s
KILL_AFTER = 2000  # the scenario's ticks before the server is killed
# franka-sim's reports of a refused command: an abort, a reflex, a limit violation, lost
# commands (its communication check is off, so it only says so). (Not its "Error handling
# client" of FrankaRobot's TCP probe before libfranka connects, nor of the client leaving.)
_ABORT = re.compile(r"abort|reflex|violation|lost command", re.IGNORECASE)


@pytest.fixture(scope="module")
def sim_python():
    return franka_sim_python()


class RecordingRobot:
    """A FrankaRobot that keeps every torque it sent (gravity excluded, as the robot gets
    it) and the robot's own last desired torque it was limited from."""

    def __init__(self, inner) -> None:
        self.inner, self.sent, self.references = inner, [], []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def write(self, tau):
        self.inner.write(tau)
        self.sent.append(self.inner.sent.copy())
        self.references.append(self.inner.reference.copy())


def assert_robot_clock(t: np.ndarray, missed: int) -> None:
    """The logged times [s] step by whole ticks of the robot's 1 ms clock, at least one;
    the ticks skipped are no more than the robot's missed deadlines."""
    ticks = np.round(np.diff(t) / 1e-3)
    assert np.allclose(np.diff(t), ticks * 1e-3, atol=1e-6) and ticks.min() == 1
    assert int(np.sum(ticks - 1)) <= missed


def nullspace_error(q: np.ndarray, q_d: np.ndarray) -> float:
    """[rad] |N (q - q_d)|: the posture's part the tip's task leaves free, N = I - J^+ J
    of the tool tip's translation."""
    model = PandaModel()
    pin.computeJointJacobians(model.model, model.data, q)
    pin.updateFramePlacements(model.model, model.data)
    J = pin.getFrameJacobian(model.model, model.data, model.tool_frame_id, LWA)[:3]
    N = np.eye(7) - np.linalg.pinv(J) @ J
    return float(np.linalg.norm(N @ (q - q_d)))


@pytest.fixture(scope="module")
def franka_run(sim_python, tmp_path_factory):
    """The free-space scenario on franka-sim: (metrics, record, torques sent, each one's
    step from the robot's last desired torque, server log, slowness)."""
    out = tmp_path_factory.mktemp("franka") / "record"
    with FrankaSimProcess(free_loopback_host(), python=sim_python) as sim:
        robot = RecordingRobot(open_franka(f"franka://{sim.host}", PandaModel()))
        metrics = run(load_scenario(SCENARIO), vision="project", duration=DURATION,
                      out=out, robot=robot)
        log = sim.log
        busy = measure_slowness()  # the machine's slowness with franka-sim on it
    steps = np.array(robot.sent) - np.array(robot.references)
    return metrics, load_record(out), np.array(robot.sent), steps, log, busy


@pytest.fixture(scope="module")
def mujoco_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mujoco") / "record"
    metrics = run(load_scenario(SCENARIO), vision="project", duration=DURATION, out=out)
    return metrics, load_record(out)


def test_free_space_on_franka_sim_servoes_the_tip_within_the_limits(franka_run):
    metrics, record, sent, steps, server_log, busy = franka_run
    a = record.log
    q_d = np.deg2rad(record.scenario.scene.q0_deg)
    # the robot's clock: franka-sim's ticks, each one the loop's or counted as missed (it
    # slows its clock to its client, not always enough on a busy machine)
    assert record.ticks == metrics["steps"] == round(DURATION * 1000)
    assert_robot_clock(a["t"], metrics["missed_deadlines"])
    # the task: the tip at its pixel, the posture held, no reflex or abort
    assert metrics["pixel_error_final_px"] < PIXEL_TOLERANCE
    nullspace = nullspace_error(a["q"][-1], q_d)
    last = a["t"] >= a["t"][-1] - HELD_S
    drift = float(np.abs(a["q"][last] - a["q"][-1]).max())
    assert nullspace < NULLSPACE_TOLERANCE and drift < DRIFT_TOLERANCE
    assert metrics["robot_error"] is None and metrics["safety_stops"] == 0
    aborts = [line for line in server_log.splitlines() if _ABORT.search(line)]
    assert not aborts, "\n".join(aborts[:20])
    # the truth a real robot does not have: NaN; what it measures: finite
    assert np.all(np.isnan(a["F_e_true"])) and np.all(np.isnan(a["contact"]))
    assert np.all(np.isfinite(a["F_e"])) and np.all(np.isfinite(a["tau_e"]))
    # every torque sent (the move to the start and the run) within the robot's limits
    rate = np.abs(steps).max() / 1e-3
    assert rate <= TORQUE_RATE_LIMIT
    assert np.all(np.abs(sent) <= TORQUE_LIMITS)
    # the compute per tick is measured and printed (its bound is the benchmark's figure,
    # benchmarks/franka_vs_mujoco.py: a timed assertion fails on a busy machine)
    assert 0.0 < metrics["compute_cpu_p50_ms"] <= metrics["compute_cpu_p99_ms"]
    print(f"\nfranka-sim: pixel error final {metrics['pixel_error_final_px']:.4f} px, "
          f"nullspace error {nullspace:.4f} rad (drift {drift:.1e} over the last "
          f"{HELD_S:g} s), {len(sent)} torques sent, max rate "
          f"{rate:.3f} Nm/s, max |tau| / limit {np.max(np.abs(sent) / TORQUE_LIMITS):.3f}, "
          f"compute p50/p99 CPU {metrics['compute_cpu_p50_ms']:.3f}/"
          f"{metrics['compute_cpu_p99_ms']:.3f} ms, wall {metrics['compute_p50_ms']:.3f}/"
          f"{metrics['compute_p99_ms']:.3f} ms (machine slowness x{busy:.2f}), missed "
          f"{metrics['missed_deadlines']}")


def test_free_space_on_the_mujoco_plant_and_the_figure(mujoco_run, franka_run, tmp_path):
    metrics, record = mujoco_run
    assert metrics["pixel_error_final_px"] < PIXEL_TOLERANCE
    assert metrics["robot"] == "mujoco" and metrics["safety_stops"] == 0
    franka = franka_run[1]
    gap = np.abs(record.log["q"][-1] - franka.log["q"][-1]).max()
    sys.path.insert(0, str(REPO / "benchmarks"))
    from franka_vs_mujoco import figure

    png = figure(record.folder, franka.folder, tmp_path / "franka_vs_mujoco.png")
    assert png.stat().st_size > 10_000
    q_d = np.deg2rad(record.scenario.scene.q0_deg)
    print(f"\nMuJoCo: pixel error final {metrics['pixel_error_final_px']:.2e} px, nullspace "
          f"error {nullspace_error(record.log['q'][-1], q_d):.4f} rad; the final postures "
          f"differ by {gap:.4f} rad at most")


def test_a_killed_server_ends_the_run_in_a_safe_stop_with_its_record(sim_python, tmp_path,
                                                                    monkeypatch):
    """franka-sim killed KILL_AFTER ticks into the scenario: the run ends (no hang) in a
    safe stop naming the lost connection, its record whole up to the loss."""
    from hvfc_viewer.sim.loop import Loop

    tick = Loop.tick
    with FrankaSimProcess(free_loopback_host(), python=sim_python) as sim:
        def tick_and_kill(loop):  # the server gone between two ticks, as a pulled cable
            if loop.steps == KILL_AFTER and sim.alive():
                sim.kill()
            tick(loop)

        monkeypatch.setattr(Loop, "tick", tick_and_kill)
        metrics = run(load_scenario(SCENARIO), vision="project", duration=DURATION,
                      out=tmp_path / "record", robot=f"franka://{sim.host}")
        assert not sim.alive()
    message = metrics["robot_error"]
    assert message.startswith("connection_lost: the robot at") and "stopped answering" in message
    assert metrics["safety_reason"] == f"robot stopped: {message}"
    record = load_record(tmp_path / "record")
    assert not record.partial and record.meta["robot_error"] == message
    # every tick up to the loss (a state the server sent before it died may come after)
    assert record.ticks == metrics["steps"]
    assert KILL_AFTER <= record.ticks <= KILL_AFTER + 2
    assert_robot_clock(record.log["t"], metrics["missed_deadlines"])
    assert np.all(np.isfinite(record.log["tau"])) and np.all(np.isfinite(record.log["q"]))
    stops = [e for e in record.events if e["kind"] == "safe_stop"]
    assert len(stops) == 1 and message in stops[0]["reason"]
    print(f"\nkilled franka-sim: {record.ticks} ticks recorded ({record.log['t'][-1]:.3f} s), "
          f"the safe stop: {stops[0]['reason']!r}")


def test_the_page_shows_franka_sim_and_takes_clicks(sim_python, tmp_path):
    """`hvfc serve --robot franka://127.0.0.x`: the virtual camera's image reaches a
    browser, the robot's links are where the robot's measured posture puts them, and a
    click on the image, once the scenario runs, sets the target pixel."""
    from test_app import connected
    from viser_client import free_port

    from hvfc_viewer.app.page import IMAGE_NODE, App

    model = PandaModel()
    link5 = model.model.getFrameId("panda_link5")

    def link5_from_q(q):
        pin.framesForwardKinematics(model.model, model.data, q)
        return model.data.oMf[link5].translation.copy()

    def shown_link5(client):
        moves = [m for m in client.messages("SetPositionMessage")
                 if m["name"] == "/robot/panda_link5"]
        return np.asarray(moves[-1]["position"], float) if moves else None

    with FrankaSimProcess(free_loopback_host(), python=sim_python) as sim:
        app = App(load_scenario(SCENARIO), port=free_port(), records_root=tmp_path,
                  robot=f"franka://{sim.host}").start()
        try:
            assert app.loop.rig is not None
            with connected(app) as (client, view):
                client.wait_for(lambda m: m["type"] == "SceneNodeUpdateMessage"
                                and m["name"] == IMAGE_NODE and "_data" in m["updates"],
                                timeout=scaled(10.0))
                wait_until(lambda: not app.loop.starting or app.loop.robot_error,
                           timeout=60.0, what="the robot at the scenario's start posture")
                assert app.loop.robot_error is None
                # the link where the robot's measured q puts it (the plant follows it)
                wait_until(lambda: shown_link5(client) is not None and np.linalg.norm(
                    shown_link5(client) - link5_from_q(app.runner.latest().snapshot.q))
                    < 2e-3, what="link 5 at the robot's posture")
                u, v = 330.0, 270.0
                o, d = view.panel.ray_through_pixel(u, v)
                client.click_scene(o, d)
                wait_until(lambda: np.abs(app.loop.p_d_fixed - [u, v]).max() < 0.5,
                           what="p_d to follow the click")
            assert app.loop.robot_error is None and not app.loop.stopped
        finally:
            app.stop()
