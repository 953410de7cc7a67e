"""Signals of a logged run: the F/T driver's low-pass, first contact, contact losses, and the
force error as the paper's Fig. 4(b) compares it.

A log is the dict of arrays `sim.loop.Log.arrays()` returns (or `log.npz` holds): `t` [s],
`F_e`, `F_d` [N, world], `contact` (the simulator's truth: the marker touches the surface).
"""

from __future__ import annotations

import numpy as np

from ..rig.sensors import LowPass, butterworth2

SETTLED_WINDOW_S = 0.5  # [s] the settled values: means over this long before the push

FT_LOWPASS_HZ = 100.0  # [Hz] the cut-off of the F/T driver's low-pass (`lowpass`)


def lowpass(x: np.ndarray, cutoff_hz: float, dt: float) -> np.ndarray:
    """`x` (n,) or (n, k) sampled every `dt` [s] through the F/T driver's low-pass
    (`rig.sensors.LowPass`, a 2nd-order Butterworth per column), at rest on the first
    sample."""
    x = np.asarray(x, float)
    cols = x.reshape(len(x), -1)
    if not len(cols):
        butterworth2(cutoff_hz, dt)  # the cut-off is checked all the same
        return x.copy()
    f = LowPass(cols.shape[1], cutoff_hz, dt)
    f.reset(cols[0])
    return np.array([f(row) for row in cols]).reshape(x.shape)


def first_contact_index(log: dict) -> int | None:
    """The first tick at which the marker touches the surface (None: never)."""
    touching = np.flatnonzero(np.asarray(log["contact"]) > 0.5)
    return int(touching[0]) if len(touching) else None


def contact_losses_per_s(log: dict, start: float) -> float:
    """[1/s] how often contact is lost (a touching tick followed by a free one), over the
    ticks at t >= start."""
    t, c = log["t"], np.asarray(log["contact"]) > 0.5
    sel = t >= start
    cs = c[sel]
    if len(cs) < 2:
        return 0.0
    span = float(t[sel][-1] - t[sel][0]) + float(t[1] - t[0])
    return float(np.count_nonzero(cs[:-1] & ~cs[1:])) / span


def force_norm_error(log: dict, filtered: bool = False, cutoff_hz: float = FT_LOWPASS_HZ
                     ) -> np.ndarray:
    """[N] | ||F_e|| - ||F_d|| | per tick: the norms the paper's Fig. 4(b) compares (F_d as
    the loop gave it to the law: f_d along the measured force, Remark 2, with the shaped
    reference before and just after first contact). `filtered`: ||F_e|| of the F/T reading
    through the driver's low-pass (`lowpass`, per axis)."""
    F_e = log["F_e_true"] if "F_e_true" in log else log["F_e"]  # the contact force, not
    if filtered:  # the controller's reading (they differ with the sensor models on)
        F_e = lowpass(F_e, cutoff_hz, float(log["t"][1] - log["t"][0]))
    return np.abs(np.linalg.norm(F_e, axis=1) - np.linalg.norm(log["F_d"], axis=1))


def after_first_contact(log: dict) -> np.ndarray:
    """Boolean mask of the ticks from the first contact on (all ticks if there is none)."""
    i = first_contact_index(log)
    mask = np.zeros(len(log["t"]), bool)
    mask[0 if i is None else i:] = True
    return mask
