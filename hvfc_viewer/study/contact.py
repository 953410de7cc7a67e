"""Why Case 1 loses contact while it wipes: experiments on the rig and on the law.

While the tool slides with friction, the contact opens for single ticks, ~28 times a second,
and the raw force error reaches f_d. Two sets of runs find the cause:

- `drag`: the rig alone. No vision and no HVFC: a plain Cartesian controller presses the
  tool tip with f_d along the surface normal and drags it along the surface at a set speed.
  It measures how far the tip sits into the surface while still (f_d / stiffness) and while
  sliding, and how often contact is lost.
- `run_variant`: Case 1 with HVFC, one thing changed at a time (`VARIANTS`): MuJoCo's
  solver options, the time step, the Panda's joint friction, the F/T bandwidth in the loop,
  the law (PVFC, F_d's direction, the damping), the operating point.

What they show (numbers in the report, `hvfc experiment contact`): MuJoCo's soft
frictional contact lifts a sliding tip out of the surface by about mu (b / k) v_t, with
b / k = 2 timeconst dampratio^2 of the contact's solref (MuJoCo's documentation: dropping
complementarity lets force and velocity along the normal both be positive; "if an object is
resting on a soft surface with some penetration, and we push it sideways, we would expect it
to move up a bit as it starts sliding"). When that lift exceeds the penetration that carries
f_d, f_d / K, the contact opens; that happens above

    v_crit = f_d sqrt(1 - d) / (2 mu zeta sqrt(K m_eff))                (`critical_speed`)

(d: solimp's impedance, zeta: solref's damping ratio, K: the surface stiffness, m_eff: the
contact's effective mass, see `rig.world.contact_solref`). Case 1's tool slides at ~6 cm/s;
v_crit was ~3 cm/s with the contact critically damped (dampratio 1). The rig now ships
dampratio 0.3 (`rig.scene.SurfaceConfig`), v_crit ~10 cm/s: the study runs on the rig as it
was (`RIG_BEFORE`) to show the cause, and the fix as one of its rows.

These runs change the rig only inside the study (the Plant of a run, or `rig.world`'s
impedance while one is built, `contact_impedance`): the plant's defaults stay as they are.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import tomllib

from ..rig import world
from ..rig.plant import Plant
from ..rig.robot import MARKER_RADIUS, PandaModel
from ..rig.scene import SurfaceConfig
from ..sim.loop import Loop
from ..sim.scenario import resolve_scenario, scenario_from_dict
from . import signals

CASE1 = "case1_ellipse"
# The rig as it was when the losses were found: the contact critically damped. The shipped
# rig's dampratio (rig.scene.SurfaceConfig) is the fix this study led to.
RIG_BEFORE = {"surface.damping_ratio": 1.0}
SHIPPED_DAMPRATIO = SurfaceConfig().damping_ratio
@contextlib.contextmanager
def contact_impedance(d: float | None):
    """Build plants with solimp impedance `d` (the surface stiffness is kept: solref follows
    it, `rig.world.contact_solref`); None leaves the rig's default."""
    if d is None:
        yield
        return
    if not 0.0 < d < 1.0:
        raise ValueError(f"impedance: must be in (0, 1), got {d!r}")
    saved = world.CONTACT_IMPEDANCE
    world.CONTACT_IMPEDANCE = float(d)
    try:
        yield
    finally:
        world.CONTACT_IMPEDANCE = saved


def lift_per_speed(timeconst: float, dampratio: float, mu: float) -> float:
    """[s] the predicted lift of a sliding contact per unit tangential speed, mu b / k."""
    return mu * 2.0 * timeconst * dampratio**2


def critical_speed(f_d: float, stiffness: float, effective_mass: float, mu: float,
                   impedance: float, dampratio: float) -> float:
    """[m/s] v_crit: the sliding speed at which the lift equals f_d / stiffness."""
    if mu <= 0.0:
        return math.inf
    return f_d * math.sqrt(1.0 - impedance) / (2.0 * mu * dampratio
                                              * math.sqrt(stiffness * effective_mass))


