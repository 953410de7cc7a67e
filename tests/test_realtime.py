"""The real-time runner: pacing, falling behind honestly, commands from other threads."""

import re
import time

import numpy as np
import pytest

from hvfc_viewer.app.realtime import RealtimeRunner
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.scenario import scenario_from_dict


@pytest.fixture()
def loop():
    return Loop(scenario_from_dict({"duration": 60.0}), vision="project", log=False)


def slowed(tick):
    """`tick` made to take 2 ms of wall clock per 1 ms of simulated time."""
    def slow_tick():
        t = time.perf_counter()
        tick()
        while time.perf_counter() - t < 0.002:
            pass
    return slow_tick


def test_runs_at_real_time(loop):
    r = RealtimeRunner(loop)
    r.start()
    try:
        time.sleep(0.3)
        t0, w0 = r.latest().snapshot.t, time.perf_counter()
        time.sleep(1.5)
        rate = (r.latest().snapshot.t - t0) / (time.perf_counter() - w0)
        assert rate == pytest.approx(1.0, abs=0.1)
        assert not r.latest().behind
    finally:
        r.stop()


def test_a_machine_too_slow_runs_slower_than_real_time_and_says_so(loop):
    tick, slow_tick = loop.tick, slowed(loop.tick)

    loop.tick = slow_tick
    r = RealtimeRunner(loop)
    r.start()
    try:
        time.sleep(2.0)
        pub = r.latest()
        assert pub.behind
        assert 0.3 < pub.rtf < 0.6
        # it does not try to catch up later: the deficit is dropped, not banked
        loop.tick = tick
        time.sleep(1.5)
        assert 0.9 < r.latest().rtf < 1.1
        assert not r.latest().behind
    finally:
        r.stop()


def test_commands_from_other_threads_apply_and_bad_ones_are_recorded(loop):
    r = RealtimeRunner(loop)
    r.start()
    try:
        r.submit(lambda lp: setattr(lp, "f_d", 5.0))
        r.grab("panda_link9", np.zeros(3))  # not a link: refused, the loop runs on
        t0 = time.time()
        while (loop.f_d != 5.0 or not r.errors) and time.time() - t0 < 5:
            time.sleep(0.01)
        assert loop.f_d == 5.0
        assert "unknown link 'panda_link9'" in r.errors[-1]
        for bad, says in ((float("nan"), "must be finite, got nan"),  # refused, f_d kept
                          (200.0, "must be <= 30.0, got 200.0"),
                          (1e308, "must be <= 30.0, got 1e+308"),
                          (0.1, "must be >= 0.5, got 0.1")):
            r.submit(lambda lp, bad=bad: setattr(lp, "f_d", bad))
            t0 = time.time()
            while f"f_d: {says}" not in r.errors[-1] and time.time() - t0 < 5:
                time.sleep(0.01)
            assert r.errors[-1] == f"ConfigError: f_d: {says} (admissible: 0.5 to 30 N)"
        assert loop.f_d == 5.0 and loop.force_bound == 15.0
        r.submit(lambda lp: setattr(lp, "law_name", "lqr"))
        t0 = time.time()
        while "law: expected one of" not in r.errors[-1] and time.time() - t0 < 5:
            time.sleep(0.01)
        assert "law: expected one of ('hvfc', 'pvfc', 'extended'), got 'lqr'" in r.errors[-1]
        assert loop.law_name == "hvfc"
        t = r.latest().snapshot.t
        time.sleep(0.2)
        assert r.latest().snapshot.t > t and r.alive
    finally:
        r.stop()
    assert not r.alive


