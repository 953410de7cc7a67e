"""The control loop in a background thread, paced to wall-clock time.

`RealtimeRunner` owns the `Loop` (and so the plant): it alone calls `tick()`. Other
threads steer it with commands (`submit`, or the typed helpers below), applied at the
start of the next tick, and read `latest()`: an immutable `Published` record the runner
replaces about 30 times a second. The runner never waits for its readers.

Display frames: the camera frame a page shows is rendered when a reader has asked for one
(`want_frame`), at the next publication, so that no more frames are rendered than the
pages take, at the largest resolution asked for since the last one (a reader that draws
it small asks for 1/2 of it). A reader that draws the 3D overlays into the image (a
camera view) asks for its depth image too, at 1/DEPTH_SCALE of its resolution, rendered
again when it is DEPTH_MAX_AGE old. They are rendered on a thread of their own
(`display_frames`), from a copy of the posture, while the loop ticks on; a frame comes
with the loop's state at its moment (`Published.image_snapshot`: what its marks show).
While the loop is more than FRAME_MAX_LAG behind wall-clock time, a wanted frame waits
for a later publication (the pages then get fewer images, the loop keeps real time).

Pacing: simulated time follows wall-clock time. A machine that cannot keep up drops the
deficit (it runs slower than real time instead of bursting) and says so (`behind`).

A real robot (the loop's `rig`) paces itself: its read() blocks until its next control
tick, so the runner never sleeps between ticks; while paused it goes on with
`Loop.hold_tick` (the robot held by gravity compensation and joint damping, never left
without a command); once the robot has stopped (`Loop.robot_error`: a reflex, a lost
connection) it only applies commands (reset recovers the robot) and publishes.
"""

from __future__ import annotations

import collections
import math
import signal
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..rig.plant import DISTURBANCE_MAX_N
from .display_frames import DisplayFrames, FrameOrder
from .loop import Loop, Snapshot

MAX_LAG = 0.1  # [s] behind wall clock by more than this: drop the deficit
RTF_WINDOW = 1.0  # [s] wall-clock window of the real-time-factor estimate
DEPTH_SCALE = 4  # the display frame's depth image at a quarter of its resolution
DEPTH_MAX_AGE = 0.1  # [s] simulated: a depth image is used for frames up to this much newer
DISPLAY_SCALES = (1, 2, 4)  # a display frame at 1/scale of the camera's resolution
FRAME_MAX_LAG = 0.03  # [s] behind wall clock by more than this: no display frame rendered yet


@dataclass(frozen=True)
class Published:
    """What the page shows of one moment of the simulation (all copies)."""

    seq: int  # increases with every publication
    snapshot: Snapshot
    image: np.ndarray | None  # the newest display frame (RGB), None before the first
    image_scale: int  # its resolution: 1/image_scale of the camera's (1: full)
    image_seq: int  # increases with every new display frame
    image_snapshot: Snapshot | None  # the loop's state at the display frame's moment
    image_time: float  # [s] simulated time the display frame was rendered at (-1: none yet)
    depth: np.ndarray | None  # [m] that frame's depth image (1/DEPTH_SCALE), if one was asked
    depth_time: float  # [s] simulated time the depth image was rendered at (-1: none)
    body_pos: np.ndarray  # (nbody, 3) world positions of the MuJoCo bodies
    body_quat: np.ndarray  # (nbody, 4) wxyz
    grab_point: np.ndarray | None  # [m] world point the gizmo spring pulls (None: off)
    rtf: float  # real-time factor over the last second
    behind: bool  # slower than real time: a deficit was dropped within the last second
    paused: bool
    spring_force: np.ndarray  # [N] world, the gizmo's force on the link
    push_clipped: bool  # the gizmo's spring asks for more than DISTURBANCE_MAX_N: clipped