def case1_scenario(overrides: dict | None = None, duration: float = 15.0):
    """Case 1's scenario with dotted keys overridden (e.g. {"surface.friction": 0.0})."""
    doc = tomllib.loads(resolve_scenario(CASE1).read_text())
    for key, value in (overrides or {}).items():
        table, name = key.split(".")
        doc.setdefault(table, {})[name] = value
    doc["duration"] = duration
    return scenario_from_dict(doc)


# -- the rig alone ----------------------------------------------------------------------
def drag(speed: float, mu: float = 0.3, f_d: float = 8.0, impedance: float | None = None,
         settle: float = 1.5, slide: float = 3.0, damping_ratio: float | None = None) -> dict:
    """Press the tip with f_d [N] along -n on Case 1's surface, then drag it along the
    surface's x axis at `speed` [m/s] for `slide` s, with a plain Cartesian controller:
    tau = C dq + g + J^T F - 2 dq, F = -f_d n + P_t (300 (x_ref - x) + 40 (v_ref - v))
    - 20 n n^T v (P_t: the tangent plane's projector). Contact and penetration are measured
    over the last `slide` - 1 s (the still penetration: over the 0.3 s before the drag).
    `damping_ratio`: the contact's solref dampratio (None: the scene's)."""
    over = {"surface.friction": mu}
    if damping_ratio is not None:
        over["surface.damping_ratio"] = damping_ratio
    sc = case1_scenario(over)
    robot = PandaModel()
    with contact_impedance(impedance), Plant(sc.scene, visuals=False) as plant:
        d = plant.data
        n = np.array(sc.scene.surface.normal)
        point = np.array(sc.scene.surface.point)
        tangent = sc.scene.surface.rotation[:, 0]
        P_t = np.eye(3) - np.outer(n, n)
        steps = int(round((settle + slide) / plant.dt))
        pen, touching, v_t = np.empty(steps), np.empty(steps, bool), np.empty(steps)
        x_ref0 = None
        for k in range(steps):
            t = k * plant.dt
            terms = robot.terms(d.qpos, d.qvel)
            x, v = terms.x, terms.J @ d.qvel
            if x_ref0 is None:
                x_ref0 = x.copy()
            moving = t >= settle
            x_ref = x_ref0 + tangent * speed * max(0.0, t - settle)
            v_ref = tangent * speed * moving
            F = (-f_d * n + P_t @ (300.0 * (x_ref - x) + 40.0 * (v_ref - v))
                 - 20.0 * n * (n @ v))
            pen[k] = MARKER_RADIUS - (x - point) @ n
            v_t[k] = np.linalg.norm(P_t @ v)
            plant.step(terms.C @ d.qvel + terms.g + terms.J.T @ F - 2.0 * d.qvel)
            touching[k] = plant.in_contact()
        still = slice(int((settle - 0.3) / plant.dt), int(settle / plant.dt))
        sliding = slice(int((settle + 1.0) / plant.dt), steps)
        c = touching[sliding]
        tc, zeta = plant.info.solref
        return dict(
            speed_m_s=speed, mu=mu, f_d_N=f_d,
            impedance=world.CONTACT_IMPEDANCE,
            sliding_speed_m_s=float(np.mean(v_t[sliding])),
            penetration_still_um=float(np.mean(pen[still]) * 1e6),
            penetration_sliding_um=float(np.mean(pen[sliding]) * 1e6),
            lift_um=float((np.mean(pen[still]) - np.mean(pen[sliding])) * 1e6),
            predicted_lift_um=float(lift_per_speed(tc, zeta, mu) * speed * 1e6),
            contact_fraction=float(np.mean(c)),
            contact_losses_per_s=float(np.count_nonzero(c[:-1] & ~c[1:])
                                       / (len(c) * plant.dt)),
            critical_speed_m_s=critical_speed(f_d, sc.scene.surface.stiffness,
                                              plant.info.contact_effective_mass, mu,
                                              world.CONTACT_IMPEDANCE, zeta),
            timeconst_s=float(tc))


# -- Case 1, one change at a time --------------------------------------------------------
def _substeps(n: int) -> Callable[[Loop], None]:
    def setup(loop: Loop) -> None:
        plant = loop.plant
        plant.model.opt.timestep = loop.dt / n
        step = plant.step

        def stepped(tau, step=step, model=plant.model, data=plant.data):
            step(tau)  # sets the torque and the disturbance, one physics step
            for _ in range(n - 1):
                mujoco.mj_step(model, data)

        plant.step = stepped
    return setup


