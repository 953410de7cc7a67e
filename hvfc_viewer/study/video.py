"""`hvfc export RECORD --mp4 FILE [--view camera|3d] [--speed X]`: a record as an H.264 video.

The video runs at VIDEO_FPS frames a second; frame i shows record time i * speed / VIDEO_FPS
[s], so a record of D seconds gives floor(D * VIDEO_FPS / speed) + 1 frames (speed 2: half
as many, twice as fast). Each frame is rendered again from the logged q (`Playback`):

- `camera`: the camera frame a display showed at that time (the latest exposed), with its
  2D marks (marks.py: the detection as the loop delivered it, the target p_d, the tip's
  pixel path) and a caption (record time, |F_e|, the law);
- `3d`: the rig from a fixed MuJoCo free camera (FREE_CAMERA), offscreen, with the caption.

Encoded with PyAV (FFmpeg's libx264, yuv420p, the `[video]` extra), written as FILE.tmp.mp4
and renamed over FILE once whole.
"""

from __future__ import annotations

import math
import os
import pathlib
from fractions import Fraction

import cv2
import mujoco
import numpy as np

from ..errors import ConfigError
from ..sim.record import Record
from .marks import PATH_SECONDS, draw_overlays
from .playback import Playback

VIEWS = ("camera", "3d")
VIDEO_FPS = 30  # [1/s] of the video
SPEED_RANGE = (0.05, 20.0)  # record seconds per video second
VIEW_3D_SIZE = (640, 480)  # [px] width, height of the 3d view
FREE_CAMERA = {"lookat": (0.45, 0.12, 0.40), "distance": 1.7, "azimuth": -140.0,
               "elevation": -22.0}  # [m], [m], [deg], [deg]: the 3d view's MuJoCo camera
CRF = 23  # libx264's constant quality (lower: better, bigger)
PYAV_INSTALL = "pip install 'hvfc_viewer[video]' (or: pip install av)"


def import_av():
    """The av module (PyAV); ConfigError saying how to install it when it is absent."""
    try:
        import av
    except ImportError:
        raise ConfigError(f"export --mp4 needs the [video] extra (PyAV), which is not "
                          f"installed: {PYAV_INSTALL}") from None
    return av


def check_mp4_target(path, view: str = "camera", speed: float = 1.0) -> pathlib.Path:
    """The .mp4 file's path, the view and the speed, checked (ConfigError naming them)."""
    path = pathlib.Path(path)
    if path.suffix.lower() != ".mp4":
        raise ConfigError(f"export --mp4 {path}: the file must end in .mp4")
    if view not in VIEWS:
        raise ConfigError(f"export --view: expected one of {', '.join(VIEWS)}, got {view!r}")
    lo, hi = SPEED_RANGE
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) \
            or not math.isfinite(speed) or not lo <= speed <= hi:
        raise ConfigError(f"export --speed: expected a number in [{lo:g}, {hi:g}], "
                          f"got {speed!r}")
    return path


def frame_count(duration_s: float, speed: float, fps: int = VIDEO_FPS) -> int:
    """The video's frames for a record of `duration_s` [s] at `speed`: one at record time
    0 and every speed / fps after it, up to the last tick."""
    return int(math.floor(duration_s * fps / speed + 1e-9)) + 1


def _even(image: np.ndarray) -> np.ndarray:
    """The image cropped to even width and height (yuv420p halves both)."""
    h, w = image.shape[:2]
    return np.ascontiguousarray(image[: h - h % 2, : w - w % 2])


def caption(image: np.ndarray, text: str) -> np.ndarray:
    """`text` in the image's lower left corner, white on a dark band (in place)."""
    h = image.shape[0]
    cv2.rectangle(image, (0, h - 22), (image.shape[1], h), (20, 20, 20), -1)
    cv2.putText(image, text, (6, h - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (240, 240, 240), 1,
                cv2.LINE_AA)
    return image


class FreeView:
    """The rig seen from FREE_CAMERA, rendered offscreen from the playback's plant (the
    same render model and geom groups as the eye-to-hand camera)."""

    def __init__(self, pb: Playback, size: tuple[int, int] = VIEW_3D_SIZE) -> None:
        self.pb = pb
        plant = pb.plant
        self.renderer = mujoco.Renderer(plant.render_model, size[1], size[0])
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.lookat[:] = FREE_CAMERA["lookat"]
        for key in ("distance", "azimuth", "elevation"):
            setattr(self.camera, key, FREE_CAMERA[key])

    def render(self, tick: int) -> np.ndarray:
        self.pb.pose(tick)
        plant = self.pb.plant
        self.renderer.update_scene(plant._render_state(), self.camera, plant._scene_option)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


class CameraView:
    """The camera frame a display showed at a tick, with its marks (one render per camera
    frame: consecutive video frames between two camera frames reuse it)."""

    def __init__(self, pb: Playback) -> None:
        self.pb = pb
        self.path_frames = max(1, round(PATH_SECONDS * pb.scenario.scene.camera.fps))
        self._k, self._image = -2, None

    def render(self, tick: int) -> np.ndarray:
        pb = self.pb
        k = pb.frame_before(tick)
        if k != self._k:
            self._image = (pb.render_frame(k) if k >= 0 else
                           np.zeros((pb.camera.height, pb.camera.width, 3), np.uint8))
            self._k = k
        detection = pb.logged_detection(k) if k >= 0 else None
        return draw_overlays(self._image, detection, pb.log["p_d"][tick],
                             pb.path_before(tick, self.path_frames))

    def close(self) -> None:
        pass


def export_mp4(record: Record, path, view: str = "camera", speed: float = 1.0,
               playback: Playback | None = None) -> dict:
    """Write the record as an H.264 MP4 of `view` at `speed` (see the module docstring);
    returns a summary: the file, its size, frames, fps, width, height, view, speed."""
    av = import_av()
    path = check_mp4_target(path, view, speed)
    path.parent.mkdir(parents=True, exist_ok=True)
    own = playback is None
    pb = playback or Playback(record)
    tmp = path.with_name(path.name + ".tmp.mp4")
    source = CameraView(pb) if view == "camera" else FreeView(pb)
    n = frame_count(pb.duration, speed)
    try:
        container = av.open(str(tmp), mode="w", format="mp4")
        try:
            stream = None
            for i in range(n):
                tick = pb.tick_at(i * speed / VIDEO_FPS)
                image = _even(source.render(tick))  # a new image each time: drawn on
                e = np.linalg.norm(pb.log["F_e"][tick])
                caption(image, f"t = {pb.time_of(tick):6.2f} s   |F_e| = {e:5.2f} N   "
                               f"{record.meta.get('law', '')}   {speed:g}x")
                if stream is None:
                    stream = container.add_stream("libx264", rate=Fraction(VIDEO_FPS))
                    stream.width, stream.height = image.shape[1], image.shape[0]
                    stream.pix_fmt = "yuv420p"
                    stream.options = {"crf": str(CRF)}
                frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                for packet in stream.encode(frame):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        finally:
            container.close()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        source.close()
        if own:
            pb.close()
    return {"file": str(path), "bytes": path.stat().st_size, "frames": n, "fps": VIDEO_FPS,
            "width": stream.width, "height": stream.height, "view": view, "speed": speed}
