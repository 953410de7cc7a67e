"""FrankaRobot against franka-sim (libfranka's protocol over MuJoCo, Menagerie's Panda):
connection and dry run, a held posture under torque control within the robot's limits, a
reflex named and recovered, a server killed mid-run detected without a hang.

Skipped where franka-sim's venv cannot be made (no package index); under CI=true that
fails instead. The figures (ticks a second, compute per tick, posture error, time to
detect a killed server) print with `pytest -s`.
"""

import time

import numpy as np
import pinocchio as pin
import pytest
from franka_sim import FrankaSimProcess, franka_sim_python, free_loopback_host

from hvfc_viewer.rig.device import DeviceError, DeviceLostError, Robot
from hvfc_viewer.rig.robot import TORQUE_LIMITS, TORQUE_RATE_LIMIT

pytestmark = pytest.mark.slow

# libfranka's joint impedance example's stiffness [N m/rad] and 0.4 x its damping
# [N m s/rad]: its own damping (50 on joints 1-4) makes franka-sim's start posture ring and
# grow (joints 1 and 3 aligned: a light mode, ~13 Hz) into a joint_velocity_violation.
STIFFNESS = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
DAMPING = np.array([20.0, 20.0, 20.0, 20.0, 12.0, 10.0, 6.0])
STEP = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0])  # [rad] the posture's step (joint 4)
SETTLED_ERROR = 1e-3  # [rad] measured below 1e-5: the robot carries its own weight


@pytest.fixture(scope="module")
def sim_python():
    return franka_sim_python()


@pytest.fixture(scope="module")
def server(sim_python):
    with FrankaSimProcess(free_loopback_host(), python=sim_python) as sim:
        yield sim


@pytest.fixture(scope="module")
def gravity(robot):
    """The project's gravity g(q) (Pinocchio, example-robot-data's URDF)."""
    model, data = robot.model, robot.data
    return lambda q: pin.computeGeneralizedGravity(model, data, q)


def make_robot(host, gravity, **options):
    from hvfc_viewer.rig.franka import FrankaRobot
    return FrankaRobot(host, gravity, **options)


def test_connect_read_model_and_dry_run(server, gravity):
    import pylibfranka as pf
    raw = pf.Robot(server.host, pf.RealtimeConfig.kIgnore)
    state = raw.read_once()
    assert len(state.q) == 7 and state.robot_mode == pf.RobotMode.Idle
    g = np.asarray(raw.load_model().gravity(state))
    assert g.shape == (7,) and np.all(np.isfinite(g))
    del raw
    with make_robot(server.host, gravity, dry_run=True) as robot:
        assert isinstance(robot, Robot)
        first, second = robot.read(), robot.read()
        assert second.t > first.t
        # franka-sim starts at its own rest posture, q4 = -1.57, q6 = 1.57, q7 = 0.785
        assert np.allclose(second.q[[3, 5, 6]], [-1.57, 1.57, 0.785], atol=0.05)
        assert np.all(second.tau_ext == 0.0) and np.all(second.O_F_ext == 0.0)
        robot.hold()  # a dry run's hold leaves the robot to hold itself
        with pytest.raises(DeviceError, match="dry_run"):
            robot.write(np.zeros(7))
        assert robot.error is None


def test_hold_a_posture_and_a_step_within_the_limits(server, gravity):
    """A joint impedance on the start posture, stepped 0.1 rad on joint 4 after 1000 ticks
    (a 60 N m step: the rate limit ramps it): no reflex, every command within the torque
    and rate limits, the posture settled within SETTLED_ERROR."""
    ticks, step_at = 5000, 1000
    sent, references, compute, errors, times = [], [], [], [], []
    with make_robot(server.host, gravity) as robot:
        q_start = robot.read().q
        robot.hold()
        wall = time.perf_counter()
        for k in range(ticks):
            state = robot.read()
            began = time.perf_counter()
            target = q_start + (STEP if k >= step_at else 0.0)
            tau = gravity(state.q) + STIFFNESS * (target - state.q) - DAMPING * state.dq
            compute.append(time.perf_counter() - began)
            robot.write(tau)
            sent.append(robot.sent.copy())
            references.append(robot.reference.copy())
            errors.append(np.abs(target - state.q).max())
            times.append(state.t)
        wall = time.perf_counter() - wall
        assert robot.error is None
        missed = robot.missed_deadlines
    sent = np.array(sent)
    # each command within one tick's rate of the robot's own last desired torque
    rate = np.abs(sent - np.array(references)).max() / robot.dt
    assert rate <= TORQUE_RATE_LIMIT
    assert np.all(np.abs(sent) <= TORQUE_LIMITS)
    assert rate > 0.99 * TORQUE_RATE_LIMIT  # the step was ramped at the limit
    settled = max(errors[-1000:])
    assert settled < SETTLED_ERROR
    print(f"\nfranka-sim: {ticks / wall:.0f} ticks/s ({wall:.1f} s wall for "
          f"{times[-1] - times[0]:.1f} s robot time), missed {missed}; compute p50/p99 "
          f"{np.percentile(compute, 50) * 1e6:.0f}/{np.percentile(compute, 99) * 1e6:.0f} us;"
          f" max rate {rate:.3f} Nm/s; posture error before the step "
          f"{max(errors[200:step_at]):.1e} rad, settled {settled:.1e} rad")


def test_a_reflex_is_named_and_recovered(server, gravity):
    """A 5 N m jump in one tick (5000 N m/s), sent past the rate limit: the robot's own
    controller_torque_discontinuity, named by `error`, cleared by recover()."""
    import pylibfranka as pf
    with make_robot(server.host, gravity) as robot:
        robot.read()
        robot._control.writeOnce(pf.Torques([5.0, 0, 0, 0, 0, 0, 0]))
        with pytest.raises(DeviceError, match="controller_torque_discontinuity"):
            robot.read()
            robot.hold()
            robot.read()
        assert robot.error == "controller_torque_discontinuity"
        with pytest.raises(DeviceError, match="recover"):
            robot.read()
        robot.recover()
        assert robot.error is None
        for _ in range(50):
            robot.read()
            robot.hold()
        assert robot.error is None


def test_a_killed_server_is_detected_within_a_bounded_time(sim_python, gravity):
    with FrankaSimProcess(free_loopback_host(), python=sim_python) as sim:
        robot = make_robot(sim.host, gravity)
        for _ in range(200):
            robot.read()
            robot.hold()
        sim.kill()
        killed = time.perf_counter()
        with pytest.raises(DeviceLostError, match="stopped answering"):
            for _ in range(100000):
                robot.read()
                robot.hold()
        detected = time.perf_counter() - killed
        assert robot.error == "connection_lost"
        assert detected < 5.0  # libfranka's UDP timeout is 1 s: a bound, not a speed
        with pytest.raises(DeviceLostError, match="connection_failed"):
            robot.recover()
        robot.close()
    print(f"\nkilled franka-sim detected after {detected:.2f} s")
