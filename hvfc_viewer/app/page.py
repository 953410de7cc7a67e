"""The browser teleoperation page (viser): the shared 3D scene and the nullspace gizmo
(`mirror`), each browser's camera image, picture-in-picture or camera view (`views`), the
panel: the status, banner, help and controls (`controls`), each browser's first-visit hint
(`hints`), and in the panel's tabs the record and screenshot buttons (`recorder`,
`screenshot`) and the live plots (`plots`).

Every message a browser sends passes the page's input funnel (`inputs`) before viser
handles it; the gizmo may be dragged at most GIZMO_REACH from the point it pulls. While
the run is paused or in a safe stop, clicks and drags are refused, saying why
(`Controls.blocked`).

Threads: the `RealtimeRunner` thread owns the simulation; the page's callbacks (viser's
event loop) only validate input and queue commands; a publisher thread turns the
runner's latest `Published` record into scene and GUI updates at about 30 Hz and hands
each new camera frame to every browser's image stream (`views`), which sends it when that
browser has taken the previous one. Every browser connected sees the same simulation and
any of them can steer it; a click's refusal is told to the browser that clicked.
"""

from __future__ import annotations

import math
import pathlib
import threading
import time

import numpy as np
import viser
from viser import _messages

from ..errors import ConfigError
from ..rig.plant import Plant
from ..rig.raycast import RobotRaycast
from ..sim.loop import Loop
from ..sim.realtime import RealtimeRunner, serve_until_interrupted
from ..sim.scenario import Scenario, load_scenario
from ..sim.targets import check_ellipse
from .connections import Views
from .controls import Controls
from .heap import MemoryTrim, freeze_startup_heap, thaw_heap
from .hints import Hints
from .inputs import InputFunnel
from .mirror import SceneMirror, surface_hit
from .plots import Plots
from .recorder import DEFAULT_ROOT as DEFAULT_RECORDS
from .recorder import Recorder
from .screenshot import Screenshot
from .software_gl import LIGHT_PAGE_QUERY, viser_server
from .views import IMAGE_NODE

__all__ = ["IMAGE_NODE", "App", "serve"]

DEFAULT_SCENARIO = "default"  # a shipped scenario's name
# Update rates of what every browser gets [1/s]. A browser without a GPU redraws the whole
# page for every change and takes every message in once per frame, so these cost it
# frames: the 3D scene at 15 Hz, the plots at 2.5 Hz (measured: with 30 and 10 Hz the page
# drew fewer frames and showed fewer camera images). Each browser's camera image has its
# own pace (`views`).
SCENE_HZ = 15.0
STATUS_HZ = 5.0
PLOT_HZ = 2.5
GIZMO_REACH = 2.0  # [m] a gizmo farther than this from the point it pulls is refused


