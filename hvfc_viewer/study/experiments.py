"""The paper's two experiments as commands: Case 1 (its Fig. 4) and Case 2 (its Fig. 5).

Each runs `hvfc run` (`sim.runner.run`) on the paper's gains, keeps each run's log (log.npz,
log.csv, metrics.json) in a folder of its own, and writes OUT/metrics.json and a figure.

**Case 1** (`run_case1`): the shipped `case1_ellipse` scenario: p_d follows the paper's
image ellipse (0.5 rad/s through p1 and p2, minor half-axis 50 px) on a plane of unknown
slope with friction mu = 0.3, F_d = 8 N along the measured force (Remark 2), the camera at
30 fps. HVFC and PVFC run on the same scene and gains. OUT/metrics.json is
{"hvfc": {...}, "pvfc": {...}}, each the `hvfc run` metrics, among them
`force_error_max_N`, max | ||F_e|| - ||F_d|| | over every tick from the first contact on (the
norms the paper's Fig. 4(b) compares; F_d as the law got it, which after the touch-down ramp
is f_d), and `force_error_max_filtered_N`, the same with ||F_e|| through an F/T driver's
100 Hz low-pass, the signal the paper's 1.5 N is compared with; plus (`case1_metrics`):

- `force_error_max_at_s`, `force_error_max_filtered_at_s`: when each maximum occurs;
- `force_error_max_from_metrics_start_N` and its low-passed twin: the same over the wiping
  alone, from `metrics.start`;
- `contact_fraction_after_first_contact`.

**Case 2** (`run_case2`): the shipped `case2_push` scenario (a horizontal surface, p_d held)
with F_d = 8 N along -z (the paper considers F_z alone) and its push replaced by the hand of
`CASE2_HAND`, from 7 to 10 s: a pull on link 5 that rises, reverses and ends (profile
"sine": +13 N along world y a quarter of the window in, -13 N at three quarters, zero at
its end), so link 5 is dragged away and back; its peak ||tau_h|| is ~7.5 Nm, below the
paper's 8 Nm. The hand acts on what the regulation holds once it has settled: the pixel
error below SETTLED_PX and ||F_e|| within SETTLED_N of f_d (`settled_at`). Its start comes
after the settling measured on the paper's gains; if a run has not settled by then, the
hand is moved to just after the settling measured on a run without it
(`hand_after_settling`), and the metrics say so (`push_moved_from_s`).

OUT/metrics.json holds the `hvfc run` metrics with the error and torque keys taken over
the push window [start, stop) (`pixel_error_max_px`, `pixel_error_rms_px` against p_d,
`force_error_max_N`, `tau_h_max_Nm`, `contact_fraction`), plus what the push does: the
deviations from the settled values (their means over the SETTLED_WINDOW_S before the
push), `u_deviation_max_px`, `v_deviation_max_px`, `F_z_deviation_max_N`
(F_z = -F_e . z, the push on the surface) over the window, the settled values themselves
and their errors from u_d, v_d and F_zd = 8 N; `u_error_max_px`, `v_error_max_px`,
`F_z_error_max_N` against the desired values over the window; `settled_at_s`;
`joint_displacement_max_deg` (the largest |q_i(t) - q_i(start)| over the window) and
`joint_displacement_final_deg` (at the end of the run).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from dataclasses import dataclass

import numpy as np

from ..rig.plant import Plant
from ..sim.runner import run as run_scenario
from ..sim.scenario import Disturbance, Scenario, load_scenario
from . import signals
from .signals import SETTLED_WINDOW_S
from .snapshots import Snapshots, View, camera_frame

CASE1_SCENARIO = "case1_ellipse"
CASE2_SCENARIO = "case2_push"
CASE1_LAWS = ("hvfc", "pvfc")
# The hand: from 7 s, after the regulation has settled (from 5.4 s with the paper's gains,
# measured: `settled_at`); the shipped scenario's own push comes at 4 s, on its start-up.
CASE2_HAND = Disturbance(link=5, force=(0.0, 13.0, 0.0), start=7.0, stop=10.0, profile="sine")
CASE2_AFTER_S = 3.0  # [s] the run goes on this long after the hand lets go
SETTLED_PX = 0.5  # [px] the regulation has settled: the pixel error below this ...
SETTLED_N = 0.1  # [N] ... and ||F_e|| within this of f_d
SETTLING_RUN_S = 30.0  # [s] the run without the hand that measures the settling
CASE2_FORCE_DIRECTION = (0.0, 0.0, -1.0)  # F_d = f_d (0, 0, -1): the tool pushes down
VISION_MODES = ("render", "project")
SNAPSHOT_VIEW = View(lookat=(0.42, 0.14, 0.42), distance=1.0, azimuth=180.0, elevation=-70.0)


@dataclass
class LawRun:
    """One law's run: its log's arrays (log.npz), the metrics, and where its files are."""

    law: str
    log: dict
    metrics: dict
    folder: pathlib.Path


@dataclass
class Case1Result:
    runs: dict[str, LawRun]  # law -> run
    metrics: dict  # what OUT/metrics.json holds
    frame: np.ndarray  # the camera image the figure draws the paths over
    figure: pathlib.Path
    scenario: Scenario


@dataclass
class Case2Result:
    run: LawRun
    metrics: dict
    snapshots: list[tuple[str, float, np.ndarray]]  # (label, t [s], RGB image)
    figure: pathlib.Path
    scenario: Scenario


def load_log(folder: pathlib.Path) -> dict:
    """The arrays of a run's log.npz (meta parsed from its JSON)."""
    with np.load(pathlib.Path(folder) / "log.npz") as z:
        log = {k: z[k] for k in z.files if k != "meta"}
        log["meta"] = json.loads(str(z["meta"]))
    return log


