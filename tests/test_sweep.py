"""Sweeps: the spec (cases, validation before any run), the two engines giving the same
results.csv, --resume, the success rule, the progress line.

Outside CI the Ray test skips when Ray (the [cluster] extra) is not installed; with
CI=true it must run.
"""

import csv
import io
import os
import pathlib
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import require_extra

from hvfc_viewer import cli
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.study import sweep
from hvfc_viewer.study.sight import SIGHT_COLUMNS
from hvfc_viewer.study.sweep import (
    ResultsFile,
    is_timing_column,
    run_case,
    run_sweep,
    succeeded,
)
from hvfc_viewer.study.sweep_pool import WorkerPool
from hvfc_viewer.study.sweep_spec import apply_key, load_spec, shipped_sweeps

SMALL = """
base = "default"
laws = ["hvfc", "pvfc"]
vision = "project"
duration = 2.0

[set]
"metrics.start" = 1.0

[grid]
"force.f_d" = [6.0, 8.0]
"surface.friction" = [0.0, 0.2]
"""


def write(tmp_path: pathlib.Path, text: str, name: str = "spec.toml") -> pathlib.Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def comparable(path: pathlib.Path) -> list[dict]:
    """results.csv's rows without the timing columns."""
    with path.open(newline="") as f:
        return [{k: v for k, v in r.items() if not is_timing_column(k)}
                for r in csv.DictReader(f)]


