"""A scenario's targets through target admission (`rig.reach`): a fixed pixel, or every
point of the Case 1 ellipse, must be admitted; otherwise ConfigError naming the key."""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from ..rig.reach import TargetAdmission
from .scenario import Scenario, TargetConfig

ELLIPSE_SAMPLES = 48  # points checked along an ellipse


def ellipse_points(target: TargetConfig, n: int = ELLIPSE_SAMPLES) -> np.ndarray:
    """(n, 2) [px] one period of the ellipse, from its first point."""
    period = 2.0 * np.pi / abs(target.ellipse_omega) if target.ellipse_omega else 0.0
    return np.array([target.ellipse(target.start + period * k / n) for k in range(n)])


def check_ellipse(target: TargetConfig, admission: TargetAdmission, q_seed=None,
                  where: str = "target.ellipse_p1, target.ellipse_p2",
                  surface_offset=None) -> None:
    """Every sampled point of the ellipse admitted (IK warm-started along it)."""
    q = q_seed
    for k, px in enumerate(ellipse_points(target)):
        a = admission.check(px, q, surface_offset)
        if not a.ok:
            raise ConfigError(f"{where}: the ellipse leaves the admissible set at pixel "
                              f"({px[0]:.0f}, {px[1]:.0f}) (point {k} of {ELLIPSE_SAMPLES}): "
                              f"{a.reason}")
        q = a.q


def check_targets(scenario: Scenario, admission: TargetAdmission) -> None:
    """The scenario's target pixel, or its ellipse, admitted; ConfigError otherwise. (No
    pixel given: the target is the tip's start pixel, checked as `target.pixel`.)"""
    tgt = scenario.target
    if tgt.is_ellipse:
        check_ellipse(tgt, admission)
        return
    if tgt.pixel is not None:
        px, where = tgt.pixel, "target.pixel"
    else:
        x0 = admission.robot.tool_position(scenario.scene.q0)
        px = admission.camera.project(x0)[:2]
        where = "target.pixel (default: the tip's pixel at t = 0)"
    a = admission.check(px)
    if not a.ok:
        raise ConfigError(f"{where}: {a.reason}")
