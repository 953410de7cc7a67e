"""Scenario files: TOML -> frozen, validated dataclasses.

Every key is optional; the defaults are the default scene and the paper's gains. Unknown
keys, wrong types and out-of-range values raise `ConfigError` naming the key (and, for
unknown keys, listing the valid ones). Units: see `assets/scenarios/default.toml`.
"""

from __future__ import annotations

import copy
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np
import tomllib

from ..control.api import LawError
from ..control.extended import ExtendedGains
from ..control.law import F_D_RANGE, PAPER_GAINS, Gains
from ..control.laws import resolve_law
from ..control.safety import SafetyConfig
from ..errors import ConfigError
from ..paths import SCENARIOS_DIR
from ..rig.plant import DISTURBANCE_MAX_N
from ..rig.robot import Q0_DEG
from ..rig.scene import CameraConfig, SceneConfig, SurfaceConfig, number, vector
from ..rig.sensors import SensorConfig
from .faults import Occlusion, SurfaceMotion, parse_occlusions, parse_surface_motions

DISTURBANCE_PROFILES = ("constant", "sine")
DURATION_MAX_S = 3600.0  # [s] a run's longest simulated duration (its log: ~2.2 GB)


@dataclass(frozen=True)
class ForceConfig:
    f_d: float = 8.0  # [N] desired contact force magnitude
    direction: tuple[float, float, float] | str | None = None  # None: "measured" (Remark
    # 2: F_d along F_e), "control" (Case 1's text: along the last tick's F_c), or a world
    # direction
    approach_speed: float = 0.03  # [m/s] speed along zeta before contact
    ramp: float = 20.0  # [N/s] rise of the force reference after first contact
    contact_threshold: float = 1.0  # [N] ||F_e|| above which the tool counts as in contact


@dataclass(frozen=True)
class TargetConfig:
    pixel: tuple[float, float] | None = None  # fixed p_d; None: the tip's pixel at t = 0
    ellipse_p1: tuple[float, float] | None = None  # Case 1 ellipse, when both are given
    ellipse_p2: tuple[float, float] | None = None
    ellipse_omega: float = 0.5  # [rad/s]
    ellipse_minor_px: float = 50.0  # [px] minor half-axis
    start: float = 0.0  # [s] when the ellipse starts (before: its first point)

    @property
    def is_ellipse(self) -> bool:
        return self.ellipse_p1 is not None

    def _axes(self) -> tuple[float, float, float, float, float]:
        """(a_u, a_v, b_u, b_v, k): a = (p1 - p2)/2, b = (p1 + p2)/2, k = minor / |a|."""
        (u1, v1), (u2, v2) = self.ellipse_p1, self.ellipse_p2
        au, av = (u1 - u2) / 2, (v1 - v2) / 2
        return au, av, (u1 + u2) / 2, (v1 + v2) / 2, self.ellipse_minor_px / math.hypot(au, av)

    # (float arithmetic: called twice a tick, where numpy on 2-vectors cost 28 us a tick)
    def ellipse(self, t: float) -> np.ndarray:
        """The paper's Case 1 path: a = (p1 - p2)/2, b = (p1 + p2)/2."""
        au, av, bu, bv, k = self._axes()
        s = self.ellipse_omega * max(0.0, t - self.start)
        c, sn = math.cos(s), math.sin(s)
        return np.array([bu + au * c + k * av * sn, bv + av * c - k * au * sn])

    def ellipse_velocity(self, t: float) -> np.ndarray:
        """[px/s] d/dt of `ellipse` (0 before it starts)."""
        if t < self.start:
            return np.zeros(2)
        au, av, _, _, k = self._axes()
        w = self.ellipse_omega
        s = w * (t - self.start)
        c, sn = math.cos(s), math.sin(s)
        return np.array([w * (-au * sn + k * av * c), w * (-av * sn - k * au * c)])


