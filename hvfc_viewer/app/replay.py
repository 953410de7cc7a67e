"""`hvfc replay RECORD`: a recorded run (sim/record.py) in the browser.

A `time` slider over the record (record time, s from its first tick), play and pause at
0.25x to 4x, steps of one camera frame or 0.1 s either way; the robot at the logged q, the
surface at its logged offset, the F_e arrow and the line of sight zeta (`replay_scene`);
the camera image rendered again from the logged q at the frame the loop saw then, with the
overlays the live page drew (the detection and target of that tick, the tip's recent pixel
path); the plots of the whole run with a cursor at the shown time.

Threads: the viser callbacks only note what was asked (a time, play, a speed); one player
thread owns the playback's plant (its MjData and renderer), poses and renders, and updates
the page.
"""

from __future__ import annotations

import math
import pathlib
import sys
import threading
import time

import numpy as np
import viser

from ..sim.realtime import serve_until_interrupted
from ..sim.record import Record, load_record
from ..study.playback import Playback
from .mirror import PATH_SECONDS, draw_overlays
from .replay_scene import ReplayPlots, ReplayScene
from .software_gl import lighten_if_software, viser_server

SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0}
STEP_S = 0.1  # [s] the long step
DISPLAY_HZ = 30.0  # the player updates the page at most this often
CURSOR_HZ = 5.0  # while playing, the plots' cursor moves at most this often


