"""The experiments' figures (PNG, matplotlib's object API: no global state, no display).

`case1_figure` is the paper's Fig. 4 (pixel paths on the camera image, ||F_e|| raw and
low-passed, the pixel error), `case2_figure` its Fig. 5 (snapshots, q, ||tau_h||, F_z, u, v).
Each panel has a title, axes with units and a legend, so that it reads on its own.
"""

from __future__ import annotations

import pathlib

import numpy as np
from matplotlib.figure import Figure

from . import signals
from .signals import SETTLED_WINDOW_S

DPI = 100
LAW_COLOURS = {"hvfc": "tab:blue", "pvfc": "tab:red"}
LAW_LABELS = {"hvfc": "HVFC", "pvfc": "PVFC"}
PAPER_FORCE_BOUND_N = 1.5  # Case 1: max | ||F_e|| - ||F_d|| |
PAPER_PIXEL_BOUND_PX = 5.0  # Case 2: u and v each within 5 px
PAPER_FZ_BOUND_N = 2.0  # Case 2: F_z within 2 N
PAPER_TAU_H_BOUND_NM = 8.0  # Case 2: ||tau_h|| < 8 Nm
PAPER_MUCH_CLOSER = 0.8  # Case 1, "much closer": HVFC's RMS pixel error <= this x PVFC's


def _save(fig: Figure, path: str | pathlib.Path) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


def _paths_box(paths: list[np.ndarray], width: int, height: int, margin: float = 35.0):
    pts = np.vstack([p[np.isfinite(p[:, 0])] for p in paths])
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    return (max(lo[0], -0.5), min(hi[0], width - 0.5)), (max(lo[1], -0.5), min(hi[1], height - 0.5))


LINK_TOUCH = "tab:purple"


def _mark_link_contact(ax, log: dict) -> None:
    """Shade the ticks where another part of the robot (the hand's edge, a link) touches
    the world (`link_contact`), with its share of the run in the legend."""
    touch = np.asarray(log["link_contact"]).ravel() > 0.5
    if not touch.any():
        return
    t = np.asarray(log["t"])
    ax.fill_between(t, 0, 1, where=touch, transform=ax.get_xaxis_transform(),
                    color=LINK_TOUCH, alpha=0.25, lw=0, step="mid",
                    label=f"a link touching the surface ({100 * np.mean(touch):.1f} % of "
                          "the ticks shown)")


