"""The safety layer: reflexes after the law, like a real Panda's, always on.

In the order `step.controller_step` applies them, each tick:

- force bound: ||F_e|| above `max_force_N` (default 3 f_d) switches the reflex on. The
  force reference backs off to 0 (`kernels.force_reference`) and the arm stops pushing:
  the law's designed force F_net (the part of F_c that accelerates the tip) is clipped,
  along u = F_e / ||F_e||, to at most -gain (||F_e|| - F_max / 2): it pulls back. The
  reflex releases below F_max / 2, and the touch is found and ramped again;
- the tool-tip speed limit: above `max_tip_speed`, a Cartesian brake
  -brake (|dx| - v_max) dx / |dx|;
- the joint velocity limits (the Panda's, 2.175 / 2.61 rad/s): a joint brake beyond them;
- the joint position limits: a spring-damper in a margin inside each limit;
- the torque and torque-rate limits and the NaN guard (`kernels.guard`), last.

A non-finite state, a joint at 1.5 times its speed limit, or any limit held for longer
than `trip_ms` (the force bound, the tip or joint speed, a joint at its limit, a torque
saturated, non-finite commands refused; counted with a leak, `count_limits`, so that an
oscillation hitting a limit again and again counts too) trips a **safe stop**: gravity
compensation plus joint damping, through the torque guard (so the torque slews at the rate
limit), latched until `Loop.reset`. Its reason is kept (`layout.REASONS`). The plant's
physics going unstable (`rig.plant.Plant.unstable`) is a safe stop too (`stop_unstable`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import ConfigError
from ..rig.robot import JOINT_SPEED_LIMITS, NQ
from ..rig.scene import number
from .law import F_D_RANGE
from .layout import (
    KERNEL_OPTS,
    LEAK,
    LIMIT_FORCE,
    LIMIT_JOINT_POSITION,
    LIMIT_JOINT_SPEED,
    LIMIT_TIP_SPEED,
    N_LIMITS,
    OVERSPEED,
    REASON_LAW_ERROR,
    REASON_NON_FINITE,
    REASON_OVERSPEED,
    REASON_UNSTABLE,
)
from .records import SAFETY_PARAMS, Packed

_OPTS = KERNEL_OPTS
REFLEX_RELEASE = 0.5  # the force-bound reflex releases below this share of F_max
REFLEX_TICKS = 3  # ... and acts once the bound has been passed this many ticks in a row
FORCE_BOUND_FACTOR = 3.0  # the default force bound: this many times f_d
# [N] no force bound of the safety layer is above this: 3 x the largest admissible f_d
MAX_FORCE_BOUND_N = FORCE_BOUND_FACTOR * F_D_RANGE[1]
VISION_FADE_OUT_S = 0.1  # [s] the vision terms fade out over this long once the marker
VISION_FADE_IN_S = 0.3  # is lost, and back in over this long once it is seen again


@dataclass(frozen=True)
class SafetyConfig:
    """The safety layer's limits (scenario table `[safety]`; units in brackets)."""

    max_force_N: float | None = None  # [N] force bound, at most MAX_FORCE_BOUND_N; None:
    # 3 f_d (following f_d)
    reflex_gain: float = 2.0  # [-] pull-back force per newton above F_max / 2
    max_tip_speed: float = 0.5  # [m/s] tool-tip speed limit
    tip_brake: float = 200.0  # [N s/m] brake beyond it
    trip_ms: float = 200.0  # [ms] a limit held longer than this trips a safe stop
    stop_damping: float = 10.0  # [1/s] the safe stop's joint damping is this x diag(M)
    joint_brake: float = 5.0  # [N m s/rad] beyond a joint's speed limit
    joint_margin_deg: float = 5.0  # [deg] soft joint limit: inside each position limit
    joint_stiffness: float = 60.0  # [N m/rad] ... its spring
    joint_damping: float = 6.0  # [N m s/rad] ... and damper

    def __post_init__(self) -> None:
        if self.max_force_N is not None:
            object.__setattr__(self, "max_force_N",
                               number("safety.max_force_N", self.max_force_N, 0.0,
                                      MAX_FORCE_BOUND_N, lo_open=True))
        checks = dict(reflex_gain=(0.0, 100.0), max_tip_speed=(0.0, 2.0),
                      tip_brake=(0.0, 5000.0), trip_ms=(1.0, 10000.0),
                      stop_damping=(0.0, 200.0), joint_brake=(0.0, 100.0),
                      joint_margin_deg=(0.0, 30.0), joint_stiffness=(0.0, 1000.0),
                      joint_damping=(0.0, 100.0))
        for name, (lo, hi) in checks.items():
            object.__setattr__(self, name, number(f"safety.{name}", getattr(self, name), lo,
                                                  hi, lo_open=True))

    def force_bound(self, f_d: float) -> float:
        """[N] the force bound for the set point f_d."""
        return FORCE_BOUND_FACTOR * f_d if self.max_force_N is None else self.max_force_N

    def check_set_point(self, f_d: float) -> None:
        """A fixed force bound must leave room above f_d: f_d <= F_max / 1.25."""
        if self.max_force_N is not None and f_d > self.max_force_N / 1.25:
            raise ConfigError(f"force.f_d: {f_d:g} N is too close to safety.max_force_N = "
                              f"{self.max_force_N:g} N; at most {self.max_force_N / 1.25:g} N")

    def packed(self, q_lower: np.ndarray, q_upper: np.ndarray, dt: float,
               hold_stiffness: float) -> Packed:
        """The parameters (a SAFETY_PARAMS record) for the compiled step."""
        p = Packed(SAFETY_PARAMS, np.nan)
        f = p.fields
        f.f_max = np.nan if self.max_force_N is None else self.max_force_N
        f.reflex_gain, f.v_tip, f.brake = self.reflex_gain, self.max_tip_speed, self.tip_brake
        f.trip = round(self.trip_ms * 1e-3 / dt)
        f.b_stop, f.b_dq = self.stop_damping, self.joint_brake
        f.dq_max = JOINT_SPEED_LIMITS
        f.q_lo, f.q_hi = q_lower, q_upper
        f.q_margin = math.radians(self.joint_margin_deg)
        f.k_q, f.b_q = self.joint_stiffness, self.joint_damping
        f.k_hold = hold_stiffness
        f.fade_out, f.fade_in = dt / VISION_FADE_OUT_S, dt / VISION_FADE_IN_S
        return p


