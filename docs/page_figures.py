"""The docs' pictures of the page, regenerated in one command:

    .venv/bin/python docs/page_figures.py

It runs tests/test_page_layout.py (real chromium, headless, software WebGL) with the
screenshots it takes written to docs/figures/ instead of artifacts/: page.png (the page as
a newcomer opens it, 1280x800), camera_view.png, camera_click.png and camera_reached.png
(that newcomer's click through the camera view), help.png, panel.png, and the page at each
screen size, page_1280x720.png, page_800x1000.png and page_390x844.png. Takes a few
minutes; the tests' own checks hold for the pictures too (a failed check: no new set).
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
FIGURES = ROOT / "docs" / "figures"
PAGE_FIGURES_ENV = "HVFC_PAGE_FIGURES"  # (tests/test_page_layout.py reads it)


def main() -> int:
    env = os.environ | {PAGE_FIGURES_ENV: str(FIGURES)}
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
               str(ROOT / "tests" / "test_page_layout.py")]
    return subprocess.call(command, cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main())