class ReplayPage:
    """The viser server with the replay's scene, controls, image and plots, and the player
    thread (`start`, `stop`)."""

    def __init__(self, record: Record | str | pathlib.Path, host: str = "127.0.0.1",
                 port: int = 8080) -> None:
        self.record = record if isinstance(record, Record) else load_record(record)
        self.playback = Playback(self.record)  # the player thread's alone once started
        # the recent pixel path the live page draws (PATH_SECONDS), in camera frames
        self._path_frames = max(1, round(PATH_SECONDS * self.playback.scenario.scene.camera.fps))
        pb = self.playback
        self.server = viser_server(host, port)  # viser's page, lighter without a GPU
        self.port = self.server.get_port()
        self.server.on_client_connect(lighten_if_software)  # no GPU: a lower pixel ratio
        self.scene = ReplayScene(self.server, pb)
        gui = self.server.gui
        meta = self.record.meta
        with gui.add_folder("Record"):
            gui.add_markdown(
                f"`{self.record.folder}`  \n{pb.ticks} ticks ({pb.duration:.3f} s), "
                f"{len(pb.frames)} camera frames, vision `{meta.get('vision')}`, "
                f"law at the end `{meta.get('law')}`"
                + (f"  \n**{self.record.note}**" if self.record.partial else ""))
            self.status = gui.add_markdown("")
        with gui.add_folder("Replay"):
            self.slider = gui.add_slider("time", min=0.0, max=max(pb.duration, pb.dt),
                                         step=pb.dt, initial_value=0.0)
            self.play_button = gui.add_button("play", icon=viser.Icon.PLAYER_PLAY)
            self.speed = gui.add_dropdown("speed", tuple(SPEEDS), initial_value="1x")
            self.back_step = gui.add_button(f"back {STEP_S:g} s")
            self.back_frame = gui.add_button("back 1 frame")
            self.forward_frame = gui.add_button("forward 1 frame")
            self.forward_step = gui.add_button(f"forward {STEP_S:g} s")
        cam = pb.camera
        self.image = gui.add_image(np.zeros((cam.height, cam.width, 3), np.uint8),
                                   label="camera", format="jpeg", jpeg_quality=85)
        self.plots = ReplayPlots(gui, pb)
        # What the callbacks ask for, under the lock; the player reads it
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._request: int | None = 0  # a tick to show
        self._playing = False
        self._rate = 1.0
        self._step: tuple[str, int] | None = None  # ("frame" | "time", +1 | -1)
        self._slider_moved = False  # the request came from the slider
        self.shown_tick = -1
        self.shown_frame = -1
        self.images_sent = 0
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wire()

    @property
    def playing(self) -> bool:
        return self._playing

    # -- the callbacks (viser's threads): note the request, wake the player ---------------
    def _wire(self) -> None:
        @self.slider.on_update
        def _(event) -> None:
            if event.client is None:  # the player moved it
                return
            self.seek(self.slider.value, from_slider=True)

        @self.play_button.on_click
        def _(_event) -> None:
            self.set_playing(not self._playing)

        @self.speed.on_update
        def _(_event) -> None:
            if self.speed.value in SPEEDS:  # (a raw client could send anything)
                self.set_speed(SPEEDS[self.speed.value])

        for button, step in ((self.back_step, ("time", -1)), (self.back_frame, ("frame", -1)),
                             (self.forward_frame, ("frame", 1)),
                             (self.forward_step, ("time", 1))):
            button.on_click(lambda _event, step=step: self.step(*step))

    def seek(self, time_s: float, from_slider: bool = False) -> None:
        """Show record time `time_s` [s], clamped to the record (play goes on from there
        if playing); a value that is not a finite number leaves the shown tick. A browser's
        slider asking for a time the record lacks is put back at the time shown."""
        try:
            time_s = float(time_s)
        except (TypeError, ValueError):
            time_s = math.nan
        finite = math.isfinite(time_s)
        tick = self.playback.tick_at(time_s) if finite else max(self.shown_tick, 0)
        with self._lock:
            self._request = tick
            self._slider_moved = from_slider  # the browser's slider is there already
        self._wake.set()
        if from_slider and not (finite and 0.0 <= time_s <= self.playback.duration):
            self.slider.value = self.playback.time_of(tick)

    def set_playing(self, playing: bool) -> None:
        """Play from the shown time (from the start, if at the end), or pause."""
        with self._lock:
            self._playing = bool(playing)
            at_end = self.shown_tick >= self.playback.ticks - 1
            self._request = 0 if playing and at_end else max(self.shown_tick, 0)
        self._label(playing)
        self._wake.set()

    def _label(self, playing: bool) -> None:
        self.play_button.label = "pause" if playing else "play"
        self.play_button.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def set_speed(self, rate: float) -> None:
        with self._lock:
            self._rate = float(rate)
            self._request = max(self.shown_tick, 0)  # the play clock restarts here
        self._wake.set()

    def step(self, unit: str, direction: int) -> None:
        """One camera frame or STEP_S back (-1) or forward (+1); pauses."""
        with self._lock:
            self._step = (unit, direction)
            self._playing = False
        self._label(False)
        self._wake.set()

    # -- the player thread ---------------------------------------------------------------
    def start(self) -> ReplayPage:
        if self._thread is not None:
            raise RuntimeError("already started")
        self._thread = threading.Thread(target=self._run, name="hvfc-replay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(10.0)
            self._thread = None
        else:
            self.playback.close()
        self.server.stop()

    def wait_shown(self, tick: int, timeout: float = 10.0) -> None:
        """Block until the page shows `tick` (tests, scripts)."""
        deadline = time.monotonic() + timeout
        while self.shown_tick != tick:
            if time.monotonic() > deadline:
                raise TimeoutError(f"replay: tick {tick} not shown in {timeout} s "
                                   f"(showing {self.shown_tick})")
            time.sleep(0.005)

    def _stepped(self, tick: int, unit: str, direction: int) -> int:
        pb = self.playback
        if unit == "time":
            return min(max(tick + direction * int(round(STEP_S / pb.dt)), 0), pb.ticks - 1)
        k = pb.frame_before(tick)
        if direction > 0:
            later = np.flatnonzero(pb.frame_ticks > tick)
            return int(pb.frame_ticks[later[0]]) if later.size else pb.ticks - 1
        if k >= 0 and pb.frame_ticks[k] == tick:  # on a frame: to the one before
            k = pb.frame_before(tick - 1) if tick > 0 else -1
        return int(pb.frame_ticks[k]) if k >= 0 else 0

    def _run(self) -> None:
        try:
            self._play()
        finally:  # the renderer's GL context belongs to this thread
            self.playback.close()

    def _play(self) -> None:
        pb = self.playback
        tick, wall0, tick0, next_cursor = 0, time.perf_counter(), 0, 0.0
        while not self._stop.is_set():
            self._wake.clear()  # before reading: a request made from here on wakes the wait
            now = time.perf_counter()
            with self._lock:
                request, step, self._request, self._step = self._request, self._step, None, None
                playing, rate, echo = self._playing, self._rate, not self._slider_moved
                self._slider_moved = False
            if step is not None:
                request = self._stepped(tick, *step)
            if request is not None:
                tick, wall0, tick0 = request, now, request
            elif playing:
                tick = min(tick0 + int((now - wall0) * rate / pb.dt), pb.ticks - 1)
                if tick == pb.ticks - 1:  # the end: stop there
                    with self._lock:
                        self._playing = playing = False
                    self._label(False)
            if tick != self.shown_tick:
                try:
                    self._show(tick, cursor=not playing or now >= next_cursor,
                               slider=echo or request is None)
                except Exception as exc:  # the page must not die on one bad frame
                    self.errors.append(f"tick {tick}: {type(exc).__name__}: {exc}")
                    self.shown_tick = tick
                if playing and now >= next_cursor:
                    next_cursor = now + 1.0 / CURSOR_HZ
            self._wake.wait(1.0 / DISPLAY_HZ if playing else 0.25)

    def _show(self, tick: int, cursor: bool = True, slider: bool = True) -> None:
        """Pose, render (a new camera frame only), draw and send tick `tick`; `slider`:
        move the time slider there too (not when a browser's slider asked for it)."""
        pb, log = self.playback, self.playback.log
        k = pb.frame_before(tick)
        if k != self.shown_frame:
            self._frame = (pb.render_frame(k) if k >= 0 else
                           np.zeros((pb.camera.height, pb.camera.width, 3), np.uint8))
            self.shown_frame = k
        poses = pb.body_poses(tick)
        self.scene.show(tick, poses)
        p_meas = log["p_meas"][tick]
        self.image.image = draw_overlays(self._frame, None if np.isnan(p_meas).any() else p_meas,
                                         log["p_d"][tick],
                                         pb.path_before(tick, self._path_frames))
        self.images_sent += 1
        time_s = pb.time_of(tick)
        if slider:
            self.slider.value = time_s
        if cursor:
            self.plots.cursor(time_s)
        self.status.content = status_text(pb, tick, k)
        self.shown_tick = tick


def status_text(pb: Playback, tick: int, k: int) -> str:
    """The replay's status line at `tick` (camera frame `k`, -1: none yet)."""
    log, meta = pb.log, pb.record.meta
    law = pb.last_event(tick, ("law",))
    f_d = pb.last_event(tick, ("start", "f_d"))
    last = pb.last_event(tick)
    frame = "none yet" if k < 0 else f"{int(pb.frames[k, 0])}"
    event = "none" if last is None else f"{last['kind']} at sim {last['t']:.3f} s"
    partial = "**partial record**, " if pb.record.partial else ""
    return (f"{partial}t = {pb.time_of(tick):.3f} s (sim {log['t'][tick]:.3f} s), tick {tick} "
            f"of {pb.ticks - 1}, camera frame {frame}  \n"
            f"law `{law['law'] if law else meta.get('law')}`, "
            f"f_d {f_d['f_d'] if f_d else meta.get('f_d')} N, "
            f"|F_e| {np.linalg.norm(log['F_e'][tick]):.2f} N, "
            f"contact {'yes' if log['contact'][tick] > 0.5 else 'no'}  \n"
            f"last event: {event}")


def replay(record_path, host: str = "127.0.0.1", port: int = 8080) -> None:
    """Serve the replay of the record at `record_path` until interrupted (Ctrl-C)."""
    page = ReplayPage(load_record(record_path), host=host, port=port).start()
    if page.record.partial:
        print(f"hvfc replay: {page.record.note}", file=sys.stderr, flush=True)
    serve_until_interrupted(
        page, f"hvfc replay: {page.record.folder} at http://{host}:{page.port}  (Ctrl-C to stop)")
