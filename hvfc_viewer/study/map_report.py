"""The Case 1 map's figure (OUT/case1_map.png), its tables (OUT/map.md) and numbers
(OUT/map.json), from `case1_map.MapResult`.

The figure has a column per reading of F_d and three rows against min |zeta . n| over the
ellipse's pixels (the camera's elevation on the top axis): the RMS pixel error, the
force-norm error from the first contact and over the wiping, a line per law, with the
paper's two bounds (HVFC's RMS <= 0.8 x PVFC's, the force error <= 1.5 N) and the extended
law's goals drawn; the cameras where both halves of the claim hold are shaded.
"""

from __future__ import annotations

import json
import math
import pathlib

from matplotlib import ticker
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from . import case1_map as cm
from .figures import PAPER_FORCE_BOUND_N
from .sweep_figures import num, was_run

LAW_STYLE = {"hvfc": ("tab:blue", "o", "HVFC"), "pvfc": ("tab:red", "s", "PVFC"),
             "extended": ("tab:green", "^", "extended")}
HOLDS_FIRST = "#4caf50"  # both halves hold, the force from the first contact
HOLDS_WIPING = "#c8e6c9"  # both halves hold, the force over the wiping only
SHIPPED = "case1_map_shipped"
PANELS = (("pixel_error_rms_px", "RMS pixel error from 5 s [px]"),
          ("force_error_max_filtered_N",
           "force-norm error from the first contact [N]\n(max, 100 Hz low-pass)"),
          ("force_error_max_wiping_filtered_N",
           "force-norm error over the wiping [N]\n(max, 100 Hz low-pass)"))


def cell(text: str) -> str:
    """`text` for a Markdown table cell (its pipes escaped: ||F_e|| stays one cell)."""
    return str(text).replace("|", "\\|")


def _by_reading(cams, reading):
    return sorted((c for c in cams if c.reading == reading), key=lambda c: c.zeta_dot_n_min)


def _spans(xs: list[float], holds: list[bool]) -> list[tuple[float, float]]:
    """x-intervals around the cameras where `holds`: each reaches half-way to its
    neighbours (a camera at an end: as far as half its one gap)."""
    spans = []
    for i, (x, ok) in enumerate(zip(xs, holds, strict=True)):
        if not ok:
            continue
        left = (xs[i - 1] + x) / 2 if i > 0 else x - (xs[1] - x) / 2 if len(xs) > 1 else x - 0.02
        right = ((xs[i + 1] + x) / 2 if i + 1 < len(xs)
                 else x + (x - xs[i - 1]) / 2 if i > 0 else x + 0.02)
        spans.append((left, right))
    return spans


def _on_the_line(run) -> list:
    """The cameras the lines join: those of the main spec at its most common distance
    (the elevation sweep); the others (the issue's cameras, the shipped one) are drawn as
    markers of their own."""
    main = [c for c in run if c.spec == cm.MAP_SPECS[0]]
    if not main:
        return list(run)
    dists = [round(c.distance_m, 3) for c in main]
    common = max(set(dists), key=dists.count)
    return [c for c in main if round(c.distance_m, 3) == common]


def _plain_log(ax) -> None:
    """A log axis labelled in plain numbers (2, 5, 10, 20 ... not 2 x 10^0)."""
    ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _p: f"{v:g}"))
    ax.yaxis.set_minor_formatter(ticker.FuncFormatter(
        lambda v, _p: f"{v:g}" if f"{v:.0e}"[0] in "25" else ""))


