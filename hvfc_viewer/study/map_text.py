"""The Case 1 map in words: report.md's section (`map_section`), from the measured map
(`case1_map.MapResult`): where the paper's claim holds, where not and why, with the runs
that show it, and where the extended law stands.
"""

from __future__ import annotations

from . import case1_map as cm
from .figures import PAPER_FORCE_BOUND_N
from .map_report import LAW_STYLE, SHIPPED, map_table
from .sweep_figures import num, was_run


def _where(cams) -> str:
    """'10, 12 and 15 deg (|zeta . n| 0.33-0.41)' for a list of cameras."""
    if not cams:
        return "no camera"
    cams = sorted(cams, key=lambda c: c.zeta_dot_n_min)
    names = [f"{c.elevation_deg:.1f}" + (" (shipped)" if c.spec == SHIPPED else "")
             for c in cams]
    joined = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return (f"{joined} deg (min |ζ·n| {cams[0].zeta_dot_n_min:.2f}"
            + (f"-{cams[-1].zeta_dot_n_min:.2f})" if len(cams) > 1 else ")"))


def _run_line(c, law: str) -> str:
    r = c.rows[law]
    return (f"{LAW_STYLE[law][2]} {num(r, 'pixel_error_rms_px'):.1f} px RMS, "
            f"{num(r, 'force_error_max_filtered_N'):.2f} N from the first contact (at "
            f"{num(r, 'force_error_max_at_s'):.2f} s), "
            f"{num(r, 'force_error_max_wiping_filtered_N'):.2f} N over the wiping")


def reading_findings(cams, reading) -> list[str]:
    """The map's verdict for one reading, in sentences with the runs that show it."""
    run = [c for c in cams if c.reading == reading and c.status == "run" and cm.claim(c)]
    if not run:
        waiting = [c for c in cams if c.reading == reading and c.status == "not yet available"]
        return ([f'- **F_d reading "{reading}"**: not yet available (the controller does not '
                 "know `force.direction = \"" + reading + "\"` yet): its "
                 f"{len(waiting)} cameras were not run."] if waiting else [])
    k = {id(c): cm.claim(c) for c in run}
    first = [c for c in run if k[id(c)]["holds_first"]]
    wiping = [c for c in run if k[id(c)]["holds_wiping"]]
    closer = [c for c in run if k[id(c)]["closer"]]
    not_closer = [c for c in run if not k[id(c)]["closer"]]
    lines = [f'- **F_d reading "{reading}"** ({len(run)} cameras run):',
             f"    - both halves hold, the force from the first contact: at {_where(first)};",
             f"    - both halves hold, the force over the wiping: at {_where(wiping)};",
             f"    - HVFC is much closer (RMS <= {cm.MUCH_CLOSER:g} x PVFC's) at "
             f"{_where(closer)}; not at {_where(not_closer)}"
             + (f" (ratio {_span([k[id(c)]['rms_ratio'] for c in not_closer])})"
                if not_closer else "")
             + ";"]
    for c in run:
        if c.spec == SHIPPED:
            lines.append(f"    - the shipped camera ({c.zeta_dot_n_min:.2f}-"
                         f"{c.zeta_dot_n_max:.2f}): ratio {k[id(c)]['rms_ratio']:.3f}; "
                         + "; ".join(_run_line(c, law) for law in ("hvfc", "pvfc")) + ".")
    if closer:
        best = min(closer, key=lambda c: k[id(c)]["rms_ratio"])
        lines.append(f"    - where HVFC gains most on PVFC, at "
                     f"{best.elevation_deg:.1f} deg (|ζ·n| {best.zeta_dot_n_min:.2f}): ratio "
                     f"{k[id(best)]['rms_ratio']:.2f}; "
                     + "; ".join(_run_line(best, law) for law in ("hvfc", "pvfc")) + ".")
    return lines