def hvfc(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


# -- the spec -----------------------------------------------------------------------------
def test_grid_is_the_cartesian_product_in_spec_order_with_stable_ids(tmp_path):
    spec = load_spec(write(tmp_path, SMALL))
    assert len(spec.cases) == 4 and spec.laws == ("hvfc", "pvfc")
    assert spec.param_columns == ("force.f_d", "surface.friction")
    assert [c.params for c in spec.cases] == [
        {"force.f_d": 6.0, "surface.friction": 0.0}, {"force.f_d": 6.0, "surface.friction": 0.2},
        {"force.f_d": 8.0, "surface.friction": 0.0}, {"force.f_d": 8.0, "surface.friction": 0.2}]
    doc = spec.cases[3].doc
    assert doc["duration"] == 2.0 and doc["metrics"]["start"] == 1.0
    assert doc["force"]["f_d"] == 8.0 and doc["surface"]["friction"] == 0.2
    assert doc["target"]["pixel"] == [360, 300]  # the rest is the base's
    again = load_spec(write(tmp_path, SMALL, "copy.toml"))
    assert [c.case_id for c in again.cases] == [c.case_id for c in spec.cases]
    assert len({c.case_id for c in spec.cases}) == 4
    assert len(sweep.case_specs(spec)) == 8


def test_an_integer_part_sets_one_element_of_a_vector():
    doc = {"surface": {"rpy_deg": [0.0, 0.0, 0.0]}}
    apply_key(doc, "surface.rpy_deg.1", 30.0)
    apply_key(doc, "force.f_d", 5.0)  # a missing table is made
    apply_key(doc, "duration", 3.0)
    assert doc == {"surface": {"rpy_deg": [0.0, 30.0, 0.0]}, "force": {"f_d": 5.0},
                   "duration": 3.0}
    with pytest.raises(ConfigError, match=r"'camera.position.0': the base scenario has no "
                                          r"camera.position to index"):
        apply_key({}, "camera.position.0", 1.0)
    with pytest.raises(ConfigError, match=r"'surface.rpy_deg.3': surface.rpy_deg has no "
                                          r"element 3"):
        apply_key(doc, "surface.rpy_deg.3", 1.0)


def test_random_draws_are_uniform_within_bounds_element_wise_and_seeded(tmp_path):
    text = """
base = "default"
laws = ["hvfc"]
[grid]
"force.f_d" = [6.0, 8.0]
[random]
n = 50
seed = 7
"controller.K_v" = {low = 5.0, high = 20.0}
"camera.position" = {low = [1.40, 0.60, 1.25], high = [1.50, 0.70, 1.35]}
"""
    spec = load_spec(write(tmp_path, text))
    assert len(spec.cases) == 2 * 50  # each grid point with the same 50 draws
    assert spec.param_columns == ("force.f_d", "controller.K_v", "camera.position.0",
                                  "camera.position.1", "camera.position.2")
    kv = [c.params["controller.K_v"] for c in spec.cases]
    assert kv[:50] == kv[50:]
    assert min(kv) >= 5.0 and max(kv) <= 20.0 and max(kv) - min(kv) > 10.0
    for i, (lo, hi) in enumerate(((1.40, 1.50), (0.60, 0.70), (1.25, 1.35))):
        xs = [c.params[f"camera.position.{i}"] for c in spec.cases]
        assert lo <= min(xs) and max(xs) <= hi and max(xs) - min(xs) > 0.05
    assert [c.doc["camera"]["position"] for c in spec.cases[:3]] == [
        [c.params[f"camera.position.{i}"] for i in range(3)] for c in spec.cases[:3]]
    same = load_spec(write(tmp_path, text, "same.toml"))
    assert [c.params for c in same.cases] == [c.params for c in spec.cases]
    other = load_spec(write(tmp_path, text.replace("seed = 7", "seed = 8"), "other.toml"))
    assert [c.params for c in other.cases] != [c.params for c in spec.cases]


def test_a_case_the_rig_cannot_start_is_marked_refused_with_its_reason(tmp_path):
    text = ('base = "default"\nlaws = ["hvfc"]\n[grid]\n"surface.rpy_deg.1" = [0.0, 45.0]\n'
            '"target.pixel" = [[360, 300], [600, 40]]\n')
    spec = load_spec(write(tmp_path, text))
    refused = {(c.params["surface.rpy_deg.1"], c.params["target.pixel.0"]): c.refused
               for c in spec.cases}
    assert refused[(0.0, 360)] is None
    assert refused[(45.0, 360)] == ("surface: the tool tip starts 14.4 mm inside the surface "
                                    "at q0; move surface.point")
    assert refused[(45.0, 600)] == refused[(45.0, 360)]  # the scene first
    assert refused[(0.0, 600)].startswith("target.pixel: pixel (600, 40) is off the surface")
    assert [s["case"] for s in sweep.case_specs(spec)] == [0]
    rows = sweep.refused_rows(spec)
    assert [(r["case"], r["success"], r["error"]) for r in rows] == [
        (1, False, ""), (2, False, ""), (3, False, "")]
    assert rows[1]["refused"] == refused[(45.0, 360)]


def test_keys_invalid_alone_but_valid_together_pass(tmp_path):
    (tmp_path / "bare.toml").write_text("duration = 3.0\n")
    text = ('base = "bare.toml"\n[grid]\n"target.ellipse_p1" = [[260, 300], [250, 300]]\n'
            '"target.ellipse_p2" = [[380, 270]]\n')  # either alone: "give both"
    spec = load_spec(write(tmp_path, text))
    assert [c.params["target.ellipse_p1.0"] for c in spec.cases] == [260, 250]
    assert not any(c.refused for c in spec.cases)
    bad = text.replace("[380, 270]", "[380, 2700]")
    with pytest.raises(ConfigError) as err:  # alone it fails otherwise: the case is named
        load_spec(write(tmp_path, bad, "bad.toml"))
    assert ('case 0 ({"target.ellipse_p1": [260, 300], "target.ellipse_p2": [380, 2700]}): '
            "target.ellipse_p2: [380.0, 2700.0] is outside the 640x480 image") in str(err.value)


def test_base_is_relative_to_the_spec_or_a_shipped_name(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mine.toml").write_text("duration = 3.0\n")
    spec = load_spec(write(tmp_path / "sub", 'base = "mine.toml"\nlaws = ["pvfc"]\n'))
    assert spec.base == tmp_path / "sub" / "mine.toml" and len(spec.cases) == 1
    assert spec.cases[0].doc == {"duration": 3.0} and spec.laws == ("pvfc",)
    assert set(shipped_sweeps()) == {"slopes", "gains", "friction", "grazing", "case1_map",
                                     "case1_map_shipped", "case1_map_extended"}


def test_the_shipped_sweeps_load_by_name_and_cover_what_they_say():
    from hvfc_viewer.paths import SCENARIOS_DIR

    slopes, gains, friction, grazing = (load_spec(n)
                                        for n in ("slopes", "gains", "friction", "grazing"))
    for spec in (slopes, gains, friction, grazing):
        assert spec.laws == ("hvfc", "pvfc", "extended") and spec.vision == "project"
    assert len(slopes.cases) == 81
    assert {c.params["surface.rpy_deg.0"] for c in slopes.cases} == set(range(-40, 41, 10))
    assert {c.params["surface.rpy_deg.1"] for c in slopes.cases} == set(range(-40, 41, 10))
    assert len(gains.cases) == 49
    assert (1.2e-4, 10.0) in {(c.params["controller.K_s"], c.params["controller.K_v"])
                              for c in gains.cases}  # the paper's
    assert friction.base == SCENARIOS_DIR / "case1_ellipse.toml"
    mus = [c.params["surface.friction"] for c in friction.cases]
    assert mus[0] == 0.0 and mus[-1] == 0.5 and 0.3 in mus
    # grazing: the camera 1.415 m from the touch-down point, at elevations 45 .. 0.3 deg
    look_at = np.array(grazing.fixed["camera.look_at"])
    rel = np.array([[c.params[f"camera.position.{i}"] for i in range(3)]
                    for c in grazing.cases]) - look_at
    distance = np.linalg.norm(rel, axis=1)
    elevations = np.degrees(np.arcsin(rel[:, 2] / distance))
    assert elevations[0] == pytest.approx(45.0, abs=0.05)
    assert elevations[-1] == pytest.approx(0.3, abs=0.05) and np.all(np.diff(elevations) < 0)
    np.testing.assert_allclose(distance, 1.415, atol=1e-3)


@pytest.mark.parametrize("body, message", [
    ('[grid]\n"surface.frction" = [0.1, 0.2]',
     "[grid] 'surface.frction' = 0.1: unknown key 'frction' in [surface]; valid keys: point"),
    ('[grid]\n"surface.friction" = [0.1, -0.5]',
     "[grid] 'surface.friction' = -0.5: surface.friction: must be >= 0.0, got -0.5"),
    ('[set]\n"controller.K_s" = "stiff"', "controller.K_s"),
    ('[set]\n"camera.fovy_deg" = 200.0', "camera.fovy_deg: must be <= 170.0, got 200.0"),
    ('[random]\nn = 3\n"force.f_d" = {low = 9.0, high = 2.0}',
     "[random] 'force.f_d': high (2.0) must be >= low (9.0)"),
    ('[random]\nn = 3\n"force.f_d" = {low = 1.0}',
     "[random] 'force.f_d': expected {low = ..., high = ...}"),
    ('[grid]\n"controller.law" = ["pvfc"]', "the law is chosen by laws = [...]"),
    ('[set]\n"force.f_d" = 5.0\n[grid]\n"force.f_d" = [6.0]',
     "'force.f_d' is in both [set] and [grid]"),
    ('[grid]\n"target.pixel" = [[360, 300], [700, 300]]',
     "[grid] 'target.pixel' = [700, 300]: target.pixel: [700.0, 300.0] is outside the "
     "640x480 image"),
    ('[set]\n"target.ellipse_p1" = [260, 300]',
     "[set] (on the base default.toml): target: give both ellipse_p1 and ellipse_p2, or "
     "neither"),
    ('[grid]\n"surface.rpy_deg.1" = [50.0, 60.0]',
     "the rig refuses every case at its start, e.g. case 0 ({\"surface.rpy_deg.1\": 50.0}): "
     "surface: the tool tip starts"),
    ('[grid]\n"force.f_d" = [6.0, 6.0]', "occurs twice"),
])
def test_a_bad_spec_entry_fails_naming_the_key_and_value(tmp_path, body, message):
    text = 'base = "default"\nlaws = ["hvfc"]\n' + body + "\n"
    with pytest.raises(ConfigError) as err:
        load_spec(write(tmp_path, text))
    assert message in str(err.value)


@pytest.mark.parametrize("head, message", [
    ('base = "nowhere.toml"', "base: 'nowhere.toml' is neither a file (relative to the spec) "
                              "nor a shipped scenario; shipped: case1_ellipse, case2_push"),
    ('base = "default"\nlaws = ["hvfc", "extended_typo"]',
     "laws: law: expected one of ('hvfc', 'pvfc', 'extended') or 'package.module:Class', "
     "got 'extended_typo'"),
    ('base = "default"\nvision = "camera"', "vision: expected one of ('render', 'project')"),
    ('base = "default"\nduration = -1.0', "duration: must be > 0.0, got -1.0"),
    ('base = "default"\nworkers = 2', "unknown key 'workers'; valid keys: base, laws"),
])
def test_a_bad_top_level_key_fails_naming_it(tmp_path, head, message):
    with pytest.raises(ConfigError) as err:
        load_spec(write(tmp_path, head + "\n"))
    assert message in str(err.value)


def test_the_command_refuses_a_bad_spec_before_any_case_runs(tmp_path, monkeypatch):
    bad = write(tmp_path, SMALL.replace('"surface.friction" = [0.0, 0.2]',
                                        '"surface.friction" = [0.0, 0.2]\n"force.fd" = [1.0]'))
    calls = []
    monkeypatch.setattr(sweep, "_run_process", lambda *a: calls.append(a))
    monkeypatch.setattr(sweep, "_run_ray", lambda *a: calls.append(a))
    out = tmp_path / "out"
    assert cli.main(["sweep", str(bad), "--out", str(out)]) == 2
    assert calls == [] and not out.exists()
    r = hvfc("sweep", str(bad), "--out", str(out), cwd=tmp_path)  # the console's exit status
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "[grid] 'force.fd' = 1.0: unknown key 'fd' in [force]" in r.stderr
    assert not out.exists()


def test_an_existing_results_file_needs_resume(tmp_path):
    spec = load_spec(write(tmp_path, SMALL))
    (tmp_path / "results.csv").write_text("case,case_id,law\n")
    with pytest.raises(ConfigError, match="exists: pass --resume"):
        ResultsFile(tmp_path / "results.csv", spec, resume=False)
    with pytest.raises(ConfigError, match="lacks the columns"):
        ResultsFile(tmp_path / "results.csv", spec, resume=True)


# -- the success rule and the progress line -----------------------------------------------
def test_success_needs_both_bounds_no_divergence_and_no_safety_stop():
    ok = {"pixel_error_final_px": 0.99, "force_error_final_N": 0.29, "diverged": False}
    assert succeeded(ok)  # a run from before the safety_stops metric: none
    assert succeeded({**ok, "safety_stops": 0})
    assert not succeeded({**ok, "safety_stops": 1})
    assert not succeeded({**ok, "pixel_error_final_px": 1.0})
    assert not succeeded({**ok, "force_error_final_N": 0.3})
    assert not succeeded({**ok, "diverged": True})
    assert not succeeded({**ok, "pixel_error_final_px": float("nan")})
    assert [c for c in ("real_time_factor", "wall_s", "cpu_s", "compute_p99_ms", "steps",
                        "force_error_final_N", "safety.trip_ms")
            if is_timing_column(c)] == ["real_time_factor", "wall_s", "cpu_s", "compute_p99_ms"]


def test_progress_line_counts_and_estimates_the_time_left(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(sweep.time, "monotonic", lambda: now[0])
    stream = io.StringIO()
    bar = sweep.Progress(4, stream=stream, width=8)
    now[0] = 110.0
    bar.step({"error": ""})
    bar.step({"error": "RuntimeError: x"})  # 2 of 4 in 10 s: 10 s to go
    assert bar.line() == ("[####....] 2/4 runs, 1 raised   50 %  elapsed 0:00:10  "
                          "ETA 0:00:10")
    assert stream.getvalue().splitlines() == [
        "[##......] 1/4 runs   25 %  elapsed 0:00:10  ETA 0:00:30"]  # a line per 10 s


# -- running: both engines, resume ----------------------------------------------------------
@pytest.fixture(scope="module")
def process_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    spec = load_spec(write(tmp, SMALL))
    result = run_sweep(spec, tmp / "process", workers=2, engine="process", progress=False)
    return spec, result


@pytest.mark.slow
def test_process_engine_writes_a_row_per_case_and_law_with_every_metric(process_sweep):
    from hvfc_viewer.sim.runner import run
    from hvfc_viewer.sim.scenario import scenario_from_dict

    spec, result = process_sweep
    assert result.ran == 8 and result.errors == 0
    path = result.out / "results.csv"
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    case = spec.cases[3]
    direct = run(scenario_from_dict(case.doc), vision="project", law="pvfc")
    metric_columns = [k for k in direct if k != "law"]
    assert list(rows[0]) == ["case", "case_id", "law", "force.f_d", "surface.friction",
                             *SIGHT_COLUMNS, *metric_columns, "success", "refused", "error",
                             "wall_s", "cpu_s"]
    assert [(r["case"], r["law"]) for r in rows] == [
        (str(i), law) for i in range(4) for law in ("hvfc", "pvfc")]
    assert [r["case_id"] for r in rows[::2]] == [c.case_id for c in spec.cases]
    assert [(float(r["force.f_d"]), float(r["surface.friction"])) for r in rows[::2]] == [
        (6.0, 0.0), (6.0, 0.2), (8.0, 0.0), (8.0, 0.2)]
    # The row is the run's metrics: the same run made here gives the same numbers.
    row = rows[7]
    for k in metric_columns:
        if not is_timing_column(k):  # (None is written as an empty cell)
            assert row[k] == ("" if direct[k] is None else str(direct[k])), k
    assert row["success"] == str(succeeded(direct)) and row["error"] == ""
    assert all(int(r["steps"]) == 2000 and r["vision"] == "project" for r in rows)
    assert {p.name for p in result.figures} == {"stability_map.png", "success_hvfc.png",
                                                "success_pvfc.png"}
    assert all(p.stat().st_size > 10_000 for p in result.figures)
    summary = (result.out / "summary.md").read_text()
    for law in spec.laws:
        n_ok = sum(r["success"] == "True" for r in rows if r["law"] == law)
        assert f"| {law} | {n_ok}/4 |" in summary


def _ray_processes() -> set[int]:
    """The pids of Ray's processes on this machine: raylet, gcs_server, the agents (all run
    from Ray's package folder) and the workers (named ray::...)."""
    pids = set()
    for d in pathlib.Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ")
            except OSError:
                continue
            if b"site-packages/ray/" in cmd or cmd.startswith(b"ray::"):
                pids.add(int(d.name))
    return pids


@pytest.mark.slow
def test_ray_engine_gives_the_same_results_and_leaves_no_process(process_sweep, tmp_path):
    require_extra("ray", "cluster")
    spec, result = process_sweep
    before = _ray_processes()
    r = hvfc("sweep", str(spec.path), "--out", str(tmp_path / "ray"), "--engine", "ray",
             "--workers", "2", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "8/8 runs" in r.stderr  # the progress line
    assert comparable(tmp_path / "ray" / "results.csv") == comparable(
        result.out / "results.csv")
    deadline = time.time() + 20
    while _ray_processes() - before and time.time() < deadline:
        time.sleep(0.5)
    assert not _ray_processes() - before, "Ray left processes running"


@pytest.mark.slow
def test_resume_runs_only_the_missing_cases(process_sweep, tmp_path):
    spec, result = process_sweep
    out = tmp_path / "resumed"
    shutil.copytree(result.out, out)
    path = out / "results.csv"
    lines = path.read_text().splitlines(keepends=True)
    kept = [lines[0], lines[1], lines[4], lines[5], lines[7]]  # rows 0, 3, 4, 6 of 8
    path.write_text("".join(kept))
    with pytest.raises(ConfigError, match="exists: pass --resume"):
        run_sweep(spec, out, workers=2, progress=False)
    again = run_sweep(spec, out, workers=2, resume=True, progress=False)
    assert again.ran == 4 and again.errors == 0
    assert comparable(path) == comparable(result.out / "results.csv")
    nothing = run_sweep(spec, out, workers=1, resume=True, progress=False)
    assert nothing.ran == 0 and comparable(path) == comparable(result.out / "results.csv")


def test_a_run_that_raises_is_a_row_and_the_sweep_goes_on(tmp_path):
    spec = load_spec(write(tmp_path, SMALL))
    specs = sweep.case_specs(spec)
    bad = {**specs[0], "doc": {**specs[0]["doc"], "force": {"f_d": -1.0}}}
    row = run_case(bad)
    assert row["success"] is False and row["law"] == "hvfc" and row["case"] == 0
    assert row["error"] == ("ConfigError: force.f_d: must be >= 0.5, got -1.0 (admissible: 0.5 "
                            "to 30 N)")
    assert row["wall_s"] >= 0.0 and row["cpu_s"] >= 0.0


@pytest.mark.slow
def test_a_refused_case_is_a_row_without_metrics_and_is_not_run(tmp_path):
    text = ('base = "default"\nlaws = ["hvfc"]\nvision = "project"\nduration = 0.5\n'
            '[set]\n"metrics.start" = 0.0\n[grid]\n"surface.rpy_deg.1" = [0.0, 45.0]\n')
    spec = load_spec(write(tmp_path, text))
    result = run_sweep(spec, tmp_path / "out", workers=1, progress=False)
    assert (result.ran, result.refused, result.errors) == (1, 1, 0)
    with (tmp_path / "out" / "results.csv").open(newline="") as f:
        run_row, refused_row = csv.DictReader(f)
    assert run_row["refused"] == "" and int(run_row["steps"]) == 500
    assert refused_row["refused"] == spec.cases[1].refused and refused_row["success"] == "False"
    assert refused_row["steps"] == refused_row["pixel_error_final_px"] == ""
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert f"- case 1 (surface.rpy_deg.1 = 45): {spec.cases[1].refused}" in summary
    assert "| hvfc | " in summary and "| 1 | 0 |" in summary  # refused 1, raised 0


def test_the_summary_gives_the_touch_down_peak_by_the_surfaces_tilt():
    """Where the tilt varies, summary.md's touch-down table: per law, the runs and the
    largest `impact_force_max_N` on surfaces tilted up to 35 deg and steeper; refused and
    raised rows are not runs."""
    from types import SimpleNamespace

    from hvfc_viewer.study.sweep_figures import _touch_down

    def row(law, tilt, peak, **kw):
        return {"law": law, "surface_tilt_deg": str(tilt), "impact_force_max_N": str(peak),
                "refused": "", "error": "", **kw}

    rows = [row("hvfc", 0.0, 7.5), row("hvfc", 31.5, 9.2), row("hvfc", 41.0, 29.4),
            row("extended", 35.0, 9.4), row("extended", 44.0, 29.6),
            row("extended", 10.0, "", refused="off the surface"),
            row("extended", 20.0, 99.0, error="RuntimeError: x")]
    lines = _touch_down(SimpleNamespace(laws=["hvfc", "extended"]), rows)
    assert "| hvfc | 2, 9.2 | 1, 29.4 |" in lines
    assert "| extended | 1, 9.4 | 1, 29.6 |" in lines
    assert _touch_down(SimpleNamespace(laws=["hvfc"]), rows[:1]) == []  # one tilt: no table


# -- the view from a case's scene -----------------------------------------------------------
def test_each_row_carries_the_cameras_elevation_and_zeta_dot_n_from_its_scene(tmp_path):
    """The grazing sweep's cameras: their elevation as the spec's comment gives it, and
    min |zeta . n| over the target pixel ~ sin(elevation) over its horizontal surface (the
    pixel is 25 px beside the look-at point's); on every row, refused ones too."""
    grazing = load_spec("grazing")
    specs = sweep.case_specs(grazing)
    views = [s["sight"] for s in specs if s["law"] == "hvfc"]
    elevations = [v["camera_elevation_deg"] for v in views]
    np.testing.assert_allclose(elevations, [45, 30, 20, 15, 10, 7, 5, 3, 2, 1.5, 1, 0.7, 0.5,
                                            0.3], atol=0.05)
    for v in views:
        assert v["zeta_dot_n_min_scene"] == v["zeta_dot_n_max_scene"]  # one pixel
        assert v["zeta_dot_n_min_scene"] == pytest.approx(
            np.sin(np.radians(v["camera_elevation_deg"])), abs=0.02)
    row = sweep.case_row(specs[0])
    assert list(row)[-3:] == list(SIGHT_COLUMNS) and row["law"] == "hvfc"
    # a refused case's row has them too (computed from the scene, not a run)
    text = ('base = "default"\nlaws = ["hvfc"]\nduration = 0.5\n[grid]\n'
            '"surface.rpy_deg.1" = [0.0, 45.0]\n')
    spec = load_spec(write(tmp_path, text))
    refused = sweep.refused_rows(spec)
    assert len(refused) == 1 and 0.0 < refused[0]["zeta_dot_n_min_scene"] < 1.0


def test_the_summary_counts_by_elevation_and_zeta_dot_n_not_by_vector_elements(tmp_path):
    """A sweep over camera.position: summary.md counts the successes by the camera's
    elevation and by min |zeta . n|, not by camera.position.0, .1, .2 one by one; a text
    grid key (sensors.tau_e) is counted by its values."""
    from hvfc_viewer.study.sweep_figures import write_summary

    spec = load_spec(write(tmp_path, """
base = "default"
laws = ["hvfc", "pvfc"]
duration = 1.0
[set]
"camera.look_at" = [0.583, 0.162, 0.269]
"surface.point" = [0.583, 0.162, 0.257]
"surface.rpy_deg" = [0.0, 0.0, 0.0]
"target.pixel" = [345.0, 239.5]
[grid]
"sensors.tau_e" = ["exact", "observer"]
"camera.position" = [[1.4549, 0.6528, 1.2696], [1.6509, 0.7631, 0.9765]]
"""))
    rows = []
    for s in sweep.case_specs(spec):
        ok = s["law"] == "hvfc" or s["sight"]["camera_elevation_deg"] > 40
        rows.append({**sweep.case_row(s), "success": str(ok), "refused": "", "error": "",
                     "pixel_error_final_px": "0.1", "force_error_final_N": "0.1",
                     "force_max_N": "8.0", "diverged": "False"})
    write_summary(spec, rows, tmp_path, [], ran=0, wall_s=0.0, engine="test")
    text = (tmp_path / "summary.md").read_text()
    assert "camera.position.0" not in text and "camera.position.2" not in text
    assert "Successful cases by camera elevation over the horizontal [deg]" in text
    assert "| 45 | 2/2 | 2/2 |" in text and "| 30 | 2/2 | 0/2 |" in text
    assert "Successful cases by min |ζ·n| over the target pixels [-]" in text
    # sin(45 deg) and sin(30 deg), the pixel 25 px beside the look-at point's
    assert "| 0.7064 | 2/2 | 2/2 |" in text and "| 0.4995 | 2/2 | 0/2 |" in text
    assert "| camera elevation over the horizontal [deg] | 30 .. 45 | 45 .. 45 |" in text
    assert "Successful cases by sensors.tau_e" in text and "| observer | 2/2 | 1/2 |" in text


# -- the pool: started first, warmed once, kept; the figures skippable ----------------------
TINY = """
base = "default"
laws = ["hvfc", "pvfc"]
vision = "project"
duration = 0.3

[set]
"metrics.start" = 0.1

[grid]
"force.f_d" = [6.0, 8.0]
"""


def worker_state(case_spec: dict) -> dict:
    """A task of the shape of run_case, run in a worker: which process ran it, and whether
    the simulator's modules were there before the case (the runner; the meshes, which only
    a run imports)."""
    return {**sweep.case_row(case_spec), "pid": os.getpid(),
            "runner": "hvfc_viewer.sim.runner" in sys.modules,
            "meshes": "hvfc_viewer.rig.meshes" in sys.modules}


@pytest.fixture(scope="module")
def warm_pool():
    with WorkerPool(1) as pool:
        yield pool


def test_the_workers_are_warmed_once_and_kept_for_every_case_and_sweep(tmp_path, warm_pool):
    specs = sweep.case_specs(load_spec(write(tmp_path, TINY)))
    rows = []
    warm_pool.run(specs, worker_state, rows.append)
    warm_pool.run(specs, worker_state, rows.append)  # a second sweep on the same pool
    pids = {r["pid"] for r in rows}
    assert len(rows) == 8 and len(pids) == 1 and os.getpid() not in pids
    assert all(r["runner"] and r["meshes"] for r in rows)  # imported before the first case
    with WorkerPool(2, warm=False) as cold:
        cold_rows = []
        cold.run(specs[:1], worker_state, cold_rows.append)
    assert not cold_rows[0]["meshes"]  # without the warm-up the first case imports them


def test_the_results_are_the_same_with_and_without_the_warm_up(tmp_path, warm_pool):
    spec = load_spec(write(tmp_path, TINY))
    warm = run_sweep(spec, tmp_path / "warm", pool=warm_pool, progress=False, figures=False)
    with WorkerPool(1, warm=False) as cold_pool:
        cold = run_sweep(spec, tmp_path / "cold", pool=cold_pool, progress=False,
                         figures=False)
    assert warm.ran == cold.ran == 4 and warm.errors == cold.errors == 0
    assert comparable(tmp_path / "warm" / "results.csv") == comparable(
        tmp_path / "cold" / "results.csv")
    direct = run_case(sweep.case_specs(spec)[3])  # and the same as a run made here
    row = comparable(tmp_path / "warm" / "results.csv")[3]
    assert row["force_error_final_N"] == str(direct["force_error_final_N"])
    assert row["pixel_error_final_px"] == str(direct["pixel_error_final_px"])


def test_figures_skipped_write_the_csv_and_the_summary_only(tmp_path, warm_pool):
    spec = load_spec(write(tmp_path, TINY))
    bare = run_sweep(spec, tmp_path / "bare", pool=warm_pool, progress=False, figures=False)
    assert bare.figures == [] and bare.ran == 4
    assert sorted(p.name for p in bare.out.iterdir()) == ["results.csv", "summary.md"]
    summary = (bare.out / "summary.md").read_text()
    assert "| hvfc |" in summary and "## Figures" not in summary
    drawn = run_sweep(spec, tmp_path / "drawn", pool=warm_pool, progress=False)
    assert {p.name for p in drawn.figures} == {"stability_map.png",
                                               "metrics_vs_force.f_d.png"}
    assert all(p.exists() for p in drawn.figures)
    assert "## Figures" in (drawn.out / "summary.md").read_text()


def test_a_pool_is_the_process_engines_and_has_its_own_worker_count(tmp_path):
    from types import SimpleNamespace

    spec = load_spec(write(tmp_path, TINY))
    pool = SimpleNamespace(workers=2)  # checked before any run
    with pytest.raises(ConfigError, match="engine ray"):
        run_sweep(spec, tmp_path / "a", engine="ray", pool=pool, progress=False)
    with pytest.raises(ConfigError, match="workers: 1, but the pool has 2"):
        run_sweep(spec, tmp_path / "b", workers=1, pool=pool, progress=False)
    with pytest.raises(ConfigError, match="workers: expected an integer >= 1, got 0"):
        WorkerPool(0)


def test_the_command_starts_the_pool_before_it_reads_the_spec(tmp_path, monkeypatch):
    """`hvfc sweep`: the workers start first, so that their imports overlap the parent's;
    --no-figures reaches run_sweep; the pool is closed after the sweep."""
    from types import SimpleNamespace

    from hvfc_viewer.study import sweep_pool, sweep_spec

    events = []

    class Pool:
        def __init__(self, workers):
            events.append(("pool", workers))
            self.workers = workers

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            events.append(("closed",))

    def fake_run_sweep(spec, out, **kw):
        events.append(("sweep", kw["figures"], kw["pool"].workers))
        return SimpleNamespace(rows=[], out=pathlib.Path(out), refused=0, errors=0)

    real_load = sweep_spec.load_spec
    monkeypatch.setattr(sweep_pool, "WorkerPool", Pool)
    monkeypatch.setattr(sweep_spec, "load_spec",
                        lambda p: events.append(("spec",)) or real_load(p))
    monkeypatch.setattr(sweep, "run_sweep", fake_run_sweep)
    spec = write(tmp_path, TINY)
    assert cli.main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "1",
                     "--no-figures"]) == 0
    assert events == [("pool", 1), ("spec",), ("sweep", False, 1), ("closed",)]
