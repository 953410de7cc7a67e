"""The 2D marks drawn on a camera image: the detected marker (a green circle), the target
p_d (a yellow cross) and the tool tip's recent pixel path (a cyan line). The live page, the
replay page and the video export draw them alike (app/mirror.py, app/replay.py, video.py).
"""

from __future__ import annotations

import cv2
import numpy as np

PATH_SECONDS = 3.0  # [s] of the tip's pixel path drawn on the camera image
PATH_RGB, TARGET_RGB, DETECTION_RGB = (0, 200, 255), (255, 230, 0), (40, 255, 40)
TARGET_ARM_PX, DETECTION_RADIUS_PX = 7, 10  # [px] at the camera's full resolution


def draw_overlays(image: np.ndarray, p_meas, p_d, path, scale: int = 1) -> np.ndarray:
    """The camera frame with the detected marker, the target and the recent pixel path
    (pixels of the camera's full resolution), drawn into `image` at 1/`scale` of it (the
    marks' sizes scaled alike, to look the same once the image is drawn at one size)."""
    out = image.copy()

    def at(p) -> np.ndarray:  # cv2's 2 bits of sub-pixel precision, in the image's pixels
        return np.round(((np.asarray(p, float) + 0.5) / scale - 0.5) * 4).astype(np.int32)

    if len(path) > 1:
        cv2.polylines(out, [at(path).reshape(-1, 1, 2)], False, PATH_RGB, 1,
                      cv2.LINE_AA, shift=2)
    u, v = (int(c) for c in at(p_d))
    arm = int(round(4 * TARGET_ARM_PX / scale))
    for du, dv in ((1, 1), (1, -1)):
        cv2.line(out, (u - arm * du, v - arm * dv), (u + arm * du, v + arm * dv), TARGET_RGB,
                 max(1, 2 // scale), cv2.LINE_AA, shift=2)
    if p_meas is not None:
        u, v = (int(c) for c in at(p_meas))
        cv2.circle(out, (u, v), int(round(4 * DETECTION_RADIUS_PX / scale)), DETECTION_RGB,
                   1, cv2.LINE_AA, shift=2)
    return out