def _column(fig, axes, cams, reading):
    run = [c for c in cams if c.status == "run"]
    refused = [c for c in cams if c.status == "refused"]
    waiting = [c for c in cams if c.status == "not yet available"]
    for ax, (key, ylabel) in zip(axes, PANELS, strict=True):
        ax.set_ylabel(ylabel, fontsize=9)
        ax.set_yscale("log")
        _plain_log(ax)
        ax.grid(True, which="both", alpha=0.25)
        if waiting and not run:
            ax.text(0.5, 0.5, f'force.direction = "{reading}": not yet available\n'
                              "(the controller does not know this reading yet)",
                    transform=ax.transAxes, ha="center", va="center", fontsize=10,
                    color="0.35")
            ax.set_xlim(0.2, 1.0)
            ax.set_ylim(0.5, 50)
            continue
        xs = [c.zeta_dot_n_min for c in run]
        claims = [cm.claim(c) for c in run]
        for (lo, hi), colour in (*[(s, HOLDS_WIPING) for s in _spans(
                xs, [bool(k.get("holds_wiping")) for k in claims])],
                                 *[(s, HOLDS_FIRST) for s in _spans(
                                     xs, [bool(k.get("holds_first")) for k in claims])]):
            ax.axvspan(lo, hi, color=colour, alpha=0.6, lw=0, zorder=0)
        line = _on_the_line(run)
        for law, (colour, marker, name) in LAW_STYLE.items():
            for on, style in ((True, dict(ls="-", marker=marker, ms=4)),
                              (False, dict(ls="", marker="D", ms=6, markeredgecolor="k",
                                           markeredgewidth=0.6))):
                pts = [(c, num(c.rows[law], key)) for c in run if (c in line) == on
                       and law in c.rows and was_run(c.rows[law])]
                for c, y in pts if not on else []:
                    if c.spec == SHIPPED:
                        ax.plot(c.zeta_dot_n_min, y, marker="*", ms=13, color=colour,
                                markeredgecolor="k", markeredgewidth=0.6)
                pts = [(c, y) for c, y in pts if on or c.spec != SHIPPED]
                if pts:
                    ax.plot([c.zeta_dot_n_min for c, _ in pts], [y for _, y in pts],
                            color=colour, lw=1.2, **style)
            ax.plot([], [], color=colour, marker=marker, label=name)
            lost = [(c.zeta_dot_n_min, num(c.rows[law], key)) for c in run
                    if law in c.rows and was_run(c.rows[law]) and key != "pixel_error_rms_px"
                    and num(c.rows[law], "contact_fraction_after_first_contact")
                    < cm.CONTACT_KEPT]
            if lost:
                ax.plot(*zip(*lost, strict=True), "x", ms=11, mew=2.0, color="k")
        if key == "pixel_error_rms_px":
            pts = [(c.zeta_dot_n_min, cm.MUCH_CLOSER * num(c.rows["pvfc"], key)) for c in line
                   if "pvfc" in c.rows and was_run(c.rows["pvfc"])]
            if pts:
                x, y = zip(*pts, strict=True)
                ax.plot(x, y, "--", color="tab:red", lw=1.0, alpha=0.8)
            ax.axhline(cm.EXTENDED_GOALS["rms_px"], color="tab:green", ls=":", lw=1.2)
        else:
            ax.axhline(PAPER_FORCE_BOUND_N, color="k", ls="--", lw=1.0)
        for c in refused:
            ax.axvline(c.zeta_dot_n_min, color="0.5", ls=":", lw=1.2)
            ax.text(c.zeta_dot_n_min, 0.97, " refused", transform=ax.get_xaxis_transform(),
                    rotation=90, va="top", ha="right", fontsize=8, color="0.35")
        ax.axvline(cm.EXTENDED_GOALS["zeta_dot_n"], color="tab:green", ls="-.", lw=0.8,
                   alpha=0.7)
        lo = min([c.zeta_dot_n_min for c in cams] + [cm.EXTENDED_GOALS["zeta_dot_n"]])
        ax.set_xlim(lo - 0.03, max(c.zeta_dot_n_min for c in cams) + 0.03)
    axes[-1].set_xlabel("min |ζ·n| over the ellipse's pixels (ζ: line of sight, n: the "
                        "surface's normal)")
    top = axes[0].secondary_xaxis("top")
    shown = sorted((c for c in run + refused if c.spec != SHIPPED),
                   key=lambda c: c.zeta_dot_n_min)
    ticks = [c for i, c in enumerate(shown) if i % 2 == 0 or c is shown[-1]]
    top.set_xticks([c.zeta_dot_n_min for c in ticks],
                   [f"{c.elevation_deg:.0f}°" for c in ticks], fontsize=8)
    top.set_xlabel("camera elevation over the horizontal", fontsize=9)
    n_first = sum(bool(cm.claim(c).get("holds_first")) for c in run)
    n_wiping = sum(bool(cm.claim(c).get("holds_wiping")) for c in run)
    axes[0].set_title(f'F_d reading "{reading}": the claim holds at {n_first} of {len(run)} '
                      f"cameras from the first contact, {n_wiping} over the wiping"
                      if run else f'F_d reading "{reading}"', fontsize=11)


