"""Controller benchmark: the cost of one 1 kHz control step, and the headless real-time factor.

    python benchmarks/bench_controller.py [--quick] [--reps N] [--runs N] [--seconds S]

Times, on the default scenario's state 3 s into the run (the tool pressing on the surface):

  (a) the raw Pinocchio calls one step needs, called bare (exactly those `robot.terms` makes)
  (b) `robot.terms`  (c) the HVFC law  (d) the torque guard
  (e) the controller step b + c + d through the public functions, and its ratio to (a)
  (e') the step as the loop runs it: `robot.terms`, the tick's measurements written into
      the step's TICK record, and `compiled.controller_step` (zeta, the shaped f_d, F_d,
      the law, the marker-loss handling, the safety layer, the guard and the log row, in
      one compiled call)
  (e'') `robot.terms` and the controller's whole Python step (`Controller.step`)
  (e''') the compiled call of the loop's simulated tick (`compiled.simulated_step`: F_e off
      the plant's wrist sensor, the row's truth, then (e')'s step), after `robot.terms`
  (h) a peer: an operational-space loop body with mjctrl's math on the same Panda and
      state (peer_opspace.py), and how many times (e') it takes
  (g) the headless tick (`Loop.tick`, projected vision, pressing, no log) against its floor:
      mj_step in contact (its state put back after each step, as bench_rig.py does), the
      raw Pinocchio calls (a) and the compiled call of (e''') without `robot.terms`; the
      real-time factor each would give
  (f) the headless real-time factor of `runner.run` on assets/scenarios/default.toml with
      projected vision, and with rendered vision read out as the window around the last
      detection (`hvfc run`'s default) and as full frames (median of `--runs` runs).

Each micro-figure is the median over `--reps` batches of `--batch` calls
(`time.perf_counter` around each batch, divided by the batch size), after warm-up; the
batches of all figures are interleaved. In (c) and (e) the law computes zeta itself (the
loop computes it once, for F_d, and passes it). The [refs] column divides by the time of a
numpy add of two 7-vectors measured alongside: on a shared virtual machine the speed changes
in steps (up to 2x here), and figures in refs stay comparable across them.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
from peer_opspace import OpSpaceBody  # noqa: E402

from hvfc_viewer.control.compiled import controller_step, simulated_step  # noqa: E402
from hvfc_viewer.control.law import Measurements, References, desired_force, hvfc  # noqa: E402
from hvfc_viewer.paths import ASSETS_DIR  # noqa: E402
from hvfc_viewer.rig.world import TOOL_SITE  # noqa: E402
from hvfc_viewer.sim.loop import Loop  # noqa: E402
from hvfc_viewer.sim.runner import run  # noqa: E402
from hvfc_viewer.sim.scenario import load_scenario  # noqa: E402

DEFAULT = ASSETS_DIR / "scenarios" / "default.toml"
LWA = pin.LOCAL_WORLD_ALIGNED
TARGETS = {"step_us": 25.0, "ratio": 4.0, "loop_ratio": 2.0, "peer_speedup": 3.0,
           "rtf_project": 15.0, "rtf_render": 2.5}


def raw_pinocchio(m, d, f, q, dq) -> None:
    """The Pinocchio calls `PandaModel.terms` makes, bare (no copies, no Python around)."""
    pin.crba(m, d, q)
    pin.computeGeneralizedGravity(m, d, q)
    pin.computeCoriolisMatrix(m, d, q, dq)
    pin.updateFramePlacement(m, d, f)
    pin.getFrameJacobian(m, d, f, LWA)
    pin.getFrameJacobianTimeVariation(m, d, f, LWA)


def _site_quat(data, site_id: int) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, data.site_xmat[site_id])
    return quat


def per_call_us(fns: dict, reps: int, batch: int, warmup: int = 200) -> dict[str, float]:
    """Median wall time of one call [us] of each function: median over `reps` batches of
    `batch` calls. The functions' batches are interleaved (round robin), so a change in the
    machine's load (other processes on the 2 cores) affects all figures alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    clock = time.perf_counter
    for _ in range(reps):
        for k, fn in fns.items():
            t0 = clock()
            for _ in range(batch):
                fn()
            times[k].append(clock() - t0)
    return {k: statistics.median(v) / batch * 1e6 for k, v in times.items()}


