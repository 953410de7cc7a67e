"""What the replay page draws of one tick of a record: the 3D scene (the robot's visual
meshes at the logged q, the surface at its logged offset, the tool tip, the target, the F_e
arrow, the line of sight zeta) and the plots of the whole run with a cursor at the shown
time. The camera image's overlays are the live page's (`mirror.draw_overlays`)."""

from __future__ import annotations

import math

import numpy as np
import viser

from ..study.playback import BodyPoses, Playback
from .scene_nodes import Overlays, add_robot, add_stage, pose_robot

PLOT_POINTS = 1500  # samples per plotted series (every k-th tick of the record)
CURSOR_OFF, CURSOR_ON = -1.0, 2.0  # the cursor series, on its scale from 0 to 1


class ReplayScene:
    """The 3D scene, built once from the record's scenario and the playback's plant model,
    moved to a tick by `show` (the live page's nodes, `scene_nodes`)."""

    def __init__(self, server: viser.ViserServer, playback: Playback) -> None:
        self.server, self.pb = server, playback
        sc = playback.scenario
        self.camera = playback.camera
        add_stage(server)
        self._frames = add_robot(server.scene, playback.plant.model)
        self.overlays = Overlays(server.scene, sc.scene.surface, self.camera,
                                 sc.scene.camera.fovy_deg)

    def show(self, tick: int, poses: BodyPoses) -> None:
        """Move the scene to `tick` (its body poses from `Playback.body_poses`)."""
        log = self.pb.log
        with self.server.atomic():
            pose_robot(self._frames, poses.pos, poses.quat)
            self.overlays.show(poses.tool, log["F_e"][tick], log["zeta"][tick],
                               log["p_d"][tick], log["surface_offset"][tick])


def _scales(duration: float) -> dict:
    # A fixed x range (with an auto range a fresh page sometimes shows an empty plot); the
    # cursor on a scale of its own, 0 (bottom) to 1 (top)
    return {"x": {"time": False, "auto": False, "range": (0.0, max(duration, 1e-3))},
            "y": {"auto": True}, "cursor": {"auto": False, "range": (0.0, 1.0)}}


def plot_series(playback: Playback) -> tuple[np.ndarray, dict]:
    """The plots' x [s] (record time, every k-th tick: at most PLOT_POINTS) and their
    series there."""
    log, n = playback.log, playback.ticks
    stride = max(1, int(math.ceil(n / PLOT_POINTS)))
    idx = np.unique(np.append(np.arange(0, n, stride), n - 1))
    e_px = np.linalg.norm(log["p_true"] - log["p_d"], axis=1)
    return idx * playback.dt, {
        "pixel": (e_px[idx],),
        "force": (np.linalg.norm(log["F_e"], axis=1)[idx], playback.set_point_series()[idx]),
        "tau_h": (np.linalg.norm(log["tau_h"], axis=1)[idx],),
        "V": (np.asarray(log["V"])[idx],),
    }


class ReplayPlots:
    """Pixel error, ||F_e|| with f_d, ||tau_h|| and V over the whole record, each with a
    vertical cursor line (a series of two points at the shown time) at `cursor(time)`."""

    def __init__(self, gui: viser.GuiApi, playback: Playback) -> None:
        self.x, self.series = plot_series(playback)
        labels = {
            "pixel": ("pixel error", ({"label": "pixel error [px]", "stroke": "red"},)),
            "force": ("contact force", ({"label": "|F_e| [N]", "stroke": "orange"},
                                        {"label": "f_d [N]", "stroke": "gray"})),
            "tau_h": ("interaction torque", ({"label": "|tau_h| [Nm]", "stroke": "purple"},)),
            "V": ("vision Lyapunov V", ({"label": "V [J]", "stroke": "blue"},)),
        }
        cursor = {"label": "now", "stroke": "black", "width": 1, "scale": "cursor"}
        self.plots: dict[str, viser.GuiUplotHandle] = {}
        scales = _scales(playback.duration)
        with gui.add_folder("Plots"):
            for key, (title, series) in labels.items():
                self.plots[key] = gui.add_uplot(
                    self._data(key, 0.0), ({"label": "t [s]"}, *series, cursor), title=title,
                    aspect=2.0, scales=scales)

    def _data(self, key: str, time_s: float) -> tuple[np.ndarray, ...]:
        """The plot's x and series with three points inserted at `time_s` (the series'
        values there, linearly interpolated) and the cursor: below its scale (drawn
        outside the plot, so clipped) but for a rise above it and back at those three: a
        vertical line. (NaN gaps instead leave uPlot with no y range at all.)"""
        i = int(np.searchsorted(self.x, time_s))
        x = np.insert(self.x, i, [time_s] * 3)
        ys = [np.insert(y, i, [np.interp(time_s, self.x, y)] * 3) for y in self.series[key]]
        cursor = np.full(len(x), CURSOR_OFF)
        cursor[i + 1] = CURSOR_ON
        return (x, *ys, cursor)

    def cursor(self, time_s: float) -> None:
        """Draw the cursor at record time `time_s` [s]."""
        for key, plot in self.plots.items():
            plot.data = self._data(key, time_s)
