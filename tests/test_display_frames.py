"""Display frames rendered on a thread of their own: the same pixels as the plant's own
renders of that posture, one frame in hand at a time, a failed render said and survived,
and in the runner each frame published with the loop's state at its moment."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from conftest import scaled

from hvfc_viewer.rig.plant import Plant
from hvfc_viewer.sim.display_frames import DisplayFrames, FrameOrder
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.realtime import RealtimeRunner
from hvfc_viewer.sim.scenario import load_scenario


def wait_for_frame(frames: DisplayFrames):
    t0 = time.monotonic()
    while (done := frames.take()) is None:
        assert time.monotonic() - t0 < scaled(10.0), "no frame rendered"
        time.sleep(0.002)
    return done


@pytest.fixture(scope="module")
def plant():
    p = Plant()
    q = p.scene.q0 + np.array([0.1, -0.2, 0.1, 0.15, 0.0, -0.1, 0.3])
    p.reset(q)
    p.set_surface_offset([0.0, 0.0, 0.01])
    yield p
    p.close_renderers()


def test_a_frame_rendered_on_its_thread_is_the_plant_s_own_render_of_that_posture(plant):
    seen_on = []
    renders = plant.posture_renders()
    render = renders.render
    renders.render = lambda *a: (seen_on.append(threading.current_thread().name),
                                 render(*a))[1]
    frames = DisplayFrames(renders)
    try:
        frames.order(FrameOrder(plant.posture(), None, 2, 4))
        done = wait_for_frame(frames)
    finally:
        frames.close()
    assert done.error is None and seen_on == ["hvfc-frames", "hvfc-frames"]
    np.testing.assert_array_equal(done.image, plant.render_display(2))
    np.testing.assert_array_equal(done.depth, plant.render_depth(4))
    assert done.order.posture.time == plant.time


def test_one_frame_in_hand_at_a_time_and_a_failed_render_is_said(plant):
    frames = DisplayFrames(plant.posture_renders())
    try:
        assert not frames.busy and frames.take() is None
        frames.order(FrameOrder(plant.posture(), None, 3, None))  # 640x480 / 3: no
        assert frames.busy  # (rendering, or rendered and not taken)
        with pytest.raises(RuntimeError, match="already in hand"):
            frames.order(FrameOrder(plant.posture(), None, 2, None))
        failed = wait_for_frame(frames)
        assert failed.image is None and "whole divisor" in failed.error
        assert not frames.busy
        frames.order(FrameOrder(plant.posture(), None, 4, None))  # the thread goes on
        assert wait_for_frame(frames).image.shape == (120, 160, 3)
    finally:
        frames.close()


def test_a_published_frame_comes_with_the_loop_s_state_at_its_moment():
    loop = Loop.from_scenario(load_scenario("default"), vision="project")
    r = RealtimeRunner(loop)
    r.start()
    try:
        last = -1.0
        for _ in range(3):
            seq = r.latest().image_seq if r.latest() else 0
            r.want_frame(False, 2)
            t0 = time.monotonic()
            while (p := r.latest()) is None or p.image_seq == seq:
                assert time.monotonic() - t0 < scaled(10.0), "no frame"
                time.sleep(0.001)
            # the frame's posture is the one its snapshot's tick stepped to
            assert p.image_time - p.image_snapshot.t == pytest.approx(loop.dt, abs=1e-9)
            # published once rendered, at a later publication: the loop ticked meanwhile
            assert p.snapshot.t > p.image_time > last
            last = p.image_time
    finally:
        r.stop()