class RealtimeRunner:
    """Runs `loop.tick()` at 1 kHz simulated time, paced to real time, in its own thread."""

    def __init__(self, loop: Loop, publish_hz: float = 30.0, realtime: bool = True,
                 spring_stiffness: float = 150.0, frame_thread: bool = True) -> None:
        """`frame_thread`: display frames rendered on a thread of their own (False: on
        the loop's, at the publication that orders them)."""
        self.loop = loop
        self.frame_thread = frame_thread
        self.publish_period = 1.0 / publish_hz
        self.realtime = realtime
        self.spring_stiffness = spring_stiffness  # [N/m] gizmo spring
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._paused = False
        self._latest: Published | None = None
        self._seq = 0
        self._spring: tuple[str, np.ndarray] | None = None  # (link, gizmo world position)
        self._push_clipped = False  # the spring's force was clipped on the last tick
        self._grab_link = "panda_link5"
        self._rtf_samples: collections.deque[tuple[float, float]] = collections.deque()
        self._behind = False
        self._depth_wanted = False
        self._scale_wanted = 0  # the smallest display scale asked for since the last frame
        self._frame_in_flight = False  # a frame taken from the asks, not yet published
        # (0: no frame asked for)
        self._scale_lock = threading.Lock()
        self._image: np.ndarray | None = None
        self._depth: np.ndarray | None = None
        self._image_seq = 0
        self._image_snapshot: Snapshot | None = None
        self._frames: DisplayFrames | None = None  # made on the loop's thread, by _run
        self._image_scale = 1
        self._image_time = -1.0  # [s] simulated time of the display frame
        self._depth_time = -1.0  # [s] simulated time of its depth image
        self.errors: list[str] = []  # commands that raised, with the reason
        self.tick_lag = collections.deque(maxlen=20000)  # [s] wall-clock lateness per tick

    # -- life cycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("already started")
        self._thread = threading.Thread(target=self._run, name="hvfc-loop", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)  # the thread closes the loop (renderers, robot)
            self._thread = None
        else:
            self.loop.close()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- commands (any thread) -----------------------------------------------------------
    def submit(self, command) -> None:
        """Apply `command(loop)` at the start of the next tick; errors are recorded."""

        def guarded(loop: Loop) -> None:
            try:
                command(loop)
            except Exception as exc:  # a bad command must not stop the loop
                self.errors.append(f"{type(exc).__name__}: {exc}")

        self.loop.submit(guarded)

    def set_paused(self, paused: bool) -> None:
        self._paused = bool(paused)

    @property
    def paused(self) -> bool:
        """Whether the loop is paused (`set_paused`)."""
        return self._paused

    def reset(self) -> None:
        def do(loop: Loop) -> None:
            self._spring = None
            loop.plant.set_disturbance(None)
            loop.reset()

        self.submit(do)

    def grab(self, link: str, gizmo_world: np.ndarray | None) -> None:
        """Spring from the gizmo to `link`'s grab point; None releases it (force 0). Its
        force is at most DISTURBANCE_MAX_N (`Published.push_clipped` says when it is
        clipped); a position that is not 3 finite numbers is refused (`errors`), and so is
        any push on a real robot (the gizmo pushes the simulated arm)."""
        pos = None if gizmo_world is None else np.array(gizmo_world, float)

        def do(loop: Loop) -> None:
            if loop.rig is not None and pos is not None:
                raise ValueError("gizmo: a push acts on the simulated arm only, not on "
                                 f"the robot at {loop.robot_url}")
            if pos is None:
                self._spring = None
                loop.plant.set_disturbance(None)
            elif pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise ValueError(f"gizmo position: expected 3 finite numbers [m], "
                                 f"got {pos.tolist()}")
            else:
                loop.plant.set_disturbance(link, np.zeros(3))  # validates the name
                self._spring = (link, pos)
            self._grab_link = link

        self.submit(do)

    def select_link(self, link: str) -> None:
        def do(loop: Loop) -> None:
            loop.plant.set_disturbance(link, np.zeros(3))  # validates the name
            loop.plant.set_disturbance(None)
            self._spring = None
            self._grab_link = link

        self.submit(do)

    def latest(self) -> Published | None:
        return self._latest

    @property
    def frame_wanted(self) -> bool:
        """A display frame has been asked for and not yet published."""
        return self._scale_wanted != 0 or self._frame_in_flight

    def want_frame(self, depth: bool = False, scale: int = 1) -> None:
        """Ask for a new display frame at 1/`scale` of the camera's resolution (1, 2 or
        4), with its depth image if `depth`: rendered at the next publication, at the
        largest resolution asked for since the last frame (any thread)."""
        if type(scale) is not int or scale not in DISPLAY_SCALES:  # (2.0 and True are not)
            raise ValueError(f"display scale: expected one of {DISPLAY_SCALES}, got {scale!r}")
        with self._scale_lock:
            if self._scale_wanted == 0 or scale < self._scale_wanted:
                self._scale_wanted = scale
            if depth:
                self._depth_wanted = True

    # -- the thread ----------------------------------------------------------------------
    def _apply_spring(self) -> None:
        """The gizmo's spring on its link, its force clipped to DISTURBANCE_MAX_N (a gizmo
        dragged far away pulls as a person's push at most, never so hard the physics
        fails)."""
        link, target = self._spring
        plant = self.loop.plant
        bid = plant.model.body(link).id
        stretch = target - plant.data.xipos[bid]
        length = math.hypot(*stretch.tolist())  # (no overflow, however far the gizmo)
        self._push_clipped = self.spring_stiffness * length > DISTURBANCE_MAX_N
        scale = DISTURBANCE_MAX_N / length if self._push_clipped else self.spring_stiffness
        plant.set_disturbance(link, scale * stretch)

    def _grab_point(self) -> np.ndarray:
        plant = self.loop.plant
        return plant.data.xipos[plant.model.body(self._grab_link).id].copy()

    def _publish(self, now: float, lag: float = 0.0) -> None:
        loop = self.loop
        snap = loop.snapshot()
        if snap is None:
            return
        d = loop.plant.data
        dist = loop.plant.disturbance()
        force = dist[1] if dist is not None and self._spring is not None else np.zeros(3)
        frames = self._frames
        self._take_frame(frames)
        if self._scale_wanted and lag < FRAME_MAX_LAG and not frames.busy:  # else: later
            self._order_frame(frames, snap)
        self._seq += 1
        self._latest = Published(
            seq=self._seq, snapshot=snap, image=self._image, image_scale=self._image_scale,
            image_seq=self._image_seq, image_snapshot=self._image_snapshot,
            image_time=self._image_time if self._image is not None else -1.0,
            depth=self._depth, depth_time=self._depth_time if self._depth is not None else -1.0,
            body_pos=d.xpos.copy(), body_quat=d.xquat.copy(), grab_point=self._grab_point(),
            rtf=self._rtf(), behind=self._behind, paused=self._paused, spring_force=force,
            push_clipped=self._push_clipped and self._spring is not None)
        self._frame_in_flight = frames.busy  # (a frame ordered: until it is published)

    def _order_frame(self, frames: DisplayFrames, snap: Snapshot) -> None:
        """Hand the frame the browsers asked for to the frame thread (nothing to render:
        paused, the same picture; its depth image, when a recent one will do)."""
        with self._scale_lock:
            depth, self._depth_wanted = self._depth_wanted, False
            scale, self._scale_wanted = self._scale_wanted, 0
            self._frame_in_flight = True  # (until it is published)
        t = self.loop.plant.time
        fresh = (self._image is None or t != self._image_time  # paused: the same picture
                 or scale < self._image_scale)  # (unless it is asked for larger)
        recent = self._depth is not None and 0.0 <= t - self._depth_time < DEPTH_MAX_AGE
        if not depth and not recent:
            self._depth = None
        if fresh or (depth and not recent):
            frames.order(FrameOrder(self.loop.plant.posture(), snap,
                                    scale if fresh else None,
                                    DEPTH_SCALE if depth and not recent else None))

    def _take_frame(self, frames: DisplayFrames) -> None:
        """The frame the frame thread has rendered since, if any, into the publications."""
        done = frames.take()
        if done is None:
            return
        if done.error is not None:
            self.errors.append(f"display frame: {done.error}")
        order = done.order
        if done.image is not None:
            self._image, self._image_snapshot = done.image, order.snapshot
            self._image_seq += 1
            self._image_time = order.posture.time
            self._image_scale = order.scale
        if done.depth is not None:
            self._depth, self._depth_time = done.depth, order.posture.time

    def _sample_rtf(self, now: float) -> None:
        """(now, simulated time) into the RTF's window, which keeps its newest sample older
        than itself: a stall longer than the window shows as its slow rate, not as none."""
        s = self._rtf_samples
        s.append((now, self.loop.plant.time))
        while len(s) > 1 and now - s[1][0] >= RTF_WINDOW:
            s.popleft()

    def _rtf(self) -> float:
        s = self._rtf_samples
        if len(s) < 2 or s[-1][0] - s[0][0] <= 0:
            return 0.0
        return (s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0])

    def _run(self) -> None:
        self._frames = DisplayFrames(self.loop.plant.posture_renders(), self.frame_thread)
        try:
            if self.loop.rig is not None:
                self._run_robot()
            else:
                self._run_paced()
        finally:  # GL contexts belong to the thread that made them: close them here
            self._frames.close()
            self.loop.close()

    def _run_robot(self) -> None:
        """A real robot's loop: at the robot's pace (its read() blocks), held while paused,
        idle (commands and publications only) once the robot has stopped."""
        loop = self.loop
        next_publish = time.perf_counter()
        while not self._stop.is_set():
            idle = loop.robot_error is not None
            if idle:
                loop.apply_commands()  # reset: the robot's recovery
                time.sleep(0.01)
            elif self._paused:
                loop.hold_tick()
            else:
                loop.tick()
            now = time.perf_counter()
            if now >= next_publish:
                self._sample_rtf(now)
                self._publish(now)
                next_publish = now + self.publish_period

    def _run_paced(self) -> None:
        loop = self.loop
        wall0, sim0 = time.perf_counter(), loop.plant.time
        next_publish = wall0
        last_drop = -float("inf")  # wall-clock time the deficit was last dropped
        while not self._stop.is_set():
            now = time.perf_counter()
            if self._paused:
                loop.apply_commands()  # reset and the like still work while paused
                if now >= next_publish:
                    self._publish(now)
                    next_publish = now + self.publish_period
                time.sleep(0.01)
                wall0, sim0 = time.perf_counter(), loop.plant.time
                self._rtf_samples.clear()  # the window starts again where the run resumes
                self._rtf_samples.append((wall0, sim0))
                continue
            if loop.plant.time < sim0 - 1e-9:  # a reset moved simulated time back
                wall0, sim0 = now, loop.plant.time
            target = sim0 + (now - wall0) if self.realtime else float("inf")
            ticks = 0
            while loop.plant.time < target and ticks < 50:
                self.tick_lag.append(time.perf_counter() - wall0 - (loop.plant.time - sim0))
                if self._spring is not None:
                    self._apply_spring()
                loop.tick()
                ticks += 1
                if not self.realtime and time.perf_counter() >= next_publish:
                    break
            now = time.perf_counter()
            lag = sim0 + (now - wall0) - loop.plant.time
            if lag > MAX_LAG:  # cannot keep up: drop the deficit, run slower than real time
                wall0 = now - (loop.plant.time - sim0)
                last_drop = now
            self._behind = now - last_drop < RTF_WINDOW
            self._sample_rtf(now)
            if now >= next_publish:
                self._publish(now, lag if self.realtime else 0.0)
                next_publish = now + self.publish_period
            if self.realtime:
                ahead = loop.plant.time - (sim0 + (time.perf_counter() - wall0))
                if ahead > 0:
                    time.sleep(ahead)


def _interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def serve_until_interrupted(page, banner: str) -> None:
    """Print `banner`, then block until Ctrl-C or SIGTERM (a `kill`, a service manager, a
    container's stop) and stop `page` (a started App or ReplayPage: anything with
    `stop()`), whatever ends the wait; the process then exits as after Ctrl-C, its exit
    handlers run (the page's temporary folder removed)."""
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _interrupt)
    print(banner, flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        page.stop()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)