def pressing_state(seconds: float = 3.0):
    """A loop advanced `seconds` into the default scenario, and the law's inputs there."""
    loop = Loop.from_scenario(load_scenario(DEFAULT), vision="project", log=False)
    for _ in range(int(round(seconds / loop.dt))):
        loop.tick()
    plant, robot, cam = loop.plant, loop.robot, loop.camera
    q, dq = plant.data.qpos.copy(), plant.data.qvel.copy()
    F_e, tau_e = plant.wrist_force(), plant.external_torque()
    terms = robot.terms(q, dq)
    p = cam.project(terms.x)[:2]
    p_d = np.array(loop.target(plant.time), float)
    zeta = cam.ray(0.5 * (p + p_d))
    meas = Measurements(q, dq, p, F_e, tau_e)
    ref = References(p_d, desired_force(F_e, zeta, loop.f_d), loop.q_d)
    return loop, q, dq, terms, meas, ref


def real_time_factor(vision: str, seconds: float, runs: int,
                     readout: str = "window") -> tuple[float, list[float]]:
    sc = dataclasses.replace(load_scenario(DEFAULT), duration=seconds)
    rtfs = [run(sc, vision=vision, readout=readout)["real_time_factor"] for _ in range(runs)]
    return statistics.median(rtfs), rtfs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="fewer repetitions: --reps 300 --runs 1 --seconds 3")
    ap.add_argument("--reps", type=int, default=3000, help="batches per micro-figure")
    ap.add_argument("--batch", type=int, default=20, help="calls per batch")
    ap.add_argument("--runs", type=int, default=3, help="headless runs per vision mode")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--no-rtf", action="store_true", help="skip the headless runs")
    args = ap.parse_args()
    if args.quick:
        args.reps, args.runs, args.seconds = 300, 1, 3.0

    loop, q, dq, terms, meas, ref = pressing_state()
    robot, gains, cam, guard = loop.robot, loop.gains, loop.camera, loop.guard
    m, d, f = robot.model, robot.data, robot.tool_frame_id

    def step():
        t = robot.terms(q, dq)
        guard(hvfc(t, meas, ref, gains, cam).tau)

    tau = hvfc(terms, meas, ref, gains, cam).tau
    c = loop.controller  # its compiled step's records, called here directly
    params, state, tick = c._params.buf, c._state.buf.copy(), c._tick.buf
    row = loop._row.copy()
    still = np.zeros(2)
    saved = c.save_state()

    def loop_step():
        t = robot.terms(q, dq)
        c._write_tick(meas.p, True, meas.F_e, meas.tau_e, ref.p_d, still)
        controller_step(t.J, t.M, t.C, t.dJ, t.g, t.x, q, dq, tick, params, state, row)

    records, sensors = c._records.buf.copy(), loop._sensors  # (a copy: the loop's own stay)

    def simulated(t):
        simulated_step(t.J, t.M, t.C, t.dJ, t.g, t.x, q, dq, *sensors, records, row)

    ticking = pressing_state()[0]  # a loop of its own, ticked on
    plant = ticking.plant
    md, qc, tau_c = plant.model, copy.copy(plant.data), plant.data.ctrl.copy()
    q_c = qc.qpos.copy()

    def contact_step():
        qc.ctrl[:] = tau_c
        mujoco.mj_step(md, qc)
        qc.qpos[:] = q_c
        qc.qvel[:] = 0.0

    peer_data = copy.copy(plant.data)  # the pressing state, as MuJoCo's last step left it
    tip = plant.tool_position()
    peer = OpSpaceBody(md, peer_data, TOOL_SITE, tip + np.array([0.05, 0.0, 0.0]),
                       _site_quat(peer_data, md.site(TOOL_SITE).id), ticking.q_d)

    def controller_step_python():
        c.step(0.0, robot.terms(q, dq), q, dq, meas.p, True, meas.F_e, meas.tau_e, ref.p_d,
               still, row)
    v7, w7 = q.copy(), dq.copy()
    us = per_call_us({
        "ref": lambda: v7 + w7,
        "a": lambda: raw_pinocchio(m, d, f, q, dq),
        "b": lambda: robot.terms(q, dq),
        "c": lambda: hvfc(terms, meas, ref, gains, cam),
        "d": lambda: guard(tau),
        "e": step,
        "l": loop_step,
        "s": controller_step_python,
        "y": lambda: simulated(robot.terms(q, dq)),
        "z": lambda: simulated(terms),
        "mj": contact_step,
        "tick": ticking.tick,
        "peer": peer,
    }, args.reps, args.batch)
    c.restore_state(saved)
    a, b, c, g, e, lp = (us[k] for k in "abcdel")
    reps, batch = args.reps, args.batch

    r = us["ref"]
    print(f"load average (1 min) {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
          f"reference: numpy add of two 7-vectors {r:.3f} us")
    print(f"controller step, median of {reps} x {batch} calls       [us]  [refs]  (target)")
    print(f"  (a) raw Pinocchio calls          {a:7.2f} {a / r:6.1f}")
    print(f"  (b) robot.terms                  {b:7.2f} {b / r:6.1f}")
    print(f"  (c) law (hvfc)                   {c:7.2f} {c / r:6.1f}")
    print(f"  (d) torque guard                 {g:7.2f} {g / r:6.1f}")
    print(f"  (e) controller step b+c+d        {e:7.2f} {e / r:6.1f}  "
          f"(<= {TARGETS['step_us']:g} us)")
    print(f"      b + c + d, each alone        {b + c + g:7.2f} {(b + c + g) / r:6.1f}")
    print(f"      ratio e / a                  {e / a:7.2f}         (<= {TARGETS['ratio']:g})")
    print(f"  (e') the loop's step             {lp:7.2f} {lp / r:6.1f}  "
          f"(<= {TARGETS['step_us']:g} us)")
    print(f"      ratio e' / a                 {lp / a:7.2f}         "
          f"(<= {TARGETS['loop_ratio']:g})")
    sp = us["s"]
    print(f"  (e'') Controller.step            {sp:7.2f} {sp / r:6.1f}")
    y = us["y"]
    print(f"  (e''') the simulated tick's call {y:7.2f} {y / r:6.1f}")
    h = us["peer"]
    print(f"  (h) an operational-space loop    {h:7.2f} {h / r:6.1f}  "
          f"body (mjctrl's math: peer_opspace.py)")
    print(f"      ratio h / e'                 {h / lp:7.2f}         "
          f"(>= {TARGETS['peer_speedup']:g})")
    tick_us, floor = us["tick"], us["mj"] + a + us["z"]
    print(f"  (g) the headless tick            {tick_us:7.2f} {tick_us / r:6.1f}  "
          f"{1e3 / tick_us:5.1f}x real time")
    print(f"      its floor: mj_step {us['mj']:.2f} + raw Pinocchio {a:.2f} + the compiled "
          f"call {us['z']:.2f} = {floor:.2f} us, {1e3 / floor:5.1f}x; tick / floor "
          f"{tick_us / floor:.2f}")
    if args.no_rtf:
        return
    print(f"headless real-time factor, {args.seconds:g} s simulated, median of {args.runs} runs")
    for vision, readout, key in (("project", "window", "rtf_project"),
                                 ("render", "window", "rtf_render"),
                                 ("render", "full", "rtf_render")):
        med, rtfs = real_time_factor(vision, args.seconds, args.runs, readout)
        tick_us = 1e3 / med  # [us] wall per 1 ms tick
        runs = ", ".join(f"{x:.2f}" for x in rtfs)
        label = vision if vision == "project" else f"{vision} --readout {readout}"
        print(f"  (f) --vision {label:24s} {med:6.2f} x  (>= {TARGETS[key]:g})  "
              f"{tick_us:6.1f} us/tick   runs: {runs}")


if __name__ == "__main__":
    main()