def _with_duration(scenario: Scenario, duration: float | None) -> Scenario:
    if duration is None:
        return scenario
    if not duration > 0:
        raise ValueError(f"duration: must be > 0 s, got {duration!r}")
    return dataclasses.replace(scenario, duration=float(duration))


def _check_vision(vision: str) -> None:
    if vision not in VISION_MODES:
        raise ValueError(f"vision: expected one of {VISION_MODES}, got {vision!r}")


def case1_scenario(duration: float | None = None,
                   damping_ratio: float | None = None) -> Scenario:
    """The shipped Case 1 scenario (optionally shortened; it must outlast metrics.start),
    optionally with another contact dampratio (the rig before its fix: 1)."""
    sc = _with_duration(load_scenario(CASE1_SCENARIO), duration)
    if damping_ratio is not None:
        surface = dataclasses.replace(sc.scene.surface, damping_ratio=damping_ratio)
        sc = dataclasses.replace(sc, scene=dataclasses.replace(sc.scene, surface=surface))
    if sc.duration <= sc.metrics_start:
        raise ValueError(f"duration: case 1 must run past its metrics.start "
                         f"({sc.metrics_start:g} s), got {sc.duration:g} s")
    return sc


def case2_scenario(duration: float | None = None) -> Scenario:
    """The shipped Case 2 scenario with F_d along -z and its push replaced by the scripted
    hand (`CASE2_HAND`), run until CASE2_AFTER_S after the hand lets go (or `duration`)."""
    sc = load_scenario(CASE2_SCENARIO)
    hand = CASE2_HAND
    sc = dataclasses.replace(sc, disturbances=(hand,), duration=hand.stop + CASE2_AFTER_S,
                             force=dataclasses.replace(sc.force,
                                                       direction=CASE2_FORCE_DIRECTION))
    sc = _with_duration(sc, duration)
    if sc.duration < hand.stop:
        raise ValueError(f"duration: case 2 must last until the hand lets go "
                         f"({hand.stop:g} s; it acts from {hand.start:g} s), "
                         f"got {sc.duration:g} s")
    return sc


def settled_at(log: dict, f_d: float, until: float) -> float | None:
    """[s] the time from which, until `until` [s], the pixel error stays below SETTLED_PX
    and ||F_e|| within SETTLED_N of f_d (in contact); None if it is not settled at
    `until` (or the log ends before it)."""
    t = log["t"]
    before = t < until
    if not before.any() or t[-1] < until - 2 * float(t[1] - t[0]):
        return None
    e_px = np.linalg.norm(log["p_true"] - log["p_d"], axis=1)
    e_f = np.abs(np.linalg.norm(log["F_e"], axis=1) - f_d)
    ok = (e_px < SETTLED_PX) & (e_f < SETTLED_N) & (log["contact"] > 0.5)
    bad = np.flatnonzero(~ok[before])
    if not len(bad):
        return float(t[0])
    if bad[-1] + 1 >= np.count_nonzero(before):
        return None
    return float(t[bad[-1] + 1])


