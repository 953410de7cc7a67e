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

Only what the window can see is drawn: a geom whose bounding sphere projects wholly
outside the window (plus a margin) is left out of the scene before it is drawn (moved,
for that one update, into a geom group the window's options hide). The pixels are the
same (`tests/test_rig.py`); most of a render's cost is per geom, not per pixel.

Built on MuJoCo's public rendering API (the same calls as `mujoco.Renderer`).
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
from mujoco import gl_context

CULLED_GROUP = 5  # the geom group the window's options hide (MuJoCo has groups 0-5)
CULL_MARGIN_PX = 2.0  # a geom is culled when it clears the window by this much


class WindowRenderer:
    """Renders the `size` x `size` window of a fixed camera's `width` x `height` image whose
    top-left pixel is (x0, y0)."""

    def __init__(self, model: mujoco.MjModel, camera_id: int, width: int, height: int,
                 size: int, option: mujoco.MjvOption, max_geom: int = 10000,
                 cull: bool = True) -> None:
        if not 1 <= size <= min(width, height):
            raise ValueError(f"window size {size} must be in [1, {min(width, height)}]")
        # A copy of its own: culling changes its geom groups for a moment, which no other
        # user of the model (another renderer, a ray cast on another thread) may see.
        self.model = copy.copy(model)
        self.width, self.height, self.size = width, height, size
        self.cull = cull
        self._option = mujoco.MjvOption()  # the caller's, and the culled geoms' group hidden
        self._option.flags[:] = option.flags
        self._option.geomgroup[:] = option.geomgroup
        self._option.geomgroup[CULLED_GROUP] = 0
        self._groups = model.geom_group.copy()
        self._rbound = model.geom_rbound.copy()
        fovy = np.radians(model.cam_fovy[camera_id])
        self._focal = (height / 2.0) / np.tan(fovy / 2.0)  # [px] (PLATFORM.md's pinhole)
        self.culled = 0  # geoms left out of the last render
        self._scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = camera_id
        self._gl = gl_context.GLContext(size, size)
        self._gl.make_current()
        # MuJoCo's offscreen framebuffer is the model's offwidth x offheight (the full
        # image): made `size` x `size`, llvmpipe shades the window's pixels only, not all
        # of the shifted viewport that falls inside the full image's framebuffer.
        small = copy.copy(model)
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
        if self.cull:
            self.model.geom_group[:] = np.where(self._outside(data, x0, y0), CULLED_GROUP,
                                                self._groups)
        try:
            mujoco.mjv_updateScene(self.model, data, self._option, None, self._camera,
                                   mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        finally:
            self.model.geom_group[:] = self._groups
        self._gl.make_current()
        # The full image's viewport, shifted: image row y is OpenGL row H - 1 - y, so the
        # window's rows y0 .. y0 + s - 1 land on the framebuffer's rows s - 1 .. 0.
        viewport = mujoco.MjrRect(-x0, -(H - y0 - s), W, H)
        mujoco.mjr_render(viewport, self._scene, self._context)
        mujoco.mjr_readPixels(self._buffer, None, self._read_rect, self._context)
        return self._buffer[::-1].copy()

    def _outside(self, data: mujoco.MjData, x0: int, y0: int) -> np.ndarray:
        """The geoms whose bounding sphere projects wholly outside the window (its bounding
        cube's corners' extreme pixels, a conservative box; geoms with no bound and those
        reaching behind the camera are kept)."""
        cid = self._camera.fixedcamid
        cRb = np.diag([1.0, -1.0, -1.0]) @ data.cam_xmat[cid].reshape(3, 3).T
        p = (data.geom_xpos - data.cam_xpos[cid]) @ cRb.T  # camera frame: +z forward
        r, f = self._rbound, self._focal
        z_near, z_far = p[:, 2] - r, p[:, 2] + r
        ahead = (r > 0.0) & (z_near > 1e-3)
        near, far = np.where(ahead, z_near, 1.0), np.where(ahead, z_far, 1.0)
        cx, cy = 0.5 * (self.width - 1), 0.5 * (self.height - 1)
        lo_u = f * np.minimum((p[:, 0] - r) / near, (p[:, 0] - r) / far) + cx
        hi_u = f * np.maximum((p[:, 0] + r) / near, (p[:, 0] + r) / far) + cx
        lo_v = f * np.minimum((p[:, 1] - r) / near, (p[:, 1] - r) / far) + cy
        hi_v = f * np.maximum((p[:, 1] + r) / near, (p[:, 1] + r) / far) + cy
        s, m = self.size, CULL_MARGIN_PX
        out = ahead & ((hi_u < x0 - m) | (lo_u > x0 + s + m) | (hi_v < y0 - m)
                       | (lo_v > y0 + s + m))
        self.culled = int(np.count_nonzero(out))
        return out

    def close(self) -> None:
        if self._context is not None:
            with self._gl.as_current():
                self._context.free()
            self._context = None
            self._gl.free()