def case1_figure(path, runs: dict, frame: np.ndarray, scenario, zoom_s: float = 0.25
                 ) -> pathlib.Path:
    """Fig. 4 of the paper for both laws' runs (`experiments.LawRun` by law), its panels in
    reading order: (a) the pixel paths and the desired ellipse over a camera frame, (b) and
    (c) ||F_e|| raw and through the F/T driver's low-pass with ||F_d|| and the paper's bound,
    HVFC then PVFC, with the ticks where another part of the robot touches the world (the
    log's `link_contact`) marked, (d) a `zoom_s` s close-up of (b), (e) the pixel error."""
    fig = Figure(figsize=(16, 9.5), layout="constrained")
    gs = fig.add_gridspec(3, 2, width_ratios=[1.05, 1.0])
    mu, f_d = scenario.scene.surface.friction, scenario.force.f_d
    fig.suptitle(f"Case 1 (the paper's Fig. 4): ellipse in the image at "
                 f"{scenario.target.ellipse_omega:g} rad/s on a slope with friction "
                 f"mu = {mu:g}, f_d = {f_d:g} N along the measured force; paper's gains, "
                 f"{runs['hvfc'].metrics['vision']} vision at {scenario.scene.camera.fps:g} fps",
                 fontsize=13)
    hv = runs["hvfc"].log
    t = hv["t"]
    start = scenario.target.start
    metrics_start = scenario.metrics_start

    # (a) the pixel paths over the camera frame
    ax = fig.add_subplot(gs[0:2, 0])
    ax.imshow(frame, interpolation="nearest", alpha=0.8)
    lap = (t >= start) & (t < start + 2 * np.pi / abs(scenario.target.ellipse_omega or 1.0))
    ax.plot(hv["p_d"][lap, 0], hv["p_d"][lap, 1], "--", color="white", lw=2.2,
            label="desired ellipse p_d")
    paths = [hv["p_d"][lap]]
    for law, r in runs.items():
        sel = r.log["t"] >= start
        p = r.log["p_true"][sel]
        paths.append(p)
        ax.plot(p[:, 0], p[:, 1], color=LAW_COLOURS[law], lw=1.3,
                label=f"{LAW_LABELS[law]} tool tip (RMS error "
                      f"{r.metrics['pixel_error_rms_px']:.1f} px)")
    p0 = hv["p_true"][0]
    ax.plot(p0[0], p0[1], "o", color="yellow", ms=6, label="tool tip at t = 0")
    (x0, x1), (y0, y1) = _paths_box(paths + [hv["p_true"][:1]], frame.shape[1], frame.shape[0])
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)  # image rows grow downward
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_title(f"(a) Pixel paths from t = {start:g} s over the camera frame at the end "
                 "of the HVFC run")
    ax.legend(loc="lower left", fontsize=9, framealpha=0.85)

    # (b) ||F_e||, raw and low-passed, per law
    hz = signals.FT_LOWPASS_HZ
    for row, (law, r) in enumerate(runs.items()):
        ax = fig.add_subplot(gs[row, 1])
        panel = "bc"[row]
        lt = r.log["t"]
        raw = np.linalg.norm(r.log["F_e"], axis=1)
        filt = np.linalg.norm(signals.lowpass(r.log["F_e"], hz, float(lt[1] - lt[0])), axis=1)
        fd = np.linalg.norm(r.log["F_d"], axis=1)
        touched = signals.after_first_contact(r.log)
        ax.fill_between(lt, fd - PAPER_FORCE_BOUND_N, fd + PAPER_FORCE_BOUND_N, where=touched,
                        color="tab:green", alpha=0.15, lw=0,
                        label=f"paper's bound ||F_d|| +/- {PAPER_FORCE_BOUND_N:g} N "
                              "(for the low-passed ||F_e||)")
        ax.plot(lt, raw, color="0.65", lw=0.5, label="||F_e|| raw (1 kHz)")
        ax.plot(lt, filt, color=LAW_COLOURS[law], lw=1.0,
                label=f"||F_e|| through the {hz:g} Hz low-pass")
        ax.plot(lt, fd, "k--", lw=1.0, label="||F_d|| (f_d, shaped at touch-down)")
        _mark_link_contact(ax, r.log)
        m = r.metrics
        ax.set_title(f"({panel}) {LAW_LABELS[law]}: ||F_e||; max error from first contact on: "
                     f"{m['force_error_max_N']:.2f} N raw, "
                     f"{m['force_error_max_filtered_N']:.2f} N low-passed")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("||F_e|| [N]")
        ax.set_ylim(0.0, max(12.0, 1.1 * float(np.max(raw))))
        ax.set_xlim(lt[0], lt[-1])
        ax.legend(loc="lower right", fontsize=8, ncol=2, framealpha=0.85)

    # (e) the pixel error
    ax = fig.add_subplot(gs[2, 1])
    for law, r in runs.items():
        e = np.linalg.norm(r.log["p_true"] - r.log["p_d"], axis=1)
        ax.plot(r.log["t"], e, color=LAW_COLOURS[law], lw=1.0,
                label=f"{LAW_LABELS[law]}: RMS {r.metrics['pixel_error_rms_px']:.1f} px "
                      f"from t = {metrics_start:g} s")
    ax.axvline(metrics_start, color="0.4", ls=":", lw=1.0, label="metrics start")
    ax.set_title("(e) Pixel error ||p - p_d|| of the tool tip")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||p - p_d|| [px]")
    ax.set_xlim(t[0], t[-1])
    ax.legend(loc="lower right", fontsize=9)

    # (d) a close-up of (b): single-tick losses of contact, the link touching
    ax = fig.add_subplot(gs[2, 0])
    z0 = min(max(metrics_start, t[0]), max(t[-1] - zoom_s, t[0]))
    w = (t >= z0) & (t <= z0 + zoom_s)
    raw = np.linalg.norm(hv["F_e"], axis=1)
    filt = np.linalg.norm(signals.lowpass(hv["F_e"], hz, float(t[1] - t[0])), axis=1)
    lost = w & (hv["contact"] < 0.5)
    ax.vlines(t[lost], 0, 12, color="tab:orange", lw=3, alpha=0.45,
              label="a tick without contact (simulator)")
    ax.step(t[w], raw[w], where="mid", color="0.35", lw=0.8, label="||F_e|| raw (1 kHz)")
    ax.plot(t[w], filt[w], color=LAW_COLOURS["hvfc"], lw=1.4,
            label=f"||F_e|| through the {hz:g} Hz low-pass")
    ax.axhline(f_d, color="k", ls="--", lw=1.0, label=f"f_d = {f_d:g} N")
    _mark_link_contact(ax, {k: hv[k][w] for k in ("t", "link_contact")})
    m = runs["hvfc"].metrics
    ax.set_title(f"(d) HVFC, {zoom_s:g} s of (b): contact lost "
                 f"{m['contact_losses_hz']:.0f} times/s, "
                 f"{100 * (1 - m['contact_fraction']):.1f} % of ticks")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||F_e|| [N]")
    ax.set_ylim(0, 12)
    ax.legend(loc="lower right", fontsize=8, ncol=2, framealpha=0.85)
    return _save(fig, path)