@dataclass(frozen=True)
class Disturbance:
    """A force on a link from `start` to `stop`. `profile` "constant" holds `force`;
    "sine" scales it by sin(2 pi (t - start) / (stop - start)): one period that pulls along
    `force`, reverses and pulls back, and ends at zero (a hand that drags the link away and
    back)."""

    link: int = 5  # panda_link<k>
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N] world (the peak, for "sine")
    start: float = 4.0  # [s]
    stop: float = 7.0  # [s]
    profile: str = "constant"  # or "sine"

    @property
    def link_name(self) -> str:
        return f"panda_link{self.link}"

    def force_at(self, t: float) -> tuple[float, float, float]:
        """[N, world] the force at time t (within [start, stop))."""
        if self.profile == "sine":
            s = math.sin(2.0 * math.pi * (t - self.start) / (self.stop - self.start))
            return (self.force[0] * s, self.force[1] * s, self.force[2] * s)
        return self.force


@dataclass(frozen=True)
class DeviceConfig:
    """The real rig's sensors (read only with `--robot franka://HOST`: a MuJoCo run
    simulates its own): `[sensors] ft`, `[camera] device` and `[camera] calibration`."""

    ft: str | None = None  # "netft://HOST[:PORT]"; None: the robot's estimate O_F_ext_hat_K
    camera: int | str | None = None  # OpenCV's device index or a video; None: the virtual
    calibration: str | None = None  # camera (vision "project"); the OpenCV YAML file