def _option(**values) -> Callable[[Loop], None]:
    def setup(loop: Loop) -> None:
        for key, value in values.items():
            setattr(loop.plant.model.opt, key, value)
    return setup


@dataclass(frozen=True)
class Variant:
    """Case 1 with one change: scenario keys, the law, a change to the built plant (`setup`)
    or the contact impedance. `side` says what it tests: rig, sensor, law, or the operating
    point."""

    label: str
    side: str
    overrides: dict = field(default_factory=dict)
    law: str = "hvfc"
    setup: Callable[[Loop], None] | None = None
    impedance: float | None = None


VARIANTS = (
    Variant("Case 1 on the rig before (dampratio 1), HVFC", "reference"),
    Variant("friction mu = 0", "operating point", {"surface.friction": 0.0}),
    Variant("MuJoCo noslip solver, 10 iterations", "rig", setup=_option(noslip_iterations=10)),
    Variant("MuJoCo impratio = 10", "rig", setup=_option(impratio=10.0)),
    Variant("MuJoCo pyramidal friction cone", "rig",
            setup=_option(cone=int(mujoco.mjtCone.mjCONE_PYRAMIDAL))),
    Variant("time step 0.2 ms (5 physics steps a tick)", "rig", setup=_substeps(5)),
    Variant("Panda joint friction (Gaz et al. 2019)", "rig",
            {"robot.joint_friction": "identified"}),
    Variant("F/T and tau_e through the 100 Hz low-pass, in the loop", "sensor",
            {"sensors.force_filter_hz": signals.FT_LOWPASS_HZ}),
    Variant("PVFC (force error not projected)", "law", law="pvfc"),
    Variant("F_d fixed along -n (not from F_e)", "law", {"force.direction": "normal"}),
    Variant("K_v = 100 (10x the damping, along zeta too)", "law", {"controller.K_v": 100.0}),
    Variant("ellipse at 0.25 rad/s (half the speed)", "operating point",
            {"target.ellipse_omega": 0.25}),
    Variant("f_d = 20 N", "operating point", {"force.f_d": 20.0}),
    Variant("surface stiffness 20000 N/m", "operating point", {"surface.stiffness": 20000.0}),
    Variant("solimp impedance d = 0.5 (stiffness kept)", "rig fix", impedance=0.5),
    Variant("solref dampratio 0.3 (the shipped rig)", "rig fix",
            {"surface.damping_ratio": SHIPPED_DAMPRATIO}),
)