def case2_figure(path, log: dict, snapshots: list, scenario, window: tuple[float, float],
                 metrics: dict) -> pathlib.Path:
    """Fig. 5 of the paper: snapshots before, during and after the hand's drag, then q,
    ||tau_h||, F_z, u and v, each with its desired value, and the hand's force. Every time
    panel marks when the regulation settled, the window of its settled values and the
    hand's; the paper's bounds are drawn about the settled values (`metrics`:
    `experiments.case2_metrics`)."""
    fig = Figure(figsize=(16, 11), layout="constrained")
    n = max(1, len(snapshots))
    gs = fig.add_gridspec(3, 12, height_ratios=[1.05, 1, 1])
    hand = scenario.disturbances[0]
    f_zd = scenario.force.f_d
    fig.suptitle(f"Case 2 (the paper's Fig. 5): HVFC holds p_d and F_zd = {f_zd:g} N while a "
                 f"hand drags panda_link{hand.link} away and back ({hand.profile} pull, "
                 f"peak {np.linalg.norm(hand.force):g} N, {hand.start:g}-{hand.stop:g} s); "
                 "paper's gains\n(a): the orange arrow is the hand's pull on "
                 f"panda_link{hand.link}, the blue ball where the link's centre was when the "
                 "hand began", fontsize=13)
    t = log["t"]
    span = 12 // n
    for i, (label, ts, img) in enumerate(snapshots):
        ax = fig.add_subplot(gs[0, i * span:(i + 1) * span])
        ax.imshow(img)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"(a) {label}, t = {ts:.2f} s", fontsize=10)

    settled = metrics.get("settled_at_s")
    rest_s = window[0] - SETTLED_WINDOW_S

    def shade(ax):
        ax.axvspan(window[0], window[1], color="tab:orange", alpha=0.12, lw=0,
                   label="hand acting")
        ax.axvspan(rest_s, window[0], color="tab:cyan", alpha=0.25, lw=0,
                   label="settled values (their mean)")
        if settled is not None:
            ax.axvline(settled, color="tab:cyan", ls=":", lw=1.2,
                       label=f"settled from {settled:.2f} s")
        ax.set_xlim(t[0], t[-1])
        ax.set_xlabel("t [s]")

    cells = [gs[1, 0:4], gs[1, 4:8], gs[1, 8:12], gs[2, 0:4], gs[2, 4:8], gs[2, 8:12]]
    ax = fig.add_subplot(cells[0])
    q, q_d = np.rad2deg(log["q"]), np.rad2deg(np.array(log["meta"]["q_d"]))
    for j in range(q.shape[1]):
        line, = ax.plot(t, q[:, j], lw=1.1, label=f"q{j + 1}")
        ax.axhline(q_d[j], color=line.get_color(), ls="--", lw=0.7)
    shade(ax)
    lo, hi = float(np.min(q)), float(np.max(q))
    ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.45 * (hi - lo))  # room for the legend
    ax.set_ylabel("q [deg]")
    ax.set_title("(b) Joint positions q\n(dashed: q_d, the nullspace rest posture)")
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles[:q.shape[1]], labels[:q.shape[1]], loc="upper center", fontsize=7,
              ncol=q.shape[1], columnspacing=0.8, handlelength=1.2)

    ax = fig.add_subplot(cells[1])
    th = np.linalg.norm(log["tau_h"], axis=1)
    ax.plot(t, th, color="tab:purple", lw=1.1, label=f"||tau_h||, max {th.max():.2f} Nm")
    ax.axhline(PAPER_TAU_H_BOUND_NM, color="k", ls="--", lw=1.0,
               label=f"paper's bound {PAPER_TAU_H_BOUND_NM:g} Nm")
    shade(ax)
    ax.set_ylabel("||tau_h|| [Nm]")
    ax.set_title("(c) Interaction torque\n||tau_h|| = ||tau_e + J^T F_e||")
    ax.set_ylim(0, 1.45 * max(PAPER_TAU_H_BOUND_NM, float(th.max())))
    ax.legend(loc="upper left", fontsize=7, ncol=2)

    ax = fig.add_subplot(cells[2])
    fz = -log["F_e"][:, 2]
    fz_s = metrics["settled_F_z_N"]
    ax.fill_between(t, fz_s - PAPER_FZ_BOUND_N, fz_s + PAPER_FZ_BOUND_N, color="tab:green",
                    alpha=0.15, lw=0,
                    label=f"paper's bound: settled F_z +/- {PAPER_FZ_BOUND_N:g} N")
    ax.plot(t, fz, color="tab:brown", lw=1.1, label="F_z = -F_e . z (the push on the surface)")
    ax.axhline(f_zd, color="k", ls="--", lw=1.0, label=f"F_zd = {f_zd:g} N")
    shade(ax)
    ax.set_ylabel("F_z [N]")
    ax.set_ylim(0, max(12.0, 1.1 * float(np.max(fz))))
    ax.set_title(f"(d) Contact force along z\n(hand acting: within "
                 f"{metrics['F_z_deviation_max_N']:.3f} N of the settled F_z)")
    ax.legend(loc="lower right", fontsize=7, ncol=2)

    for k, (cell, axis) in enumerate(zip(cells[3:5], ("u", "v"), strict=True)):
        ax = fig.add_subplot(cell)
        d = log["p_d"][:, k]
        rest = metrics[f"settled_{axis}_px"]
        ax.fill_between(t, rest - PAPER_PIXEL_BOUND_PX, rest + PAPER_PIXEL_BOUND_PX,
                        color="tab:green", alpha=0.15, lw=0,
                        label=f"paper's bound: settled {axis} +/- {PAPER_PIXEL_BOUND_PX:g} px")
        ax.plot(t, log["p_true"][:, k], color="tab:blue", lw=1.1,
                label=f"{axis} of the tool tip")
        ax.plot(t, d, "k--", lw=1.0, label=f"{axis}_d")
        shade(ax)
        ax.set_ylabel(f"{axis} [px]")
        ax.set_ylim(float(np.median(d)) - 3 * PAPER_PIXEL_BOUND_PX,
                    float(np.median(d)) + 3 * PAPER_PIXEL_BOUND_PX)
        ax.set_title(f"({'ef'[k]}) Pixel position {axis}\n(hand acting: within "
                     f"{metrics[f'{axis}_deviation_max_px']:.3f} px of its settled value)")
        ax.legend(loc="lower right", fontsize=7, ncol=2)

    ax = fig.add_subplot(cells[5])
    f_h = np.array([hand.force_at(x) if hand.start <= x < hand.stop else (0.0, 0.0, 0.0)
                    for x in t])
    for k, name in enumerate("xyz"):
        if np.any(f_h[:, k]):
            ax.plot(t, f_h[:, k], lw=1.1, label=f"f_h,{name}")
    shade(ax)
    ax.set_ylabel("f_h [N, world]")
    ax.set_title(f"(g) The hand's pull on panda_link{hand.link}\n(scripted)")
    ax.set_ylim(-1.5 * np.linalg.norm(hand.force), 2.2 * np.linalg.norm(hand.force))
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    return _save(fig, path)


