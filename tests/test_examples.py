"""The examples run as a reader runs them (`.venv/bin/python examples/NN_name.py`), with
short durations, and print or write what their docstrings say."""

import ast
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(EXAMPLES.glob("[0-9][0-9]_*.py"))

pytestmark = pytest.mark.slow


def run_example(name: str, *args, cwd) -> str:
    r = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], cwd=cwd,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def value(out: str, key: str) -> float:
    """The number printed after `key = ` (the first one)."""
    m = re.search(rf"{re.escape(key)} = ([-+0-9.eE]+|nan|inf)", out)
    assert m, f"{key} not in:\n{out}"
    return float(m.group(1))


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_each_example_has_a_title_and_a_typed_main(script):
    tree = ast.parse(script.read_text())
    doc = ast.get_docstring(tree)
    assert doc and doc.splitlines()[0].endswith(".")
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    assert len(mains) == 1
    main = mains[0]
    assert isinstance(main.returns, ast.Constant) and main.returns.value is None
    assert all(a.annotation is not None for a in main.args.args)


def test_numbering_is_contiguous():
    assert [p.name[:2] for p in SCRIPTS] == [f"{i:02d}" for i in range(1, len(SCRIPTS) + 1)]
    assert len(SCRIPTS) == 5


def test_01_headless_run(tmp_path):
    out = run_example("01_headless_run.py", "--duration", 1.0, cwd=tmp_path)
    assert 0.3 < value(out, "first_contact_t") < 1.0  # the approach at 3 cm/s
    assert np.isfinite(value(out, "pixel_error_final_px"))
    assert value(out, "real_time_factor") > 0
    assert re.search(r"after 0\.49\d s: tip x = \[", out)


def test_02_custom_scenario(tmp_path):
    out = run_example("02_custom_scenario.py", "--pitch-deg", 15, "--duration", 1.5,
                      cwd=tmp_path)
    assert "refused: force.f_d: must be >= 0.5" in out
    tilt = value(out, "surface_tilt_deg")  # roll -6, pitch 15: the normal's angle to z
    assert tilt == pytest.approx(np.degrees(np.arccos(np.cos(np.radians(6))
                                                      * np.cos(np.radians(15)))), abs=0.01)
    assert value(out, "force_error_final_N") < 10.0


def test_03_sweep(tmp_path):
    out = run_example("03_sweep.py", "--out", tmp_path / "sweep", "--workers", 2, cwd=tmp_path)
    pitches = [float(p) for p in re.findall(r"pitch +([-0-9.]+) deg", out)]
    assert pitches == [0.0, 15.0]
    rows = (tmp_path / "sweep" / "results.csv").read_text().splitlines()
    assert len(rows) == 3  # the header and a row per case
    assert (tmp_path / "sweep" / "summary.md").is_file()


def test_04_plot_record(tmp_path):
    png = tmp_path / "fig.png"
    out = run_example("04_plot_record.py", "--png", png, "--duration", 1.0, cwd=tmp_path)
    assert value(out, "ticks") == 1000
    assert "partial = False" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000
    # and on a record given by --record: the one just made
    again = run_example("04_plot_record.py", "--record", tmp_path / "hvfc_record", "--png", png,
                        cwd=tmp_path)
    assert value(again, "ticks") == 1000


def test_05_own_law_equals_the_compiled_pvfc(tmp_path):
    out = run_example("05_own_law.py", "--duration", 1.0, cwd=tmp_path)
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines()[1:]
            if line and not line.startswith("law")}
    for key in ("pixel_error_final_px", "force_error_final_N", "tau_max_Nm"):
        compiled, python = (float(x) for x in rows[key])
        assert python == pytest.approx(compiled, rel=1e-5), key
    assert "pvfc.py:PVFC" in out