def map_figure(path, result) -> pathlib.Path:
    """OUT/case1_map.png (module docstring)."""
    cams = result.cameras
    readings = [r for r in cm.READINGS if any(c.reading == r for c in cams)]
    fig = Figure(figsize=(8.0 * len(readings), 12.0), layout="constrained")
    grid = fig.subplots(3, len(readings), squeeze=False, sharex="col")
    for k, reading in enumerate(readings):
        _column(fig, list(grid[:, k]), _by_reading(cams, reading), reading)
    handles = [Line2D([], [], color=c, marker=m, label=n) for c, m, n in LAW_STYLE.values()]
    handles += [
        Line2D([], [], color="tab:red", ls="--",
               label=f"{cm.MUCH_CLOSER:g} x PVFC's RMS: HVFC below it is \"much closer\""),
        Line2D([], [], color="k", ls="--", label=f"the paper's {PAPER_FORCE_BOUND_N:g} N"),
        Line2D([], [], color="tab:green", ls=":",
               label=f"extended law's goal {cm.EXTENDED_GOALS['rms_px']:g} px"),
        Line2D([], [], color="tab:green", ls="-.",
               label=f"|ζ·n| = {cm.EXTENDED_GOALS['zeta_dot_n']:g}: the extended law's goals "
                     "apply above"),
        Line2D([], [], marker="*", ms=12, ls="", color="0.4", markeredgecolor="k",
               label="the shipped Case 1 camera (its own look-at point)"),
        Line2D([], [], marker="D", ms=6, ls="", color="0.4", markeredgecolor="k",
               label="other cameras: 1.15 m away (the issue's two)"),
        Line2D([], [], marker="x", ms=9, mew=2.0, ls="", color="k",
               label="lost contact (< 99.5 % of the ticks after the first): no force measure"),
        Patch(color=HOLDS_FIRST, alpha=0.6, label="the claim holds (both halves), force from "
                                                  "the first contact"),
        Patch(color=HOLDS_WIPING, alpha=0.6, label="the claim holds, force over the wiping "
                                                   "only"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=9)
    durations = sorted({num(r, "steps") / 1000.0 for c in cams for r in c.rows.values()
                        if was_run(r)})
    fig.suptitle("Case 1 over the camera's view: where HVFC's path is much closer to the "
                 "ellipse than PVFC's while both keep the force within 1.5 N\n(mu = 0.3, "
                 f"project vision, {'/'.join(f'{d:g}' for d in durations)} s runs; lines: "
                 "cameras 1.0 m from the look-at point)", fontsize=12)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


# -- tables and numbers -------------------------------------------------------------------
def _f(v, fmt=".2f") -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def camera_record(c) -> dict:
    """One camera's numbers for map.json."""
    laws = {law: {k: num(r, k) for k in (
        "pixel_error_rms_px", "force_error_max_N", "force_error_max_filtered_N",
        "force_error_max_at_s", "force_error_max_wiping_N",
        "force_error_max_wiping_filtered_N", "wiping_start_s", "first_contact_t",
        "contact_fraction_after_first_contact", "link_contact_fraction_wiping",
        "zeta_dot_n_min", "diverged")} | {"error": r.get("error", "")}
        for law, r in c.rows.items()}
    return {"spec": c.spec, "position": list(c.position), "elevation_deg": c.elevation_deg,
            "zeta_dot_n_min_scene": c.zeta_dot_n_min, "zeta_dot_n_max_scene": c.zeta_dot_n_max,
            "reading": c.reading, "status": c.status, "reason": c.reason, "laws": laws,
            "claim": cm.claim(c), "extended_goals": cm.extended_goals(c)}


def _yes(v) -> str:
    return "" if v is None else ("yes" if v else "no")


def map_table(cams, reading) -> str:
    """A Markdown table of one reading's cameras, by |zeta . n|."""
    lines = ["| camera elevation | \\|ζ·n\\| over the ellipse | RMS px HVFC / PVFC / ext "
             "(ratio) | force err. from 1st contact HVFC / PVFC / ext [N] | force err. over "
             "the wiping HVFC / PVFC / ext [N] | claim holds: 1st contact / wiping | "
             "extended's goals |", "|---|---|---|---|---|---|---|"]
    for c in _by_reading(cams, reading):
        where = f"{c.elevation_deg:.1f} deg" + (" (shipped camera)" if c.spec == SHIPPED
                                                else "")
        span = f"{c.zeta_dot_n_min:.2f}-{c.zeta_dot_n_max:.2f}"
        if c.status != "run":
            why = c.status + (f": {c.reason.rsplit(': ', 1)[-1]}" if c.reason else "")
            lines.append(f"| {where} | {span} | {cell(why)} | | | | |")
            continue
        r = {law: c.rows.get(law, {}) for law in cm.LAWS}
        k, g = cm.claim(c), cm.extended_goals(c)

        def trio(key, fmt=".2f", r=r, mark=False):
            return " / ".join(_f(num(r[law], key), fmt) + ("†" if mark and num(
                r[law], "contact_fraction_after_first_contact") < cm.CONTACT_KEPT else "")
                for law in cm.LAWS)

        lines.append(
            f"| {where} | {span} | {trio('pixel_error_rms_px', '.1f')} "
            f"({_f(k.get('rms_ratio'))}) | {trio('force_error_max_filtered_N', mark=True)} | "
            f"{trio('force_error_max_wiping_filtered_N', mark=True)} | "
            f"{_yes(k.get('holds_first'))} / "
            f"{_yes(k.get('holds_wiping'))} | "
            + (("met" if g["met"] else "not met") + ("" if g["applies"] else " (n/a)")
               if g else "") + " |")
    lines += ["", f"† lost contact: in contact on less than {100 * cm.CONTACT_KEPT:g} % of "
              "the ticks after the first contact (the force reference then falls back, so its "
              "error is no measure of the force control; the claim's force half fails)."]
    return "\n".join(lines)


def write_map(result) -> pathlib.Path:
    """OUT/case1_map.png, OUT/map.md, OUT/map.json; returns the figure's path."""
    out = result.out
    figure = map_figure(out / "case1_map.png", result)
    readings = [r for r in cm.READINGS if any(c.reading == r for c in result.cameras)]
    text = ["# Case 1 over the camera's view", ""]
    for reading in readings:
        text += [f'## F_d reading "{reading}"', "", map_table(result.cameras, reading), ""]
    (out / "map.md").write_text("\n".join(text) + "\n")
    (out / "map.json").write_text(json.dumps(
        {"missing_readings": result.missing, "much_closer": cm.MUCH_CLOSER,
         "force_bound_N": PAPER_FORCE_BOUND_N, "extended_goals": cm.EXTENDED_GOALS,
         "wiping_after_contact_s": cm.WIPING_AFTER_CONTACT_S,
         "cameras": [camera_record(c) for c in result.cameras]}, indent=1, default=str)
        + "\n")
    return figure


def run_map(out, duration: float | None = None, workers: int = 2, engine: str = "process",
            address: str | None = None, progress: bool = True, paths=None) -> cm.MapResult:
    """`hvfc experiment case1-map`: the map's sweeps (`case1_map.run_map_sweeps`, resumed),
    then OUT/case1_map.png, OUT/map.md and OUT/map.json."""
    result = cm.run_map_sweeps(out, duration, workers, engine, address, progress, paths)
    result.figure = write_map(result)
    return result