# The kernels below take `params`, a SAFETY_PARAMS record, `fstate` a CONTROLLER_STATE and
# `zstate` a SAFETY_STATE record (records.py).
@njit(**_OPTS)
def force_bound(params, f_d):
    """[N] F_max: the fixed bound, or 3 f_d."""
    f = params.f_max
    return FORCE_BOUND_FACTOR * f_d if math.isnan(f) else f


@njit(**_OPTS)
def update_reflex(params, fstate, F_e, f_d):
    """The force-bound reflex switches on once ||F_e|| has been above F_max for
    REFLEX_TICKS ticks in a row (a one-sample spike of the F/T reading is not a contact
    force), and off below F_max / 2."""
    f_max = force_bound(params, f_d)
    mag = math.sqrt(F_e[0] * F_e[0] + F_e[1] * F_e[1] + F_e[2] * F_e[2])
    if mag > f_max:
        fstate.over += 1.0
        if fstate.over >= REFLEX_TICKS:
            fstate.reflex = 1.0
    else:
        fstate.over = 0.0
        if mag < REFLEX_RELEASE * f_max:
            fstate.reflex = 0.0


@njit(**_OPTS)
def reflexes(params, fstate, J, q, dq, dx, F_e, F_net, tau, f_d):
    """Add the reflex torques to `tau` (the law's command) in place; returns the bitmask
    of the limits that acted (bit LIMIT_k)."""
    n = NQ
    active = 0
    Fx, Fy, Fz = 0.0, 0.0, 0.0  # the Cartesian reflex force, applied through J^T
    if fstate.reflex > 0.0:  # force bound: F_net . u <= -gain (||F_e|| - F_max / 2)
        mag = math.sqrt(F_e[0] * F_e[0] + F_e[1] * F_e[1] + F_e[2] * F_e[2])
        if mag > 0.0:
            u0, u1, u2 = F_e[0] / mag, F_e[1] / mag, F_e[2] / mag
            a = F_net[0] * u0 + F_net[1] * u1 + F_net[2] * u2
            a_max = -params.reflex_gain * max(0.0, mag - REFLEX_RELEASE
                                                 * force_bound(params, f_d))
            if a > a_max:
                Fx, Fy, Fz = (a_max - a) * u0, (a_max - a) * u1, (a_max - a) * u2
        active |= 1 << LIMIT_FORCE
    speed = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
    v_max = params.v_tip
    if speed > v_max:  # tool-tip speed
        b = -params.brake * (speed - v_max) / speed
        Fx, Fy, Fz = Fx + b * dx[0], Fy + b * dx[1], Fz + b * dx[2]
        active |= 1 << LIMIT_TIP_SPEED
    margin, near = params.q_margin, 0.2 * params.q_margin
    dq_max, q_lo, q_hi, k_q, b_q = params.dq_max, params.q_lo, params.q_hi, params.k_q, \
        params.b_q
    for k in range(n):
        tau[k] += J[0, k] * Fx + J[1, k] * Fy + J[2, k] * Fz
        over = abs(dq[k]) - dq_max[k]
        if over > 0.0:  # joint speed
            tau[k] -= params.b_dq * math.copysign(over, dq[k])
            active |= 1 << LIMIT_JOINT_SPEED
        lo, hi = q_lo[k] + margin, q_hi[k] - margin
        if q[k] < lo:  # joint position: a spring-damper inside the margin
            tau[k] += k_q * (lo - q[k]) - b_q * min(dq[k], 0.0)
            if q[k] < q_lo[k] + near:
                active |= 1 << LIMIT_JOINT_POSITION
        elif q[k] > hi:
            tau[k] -= k_q * (q[k] - hi) + b_q * max(dq[k], 0.0)
            if q[k] > q_hi[k] - near:
                active |= 1 << LIMIT_JOINT_POSITION
    return active


