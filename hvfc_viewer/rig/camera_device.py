"""A calibrated OpenCV camera (cv2.VideoCapture: a device index, or a video file for
tests) as a `CameraDevice`.

The calibration is OpenCV's YAML (cv2.FileStorage): `camera_matrix` (3x3 K),
`distortion_coefficients` (4, 5, 8, 12 or 14 of them, OpenCV's order), `image_width`,
`image_height`, and the extrinsics x_C = cRb x_B + ctb as `rotation` (a 3x3 matrix or a
Rodrigues 3-vector) and `translation` (3, metres). The detector works on the raw image;
`undistort_pixels` maps what it finds to the pinhole pixels the loop's camera model
(rig/camera.py, eqs. 1-5) expects.

Frames are grabbed on a thread of their own, so `read()` never blocks the 1 kHz loop: it
returns the newest frame not yet returned, or None. A file source is paced at its frame
rate (it has no clock of its own) and `finished` says when it has run out.
"""

from __future__ import annotations

import pathlib
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from hvfc_viewer.rig.device import DeviceError, DeviceLostError

DISTORTION_SIZES = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class CameraCalibration:
    K: np.ndarray  # (3,3) [px]
    dist: np.ndarray  # (n,) OpenCV's distortion coefficients
    cRb: np.ndarray  # (3,3) world {B} -> camera {C}
    ctb: np.ndarray  # (3,) [m]
    width: int  # [px]
    height: int  # [px]


def load_calibration(path: str | pathlib.Path) -> CameraCalibration:
    """The calibration in OpenCV's YAML at `path`; ValueError naming the missing or bad
    key."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"camera calibration {path} does not exist")
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not storage.isOpened():
        raise ValueError(f"{path}: not a YAML/XML file OpenCV can read")
    try:
        def node(key: str):
            found = storage.getNode(key)
            if found.empty():
                raise ValueError(f"{path}: the key {key!r} is missing")
            return found

        def matrix(key: str) -> np.ndarray:
            value = node(key).mat()
            if value is None:
                raise ValueError(f"{path}: {key!r} must be an opencv-matrix")
            return np.asarray(value, float)

        K = matrix("camera_matrix")
        dist = matrix("distortion_coefficients").ravel()
        rotation = matrix("rotation")
        ctb = matrix("translation").ravel()
        width, height = int(node("image_width").real()), int(node("image_height").real())
    finally:
        storage.release()
    if K.shape != (3, 3) or K[2, 2] != 1.0 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{path}: 'camera_matrix' must be a 3x3 K with f > 0 and K[2,2] = 1")
    if dist.size not in DISTORTION_SIZES:
        raise ValueError(f"{path}: 'distortion_coefficients' has {dist.size} values, "
                         f"OpenCV takes {DISTORTION_SIZES}")
    if rotation.size == 3:
        rotation = cv2.Rodrigues(rotation.reshape(3, 1))[0]
    if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) \
            or np.linalg.det(rotation) < 0:
        raise ValueError(f"{path}: 'rotation' must be a rotation matrix (3x3) or a Rodrigues "
                         f"vector (3)")
    if ctb.size != 3:
        raise ValueError(f"{path}: 'translation' must have 3 values, got {ctb.size}")
    if width <= 0 or height <= 0:
        raise ValueError(f"{path}: 'image_width' and 'image_height' must be > 0")
    return CameraCalibration(K, dist, rotation, ctb, width, height)


class OpenCVCamera:
    """The camera `device` (an index, or a video file's path) with the calibration at
    `calibration`."""

    def __init__(self, device: int | str | pathlib.Path = 0,
                 calibration: str | pathlib.Path = "camera.yaml") -> None:
        cal = load_calibration(calibration)
        self.K, self.dist, self.cRb, self.ctb = cal.K, cal.dist, cal.cRb, cal.ctb
        self.width, self.height = cal.width, cal.height
        self.source = str(device)
        self._is_file = not isinstance(device, int)
        self._capture = cv2.VideoCapture(str(device) if self._is_file else device)
        if not self._capture.isOpened():
            raise DeviceLostError("camera_unavailable", f"OpenCV cannot open the camera "
                                  f"{self.source!r}")
        if not self._is_file:
            self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self._period = 1.0 / fps if self._is_file and fps > 0 else 0.0
        self.frames = 0  # grabbed so far
        self.finished = False
        self._lock = threading.Lock()
        self._latest: tuple[int, float, np.ndarray] | None = None
        self._returned = 0
        self._error: DeviceError | None = None
        self._running = True
        self._thread = threading.Thread(target=self._grab, name="camera", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        next_frame = time.monotonic()
        while self._running:
            ok, image = self._capture.read()
            now = time.monotonic()
            if not ok:
                self.finished = True
                return
            if image.shape[:2] != (self.height, self.width):
                self._error = DeviceError("camera_size", f"{self.source!r} gives "
                                          f"{image.shape[1]}x{image.shape[0]} frames, the "
                                          f"calibration is for {self.width}x{self.height}")
                return
            with self._lock:
                self.frames += 1
                self._latest = (self.frames, now, image)
            if self._period:
                next_frame += self._period
                time.sleep(max(next_frame - time.monotonic(), 0.0))

    def read(self) -> tuple[float, np.ndarray] | None:
        """(time.monotonic() at its arrival [s], BGR image) of the newest frame not yet
        returned, or None."""
        if self._error is not None:
            raise self._error
        with self._lock:
            latest = self._latest
        if latest is None or latest[0] == self._returned:
            return None
        self._returned = latest[0]
        return latest[1], latest[2]

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Raw image pixels (2,) or (n, 2) -> the pinhole pixels of the same rays (K, no
        distortion), the same shape."""
        points = np.asarray(uv, float)
        pinhole = cv2.undistortPoints(points.reshape(-1, 1, 2), self.K, self.dist, P=self.K)
        return pinhole.reshape(points.shape)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2)
        self._capture.release()

    def __enter__(self) -> OpenCVCamera:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
