"""A Franka Panda (or franka-sim, which speaks the same protocol) as a `Robot`, through
pylibfranka's torque control (the `[franka]` extra, imported when a robot is made).

What the robot's side does and this class therefore does not: it compensates gravity with
its own model (so `write` sends the law's torque minus `gravity(q)`), and it checks every
command as its reflexes do (torque 87/12 N m, torque rate 1000 N m/s, joint limits...): a
command beyond them aborts the motion with the reflex's name, which `error` then holds
until `recover()`. Every command is therefore clipped and rate-limited here first
(`limit_torque`).

Signs: libfranka's estimates are what the robot exerts: `O_F_ext_hat_K` is the force the
robot applies to the environment (pulling the hand along +z reads -z: libfranka issue #26)
and `tau_ext_hat_filtered` the matching joint torque (tau_J - tau_J_d - g). The project's
tau_ext, acting ON the robot, is its negative; O_F_ext is `O_F_ext_hat_K[:3]` as it is.

Timing: libfranka stamps each state with the robot's 1 ms clock and `readOnce` returns the
time since the previous state it read: more than one period means the robot ran control
ticks without this loop's command (`missed_deadlines`). A robot that stops answering
raises within libfranka's UDP timeout (1 s, measured against a killed franka-sim); the
connection is first probed with a plain TCP connect bounded by `connect_timeout`, since
libfranka's own connect waits far longer for an unreachable host.
"""

from __future__ import annotations

import re
import socket
from collections.abc import Callable

import numpy as np

from hvfc_viewer.rig.device import DeviceError, DeviceLostError, RobotState, limit_torque
from hvfc_viewer.rig.robot import NQ, TORQUE_LIMITS, TORQUE_RATE_LIMIT

FCI_PORT = 1337  # libfranka's command port (the client cannot choose another)
DT = 0.001  # [s] the robot's control period
HOLD_DAMPING = np.array([10.0, 10.0, 10.0, 10.0, 3.0, 3.0, 3.0])  # [N m s/rad] hold()
INSTALL_HINT = "pip install 'hvfc_viewer[franka]'"
_NAMES = re.compile(r'"([a-z_0-9]+)"')


def _pylibfranka():
    try:
        import pylibfranka
    except ImportError as exc:
        raise ImportError(f"FrankaRobot needs pylibfranka: {INSTALL_HINT}") from exc
    return pylibfranka


def error_names(errors) -> list[str]:
    """The names of the flags set in a libfranka `Errors` (its str() is a JSON-like list
    of them, e.g. '["joint_position_limits_violation"]')."""
    return _NAMES.findall(str(errors))