@njit(**_OPTS)
def latch(zstate, reason):
    """Latch a safe stop with `reason` (an index of layout.REASONS), unless one is."""
    if zstate.stop == 0.0:
        zstate.stop, zstate.reason = 1.0, reason
        zstate.stops += 1.0


@njit(**_OPTS)
def count_limits(params, zstate, active):
    """Count how long each limit has been held: +1 for each tick it acts, -LEAK for each
    tick it does not (never below 0). Held without a break, it trips after `trip` ticks;
    an oscillation that hits it now and again (more than LEAK / (1 + LEAK) of the ticks)
    trips later, a lone hit never. A count beyond `trip` latches a safe stop with that
    limit as its reason. `active` is this tick's bitmask."""
    zstate.active = active
    held = zstate.held
    for k in range(N_LIMITS):
        if active & (1 << k):
            held[k] += 1.0
            if held[k] > params.trip:
                latch(zstate, 2.0 + k)
        else:
            held[k] = max(0.0, held[k] - LEAK)


@njit(**_OPTS)
def safe_stop(params, zstate, q, dq):
    """Latch a safe stop on a non-finite state, or on a joint at OVERSPEED times its speed
    limit (a divergence under way); returns whether the robot is stopped. The caller then
    sends `stop_torque`."""
    for k in range(NQ):
        if not (math.isfinite(q[k]) and math.isfinite(dq[k])):
            latch(zstate, float(REASON_NON_FINITE))
            break
        if abs(dq[k]) > OVERSPEED * params.dq_max[k]:
            latch(zstate, float(REASON_OVERSPEED))
    return zstate.stop > 0.0


@njit(**_OPTS)
def stop_torque(params, M, dq, g, tau):
    """The safe stop: gravity compensation plus joint damping, c diag(M) dq (each joint
    brought to rest with the time constant 1 / c, c = `stop_damping` [1/s]; damping dropped
    for a non-finite velocity)."""
    for k in range(NQ):
        tau[k] = (g[k] - params.b_stop * M[k, k] * dq[k] if math.isfinite(dq[k])
                  else g[k])


def stop_unstable(zstate) -> None:
    """Latch a safe stop because the plant's physics went unstable (called by the loop, in
    Python, the tick it happens; `zstate` a SAFETY_STATE record). Its reason replaces one
    latched before: the states that reason was judged on came from physics that was
    already failing."""
    if zstate.stop == 0.0:
        zstate.stops += 1.0
    zstate.stop, zstate.reason = 1.0, float(REASON_UNSTABLE)


def stop_law_error(zstate) -> None:
    """Latch a safe stop because a user's law raised (unless one is latched)."""
    if zstate.stop == 0.0:
        zstate.stop, zstate.reason = 1.0, float(REASON_LAW_ERROR)
        zstate.stops += 1.0
