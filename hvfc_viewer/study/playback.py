"""A record played back: the rig's state at any logged tick, and its camera frames rendered
again from the logged q (the replay page and the Rerun export both read a run this way).

Record time: a record's ticks are numbered from 0, one per 1 kHz step, and tick i is at
record time i * dt [s] from the record's first tick. A headless run starts at sim time 0,
so there record time is sim time; a page record starts when its button was pressed and a
reset during it sends sim time back to 0, so there they differ (`t` in the log is the sim
time of each tick).

A camera frame exposed at sim time t_exposure was rendered with the q of the log row whose
t is t_exposure (the loop renders at the start of its tick, before it steps the plant), so
rendering that row's q again gives the same image, and the same detection. The frames, and
the events, are matched to their ticks in order (`match_ticks`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from ..rig.camera import PinholeCamera
from ..rig.plant import Plant
from ..rig.robot import MARKER_RADIUS
from ..rig.vision import Detection, detect_marker
from ..sim.faults import occluded, paint_occluder
from ..sim.record import Record

FRAME_T_EXPOSURE, FRAME_FOUND, FRAME_U, FRAME_V = 1, 3, 4, 5  # columns of Record.frames


@dataclass(frozen=True)
class BodyPoses:
    """The MuJoCo bodies' world poses at one tick (copies)."""

    pos: np.ndarray  # (nbody, 3) [m] world
    quat: np.ndarray  # (nbody, 4) wxyz (MuJoCo's and viser's order)
    xmat: np.ndarray  # (nbody, 3, 3) body -> world rotation
    tool: np.ndarray  # (3,) [m] world, the tool tip Q


def log_segments(t: np.ndarray, dt: float) -> np.ndarray:
    """Start rows of the log's runs of increasing sim time (a reset starts a new one)."""
    back = np.flatnonzero(np.diff(t) < -0.5 * dt) + 1
    return np.concatenate([[0], back]).astype(int)


def match_ticks(t: np.ndarray, dt: float, times, resets=None, strict: bool = False
                ) -> np.ndarray:
    """The log row of each of `times` (sim times, in the order they happened): walking the
    log forward, the first row at or after the last match whose t is within dt/2 of it;
    -1 where there is none. `resets[i]`: time i came with a reset (it moves to the next run
    of the log). `strict`: no two times share a row (camera frames), so a time earlier than
    the row after the last match also moves to the next run."""
    n = len(t)
    starts = log_segments(t, dt)
    ends = np.append(starts[1:], n)
    seg, row = 0, 0
    out = np.full(len(times), -1, int)
    for i, ti in enumerate(times):
        if resets is not None and resets[i]:
            if seg + 1 < len(starts):
                seg += 1
                row = int(starts[seg])
            continue
        while seg + 1 < len(starts) and (row >= ends[seg]
                                         or (strict and ti < t[row] - 0.5 * dt)):
            seg += 1
            row = int(starts[seg])
        end = int(ends[seg])
        if row >= end:
            continue
        j = row + int(np.searchsorted(t[row:end], ti - 0.5 * dt))
        if j < end and abs(t[j] - ti) <= 0.5 * dt:
            out[i] = j
            row = j + 1 if strict else j
    return out