def extended_findings(cams) -> list[str]:
    """Where the extended law meets its goals on the map, per reading."""
    lines = []
    for reading in cm.READINGS:
        run = [c for c in cams if c.reading == reading and cm.extended_goals(c)]
        apply = [c for c in run if cm.extended_goals(c)["applies"]]
        if not apply:
            continue
        g = {id(c): cm.extended_goals(c) for c in apply}
        met = [c for c in apply if g[id(c)]["met"]]
        rms = [g[id(c)]["rms_px"] for c in apply]
        force = [g[id(c)]["force_N"] for c in apply]
        wiping = [g[id(c)]["force_wiping_N"] for c in apply]
        lines.append(
            f'- F_d reading "{reading}": the goals are met at {len(met)} of the {len(apply)} '
            f"cameras with |ζ·n| >= {cm.EXTENDED_GOALS['zeta_dot_n']:g} ({_where(met)}); RMS "
            f"{min(rms):.1f}-{max(rms):.1f} px (goal {cm.EXTENDED_GOALS['rms_px']:g} px: "
            f"{sum(g[id(c)]['rms_ok'] for c in apply)} met), raw force-norm error from the "
            f"first contact {min(force):.2f}-{max(force):.2f} N (goal "
            f"{cm.EXTENDED_GOALS['force_N']:g} N: {sum(g[id(c)]['force_ok'] for c in apply)} "
            f"met), over the wiping {min(wiping):.2f}-{max(wiping):.2f} N, contact after the "
            f"first one >= {100 * min(g[id(c)]['contact'] for c in apply):.2f} % "
            f"({sum(g[id(c)]['contact_ok'] for c in apply)} met).")
    return lines


def _durations(cams) -> str:
    d = sorted({num(r, "steps") / 1000.0 for c in cams for r in c.rows.values() if was_run(r)})
    return "/".join(f"{x:g}" for x in d) or "?"


def map_section(result, rel) -> list[str]:
    """report.md's section on the map: what ran, the claim as measured, where it holds,
    where it does not and why, the extended law; `rel` makes the figure's path relative."""
    cams = result.cameras
    run = [c for c in cams if c.status == "run"]
    refused = {c.position for c in cams if c.status == "refused"}
    elev = [c.elevation_deg for c in cams]
    zn = [c.zeta_dot_n_min for c in cams]
    lines = [
        "## Where the paper's Case 1 claim holds: the map over the camera's view", "",
        "The paper claims for Case 1 that HVFC's path is \"much closer\" to the ellipse than "
        "PVFC's, \"despite their similar force control performance with a maximum error of "
        "1.5 N\". `hvfc experiment case1-map` runs Case 1 (the same ellipse pixels, mu = 0.3, "
        f"{_durations(cams)} s, project vision) from cameras at elevations "
        f"{min(elev):.0f}-{max(elev):.0f} deg over the horizontal, so that min |ζ·n| over "
        f"the ellipse's pixels spans {min(zn):.2f}-{max(zn):.2f} ({len(refused)} camera(s) "
        "refused by target admission: the ellipse leaves the surface), with HVFC, PVFC and "
        "the extended law, and both readings of F_d: `measured` (Remark 2, F_d = f_d "
        "F_e/||F_e||, the default) and `control` (Case 1's text, F_d = 8 F_c/||F_c||)"
        + (f"; not yet available: {', '.join(result.missing)}" if result.missing else "")
        + f". {len(run)} camera-readings ran.", "",
        "The claim as measured here: **much closer** = HVFC's RMS pixel error (from 5 s) "
        f"<= {cm.MUCH_CLOSER:g} x PVFC's; **the force half** = the force-norm error max "
        "| ||F_e|| - ||F_d|| |, ||F_e|| through a 100 Hz low-pass (the F/T reading the "
        f"paper's Fig. 4(b) shows), <= {PAPER_FORCE_BOUND_N:g} N for both laws, (a) from the "
        "first contact on, the touch-down included, and (b) over the wiping: from the later "
        f"of 5 s and {cm.WIPING_AFTER_CONTACT_S:g} s after the first contact.", "",
        f"![Case 1 over the camera's view]({rel(result.figure)})", "",
        *(line for reading in cm.READINGS for line in reading_findings(cams, reading)), "",
        *map_why(cams), "",
        "**The extended law** (goals: RMS <= 3 px, raw force-norm error <= 1.5 N from the "
        "first contact, contact >= 99.5 % of the ticks after it, at every admitted camera "
        "with |ζ·n| >= 0.3):", "",
        *extended_findings(cams), "",
        *extended_why(cams), "",
    ]
    for reading in cm.READINGS:
        if any(c.reading == reading for c in cams):
            lines += [f'The map, F_d reading "{reading}":', "", map_table(cams, reading), ""]
    return lines


