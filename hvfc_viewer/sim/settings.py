"""The loop's settings (a mixin of `sim.loop.Loop`): what commands change between ticks,
the law, the gains, the target, the force set point and the page's occlusion toggle, each
checked and noted as an event; and the safety layer's state, read back.

Every setter raises ValueError naming what is wrong, so that a bad command from another
thread is recorded and the loop runs on (`app.realtime.RealtimeRunner.submit`).
"""

from __future__ import annotations

import numpy as np

from ..control import layout as lay
from ..control.law import LAW_IDS, Gains
from .scenario import force_set_point


class Settings:
    """The loop's settable references and its safety readouts."""

    @property
    def law_name(self) -> str:
        """"hvfc", "pvfc" (they differ only in the force term) or "extended"."""
        return self._law_name

    @law_name.setter
    def law_name(self, law: str) -> None:
        if law not in LAW_IDS:
            raise ValueError(f"law: expected one of {tuple(LAW_IDS)}, got {law!r}")
        self._law_name, self._law_id = law, LAW_IDS[law]
        self.note("law", law=law)

    @property
    def gains(self) -> Gains:
        return self._gains

    @gains.setter
    def gains(self, gains: Gains) -> None:
        if not isinstance(gains, Gains):
            raise ValueError(f"gains: expected Gains, got {type(gains).__name__}")
        self._gains = gains
        self.note("gains", **gains.as_dict())

    def set_target_pixel(self, u: float, v: float) -> None:
        """A fixed target p_d = (u, v) [px] (leaves the ellipse)."""
        self.p_d_fixed = np.array([u, v], float)
        self.ellipse = None
        self.note("target", pixel=[float(u), float(v)])

    def set_marker_hidden(self, hidden: bool) -> None:
        """Hide the marker from the camera (an occlusion, as `[[occlusion]]` makes one)
        until shown again."""
        if not isinstance(hidden, bool):
            raise ValueError(f"marker hidden: expected true or false, got {hidden!r}")
        self.marker_hidden = hidden
        self.note("occlusion", hidden=hidden)

    def set_ellipse(self, ellipse) -> None:
        """Follow an ellipse (a TargetConfig with ellipse_p1/p2), or None to hold its point."""
        if ellipse is None:
            if self.ellipse is not None:
                self.set_target_pixel(*self.target(self.plant.time))
            return
        self.ellipse = ellipse
        self.note("ellipse", **self._ellipse_dict(ellipse))

    @property
    def f_d(self) -> float:
        """[N] the force set point (the shaped reference rises to it after contact)."""
        return float(self._fparams[lay.F_FD])

    @f_d.setter
    def f_d(self, value: float) -> None:
        value = force_set_point("f_d", value)  # the range of the scenario's force.f_d
        self.scenario.safety.check_set_point(value)
        self._fparams[lay.F_FD] = value
        self.note("f_d", f_d=value)

    @property
    def force_bound(self) -> float:
        """[N] the safety layer's force bound (safety.max_force_N, or 3 f_d)."""
        return self.scenario.safety.force_bound(self.f_d)

    @property
    def stopped(self) -> bool:
        """A safe stop is latched (cleared by `reset`)."""
        return bool(self._zstate[lay.Z_STOP])

    @property
    def safety_reason(self) -> str:
        return lay.REASONS[int(self._zstate[lay.Z_REASON])]

    @property
    def safety_stops(self) -> int:
        """Safe stops since the loop was made (a reset clears the stop, not the count)."""
        return int(self._stops_before + self._zstate[lay.Z_STOPS])
