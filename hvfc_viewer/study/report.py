"""`hvfc experiment all`: both experiments, the contact study, and OUT/report.md with the
figures and a table of the paper's bounds beside ours.

OUT/case1, OUT/case2 are `experiments.run_case1` / `run_case2`'s folders; OUT/contact holds
the contact study (`contact.run_contact_study`: contact.json, contact.png) and Case 1 again
on the rig before its fix (OUT/contact/case1_dampratio_1).
"""

from __future__ import annotations

import json
import pathlib
from dataclasses import asdict, dataclass

import numpy as np

from . import contact, experiments, signals
from .figures import (
    PAPER_FORCE_BOUND_N,
    PAPER_FZ_BOUND_N,
    PAPER_MUCH_CLOSER,
    PAPER_PIXEL_BOUND_PX,
    PAPER_TAU_H_BOUND_NM,
    contact_figure,
)
from .map_report import cell
from .signals import FT_LOWPASS_HZ


@dataclass(frozen=True)
class Bound:
    """One of the paper's claims beside our figure."""

    case: str
    claim: str
    paper: str
    ours: str
    met: bool


def bounds(case1: dict, case2: dict) -> list[Bound]:
    """The paper's bounds (Case 1: HVFC's path much closer to the ellipse than PVFC's, both
    within 1.5 N, from the first contact and over the wiping; Case 2: <= 5 px, <= 2 N from
    the settled values during the push, ||tau_h|| < 8 Nm) against `case1` ({law: metrics})
    and `case2` (metrics), each said met or not by the number."""
    h, p = case1["hvfc"], case1["pvfc"]
    f_h, f_p = h["force_error_max_filtered_N"], p["force_error_max_filtered_N"]
    w_h = h.get("force_error_max_filtered_from_metrics_start_N", float("nan"))
    w_p = p.get("force_error_max_filtered_from_metrics_start_N", float("nan"))
    ratio = h["pixel_error_rms_px"] / p["pixel_error_rms_px"]
    return [
        Bound("1", f"force-norm error max | ||F_e|| - ||F_d|| | from the first contact on "
                   f"(the touch-down included), ||F_e|| through a {FT_LOWPASS_HZ:g} Hz "
                   "low-pass (raw 1 kHz in brackets)",
              f"<= {PAPER_FORCE_BOUND_N:g} N, both laws",
              f"HVFC {f_h:.2f} N ({h['force_error_max_N']:.2f} N), "
              f"PVFC {f_p:.2f} N ({p['force_error_max_N']:.2f} N)",
              max(f_h, f_p) <= PAPER_FORCE_BOUND_N),
        Bound("1", "... over the wiping alone (from metrics.start, 5 s), low-passed (raw)",
              f"<= {PAPER_FORCE_BOUND_N:g} N, both laws",
              f"HVFC {w_h:.2f} N ({h.get('force_error_max_from_metrics_start_N', 0):.2f} N), "
              f"PVFC {w_p:.2f} N ({p.get('force_error_max_from_metrics_start_N', 0):.2f} N)",
              max(w_h, w_p) <= PAPER_FORCE_BOUND_N),
        Bound("1", f"HVFC's path \"much closer\" to the ellipse than PVFC's: its RMS pixel "
                   f"error at most {PAPER_MUCH_CLOSER:g} x PVFC's",
              f"HVFC <= {PAPER_MUCH_CLOSER:g} x PVFC",
              f"HVFC {h['pixel_error_rms_px']:.1f} px, PVFC {p['pixel_error_rms_px']:.1f} px "
              f"(ratio {ratio:.3f}; {100 * (1 - ratio):.1f} % closer)",
              ratio <= PAPER_MUCH_CLOSER),
        Bound("2", "pixel deviation from the settled values during the push, u and v each",
              f"<= {PAPER_PIXEL_BOUND_PX:g} px",
              f"u {case2['u_deviation_max_px']:.3f} px, v {case2['v_deviation_max_px']:.3f} px",
              max(case2["u_deviation_max_px"], case2["v_deviation_max_px"])
              <= PAPER_PIXEL_BOUND_PX),
        Bound("2", "force deviation from the settled F_z during the push",
              f"<= {PAPER_FZ_BOUND_N:g} N", f"{case2['F_z_deviation_max_N']:.3f} N",
              case2["F_z_deviation_max_N"] <= PAPER_FZ_BOUND_N),
        Bound("2", "interaction torque ||tau_h|| during the push (the scripted hand's size)",
              f"< {PAPER_TAU_H_BOUND_NM:g} Nm", f"{case2['tau_h_max_Nm']:.2f} Nm",
              case2["tau_h_max_Nm"] < PAPER_TAU_H_BOUND_NM),
    ]


