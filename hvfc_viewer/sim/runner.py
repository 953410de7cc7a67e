"""Headless runs of a scenario: as fast as the machine allows (a real robot: at its own
1 kHz), with metrics and logs.

On a real robot (`robot="franka://HOST"`) the metrics of the simulator's truth (the true
contact force, contact, tau_e's error) are None: there is none; its own figures are added
(`robot_metrics`: missed deadlines, the compute per tick, the torque's largest rate)."""

from __future__ import annotations

import pathlib
import time

import numpy as np

from ..control.law import GRAZING
from ..rig.sensors import LowPass
from .loop import WINDOW_PX, Loop
from .record import save_record
from .scenario import Scenario

FINAL_WINDOW = 0.5  # [s] the "final" errors are means over the run's last half second
IMPACT_WINDOW = 0.5  # [s] the first touch's peak: from the first contact until the force
# reference could have ramped to f_d (f_d / ramp) and this long after
FT_VIEW_HZ = 100.0  # [Hz] the low-pass of `force_error_max_filtered_N`: a real F/T
# driver's view of the force (2nd-order Butterworth, rig.sensors.LowPass)


def force_errors_since_contact(a: dict, dt: float) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray]:
    """| ||F_e|| - ||F_d|| | per tick, raw and through an F/T driver's 100 Hz low-pass (the
    norms the paper's Fig. 4b compares; F_e the true contact force, F_d as the law got it),
    and the mask of the ticks from the first contact on (none if it never touches)."""
    touched = np.flatnonzero(np.asarray(a["contact"]) > 0.5)
    since = np.zeros(len(a["t"]), bool)
    if touched.size:
        since[touched[0]:] = True
    F_d_norm = np.linalg.norm(a["F_d"], axis=1)
    raw = np.abs(np.linalg.norm(a["F_e_true"], axis=1) - F_d_norm)
    filtered = np.abs(np.linalg.norm(_lowpass(a["F_e_true"], dt), axis=1) - F_d_norm)
    return raw, filtered, since


def _lowpass(x: np.ndarray, dt: float) -> np.ndarray:
    """(n, k) samples through the F/T driver's low-pass, at rest on the first sample."""
    if not len(x):
        return x.copy()
    f = LowPass(x.shape[1], FT_VIEW_HZ, dt)
    f.reset(x[0])
    return np.array([f(row) for row in x])


def robot_metrics(loop: Loop) -> dict:
    """What the robot's side saw: the control ticks it ran without a fresh command
    (`missed_deadlines`); the loop's compute per tick from read() returning to write()
    [ms] (p50, p99, max on the wall clock, every tick; p50, p99 on the loop thread's CPU
    clock, one tick in `events.CPU_EVERY`: reading it is a system call); the
    largest torque rate of the logged commands [N m/s]; the robot's error that stopped the
    run (None); its URL."""
    compute, cpu = loop.compute.times() * 1e3, loop.compute.times(cpu=True) * 1e3
    a = loop.log.arrays() if loop.log is not None and loop.log.n else None
    rate = (float(np.max(np.abs(np.diff(a["tau"], axis=0)))) / loop.dt
            if a is not None and len(a["t"]) > 1 else 0.0)
    def pct(x, p):
        return float(np.percentile(x, p)) if x.size else 0.0

    return {"robot": loop.robot_url, "dry_run": loop.dry_run,
            "missed_deadlines": int(loop.arm.missed_deadlines),
            "compute_p50_ms": pct(compute, 50), "compute_p99_ms": pct(compute, 99),
            "compute_max_ms": pct(compute, 100), "compute_cpu_p50_ms": pct(cpu, 50),
            "compute_cpu_p99_ms": pct(cpu, 99),
            "torque_rate_max_Nm_s": rate, "robot_error": loop.robot_error}


