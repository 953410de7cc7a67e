"""The camera view's picture: the 3D scene's overlays drawn into the camera image, in
register (projected with the camera model) and hidden behind what the image's depth shows."""

import numpy as np
import pytest

from hvfc_viewer.app.camera_view import Letterbox
from hvfc_viewer.app.picture_overlays import (
    FORCE_RGB,
    TARGET_RGB,
    ZETA_RGB,
    Projector,
    draw_scene_overlays,
)
from hvfc_viewer.app.scene_nodes import FORCE_ARROW_SCALE
from hvfc_viewer.rig.camera import PinholeCamera

CAM = PinholeCamera.from_pose(np.array([0.5, 0.0, 1.5]), np.array([0.5, 0.0, 0.0]), 45.0,
                              640, 480)
PLANE_DEPTH = 1.5  # [m] the floor (z = 0) seen straight down


def floor_depth(scale=2):
    return np.full((480 // scale, 640 // scale), PLANE_DEPTH, np.float32)


def close(image, pixel, rgb, tol=40):
    u, v = (int(round(c)) for c in pixel)
    return np.abs(image[v, u].astype(float) - rgb).max() < tol


def test_the_overlays_land_on_the_pixels_of_their_points():
    x = np.array([0.55, 0.05, 0.0])
    target = np.array([0.40, -0.08, 0.0])
    F_side = np.array([8.0, 0.0, 0.0])  # along +x: across the image
    out = draw_scene_overlays(np.zeros((480, 640, 3), np.uint8), CAM, floor_depth(), x,
                              F_side, target)
    assert close(out, CAM.pixel(x), ZETA_RGB)  # zeta, end-on: a dot on the tip
    assert close(out, CAM.pixel(target), TARGET_RGB)  # the target ball
    mid = x - 0.5 * FORCE_ARROW_SCALE * F_side  # half-way along the arrow (it ends at x)
    assert close(out, CAM.pixel(mid), FORCE_RGB)
    # nothing else drawn far from them
    assert out[:100, :100].max() == 0
    blank = draw_scene_overlays(np.zeros((480, 640, 3), np.uint8), CAM, None, x, 0 * F_side)
    assert close(blank, CAM.pixel(x), ZETA_RGB)


def test_an_overlay_behind_what_the_image_shows_is_not_drawn():
    x = np.array([0.45, 0.0, 0.0])
    F_side = np.array([-12.0, 0.0, 0.0])  # the arrow, ending at x, starts on its right
    depth = floor_depth()
    mid_u = CAM.pixel(x - 0.5 * FORCE_ARROW_SCALE * F_side)[0]
    depth[:, int(mid_u / 2):] = 1.0  # something 0.5 m above the floor on the right half
    out = draw_scene_overlays(np.zeros((480, 640, 3), np.uint8), CAM, depth, x, F_side)
    start = x - 0.2 * FORCE_ARROW_SCALE * F_side
    end = x - 0.8 * FORCE_ARROW_SCALE * F_side
    assert close(out, CAM.pixel(start), FORCE_RGB)  # in front of the floor: drawn
    assert out[int(round(CAM.pixel(end)[1])), int(round(CAM.pixel(end)[0]))].max() == 0
    # the target ball under it too
    target = np.array([0.70, 0.0, 0.0])
    assert CAM.pixel(target)[0] > mid_u
    hidden = draw_scene_overlays(np.zeros((480, 640, 3), np.uint8), CAM, depth, x,
                                 0 * F_side, target)
    assert hidden[int(round(CAM.pixel(target)[1])), int(round(CAM.pixel(target)[0]))].max() == 0
    assert Projector(CAM, depth).visible(x) and not Projector(CAM, depth).visible(target)


def test_the_letterbox_fits_the_image_to_any_canvas():
    box = Letterbox.fit(640, 480, 1280 / 800)  # wider: bars left and right
    assert (box.padded_W, box.padded_H, box.left, box.top) == (768, 480, 64, 0)
    np.testing.assert_allclose(box.pixel_from_screen(*box.screen_from_pixel(12.3, 400.7)),
                               [12.3, 400.7])
    assert box.pixel_from_screen(0.01, 0.5) is None  # on a bar
    tall = Letterbox.fit(640, 480, 0.9)  # narrower: bars above and below, not whole pixels
    assert tall.padded_W == 640 and tall.padded_H == pytest.approx(640 / 0.9)
    assert tall.screen_from_pixel(-0.5, -0.5)[1] == pytest.approx(tall.top / tall.padded_H)
    with pytest.raises(ValueError, match="positive"):
        Letterbox.fit(640, 480, float("nan"))


@pytest.mark.parametrize("scale", [1, 2, 4])
def test_the_2d_overlays_land_on_their_pixels_in_a_frame_drawn_smaller(scale):
    """draw_overlays into a frame at 1/scale of the camera's resolution (a display frame
    for a small panel): the target's cross and the detection's circle are centred on the
    full-resolution pixels' places in it, (p + 0.5) / scale - 0.5, and keep their size
    relative to the frame (as wide, in full-resolution pixels, as at scale 1)."""
    import cv2

    from hvfc_viewer.app.mirror import draw_overlays

    def marks(scale):
        frame = np.zeros((480 // scale, 640 // scale, 3), np.uint8)
        cross = draw_overlays(frame, None, p_d, [], scale)
        circle = draw_overlays(frame, p_meas, (-100.0, -100.0), [], scale)
        assert not frame.any()  # drawn into a copy
        for img, rgb in ((cross, (255, 230, 0)), (circle, (40, 255, 40))):
            mask = cv2.inRange(img, np.array(rgb) // 3, np.array(rgb)).astype(float)
            v, u = np.indices(mask.shape)
            centre = np.array([(u * mask).sum(), (v * mask).sum()]) / mask.sum()
            yield centre, np.ptp(np.nonzero(mask)[1]) * scale  # [full-resolution px]

    p_d, p_meas = np.array([301.3, 217.6]), np.array([402.0, 150.0])
    full = list(marks(1))
    for (centre, width), (_, full_width), at in zip(marks(scale), full, (p_d, p_meas),
                                                    strict=True):
        np.testing.assert_allclose(centre, (at + 0.5) / scale - 0.5, atol=0.2)
        assert abs(width - full_width) <= 2 * scale, (width, full_width)
