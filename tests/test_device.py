"""The device layer's pieces that need no device: RobotState's checks, the torque limiter,
libfranka's error names, FrankaRobot's refusals before any robot answers."""

import sys

import numpy as np
import pytest

from hvfc_viewer.rig.device import DeviceLostError, RobotState, limit_torque
from hvfc_viewer.rig.franka import INSTALL_HINT, FrankaRobot, error_names
from hvfc_viewer.rig.robot import TORQUE_LIMITS


def test_robot_state_checks_its_shapes():
    state = RobotState(t=0.5, q=[0.1] * 7, dq=np.zeros(7), tau_ext=np.ones(7))
    assert state.q.dtype == float and state.O_F_ext is None
    with pytest.raises(ValueError, match=r"RobotState.dq must have shape \(7,\)"):
        RobotState(t=0.0, q=np.zeros(7), dq=np.zeros(6), tau_ext=np.zeros(7))
    with pytest.raises(ValueError, match="RobotState.O_F_ext"):
        RobotState(t=0.0, q=np.zeros(7), dq=np.zeros(7), tau_ext=np.zeros(7), O_F_ext=[1, 2])


def test_the_limiter_keeps_magnitude_and_rate():
    rng = np.random.default_rng(3)
    last = np.zeros(7)
    for _ in range(2000):
        tau = limit_torque(rng.normal(0.0, 80.0, 7), last, 0.001)
        assert np.all(np.abs(tau) <= TORQUE_LIMITS)
        assert np.all(np.abs(tau - last) <= 0.999999 + 1e-12)
        last = tau
    # a small change passes untouched; a 50 N m jump moves 0.999999 N m
    assert np.allclose(limit_torque(np.full(7, 0.5), np.zeros(7), 0.001), 0.5)
    assert np.allclose(limit_torque(np.full(7, 50.0), np.zeros(7), 0.001), 0.999999)


def test_libfranka_error_names():
    assert error_names('["joint_position_limits_violation", "joint_reflex"]') == [
        "joint_position_limits_violation", "joint_reflex"]
    message = ('libfranka: Move command aborted: motion aborted by reflex! '
               '["controller_torque_discontinuity"]')
    assert error_names(message) == ["controller_torque_discontinuity"]
    assert error_names("[]") == []


def test_without_pylibfranka_the_error_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pylibfranka", None)
    with pytest.raises(ImportError, match=INSTALL_HINT.replace("[", r"\[")):
        FrankaRobot("127.0.0.1", gravity=lambda q: np.zeros(7))


def test_no_robot_at_the_address_is_a_clear_error():
    pytest.importorskip("pylibfranka")
    # 127.0.0.254: a loopback address where nothing listens on the FCI port
    with pytest.raises(DeviceLostError, match="no Franka answers at 127.0.0.254:1337"):
        FrankaRobot("127.0.0.254", gravity=lambda q: np.zeros(7), connect_timeout=1.0)