TRUTH_METRICS = ("force_error_final_N", "force_error_max_N", "force_error_max_filtered_N",
                 "force_max_N", "impact_force_max_N", "first_contact_t", "contact_fraction",
                 "contact_losses_hz", "link_contact_fraction", "tau_e_error_rms_Nm")


def compute_metrics(loop: Loop, wall_s: float) -> dict:
    """The run's figures; a real robot's (its log's truth NaN) without them (None)."""
    import warnings

    with warnings.catch_warnings():  # a real robot's NaN truth: its figures None below
        warnings.simplefilter("ignore", RuntimeWarning)
        metrics = _metrics(loop, wall_s)
    truth = loop.log.arrays()["F_e_true"]
    if len(truth) and np.all(np.isnan(truth)):
        metrics.update(dict.fromkeys(TRUTH_METRICS))
    return metrics


def _metrics(loop: Loop, wall_s: float) -> dict:
    """The run's figures from its log, in metrics.json's order."""
    a = loop.log.arrays()
    t = a["t"]
    after = t >= loop.scenario.metrics_start  # the ticks the figures judge
    if not after.any():
        after = np.ones_like(t, bool)
    final = t >= t[-1] - FINAL_WINDOW
    e_px = np.linalg.norm(a["p_true"] - a["p_d"], axis=1)
    n = np.array(loop.scenario.scene.surface.normal)
    zeta_n_min = np.min(np.abs(a["zeta"][after] @ n))
    unstable = loop.plant.unstable  # the physics failed (the plant froze): diverged
    return {
        "pixel_error_final_px": float(np.mean(e_px[final])),
        "pixel_error_rms_px": float(np.sqrt(np.mean(e_px[after] ** 2))),
        "pixel_error_max_px": float(np.max(e_px[after])),
        **_force_metrics(loop, a, final),
        "force_bound_N": float(loop.force_bound),
        **_contact_metrics(loop, a, after),
        "tau_h_max_Nm": float(np.max(np.linalg.norm(a["tau_h"][after], axis=1))),
        "tau_max_Nm": float(np.max(np.abs(a["tau"]))),
        "tau_max_ratio": float(np.max(np.abs(a["tau"]) / np.abs(loop.guard.limits))),
        "zeta_dot_n_min": float(zeta_n_min),
        "surface_tilt_deg": float(np.degrees(np.arccos(np.clip(n[2], -1.0, 1.0)))),
        "grazing": bool(zeta_n_min < GRAZING),
        "marker_lost_frames": int(loop.marker_lost_frames),
        "safety_stops": int(loop.safety_stops),
        "safety_reason": loop.safety_reason,
        "safety_active_fraction": float(np.mean(a["safety"] > 0)),
        "tau_e_error_rms_Nm": float(np.sqrt(np.mean(np.sum(
            (a["tau_e"] - a["tau_e_true"]) ** 2, axis=1)))),
        "refused_commands": int(loop.guard.rejected),
        "diverged": _diverged(loop, a, e_px[after]),
        "simulation_unstable": unstable,  # None, or why and when (rig/plant.py)
        "real_time_factor": float(t[-1] + loop.dt) / wall_s if wall_s > 0 else float("inf"),
        "steps": int(loop.steps),
        "law": loop.law_name,
        "vision": loop.vision,
        "readout": loop.readout,
    }


def _force_metrics(loop: Loop, a: dict, final: np.ndarray) -> dict:
    """The contact force's figures: its error to f_d (over the last half second, its
    largest since the first contact, raw and as an F/T driver sees it), its peak, the first
    touch's peak and time. F_e is the true contact force, not the controller's noisy or
    filtered reading."""
    sc, t = loop.scenario, a["t"]
    F_norm = np.linalg.norm(a["F_e_true"], axis=1)
    e_f = np.abs(F_norm - loop.f_d)
    touched = np.flatnonzero(a["contact"] > 0.5)
    first = t[touched[0]] if touched.size else float("nan")
    impact = (t >= first) & (t <= first + sc.force.f_d / sc.force.ramp + IMPACT_WINDOW)
    e_fd, e_fd_filtered, since = force_errors_since_contact(a, loop.dt)
    return {
        "force_error_final_N": float(np.mean(e_f[final])),
        "force_error_max_N": float(np.max(e_fd[since]) if since.any() else np.max(e_f)),
        "force_error_max_filtered_N": float(np.max(e_fd_filtered[since]) if since.any()
                                            else np.max(e_f)),
        "force_max_N": float(np.max(F_norm)),
        "impact_force_max_N": float(np.max(F_norm[impact])) if touched.size else 0.0,
        "first_contact_t": float(first),
    }