@dataclass(frozen=True)
class Scenario:
    duration: float = 10.0  # [s] simulated
    scene: SceneConfig = field(default_factory=SceneConfig)
    law: str = "hvfc"
    gains: Gains = field(default_factory=Gains.make)
    q_d_deg: tuple[float, ...] | None = None  # nullspace rest posture; None: q0
    force: ForceConfig = field(default_factory=ForceConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    disturbances: tuple[Disturbance, ...] = ()
    metrics_start: float = 3.0  # [s]
    seed: int = 0
    hold_stiffness: float = 300.0  # [N/m] holds the tip's place while the marker is lost
    extended: ExtendedGains = field(default_factory=ExtendedGains)  # law = "extended"
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    mass_scale: float = 1.0  # the controller's model: link masses and inertias x this
    occlusions: tuple[Occlusion, ...] = ()
    surface_motions: tuple[SurfaceMotion, ...] = ()
    devices: DeviceConfig = field(default_factory=DeviceConfig)
    # The scenario table it was read from (a record keeps it: replay rebuilds the run)
    doc: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def q_d(self) -> np.ndarray:
        return np.deg2rad(np.array(self.q_d_deg if self.q_d_deg is not None
                                   else self.scene.q0_deg))


# -- parsing ------------------------------------------------------------------------------
_DEVICE_KEYS = {"camera": ("device", "calibration"), "sensors": ("ft",)}  # DeviceConfig's
_TABLES = {
    "robot": ("q0_deg", "joint_friction"),
    "camera": ("position", "look_at", "fovy_deg", "width", "height", "fps", "latency_frames",
               "noise_px", *_DEVICE_KEYS["camera"]),
    "surface": ("point", "rpy_deg", "size", "stiffness", "damping_ratio", "friction"),
    "controller": ("law", "K_s", "K_v", "K_I", "k_f", "B_d", "K_d", "q_d_deg", "K_hold",
                   *ExtendedGains.__dataclass_fields__),
    "force": ("f_d", "direction", "approach_speed", "ramp", "contact_threshold"),
    "target": ("pixel", "ellipse_p1", "ellipse_p2", "ellipse_omega", "ellipse_minor_px",
               "start"),
    "disturbance": ("link", "force", "start", "stop", "profile"),
    "metrics": ("start",),
    "safety": tuple(SafetyConfig.__dataclass_fields__),
    "sensors": (*SensorConfig.__dataclass_fields__, *_DEVICE_KEYS["sensors"]),
    "model": ("payload_kg", "mass_scale"),
    "occlusion": ("start", "stop"),
    "surface_motion": ("start", "stop", "velocity"),
}
_ARRAYS = ("disturbance", "occlusion", "surface_motion")  # arrays of tables: [[name]]
_TOP = ("duration", "seed")


def _check_keys(where: str, table, valid) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    for key in table:
        if key not in valid:
            raise ConfigError(f"unknown key {key!r} in {where}; valid keys: {', '.join(valid)}")
    return table


def _array_of_tables(doc: dict, name: str) -> list[dict]:
    """`[[name]]` tables (one `[name]` table is taken as one), keys checked."""
    raw = doc.get(name, [])
    if isinstance(raw, dict):
        raw = [raw]
    if not isinstance(raw, list):
        raise ConfigError(f"[[{name}]]: expected an array of tables")
    return [_check_keys(f"[[{name}]] #{i + 1}", tb, _TABLES[name]) for i, tb in enumerate(raw)]


def run_duration(key: str, value) -> float:
    """[s] a run's simulated duration, in (0, DURATION_MAX_S], or ConfigError naming `key`
    (the scenario's `duration` and the command line's --duration alike)."""
    return number(key, value, 0.0, DURATION_MAX_S, lo_open=True)


def force_set_point(key: str, value) -> float:
    """[N] a force set point f_d within F_D_RANGE (control/law.py), or ConfigError naming
    `key` and the range: the safety layer's force bound 3 f_d follows only admitted values
    (the scenario's force.f_d and the loop's setter alike)."""
    lo, hi = F_D_RANGE
    try:
        return number(key, value, lo, hi)
    except ConfigError as exc:
        raise ConfigError(f"{exc} (admissible: {lo:g} to {hi:g} N)") from None


def _law(value) -> str:
    """A built-in law's name or a user's law ("package.module:Class", control/laws.py),
    resolved here so that a law that does not load is refused when the file is read."""
    try:
        resolve_law(value)
    except LawError as exc:
        raise ConfigError(f"controller.{exc}") from None
    return value


def _devices(t: dict) -> DeviceConfig:
    """The real rig's keys, taken out of their tables (`t`'s copies) and checked."""
    from ..rig.netft import parse_netft_url

    ft = t["sensors"].pop("ft", None)
    device = t["camera"].pop("device", None)
    calibration = t["camera"].pop("calibration", None)
    if ft is not None:
        try:
            parse_netft_url(ft if isinstance(ft, str) else repr(ft))
        except ValueError as exc:
            raise ConfigError(f"sensors.ft: {exc}") from None
    if device is not None and (isinstance(device, bool) or not (
            (isinstance(device, int) and 0 <= device <= 1024)
            or (isinstance(device, str) and device.strip()))):
        raise ConfigError(f"camera.device: expected OpenCV's device index (0, 1, ...) or a "
                          f"video's path, got {device!r}")
    if (device is None) != (calibration is None):
        raise ConfigError("camera.calibration: a camera device needs its calibration and a "
                          "calibration its device: give camera.device and camera.calibration "
                          "together")
    if calibration is not None:
        if not isinstance(calibration, str):
            raise ConfigError(f"camera.calibration: expected an OpenCV YAML file's path, got "
                              f"{calibration!r}")
        from ..rig.camera_device import load_calibration

        try:
            load_calibration(calibration)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"camera.calibration: {exc}") from None
    return DeviceConfig(ft=ft, camera=device, calibration=calibration)


