"""The page's live plots (uPlot): pixel error [px], contact force [N], interaction torque
[Nm] and the vision Lyapunov function [J] over the last `PLOT_SECONDS` of simulated time,
each axis labelled with its unit. Every quantity plotted is a norm (or V, never
negative): each y axis runs from 0 to a little over its largest value, and at least to
its plot's MIN_TOP, so that a flat line (a settled tip) shows as flat, not as noise
magnified into ticks that all read alike ("3.781" twice); its labels get Y_AXIS_PX."""

from __future__ import annotations

import collections

import numpy as np
import viser

from ..sim.loop import Snapshot

PLOT_SECONDS = 10.0
MIN_TOP = {"pixel": 2.0, "force": 2.0, "tau_h": 1.0, "V": 1e-3}  # [px, N, Nm, J]
HEADROOM = 1.1  # the y axis ends this much above the largest value shown
Y_AXIS_PX = 56  # [CSS px] the y axis's width: room for its labels ("0.0008", "12.5")
AXES = ({}, {"size": Y_AXIS_PX})


def y_range(values: np.ndarray, min_top: float) -> tuple[float, float]:
    """(0, top): top a little over the largest finite value, and at least `min_top`."""
    finite = values[np.isfinite(values)]
    top = float(finite.max()) * HEADROOM if finite.size else 0.0
    return 0.0, max(min_top, top)


def _auto_scales() -> dict:
    return {"x": {"time": False, "auto": True}, "y": {"auto": True}}


class Plots:
    """A folder of time plots, fed one snapshot at a time (`record`), drawn by `draw`."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self._history: collections.deque = collections.deque()
        x = np.zeros(2)
        with gui.add_folder("Plots"):
            self._plots = {
                "pixel": gui.add_uplot((x, x), ({"label": "t [s]"},
                                                {"label": "pixel error [px]", "stroke": "red"}),
                                       title="pixel error [px]", aspect=2.0, scales=_auto_scales(),
                                       axes=AXES),
                "force": gui.add_uplot((x, x, x), ({"label": "t [s]"},
                                                   {"label": "|F_e| [N]", "stroke": "orange"},
                                                   {"label": "f_d [N]", "stroke": "gray"}),
                                       title="contact force [N]", aspect=2.0,
                                       scales=_auto_scales(), axes=AXES),
                "tau_h": gui.add_uplot((x, x), ({"label": "t [s]"},
                                                {"label": "|tau_h| [Nm]", "stroke": "purple"}),
                                       title="interaction torque [Nm]", aspect=2.0,
                                       scales=_auto_scales(), axes=AXES),
                "V": gui.add_uplot((x, x), ({"label": "t [s]"},
                                            {"label": "V [J]", "stroke": "blue"}),
                                   title="vision Lyapunov V [J]", aspect=2.0,
                                   scales=_auto_scales(), axes=AXES),
            }

    def clear(self) -> None:
        self._history.clear()

    def record(self, s: Snapshot) -> None:
        """Add one published state; keep the last PLOT_SECONDS (a reset starts afresh)."""
        self._history.append((s.t, float(np.linalg.norm(s.p_true - s.p_d)),
                              float(np.linalg.norm(s.F_e)), s.f_d,
                              float(np.linalg.norm(s.tau_h)), s.V))
        while self._history and self._history[0][0] < s.t - PLOT_SECONDS:
            self._history.popleft()
        if self._history and self._history[-1][0] < self._history[0][0]:
            self._history.clear()

    def draw(self) -> None:
        if len(self._history) < 2:
            return
        h = np.array(self._history)
        t = h[:, 0]
        lo, hi = t[-1] - PLOT_SECONDS, t[-1]
        columns = {"pixel": (1,), "force": (2, 3), "tau_h": (4,), "V": (5,)}
        for name, cols in columns.items():
            plot = self._plots[name]
            plot.data = (t, *(h[:, c] for c in cols))
            plot.scales = {"x": {"time": False, "auto": False, "range": (lo, hi)},
                           "y": {"auto": False, "range": y_range(h[:, cols], MIN_TOP[name])}}