class App:
    """The viser server, the simulation runner and the publisher, started together."""

    def __init__(self, scenario: Scenario | None = None, host: str = "127.0.0.1",
                 port: int = 8080, realtime: bool = True, scenario_name: str = "default",
                 records_root: str | pathlib.Path = DEFAULT_RECORDS, robot=None,
                 dry_run: bool = False) -> None:
        """`robot`: None the MuJoCo plant, "franka://HOST" a Franka (`dry_run`: shown,
        never commanded), whose vision is the virtual camera's projection of its tip."""
        self.scenario = scenario or load_scenario(DEFAULT_SCENARIO)
        plant = Plant(self.scenario.scene)
        self._raycast = RobotRaycast(plant.render_model)  # does a 3D-view click land on the arm?
        # Vision reads the window around the last detection (as `hvfc run` does by default);
        # the frames the pages show are rendered as often as they take them, at the size
        # they draw them.
        self.loop = Loop.from_scenario(self.scenario, vision="project" if robot else "render",
                                       plant=plant, log=False, readout="window", robot=robot,
                                       dry_run=dry_run)
        self.runner = RealtimeRunner(self.loop, realtime=realtime)
        # viser's page, lighter without a GPU, behind the input funnel
        self.inputs = InputFunnel()
        self.server = viser_server(host, port, self.inputs)
        self.port = self.server.get_port()
        # The controls beside the 3D canvas, not over it: the picture-in-picture image and
        # the scene stay in view, and a narrower canvas is cheaper to draw.
        self.server.gui.main_panel.dock_right()
        self._stop = threading.Event()
        self.memory_trim = MemoryTrim()
        self._publisher: threading.Thread | None = None
        self._dragging = False
        self._drag_refused = False  # this drag has been refused (and its browser told)
        self._drag_client: viser.ClientHandle | None = None  # told once a drag is clipped
        self.mirror = SceneMirror(self.server, self.scenario, plant, self.loop.camera)
        gui = self.server.gui
        self.controls = Controls(gui, self.loop, self.runner, on_reset=self._on_reset,
                                 server=self.server)
        self.hints = Hints(self.server, order=self.controls.hint_order)
        self.controls.on_target = self.hints.clicked
        self.server.on_client_disconnect(lambda c: self.controls.help.forget(c.client_id))
        with self.controls.tabs.add_tab("Record", viser.Icon.PLAYER_RECORD):
            self.recorder = Recorder(self.server, self.runner, scenario_name,
                                     root=records_root)
            self.screenshot = Screenshot(gui, self.runner, self.mirror,
                                         self.loop.camera.width, self.loop.camera.height,
                                         self.refuse)
        with self.controls.tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plots = Plots(gui)
        self.views = Views(self.server, self.loop.camera,
                           math.radians(self.scenario.scene.camera.fovy_deg),
                           gui_order=self.controls.view_order, refuse=self.refuse,
                           want_frame=self.runner.want_frame,
                           on_pixel=self.controls.request_target,
                           on_leave=self.memory_trim.request)
        self.server.scene.on_click()(self._on_scene_click)
        # Target admission (rig/reach.py) on the browsers' callbacks, from the arm's latest
        # posture and the surface where it is now; its Pinocchio data is its own
        self._admission_lock = threading.Lock()
        self.controls.admission = self._admit_pixel
        self.controls.ellipse_admission = self._admit_ellipse
        self.mirror.gizmo.on_update(self._on_drag)  # event.phase: "start", "update", "end"
        self.inputs.report = self.refuse
        self.inputs.checks[_messages.TransformControlsUpdateMessage] = self._admit_gizmo

    @property
    def refused(self) -> list[str]:
        """Inputs refused, with the reason (newest last)."""
        return self.controls.refused

    @property
    def images_sent(self) -> int:
        """Camera frames sent, summed over the browsers."""
        return sum(v.images_sent for v in self.views.all())

    # -- life cycle ----------------------------------------------------------------------
    def start(self) -> App:
        freeze_startup_heap()  # before the loop runs: a full collection holds the GIL ~70 ms
        self.runner.start()
        self._publisher = threading.Thread(target=self._publish_loop, name="hvfc-publisher",
                                           daemon=True)
        self._publisher.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._publisher is not None:
            self._publisher.join(5.0)
            self._publisher = None
        self.recorder.close()  # a recording still running is saved
        self.views.close()
        self.runner.stop()
        self.server.stop()
        self.memory_trim.stop()
        thaw_heap()

    def refuse(self, reason: str, client: viser.ClientHandle | None = None) -> None:
        self.controls.refuse(reason, client)

    # -- target admission ----------------------------------------------------------------
    def _latest_pose(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(q, surface offset) of the latest published tick (None before the first)."""
        pub = self.runner.latest()
        if pub is None:
            return None, None
        return pub.snapshot.q, pub.snapshot.surface_offset

    def _admit_pixel(self, u: float, v: float) -> str | None:
        q, offset = self._latest_pose()
        with self._admission_lock:
            a = self.loop.admission.check((u, v), q_seed=q, surface_offset=offset)
        return None if a.ok else a.reason

    def _admit_ellipse(self, ellipse) -> str | None:
        q, offset = self._latest_pose()
        with self._admission_lock:
            try:
                check_ellipse(ellipse, self.loop.admission, q_seed=q, where="target",
                              surface_offset=offset)
            except ConfigError as exc:
                return str(exc)
        return None

    # -- the scene's inputs --------------------------------------------------------------
    async def _on_scene_click(self, event) -> None:
        """A click anywhere in a browser's canvas: on its camera view's image, on its
        picture-in-picture image, or on the surface in its orbit view; each sets p_d."""
        client = event.client
        view = self.views.get(event.client_id)
        if view is None:
            self.refuse("click from a browser that is not connected any more")
            return
        px, where = view.pixel_from_click(event)
        if where == "camera" and px is None:
            self.refuse("click outside the camera image (on the letterbox)", client)
            return
        if px is None:  # the orbit view: the surface's top face under the click
            hit, reason = surface_hit(self.scenario.scene.surface, event.ray_origin,
                                      event.ray_direction, self._latest_pose()[1])
            if hit is None:
                self.refuse(f"click in the 3D view: {reason}", client)
                return
            q = self._latest_pose()[0]
            if q is not None and self._raycast.distance(q, event.ray_origin, event.ray_direction) \
                    < float(np.linalg.norm(hit - np.asarray(event.ray_origin, float))):
                self.refuse("click in the 3D view: it lands on the robot, in front of the "
                            "surface", client)
                return
            p = self.loop.camera.project(hit)
            if not self.loop.camera.in_image(p):
                self.refuse("click in the 3D view: that point of the surface is outside "
                            "the camera image", client)
                return
            px = p[:2]
        self.controls.request_target(float(px[0]), float(px[1]), client)

    def _admit_gizmo(self, message) -> str | None:
        """Why the gizmo may not be where a browser drags it (the input funnel's check,
        after its fields'): farther than GIZMO_REACH from the point it pulls."""
        pub = self.runner.latest()
        if message.name != self.mirror.gizmo.name or pub is None or pub.grab_point is None:
            return None
        far = float(np.linalg.norm(np.asarray(message.position) - pub.grab_point))
        if far > GIZMO_REACH:
            return (f"gizmo: {far:.2f} m from the point it pulls (at most "
                    f"{GIZMO_REACH:g} m)")
        return None

    async def _on_drag(self, event) -> None:
        gizmo = self.mirror.gizmo
        pos = np.array(gizmo.position, float)  # copy: viser mutates it in place (finite,
        link = self.controls.link.value  # and within reach: the input funnel)
        if event.phase == "end":
            self._dragging, self._drag_client = False, None
            self._drag_refused = False
            self.runner.grab(link, None)
            return
        if event.phase == "start":
            self._drag_refused = False
        blocked = self.controls.blocked()
        if blocked:  # the gizmo goes back to its link at the scene's next update
            if self._dragging:
                self._dragging = False
                self.runner.grab(link, None)
            if not self._drag_refused:  # (told once per drag)
                self._drag_refused = True
                self.refuse(f"gizmo: {blocked}", event.client)
            return
        if event.phase == "start":
            self._drag_client = event.client
        self._dragging = True
        self.runner.grab(link, pos)

    def _tell_clipped(self, pub) -> None:
        """Tell the dragging browser, once per drag, that its push is clipped."""
        client = self._drag_client
        if client is not None and getattr(pub, "push_clipped", False):
            self._drag_client = None
            self.refuse("gizmo: the push is clipped at the force limit", client)

    def _on_reset(self) -> None:
        self.plots.clear()
        self.mirror.path.clear()

    # -- publishing ----------------------------------------------------------------------
    def _publish_loop(self) -> None:
        last_seq, last_frame = -1, None
        next_scene = next_plot = next_status = 0.0
        normal = self.scenario.scene.surface.normal
        while not self._stop.is_set():
            pub = self.runner.latest()
            if pub is None or pub.seq == last_seq:
                time.sleep(0.005)
                continue
            last_seq = pub.seq
            now = time.perf_counter()
            try:
                self.plots.record(pub.snapshot)
                self.mirror.record(pub)
                s = pub.snapshot
                frame_key = (pub.image_seq, float(s.p_d[0]), float(s.p_d[1]))
                if frame_key != last_frame:  # a new display frame, or a new target on it
                    frame = self.mirror.camera_frame(pub)
                    if frame is not None:
                        # (the camera view's picture needs the full frame; one drawn
                        # small was asked for before the view was entered: the next)
                        full = pub.image_scale == 1
                        picture = (self.mirror.picture_frame(pub, frame)
                                   if full and self.views.wants_picture() else None)
                        self.views.offer(frame, picture)
                        last_frame = frame_key
                self._tell_clipped(pub)
                for view in self.views.all():
                    if view.images_sent:
                        self.hints.image_sent(view.client.client_id)
                if now >= next_scene or self._dragging:
                    self.mirror.update(pub, self._dragging)
                    next_scene = now + 1.0 / SCENE_HZ
                if now >= next_status:
                    self.controls.show_status(pub, normal)
                    next_status = now + 1.0 / STATUS_HZ
                if now >= next_plot:
                    self.plots.draw()
                    next_plot = now + 1.0 / PLOT_HZ
            except Exception as exc:  # the page must not take the simulation down
                self.refuse(f"publisher: {type(exc).__name__}: {exc}")
            time.sleep(0.01)


def serve(scenario_path=None, host: str = "127.0.0.1", port: int = 8080,
          records_root: str | pathlib.Path = DEFAULT_RECORDS, robot=None,
          dry_run: bool = False) -> None:
    """Start the app and block until interrupted (Ctrl-C)."""
    name = scenario_path or DEFAULT_SCENARIO
    scenario = load_scenario(name)
    app = App(scenario, host=host, port=port, scenario_name=str(name),
              records_root=records_root, robot=robot, dry_run=dry_run).start()
    url = f"http://{host}:{app.port}"
    serve_until_interrupted(app, f"hvfc_viewer: {url}  (without a GPU the page switches "
                            f"itself to {url}/{LIGHT_PAGE_QUERY}; Ctrl-C to stop)")
