"""Scripted faults of a scenario: the marker occluded, the surface moved.

- `[[occlusion]] start, stop` [s]: camera frames exposed in [start, stop) show the marker
  covered by an occluder (a grey disc painted over it in the rendered image, so OpenCV
  genuinely does not find it; with projected vision the detection is simply absent).
- `[[surface_motion]] start, stop, velocity = [x, y, z]` [s, s, m/s]: the surface moves
  rigidly at that velocity (world frame) during [start, stop), and stays where it got to.

Both are validated with named errors (`parse`); the loop applies them (`Loop.tick`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ConfigError
from ..rig.scene import number, vector

OCCLUDER_RADIUS = 3.0  # the occluder's radius, in marker radii
OCCLUDER_GREY = (128, 128, 128)


@dataclass(frozen=True)
class Occlusion:
    start: float  # [s]
    stop: float  # [s]


@dataclass(frozen=True)
class SurfaceMotion:
    start: float  # [s]
    stop: float  # [s]
    velocity: tuple[float, float, float]  # [m/s] world


def _window(where: str, table: dict) -> tuple[float, float]:
    start = number(f"{where}.start", table.get("start", 0.0), 0.0)
    if "stop" not in table:
        raise ConfigError(f"{where}.stop: missing (the end of the window, [s])")
    stop = number(f"{where}.stop", table["stop"], 0.0)
    if stop <= start:
        raise ConfigError(f"{where}.stop: must be after start ({start}), got {stop}")
    return start, stop


def parse_occlusions(tables: list[dict]) -> tuple[Occlusion, ...]:
    return tuple(Occlusion(*_window(f"occlusion[{i}]", t)) for i, t in enumerate(tables))


def parse_surface_motions(tables: list[dict]) -> tuple[SurfaceMotion, ...]:
    out = []
    for i, t in enumerate(tables):
        where = f"surface_motion[{i}]"
        start, stop = _window(where, t)
        if "velocity" not in t:
            raise ConfigError(f"{where}.velocity: missing ([x, y, z] in m/s)")
        v = vector(f"{where}.velocity", t["velocity"], 3)
        if np.linalg.norm(v) > 1.0:
            raise ConfigError(f"{where}.velocity: at most 1 m/s, got {np.linalg.norm(v):.3g}")
        out.append(SurfaceMotion(start, stop, v))
    return tuple(out)


def occluded(occlusions: tuple[Occlusion, ...], t: float) -> bool:
    """Whether a frame exposed at t [s] has the marker occluded."""
    return any(o.start <= t < o.stop for o in occlusions)


def surface_velocity(motions: tuple[SurfaceMotion, ...], t: float) -> np.ndarray | None:
    """[m/s] the surface's velocity at t (the last active motion's), None when at rest."""
    active = [m for m in motions if m.start <= t < m.stop]
    return np.array(active[-1].velocity) if active else None


def paint_occluder(image: np.ndarray, centre_px, radius_px: float, x0: int = 0,
                   y0: int = 0) -> np.ndarray:
    """The image with a grey disc over the marker at `centre_px` (in full-image pixels;
    the image may be a window whose top-left pixel is (x0, y0)). A new array."""
    out = np.ascontiguousarray(image).copy()
    c = (int(round((centre_px[0] - x0) * 16)), int(round((centre_px[1] - y0) * 16)))
    cv2.circle(out, c, int(round(OCCLUDER_RADIUS * radius_px * 16)), OCCLUDER_GREY,
               cv2.FILLED, cv2.LINE_AA, shift=4)
    return out
