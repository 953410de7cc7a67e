"""A sweep's figures (matplotlib PNG) and its summary.md, from results.csv's rows.

- `stability_map.png`: the final pixel and force errors against min |zeta . n| over the
  run, one colour per law (every sweep);
- `success_<law>.png`: for a 2-D grid of numbers, which grid points succeed, per law;
- `metrics_vs_<key>.png`: for a 1-D grid of numbers or vectors, the errors, the peak
  force and the contact fraction against the key, one colour per law.
"""

from __future__ import annotations

import math
import pathlib
import re

import numpy as np

from ..control.law import GRAZING
from .sight import SIGHT_COLUMNS, SIGHT_LABELS
from .sweep_spec import SUCCESS_FORCE_N, SUCCESS_PIXEL_PX, SweepSpec, lookup

LOG_FLOOR = 1e-4  # errors below this are drawn at it on the log axes
DPI = 120
TOUCH_DOWN_TILT_DEG = 35.0  # [deg] the surfaces the touch-down goal is for (<= 2 f_d)
# Units of the scenario keys a sweep varies most (assets/scenarios/default.toml lists all).
UNITS = {
    "duration": "s", "surface.point": "m", "surface.rpy_deg": "deg", "surface.size": "m",
    "surface.stiffness": "N/m", "surface.damping_ratio": "-", "surface.friction": "-",
    "camera.position": "m", "camera.look_at": "m", "camera.fovy_deg": "deg",
    "camera.fps": "1/s", "camera.latency_frames": "frames", "camera.noise_px": "px",
    "controller.K_s": "N m/px^2", "controller.K_v": "N s/m", "controller.K_I": "N s/m",
    "controller.k_f": "-", "controller.B_d": "N m s/rad", "controller.K_d": "N m/rad",
    "force.f_d": "N", "force.approach_speed": "m/s", "force.ramp": "N/s",
    "target.ellipse_omega": "rad/s", "target.ellipse_minor_px": "px", "robot.q0_deg": "deg",
}
ELEMENT_NAMES = {"surface.rpy_deg": ("roll", "pitch", "yaw")}


def label(key: str) -> str:
    """An axis label for a results.csv parameter column: the key, the element's name, the
    unit (e.g. "surface.rpy_deg.0 (roll) [deg]")."""
    m = re.fullmatch(r"(.*)\.(\d+)", key)
    base, index = (m.group(1), int(m.group(2))) if m else (key, None)
    name = ""
    if index is not None and base in ELEMENT_NAMES and index < len(ELEMENT_NAMES[base]):
        name = f" ({ELEMENT_NAMES[base][index]})"
    unit = UNITS.get(base)
    return f"{key}{name}" + (f" [{unit}]" if unit else "")


def num(row: dict, key: str) -> float:
    """A row's value as a float (results.csv's text or a run's value); NaN when empty."""
    v = row.get(key)
    if v is None or v == "":
        return math.nan
    if isinstance(v, str) and v in ("True", "False"):
        return float(v == "True")
    try:
        return float(v)
    except (TypeError, ValueError):  # a text parameter (e.g. force.direction = "measured")
        return math.nan


def flag(row: dict, key: str) -> bool:
    return str(row.get(key)) == "True"


def was_run(row: dict) -> bool:
    """A row with metrics: neither refused by the rig at its start nor raised."""
    return not row.get("refused") and not row.get("error")


def _text(v) -> str:
    try:
        return f"{float(v):g}"
    except (TypeError, ValueError):
        return str(v)


def _colour(i: int) -> str:
    return f"C{i % 10}"