def scenario_from_dict(doc: dict) -> Scenario:
    """A scenario file's table as a Scenario: its keys, then each table checked in turn."""
    _check_keys("the scenario", doc, _TOP + tuple(_TABLES))
    t = {name: dict(_check_keys(f"[{name}]", doc.get(name, {}), keys))
         for name, keys in _TABLES.items() if name not in _ARRAYS}
    devices = _devices(t)
    arrays = {name: _array_of_tables(doc, name) for name in _ARRAYS}
    model = t["model"]
    scene = SceneConfig(q0_deg=t["robot"].get("q0_deg", Q0_DEG),
                        joint_friction=t["robot"].get("joint_friction", "none"),
                        surface=SurfaceConfig(**t["surface"]), camera=CameraConfig(**t["camera"]),
                        payload_kg=model.get("payload_kg", 0.0))
    law, q_d, hold, extended, gains = _controller(t["controller"])
    force = _force(t["force"])
    target = _target(t["target"], scene.camera)
    dists = tuple(_disturbance(f"disturbance[{i}]", dd)
                  for i, dd in enumerate(arrays["disturbance"]))
    safety = SafetyConfig(**t["safety"])
    safety.check_set_point(force.f_d)
    return Scenario(
        duration=run_duration("duration", doc.get("duration", 10.0)),
        scene=scene, law=law, gains=gains,
        q_d_deg=vector("controller.q_d_deg", q_d, 7) if q_d is not None else None,
        force=force, target=target, disturbances=dists,
        metrics_start=number("metrics.start", t["metrics"].get("start", 3.0), 0.0),
        seed=number("seed", doc.get("seed", 0), 0, 2**31, integer=True),
        hold_stiffness=hold, extended=extended, safety=safety, sensors=SensorConfig(**t["sensors"]),
        mass_scale=number("model.mass_scale", model.get("mass_scale", 1.0), 0.5, 2.0),
        occlusions=parse_occlusions(arrays["occlusion"]),
        surface_motions=parse_surface_motions(arrays["surface_motion"]),
        devices=devices, doc=copy.deepcopy(doc))


def _controller(c: dict) -> tuple[str, list | None, float, ExtendedGains, Gains]:
    """[controller] (its keys popped from `c`): law, q_d_deg (checked later), K_hold, gains."""
    law = _law(c.pop("law", "hvfc"))
    q_d = c.pop("q_d_deg", None)
    hold = number("controller.K_hold", c.pop("K_hold", 300.0), 0.0, 5000.0, lo_open=True)
    extended = ExtendedGains(**{k: c.pop(k) for k in ExtendedGains.__dataclass_fields__
                                if k in c})
    return law, q_d, hold, extended, Gains.make(**{k: c.get(k, PAPER_GAINS[k])
                                                   for k in PAPER_GAINS})


def _force(f: dict) -> ForceConfig:
    """[force]; a direction vector is made a unit vector."""
    direction = f.get("direction", "measured")
    if isinstance(direction, str):
        if direction not in ("measured", "control"):
            raise ConfigError(f"force.direction: expected \"measured\", \"control\" or "
                              f"[x, y, z], got {direction!r}")
        direction = None if direction == "measured" else direction
    else:
        d = np.array(vector("force.direction", direction, 3))
        if np.linalg.norm(d) < 1e-9:
            raise ConfigError("force.direction: must not be the zero vector")
        d /= np.abs(d).max()  # (first: the norm of [1e200, 1e200, 0] overflows)
        direction = tuple(float(x) for x in d / np.linalg.norm(d))
    return ForceConfig(
        f_d=force_set_point("force.f_d", f.get("f_d", 8.0)), direction=direction,
        approach_speed=number("force.approach_speed", f.get("approach_speed", 0.03), 0.0, 1.0,
                              lo_open=True),
        ramp=number("force.ramp", f.get("ramp", 20.0), 0.0, 1e5, lo_open=True),
        contact_threshold=number("force.contact_threshold", f.get("contact_threshold", 1.0),
                                 0.0, 50.0, lo_open=True))


