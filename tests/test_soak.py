"""The soak benchmark (benchmarks/soak.py) for two minutes: a server in a process of its
own, a scripted client clicking a new admitted target every 3 s. Every target is reached
within 3 px before the next click (and still there at the click), none is refused, and
the server's memory stays flat. On a busy machine the loop runs slower than real time:
the period and the minutes are the quiet machine's times the machine's slowness measured
as the soak starts (conftest; not the session's largest, which a moment of the suite's
own load sets), so that each target still has its 3 s of simulated time, and there are
as many."""

import json
import pathlib
import subprocess
import sys

import pytest
from conftest import measure_slowness

SOAK = pathlib.Path(__file__).resolve().parent.parent / "benchmarks" / "soak.py"
MINUTES = 2.0
PERIOD_S = 3.0  # [s] between clicks, on a quiet machine


@pytest.mark.slow
def test_two_minute_soak_reaches_every_target_with_flat_memory():
    factor = measure_slowness()
    out = subprocess.run([sys.executable, str(SOAK), "--minutes", f"{MINUTES * factor:.3f}",
                          "--period", f"{PERIOD_S * factor:.3f}"],
                         capture_output=True, text=True, timeout=(60 * MINUTES + 240) * factor)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(result) >= {"targets", "reached", "rss_start_MB", "rss_end_MB", "rtf_min"}
    # one click every period for the minutes
    assert result["targets"] >= 60 * MINUTES / PERIOD_S - 1, result
    assert result["refused"] == 0, result
    assert result["reached"] == result["targets"], result
    assert result["held"] == result["targets"], result
    assert result["misses"] == [], result
    assert result["pixel_error_max"] < 3.0, result
    assert result["rss_end_MB"] < 1.10 * result["rss_start_MB"], result
    assert result["rtf_min"] > 0.0, result
