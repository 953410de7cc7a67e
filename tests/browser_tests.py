"""What every Chromium test module shares: its marks, its skip on a machine without
chromium (never under CI, which installs it), and playwright's timeouts scaled to the
machine."""

from __future__ import annotations

import page_probe
import pytest
from conftest import IN_CI, scaled

MARKS = [pytest.mark.slow, pytest.mark.filterwarnings(
    "ignore:Queued a .* on a closed connection:UserWarning")]


def skip_without_chromium() -> None:
    """Skip the calling test module if this machine has no chromium (and CI is not on)."""
    if page_probe.CHROMIUM is None and not IN_CI:
        pytest.skip("no chromium on this machine (Debian package `chromium`); CI installs it",
                    allow_module_level=True)


def ms(seconds: float) -> float:
    """A playwright timeout [ms] of `seconds` on a quiet machine."""
    return 1000.0 * scaled(seconds)