def _target(g: dict, cam: CameraConfig) -> TargetConfig:
    """[target]: a pixel or an ellipse (p1 and p2), its pixels inside `cam`'s image."""
    p1, p2 = g.get("ellipse_p1"), g.get("ellipse_p2")
    if (p1 is None) != (p2 is None):
        raise ConfigError("target: give both ellipse_p1 and ellipse_p2, or neither")
    if p1 is not None and "pixel" in g:
        raise ConfigError("target: give either pixel or the ellipse, not both")
    if p1 is not None and np.allclose(p1, p2):
        raise ConfigError("target.ellipse_p2: must differ from ellipse_p1")
    target = TargetConfig(
        pixel=vector("target.pixel", g["pixel"], 2) if "pixel" in g else None,
        ellipse_p1=vector("target.ellipse_p1", p1, 2) if p1 is not None else None,
        ellipse_p2=vector("target.ellipse_p2", p2, 2) if p2 is not None else None,
        ellipse_omega=number("target.ellipse_omega", g.get("ellipse_omega", 0.5), -10, 10),
        ellipse_minor_px=number("target.ellipse_minor_px", g.get("ellipse_minor_px", 50.0),
                                0.0, 5000.0),
        start=number("target.start", g.get("start", 0.0), 0.0))
    for name in ("pixel", "ellipse_p1", "ellipse_p2"):
        px = getattr(target, name)
        if px is not None and not (0 <= px[0] <= cam.width - 1 and 0 <= px[1] <= cam.height - 1):
            raise ConfigError(f"target.{name}: {list(px)} is outside the "
                              f"{cam.width}x{cam.height} image")
    return target


def _disturbance(where: str, dd: dict) -> Disturbance:
    """One [[disturbance]] table (`where`: its name in a message): a push on a link."""
    start = number(f"{where}.start", dd.get("start", 4.0), 0.0)
    stop = number(f"{where}.stop", dd.get("stop", 7.0), 0.0)
    if stop <= start:
        raise ConfigError(f"{where}.stop: must be after start ({start}), got {stop}")
    profile = dd.get("profile", "constant")
    if profile not in DISTURBANCE_PROFILES:
        raise ConfigError(f"{where}.profile: expected one of {DISTURBANCE_PROFILES}, "
                          f"got {profile!r}")
    force_ = vector(f"{where}.force", dd.get("force", (0.0, 0.0, 0.0)), 3)
    if math.hypot(*force_) > DISTURBANCE_MAX_N:
        raise ConfigError(f"{where}.force: at most {DISTURBANCE_MAX_N:g} N (a person's "
                          f"push), got {math.hypot(*force_):.4g} N")
    return Disturbance(link=number(f"{where}.link", dd.get("link", 5), 1, 7, integer=True),
                       force=force_, start=start, stop=stop, profile=profile)


def shipped_scenarios() -> dict[str, tuple[pathlib.Path, str]]:
    """The scenarios shipped with the package: name -> (file, one-line description, the
    file's first comment line)."""
    out = {}
    for f in sorted(SCENARIOS_DIR.glob("*.toml")):
        first = next((line.lstrip("#").strip() for line in f.read_text().splitlines()
                      if line.startswith("#")), "")
        out[f.stem] = (f, first)
    return out


def resolve_scenario(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """The scenario file a command names: a path to a TOML file, or a shipped scenario's
    name (`default`, `case1_ellipse`, ...). Neither: ConfigError listing the names."""
    path = pathlib.Path(name_or_path)
    if path.is_file():
        return path
    shipped = shipped_scenarios()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)][0]
    raise ConfigError(f"scenario {str(name_or_path)!r} is neither a file nor a shipped "
                      f"scenario; shipped: {', '.join(shipped)}")


def load_scenario(name_or_path: str | pathlib.Path) -> Scenario:
    """Read and validate a scenario file, given by path or by shipped name."""
    path = resolve_scenario(name_or_path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read scenario {path}: {exc.strerror}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return scenario_from_dict(doc)
    except TypeError as exc:  # e.g. a table where a value belongs
        raise ConfigError(f"{path}: {exc}") from None