def bounds_markdown(rows: list[Bound]) -> str:
    lines = ["| case | the paper's claim | paper | ours | met |", "|---|---|---|---|---|"]
    lines += [f"| {b.case} | {cell(b.claim)} | {cell(b.paper)} | {cell(b.ours)} | "
              f"{'yes' if b.met else 'no'} |" for b in rows]
    return "\n".join(lines)


def _metrics_table(columns: dict[str, dict], keys: list[str]) -> str:
    lines = ["| metric | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for k in keys:
        cells = []
        for m in columns.values():
            v = m.get(k)
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append(f"| `{k}` | " + " | ".join(cell(c) for c in cells) + " |")
    return "\n".join(lines)


CASE1_KEYS = ["pixel_error_rms_px", "pixel_error_max_px", "force_error_max_N",
              "force_error_max_at_s", "force_error_max_filtered_N",
              "force_error_max_filtered_at_s", "force_error_max_from_metrics_start_N",
              "force_error_max_filtered_from_metrics_start_N", "impact_force_max_N",
              "force_error_final_N", "contact_fraction", "contact_losses_hz",
              "first_contact_t", "tau_max_ratio", "diverged", "real_time_factor"]
CASE2_KEYS = ["settled_at_s", "push_window_s", "u_deviation_max_px", "v_deviation_max_px",
              "F_z_deviation_max_N", "settled_u_error_px", "settled_v_error_px",
              "settled_F_z_error_N", "pixel_error_max_px", "u_error_max_px", "v_error_max_px",
              "force_error_max_N", "F_z_error_max_N", "tau_h_max_Nm",
              "joint_displacement_max_deg", "joint_displacement_final_deg", "contact_fraction",
              "pixel_error_final_px", "diverged", "real_time_factor"]
LINK_NEAR_S = 0.35  # [s] "around the largest error": this long either side of it


def link_touch_at_max(log: dict, start: float) -> dict:
    """Over the ticks from `start` [s]: the largest raw force-norm error, when, and the share
    of the ticks within LINK_NEAR_S of it, and of all of them, where another part of the
    robot touches the world (the log's `link_contact`)."""
    t = log["t"]
    sel = t >= start
    e = signals.force_norm_error(log)
    i = int(np.argmax(np.where(sel, e, -np.inf)))
    near = sel & (np.abs(t - t[i]) <= LINK_NEAR_S)
    touch = np.asarray(log["link_contact"]).ravel() > 0.5
    return {"error_N": float(e[i]), "at_s": float(t[i]),
            "near": float(np.mean(touch[near])), "all": float(np.mean(touch[sel]))}


def _drag_table(drags: list[dict]) -> str:
    lines = ["| solimp d | sliding speed [cm/s] | still penetration [um] | lift [um] | "
             "predicted lift [um] | contact [%] | losses [1/s] | v_crit [cm/s] |",
             "|---|---|---|---|---|---|---|---|"]
    for d in drags:
        lines.append(f"| {d['impedance']:g} | {100 * d['sliding_speed_m_s']:.2f} | "
                     f"{d['penetration_still_um']:.0f} | {d['lift_um']:.0f} | "
                     f"{d['predicted_lift_um']:.0f} | {100 * d['contact_fraction']:.2f} | "
                     f"{d['contact_losses_per_s']:.1f} | {100 * d['critical_speed_m_s']:.1f} |")
    return "\n".join(lines)


def _variant_table(rows: list[dict]) -> str:
    lines = ["| change (one at a time) | tests | contact [%] | losses [1/s] | "
             "v_t median [cm/s] | v_crit [cm/s] | force error max raw / low-passed [N] | "
             "force error RMS [N] | hand touching [%] | pixel RMS [px] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {cell(r['label'])} | {r['side']} | {100 * r['contact_fraction']:.2f} | "
                     f"{r['contact_losses_per_s']:.1f} | "
                     f"{100 * r['sliding_speed_median_m_s']:.2f} | "
                     f"{100 * r['critical_speed_m_s']:.1f} | {r['force_error_max_N']:.2f} / "
                     f"{r['force_error_max_filtered_N']:.2f} | {r['force_error_rms_N']:.2f} | "
                     f"{100 * r['other_contact_fraction']:.2f} | "
                     f"{r['pixel_error_rms_px']:.1f} |")
    return "\n".join(lines)


def speed_explains_losses(rows: list[dict], margin: float = 0.1) -> tuple[int, int]:
    """(agreeing, decided): among the variants whose median sliding speed is clearly above
    or below v_crit (by `margin`), how many lose contact (> 1/s) exactly when above."""
    agree = decided = 0
    for r in rows:
        ratio = r["sliding_speed_median_m_s"] / r["critical_speed_m_s"]
        if abs(ratio - 1.0) < margin:
            continue
        decided += 1
        agree += (ratio > 1.0) == (r["contact_losses_per_s"] > 1.0)
    return agree, decided


@dataclass
class AllResult:
    case1: experiments.Case1Result
    case2: experiments.Case2Result
    study: contact.ContactStudy | None
    before: experiments.Case1Result | None  # Case 1 on the rig before its fix
    bounds: list[Bound]
    report: pathlib.Path
    case1_map: object = None  # case1_map.MapResult, or None when not run


def run_all(out: str | pathlib.Path, vision: str = "render", duration: float | None = None,
            study: bool = True, study_duration: float = 15.0,
            speeds=contact.DRAG_SPEEDS, variants=contact.VARIANTS, case1_map: bool = True,
            map_paths=None) -> AllResult:
    """Both experiments (each shortened to `duration` if given), the contact study and the
    Case 1 run on the rig before its fix (unless `study` is False), the Case 1 map (unless
    `case1_map` is False; `map_paths`: its spec files, `case1_map.run_map`), and
    OUT/report.md."""
    from . import map_report as cmap
    from .progress import StageBar

    out = pathlib.Path(out)
    stages = StageBar(["Case 1", "Case 2", *(["the Case 1 map"] if case1_map else []),
                       *(["the contact study", "Case 1 before its fix"] if study else []),
                       "the report"], "hvfc experiment all")
    stages.next()
    c1 = experiments.run_case1(out / "case1", duration, vision)
    stages.next()
    c2 = experiments.run_case2(out / "case2", duration, vision)
    if case1_map:
        stages.next()
    the_map = (cmap.run_map(out / "case1_map", duration, paths=map_paths) if case1_map
               else None)
    st = before = None
    if study:
        stages.next()
        st = contact.run_contact_study(speeds, variants=variants, duration=study_duration)
        (out / "contact").mkdir(parents=True, exist_ok=True)
        (out / "contact" / "contact.json").write_text(json.dumps(asdict(st), indent=2) + "\n")
        contact_figure(out / "contact" / "contact.png", st)
        stages.next()
        before = experiments.run_case1(out / "contact" / "case1_dampratio_1", duration, vision,
                                    damping_ratio=contact.RIG_BEFORE["surface.damping_ratio"])
    stages.next()
    rows = bounds(c1.metrics, c2.metrics)
    report = write_report(out, c1, c2, st, before, rows, vision, the_map)
    stages.close()
    return AllResult(c1, c2, st, before, rows, report, the_map)


def _num(v, fmt=".2f") -> str:
    return "?" if v is None else format(v, fmt)


def _link_touch_lines(c1) -> list[str]:
    """Where Case 1's raw force error peaks over the wiping, and a link touching then."""
    start = c1.scenario.metrics_start
    parts = []
    for law, r in c1.runs.items():
        k = link_touch_at_max(r.log, start)
        parts.append(f"{law.upper()}: {k['error_N']:.2f} N at {k['at_s']:.2f} s, a link "
                     f"touching the surface on {100 * k['near']:.0f} % of the ticks within "
                     f"{LINK_NEAR_S:g} s of it ({100 * k['all']:.1f} % of the wiping's)")
    return ["The raw force error's largest burst over the wiping comes while another part "
            "of the robot (the hand's edge, a link) touches the surface, which the wrist "
            "sensor does not see and panels (b)-(d) shade: " + "; ".join(parts) + "."]


def write_report(out: pathlib.Path, c1, c2, study, before, rows: list[Bound], vision: str,
                 the_map=None) -> pathlib.Path:
    """OUT/report.md: the bounds table, both experiments' figures and metrics, where the
    Case 1 claim holds on the map (`the_map`: a case1_map.MapResult), and the cause of
    Case 1's contact losses with its numbers."""
    from .map_text import map_section

    rel = lambda p: pathlib.Path(p).relative_to(out).as_posix()  # noqa: E731
    h = c1.metrics["hvfc"]
    hand = c2.scenario.disturbances[0]
    text = [
        "# The paper's experiments on the simulated rig", "",
        f"Made by `hvfc experiment all --out {out} --vision {vision}` (the paper's "
        f"gains; Case 1 {c1.scenario.duration:g} s, Case 2 {c2.scenario.duration:g} s "
        "simulated; each run's log is in its folder).", "",
        "## The paper's bounds beside ours", "",
        bounds_markdown(rows), "",
        f"The paper's 1.5 N is read off its Fig. 4(b), the output of a wrist F/T sensor; we "
        f"compare it with ||F_e|| through a {FT_LOWPASS_HZ:g} Hz low-pass (2nd-order "
        "Butterworth per axis, as an F/T driver filters) and give the raw 1 kHz figure "
        "beside it. Both count every tick from the first contact on (the touch-down "
        "included); `metrics.json` says when each maximum occurs.", "",
        "## Case 1: the ellipse with friction (the paper's Fig. 4)", "",
        f"![Case 1]({rel(c1.figure)})", "",
        _metrics_table({"HVFC": c1.metrics["hvfc"], "PVFC": c1.metrics["pvfc"]}, CASE1_KEYS),
        "", *_link_touch_lines(c1), "",
        "## Case 2: a hand drags link 5 away and back (the paper's Fig. 5)", "",
        f"The shipped `case2_push` scenario with F_d = {c2.scenario.force.f_d:g} N along -z and "
        f"its push replaced by a scripted hand: a pull on panda_link{hand.link} of "
        f"{hand.force} N times sin(2 pi (t - {hand.start:g}) / {hand.stop - hand.start:g}) "
        f"from {hand.start:g} to {hand.stop:g} s (it rises, reverses and ends at zero, so "
        "the link goes away and comes back), sized so that its peak ||tau_h|| stays below the "
        "paper's 8 Nm.", "",
        f"The hand starts after the regulation has settled: the pixel error below "
        f"{experiments.SETTLED_PX:g} px and ||F_e|| within {experiments.SETTLED_N:g} N of f_d "
        f"from {_num(c2.metrics.get('settled_at_s'))} s on"
        + (f" (the hand was moved from {c2.metrics['push_moved_from_s']:g} s, before the "
           "settling)" if c2.metrics.get("push_moved_from_s") is not None else "")
        + ". What the push does is measured from the settled values, the means over the "
        f"{experiments.SETTLED_WINDOW_S:g} s before it (u {c2.metrics['settled_u_error_px']:+.3f} "
        f"px, v {c2.metrics['settled_v_error_px']:+.3f} px, F_z "
        f"{c2.metrics['settled_F_z_error_N']:+.4f} N from the desired values), over the "
        "hand's window; the figure marks the settling, the settled values' window and the "
        "hand's. (Before, the hand came at 4 s, and the deviations of about 1 px it was "
        "credited with were the start-up error still decaying.)", "",
        f"![Case 2]({rel(c2.figure)})", "",
        _metrics_table({"HVFC": c2.metrics}, CASE2_KEYS), "",
    ]
    if the_map is not None:
        text += map_section(the_map, rel)
    if study is not None:
        text += _study_section(out, c1, study, before, rel, h)
    path = out / "report.md"
    path.write_text("\n".join(text) + "\n")
    return path


def _study_section(out, c1, study, before, rel, h) -> list[str]:
    sc = study.scene
    agree, decided = speed_explains_losses(study.variants)
    lines = ["## Why Case 1 lost contact while it wiped", ""]
    ref = next((v for v in study.variants if v["side"] == "reference"), None)
    if ref is not None:
        lines += [
            f"On the rig as it was (the contact's dampratio 1), with HVFC the contact opened "
            f"for single ticks {ref['contact_losses_per_s']:.0f} times a second "
            f"({100 * (1 - ref['contact_fraction']):.1f} % of the ticks from "
            f"{c1.scenario.metrics_start:g} s on); each time the wrist read ||F_e|| = 0, so the "
            f"raw force error reached f_d = {c1.scenario.force.f_d:g} N. "
            + (f"On the rig as shipped it opens {h['contact_losses_hz']:.1f} times a second "
               f"({100 * (1 - h['contact_fraction']):.2f} % of those ticks)."
               if h["contact_losses_hz"] > 0 else
               "On the rig as shipped it does not open at all while it wipes."), ""]
    lines += [
        "**It is the rig: MuJoCo's soft frictional contact, not the law.** While it slides, "
        "MuJoCo's contact lifts the tip out of the surface by about mu (b/k) v_t, where "
        "b/k = 2 timeconst dampratio^2 comes from the contact's solref (MuJoCo drops "
        "complementarity: force and velocity along the normal may both be positive, "
        "Computation, 'Physical realism and soft contacts'). Once the lift reaches the "
        "penetration that carries f_d, f_d / K, the contact opens; that is above "
        "v_crit = f_d sqrt(1 - d) / (2 mu dampratio sqrt(K m_eff)) (d: solimp's "
        f"impedance). Here d = {sc['impedance']:g}, timeconst = {sc['timeconst_s']:.4f} s, "
        f"m_eff = {sc['effective_mass_kg']:.2f} kg, so the lift is "
        f"{1000 * sc['lift_per_speed_s']:.1f} um per mm/s of sliding and "
        f"v_crit = {100 * sc['critical_speed_m_s']:.1f} cm/s; Case 1's tool slides at "
        f"{100 * study.variants[0]['sliding_speed_median_m_s']:.1f} cm/s (median).", "",
        "The rig alone (no vision, no HVFC: a Cartesian controller presses f_d and drags the "
        "tip at a set speed, `contact.drag`):", "",
        _drag_table(study.drags), "",
        "Case 1 with HVFC, one change at a time (`contact.VARIANTS`; project vision, "
        "the force error over the wiping, t >= 5 s):", "",
        _variant_table(study.variants), "",
        f"In {agree} of the {decided} runs whose tool speed is clearly above or below its "
        "v_crit, the contact is lost exactly when it is above. Neither the law (PVFC, F_d "
        "fixed instead of Remark 2's measured direction, more damping at the same speed) "
        "nor the F/T bandwidth, the Panda's joint friction, MuJoCo's noslip, impratio, "
        "cone or a 5x smaller time step removes the losses; what does is what raises v_crit "
        "above the tool's speed (less friction, a larger f_d, a softer surface, a lower "
        "impedance) or lowers the speed.", "",
        f"![Contact study]({rel(out / 'contact' / 'contact.png')})", "",
    ]
    if before is not None:
        bh, bp = before.metrics["hvfc"], before.metrics["pvfc"]
        sh, sp = c1.metrics["hvfc"], c1.metrics["pvfc"]  # as shipped
        lines += [
            f"**The fix, applied in the rig:** the contact's solref dampratio "
            f"{contact.SHIPPED_DAMPRATIO:g} (`surface.damping_ratio`, was 1; the stiffness "
            f"stays 5000 N/m), which puts v_crit at ~10 cm/s. Case 1 as shipped: contact "
            f"{100 * sh['contact_fraction']:.2f} % (HVFC) and "
            f"{100 * sp['contact_fraction']:.2f} % (PVFC) of the ticks, "
            f"{sh['contact_losses_hz']:.1f} and {sp['contact_losses_hz']:.1f} losses a "
            f"second; on the rig before: {100 * bh['contact_fraction']:.2f} % and "
            f"{100 * bp['contact_fraction']:.2f} %, {bh['contact_losses_hz']:.1f} and "
            f"{bp['contact_losses_hz']:.1f} losses a second, a raw force error of "
            f"{bh['force_error_max_N']:.2f} N. As shipped, the largest raw error, "
            f"{sh['force_error_max_N']:.2f} N at {sh['force_error_max_at_s']:.2f} s (HVFC), is "
            f"the touch-down's, before the wiping starts; over the wiping alone (from "
            f"{c1.scenario.metrics_start:g} s) it is "
            f"{sh['force_error_max_from_metrics_start_N']:.2f} N raw, "
            f"{sh['force_error_max_filtered_from_metrics_start_N']:.2f} N low-passed (HVFC), "
            f"{sp['force_error_max_from_metrics_start_N']:.2f} / "
            f"{sp['force_error_max_filtered_from_metrics_start_N']:.2f} N (PVFC), against "
            f"the paper's {PAPER_FORCE_BOUND_N:g} N.", "",
            f"![Case 1 on the rig before the fix]({rel(before.figure)})", "",
        ]
    return lines
