"""The real-time runner: pacing, falling behind honestly, commands from other threads.

The pacing is tested on a clock of the test's own (`SteppedClock`, put in place of the
runner module's `time`): wall-clock time passes only when the test says so, and a tick
costs what the test says, so the figures are exact whatever else the machine runs."""

import re
import threading
import time

import numpy as np
import pytest
from conftest import scaled, wait_until

from hvfc_viewer.sim import realtime
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.realtime import MAX_LAG, RealtimeRunner
from hvfc_viewer.sim.scenario import scenario_from_dict

TICK = 0.001  # [s] the loop's simulated time step


@pytest.fixture()
def loop():
    return Loop.from_scenario(scenario_from_dict({"duration": 60.0}), vision="project", log=False)


class SteppedClock:
    """The runner's `time` (perf_counter, sleep), on which wall-clock time passes only as
    far as the test allows (`advance`). The runner's thread spends it: a sleep, a tick's
    `tick_cost`, EPSILON a reading (its own work); it waits where it would pass beyond."""

    EPSILON = 1e-6  # [s] a reading of the clock

    def __init__(self) -> None:
        self.now = 0.0  # [s] the runner's wall-clock time
        self.allowed = 0.0  # [s] it may run up to here
        self.tick_cost = 0.0  # [s] of wall-clock time a tick takes
        self.waiting = False  # the runner's thread waits for time to be allowed ...
        self.needs = 0.0  # [s] ... up to here
        self._cond = threading.Condition()

    def _spend(self, seconds: float) -> None:
        with self._cond:
            while self.now + seconds > self.allowed:
                self.waiting, self.needs = True, self.now + seconds
                self._cond.notify_all()
                self._cond.wait()
            self.waiting = False
            self.now += seconds

    def perf_counter(self) -> float:
        self._spend(self.EPSILON)
        return self.now

    def sleep(self, seconds: float) -> None:
        self._spend(max(seconds, 0.0))

    def costly(self, tick):
        """`tick` taking `tick_cost` of this clock's time."""
        def timed_tick():
            tick()
            self._spend(self.tick_cost)
        return timed_tick

    def advance(self, seconds: float) -> None:
        """Let `seconds` of wall-clock time pass, and return once the runner has spent
        them (it waits for more)."""
        with self._cond:
            self.allowed += seconds
            self._cond.notify_all()
            if not self._cond.wait_for(lambda: self.waiting and self.needs > self.allowed,
                                       timeout=scaled(60.0)):
                raise TimeoutError(f"the runner did not spend {seconds} s of its clock "
                                   f"(at {self.now:.4f} s of {self.allowed:.4f})")

    def release(self) -> None:
        """Time runs freely again (the runner can see its stop)."""
        with self._cond:
            self.allowed = float("inf")
            self._cond.notify_all()


@pytest.fixture()
def clock(monkeypatch, loop):
    c = SteppedClock()
    monkeypatch.setattr(realtime, "time", c)
    loop.tick = c.costly(loop.tick)
    yield c
    c.release()


def test_runs_at_real_time(loop, clock):
    """Simulated time follows the clock, a tick for each millisecond of it."""
    r = RealtimeRunner(loop)
    r.start()
    try:
        clock.advance(0.3)
        t0, w0 = loop.plant.time, clock.now
        clock.advance(1.5)
        rate = (loop.plant.time - t0) / (clock.now - w0)
        assert rate == pytest.approx(1.0, abs=0.002)
        pub = r.latest()
        assert pub.rtf == pytest.approx(1.0, abs=0.002)
        assert not pub.behind
    finally:
        clock.release()
        r.stop()


def test_on_the_wall_clock_it_runs_and_is_never_ahead_of_it(loop):
    """The runner on the real clock: time advances, and never faster than the wall clock
    (a deficit is caught up only while it is less than MAX_LAG)."""
    r = RealtimeRunner(loop)
    r.start()
    try:
        wait_until(lambda: loop.plant.time > 0.1, what="the loop to run")
        t0, w0 = loop.plant.time, time.perf_counter()
        time.sleep(1.0)
        ran, wall = loop.plant.time - t0, time.perf_counter() - w0
        assert 0.0 < ran <= wall + MAX_LAG + 2 * TICK, (ran, wall)
    finally:
        r.stop()


