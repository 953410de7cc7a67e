"""The controller's sensors as a real rig delivers them.

- The wrist F/T sensor: white noise, rare spikes (one-sample outliers, as a loose cable or
  an EMI burst gives), and the driver's low-pass filter: a 2nd-order Butterworth, as F/T
  drivers offer (ATI's Net F/T has selectable low-pass filters of this kind). tau_e goes
  through the same low-pass (`tau_e_filter_hz`, by default F_e's cut-off): the law uses
  the two together (-Lambda J M^-1 tau_e carries +F_e, the force term -k_f F_e), and
  measured here, filtering F_e alone at 100 Hz, or delaying it by one tick more than
  tau_e, makes the contact ring at ~90-125 Hz; filtered alike, they do not.
- The external joint torque tau_e: the simulator's exact value, or a momentum observer's
  estimate (De Luca et al. 2003, "Collision detection and safe reaction with the DLR-III
  lightweight manipulator arm"; libfranka's `tau_ext_hat_filtered` is such an estimate),
  built only from the applied torque, q, dq and the controller's Pinocchio model:

      r = K_O (M dq - integral (tau + C^T dq - g + r) dt - M(0) dq(0))

  With M ddq + C dq + g = tau + tau_ext and Mdot = C + C^T, d(M dq)/dt = tau + tau_ext +
  C^T dq - g, so dr/dt = K_O (tau_ext - r): r follows tau_ext through a first-order lag of
  bandwidth K_O. It is a real estimate: model errors and the integration's discretisation
  show in it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import ConfigError
from .scene import number

TAU_E_SOURCES = ("exact", "observer")
_BLOCK = 1000  # random draws are made this many ticks at a time


@dataclass(frozen=True)
class SensorConfig:
    """Scenario table `[sensors]`; the defaults are ideal sensors."""

    tau_e: str = "exact"  # "exact" (the simulator's) or "observer" (momentum observer)
    observer_gain: float = 100.0  # [1/s] K_O, the observer's bandwidth
    force_noise_N: float = 0.0  # [N] std of white noise per axis of F_e
    force_spike_rate_hz: float = 0.0  # [1/s] mean rate of one-sample spikes (Poisson)
    force_spike_N: float = 20.0  # [N] a spike's magnitude (random direction)
    force_filter_hz: float = 0.0  # [Hz] cut-off of the driver's low-pass; 0: none
    tau_e_filter_hz: float | None = None  # [Hz] the same low-pass on tau_e; None: as F_e's

    def __post_init__(self) -> None:
        if self.tau_e_filter_hz is None:
            object.__setattr__(self, "tau_e_filter_hz", self.force_filter_hz)
        if self.tau_e not in TAU_E_SOURCES:
            raise ConfigError(f"sensors.tau_e: expected one of {TAU_E_SOURCES}, got "
                              f"{self.tau_e!r}")
        for name, lo, hi, lo_open in (("observer_gain", 0.0, 500.0, True),
                                      ("force_noise_N", 0.0, 50.0, False),
                                      ("force_spike_rate_hz", 0.0, 100.0, False),
                                      ("force_spike_N", 0.0, 1000.0, False),
                                      ("force_filter_hz", 0.0, 499.0, False),
                                      ("tau_e_filter_hz", 0.0, 499.0, False)):
            object.__setattr__(self, name, number(f"sensors.{name}", getattr(self, name), lo,
                                                  hi, lo_open=lo_open))

    @property
    def ideal_force(self) -> bool:
        return (self.force_noise_N == 0.0 and self.force_spike_rate_hz == 0.0
                and self.force_filter_hz == 0.0)


class LowPass:
    """The 2nd-order Butterworth low-pass of `butterworth2`, on n channels."""

    def __init__(self, n: int, cutoff_hz: float, dt: float) -> None:
        self._coef = butterworth2(cutoff_hz, dt)
        self._state = np.zeros((4, n))

    def reset(self, x0=None) -> None:
        """At rest: on 0, or on the constant input x0 (the output then starts at x0)."""
        self._state[:] = 0.0 if x0 is None else np.asarray(x0, float)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = np.array(x, dtype=float)
        _biquad(self._coef, self._state, y, y)
        return y


def butterworth2(cutoff_hz: float, dt: float) -> np.ndarray:
    """(b0, b1, b2, a1, a2) of a 2nd-order Butterworth low-pass, by the bilinear transform
    with the cut-off prewarped (unit gain at DC, -3 dB at `cutoff_hz`)."""
    if not 0.0 < cutoff_hz < 0.5 / dt:
        raise ValueError(f"cutoff_hz: must be in (0, {0.5 / dt:g}) Hz for dt = {dt:g} s, "
                         f"got {cutoff_hz!r}")
    k = math.tan(math.pi * cutoff_hz * dt)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return np.array([b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) * norm,
                     (1.0 - math.sqrt(2.0) * k + k * k) * norm])


@njit("void(float64[:], float64[:, :], float64[:], float64[:])", cache=True, nogil=True)
def _biquad(coef, state, x, y):
    """y = the filter of x, per axis; state rows: x[k-1], x[k-2], y[k-1], y[k-2]."""
    b0, b1, b2, a1, a2 = coef[0], coef[1], coef[2], coef[3], coef[4]
    for i in range(x.shape[0]):
        v = b0 * x[i] + b1 * state[0, i] + b2 * state[1, i] - a1 * state[2, i] \
            - a2 * state[3, i]
        state[1, i], state[0, i] = state[0, i], x[i]
        state[3, i], state[2, i] = state[2, i], v
        y[i] = v


class ForceSensor:
    """F_e as the controller reads it: the true wrist force plus noise and spikes, through
    the driver's low-pass filter."""

    def __init__(self, config: SensorConfig, dt: float, seed: int = 0) -> None:
        self.config, self.dt = config, dt
        self._seed = seed
        self._filter = (LowPass(3, config.force_filter_hz, dt)
                        if config.force_filter_hz > 0.0 else None)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng([self._seed, 0x5E05])
        if self._filter is not None:
            self._filter.reset()
        self._i = _BLOCK
        self.spikes = 0

    def _refill(self) -> None:
        c, rng = self.config, self._rng
        self._noise = rng.normal(0.0, c.force_noise_N, (_BLOCK, 3)) if c.force_noise_N else None
        p = c.force_spike_rate_hz * self.dt
        hits = rng.random(_BLOCK) < p if p > 0.0 else np.zeros(_BLOCK, bool)
        dirs = rng.normal(size=(_BLOCK, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        self._spike = np.where(hits[:, None], c.force_spike_N * dirs, 0.0)
        self._hit = hits
        self._i = 0

    def read(self, F_true: np.ndarray) -> np.ndarray:
        if self._i >= _BLOCK:
            self._refill()
        i = self._i
        self._i += 1
        F = F_true + self._spike[i] if self._hit[i] else F_true.copy()
        if self._hit[i]:
            self.spikes += 1
        if self._noise is not None:
            F += self._noise[i]
        return F if self._filter is None else self._filter(F)


@njit("void(float64[:, :], float64[:, :], float64[:], float64[:], float64[:], float64, "
      "float64, float64[:])", cache=True, nogil=True)
def _observer_step(M, C, g, dq, tau_applied, gain, dt, s):
    """One tick of the observer; s = [p0 (7), integral (7), beta (7), r (7), started]."""
    n = 7
    if s[28] == 0.0:  # first tick: p0 = M dq, integral 0, r 0
        for i in range(n):
            v = 0.0
            for j in range(n):
                v += M[i, j] * dq[j]
            s[i], s[7 + i], s[21 + i] = v, 0.0, 0.0
        s[28] = 1.0
    else:  # integral += dt (tau + beta), beta = C^T dq - g + r of the previous tick
        for i in range(n):
            s[7 + i] += dt * (tau_applied[i] + s[14 + i])
        for i in range(n):
            v = 0.0
            for j in range(n):
                v += M[i, j] * dq[j]
            s[21 + i] = gain * (v - s[7 + i] - s[i])
    for i in range(n):  # beta for the next tick
        v = 0.0
        for j in range(n):
            v += C[j, i] * dq[j]
        s[14 + i] = v - g[i] + s[21 + i]


class MomentumObserver:
    """tau_e estimated from the applied torque, q, dq and the model (see the module)."""

    def __init__(self, gain: float, dt: float) -> None:
        self.gain, self.dt = float(gain), float(dt)
        self._s = np.zeros(29)

    def reset(self) -> None:
        self._s[:] = 0.0

    def update(self, M: np.ndarray, C: np.ndarray, g: np.ndarray, dq: np.ndarray,
               tau_applied: np.ndarray) -> np.ndarray:
        """The estimate at this tick, given the model terms at (q, dq) and the torque applied
        over the last step (ignored on the first call)."""
        _observer_step(M, C, g, dq, tau_applied, self.gain, self.dt, self._s)
        return self._s[21:28].copy()