def test_display_frames_come_when_asked_with_a_recent_depth_image(loop):
    """A frame per request; its depth image (a quarter of its resolution) rendered again
    only when it is DEPTH_MAX_AGE old, and none when no reader asks for it."""
    from hvfc_viewer.app.realtime import DEPTH_MAX_AGE, DEPTH_SCALE

    r = RealtimeRunner(loop)
    r.start()
    try:
        def frame(depth):
            seq = r.latest().image_seq if r.latest() else 0
            r.want_frame(depth)
            t0 = time.monotonic()
            while (p := r.latest()) is None or p.image_seq == seq:
                assert time.monotonic() - t0 < 5.0, "no frame"
                time.sleep(0.002)
            return p

        first = frame(True)
        assert first.image.shape == (480, 640, 3)
        assert first.depth.shape == (480 // DEPTH_SCALE, 640 // DEPTH_SCALE)
        assert first.depth_time == first.image_time  # rendered with it
        # (the publication read may be a later one than the frame's: times are the frame's)
        two = [frame(True), frame(True)]
        near = [p for p in two if p.image_time - first.depth_time < DEPTH_MAX_AGE]
        assert near  # frames come at the publication rate (30 a second)
        for p in near:  # within DEPTH_MAX_AGE: reused
            assert p.depth is first.depth and p.depth_time == first.depth_time
            assert p.image_time > first.image_time  # a new frame all the same
        def past(t):  # simulated time, whatever the loop's pace
            while r.latest().snapshot.t < t:
                time.sleep(0.005)

        newest = max((first, *two), key=lambda p: p.depth_time)  # the last depth rendered
        past(newest.depth_time + DEPTH_MAX_AGE + 0.01)
        later = frame(True)
        assert later.depth is not newest.depth and later.depth_time == later.image_time
        assert later.image_time - newest.depth_time >= DEPTH_MAX_AGE
        past(later.depth_time + DEPTH_MAX_AGE + 0.01)
        assert frame(False).depth is None  # old, and nobody asked
    finally:
        r.stop()


def test_a_loop_behind_real_time_renders_fewer_display_frames(loop):
    """The loop comes first: while it is more than FRAME_MAX_LAG behind wall-clock time a
    wanted display frame waits. At half real time the lag climbs to MAX_LAG (100 ms), is
    dropped, and climbs again: frames only in the first 30 ms of each climb (~1 in 6 of
    the requests, where every request is served when it keeps up)."""
    tick, slow_tick = loop.tick, slowed(loop.tick)

    r = RealtimeRunner(loop)
    r.start()
    try:
        time.sleep(0.5)
        loop.tick = slow_tick
        time.sleep(0.5)
        seq = r.latest().image_seq
        for _ in range(20):  # a page asking, again and again, for 1 s
            r.want_frame()
            time.sleep(0.05)
        assert r.latest().behind
        behind = r.latest().image_seq - seq
        assert behind <= 8, behind  # of 20 asked
        loop.tick = tick
        time.sleep(1.5)
        seq = r.latest().image_seq
        for _ in range(20):  # the same requests, the loop in real time
            r.want_frame()
            time.sleep(0.05)
        kept = r.latest().image_seq - seq
        print(f"frames for 20 requests: {behind} behind real time, {kept} in it")
        assert kept >= 15, (behind, kept)
    finally:
        r.stop()


def test_a_display_frame_comes_at_the_largest_resolution_asked_for(loop):
    """want_frame(scale=s): the frame at 1/s of the camera's resolution; of several asks
    before a publication, the largest resolution wins; a paused loop renders its frame
    again only when it is asked for larger; a scale that is not one of DISPLAY_SCALES is
    refused with a clear error."""
    from hvfc_viewer.app.realtime import DISPLAY_SCALES

    r = RealtimeRunner(loop)
    r.start()
    try:
        def frame(*scales):
            seq = r.latest().image_seq if r.latest() else 0
            for s in scales:
                r.want_frame(False, s)
            t0 = time.monotonic()
            while (p := r.latest()) is None or p.image_seq == seq:
                assert time.monotonic() - t0 < 5.0, "no frame"
                time.sleep(0.002)
            return p

        half = frame(2)
        assert half.image.shape == (240, 320, 3) and half.image_scale == 2
        assert frame(4).image.shape == (120, 160, 3)
        both = frame(2, 1, 4)
        assert both.image.shape == (480, 640, 3) and both.image_scale == 1
        r.set_paused(True)
        while not r.latest().paused:
            time.sleep(0.005)
        small = frame(2)  # (the frame before the pause was full)
        assert small.image_scale == 2
        seq = small.image_seq
        r.want_frame(False, 2)  # the same picture: not rendered again
        time.sleep(0.2)
        assert r.latest().image_seq == seq
        larger = frame(1)
        assert larger.image_scale == 1 and larger.image_time == small.image_time
        for bad in (0, 3, 1.5, 2.0, True, None):
            with pytest.raises(ValueError, match=re.escape(f"expected one of {DISPLAY_SCALES}")):
                r.want_frame(False, bad)
        assert r.alive
    finally:
        r.stop()


def test_a_gizmo_dragged_far_away_pulls_at_most_the_maximum_and_says_so(loop):
    """The gizmo at (1e6, 1e6, 1e6) m (it used to pull with 2.6e8 N: MuJoCo reset itself):
    the spring's force is clipped to DISTURBANCE_MAX_N, `push_clipped` says so, the physics
    stays sound and time runs on; a position that is not finite is refused; near the link
    the spring is the spring."""
    from hvfc_viewer.rig.plant import DISTURBANCE_MAX_N

    r = RealtimeRunner(loop)
    r.start()
    try:
        def published(until):
            t0 = time.monotonic()
            while not until(p := r.latest()):
                assert time.monotonic() - t0 < 5.0, "not published"
                time.sleep(0.005)
            return p

        published(lambda p: p is not None)
        for far in ((1e6, 1e6, 1e6), (-1e308, 1e308, 1e308)):
            r.grab("panda_link5", np.array(far))
            p = published(lambda p, far=far: p.push_clipped and p.grab_point is not None
                          and np.all(np.sign(p.spring_force) == np.sign(far)))
            assert np.linalg.norm(p.spring_force) == pytest.approx(DISTURBANCE_MAX_N)
        times = [published(lambda p, s=p.seq + k: p.seq > s).snapshot.t for k in range(10)]
        assert np.all(np.diff(times) > 0.0)
        assert loop.plant.unstable is None and loop.safety_reason != "simulation unstable"
        r.grab("panda_link5", np.array([np.nan, 0.0, 0.0]))
        t0 = time.monotonic()
        while "gizmo position" not in (r.errors[-1] if r.errors else ""):
            assert time.monotonic() - t0 < 5.0
            time.sleep(0.01)
        assert r.errors[-1] == ("ValueError: gizmo position: expected 3 finite numbers [m], "
                                "got [nan, 0.0, 0.0]")
        r.grab("panda_link5", None)
        p = published(lambda p: not p.push_clipped and not p.spring_force.any())
        r.reset()
        published(lambda p: not p.snapshot.stopped and p.snapshot.t < 0.5)
        point = r.latest().grab_point
        r.grab("panda_link5", point + np.array([0.0, 0.0, 0.1]))
        p = published(lambda p: p.spring_force.any())
        assert not p.push_clipped
        assert np.linalg.norm(p.spring_force) == pytest.approx(15.0, rel=0.05)  # 150 N/m
        assert r.alive
    finally:
        r.stop()