def _span(vals) -> str:
    lo, hi = f"{min(vals):.2f}", f"{max(vals):.2f}"
    return lo if lo == hi else f"{lo}-{hi}"


def _range_of(cams, law, key) -> str:
    vals = [num(c.rows[law], key) for c in cams if law in c.rows and was_run(c.rows[law])]
    if not vals:
        return "?"
    lo, hi = f"{min(vals):.2f}", f"{max(vals):.2f}"
    return lo if lo == hi else f"{lo}-{hi}"


def _bias_evidence(c, law: str) -> str:
    """The damping bias against the measured force error on one camera's run."""
    r = c.rows[law]
    corr = num(r, "damping_bias_corr")
    if corr != corr:  # NaN: not measured
        return ""
    return (f"On the {c.elevation_deg:.1f} deg camera's {LAW_STYLE[law][2]} run this formula "
            f"follows the measured force error over the wiping with a correlation of "
            f"{corr:.3f} ({num(r, 'damping_bias_max_N'):.1f} N predicted, "
            f"{num(r, 'damping_bias_measured_max_N'):.1f} N measured at the largest; "
            f"zeta^T F_e/||F_e|| down to {num(r, 'zeta_dot_force_min_wiping'):.2f}).")


def map_why(cams) -> list[str]:
    """Why the claim holds where it does and fails elsewhere, on the measured reading: the
    numbers from the map, the mechanism from the law (Remark 2 and eq. 13)."""
    run = [c for c in cams if c.reading == "measured" and cm.claim(c)]
    if not run:
        return []
    k = {id(c): cm.claim(c) for c in run}
    parallel = [c for c in run if c.zeta_dot_n_min >= 0.8]
    closer = [c for c in run if k[id(c)]["closer"]]
    lost = [c for c in run if not k[id(c)]["contact_kept"]]
    wiping_ok = [c for c in run if k[id(c)]["force_wiping_ok"]]
    weak = [c for c in run if k[id(c)]["rms_ratio"] < 1.0 and k[id(c)]["force_wiping_ok"]]
    lines = ["**Why** (measured reading):", ""]
    if parallel:
        r = [k[id(c)]["rms_ratio"] for c in parallel]
        lines.append(
            f"- *Where the line of sight is near the normal the two laws coincide.* At "
            f"{_where(parallel)} HVFC's RMS is {min(r):.2f}-{max(r):.2f} x PVFC's. HVFC's "
            "force term k_f zeta zeta^T F~_e is PVFC's k_f F~_e once F~_e lies along zeta, "
            "and with F_d along the measured force (Remark 2) F~_e lies along F_e, nearly "
            "along n: so where zeta is nearly n, nothing sets the two apart. The shipped Case "
            "1 camera is such a view.")
    if closer:
        ev = max(closer, key=lambda c: num(c.rows["hvfc"], "force_error_max_wiping_N"))
        lines.append(
            f"- *Where HVFC is much closer, its force is not kept.* At {_where(closer)} "
            "HVFC's force-norm error reaches "
            f"{_range_of(closer, 'hvfc', 'force_error_max_filtered_N')} N from the first "
            f"contact (PVFC {_range_of(closer, 'pvfc', 'force_error_max_filtered_N')} N) and "
            f"{_range_of(closer, 'hvfc', 'force_error_max_wiping_filtered_N')} N over the "
            f"wiping (PVFC {_range_of(closer, 'pvfc', 'force_error_max_wiping_filtered_N')} "
            "N). HVFC controls the force only along zeta: there the loop balances "
            "k_f zeta^T F~_e = -zeta^T K_v dx (the vision term D K_s p~ and the K_I term have "
            "no component along zeta), and with F~_e along F_e that is "
            "||F_e|| - f_d = -zeta^T K_v dx / (k_f zeta^T F_e/||F_e||). A tool sliding on a "
            "surface that is not square to the line of sight moves along zeta "
            "(zeta^T dx != 0), and friction tilts F_e away from n, so zeta^T F_e/||F_e|| "
            "falls below |zeta . n|: the damping's push along zeta becomes a force error "
            "amplified by 1/(zeta^T F_e/||F_e||). " + _bias_evidence(ev, "hvfc")
            + " PVFC's force term acts on the whole error vector, so the same pushes cost it "
            "only their own size. At the touch-down the same weak loop lets the tip, landing "
            "along a slanted zeta while the vision term drags it across the image to the "
            "ellipse's start, press harder (its largest error comes "
            f"{_range_of(closer, 'hvfc', 'force_error_max_at_s')} s into the run).")
    if lost:
        lines.append(
            f"- *Below |ζ·n| ~ 0.3 HVFC does not keep contact:* at {_where(lost)} it is in "
            "contact on " + " and ".join(
                f"{100 * num(c.rows['hvfc'], 'contact_fraction_after_first_contact'):.0f} %"
                for c in lost)
            + " of the ticks after the first contact, the grazing views' flutter of the "
            "paper's notes (the force loop's gain falls as (zeta . n)^2), and tracks worst.")
    if wiping_ok:
        lines.append(
            f"- *Over the wiping both laws keep 1.5 N only where |ζ·n| >= "
            f"{min(c.zeta_dot_n_min for c in wiping_ok):.2f}* ({_where(wiping_ok)}), where "
            "HVFC is at best "
            f"{100 * (1 - min(k[id(c)]['rms_ratio'] for c in wiping_ok)):.0f} % closer. From "
            "the first contact on, the touch-down (its impact and rebound) puts them at "
            f"{_range_of(wiping_ok, 'hvfc', 'force_error_max_filtered_N')} N (HVFC) and "
            f"{_range_of(wiping_ok, 'pvfc', 'force_error_max_filtered_N')} N (PVFC) there.")
    lines += ["", "So on this rig the two halves of the claim exclude each other: the views "
              "that make HVFC's path much closer (|ζ·n| well below 0.6) are those where its "
              "force loop, working along the line of sight alone, lets the force go; the "
              "views where both keep the force are those where the two laws coincide."
              + (f" In a weaker reading, HVFC merely closer (ratio < 1) and the force within "
                 f"1.5 N over the wiping, the claim holds at {_where(weak)}." if weak else "")]
    return lines


