"""The page's display frames, rendered on a thread of their own (one job: keep a frame's
render off the loop's thread).

A display frame costs a few milliseconds of CPU rendering (more on a busy machine). On the
loop's thread that is a pause of the control loop: on a real robot, control ticks without a
command (the robot holds its last torque, then stops); in simulation, a loop behind wall
clock. Here the loop hands over a copy of its posture (`rig.renders.Posture`) and goes on;
MuJoCo renders without holding Python's lock, so the loop keeps ticking meanwhile. One
frame is in hand at a time: the loop asks again once the last one is taken.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from ..rig.renders import Posture, PostureRenders
from .snapshot import Snapshot


@dataclass(frozen=True)
class FrameOrder:
    """What to render of one moment: its RGB image at 1/`scale` (None: none), its depth
    image at 1/`depth_scale` (None: none)."""

    posture: Posture
    snapshot: Snapshot  # the loop's state at that moment (the marks drawn on the frame)
    scale: int | None
    depth_scale: int | None


@dataclass(frozen=True)
class RenderedFrame:
    """A `FrameOrder`'s images (None where it asked for none, or its render failed)."""

    order: FrameOrder
    image: np.ndarray | None
    depth: np.ndarray | None
    error: str | None = None  # why the render failed


class DisplayFrames:
    """Renders `FrameOrder`s on a thread of its own, one at a time: `order` when not
    `busy`, `take` the result once. `thread=False` renders in `order` itself, on the
    caller's thread (the frames then depend on the caller's clock alone)."""

    def __init__(self, renders: PostureRenders, thread: bool = True) -> None:
        self._renders = renders
        self._cond = threading.Condition()
        self._order: FrameOrder | None = None  # the one being rendered
        self._done: RenderedFrame | None = None  # rendered, not yet taken
        self._closed = False
        self._thread = None
        if thread:
            self._thread = threading.Thread(target=self._run, name="hvfc-frames",
                                            daemon=True)
            self._thread.start()

    @property
    def busy(self) -> bool:
        """A frame is being rendered, or rendered and not yet taken."""
        with self._cond:
            return self._order is not None or self._done is not None

    def order(self, order: FrameOrder) -> None:
        with self._cond:
            if self._order is not None or self._done is not None:
                raise RuntimeError("a display frame is already in hand: take it first")
            if self._thread is None:
                self._done = self._render(order)
                return
            self._order = order
            self._cond.notify()

    def take(self) -> RenderedFrame | None:
        """The frame rendered since the last `take`, if there is one."""
        with self._cond:
            done, self._done = self._done, None
            return done

    def close(self, timeout: float = 5.0) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        if self._thread is None:
            self._renders.close()
        else:
            self._thread.join(timeout)

    def _run(self) -> None:
        try:
            while True:
                with self._cond:
                    while self._order is None and not self._closed:
                        self._cond.wait()
                    if self._closed:
                        return
                    order = self._order
                done = self._render(order)
                with self._cond:
                    self._order, self._done = None, done
        finally:  # the renderers' GL contexts belong to this thread
            self._renders.close()

    def _render(self, order: FrameOrder) -> RenderedFrame:
        try:
            image = (None if order.scale is None
                     else self._renders.render(order.posture, "rgb", order.scale))
            depth = (None if order.depth_scale is None
                     else self._renders.render(order.posture, "depth", order.depth_scale))
        except Exception as exc:  # noqa: BLE001 - said in the publication, the loop goes on
            return RenderedFrame(order, None, None, f"{type(exc).__name__}: {exc}")
        return RenderedFrame(order, image, depth)