class FrankaRobot:
    """`Robot` over libfranka's torque control. `gravity(q)` (7) is the law's own gravity
    model, subtracted before sending; `dry_run=True` connects and reads without starting
    torque control (write() then refuses, hold() does nothing: the robot holds itself).
    `realtime=True` makes libfranka insist on a real-time kernel, as on the real rig."""

    dt = DT

    def __init__(self, host: str, gravity: Callable[[np.ndarray], np.ndarray], *,
                 dry_run: bool = False, realtime: bool = False,
                 connect_timeout: float = 3.0, torque_limits: np.ndarray = TORQUE_LIMITS,
                 torque_rate: float = TORQUE_RATE_LIMIT,
                 hold_damping: np.ndarray = HOLD_DAMPING) -> None:
        self._pf = _pylibfranka()
        self.host = host
        self.gravity = gravity
        self.dry_run = dry_run
        self.connect_timeout = connect_timeout
        self.torque_limits = np.asarray(torque_limits, float)
        self.torque_rate = float(torque_rate)
        self.hold_damping = np.asarray(hold_damping, float)
        self._realtime = (self._pf.RealtimeConfig.kEnforce if realtime
                          else self._pf.RealtimeConfig.kIgnore)
        self.missed_deadlines = 0
        self.success_rate = 1.0  # the robot's control_command_success_rate, last read
        self.sent = np.zeros(NQ)  # the last torque sent [N m], gravity excluded
        # the robot's own last desired torque (its state's tau_J_d, gravity excluded): the
        # rate limit starts from it, as franka_hardware's does, not from what was sent (a
        # late command the robot did not apply would otherwise be its start)
        self.reference = np.zeros(NQ)
        self._error: str | None = None
        self._lost = False
        self._control = None
        self._fresh_control = False
        self._q: np.ndarray | None = None
        self._dq: np.ndarray | None = None
        self._robot = None
        self._connect()

    # -- connection ----------------------------------------------------------------------
    def _connect(self) -> None:
        try:
            socket.create_connection((self.host, FCI_PORT), self.connect_timeout).close()
        except OSError as exc:
            raise DeviceLostError("connection_failed", f"no Franka answers at {self.host}:"
                                  f"{FCI_PORT} within {self.connect_timeout} s ({exc})"
                                  ) from exc
        try:
            self._robot = self._pf.Robot(self.host, self._realtime)
        except RuntimeError as exc:
            raise DeviceLostError("connection_failed", f"libfranka could not connect to "
                                  f"{self.host}: {exc}") from exc
        self._lost = False

    def _fail(self, exc: Exception) -> None:
        """Record the robot's error for `exc` (raised by libfranka) and raise ours."""
        self._control = None
        if isinstance(exc, self._pf.ControlException):
            names = error_names(exc) or ["control_exception"]
            self._error = names[0]
            raise DeviceError(self._error, f"the robot at {self.host} aborted the motion: "
                              f"{exc} (recover() to go on)") from exc
        self._error = "connection_lost"
        self._lost = True
        raise DeviceLostError(self._error, f"the robot at {self.host} stopped answering: "
                              f"{exc}") from exc

    # -- one tick ------------------------------------------------------------------------
    def read(self) -> RobotState:
        if self._error is not None:
            raise DeviceError(self._error, f"the robot at {self.host} is stopped; recover() "
                              "first")
        try:
            if self.dry_run:
                state, period = self._robot.read_once(), None
            else:
                if self._control is None:
                    self._control = self._robot.start_torque_control()
                    self._fresh_control = True
                state, duration = self._control.readOnce()
                period = duration.to_sec()
        except RuntimeError as exc:
            self._fail(exc)
        self.reference = np.asarray(state.tau_J_d, float)
        if self._fresh_control:  # (the time since the last read says nothing of this loop)
            self.sent = self.reference
            self._fresh_control = False
        elif period is not None and period > 1.5 * self.dt:
            self.missed_deadlines += int(round(period / self.dt)) - 1
        self.success_rate = float(state.control_command_success_rate)
        names = error_names(state.current_errors)
        if names:
            self._error = names[0]
        self._q = np.asarray(state.q, float)
        self._dq = np.asarray(state.dq, float)
        return RobotState(t=state.time.to_sec(), q=self._q, dq=self._dq,
                          tau_ext=-np.asarray(state.tau_ext_hat_filtered, float),
                          O_F_ext=np.asarray(state.O_F_ext_hat_K[:3], float))

    def write(self, tau_cmd: np.ndarray) -> None:
        tau = np.asarray(tau_cmd, float)
        if tau.shape != (NQ,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"tau_cmd must be {NQ} finite joint torques [N m], got "
                             f"{np.array2string(tau, precision=3)}")
        if self.dry_run:
            raise DeviceError("dry_run", "a dry run sends no torques")
        self._send(tau - np.asarray(self.gravity(self._require_q()), float))

    def hold(self) -> None:
        if not self.dry_run:
            self._require_q()
            self._send(-self.hold_damping * self._dq)

    def _require_q(self) -> np.ndarray:
        if self._q is None or self._control is None:
            raise DeviceError(self._error or "no_tick", "write() or hold() needs a read() "
                              "of this tick first")
        return self._q

    def _send(self, tau_without_gravity: np.ndarray) -> None:
        # within one tick's rate of the robot's own last desired torque and of the last
        # one sent: the robot's check differences against the command it applied, the last
        # sent unless that one came too late (a busy machine)
        tau = limit_torque(tau_without_gravity, self.reference, self.dt, self.torque_limits,
                           self.torque_rate, also=self.sent)
        try:
            self._control.writeOnce(self._pf.Torques(tau.tolist()))
        except RuntimeError as exc:
            self._fail(exc)
        self.sent = tau

    # -- errors and the end --------------------------------------------------------------
    @property
    def error(self) -> str | None:
        return self._error

    def recover(self) -> None:
        """libfranka's automatic error recovery (reconnecting first if the connection was
        lost); the next read() starts torque control again."""
        self._control = None
        if self._lost:
            self._robot = None
            self._connect()
        try:
            self._robot.automatic_error_recovery()
        except RuntimeError as exc:
            self._fail(exc)
        self._error = None

    def close(self) -> None:
        """Finish the motion (the robot then holds its posture itself) and disconnect."""
        control, self._control = self._control, None
        if control is not None and self._error is None:
            finish = self._pf.Torques(self.sent.tolist())
            finish.motion_finished = True
            try:
                control.writeOnce(finish)
            except RuntimeError:
                pass  # closing anyway: the robot stops a motion whose commands cease
        self._robot = None

    def __enter__(self) -> FrankaRobot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
