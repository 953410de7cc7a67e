"""The page's live plots (uPlot): pixel error [px], contact force [N], interaction torque
[Nm] and the vision Lyapunov function [J] over the last `PLOT_SECONDS` of simulated time,
each axis labelled with its unit."""

from __future__ import annotations

import collections

import numpy as np
import viser

from ..sim.loop import Snapshot

PLOT_SECONDS = 10.0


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
                                       title="pixel error [px]", aspect=2.0, scales=_auto_scales()),
                "force": gui.add_uplot((x, x, x), ({"label": "t [s]"},
                                                   {"label": "|F_e| [N]", "stroke": "orange"},
                                                   {"label": "f_d [N]", "stroke": "gray"}),
                                       title="contact force [N]", aspect=2.0,
                                       scales=_auto_scales()),
                "tau_h": gui.add_uplot((x, x), ({"label": "t [s]"},
                                                {"label": "|tau_h| [Nm]", "stroke": "purple"}),
                                       title="interaction torque [Nm]", aspect=2.0,
                                       scales=_auto_scales()),
                "V": gui.add_uplot((x, x), ({"label": "t [s]"},
                                            {"label": "V [J]", "stroke": "blue"}),
                                   title="vision Lyapunov V [J]", aspect=2.0,
                                   scales=_auto_scales()),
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
        scales = {"x": {"time": False, "auto": False, "range": (lo, hi)}, "y": {"auto": True}}
        self._plots["pixel"].data = (t, h[:, 1])
        self._plots["force"].data = (t, h[:, 2], h[:, 3])
        self._plots["tau_h"].data = (t, h[:, 4])
        self._plots["V"].data = (t, h[:, 5])
        for p in self._plots.values():
            p.scales = scales