SIDE_COLOURS = {"reference": "0.3", "rig": "tab:blue", "sensor": "tab:cyan", "law": "tab:red",
                "operating point": "tab:olive", "rig fix": "tab:green"}


def _legend_beside(slot, ax) -> None:
    """`ax`'s legend drawn in the empty axes `slot` beside it (the layout then keeps both
    inside the figure)."""
    slot.axis("off")
    handles, labels = ax.get_legend_handles_labels()
    slot.legend(handles, labels, loc="center left", fontsize=8, frameon=False)


def contact_figure(path, study) -> pathlib.Path:
    """Why Case 1 loses contact (`contact.ContactStudy`): (a) the rig alone: how far a
    dragged tip lifts out of the surface against its speed, measured and predicted, beside
    the penetration that carries f_d; (b) how often that contact opens; (c) Case 1 with one
    change at a time: losses of contact per second, with the tool's speed over v_crit."""
    fig = Figure(figsize=(16, 9), layout="constrained")
    gs = fig.add_gridspec(2, 3, width_ratios=[1.0, 0.6, 1.0])
    sc = study.scene
    fig.suptitle("Why Case 1 lost contact on the rig as it was: MuJoCo's soft frictional "
                 f"contact lifts a sliding tip by ~mu (b/k) v_t; mu = {sc['friction']:g}, K = "
                 f"{sc['stiffness_N_m']:g} N/m, f_d = {sc['f_d_N']:g} N", fontsize=13)
    ref = next(v for v in study.variants if v["side"] == "reference")
    ax_lift, ax_loss = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[1, 0])
    for k, d_imp in enumerate(sorted({d["impedance"] for d in study.drags}, reverse=True)):
        rows = [d for d in study.drags if d["impedance"] == d_imp]
        v = np.array([d["sliding_speed_m_s"] for d in rows]) * 100
        colour = ("tab:blue", "tab:green", "tab:purple")[k % 3]
        name = f"solimp d = {d_imp:g}" + (" (the rig's default)" if d_imp == sc["impedance"]
                                         else "")
        ax_lift.plot(v, [d["lift_um"] / 1000 for d in rows], "o", color=colour,
                     label=f"{name}: measured")
        vv = np.linspace(0, max(v) * 1.05, 50)
        slope = rows[0]["predicted_lift_um"] / 1000 / max(rows[0]["speed_m_s"] * 100, 1e-9)
        ax_lift.plot(vv, slope * vv, "-", color=colour, lw=1,
                     label=f"{name}: mu 2 timeconst dampratio^2 v_t")
        ax_lift.axvline(rows[0]["critical_speed_m_s"] * 100, color=colour, ls=":", lw=1.2,
                        label=f"v_crit = {rows[0]['critical_speed_m_s'] * 100:.1f} cm/s")
        ax_loss.plot(v, [d["contact_losses_per_s"] for d in rows], "o-", color=colour,
                     label=name)
    ax_lift.axhline(sc["still_penetration_um"] / 1000, color="k", ls="--", lw=1,
                    label="penetration carrying f_d still, f_d / K")
    for ax in (ax_lift, ax_loss):
        ax.axvspan(ref["sliding_speed_p10_m_s"] * 100, ref["sliding_speed_p90_m_s"] * 100,
                   color="tab:orange", alpha=0.15, lw=0, label="Case 1's tool speed (p10-p90)")
        ax.set_xlabel("sliding speed v_t [cm/s]")
    ax_lift.set_ylim(0, 3.0 * sc["still_penetration_um"] / 1000)
    ax_lift.set_ylabel("lift out of the surface [mm]")
    ax_lift.set_title("(a) The rig alone: a Cartesian controller\npresses f_d and drags "
                      "the tip: the lift", loc="left", fontsize=11)
    _legend_beside(fig.add_subplot(gs[0, 1]), ax_lift)
    ax_loss.set_ylabel("contact losses [1/s]")
    ax_loss.set_title("(b) The rig alone: how often\nthe dragged contact opens", loc="left",
                      fontsize=11)
    _legend_beside(fig.add_subplot(gs[1, 1]), ax_loss)

    ax = fig.add_subplot(gs[:, 2])
    rows = study.variants[::-1]
    y = np.arange(len(rows))
    top = max(max(r["contact_losses_per_s"] for r in rows), 1.0)
    ax.barh(y, [r["contact_losses_per_s"] for r in rows],
            color=[SIDE_COLOURS.get(r["side"], "0.5") for r in rows])
    ax.set_yticks(y, [f"{r['label']}\n[{r['side']}]" for r in rows], fontsize=8)
    for yi, r in zip(y, rows, strict=True):
        ratio = r["sliding_speed_median_m_s"] / r["critical_speed_m_s"]
        ax.text(r["contact_losses_per_s"] + 0.01 * top, yi,
                f"v_t/v_crit {ratio:.2f}, contact {100 * r['contact_fraction']:.1f} %",
                va="center", fontsize=7.5)
    ax.set_xlabel("contact losses per second while wiping\n(t >= metrics start) [1/s]")
    ax.set_xlim(0, 1.75 * top)
    ax.set_title("(c) Case 1, one change at a time\n(v_t: median sliding speed)")
    return _save(fig, path)