def extended_why(cams) -> list[str]:
    """Why the extended law misses its force goal off the shipped view, and what its split
    along the surface's normal (off by default) does about it."""
    run = [c for c in cams if c.reading == "measured" and cm.extended_goals(c)
           and cm.extended_goals(c)["applies"]]
    ev = (max(run, key=lambda c: num(c.rows["extended"], "force_error_max_wiping_N"))
          if run else None)
    return [
        "Why the extended law misses its force goal at lower cameras: the same two "
        "mechanisms as HVFC's, which its terms do not remove. (1) The touch-down: its "
        "press-then-slide eases the vision stiffness in over T_press = 0.4 s after the "
        "touch, too slowly for a tip landing along a slanted line of sight (its largest "
        f"error comes {_range_of(run, 'extended', 'force_error_max_at_s')} s into the run). "
        "(2) Over the wiping: its velocity feed-forward builds dx_d from "
        "[a_1^T; a_2^T; zeta^T] dx_d = [z du_d; z dv_d; 0], i.e. with no motion along "
        "zeta; on a surface not square to zeta the tool must move along zeta to stay on "
        "it, so the damping -K_v (dx - dx_d) keeps the paper's bias zeta^T K_v dx. "
        + (_bias_evidence(ev, "extended") if ev is not None else ""),
        "",
        "**The split along the surface's normal** (`controller.surface_frame`, off by "
        "default; docs/extended.md): in contact, the force loop along the normal n the "
        "measured force shows (its friction part removed along the tool's velocity), the "
        "vision force slid along zeta into the surface's plane, dx_d in that plane "
        "(n^T dx_d = 0 for zeta^T dx_d = 0), and the tool's acceleration kept in it. It "
        "removes the bias along zeta: within a pixel and 0.2 N over the wiping at the "
        "map's cameras from 8 to 40 deg. It is off because it lets go of the surface for "
        "a few ticks where the sliding starts or turns (the estimated normal tilts while "
        "the friction lags the velocity), which puts its force error from the first "
        "contact at f_d. What the scenario's keys alone can do (c_graze, T_press) is "
        "measured by `hvfc sweep case1_map_extended` (docs/sweeps.md): a larger c_graze "
        "takes the touch-down's error down to about 5 N at the low cameras, not to 1.5 N, "
        "and leaves the wiping's bias.",
    ]