def stability_map(spec: SweepSpec, rows: list[dict], path: pathlib.Path) -> pathlib.Path:
    """Final pixel error and final force error against min |zeta . n|, one colour per law;
    filled: a success, x: not."""
    from matplotlib import ticker
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    fig = Figure(figsize=(7.5, 7.0), dpi=DPI)
    ax_px, ax_f = fig.subplots(2, 1, sharex=True)
    for i, law in enumerate(spec.laws):
        mine = [r for r in rows if r["law"] == law and was_run(r)]
        for ax, key in ((ax_px, "pixel_error_final_px"), (ax_f, "force_error_final_N")):
            for ok, marker in ((True, "o"), (False, "x")):
                pts = [(num(r, "zeta_dot_n_min"), max(num(r, key), LOG_FLOOR)) for r in mine
                       if flag(r, "success") == ok and math.isfinite(num(r, key))]
                if pts:
                    xs, ys = zip(*pts, strict=True)
                    ax.scatter(xs, ys, s=22, marker=marker, color=_colour(i), alpha=0.75,
                               linewidths=1.2)
    for ax, bound in ((ax_px, SUCCESS_PIXEL_PX), (ax_f, SUCCESS_FORCE_N)):
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _pos: f"{v:g}"))
        ax.axhline(bound, color="k", ls="--", lw=0.8)
        ax.axvline(GRAZING, color="0.5", ls=":", lw=0.8)
        lo, hi = ax.get_ylim()
        few_decades = math.log10(hi / lo) < 1.5  # then the minor ticks carry labels too
        ax.yaxis.set_minor_formatter(ticker.FuncFormatter(lambda v, _pos: f"{v:g}")
                                     if few_decades else ticker.NullFormatter())
        ax.grid(True, which="major", alpha=0.3)
    ax_px.set_ylabel("final pixel error [px]")
    ax_f.set_ylabel("final force error [N]")
    ax_f.set_xlabel("min |ζ·n| over the run [-] (ζ: line of sight, n: surface normal)")
    handles = [Line2D([], [], marker="o", ls="", color=_colour(i), label=law)
               for i, law in enumerate(spec.laws)]
    handles += [Line2D([], [], marker="x", ls="", color="0.3", label="not a success"),
                Line2D([], [], ls="--", color="k", lw=0.8,
                       label=f"success bound ({SUCCESS_PIXEL_PX:g} px, {SUCCESS_FORCE_N:g} N)"),
                Line2D([], [], ls=":", color="0.5", lw=0.8, label=f"grazing (< {GRAZING:g})")]
    ax_px.legend(handles=handles, fontsize=8, loc="best")
    fig.suptitle(f"Stability map: {spec.path.name} ({len({r['case_id'] for r in rows})} cases, "
                 f"vision {spec.vision}; errors < {LOG_FLOOR:g} drawn at {LOG_FLOOR:g})",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    return path


def success_heatmap(spec: SweepSpec, rows: list[dict], law: str,
                    path: pathlib.Path) -> pathlib.Path:
    """A 2-D grid's points, coloured by the fraction of its runs with `law` that succeed;
    each cell shows the median final pixel error [px] over the median final force error [N];
    grey: the rig refuses the case at its start (or its runs raised)."""
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch
    key_y, key_x = spec.grid_keys
    values = spec.grid_values
    ys, xs = values[key_y], values[key_x]
    by_case = {c.case_id: c for c in spec.cases}
    frac = np.full((len(ys), len(xs)), np.nan)
    cells: dict[tuple[int, int], list[dict]] = {}
    for r in rows:
        if r["law"] != law:
            continue
        doc = by_case[r["case_id"]].doc
        cell = (ys.index(lookup(doc, key_y)), xs.index(lookup(doc, key_x)))
        cells.setdefault(cell, []).append(r)
    fig = Figure(figsize=(max(6.5, 2.0 + 0.62 * len(xs)), max(4.8, 2.4 + 0.5 * len(ys))),
                 dpi=DPI)
    ax = fig.subplots()
    for (iy, ix), rs in cells.items():
        rs = [r for r in rs if was_run(r)]
        if not rs:
            ax.text(ix, iy, "refused", ha="center", va="center", fontsize=6, color="0.3")
            continue
        frac[iy, ix] = np.mean([flag(r, "success") for r in rs])
        px = np.median([num(r, "pixel_error_final_px") for r in rs])
        fN = np.median([num(r, "force_error_final_N") for r in rs])
        ax.text(ix, iy, f"{px:.2g}\n{fN:.2g}", ha="center", va="center", fontsize=6)
    cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad="0.85")
    im = ax.imshow(np.ma.masked_invalid(frac), origin="lower", cmap=cmap, vmin=0.0, vmax=1.0,
                   aspect="auto")
    ax.set_xticks(range(len(xs)), [_text(v) for v in xs], fontsize=8)
    ax.set_yticks(range(len(ys)), [_text(v) for v in ys], fontsize=8)
    ax.set_xlabel(label(key_x))
    ax.set_ylabel(label(key_y))
    cmap = im.get_cmap()
    n_ok = sum(1 for r in rows if r["law"] == law and flag(r, "success"))
    n_all = sum(len(v) for v in cells.values())
    fig.legend(handles=[Patch(color=cmap(1.0), label="success"),
                        Patch(color=cmap(0.0), label="not a success"),
                        Patch(color="0.85", label="refused at start"),
                        Patch(color="none", label="cell: final px error over final N error")],
               fontsize=8, loc="lower center", ncols=4, frameon=False)
    ax.set_title(f"{spec.path.name}, law {law}: {n_ok}/{n_all} cases succeed\n(final < "
                 f"{SUCCESS_PIXEL_PX:g} px and < {SUCCESS_FORCE_N:g} N, not diverged, "
                 f"no safety stop)", fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    return path


def metrics_vs_key(spec: SweepSpec, rows: list[dict], path: pathlib.Path) -> pathlib.Path:
    """A 1-D grid: pixel errors, force errors, peak force and contact fraction against the
    key, one colour per law."""
    from matplotlib.figure import Figure
    (key,) = spec.grid_keys
    values = {c.case_id: np.atleast_1d(np.asarray(lookup(c.doc, key), float))
              for c in spec.cases}
    if len(next(iter(values.values()))) > 1:  # a vector: along its element that varies most
        spread = np.ptp(np.array(list(values.values())), axis=0)
        k = int(np.argmax(spread))
        key = f"{key}.{k}"
        values = {cid: v[k:k + 1] for cid, v in values.items()}
    fig = Figure(figsize=(9.0, 6.5), dpi=DPI)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    panels = (("pixel error [px]", (("pixel_error_rms_px", "-", "RMS"),
                                    ("pixel_error_final_px", "--", "final"))),
              ("force error [N]", (("force_error_max_N", "-", "max"),
                                   ("force_error_final_N", "--", "final"))),
              ("peak contact force [N]", (("force_max_N", "-", "peak"),)),
              ("contact [% of ticks]", (("contact_fraction", "-", "contact"),)))
    for i, law in enumerate(spec.laws):
        mine = [r for r in rows if r["law"] == law and was_run(r)]
        xs = [float(values[r["case_id"]][0]) for r in mine]
        order = sorted(range(len(xs)), key=xs.__getitem__)
        for ax, (_title, series) in zip(axes, panels, strict=True):
            for col, ls, what in series:
                scale = 100.0 if col == "contact_fraction" else 1.0
                ax.plot([xs[j] for j in order], [scale * num(mine[j], col) for j in order],
                        ls=ls, marker="o", ms=3, color=_colour(i), label=f"{law} {what}")
    for ax, (title, _series) in zip(axes, panels, strict=True):
        ax.set_ylabel(title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes[2:]:
        ax.set_xlabel(label(key))
    fig.suptitle(f"{spec.path.name}: metrics against {key} (vision {spec.vision}; max and "
                 f"contact over t >= metrics.start, final: the last 0.5 s)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    return path


def write_figures(spec: SweepSpec, rows: list[dict], out: pathlib.Path) -> list[pathlib.Path]:
    """Every figure this sweep's shape calls for (see the module docstring)."""
    if not any(was_run(r) for r in rows):
        return []
    paths = [stability_map(spec, rows, out / "stability_map.png")]
    values = spec.grid_values
    scalar = {k: all(isinstance(v, (int, float)) for v in values[k]) for k in spec.grid_keys}
    if len(spec.grid_keys) == 2 and all(scalar.values()):
        paths += [success_heatmap(spec, rows, law, out / f"success_{law}.png")
                  for law in spec.laws]
    numeric = all(isinstance(v, (int, float)) or (isinstance(v, list) and all(
        isinstance(x, (int, float)) for x in v)) for vs in values.values() for v in vs)
    if len(spec.grid_keys) == 1 and not spec.random_keys and numeric:
        name = re.sub(r"[^A-Za-z0-9_.-]", "_", spec.grid_keys[0])
        paths.append(metrics_vs_key(spec, rows, out / f"metrics_vs_{name}.png"))
    return paths


# -- summary.md ---------------------------------------------------------------------------
def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else math.nan


def _range(values: list[float]) -> str:
    return f"{min(values):g} .. {max(values):g}" if values else "none"


def _touch_down(spec: SweepSpec, rows: list[dict]) -> list[str]:
    """Where the surface's tilt varies: the touch-down's peak force per law, on surfaces
    tilted up to TOUCH_DOWN_TILT_DEG and steeper (the extended law's goal: <= 2 f_d there)."""
    run = [r for r in rows if was_run(r) and math.isfinite(num(r, "surface_tilt_deg"))]
    if len({round(num(r, "surface_tilt_deg"), 6) for r in run}) < 2:
        return []
    lim = TOUCH_DOWN_TILT_DEG
    lines = ["", "## Touch-down", "",
             "The peak contact force within the force ramp after the first contact "
             "(`impact_force_max_N`), max over the runs, by the surface's tilt from the "
             "horizontal (`surface_tilt_deg`):", "",
             f"| law | tilt <= {lim:g} deg: runs, peak max [N] | tilt > {lim:g} deg: runs, "
             "peak max [N] |", "|---|---|---|"]
    for law in spec.laws:
        cells = []
        for steep in (False, True):
            at = [num(r, "impact_force_max_N") for r in run if r["law"] == law
                  and (num(r, "surface_tilt_deg") > lim) == steep]
            cells.append(f"{len(at)}, {max(at, default=math.nan):.3g}")
        lines.append(f"| {law} | " + " | ".join(cells) + " |")
    return lines


SIGHT_KEYS = ("camera.", "surface.")  # vectors the sight columns stand for in the summary
BY_VALUES_MAX = 20  # a by-value table lists at most this many values; more are binned
SIGHT_BINS = {"camera_elevation_deg": 10.0, "zeta_dot_n_min_scene": 0.1,
              "zeta_dot_n_max_scene": 0.1}  # the bins' widths, when binned


def varying_sight(rows: list[dict]) -> list[str]:
    """The sight columns (sight.SIGHT_COLUMNS) whose value differs between the cases."""
    return [c for c in SIGHT_COLUMNS
            if len({round(num(r, c), 6) for r in rows if math.isfinite(num(r, c))}) > 1]


def seen_by_sight(spec: SweepSpec, rows: list[dict], col: str) -> bool:
    """Whether `col` is an element of a camera or surface vector (camera.position.0) whose
    effect the sight columns say, when they vary."""
    return (col not in spec.grid_keys and col.startswith(SIGHT_KEYS)
            and bool(varying_sight(rows)))


def by_columns(spec: SweepSpec, rows: list[dict]) -> list[str]:
    """The columns the summary counts successes by: each scalar grid key, and, when the
    camera or the surface varies, the view's quantities (camera elevation, min |zeta . n|)
    rather than a vector's elements one by one (camera.position.0, .1, .2)."""
    scalars = [c for c in spec.param_columns
               if any(c == k or c.startswith(k + ".") for k in spec.grid_keys)
               and not seen_by_sight(spec, rows, c)]
    sight_cols = [c for c in varying_sight(rows) if c != "zeta_dot_n_max_scene"]
    return scalars + sight_cols


def _by_table(spec: SweepSpec, rows: list[dict], col: str) -> list[str]:
    """Successes per value of `col` (binned when it takes more than BY_VALUES_MAX)."""
    name = SIGHT_LABELS.get(col, label(col))
    texts = sorted({str(r.get(col)) for r in rows if not math.isfinite(num(r, col))
                    and r.get(col) not in (None, "")})
    values = sorted({num(r, col) for r in rows if math.isfinite(num(r, col))})
    if texts:  # a text parameter (e.g. force.direction = "measured")
        groups = [(v, lambda x, r, v=v: str(r.get(col)) == v) for v in texts]
    elif len(values) > BY_VALUES_MAX and col in SIGHT_BINS:
        w = SIGHT_BINS[col]
        keys = sorted({math.floor(v / w) for v in values})
        groups = [(f"{k * w:g} .. {(k + 1) * w:g}",
                   lambda x, r, k=k: math.floor(x / w) == k) for k in keys]
    else:
        groups = [(f"{v:.4g}", lambda x, r, v=v: x == v) for v in values]
    lines = ["", f"Successful cases by {name} (of those run):", "",
             "| value | " + " | ".join(spec.laws) + " |", "|---|" + "---|" * len(spec.laws)]
    for text, match in groups:
        cells = []
        for law in spec.laws:
            at = [r for r in rows if r["law"] == law and was_run(r) and match(num(r, col), r)]
            cells.append(f"{sum(flag(r, 'success') for r in at)}/{len(at)}")
        lines.append(f"| {text} | " + " | ".join(cells) + " |")
    return lines


def write_summary(spec: SweepSpec, rows: list[dict], out: pathlib.Path,
                  figures: list[pathlib.Path], ran: int, wall_s: float, engine: str) -> None:
    """OUT/summary.md: the spec, per law the successes and the error ranges, per parameter
    value the successes, the cases the rig refuses, the runs that raised, the figures."""
    lines = [f"# Sweep {spec.path.name}", "",
             f"- base scenario: `{spec.base}`; vision `{spec.vision}`; laws "
             f"{', '.join(spec.laws)}",
             f"- fixed: {', '.join(f'`{k} = {v!r}`' for k, v in spec.fixed.items()) or 'none'}",
             f"- varied: {', '.join(f'`{k}`' for k in spec.grid_keys + spec.random_keys)}",
             f"- {len(spec.cases)} cases x {len(spec.laws)} laws = {len(rows)} rows; "
             f"{sum(1 for c in spec.cases if c.refused)} cases refused by the rig at their "
             f"start (not run); {ran} runs made now in {wall_s:.0f} s ({engine})",
             f"- success: final pixel error < {SUCCESS_PIXEL_PX:g} px and final force error < "
             f"{SUCCESS_FORCE_N:g} N (means over the last 0.5 s), not diverged, no safety stop",
             "", "| law | successes / cases | final px (median / max) | final N (median / max) "
             "| peak force max [N] | diverged | refused | raised |",
             "|---|---|---|---|---|---|---|---|"]
    for law in spec.laws:
        mine = [r for r in rows if r["law"] == law]
        ok = [r for r in mine if was_run(r)]
        n_refused = sum(1 for r in mine if r.get("refused"))
        px = sorted(num(r, "pixel_error_final_px") for r in ok)
        fN = sorted(num(r, "force_error_final_N") for r in ok)
        lines.append(
            f"| {law} | {sum(flag(r, 'success') for r in mine)}/{len(mine)} | "
            f"{_median(px):.3g} / {max(px, default=math.nan):.3g} | "
            f"{_median(fN):.3g} / {max(fN, default=math.nan):.3g} | "
            f"{max((num(r, 'force_max_N') for r in ok), default=math.nan):.3g} | "
            f"{sum(flag(r, 'diverged') for r in ok)} | {n_refused} | "
            f"{len(mine) - len(ok) - n_refused} |")
    if spec.param_columns:
        lines += ["", "## Where each law succeeds", "",
                  "The range of each parameter over the successful runs:", "",
                  "| parameter | " + " | ".join(spec.laws) + " |",
                  "|---|" + "---|" * len(spec.laws)]
        for col in [c for c in spec.param_columns if not seen_by_sight(spec, rows, c)]:
            cells = []
            for law in spec.laws:
                vals = [num(r, col) for r in rows if r["law"] == law and flag(r, "success")]
                cells.append(_range([v for v in vals if math.isfinite(v)]))
            lines.append(f"| {label(col)} | " + " | ".join(cells) + " |")
        for col in varying_sight(rows):
            cells = []
            for law in spec.laws:
                vals = [num(r, col) for r in rows if r["law"] == law and flag(r, "success")]
                vals = [v for v in vals if math.isfinite(v)]
                cells.append(f"{min(vals):.4g} .. {max(vals):.4g}" if vals else "none")
            name = SIGHT_LABELS[col].replace("|", "\\|")  # one table cell
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for col in by_columns(spec, rows):
        lines += _by_table(spec, rows, col)
    lines += _touch_down(spec, rows)
    refused = [r for r in rows if r.get("refused") and r["law"] == spec.laws[0]]
    if refused:
        lines += ["", "## Refused by the rig at their start (not run)", ""]
        lines += [f"- case {r['case']} (" + ", ".join(f"{k} = {_text(r[k])}"
                                                    for k in spec.param_columns)
                  + f"): {r['refused']}" for r in refused]
    raised = [r for r in rows if r["error"]]
    if raised:
        lines += ["", "## Runs that raised", ""]
        lines += [f"- case {r['case']} ({r['case_id']}), {r['law']}: {r['error']}"
                  for r in raised]
    if figures:
        lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
