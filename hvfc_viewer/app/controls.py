"""The page's panel, top to bottom: the SAFE STOP banner and the pinned status (status.py),
the help button (help.py), the pause/resume toggle and reset, then tabs: Run (law, target
mode, the gizmo's link, the occlusion fault, restore defaults), Gains (gain_controls.py),
and the tabs the page adds (Record, Plots); then the legend. The status stays at the top
whatever tab is open; each browser's own view controls go between reset and the tabs
(`view_order`).

What a browser sends has passed the page's input funnel (inputs.py: of the control's type,
inside its range, among its options) before a callback runs; each callback then checks
what needs the loop's state and queues a command for the loop. Every target request, from
any click, goes through `request_target`, refused while the run is paused or in a safe
stop (`blocked`); every refused input goes through `refuse`, which records the reason,
shows it in the status line and tells the browser that made the input (a notification to
it alone).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import numpy as np
import viser

from ..control.laws import available_laws
from ..errors import ConfigError
from ..sim.loop import Loop
from ..sim.realtime import Published, RealtimeRunner
from ..sim.scenario import TargetConfig
from .gain_controls import BD_SCALE_MAX, KD_SCALE_MAX, LABELS, GainControls
from .help import Help
from .labels import PAUSE_LABEL, RESET_LABEL, RESTORE_DEFAULTS_LABEL, RESUME_LABEL
from .picture_overlays import LEGEND  # (every mark of both views, in its colour)
from .status import Status

__all__ = ["BD_SCALE_MAX", "GRAB_LINKS", "KD_SCALE_MAX", "LABELS", "LEGEND",
           "OCCLUSION_LABEL", "Controls", "page_ellipse", "start_ellipse"]

GRAB_LINKS = tuple(f"panda_link{i}" for i in range(1, 8))
OCCLUSION_LABEL = "hide the marker (occlusion)"
RESET_HINT = ("Back to the scenario's start: the arm's posture, the target and its mode, "
              "the safety layer (a SAFE STOP clears), the plots. Keeps the law, the gains, "
              "f_d, the occlusion and the gizmo's link (restore defaults brings those back).")
RESTORE_HINT = ("The scenario's gains, f_d, law and target mode again (the arm stays where "
                "it is; reset starts it over).")
REFUSED_KEPT = 50  # refused inputs remembered (newest last)
# A refusal's reason answers "why did my click do nothing?"; the admission of a target
# pixel (is its camera ray on the surface, at a point the tool can reach) is a callable
# (u, v) -> reason or None, set on `Controls.admission`; that of an ellipse (every point
# of it), TargetConfig -> reason or None, on `Controls.ellipse_admission`.
Admission = Callable[[float, float], "str | None"]
EllipseAdmission = Callable[[TargetConfig], "str | None"]


def page_ellipse(loop: Loop, center) -> TargetConfig:
    """The ellipse the page's "ellipse" mode follows: the scenario's (the Case 1 path), or
    one around `center` [px] (the current target). Its start is set when the loop takes it."""
    tgt = loop.scenario.target
    if tgt.is_ellipse:
        return TargetConfig(ellipse_p1=tgt.ellipse_p1, ellipse_p2=tgt.ellipse_p2,
                            ellipse_omega=tgt.ellipse_omega,
                            ellipse_minor_px=tgt.ellipse_minor_px)
    c = np.asarray(center, float)
    return TargetConfig(ellipse_p1=(c[0] + 60.0, c[1] - 15.0),
                        ellipse_p2=(c[0] - 60.0, c[1] + 15.0))


def start_ellipse(loop: Loop, ellipse: TargetConfig | None = None) -> None:
    """Follow `ellipse` (default: `page_ellipse` around the current target) from now (a
    command: runs on the loop thread)."""
    t = loop.plant.time
    if ellipse is None:
        ellipse = page_ellipse(loop, loop.target(t))
    loop.set_ellipse(dataclasses.replace(ellipse, start=t))


class Controls:
    """The GUI panel. `on_reset` runs (on viser's event loop) when the user resets. The
    banner and the status line are `banner` and `status` (status.py); the tabs the page
    fills itself are `tabs`."""

    def __init__(self, gui: viser.GuiApi, loop: Loop, runner: RealtimeRunner,
                 on_reset: Callable[[], None], server: viser.ViserServer) -> None:
        self.loop, self.runner, self._on_reset_hook = loop, runner, on_reset
        self.refused: list[str] = []  # inputs refused, with the reason (newest last)
        self.admission: Admission | None = None
        self.ellipse_admission: EllipseAdmission | None = None
        self._quiet_mode: str | None = None  # a mode shown by the page, not chosen
        # called with the browser (or None) whose target request was taken
        self.on_target: Callable[[viser.ClientHandle | None], None] | None = None
        sc = loop.scenario
        self._status = Status(gui, server)
        self.banner, self.status = self._status.banner, self._status.line
        # (each browser's first-visit hints go right under the status)
        self.hint_order = self.status.order + 0.5
        # the built-in laws, the installed packages' (entry points), and the scenario's own
        # law if it is a user's (control/laws.py)
        laws = available_laws()
        laws += (loop.law_name,) if loop.law_name not in laws else ()
        self.help = Help(gui, laws)
        self.pause = gui.add_button(PAUSE_LABEL, icon=viser.Icon.PLAYER_PAUSE,
                                    hint="Pause or resume the simulation (Space)")
        self._reset = gui.add_button(RESET_LABEL, icon=viser.Icon.REFRESH, hint=RESET_HINT)
        # room for each browser's own view controls, between reset and the tabs
        self.view_order = self._reset.order + 0.5
        self.tabs = gui.add_tab_group()
        with self.tabs.add_tab("Run", viser.Icon.PLAYER_PLAY):
            self.law = gui.add_dropdown(
                "law", laws, initial_value=loop.law_name,
                hint=f"The control law (the help says what each does). Default {sc.law}.")
            self.mode = gui.add_dropdown(
                "target", ("click", "ellipse"),
                initial_value="ellipse" if loop.ellipse else "click",
                hint="click: p_d is where you click; ellipse: p_d follows the scenario's "
                     "path (or one around p_d).")
            self.link = gui.add_dropdown("gizmo link", GRAB_LINKS, initial_value="panda_link5",
                                         hint="The link the gizmo pushes (in the nullspace).")
            self.occlusion = gui.add_checkbox(
                OCCLUSION_LABEL, initial_value=loop.marker_hidden,
                hint="The camera no longer sees the marker: servoing fades out, the tip "
                     "holds its place and its force; it resumes when the marker is seen.")
            self.restore = gui.add_button(RESTORE_DEFAULTS_LABEL, icon=viser.Icon.RESTORE,
                                          hint=RESTORE_HINT)
        with self.tabs.add_tab("Gains", viser.Icon.ADJUSTMENTS):
            self.gains = GainControls(gui, sc.gains, sc.force.f_d)
        # after the tabs (whichever is open, its controls stay above the fold), and in the
        # help
        self.legend = gui.add_markdown(LEGEND)
        self.sliders = self.gains.sliders
        # Callbacks are `async`: viser runs them in order on its event loop. They only
        # validate and queue commands, so they never block it.
        self.law.on_update(self._on_law)
        self.mode.on_update(self._on_mode)
        self.pause.on_click(self._on_pause)
        self._reset.on_click(self._on_reset)
        self.restore.on_click(self._on_restore)
        self.link.on_update(self._on_link)
        self.occlusion.on_update(self._on_occlusion)
        for name, slider in self.sliders.items():
            slider.on_update(functools.partial(self._on_slider, name))

    # -- refusals and targets -------------------------------------------------------------
    def refuse(self, reason: str, client: viser.ClientHandle | None = None) -> None:
        """Record a refused input, show it in the status line (at its next refresh) and, if
        a browser made it, tell that browser alone."""
        self.refused.append(reason)
        del self.refused[:-REFUSED_KEPT]
        self._status.refused(reason)
        if client is not None:
            try:
                client.add_notification("Refused", reason, color="red",
                                        auto_close_seconds=6.0)
            except Exception:  # the browser has gone; the reason stays recorded
                pass

    def blocked(self) -> str | None:
        """Why the arm takes no target or push now (a safe stop, a pause), or None."""
        if self.loop.stopped:
            return f"the arm is in a SAFE STOP ({self.loop.safety_reason}): reset clears it"
        if self.runner.paused:
            return f"the run is paused: press {RESUME_LABEL} (Space) first"
        return None

    def request_target(self, u: float, v: float,
                       client: viser.ClientHandle | None = None) -> bool:
        """Queue p_d = (u, v) [px] if it is a pixel of the image that target admission
        accepts, and show the click mode; otherwise refuse it, saying why. Every target
        request of the page (image, camera view, surface) comes here."""
        W, H = self.loop.camera.width, self.loop.camera.height
        try:
            u, v = float(u), float(v)
        except (TypeError, ValueError):
            self.refuse(f"target: ({u!r}, {v!r}) is not a pixel", client)
            return False
        if not (math.isfinite(u) and math.isfinite(v)):
            self.refuse(f"target: ({u}, {v}) is not a finite pixel", client)
            return False
        blocked = self.blocked()
        if blocked:
            self.refuse(f"target ({u:.1f}, {v:.1f}) px: {blocked}", client)
            return False
        if not (0.0 <= u <= W - 1 and 0.0 <= v <= H - 1):
            self.refuse(f"target: pixel ({u:.1f}, {v:.1f}) is outside the {W}x{H} image",
                        client)
            return False
        if self.admission is not None:
            reason = self.admission(u, v)
            if reason:
                self.refuse(f"target ({u:.1f}, {v:.1f}) px: {reason}", client)
                return False
        self.runner.submit(lambda loop: loop.set_target_pixel(u, v))
        if self.mode.value != "click":
            self._show_mode("click")  # (set_target_pixel leaves the ellipse)
        if self.on_target is not None:
            self.on_target(client)
        return True

    # -- callbacks: validate, then queue a command ----------------------------------------
    async def _on_pause(self, _event=None) -> None:
        paused = not self.runner.paused  # the toggle does what its label says
        self.runner.set_paused(paused)
        self.show_paused(paused)

    def show_paused(self, paused: bool) -> None:
        """The toggle's label and icon: what it does next."""
        label = RESUME_LABEL if paused else PAUSE_LABEL
        if self.pause.label != label:
            self.pause.label = label
            self.pause.icon = viser.Icon.PLAYER_PLAY if paused else viser.Icon.PLAYER_PAUSE

    async def _on_slider(self, name: str, event=None) -> None:
        slider = self.sliders[name]
        change = self.gains.change(name)  # (inside the slider's range: the input funnel)
        client = getattr(event, "client", None)

        def apply(loop: Loop) -> None:
            if "f_d" in change:
                loop.f_d = change["f_d"]
            else:
                loop.gains = loop.gains.replace(**change)

        def applied(loop: Loop) -> None:  # the loop's own check: a refusal, the slider back
            try:
                apply(loop)
            except (ConfigError, ValueError) as exc:
                self.refuse(f"{slider.label}: {exc}", client)
                slider.value = self.gains.slider_value(name, loop.gains, loop.f_d)
            self.gains.show_values(loop.gains, loop.f_d)

        self.runner.submit(applied)

    async def _on_law(self, _event=None) -> None:
        law = self.law.value  # (one of the dropdown's options: the input funnel)
        self.runner.submit(lambda loop: setattr(loop, "law_name", law))

    async def _on_mode(self, event=None) -> None:
        if self._quiet_mode is not None and self._quiet_mode == self.mode.value:
            self._quiet_mode = None  # the page showed the loop's mode: nothing to do
            return
        if self.mode.value == "ellipse":
            if self.loop.ellipse is not None:  # already following one
                return
            pub = self.runner.latest()
            center = pub.snapshot.p_d if pub is not None else self.loop.p_d_fixed
            ellipse = page_ellipse(self.loop, center)
            reason = (self.ellipse_admission(ellipse) if self.ellipse_admission is not None
                      else None)
            if reason:  # (the admission's reason names the ellipse)
                self.refuse(reason, getattr(event, "client", None))
                self.mode.value = "click"
                return
            self.runner.submit(lambda loop: start_ellipse(loop, ellipse))
        elif self.mode.value == "click":
            self.runner.submit(lambda loop: loop.set_ellipse(None))

    def _show_mode(self, mode: str) -> None:
        """Show target mode `mode` without acting on it (the loop is already in it)."""
        if self.mode.value != mode:
            self._quiet_mode = mode
            self.mode.value = mode

    async def _on_reset(self, _event=None) -> None:
        self._on_reset_hook()
        self.runner.reset()
        self._show_mode("ellipse" if self.loop.scenario.target.is_ellipse else "click")

    async def _on_restore(self, _event=None) -> None:
        """The scenario's gains, f_d, law and target mode."""
        sc = self.loop.scenario
        gains, f_d, law = sc.gains, float(sc.force.f_d), sc.law

        def restore(loop: Loop) -> None:
            loop.gains, loop.f_d, loop.law_name = gains, f_d, law

        self.runner.submit(restore)
        self.gains.show(gains, f_d)  # (the sliders' callbacks set these same gains again)
        self.law.value = law
        self.mode.value = "ellipse" if sc.target.is_ellipse else "click"

    async def _on_link(self, _event=None) -> None:
        self.runner.select_link(self.link.value)  # (one of GRAB_LINKS: the input funnel)

    async def _on_occlusion(self, _event=None) -> None:
        hidden = self.occlusion.value  # (true or false: the input funnel)
        self.runner.submit(lambda loop: loop.set_marker_hidden(hidden))

    # -- the status line -----------------------------------------------------------------
    def gains_changed(self) -> bool:
        """Whether the loop's gains or f_d differ from the scenario's."""
        sc = self.loop.scenario
        return self.loop.gains.as_dict() != sc.gains.as_dict() or self.loop.f_d != sc.force.f_d

    def show_status(self, pub: Published, surface_normal) -> None:
        """Refresh the status, the banner and the toggle from `pub` (the publisher's)."""
        stopped = pub.snapshot.stopped
        self._status.show(pub, surface_normal, stopped and self.gains_changed())
        self.show_paused(self.runner.paused)
