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

from . import contact, experiments
from .figures import (
    PAPER_FORCE_BOUND_N,
    PAPER_FZ_BOUND_N,
    PAPER_PIXEL_BOUND_PX,
    PAPER_TAU_H_BOUND_NM,
    contact_figure,
)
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
    """The paper's bounds (Case 1: force-norm error <= 1.5 N, HVFC closer to the path than
    PVFC; Case 2: <= 5 px, <= 2 N, ||tau_h|| < 8 Nm) against `case1` ({law: metrics}) and
    `case2` (metrics), each said met or not by the number."""
    h, p = case1["hvfc"], case1["pvfc"]
    f_h, f_p = h["force_error_max_filtered_N"], p["force_error_max_filtered_N"]
    return [
        Bound("1", f"force-norm error max | ||F_e|| - ||F_d|| | from the first contact on, "
                   f"||F_e|| through a {FT_LOWPASS_HZ:g} Hz low-pass (raw 1 kHz in brackets; "
                   "then the wiping alone, from metrics.start)",
              f"<= {PAPER_FORCE_BOUND_N:g} N, both laws",
              f"HVFC {f_h:.2f} N ({h['force_error_max_N']:.2f} N), "
              f"PVFC {f_p:.2f} N ({p['force_error_max_N']:.2f} N); wiping: HVFC "
              f"{h.get('force_error_max_filtered_from_metrics_start_N', float('nan')):.2f} N "
              f"({h.get('force_error_max_from_metrics_start_N', float('nan')):.2f} N), PVFC "
              f"{p.get('force_error_max_filtered_from_metrics_start_N', float('nan')):.2f} N "
              f"({p.get('force_error_max_from_metrics_start_N', float('nan')):.2f} N)",
              max(f_h, f_p) <= PAPER_FORCE_BOUND_N),
        Bound("1", "HVFC's path closer to the ellipse than PVFC's (RMS pixel error)",
              "HVFC < PVFC", f"HVFC {h['pixel_error_rms_px']:.1f} px, "
                             f"PVFC {p['pixel_error_rms_px']:.1f} px",
              h["pixel_error_rms_px"] < p["pixel_error_rms_px"]),
        Bound("2", "pixel deviation during the drag, u and v each",
              f"<= {PAPER_PIXEL_BOUND_PX:g} px",
              f"u {case2['u_error_max_px']:.2f} px, v {case2['v_error_max_px']:.2f} px",
              max(case2["u_error_max_px"], case2["v_error_max_px"]) <= PAPER_PIXEL_BOUND_PX),
        Bound("2", "force deviation during the drag, |F_z - F_zd|",
              f"<= {PAPER_FZ_BOUND_N:g} N", f"{case2['F_z_error_max_N']:.3f} N",
              case2["F_z_error_max_N"] <= PAPER_FZ_BOUND_N),
        Bound("2", "interaction torque ||tau_h|| during the drag (the scripted hand's size)",
              f"< {PAPER_TAU_H_BOUND_NM:g} Nm", f"{case2['tau_h_max_Nm']:.2f} Nm",
              case2["tau_h_max_Nm"] < PAPER_TAU_H_BOUND_NM),
    ]


def cell(text: str) -> str:
    """`text` for a Markdown table cell (its pipes escaped: ||F_e|| stays one cell)."""
    return str(text).replace("|", "\\|")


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
CASE2_KEYS = ["pixel_error_max_px", "u_error_max_px", "v_error_max_px", "force_error_max_N",
              "F_z_error_max_N", "tau_h_max_Nm", "joint_displacement_max_deg",
              "joint_displacement_final_deg", "contact_fraction", "pixel_error_final_px",
              "diverged", "real_time_factor"]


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


def run_all(out: str | pathlib.Path, vision: str = "render", duration: float | None = None,
            study: bool = True, study_duration: float = 15.0,
            speeds=contact.DRAG_SPEEDS, variants=contact.VARIANTS) -> AllResult:
    """Both experiments (each shortened to `duration` if given), the contact study and the
    Case 1 run on the rig before its fix (unless `study` is False), and OUT/report.md."""
    from .progress import StageBar

    out = pathlib.Path(out)
    stages = StageBar(["Case 1", "Case 2",
                       *(["the contact study", "Case 1 before its fix"] if study else []),
                       "the report"], "hvfc experiment all")
    stages.next()
    c1 = experiments.run_case1(out / "case1", duration, vision)
    stages.next()
    c2 = experiments.run_case2(out / "case2", duration, vision)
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
    report = write_report(out, c1, c2, st, before, rows, vision)
    stages.close()
    return AllResult(c1, c2, st, before, rows, report)


def write_report(out: pathlib.Path, c1, c2, study, before, rows: list[Bound], vision: str
                 ) -> pathlib.Path:
    """OUT/report.md: the bounds table, both experiments' figures and metrics, and the cause
    of Case 1's contact losses with its numbers."""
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
        "",
        "## Case 2: a hand drags link 5 away and back (the paper's Fig. 5)", "",
        f"The shipped `case2_push` scenario with F_d = {c2.scenario.force.f_d:g} N along -z and "
        f"its push replaced by a scripted hand: a pull on panda_link{hand.link} of "
        f"{hand.force} N times sin(2 pi (t - {hand.start:g}) / {hand.stop - hand.start:g}) "
        f"from {hand.start:g} to {hand.stop:g} s (it rises, reverses and ends at zero, so "
        "the link goes away and comes back), sized so that its peak ||tau_h|| stays below the "
        "paper's 8 Nm. Errors over the hand's window.", "",
        f"![Case 2]({rel(c2.figure)})", "",
        _metrics_table({"HVFC": c2.metrics}, CASE2_KEYS), "",
    ]
    if study is not None:
        text += _study_section(out, c1, study, before, rel, h)
    path = out / "report.md"
    path.write_text("\n".join(text) + "\n")
    return path


def _study_section(out, c1, study, before, rel, h) -> list[str]:
    sc = study.scene
    agree, decided = speed_explains_losses(study.variants)
    lines = [
        "## Why Case 1 loses contact while it wipes", "",
        f"With HVFC the contact opens for single ticks {h['contact_losses_hz']:.0f} times a "
        f"second ({100 * (1 - h['contact_fraction']):.1f} % of the ticks from "
        f"{c1.scenario.metrics_start:g} s on); each time the wrist reads ||F_e|| = 0, so the raw "
        f"force error reaches f_d = {c1.scenario.force.f_d:g} N.", "",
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
