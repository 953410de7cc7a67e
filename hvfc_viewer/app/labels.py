"""The labels of the page's buttons that keys press, in one place: the panel makes its
buttons with them (controls.py, views.py) and the page's key script finds a button by its
label (a key presses the visible, enabled button whose text is one of its labels).
"""

from __future__ import annotations

PAUSE_LABEL = "pause"  # one toggle: "pause" while running, "resume" while paused
RESUME_LABEL = "resume"
RESET_LABEL = "reset"
HELP_LABEL = "What am I looking at?"
RESTORE_DEFAULTS_LABEL = "restore defaults"
CLOSE_HELP_LABEL = "close the help"  # the help modal's own button (Esc)
CAMERA_VIEW_LABEL = "camera view"  # look through the eye-to-hand camera (views.py)
ORBIT_VIEW_LABEL = "3D view"  # back to the browser's own orbit view

# A key (KeyboardEvent.key, lower case) -> the labels of the buttons it presses.
KEY_BUTTONS: dict[str, tuple[str, ...]] = {
    " ": (PAUSE_LABEL, RESUME_LABEL),
    "r": (RESET_LABEL,),
    "h": (HELP_LABEL,),
    "c": (CAMERA_VIEW_LABEL, ORBIT_VIEW_LABEL),
}