def test_a_machine_too_slow_runs_slower_than_real_time_and_says_so(loop, clock):
    """Ticks that take 2 ms of wall clock each: half real time, said; back at full speed
    it does not catch up the second it lost: the deficit is dropped, not banked."""
    r = RealtimeRunner(loop)
    r.start()
    try:
        clock.tick_cost = 2 * TICK
        clock.advance(2.0)
        pub = r.latest()
        assert pub.behind
        assert pub.rtf == pytest.approx(0.5, abs=0.01)
        clock.tick_cost = 0.0
        t0, w0 = loop.plant.time, clock.now
        clock.advance(1.5)
        ran, wall = loop.plant.time - t0, clock.now - w0
        # (the lag of the moment, under MAX_LAG, is made up; the second lost is not)
        assert wall - TICK <= ran <= wall + MAX_LAG + TICK, (ran, wall)
        assert r.latest().rtf == pytest.approx(1.0, abs=0.002)
        assert not r.latest().behind
    finally:
        clock.release()
        r.stop()


def published_rates(runner: RealtimeRunner) -> list[tuple[bool, float]]:
    """(paused, rtf) of every publication from now on, in order."""
    seen: list[tuple[bool, float]] = []
    publish = runner._publish

    def recording(now, lag=0.0):
        publish(now, lag)
        pub = runner.latest()
        seen.append((pub.paused, pub.rtf))
    runner._publish = recording
    return seen


def test_right_after_a_pause_the_rate_is_measured_from_the_resume(loop, clock):
    """A pause shorter than a publication's period is never published as paused: the
    first publications after it still give the rate, measured from the resume (they gave
    0.0, as a stall would)."""
    r = RealtimeRunner(loop)
    r.start()
    try:
        clock.advance(1.5)
        seen = published_rates(r)
        for _ in range(5):
            r.set_paused(True)
            clock.advance(0.011)
            r.set_paused(False)
            clock.advance(0.2)
        running = [rtf for paused, rtf in seen if not paused]
        assert len(running) >= 5
        assert min(running) == pytest.approx(1.0, abs=0.05), running
    finally:
        clock.release()
        r.stop()


def test_a_stall_longer_than_the_window_shows_as_the_slow_rate_it_was(loop, clock):
    """One tick that takes 1.5 s of wall clock (longer than the RTF's window): the rate
    published after it is the tick over those 1.5 s, not 0.0 (no estimate)."""
    r = RealtimeRunner(loop)
    r.start()
    try:
        clock.advance(1.5)
        seen = published_rates(r)
        clock.tick_cost = 1.5
        clock.advance(1.5)
        clock.tick_cost = 0.0
        clock.advance(0.01)
        assert seen, "nothing published after the stall"
        assert 0.0 < seen[0][1] < 0.01, seen[:3]
    finally:
        clock.release()
        r.stop()


def test_commands_from_other_threads_apply_and_bad_ones_are_recorded(loop):
    r = RealtimeRunner(loop)
    r.start()
    try:
        r.submit(lambda lp: setattr(lp, "f_d", 5.0))
        r.grab("panda_link9", np.zeros(3))  # not a link: refused, the loop runs on
        t0 = time.time()
        while (loop.f_d != 5.0 or not r.errors) and time.time() - t0 < scaled(5.0):
            time.sleep(0.01)
        assert loop.f_d == 5.0
        assert "unknown link 'panda_link9'" in r.errors[-1]
        for bad, says in ((float("nan"), "must be finite, got nan"),  # refused, f_d kept
                          (200.0, "must be <= 30.0, got 200.0"),
                          (1e308, "must be <= 30.0, got 1e+308"),
                          (0.1, "must be >= 0.5, got 0.1")):
            r.submit(lambda lp, bad=bad: setattr(lp, "f_d", bad))
            t0 = time.time()
            while f"f_d: {says}" not in r.errors[-1] and time.time() - t0 < scaled(5.0):
                time.sleep(0.01)
            assert r.errors[-1] == f"ConfigError: f_d: {says} (admissible: 0.5 to 30 N)"
        assert loop.f_d == 5.0 and loop.force_bound == 15.0
        r.submit(lambda lp: setattr(lp, "law_name", "lqr"))
        t0 = time.time()
        while "law: expected one of" not in r.errors[-1] and time.time() - t0 < scaled(5.0):
            time.sleep(0.01)
        assert ("law: expected one of ('hvfc', 'pvfc', 'extended') or 'package.module:Class', "
                "got 'lqr'") in r.errors[-1]
        assert loop.law_name == "hvfc"
        t = r.latest().snapshot.t
        wait_until(lambda: r.latest().snapshot.t > t, 1.0, "the loop to run on")
        assert r.alive
    finally:
        r.stop()
    assert not r.alive


