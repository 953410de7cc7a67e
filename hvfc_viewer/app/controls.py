"""The page's controls: the status line and the legend, the run controls (law, target mode,
pause, resume, reset, the gizmo's link) and the gain sliders. What a browser sends has
passed the page's input funnel (inputs.py: of the control's type, inside its range, among
its options) before a callback runs; each callback then checks what needs the loop's state
and queues a command for the loop. Every target request, from any click, goes through
`request_target`; every refused input through `refuse`, which records the reason, shows it
in the status line and tells the browser that made the input (a notification to it alone).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import numpy as np
import viser

from ..control.law import F_D_RANGE, GAIN_MAX, GRAZING, PAPER_GAINS, Gains
from ..control.laws import available_laws
from ..errors import ConfigError
from ..sim.loop import Loop
from ..sim.realtime import Published, RealtimeRunner
from ..sim.scenario import TargetConfig

GRAB_LINKS = tuple(f"panda_link{i}" for i in range(1, 8))
# The sliders end at the gains' documented maxima (control/law.py GAIN_MAX), f_d's at its
# admissible range (F_D_RANGE); the input funnel holds a browser's values to these ranges
BD_SCALE_MAX = GAIN_MAX["B_d"][0] / PAPER_GAINS["B_d"][0]
KD_SCALE_MAX = GAIN_MAX["K_d"][0] / PAPER_GAINS["K_d"][0]
OCCLUSION_LABEL = "hide the marker (occlusion)"
REFUSED_KEPT = 50  # refused inputs remembered (newest last)
LEGEND = (
    "<span style='color:#3c8cff'>**blue line**</span> zeta, the camera's line of sight "
    "to the tip (the force loop's axis) &nbsp; "
    "<span style='color:#ff7800'>**orange arrow**</span> F_e, the contact force &nbsp; "
    "<span style='color:#c800c8'>**magenta arrow**</span> the push from the gizmo &nbsp; "
    "<span style='color:#d4b000'>**yellow cross**</span> the target pixel p_d (a ball on "
    "the surface in 3D) &nbsp; <span style='color:#1fa01f'>**green circle**</span> the "
    "detected marker. Click the camera image or the surface to set p_d."
)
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
    """The GUI panel. `on_reset` runs (on viser's event loop) when the user resets."""

    def __init__(self, gui: viser.GuiApi, loop: Loop, runner: RealtimeRunner,
                 on_reset: Callable[[], None]) -> None:
        self.loop, self.runner, self._on_reset_hook = loop, runner, on_reset
        self.refused: list[str] = []  # inputs refused, with the reason (newest last)
        self.admission: Admission | None = None
        self.ellipse_admission: EllipseAdmission | None = None
        g = loop.gains
        self.status = gui.add_markdown("starting...")
        self.legend = gui.add_markdown(LEGEND)
        # room for each browser's own view controls, between the legend and the rest
        self.view_order = self.legend.order + 0.5
        with gui.add_folder("Run"):
            # the built-in laws, the installed packages' (entry points), and the scenario's
            # own law if it is a user's (control/laws.py)
            laws = available_laws()
            laws += (loop.law_name,) if loop.law_name not in laws else ()
            self.law = gui.add_dropdown("law", laws, initial_value=loop.law_name)
            self.mode = gui.add_dropdown("target", ("click", "ellipse"),
                                         initial_value="ellipse" if loop.ellipse else "click")
            self._pause = gui.add_button("pause")
            self._resume = gui.add_button("resume")
            self._reset = gui.add_button("reset")
            self.link = gui.add_dropdown("gizmo link", GRAB_LINKS, initial_value="panda_link5")
        with gui.add_folder("Faults", expand_by_default=False):
            self.occlusion = gui.add_checkbox(
                OCCLUSION_LABEL, initial_value=loop.marker_hidden,
                hint="The camera no longer sees the marker: servoing fades out, the tip "
                     "holds its place and its force; it resumes when the marker is seen.")
        with gui.add_folder("Gains", expand_by_default=False):
            self.sliders = {
                "K_s": gui.add_slider("K_s", 1e-5, GAIN_MAX["K_s"], 1e-5, float(g.K_s[0])),
                "K_v": gui.add_slider("K_v", 1.0, GAIN_MAX["K_v"], 0.5, float(g.K_v[0])),
                "K_I": gui.add_slider("K_I", 1.0, GAIN_MAX["K_I"], 0.5, float(g.K_I[0])),
                "k_f": gui.add_slider("k_f", 0.1, GAIN_MAX["k_f"], 0.05, float(g.k_f)),
                "f_d": gui.add_slider("f_d [N]", *F_D_RANGE, 0.5, float(loop.f_d)),
                "B_d": gui.add_slider("B_d scale", 0.1, BD_SCALE_MAX, 0.05, 1.0),
                "K_d": gui.add_slider("K_d scale", 0.1, KD_SCALE_MAX, 0.05, 1.0),
            }
        # Callbacks are `async`: viser runs them in order on its event loop. They only
        # validate and queue commands, so they never block it.
        self.law.on_update(self._on_law)
        self.mode.on_update(self._on_mode)
        self._pause.on_click(functools.partial(self._on_pause, True))
        self._resume.on_click(functools.partial(self._on_pause, False))
        self._reset.on_click(self._on_reset)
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
        if client is not None:
            try:
                client.add_notification("Refused", reason, color="red",
                                        auto_close_seconds=6.0)
            except Exception:  # the browser has gone; the reason stays recorded
                pass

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
            self.mode.value = "click"
        return True

    # -- callbacks: validate, then queue a command ----------------------------------------
    async def _on_pause(self, paused: bool, _event=None) -> None:
        self.runner.set_paused(paused)

    async def _on_slider(self, name: str, event=None) -> None:
        slider = self.sliders[name]
        value = float(slider.value)  # (inside the slider's range: the input funnel)
        client = getattr(event, "client", None)
        if name == "f_d":
            def apply(loop: Loop) -> None:
                loop.f_d = value
        else:
            if name in ("B_d", "K_d"):
                change = {name: np.array(PAPER_GAINS[name]) * value}
            elif name == "k_f":
                change = {"k_f": value}
            else:
                change = {name: np.full(3, value)}

            def apply(loop: Loop) -> None:
                loop.gains = loop.gains.replace(**change)

        def applied(loop: Loop) -> None:  # the loop's own check: a refusal, the slider back
            try:
                apply(loop)
            except (ConfigError, ValueError) as exc:
                self.refuse(f"{slider.label}: {exc}", client)
                slider.value = self._current_value(name)

        self.runner.submit(applied)

    def _current_value(self, name: str) -> float:
        g: Gains = self.loop.gains
        if name == "f_d":
            return float(self.loop.f_d)
        if name in ("B_d", "K_d"):
            return float(getattr(g, name)[0] / PAPER_GAINS[name][0])
        if name == "k_f":
            return float(g.k_f)
        return float(getattr(g, name)[0])

    async def _on_law(self, _event=None) -> None:
        law = self.law.value  # (one of the dropdown's options: the input funnel)
        self.runner.submit(lambda loop: setattr(loop, "law_name", law))

    async def _on_mode(self, event=None) -> None:
        if self.mode.value == "ellipse":
            if self.loop.ellipse is not None:  # already following one
                return
            pub = self.runner.latest()
            center = pub.snapshot.p_d if pub is not None else self.loop.p_d_fixed
            ellipse = page_ellipse(self.loop, center)
            reason = (self.ellipse_admission(ellipse) if self.ellipse_admission is not None
                      else None)
            if reason:
                self.refuse(f"ellipse: {reason}", getattr(event, "client", None))
                self.mode.value = "click"
                return
            self.runner.submit(lambda loop: start_ellipse(loop, ellipse))
        elif self.mode.value == "click":
            self.runner.submit(lambda loop: loop.set_ellipse(None))

    async def _on_reset(self, _event=None) -> None:
        self._on_reset_hook()
        self.runner.reset()

    async def _on_link(self, _event=None) -> None:
        self.runner.select_link(self.link.value)  # (one of GRAB_LINKS: the input funnel)

    async def _on_occlusion(self, _event=None) -> None:
        hidden = self.occlusion.value  # (true or false: the input funnel)
        self.runner.submit(lambda loop: loop.set_marker_hidden(hidden))

    # -- the status line -----------------------------------------------------------------
    def show_status(self, pub: Published, surface_normal) -> None:
        refused = self.refused
        s = pub.snapshot
        zn = abs(float(s.zeta @ surface_normal))
        lines = [
            f"**t** {s.t:7.2f} s &nbsp; **real-time factor** {pub.rtf:4.2f}"
            + (" &nbsp; **slower than real time**" if pub.behind and not pub.paused else "")
            + (" &nbsp; **paused**" if pub.paused else ""),
            f"**pixel error** {np.linalg.norm(s.p_true - s.p_d):6.2f} px "
            f"(p_d {s.p_d[0]:.1f}, {s.p_d[1]:.1f}) &nbsp; "
            f"**\\|F_e\\|** {np.linalg.norm(s.F_e):5.2f} N (f_d {s.f_d:.1f}) &nbsp; "
            f"**\\|tau_h\\|** {np.linalg.norm(s.tau_h):5.2f} Nm",
            f"law **{s.law}**, contact {'yes' if s.in_contact else 'no'}, "
            f"marker {'seen' if s.p_meas is not None else '**lost**'}, "
            f"\\|zeta.n\\| {zn:.2f}",
        ]
        if s.stopped:
            lines.append(f"**SAFE STOP: {s.safety_reason}** (gravity compensation and joint "
                         f"damping hold the arm; **reset** clears it)")
        elif s.safety_active:
            lines.append("safety acting: " + ", ".join(s.safety_active))
        if s.vision_weight < 1.0 and not s.stopped:
            lines.append(f"servoing faded to {s.vision_weight:.2f} (marker lost: the tip "
                         f"holds its place, the force loop runs on)")
        if zn < GRAZING:
            lines.append(f"**Warning (Remark 2):** the line of sight grazes the surface "
                         f"(\\|zeta.n\\| = {zn:.2f} < {GRAZING}): the force loop acts along "
                         f"zeta, nearly tangent to it, so the contact force is barely "
                         f"controlled and contact can flutter or be lost.")
        if refused:
            lines.append(f"last refused input: {refused[-1]}")
        self.status.content = "  \n".join(lines)
