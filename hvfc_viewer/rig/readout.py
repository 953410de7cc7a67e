"""A window of the camera image rendered on its own: a region-of-interest readout.

Industrial cameras can read out a window of their sensor (an ROI, or AOI) instead of the
full frame, and visual servoing rigs use it to track a marker at little cost. Here the
window is rendered with the full camera's projection, shifted so that only the window's
pixels land in a small framebuffer: llvmpipe then shades ~6.5k pixels instead of 307k
(an 81x81 window 2.3-2.7 ms against 10-12 for the full frame; with MuJoCo's offscreen
framebuffer left at the full image's size it shaded the whole shifted viewport that fell
inside it, up to 640x480, and cost 6.6-7.4 ms).
The window's pixels are the full frame's (`tests/test_rig.py`: at most one grey level
apart, in under 1 % of them; the detected centroid within 0.05 px).

Built on MuJoCo's public rendering API (the same calls as `mujoco.Renderer`).
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
from mujoco import gl_context


class WindowRenderer:
    """Renders the `size` x `size` window of a fixed camera's `width` x `height` image whose
    top-left pixel is (x0, y0)."""

    def __init__(self, model: mujoco.MjModel, camera_id: int, width: int, height: int,
                 size: int, option: mujoco.MjvOption, max_geom: int = 10000) -> None:
        if not 1 <= size <= min(width, height):
            raise ValueError(f"window size {size} must be in [1, {min(width, height)}]")
        self.model, self.width, self.height, self.size = model, width, height, size
        self._option = option
        self._scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = camera_id
        self._gl = gl_context.GLContext(size, size)
        self._gl.make_current()
        # MuJoCo's offscreen framebuffer is the model's offwidth x offheight (the full
        # image): made `size` x `size`, llvmpipe shades the window's pixels only, not all
        # of the shifted viewport that falls inside the full image's framebuffer.
        small = copy.copy(model)  # (the model itself is left as it is)
        small.vis.global_.offwidth = small.vis.global_.offheight = size
        self._context = mujoco.MjrContext(small, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self._read_rect = mujoco.MjrRect(0, 0, size, size)
        self._buffer = np.empty((size, size, 3), np.uint8)

    def render(self, data: mujoco.MjData, x0: int, y0: int) -> np.ndarray:
        """The window's RGB pixels (size, size, 3) uint8, rows top to bottom (a new array)."""
        s, W, H = self.size, self.width, self.height
        if not (0 <= x0 <= W - s and 0 <= y0 <= H - s):
            raise ValueError(f"window ({x0}, {y0}) + {s} px leaves the {W}x{H} image")
        if self._context is None:
            raise RuntimeError("render after close")
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        self._gl.make_current()
        # The full image's viewport, shifted: image row y is OpenGL row H - 1 - y, so the
        # window's rows y0 .. y0 + s - 1 land on the framebuffer's rows s - 1 .. 0.
        viewport = mujoco.MjrRect(-x0, -(H - y0 - s), W, H)
        mujoco.mjr_render(viewport, self._scene, self._context)
        mujoco.mjr_readPixels(self._buffer, None, self._read_rect, self._context)
        return self._buffer[::-1].copy()

    def close(self) -> None:
        if self._context is not None:
            with self._gl.as_current():
                self._context.free()
            self._context = None
            self._gl.free()