class Playback:
    """A record and a plant of its own to pose and render (one owner thread, like the
    loop's: it holds the plant's MjData and the renderer's GL context)."""

    def __init__(self, record: Record, plant: Plant | None = None) -> None:
        self.record = record
        meta = record.meta
        self.log = record.log
        self.ticks = record.ticks
        if self.ticks == 0:
            from ..errors import ConfigError

            raise ConfigError(f"record {record.folder}: the log is empty (no tick recorded)")
        self.dt = float(meta["dt"])
        self.scenario = record.scenario
        self.plant = plant or Plant(self.scenario.scene)
        self.camera = PinholeCamera(np.array(meta["K"]), np.array(meta["cRb"]),
                                    np.array(meta["ctb"]), int(meta["width"]),
                                    int(meta["height"]))
        t = self.log["t"]
        self.frame_ticks = match_ticks(t, self.dt, record.frames[:, FRAME_T_EXPOSURE],
                                       strict=True)
        ev = record.events
        self.event_ticks = match_ticks(t, self.dt, [e["t"] for e in ev],
                                       resets=[e["kind"] == "reset" for e in ev])
        self._valid_frames = np.flatnonzero(self.frame_ticks >= 0)
        self._tick = -1

    @property
    def duration(self) -> float:
        """[s] record time of the last tick."""
        return (self.ticks - 1) * self.dt

    def tick_at(self, time_s: float) -> int:
        """The tick at record time `time_s` [s] (clamped to the record, then rounded)."""
        if not math.isfinite(time_s):
            raise ValueError(f"time: must be finite, got {time_s!r}")
        time_s = min(max(float(time_s), 0.0), self.duration)
        return min(int(round(time_s / self.dt)), self.ticks - 1)

    def time_of(self, tick: int) -> float:
        """[s] record time of `tick`."""
        return tick * self.dt

    # -- the rig's state -----------------------------------------------------------------
    def pose(self, tick: int) -> None:
        """Put the plant at the logged state of `tick`: q and the surface's offset, then
        MuJoCo's kinematics (bodies, sites, camera)."""
        if not 0 <= tick < self.ticks:
            raise IndexError(f"tick {tick} outside the record (0..{self.ticks - 1})")
        if tick == self._tick:
            return
        plant = self.plant
        plant.data.qpos[:] = self.log["q"][tick]
        plant.set_surface_offset(self.log["surface_offset"][tick])
        mujoco.mj_kinematics(plant.model, plant.data)
        self._tick = tick

    def body_poses(self, tick: int) -> BodyPoses:
        """The bodies' world poses at `tick` (from the logged q)."""
        self.pose(tick)
        d = self.plant.data
        return BodyPoses(d.xpos.copy(), d.xquat.copy(), d.xmat.reshape(-1, 3, 3).copy(),
                         self.plant.tool_position())

    # -- camera frames -------------------------------------------------------------------
    @property
    def frames(self) -> np.ndarray:
        """Record.frames: index, t_exposure, t_delivery, found, u, v per frame."""
        return self.record.frames

    def frame_before(self, tick: int) -> int:
        """The latest camera frame exposed at or before `tick` (its row in `frames`), -1
        before the first: the frame a display of that tick shows."""
        v = self._valid_frames
        i = int(np.searchsorted(self.frame_ticks[v], tick, side="right")) - 1
        return int(v[i]) if i >= 0 else -1

    def render_frame(self, k: int) -> np.ndarray:
        """Camera frame `k` rendered again (RGB, H x W x 3), with the scenario's occluder
        painted over the marker where the loop painted it."""
        tick = int(self.frame_ticks[k])
        if tick < 0:
            raise ValueError(f"frame {k}: its exposure time is not in the log")
        self.pose(tick)
        image = self.plant.render()
        sc = self.scenario
        if sc.occlusions and occluded(sc.occlusions, float(self.log["t"][tick])):
            x = self.plant.tool_position()
            radius = float(self.camera.K[1, 1] * MARKER_RADIUS / self.camera.depth(x))
            image = paint_occluder(image, self.log["p_true"][tick], radius)
        return image

    def detect_frame(self, k: int) -> Detection:
        """The marker found in frame `k` rendered again (the whole frame searched)."""
        return detect_marker(self.render_frame(k))

    def logged_detection(self, k: int) -> np.ndarray | None:
        """[px] frame `k`'s detection as the loop delivered it (None: not found)."""
        row = self.frames[k]
        return row[[FRAME_U, FRAME_V]].copy() if row[FRAME_FOUND] > 0.5 else None

    def path_before(self, tick: int, n_frames: int) -> np.ndarray:
        """(m, 2) [px] the tool tip's true pixel at the last `n_frames` camera frames up
        to `tick`, and at `tick` (the live page's recent path)."""
        k = self.frame_before(tick)
        ticks = self.frame_ticks[: k + 1]
        ticks = ticks[ticks >= 0][-n_frames:]
        return self.log["p_true"][np.append(ticks, tick)]

    # -- events --------------------------------------------------------------------------
    def last_event(self, tick: int, kinds: tuple[str, ...] | None = None) -> dict | None:
        """The newest event at or before `tick` (of one of `kinds`, if given)."""
        found = None
        for e, et in zip(self.record.events, self.event_ticks, strict=True):
            if et > tick:
                break
            if et >= 0 and (kinds is None or e["kind"] in kinds):
                found = e
        return found

    def set_point_series(self) -> np.ndarray:
        """f_d [N] at every tick, from the events ("start" and "f_d")."""
        out = np.full(self.ticks, float(self.record.meta["f_d"]))
        for e, et in zip(self.record.events, self.event_ticks, strict=True):
            if et >= 0 and e["kind"] in ("start", "f_d") and "f_d" in e:
                out[et:] = float(e["f_d"])
        return out

    def close(self) -> None:
        """Release the renderers (call from the thread that rendered)."""
        self.plant.close()
