"""The panel's pinned status and its SAFE STOP banner.

The status (`Status.line`, a markdown at the panel's top) says in two lines what a user
checks first: the pixel error, |F_e| against f_d, the time; contact, the marker, the law
and the real-time factor (RTF; "paused" while paused). A further line appears only for
what needs attention (the safety layer acting, servoing faded, the line of sight grazing,
the last refused input for REFUSAL_SHOWN_S). Its text starts with "pixel error".

The banner (`Status.banner`, a markdown above the status, hidden unless the arm is in a
safe stop) names the stop's reason and what clears it (reset); every connected browser is
also notified once per stop (a browser that connects during it, once on connecting). Its
text starts with "SAFE STOP".
"""

from __future__ import annotations

import time

import numpy as np
import viser

from ..control.law import GRAZING
from ..sim.realtime import Published

REFUSAL_SHOWN_S = 15.0  # [s] the last refused input stays in the status this long
STOP_NOTE_SECONDS = 15.0  # [s] a safe stop's notification closes itself after this
LINE_STYLE = "font-size:12px"  # two lines of the panel's width
BANNER_STYLE = ("color:#fff;background:#c80000;padding:2px 6px;border-radius:4px;"
                "font-weight:bold")


def stop_text(reason: str, gains_changed: bool) -> str:
    """The banner's text for a safe stop with `reason`."""
    advice = (" The gains differ from the scenario's: **restore defaults** first, or the "
              "next move may stop again." if gains_changed else "")
    return (f"<span style='{BANNER_STYLE}'>SAFE STOP: {reason}</span> The arm is held "
            f"(gravity compensation and joint damping); clicks and drags are refused. "
            f"Press **reset** to clear it.{advice}")


class Status:
    """The status line and the banner (module docstring), refreshed by `show`."""

    def __init__(self, gui: viser.GuiApi, server: viser.ViserServer) -> None:
        self.server = server
        self.banner = gui.add_markdown("SAFE STOP", visible=False)
        self.line = gui.add_markdown("pixel error: waiting for the first published state")
        self._told: set[int] = set()  # browsers told of the current stop
        self._refused: tuple[str, float] | None = None  # (reason, monotonic time)

    def refused(self, reason: str) -> None:
        """Show `reason` as the last refused input (for REFUSAL_SHOWN_S)."""
        self._refused = (reason, time.monotonic())

    def show(self, pub: Published, surface_normal, gains_changed: bool = False) -> None:
        s = pub.snapshot
        zn = abs(float(s.zeta @ surface_normal))
        pace = ("**paused**" if pub.paused else
                f"RTF **{pub.rtf:.2f}**" + (" slow" if pub.behind else ""))
        lines = [
            f"pixel error **{np.linalg.norm(s.p_true - s.p_d):.2f} px** · "
            f"\\|F_e\\| **{np.linalg.norm(s.F_e):.2f}** / {s.f_d:g} N · t {s.t:.1f} s",
            ("**SAFE STOP** · " if s.stopped else "")
            + f"contact {'**yes**' if s.in_contact else 'no'} · "
            f"marker {'seen' if s.p_meas is not None else '**lost**'} · "
            f"**{s.law}** · {pace}",
        ]
        notes = []
        if s.safety_active and not s.stopped:
            notes.append("safety acting: " + ", ".join(s.safety_active))
        if s.vision_weight < 1.0 and not s.stopped:
            notes.append(f"servoing faded to {s.vision_weight:.2f} (marker lost: the tip "
                         f"holds its place)")
        if zn < GRAZING:
            notes.append(f"**Warning (Remark 2):** the line of sight grazes the surface "
                         f"(\\|zeta.n\\| {zn:.2f} < {GRAZING}): the force is barely "
                         f"controlled")
        if self._refused and time.monotonic() - self._refused[1] < REFUSAL_SHOWN_S:
            notes.append(f"last refused input: {self._refused[0]}")
        self._show_stop(s.safety_reason if s.stopped else None, gains_changed)  # (first)
        self.line.content = "  \n".join(f"<span style='{LINE_STYLE}'>{line}</span>"
                                         for line in lines + notes)

    def _show_stop(self, reason: str | None, gains_changed: bool) -> None:
        if reason is None:
            self._told.clear()
            if self.banner.visible:
                self.banner.visible = False
            return
        self.banner.content = stop_text(reason, gains_changed)
        if not self.banner.visible:
            self.banner.visible = True
        for cid, client in list(self.server.get_clients().items()):
            if cid in self._told:
                continue
            self._told.add(cid)
            try:
                client.add_notification("SAFE STOP", f"{reason}. Press reset to clear it.",
                                        color="red", auto_close_seconds=STOP_NOTE_SECONDS)
            except Exception:  # noqa: BLE001  (a browser that left meanwhile)
                pass
