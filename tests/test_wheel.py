"""The package as a user installs it: built into a wheel, installed (not editable) into a
fresh venv, run from a folder that is not the checkout, with site-packages read-only (a
system install: numba then caches its compiled kernels in the user's cache folder)."""

import json
import os
import pathlib
import shutil
import subprocess
import sys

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


@pytest.mark.slow
def test_the_wheel_installs_and_runs_from_any_folder(tmp_path):
    dist = tmp_path / "dist"
    build = subprocess.run([sys.executable, "-m", "build", "--outdir", str(dist), str(ROOT)],
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    log = build.stdout + build.stderr
    assert "Deprecat" not in log and "BuildBackendWarning" not in log, log[-3000:]
    wheel = next(dist.glob("hvfc_viewer-*.whl"))
    assert next(dist.glob("hvfc_viewer-*.tar.gz"))

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    pip = subprocess.run([str(venv / "bin" / "pip"), "install", "-q", str(wheel)],
                         capture_output=True, text=True, timeout=1200)
    assert pip.returncode == 0, pip.stderr[-3000:]
    site = next((venv / "lib").glob("python3*/site-packages"))
    assert (site / "hvfc_viewer" / "assets" / "scene.xml").is_file()
    assert not (site / "hvfc_viewer" / "control" / "__pycache__").exists() or not list(
        (site / "hvfc_viewer" / "control" / "__pycache__").glob("*.nbi"))

    elsewhere, home = tmp_path / "elsewhere", tmp_path / "home"
    elsewhere.mkdir()
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env.update(HOME=str(home), HVFC_CACHE_DIR=str(home / "hvfc"))
    hvfc = str(venv / "bin" / "hvfc")

    def run(*args):
        return subprocess.run(_read_only(site, [hvfc, *args]), cwd=elsewhere, env=env,
                              capture_output=True, text=True, timeout=600)

    r = run("run", "default", "--vision", "project", "--duration", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    assert metrics["steps"] == 1000 and metrics["vision"] == "project"
    assert not metrics["diverged"]

    r = run("scenarios")
    assert r.returncode == 0, r.stderr
    names = {line.split()[0] for line in r.stdout.splitlines() if line.strip()}
    assert names == SHIPPED

    r = run("--version")
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert r.returncode == 0 and r.stdout.strip() == f"hvfc {version}"

    # numba could not write next to the installed kernels: it cached them user-wide
    assert list((home / ".cache" / "numba").rglob("kernels.*.nbi"))
    assert not list((site / "hvfc_viewer").rglob("*.nbi"))
