"""franka-sim for tests and benchmarks: a server speaking libfranka's network protocol over
MuJoCo physics (Menagerie's Panda), run from its own venv as a separate process.

franka-sim pins numpy==1.26.4 and mujoco<3.3, so it cannot share the project's venv; its
venv is made from the package index on first use (`python3 -m venv DIR && DIR/bin/pip
install franka-sim==1.1.7`), at $HVFC_FRANKA_SIM_VENV or `<repo>/.franka-sim-venv`.
Offline it needs a local model: the shared folder's Menagerie MJCF, found at $HVFC_SHARED
or beside the checkout (`../shared`), as `third_party/menagerie_franka_emika_panda`.

libfranka always connects to TCP port 1337 (pylibfranka's Robot takes no port), so several
servers run side by side on different loopback addresses (127.0.0.1, 127.0.0.2, ...).
The server is bound to the address given, which must be a loopback one; its motion-limit
checks are on (a command the robot would refuse aborts the motion with the robot's
reflex), its communication-constraint check off (a shared machine loses cycles).
"""

from __future__ import annotations

import fcntl
import ipaddress
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
FRANKA_SIM_VERSION = "1.1.7"
FCI_PORT = 1337  # libfranka's command port, fixed on the client side
MJCF_RELATIVE = pathlib.Path("third_party", "menagerie_franka_emika_panda", "panda.xml")

_SERVER_CODE = """
import logging, sys
logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                    format="%(asctime)s %(name)s %(levelname)s %(message)s")
from franka_sim import FrankaSimServer
server = FrankaSimServer(host=sys.argv[1], enable_gripper=False, enforce_motion_limits=True,
                         enforce_comm_constraints=False)
try:
    server.start()
finally:
    server.stop()
"""
_READY_LINES = ("Server ready for new client connection", "Starting MuJoCo simulation loop")


class FrankaSimUnavailableError(RuntimeError):
    """franka-sim's venv could not be made (no package index, no Python venv module...)."""


def venv_dir() -> pathlib.Path:
    env = os.environ.get("HVFC_FRANKA_SIM_VENV")
    return pathlib.Path(env) if env else REPO / ".franka-sim-venv"


def shared_dir() -> pathlib.Path:
    env = os.environ.get("HVFC_SHARED")
    return pathlib.Path(env) if env else REPO.parent / "shared"


def panda_mjcf() -> pathlib.Path:
    """Menagerie's Panda MJCF (franka-sim's model offline); FileNotFoundError naming where
    it was looked for and how to point elsewhere."""
    path = shared_dir() / MJCF_RELATIVE
    if not path.is_file():
        raise FileNotFoundError(f"franka-sim's model {path} is missing: set HVFC_SHARED to the "
                                f"folder holding {MJCF_RELATIVE}")
    return path


def _venv_python(directory: pathlib.Path) -> pathlib.Path:
    return directory / "bin" / "python"


def _has_franka_sim(python: pathlib.Path) -> bool:
    if not python.is_file():
        return False
    probe = subprocess.run([str(python), "-c", "import franka_sim, mujoco"],
                           capture_output=True, timeout=120)
    return probe.returncode == 0


def ensure_venv(directory: pathlib.Path | None = None, timeout: float = 900.0) -> pathlib.Path:
    """The Python of franka-sim's venv, made first if it is missing or broken; raises
    FrankaSimUnavailableError with pip's last lines if it cannot be made."""
    directory = pathlib.Path(directory or venv_dir())
    python = _venv_python(directory)
    if _has_franka_sim(python):
        return python
    directory.parent.mkdir(parents=True, exist_ok=True)
    with open(directory.parent / f"{directory.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # (pytest-xdist: one worker makes it, the others wait)
        return _make_venv(directory, python, timeout)


def _make_venv(directory: pathlib.Path, python: pathlib.Path, timeout: float) -> pathlib.Path:
    if _has_franka_sim(python):  # made by another process meanwhile
        return python
    # The project's interpreter may itself live in a venv: the new one is made from the
    # base interpreter, so that it does not nest.
    steps = [[str(python), "-m", "pip", "install", "-q", f"franka-sim=={FRANKA_SIM_VERSION}"]]
    if not python.is_file():
        base = getattr(sys, "_base_executable", sys.executable)
        steps.insert(0, [base, "-m", "venv", str(directory)])
    for step in steps:
        try:
            done = subprocess.run(step, capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise FrankaSimUnavailableError(f"{' '.join(step)} failed: {exc}") from exc
        if done.returncode != 0:
            tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-8:])
            raise FrankaSimUnavailableError(f"{' '.join(step)} exited {done.returncode}:\n{tail}")
    if not _has_franka_sim(python):
        raise FrankaSimUnavailableError(f"{python} cannot import franka_sim after installing it")
    return python