def hand_after_settling(scenario: Scenario, vision: str, out: pathlib.Path
                        ) -> tuple[Scenario, float]:
    """The scenario with its hand moved to start SETTLED_WINDOW_S after (rounded up to a
    tenth of a second) the settling measured on a SETTLING_RUN_S run without it (its log in
    `out`), the window's length and the time after it kept; and the settling time."""
    hand = scenario.disturbances[0]
    quiet = dataclasses.replace(scenario, disturbances=(),
                                duration=max(SETTLING_RUN_S, scenario.duration))
    run_scenario(quiet, vision=vision, law="hvfc", out=out)
    t_settled = settled_at(load_log(out), scenario.force.f_d, quiet.duration)
    if t_settled is None:
        raise ValueError(f"case 2: the regulation does not settle (pixel error < "
                         f"{SETTLED_PX:g} px, force within {SETTLED_N:g} N) within "
                         f"{quiet.duration:g} s; the hand would act on its start-up")
    start = math.ceil((t_settled + SETTLED_WINDOW_S) * 10.0) / 10.0
    moved = dataclasses.replace(hand, start=start, stop=start + hand.stop - hand.start)
    return dataclasses.replace(scenario, disturbances=(moved,),
                               duration=scenario.duration + start - hand.start), t_settled


def case1_metrics(run_metrics: dict, log: dict, metrics_start: float) -> dict:
    """`hvfc run`'s metrics (its force errors count from the first contact, raw and through
    the F/T driver's low-pass) plus when each maximum occurs, the same over the wiping
    alone (from `metrics.start`) and the contact after the first one (module docstring)."""
    m = dict(run_metrics)
    after = signals.after_first_contact(log)
    t = log["t"]
    wiping = t >= metrics_start
    for filtered, tag in ((False, ""), (True, "_filtered")):
        e = signals.force_norm_error(log, filtered=filtered)
        m[f"force_error_max{tag}_at_s"] = float(t[int(np.argmax(np.where(after, e, -np.inf)))])
        m[f"force_error_max{tag}_from_metrics_start_N"] = (float(np.max(e[wiping]))
                                                           if wiping.any() else None)
    m["force_lowpass_hz"] = signals.FT_LOWPASS_HZ
    m["contact_fraction_after_first_contact"] = float(np.mean(log["contact"][after]))
    return m


def push_window(scenario: Scenario) -> tuple[float, float]:
    """[s] the hand's window [start, stop)."""
    d = scenario.disturbances[0]
    return d.start, d.stop


def settled_values(log: dict, start: float) -> dict:
    """The regulation's settled values: u, v, F_z [px, N] averaged over the
    SETTLED_WINDOW_S before `start` [s] (the push's)."""
    t = log["t"]
    w = (t >= start - SETTLED_WINDOW_S) & (t < start)
    if not w.any():
        raise ValueError(f"case 2: no tick in the {SETTLED_WINDOW_S:g} s before the push at "
                         f"{start:g} s")
    return {"u": float(np.mean(log["p_true"][w, 0])), "v": float(np.mean(log["p_true"][w, 1])),
            "F_z": float(np.mean(-log["F_e"][w, 2]))}


def case2_metrics(run_metrics: dict, log: dict, window: tuple[float, float], f_zd: float,
                  f_d: float) -> dict:
    """`hvfc run`'s metrics with the error and torque keys over the push `window` [s], the
    deviations from the settled values, the per-axis errors from the desired values, when
    the regulation settled, and the joint displacement (see the module docstring)."""
    t = log["t"]
    w = (t >= window[0]) & (t < window[1])
    if not w.any():
        raise ValueError(f"case 2: the run ({t[-1]:.2f} s) ends before the push window "
                         f"{list(window)} s; give a longer duration")
    e_uv = np.abs(log["p_true"] - log["p_d"])
    e_px = np.linalg.norm(log["p_true"] - log["p_d"], axis=1)
    q_deg = np.rad2deg(log["q"])
    q_start = q_deg[np.flatnonzero(w)[0]]
    fz = -log["F_e"][:, 2]
    rest = settled_values(log, window[0])
    p_d = log["p_d"][np.flatnonzero(w)[0]]
    m = dict(run_metrics)
    m.update(
        pixel_error_max_px=float(np.max(e_px[w])),
        pixel_error_rms_px=float(np.sqrt(np.mean(e_px[w] ** 2))),
        force_error_max_N=float(np.max(np.abs(np.linalg.norm(log["F_e"][w], axis=1) - f_d))),
        tau_h_max_Nm=float(np.max(np.linalg.norm(log["tau_h"][w], axis=1))),
        contact_fraction=float(np.mean(log["contact"][w])),
        settled_at_s=settled_at(log, f_d, window[0]),
        settled_u_px=rest["u"], settled_v_px=rest["v"], settled_F_z_N=rest["F_z"],
        settled_u_error_px=rest["u"] - float(p_d[0]),
        settled_v_error_px=rest["v"] - float(p_d[1]),
        settled_F_z_error_N=rest["F_z"] - f_zd,
        u_deviation_max_px=float(np.max(np.abs(log["p_true"][w, 0] - rest["u"]))),
        v_deviation_max_px=float(np.max(np.abs(log["p_true"][w, 1] - rest["v"]))),
        F_z_deviation_max_N=float(np.max(np.abs(fz[w] - rest["F_z"]))),
        u_error_max_px=float(np.max(e_uv[w, 0])),
        v_error_max_px=float(np.max(e_uv[w, 1])),
        F_z_error_max_N=float(np.max(np.abs(fz[w] - f_zd))),
        joint_displacement_max_deg=float(np.max(np.abs(q_deg[w] - q_start))),
        joint_displacement_final_deg=float(np.max(np.abs(q_deg[-1] - q_start))),
        push_window_s=[float(window[0]), float(window[1])],
    )
    return m


