"""Where the paper's Case 1 claim holds: Case 1 over the camera's view (`hvfc experiment
case1-map`).

The paper claims for Case 1 (Fig. 4) that HVFC's path is "much closer" to the ellipse than
PVFC's, "despite their similar force control performance with a maximum error of 1.5 N".
Where the line of sight zeta is parallel to the surface's normal n, HVFC's projected force
term k_f zeta zeta^T F~_e is PVFC's k_f F~_e along n, so the two laws nearly coincide; the
shipped Case 1 looks at its surface with |zeta . n| 0.78-0.92. The map runs Case 1 from
cameras whose elevation takes |zeta . n| from 0.98 down to 0.26 (`assets/sweeps/
case1_map.toml`, and the shipped camera: `case1_map_shipped.toml`), each with HVFC, PVFC and
the extended law, and both readings of F_d (`force.direction`): "measured" (Remark 2,
F_d = f_d F_e / ||F_e||) and "control" (Case 1's text, F_d = f_d F_c / ||F_c||), through the
sweep engine (`sweep.run_sweep`: a process pool or Ray; resumable: OUT/<spec>/results.csv).

The claim, as measured here (`claim`):

- "much closer": HVFC's RMS pixel error (from metrics.start, 5 s) <= MUCH_CLOSER (0.8) x
  PVFC's;
- "a maximum error of 1.5 N", both laws: max | ||F_e|| - ||F_d|| |, ||F_e|| through the F/T
  driver's 100 Hz low-pass (the signal of the paper's Fig. 4(b)), (a) from the first contact
  on, touch-down included, and (b) over the wiping: from `wiping_start`, the later of
  metrics.start and WIPING_AFTER_CONTACT_S after the first contact (the touch-down's
  transient is over by then on every camera of the map); and both laws in contact on at
  least CONTACT_KEPT of the ticks after the first contact (out of contact the force
  reference falls back, so the error would not measure the force control).

A reading the controller does not know yet (`reading_available`) is not run: its cases are
listed as "not yet available".
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time

import numpy as np
import tomllib

from ..errors import ConfigError
from . import signals, sweep
from .figures import PAPER_FORCE_BOUND_N, PAPER_MUCH_CLOSER
from .sweep_figures import num, was_run
from .sweep_spec import SWEEPS_DIR, SweepSpec, spec_from_raw

MAP_SPECS = ("case1_map", "case1_map_shipped")  # assets/sweeps/: the cameras, the shipped one
READING_KEY = "force.direction"
READINGS = ("measured", "control")
LAWS = ("hvfc", "pvfc", "extended")
MUCH_CLOSER = PAPER_MUCH_CLOSER  # "much closer": HVFC's RMS at most this times PVFC's
WIPING_AFTER_CONTACT_S = 3.0  # [s] the touch-down's transient is over this long after it
CONTACT_KEPT = 0.995  # the force half needs both laws in contact on this share of the ticks
# after the first contact (a run that lifts off has ||F_d|| reset, its error no measure)
EXTENDED_GOALS = {"rms_px": 3.0, "force_N": 1.5, "contact": CONTACT_KEPT, "zeta_dot_n": 0.3}


def reading_available(reading: str) -> bool:
    """Whether the scenario loader admits `force.direction = reading`."""
    from ..sim.scenario import scenario_from_dict

    try:
        scenario_from_dict({"force": {"direction": reading}})
    except ConfigError:
        return False
    return True


def map_specs(duration: float | None = None, paths=None
              ) -> tuple[list[SweepSpec], list[str]]:
    """The map's specs (`paths`: spec files; default MAP_SPECS), each without the readings
    the controller does not know yet, and those readings. `duration` [s] shortens every
    run (it must outlast metrics.start)."""
    missing = [r for r in READINGS if not reading_available(r)]
    specs = []
    for path in paths or [SWEEPS_DIR / f"{name}.toml" for name in MAP_SPECS]:
        path = pathlib.Path(path)
        raw = tomllib.loads(path.read_text())
        raw["grid"][READING_KEY] = [r for r in raw["grid"][READING_KEY] if r not in missing]
        if duration is not None:
            raw["duration"] = float(duration)
        specs.append(spec_from_raw(raw, path))
    return specs, missing


def wiping_start(log: dict, metrics_start: float) -> float:
    """[s] the wiping's start: the later of metrics.start and WIPING_AFTER_CONTACT_S after
    the first contact (metrics.start when it never touches)."""
    i = signals.first_contact_index(log)
    if i is None:
        return float(metrics_start)
    return max(float(metrics_start), float(log["t"][i]) + WIPING_AFTER_CONTACT_S)


def map_metrics(log: dict, metrics_start: float) -> dict:
    """What the map adds to `hvfc run`'s metrics, from the run's log: the force-norm error
    over the wiping (raw and low-passed), when the largest from the first contact occurs,
    the contact after the first contact, and another part of the robot touching the
    world (`link_contact`) over the wiping."""
    t = log["t"]
    start = wiping_start(log, metrics_start)
    wiping = t >= start
    after = signals.after_first_contact(log)
    raw = signals.force_norm_error(log)
    out = {"wiping_start_s": start,
           "force_error_max_at_s": float(t[int(np.argmax(np.where(after, raw, -np.inf)))]),
           "contact_fraction_after_first_contact": float(np.mean(log["contact"][after]))}
    for filtered, tag in ((False, ""), (True, "_filtered")):
        e = raw if not filtered else signals.force_norm_error(log, filtered=True)
        out[f"force_error_max_wiping{tag}_N"] = (float(np.max(e[wiping])) if wiping.any()
                                                 else math.nan)
    out["link_contact_fraction_wiping"] = (float(np.mean(log["link_contact"][wiping]))
                                           if wiping.any() else math.nan)
    return out


BIAS_STRIDE = 20  # ticks between the samples of `damping_bias`


def damping_bias(log: dict, robot, K_v, k_f: float, start: float) -> dict:
    """The force error that the damping's push along the line of sight predicts over the
    wiping (from `start` [s]): along zeta the law balances k_f zeta^T F~_e = -zeta^T K_v dx
    (the vision and K_I terms have no component along zeta), and with F~_e along F_e that is
    ||F_e|| - f_d = -zeta^T K_v dx / (k_f zeta^T F_e/||F_e||). Its correlation with the
    measured ||F_e|| - ||F_d||, both largest magnitudes, and the smallest
    zeta^T F_e/||F_e||, on every BIAS_STRIDE-th tick in contact."""
    t = log["t"]
    F = log["F_e_true"]
    norm = np.linalg.norm(F, axis=1)
    idx = np.flatnonzero((t >= start) & (log["contact"] > 0.5) & (norm > 1e-6))[::BIAS_STRIDE]
    if len(idx) < 3:
        return {}
    K_v = np.broadcast_to(np.asarray(K_v, float), (3,))
    pred, cos = np.empty(len(idx)), np.empty(len(idx))
    for j, i in enumerate(idx):
        dx = robot.terms(log["q"][i], log["dq"][i]).J @ log["dq"][i]
        z = log["zeta"][i]
        cos[j] = float(z @ F[i]) / norm[i]
        pred[j] = -float(z @ (K_v * dx)) / (k_f * cos[j])
    meas = norm[idx] - np.linalg.norm(log["F_d"][idx], axis=1)
    return {"damping_bias_corr": float(np.corrcoef(pred, meas)[0, 1]),
            "damping_bias_max_N": float(np.max(np.abs(pred))),
            "damping_bias_measured_max_N": float(np.max(np.abs(meas))),
            "zeta_dot_force_min_wiping": float(np.min(np.abs(cos)))}


def run_map_case(case_spec: dict) -> dict:
    """One (case, law) of the map, headless: `sweep.run_case`'s row plus `map_metrics`
    (the run's log is read in the worker, never written)."""
    return sweep.case_result(case_spec, _map_run)


def _map_run(case_spec: dict) -> dict:
    """The run's metrics, its map metrics and the damping's bias along zeta."""
    from ..sim.loop import Loop
    from ..sim.runner import compute_metrics
    from ..sim.scenario import scenario_from_dict

    sc = scenario_from_dict(case_spec["doc"])
    loop = Loop.from_scenario(sc, vision=case_spec["vision"], law=case_spec["law"])
    try:
        t_ticks = time.perf_counter()
        for _ in range(int(round(sc.duration / loop.dt))):
            loop.tick()
        metrics = compute_metrics(loop, time.perf_counter() - t_ticks)
        log = loop.log.arrays()
    finally:
        loop.plant.close()
    metrics.update(map_metrics(log, sc.metrics_start))
    gains = loop.gains
    metrics.update(damping_bias(log, loop.robot, gains.K_v, gains.k_f,
                                metrics["wiping_start_s"]))
    return metrics


# -- the map ------------------------------------------------------------------------------
@dataclasses.dataclass
class Camera:
    """One camera of the map, with one reading of F_d: each law's row (None: not run)."""

    spec: str  # the sweep spec's name
    position: tuple[float, float, float]
    elevation_deg: float
    zeta_dot_n_min: float  # over the ellipse's pixels, from the scene (sight.py)
    zeta_dot_n_max: float
    reading: str
    status: str  # "run", "refused" (the rig's reason in `reason`), "not yet available"
    reason: str = ""
    rows: dict = dataclasses.field(default_factory=dict)  # law -> results.csv row
    distance_m: float = math.nan  # [m] from the camera to its look-at point

    @property
    def label(self) -> str:
        return f"{self.elevation_deg:.1f} deg ({self.spec})"


def collect(specs: list[SweepSpec], rows_by_spec: dict[str, list[dict]],
            missing: list[str]) -> list[Camera]:
    """The map's cameras, one per (spec, camera, reading), in the specs' order; a reading
    in `missing` gives the same cameras with the status "not yet available"."""
    from ..sim.scenario import scenario_from_dict
    from .sight import sight

    cams: list[Camera] = []
    for spec in specs:
        name = spec.path.stem
        rows = rows_by_spec.get(name, [])
        for case in spec.cases:
            reading = case.doc["force"]["direction"]
            sc = scenario_from_dict(case.doc)
            view = sight(sc)
            mine = {r["law"]: r for r in rows if r["case_id"] == case.case_id}
            status = "refused" if case.refused else "run"
            cfg = sc.scene.camera
            cam = Camera(name, tuple(float(x) for x in cfg.position),
                         view["camera_elevation_deg"], view["zeta_dot_n_min_scene"],
                         view["zeta_dot_n_max_scene"], reading, status, case.refused or "",
                         mine, float(np.linalg.norm(np.subtract(cfg.position, cfg.look_at))))
            cams.append(cam)
            if reading == READINGS[0]:
                cams += [dataclasses.replace(cam, reading=m, status="not yet available",
                                             reason="", rows={}) for m in missing]
    return cams


def claim(cam: Camera) -> dict:
    """The paper's claim at one camera (module docstring): each half and both, from the
    first contact and over the wiping; None where a law's run is missing or raised."""
    h, p = cam.rows.get("hvfc"), cam.rows.get("pvfc")
    if cam.status != "run" or not (h and p and was_run(h) and was_run(p)):
        return {}
    ratio = num(h, "pixel_error_rms_px") / num(p, "pixel_error_rms_px")
    first = max(num(h, "force_error_max_filtered_N"), num(p, "force_error_max_filtered_N"))
    wiping = max(num(h, "force_error_max_wiping_filtered_N"),
                 num(p, "force_error_max_wiping_filtered_N"))
    kept = min(num(h, "contact_fraction_after_first_contact"),
               num(p, "contact_fraction_after_first_contact")) >= CONTACT_KEPT
    closer = ratio <= MUCH_CLOSER
    first_ok = kept and first <= PAPER_FORCE_BOUND_N
    wiping_ok = kept and wiping <= PAPER_FORCE_BOUND_N
    return {"rms_ratio": ratio, "closer": closer, "contact_kept": kept,
            "force_first_N": first, "force_first_ok": first_ok,
            "force_wiping_N": wiping, "force_wiping_ok": wiping_ok,
            "holds_first": closer and first_ok, "holds_wiping": closer and wiping_ok}


def extended_goals(cam: Camera) -> dict:
    """The extended law's goals at one camera (RMS <= 3 px, raw force-norm error <= 1.5 N
    from the first contact, contact >= 99.5 % of the ticks after it), where they apply
    (|zeta . n| >= 0.3 over the ellipse); {} where it was not run."""
    x = cam.rows.get("extended")
    if cam.status != "run" or not (x and was_run(x)):
        return {}
    g = EXTENDED_GOALS
    rms, force = num(x, "pixel_error_rms_px"), num(x, "force_error_max_N")
    contact = num(x, "contact_fraction_after_first_contact")
    return {"applies": cam.zeta_dot_n_min >= g["zeta_dot_n"], "rms_px": rms,
            "rms_ok": rms <= g["rms_px"], "force_N": force, "force_ok": force <= g["force_N"],
            "force_wiping_N": num(x, "force_error_max_wiping_N"), "contact": contact,
            "contact_ok": contact >= g["contact"],
            "met": rms <= g["rms_px"] and force <= g["force_N"] and contact >= g["contact"]}


@dataclasses.dataclass
class MapResult:
    cameras: list[Camera]
    missing: list[str]  # readings not yet available
    figure: pathlib.Path | None
    out: pathlib.Path
    wall_s: float


def run_map_sweeps(out: str | pathlib.Path, duration: float | None = None, workers: int = 2,
                   engine: str = "process", address: str | None = None,
                   progress: bool = True, paths=None) -> MapResult:
    """Run the map's sweeps (`paths`: spec files, default MAP_SPECS) into OUT/<spec>/
    (resuming what is there); `map_report.run_map` writes the map of them."""
    out = pathlib.Path(out)
    specs, missing = map_specs(duration, paths)
    t0 = time.perf_counter()
    rows = {}
    for spec in specs:
        res = sweep.run_sweep(spec, out / spec.path.stem, workers=workers, engine=engine,
                              address=address, resume=True, progress=progress,
                              run=run_map_case)
        rows[spec.path.stem] = res.rows
    cams = collect(specs, rows, missing)
    return MapResult(cams, missing, None, out, time.perf_counter() - t0)