def _contact_metrics(loop: Loop, a: dict, after: np.ndarray) -> dict:
    """The marker's contact over the judged ticks: the fraction in contact, its losses a
    second, and the fraction with another part of the robot touching the world."""
    t = a["t"]
    c = a["contact"][after] > 0.5
    span = max(float(t[after][-1] - t[after][0]) + loop.dt, loop.dt)
    return {
        "contact_fraction": float(np.mean(a["contact"][after])),
        "contact_losses_hz": float(np.count_nonzero(c[:-1] & ~c[1:])) / span,
        "link_contact_fraction": float(np.mean(a["link_contact"][after])),
    }


def _diverged(loop: Loop, a: dict, e_px_judged: np.ndarray) -> bool:
    """A non-finite command or posture, an unstable plant, a refused command, or the tip
    more than half the image away from its target."""
    cam = loop.camera
    finite = bool(np.all(np.isfinite(a["tau"])) and np.all(np.isfinite(a["q"])))
    return bool(not finite or loop.plant.unstable is not None or loop.guard.rejected > 0
                or bool(np.nanmax(e_px_judged) > max(cam.width, cam.height) / 2))


def run(scenario: Scenario, vision: str = "render", law: str | None = None,
        duration: float | None = None, out: str | pathlib.Path | None = None,
        readout: str = "window", robot=None, dry_run: bool = False) -> dict:
    """Run `scenario` headless; write its record (sim/record.py: log.npz, log.csv,
    events.json, frames.csv, metrics.json) to `out` if given.

    `readout` (rendered vision): "window" renders only the window around the last
    detection (the full frame when the marker is not in it), "full" every full frame.
    `robot`: None the MuJoCo plant, "franka://HOST" a Franka (or a `Robot`): the robot
    moves to the scenario's start first (not logged); a robot error or a lost connection
    ends the run in a safe stop, and its record holds every tick up to it.
    """
    if duration is not None:
        import dataclasses

        scenario = dataclasses.replace(scenario, duration=float(duration))
    loop = Loop.from_scenario(scenario, vision=vision, law=law, readout=readout,
                              robot=robot, dry_run=dry_run)
    steps = int(round(scenario.duration / loop.dt))
    try:
        if vision == "render":  # set-up, like building the model: the renderers' GL contexts
            loop.plant.render()  # and the scene's upload (~0.2 s), made by the first frame
            if readout == "window":
                loop.plant.render_window(0, 0, WINDOW_PX)
        tick = loop.tick
        if loop.simulated:
            t0 = time.perf_counter()
            for _ in range(steps):
                tick()
        else:
            while loop.starting and loop.robot_error is None:
                tick()
            t0 = time.perf_counter()
            while loop.steps < steps and loop.robot_error is None:
                tick()
            loop.arm.close()  # the motion finished now, not after the metrics and record
        wall = time.perf_counter() - t0
        if loop.log.n == 0:  # the robot stopped before the scenario's first tick
            raise RuntimeError(f"the run on {loop.robot_url} stopped before it began: "
                               f"{loop.robot_error}")
        metrics = compute_metrics(loop, wall)
        metrics.update(robot_metrics(loop))
        if out is not None:
            out = pathlib.Path(out)
            save_record(loop, out, metrics)
    finally:
        loop.close()
    return metrics