def _write_json(path: pathlib.Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


def run_case1(out: str | pathlib.Path, duration: float | None = None,
              vision: str = "render", damping_ratio: float | None = None) -> Case1Result:
    """Case 1 with both laws: OUT/{hvfc,pvfc}/ (each run's log), OUT/metrics.json,
    OUT/case1.png (`damping_ratio`: see `case1_scenario`)."""
    from .figures import case1_figure

    _check_vision(vision)
    out = pathlib.Path(out)
    sc = case1_scenario(duration, damping_ratio)
    runs = {}
    for law in CASE1_LAWS:
        folder = out / law
        m = run_scenario(sc, vision=vision, law=law, out=folder)
        log = load_log(folder)
        runs[law] = LawRun(law, log, case1_metrics(m, log, sc.metrics_start), folder)
        _write_json(folder / "metrics.json", runs[law].metrics)
    metrics = {law: r.metrics for law, r in runs.items()}
    _write_json(out / "metrics.json", metrics)
    with Plant(sc.scene) as plant:  # the camera's view at the end of the HVFC run
        frame = camera_frame(plant, runs["hvfc"].log["q"][-1])
    figure = case1_figure(out / "case1.png", runs, frame, sc)
    return Case1Result(runs, metrics, frame, figure, sc)


def case2_snapshot_times(scenario: Scenario, window: tuple[float, float]
                         ) -> list[tuple[str, float]]:
    """(label, t [s]) of the snapshots: before the hand, at its hardest pull away and back
    (a quarter and three quarters of its period), and at the end of the run."""
    hand = scenario.disturbances[0]
    period = hand.stop - hand.start
    shots = [("before", window[0]), ("pulling away", hand.start + 0.25 * period),
             ("pulling back", hand.start + 0.75 * period), ("after", scenario.duration)]
    return shots


def run_case2(out: str | pathlib.Path, duration: float | None = None,
              vision: str = "render") -> Case2Result:
    """Case 2 with HVFC: OUT/hvfc/ (the run's log), OUT/metrics.json, OUT/case2.png."""
    from .figures import case2_figure

    _check_vision(vision)
    out = pathlib.Path(out)
    sc = case2_scenario(duration)
    folder = out / "hvfc"
    m = run_scenario(sc, vision=vision, law="hvfc", out=folder)
    log = load_log(folder)
    moved_from = None
    if settled_at(log, sc.force.f_d, push_window(sc)[0]) is None:  # the hand came too soon
        moved_from = push_window(sc)[0]
        sc, _ = hand_after_settling(sc, vision, out / "settling")
        m = run_scenario(sc, vision=vision, law="hvfc", out=folder)
        log = load_log(folder)
    window = push_window(sc)
    metrics = case2_metrics(m, log, window, f_zd=sc.force.f_d, f_d=sc.force.f_d)
    metrics["push_moved_from_s"] = moved_from
    _write_json(folder / "metrics.json", metrics)
    _write_json(out / "metrics.json", metrics)
    hand = sc.disturbances[0]
    shots = []
    with Plant(sc.scene) as plant:
        snap = Snapshots(plant, SNAPSHOT_VIEW)
        try:
            i0 = min(int(np.searchsorted(log["t"], window[0])), len(log["t"]) - 1)
            start = snap.body_position(log["q"][i0], hand.link_name)
            for label, t in case2_snapshot_times(sc, window):
                i = min(int(np.searchsorted(log["t"], t)), len(log["t"]) - 1)
                t = float(log["t"][i])
                active = hand.start <= t < hand.stop
                force = np.array(hand.force_at(t)) if active else np.zeros(3)
                shots.append((label, t, snap.render(log["q"][i], (hand.link_name, force),
                                                    mark=start)))
        finally:
            snap.close()
    figure = case2_figure(out / "case2.png", log, shots, sc, window, metrics)
    return Case2Result(LawRun("hvfc", log, metrics, folder), metrics, shots, figure, sc)
