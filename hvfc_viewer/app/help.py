"""The panel's help: a HELP_LABEL button that opens, for the browser that pressed it, a
modal saying what the page shows and how to use it; its CLOSE_HELP_LABEL button (the
page's Esc key presses it) closes it. viser's modals close only from the server, so each
browser's open modal is kept here by its id.
"""

from __future__ import annotations

import threading

import viser

from .labels import CLOSE_HELP_LABEL, HELP_LABEL, PAUSE_LABEL, RESET_LABEL, RESUME_LABEL
from .picture_overlays import LEGEND

HELP_TITLE = "What am I looking at?"
PAPER = ("A Unified Framework of Hybrid Vision-Force Control With Nullspace Compliance "
         "for Redundant Robots")
LAW_LINES = {
    "hvfc": "the paper's law: the image error servoed, the force error projected on zeta "
            "(k_f zeta zeta^T F~_e), the nullspace compliant.",
    "pvfc": "the paper's baseline: the same law with the force error left unprojected "
            "(k_f F~_e), for comparison.",
    "extended": "HVFC plus terms beyond the paper: velocity feed-forward, the tool's axis "
                "held, touch-down damping (docs/extended.md).",
}
IDEA = (
    "A simulated Franka Panda presses its tool tip on a tilted surface while a camera "
    "beside it watches the tip (the red marker).\n\n"
    "- **Vision:** two DoFs of the tip are servoed in the camera image until the tip's "
    "pixel reaches the target pixel **p_d** (the yellow cross).\n"
    "- **Force:** the third DoF is a force loop along **zeta**, the camera's line of "
    "sight to the tip (the blue line): it holds \\|F_e\\| at **f_d** without knowing "
    "the surface's normal.\n"
    "- **Nullspace:** the arm's four redundant DoFs are compliant (a joint impedance): "
    "push a link with the gizmo and it gives way without moving the tip."
)
HOW = (
    "- **Click** the camera image (lower left, or the camera view) or the surface: "
    "that pixel becomes p_d and the tip slides there.\n"
    "- **Drag** the gizmo (the arrows on the arm) to push the chosen link; it springs "
    "back when you let go.\n"
    "- **Record** (Record tab) writes the run to a folder; download it as a zip, or "
    "save a screenshot of the camera view.\n"
    "- A **SAFE STOP** (red banner) holds the arm; **reset** clears it. While paused or "
    "stopped, clicks and drags are refused."
)
KEYS = (
    f"**Space** {PAUSE_LABEL} / {RESUME_LABEL} · **R** {RESET_LABEL} · **C** camera view "
    f"/ 3D view · **H** this help · **Esc** closes it"
)


def law_line(name: str) -> str:
    """One line on law `name`: a built-in law's idea, or a user's law by its name."""
    if name in LAW_LINES:
        return f"- **{name}**: {LAW_LINES[name]}"
    return f"- **{name}**: a user's law (docs/own-law.md)."


def help_text(laws: tuple[str, ...]) -> str:
    """The help's text, with a line for each of `laws`."""
    return "\n\n".join([
        IDEA, "**The marks:** " + LEGEND,
        "**The laws** (Run tab):\n\n" + "\n".join(law_line(n) for n in laws),
        "**What you can do:**\n\n" + HOW, "**Keys:** " + KEYS,
        f"From *\"{PAPER}\"*; the docs are in `docs/` (start with `docs/page.md`)."])


class Help:
    """The help button and each browser's open help modal."""

    def __init__(self, gui: viser.GuiApi, laws: tuple[str, ...]) -> None:
        self.text = help_text(laws)
        self.button = gui.add_button(HELP_LABEL, icon=viser.Icon.HELP_CIRCLE,
                                     hint="What the page shows, the laws, the keys (H)")
        self.button.on_click(self._on_open)
        self._open: dict[int, viser.GuiModalHandle] = {}  # client id -> its modal
        self._lock = threading.Lock()

    def is_open(self, client_id: int) -> bool:
        with self._lock:
            return client_id in self._open

    def open(self, client: viser.ClientHandle) -> None:
        """Show the help to `client` (once: a second press leaves it open)."""
        cid = client.client_id
        with self._lock:
            if cid in self._open:
                return
            modal = client.gui.add_modal(HELP_TITLE)
            self._open[cid] = modal
        with modal:  # (the close button first: the text may be taller than the screen)
            close = client.gui.add_button(CLOSE_HELP_LABEL, icon=viser.Icon.X)
            client.gui.add_markdown(self.text)
        close.on_click(lambda _event: self.close(cid))

    def forget(self, client_id: int) -> None:
        """A browser left: its modal went with it."""
        with self._lock:
            self._open.pop(client_id, None)

    def close(self, client_id: int) -> None:
        with self._lock:
            modal = self._open.pop(client_id, None)
        if modal is not None:
            modal.close()

    async def _on_open(self, event) -> None:
        if event.client is not None:
            self.open(event.client)