def test_display_frames_come_when_asked_with_a_recent_depth_image(loop):
    """A frame per request; its depth image (a quarter of its resolution) rendered again
    only when it is DEPTH_MAX_AGE old, and none when no reader asks for it."""
    from hvfc_viewer.sim.realtime import DEPTH_MAX_AGE, DEPTH_SCALE

    r = RealtimeRunner(loop)
    r.start()
    try:
        def frame(depth):
            seq = r.latest().image_seq if r.latest() else 0
            r.want_frame(depth)
            t0 = time.monotonic()
            while (p := r.latest()) is None or p.image_seq == seq:
                assert time.monotonic() - t0 < scaled(5.0), "no frame"
                time.sleep(0.002)
            return p

        first = frame(True)
        assert first.image.shape == (480, 640, 3)
        assert first.depth.shape == (480 // DEPTH_SCALE, 640 // DEPTH_SCALE)
        assert first.depth_time == first.image_time  # rendered with it
        # (the publication read may be a later one than the frame's: times are the frame's)
        # frames come at the publication rate (30 a second): one within DEPTH_MAX_AGE
        # of the depth image, unless this thread was kept waiting (a busy machine)
        two = [frame(True), frame(True)]
        for _ in range(20):
            if two[0].image_time - first.depth_time < DEPTH_MAX_AGE:
                break
            first = frame(True)
            two = [frame(True), frame(True)]
        reused, before = 0, first
        for p in two:
            assert p.image_time > before.image_time  # a new frame all the same
            if p.depth_time == before.depth_time:  # within DEPTH_MAX_AGE: reused
                assert p.depth is before.depth
                assert p.image_time - before.depth_time < DEPTH_MAX_AGE
                reused += 1
            else:  # rendered again with its frame
                assert p.depth_time == p.image_time
                assert p.image_time - before.depth_time >= DEPTH_MAX_AGE
            before = p
        assert reused >= 1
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


def test_a_loop_behind_real_time_renders_fewer_display_frames(loop, clock):
    """The loop comes first: while it is more than FRAME_MAX_LAG behind wall-clock time a
    wanted display frame waits. At half real time the lag climbs to MAX_LAG (100 ms), is
    dropped, and climbs again: frames only in the first 30 ms of each climb (~1 in 6 of
    the requests on a real clock; on this one, its 2 ms ticks exact, the publications fall
    later in the climb: none), where every request is served when it keeps up. (Frames
    rendered at their publication: a frame thread's render takes real time, which this
    clock does not wait for.)"""
    r = RealtimeRunner(loop, frame_thread=False)
    r.start()

    def frames_for_20_requests() -> int:  # a page asking, again and again, for 1 s
        seq = r.latest().image_seq
        for _ in range(20):
            r.want_frame()
            clock.advance(0.05)
        return r.latest().image_seq - seq

    try:
        clock.advance(0.5)
        clock.tick_cost = 2 * TICK
        clock.advance(0.5)
        behind = frames_for_20_requests()
        assert r.latest().behind
        clock.tick_cost = 0.0
        clock.advance(1.5)
        kept = frames_for_20_requests()
        assert not r.latest().behind
        print(f"frames for 20 requests: {behind} behind real time, {kept} in it")
        assert behind <= 8, (behind, kept)
        assert kept == 20, (behind, kept)
    finally:
        clock.release()
        r.stop()


def test_a_display_frame_comes_at_the_largest_resolution_asked_for(loop):
    """want_frame(scale=s): the frame at 1/s of the camera's resolution; of several asks
    before a publication, the largest resolution wins; a paused loop renders its frame
    again only when it is asked for larger; a scale that is not one of DISPLAY_SCALES is
    refused with a clear error."""
    from hvfc_viewer.sim.realtime import DISPLAY_SCALES

    r = RealtimeRunner(loop)
    r.start()
    try:
        def frame(*scales):
            seq = r.latest().image_seq if r.latest() else 0
            for s in scales:
                r.want_frame(False, s)
            t0 = time.monotonic()
            while (p := r.latest()) is None or p.image_seq == seq:
                assert time.monotonic() - t0 < scaled(5.0), "no frame"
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
                assert time.monotonic() - t0 < scaled(5.0), "not published"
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
            assert time.monotonic() - t0 < scaled(5.0)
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
