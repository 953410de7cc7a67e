"""What the publisher hands each browser's image stream (views.py): a display frame with
what its marks need (`CameraFrame`), and the camera view's picture of it (`ScenePicture`).
Each browser draws the marks at the size it shows the image (picture_overlays: lines of
LINE_PX screen pixels whatever the panel's size), so the frame travels unmarked and the
marks are drawn after it has been resized to that size.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..rig.camera import PinholeCamera
from .picture_overlays import draw_marks, draw_scene_overlays, line_width, tip_ring

PICTURES_KEPT = 4  # screen scales a picture keeps drawn (one per camera-view browser size)


@dataclass(frozen=True)
class CameraFrame:
    """A display frame (RGB, unmarked, 1/scale of the camera's resolution) and the state
    its marks show: the detection p_meas (None: none), the target p_d, the tip's recent
    pixel path [camera px, full resolution], and the tool tip [m, world]."""

    image: np.ndarray
    scale: int
    p_meas: np.ndarray | None
    p_d: np.ndarray
    path: tuple
    tip: np.ndarray

    @property
    def shape(self) -> tuple[int, ...]:
        return self.image.shape

    def marked(self, size: tuple[int, int] | None = None, screen: float = 1.0,
               around: float = 0.0) -> np.ndarray:
        """The frame resized to `size` (w, h; None: as it is) with its marks drawn at that
        size, `screen` screen px per pixel of it on the page (`around`: draw_marks's)."""
        image = self.image
        if size is not None and (size[0], size[1]) != (image.shape[1], image.shape[0]):
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        full_width = self.image.shape[1] * self.scale  # the camera's width [px]
        return draw_marks(image, self.p_meas, self.p_d, self.path,
                          image.shape[1] / full_width, screen, around)


@dataclass
class ScenePicture:
    """The camera view's picture of a full-resolution `frame`: its marks and the 3D
    scene's overlays (picture_overlays.draw_scene_overlays), drawn for a browser's screen
    scale when it asks (`draw`), once per line width."""

    frame: CameraFrame
    camera: PinholeCamera
    depth: np.ndarray | None
    x: np.ndarray
    F_e: np.ndarray
    target: np.ndarray | None = None
    push: tuple[np.ndarray, np.ndarray] | None = None
    _drawn: dict = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def draw(self, screen: float = 1.0) -> np.ndarray:
        """The picture for a page that shows it `screen` screen px per pixel."""
        key = line_width(screen)
        with self._lock:
            if key not in self._drawn:
                marked = self.frame.marked(screen=screen,
                                           around=tip_ring(self.camera, self.x, screen))
                self._drawn[key] = draw_scene_overlays(marked, self.camera, self.depth,
                                                       self.x, self.F_e, self.target,
                                                       self.push, screen)
                while len(self._drawn) > PICTURES_KEPT:
                    self._drawn.pop(next(iter(self._drawn)))
            return self._drawn[key]