def free_loopback_host(first: int = 11, last: int = 60) -> str:
    """A loopback address 127.0.0.N whose FCI port nobody listens on (each test module's
    server on its own address, so that they never meet another franka-sim). Under
    pytest-xdist each worker looks in a slice of its own, so that two workers never
    take the same address between the probe and their server's bind."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
    width = (last - first + 1) // max(workers, 1)
    first, last = first + worker * width, first + (worker + 1) * width - 1
    for n in range(first, last + 1):
        host = f"127.0.0.{n}"
        with socket.socket() as probe:
            try:
                probe.bind((host, FCI_PORT))
            except OSError:
                continue
        return host
    raise RuntimeError(f"port {FCI_PORT} is taken on every address 127.0.0.{first}-{last}")


class FrankaSimProcess:
    """One franka-sim server in a subprocess, bound to a loopback `host`; a context
    manager. `start()` returns once it accepts clients and steps its physics."""

    def __init__(self, host: str = "127.0.0.1", python: pathlib.Path | None = None) -> None:
        if not ipaddress.ip_address(host).is_loopback:
            raise ValueError(f"franka-sim is run on loopback addresses only, not {host!r}")
        self.host = host
        self.python = pathlib.Path(python) if python else ensure_venv()
        self.process: subprocess.Popen | None = None
        self._log = tempfile.NamedTemporaryFile(prefix="franka-sim-", suffix=".log",
                                                delete=False)

    @property
    def log(self) -> str:
        return pathlib.Path(self._log.name).read_text(errors="replace")

    def start(self, timeout: float = 60.0) -> FrankaSimProcess:
        env = dict(os.environ, FR3_MJCF=str(panda_mjcf()))
        self.process = subprocess.Popen([str(self.python), "-c", _SERVER_CODE, self.host],
                                        stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                        start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            log = self.log
            if all(line in log for line in _READY_LINES):
                return self
            if self.process.poll() is not None:
                raise RuntimeError(f"franka-sim on {self.host} exited "
                                   f"{self.process.returncode}:\n{log[-2000:]}")
            time.sleep(0.1)
        self.kill()
        raise TimeoutError(f"franka-sim on {self.host} not ready after {timeout} s:\n"
                           f"{self.log[-2000:]}")

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL: the server vanishes mid-run, as a robot whose cable is pulled."""
        if self.alive():
            self.process.send_signal(signal.SIGKILL)
            self.process.wait(timeout=10)

    def stop(self, timeout: float = 10.0) -> None:
        if self.alive():
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        self._log.close()

    def __enter__(self) -> FrankaSimProcess:
        return self.start() if self.process is None else self

    def __exit__(self, *exc) -> None:
        self.stop()
        pathlib.Path(self._log.name).unlink(missing_ok=True)


def franka_sim_python() -> pathlib.Path:
    """franka-sim's venv's python for a test: made if need be; without pylibfranka or
    franka-sim a skip saying why, under CI=true a failure (CI installs both)."""
    import pytest
    from conftest import IN_CI, require_extra

    require_extra("pylibfranka", "franka")
    try:
        return ensure_venv()
    except FrankaSimUnavailableError as exc:
        if IN_CI:
            pytest.fail(f"CI=true but franka-sim cannot be installed: {exc}")
        pytest.skip(f"franka-sim cannot be installed here: {exc}")
