"""The package as a user installs it: built into a wheel, installed (not editable) into a
fresh venv, run from a folder that is not the checkout, with site-packages read-only (a
system install: numba then caches its compiled kernels in the user's cache folder)."""

import concurrent.futures
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

import pytest
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = {"default", "case1_ellipse", "case2_push", "free_space"}


def _read_only(site_packages: pathlib.Path, cmd: list[str]) -> list[str]:
    """`cmd` with site-packages read-only: a read-only bind mount in a private mount
    namespace as root (root ignores permission bits), the write bits removed otherwise."""
    if os.geteuid() == 0:
        if shutil.which("unshare") is None:
            pytest.skip("running as root without unshare(1): cannot make site-packages "
                        "read-only")
        sp = str(site_packages)
        script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"'
        return ["unshare", "-m", "--propagation", "private", "sh", "-c", script, sp, *cmd]
    subprocess.run(["chmod", "-R", "a-w", str(site_packages / "hvfc_viewer")], check=True)
    return cmd


def _at_lowest_priority(cmd: list[str], **kwargs) -> subprocess.CompletedProcess:
    """`subprocess.run(cmd)` under `nice -n 19` (where the system has it)."""
    prefix = ["nice", "-n", "19"] if shutil.which("nice") else []
    return subprocess.run([*prefix, *cmd], **kwargs)


def install_and_run(work: pathlib.Path, background: bool = False) -> dict:
    """Build the wheel and the sdist into `work`, install the wheel into a fresh venv there,
    and run `hvfc` from a folder that is not the checkout, site-packages read-only: what
    each step gave, for the test to judge (a step that fails ends it early). `background`:
    each step at the lowest CPU priority (`nice`), so that the tests running beside it
    (a robot's 1 kHz loop among them) keep the cores they need."""
    run = _at_lowest_priority if background else subprocess.run
    out: dict = {}
    dist = work / "dist"
    out["build"] = run([sys.executable, "-m", "build", "--outdir", str(dist), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    if out["build"].returncode != 0:
        return out
    out["wheels"], out["sdists"] = list(dist.glob("hvfc_viewer-*.whl")), list(
        dist.glob("hvfc_viewer-*.tar.gz"))
    venv = work / "venv"
    run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    out["pip"] = run([str(venv / "bin" / "pip"), "install", "-q", str(out["wheels"][0])],
                     capture_output=True, text=True, timeout=1200)
    if out["pip"].returncode != 0:
        return out
    site = out["site"] = next((venv / "lib").glob("python3*/site-packages"))
    elsewhere = work / "elsewhere"
    home = out["home"] = work / "home"
    elsewhere.mkdir()
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env.update(HOME=str(home), HVFC_CACHE_DIR=str(home / "hvfc"))
    hvfc = str(venv / "bin" / "hvfc")
    out["pycache_nbi"] = list((site / "hvfc_viewer" / "control").glob("__pycache__/*.nbi"))
    for name, args in (("run", ("run", "default", "--vision", "project", "--duration", "1")),
                       ("scenarios", ("scenarios",)), ("version", ("--version",))):
        out[name] = run(_read_only(site, [hvfc, *args]), cwd=elsewhere, env=env,
                        capture_output=True, text=True, timeout=600)
    return out


# The build, install and first run take about 1.5 minutes, nearly all of it in subprocesses
# (numba compiling the kernels from scratch): conftest.py starts them when the session's
# tests are collected, beside the other tests, if this one is among them.
_background: dict = {}


def start_in_background() -> None:
    if not _background:
        work = pathlib.Path(tempfile.mkdtemp(prefix="hvfc-wheel-"))
        pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hvfc-wheel")
        _background.update(work=work, pool=pool,
                           future=pool.submit(install_and_run, work, background=True))


def finish_background() -> None:
    """Wait for the background install (if it was started) and remove its folder."""
    if _background:
        _background["pool"].shutdown(wait=True)
        shutil.rmtree(_background["work"], ignore_errors=True)
        _background.clear()


@pytest.mark.slow
def test_the_wheel_installs_and_runs_from_any_folder(tmp_path):
    out = (_background["future"].result(timeout=3000) if _background
           else install_and_run(tmp_path))
    build = out["build"]
    assert build.returncode == 0, build.stderr[-3000:]
    log = build.stdout + build.stderr
    assert "Deprecat" not in log and "BuildBackendWarning" not in log, log[-3000:]
    assert out["wheels"] and out["sdists"]
    assert out["pip"].returncode == 0, out["pip"].stderr[-3000:]
    site = out["site"]
    assert (site / "hvfc_viewer" / "assets" / "scene.xml").is_file()
    assert not out["pycache_nbi"]  # (the wheel ships no compiled kernels)

    r = out["run"]
    assert r.returncode == 0, r.stderr[-3000:]
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    assert metrics["steps"] == 1000 and metrics["vision"] == "project"
    assert not metrics["diverged"]

    r = out["scenarios"]
    assert r.returncode == 0, r.stderr
    names = {line.split()[0] for line in r.stdout.splitlines() if line.strip()}
    assert names == SHIPPED

    r = out["version"]
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert r.returncode == 0 and r.stdout.strip() == f"hvfc {version}"

    # numba could not write next to the installed kernels: it cached them user-wide
    assert list((out["home"] / ".cache" / "numba").rglob("kernels.*.nbi"))
    assert not list((site / "hvfc_viewer").rglob("*.nbi"))
