import os

os.environ.setdefault("MUJOCO_GL", "egl")

import importlib  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from hvfc_viewer.rig.plant import Plant  # noqa: E402
from hvfc_viewer.rig.robot import PandaModel  # noqa: E402


@pytest.fixture(scope="session")
def robot() -> PandaModel:
    return PandaModel()


@pytest.fixture(scope="module")
def plant():
    with Plant() as p:
        yield p


def press(plant: Plant, robot: PandaModel, force: float, seconds: float,
          direction: np.ndarray | None = None, damping: float = 3.0) -> None:
    """Gravity and Coriolis compensation, joint damping, and a constant Cartesian push
    `force` [N] at the tool tip along `direction` (default: into the surface)."""
    n = plant.scene.surface.normal if direction is None else -np.asarray(direction, float)
    for _ in range(int(round(seconds / plant.dt))):
        t = robot.terms(plant.data.qpos, plant.data.qvel)
        tau = t.C @ plant.data.qvel + t.g + t.J.T @ (-force * n) - damping * plant.data.qvel
        plant.step(tau)


# The machine's slowness: how much longer than on a quiet machine a fixed piece of work
# takes now (other work shares the 2 cores). Every timeout of the tests is in seconds of a
# quiet machine and is multiplied by it (`scaled`, `wait_until`); no test asserts a speed.
SLOWNESS_ENV = "HVFC_TEST_SLOWNESS"  # set it to a number to force the factor
# [s] the workload's CPU time on this machine (2 cores, thread_time): 0.094-0.10 s most
# often, 0.064-0.12 with others at work; the wall time it takes now, over this, is the
# factor (about 1 on a quiet machine: its wall time is its CPU time).
WORKLOAD_QUIET_S = 0.10
SLOWNESS_MAX = 10.0  # a machine slower than this is broken, not busy: timeouts stop growing
_slowness: list[float] = []  # the largest factor measured this session


def _workload() -> int:
    """A fixed piece of single-threaded work: a Python loop and numpy sorts."""
    total = 0
    for i in range(400_000):
        total += i * i % 7
    x = np.random.default_rng(0).random(200_000)
    for _ in range(10):
        np.sort(x)
    return total


def measure_slowness() -> float:
    """Wall time of the workload now (the median of 3 runs) over its quiet time, in
    [1, SLOWNESS_MAX]; also kept as the session's factor when larger than it."""
    forced = os.environ.get(SLOWNESS_ENV)
    if forced:
        try:
            factor = float(forced)
        except ValueError:
            raise ValueError(f"{SLOWNESS_ENV}: expected a number, got {forced!r}") from None
    else:
        walls = []
        for _ in range(3):
            t0 = time.perf_counter()
            _workload()
            walls.append(time.perf_counter() - t0)
        factor = sorted(walls)[1] / WORKLOAD_QUIET_S
    factor = min(max(factor, 1.0), SLOWNESS_MAX)
    _slowness[:] = [max(_slowness + [factor])]
    return factor


def slowness() -> float:
    """The session's slowness factor (>= 1), measured at its first use."""
    return _slowness[0] if _slowness else measure_slowness()


def scaled(seconds: float) -> float:
    """`seconds` on a quiet machine, as seconds on this one now."""
    return seconds * slowness()


def pytest_collection_finish(session):
    """The wheel's build, install and first run (tests/test_wheel.py), about 1.5 minutes in
    subprocesses, start now, beside the other tests, when its test is selected."""
    if any(getattr(item, "module", None) is not None
           and item.module.__name__ == "test_wheel" for item in session.items):
        import test_wheel

        test_wheel.start_in_background()


def pytest_sessionfinish(session, exitstatus):
    import sys

    wheel = sys.modules.get("test_wheel")
    if wheel is not None:
        wheel.finish_background()


def pytest_report_header(config):
    return f"machine slowness: x{slowness():.2f} (every test timeout is multiplied by it)"


def wait_until(predicate, timeout=10.0, what="condition"):
    """Poll `predicate` until it returns something true, and return that; TimeoutError
    naming `what` after `timeout` s of a quiet machine (`scaled`). When that runs out the
    machine's slowness is measured again, and the wait goes on if it has grown."""
    t0 = time.monotonic()
    deadline = t0 + scaled(timeout)
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            measure_slowness()  # (the session's factor: the largest measured)
            deadline = t0 + scaled(timeout)
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {time.monotonic() - t0:.1f} s waiting "
                                   f"for {what} ({timeout} s on a quiet machine, "
                                   f"slowness x{slowness():.2f})")
        time.sleep(0.02)


IN_CI = os.environ.get("CI", "").lower() == "true"


def require_extra(module: str, extra: str):
    """Import `module` (an optional extra's package) or skip, saying how to install it;
    under CI=true a missing extra fails instead (CI installs every extra)."""
    try:
        return importlib.import_module(module)
    except ImportError:
        if IN_CI:
            pytest.fail(f"CI=true but {module} (the [{extra}] extra) is not installed")
        pytest.skip(f"{module} (the [{extra}] extra) is not installed: "
                    f"pip install -e '.[{extra}]'")