def run_variant(variant: Variant, duration: float = 15.0) -> dict:
    """Case 1 on the rig before its fix (contact dampratio 1, `RIG_BEFORE`; project
    vision, the paper's gains) with `variant`'s change, over the wiping
    (t >= metrics.start): contact, its losses, the force error | ||F_e|| - ||F_d|| | (raw
    and low-passed), the share of ticks where another part of the robot touches the world,
    the tool's sliding speed and the critical speed for the variant's scene."""
    overrides = {**RIG_BEFORE, **variant.overrides}
    if overrides.get("force.direction") == "normal":
        normal = case1_scenario(duration=duration).scene.surface.normal
        overrides["force.direction"] = [float(-c) for c in normal]  # F_e pushes along -n
    sc = case1_scenario(overrides, duration)
    with contact_impedance(variant.impedance):
        loop = Loop.from_scenario(sc, vision="project", law=variant.law)
    try:
        if variant.setup is not None:
            variant.setup(loop)
        data, steps = loop.plant.data, int(round(sc.duration / loop.dt))
        contacts = np.empty(steps, np.int64)  # every contact of the robot with the world
        for k in range(steps):
            loop.tick()
            contacts[k] = data.ncon
        log = {k: np.array(v) for k, v in loop.log.arrays().items()}
        effective_mass = loop.plant.info.contact_effective_mass
        tc, zeta = loop.plant.info.solref
    finally:
        loop.plant.close()
    t = log["t"]
    sel = t >= sc.metrics_start
    n = np.array(sc.scene.surface.normal)
    robot = loop.robot
    v_t, pen = [], []
    for q, dq in zip(log["q"][sel][::10], log["dq"][sel][::10], strict=True):
        terms = robot.terms(q, dq)
        v = terms.J @ dq
        v_t.append(float(np.linalg.norm(v - n * (n @ v))))
        pen.append(MARKER_RADIUS - float((terms.x - np.array(sc.scene.surface.point)) @ n))
    e_f = signals.force_norm_error(log)[sel]
    e_px = np.linalg.norm(log["p_true"] - log["p_d"], axis=1)
    other = (contacts - (log["contact"] > 0.5))[sel] > 0
    i_max = int(np.argmax(e_f))
    near = other[max(0, i_max - 20):i_max + 21]  # +/- 20 ms around the largest error
    d_imp = variant.impedance or world.CONTACT_IMPEDANCE
    surf = sc.scene.surface
    return dict(
        label=variant.label, side=variant.side, law=variant.law,
        contact_fraction=float(np.mean(log["contact"][sel])),
        contact_losses_per_s=signals.contact_losses_per_s(log, sc.metrics_start),
        force_error_max_N=float(np.max(e_f)),
        force_error_max_filtered_N=float(
            np.max(signals.force_norm_error(log, filtered=True)[sel])),
        force_error_rms_N=float(np.sqrt(np.mean(e_f**2))),
        # another part of the robot (the hand) touching the world besides the marker
        other_contact_fraction=float(np.mean(other)),
        force_error_max_at_s=float(t[sel][i_max]),
        force_error_max_near_other_contact=bool(near.any()),
        pixel_error_rms_px=float(np.sqrt(np.mean(e_px[sel] ** 2))),
        sliding_speed_median_m_s=float(np.median(v_t)),
        sliding_speed_p10_m_s=float(np.percentile(v_t, 10)),
        sliding_speed_p90_m_s=float(np.percentile(v_t, 90)),
        penetration_median_um=float(np.median(pen) * 1e6),
        critical_speed_m_s=critical_speed(sc.force.f_d, surf.stiffness, effective_mass,
                                          surf.friction, d_imp, zeta),
        still_penetration_um=float(sc.force.f_d / surf.stiffness * 1e6),
        timeconst_s=float(tc))


def variant_by_label(label: str) -> Variant:
    for v in VARIANTS:
        if v.label == label:
            return v
    raise ValueError(f"no variant {label!r}; variants: {[v.label for v in VARIANTS]}")


DRAG_SPEEDS = (0.005, 0.01, 0.02, 0.03, 0.04, 0.06, 0.08)  # [m/s]
DRAG_IMPEDANCES = (None, 0.5)  # the rig's impedance, and a lower one (v_crit rises too)


@dataclass
class ContactStudy:
    drags: list[dict]
    variants: list[dict]
    scene: dict  # the contact numbers of the rig before its fix (RIG_BEFORE)


def run_contact_study(speeds=DRAG_SPEEDS, impedances=DRAG_IMPEDANCES,
                      variants=VARIANTS, duration: float = 15.0) -> ContactStudy:
    """The drags at each speed and impedance, and Case 1's variants."""
    before = RIG_BEFORE["surface.damping_ratio"]
    drags = [drag(v, impedance=d, damping_ratio=before) for d in impedances for v in speeds]
    runs = [run_variant(v, duration) for v in variants]
    sc = case1_scenario(RIG_BEFORE)
    with Plant(sc.scene, visuals=False) as plant:
        tc, zeta = plant.info.solref
        m_eff = plant.info.contact_effective_mass
    surf = sc.scene.surface
    scene = dict(
        friction=surf.friction, stiffness_N_m=surf.stiffness, f_d_N=sc.force.f_d,
        impedance=world.CONTACT_IMPEDANCE, timeconst_s=float(tc), dampratio=float(zeta),
        effective_mass_kg=float(m_eff),
        still_penetration_um=float(sc.force.f_d / surf.stiffness * 1e6),
        lift_per_speed_s=lift_per_speed(tc, zeta, surf.friction),
        critical_speed_m_s=critical_speed(sc.force.f_d, surf.stiffness, m_eff, surf.friction,
                                          world.CONTACT_IMPEDANCE, zeta))
    return ContactStudy(drags, runs, scene)


def dataclass_dict(study: ContactStudy) -> dict:
    return dataclasses.asdict(study)
