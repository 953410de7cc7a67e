"""The browser teleoperation page (viser): scene mirror, clickable camera image, nullspace
gizmo, gain sliders, live plots.

Threads: the `RealtimeRunner` thread owns the simulation; the page's callbacks (viser's
thread pool) only validate input and queue commands; a publisher thread turns the
runner's latest `Published` record into scene and GUI updates at about 30 Hz. Every
browser connected sees the same simulation and any of them can steer it.
"""

from __future__ import annotations

import collections
import functools
import math
import threading
import time

import cv2
import numpy as np
import viser

from .control import PAPER_GAINS, Gains
from .loop import Loop
from .meshes import load_visual_meshes
from .paths import ASSETS_DIR
from .plant import FINGERS, VISUAL_LINKS, Plant
from .realtime import Published, RealtimeRunner
from .scenario import Scenario, TargetConfig, load_scenario

DEFAULT_SCENARIO = ASSETS_DIR / "scenarios" / "default.toml"
IMAGE_NODE = "/camera_image"
VIEW_POSITION = np.array([1.25, -1.75, 1.25])  # [m] the page's initial viewpoint
VIEW_LOOK_AT = np.array([0.15, 0.20, 0.50])
IMAGE_WIDTH_M = 0.96  # [m] size of the camera-image panel in the 3D scene


def _panel_pose() -> tuple[np.ndarray, np.ndarray]:
    """The camera-image panel faces the initial viewpoint, left of and above the robot.

    Its axes: x = image right, y = image down, z = away from the viewer (viser draws the
    image readable when looked at along its +z, like a camera through its own image).
    """
    f = VIEW_LOOK_AT - VIEW_POSITION
    f /= np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    return VIEW_LOOK_AT - 0.85 * x - 0.45 * y - 0.10 * f, np.column_stack([x, y, f])


IMAGE_CENTER, IMAGE_R = _panel_pose()
FORCE_ARROW_SCALE = 0.015  # [m/N]
PLOT_SECONDS = 10.0
GRAZING = 0.5  # |zeta . n| below this: force control degrades (Remark 2)
GRAB_LINKS = tuple(f"panda_link{i}" for i in range(1, 8))
# Shadow maps are the costliest part of drawing the page with software WebGL (a browser
# on this machine shares its two cores with the simulation): none.
NO_SHADOWS = dict(cast_shadow=False, receive_shadow=False)


def mat_to_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> quaternion (w, x, y, z), the order of MuJoCo and viser."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


class ImagePanel:
    """Where the camera image sits in the 3D scene, and pixel <-> world for clicks."""

    def __init__(self, width_px: int, height_px: int) -> None:
        self.W, self.H = width_px, height_px
        self.render_width = IMAGE_WIDTH_M
        self.render_height = IMAGE_WIDTH_M * height_px / width_px
        self.center, self.R = IMAGE_CENTER, IMAGE_R

    def pixel_from_ray(self, origin, direction) -> np.ndarray | None:
        """Pixel (u, v) where a click ray meets the image, or None if it misses it."""
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        if o.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(o))
                                                       and np.all(np.isfinite(d))):
            return None
        n = self.R[:, 2]
        denom = float(d @ n)
        if abs(denom) < 1e-12:
            return None
        s = float((self.center - o) @ n) / denom
        if s <= 0:
            return None
        local = self.R.T @ (o + s * d - self.center)
        # viser draws the image over [-w/2, w/2] x [-h/2, h/2], v growing along local +y;
        # pixel-index coordinates put the centre of pixel 0 half a pixel in.
        u = (local[0] / self.render_width + 0.5) * self.W - 0.5
        v = (local[1] / self.render_height + 0.5) * self.H - 0.5
        if not (-0.5 <= u <= self.W - 0.5 and -0.5 <= v <= self.H - 0.5):
            return None
        return np.array([min(max(u, 0.0), self.W - 1.0), min(max(v, 0.0), self.H - 1.0)])

    def ray_through_pixel(self, u: float, v: float,
                          distance: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
        """A viewer's click ray (origin, unit direction) through pixel (u, v), from
        `distance` in front of the panel: what a browser sends for that click."""
        origin = self.center - distance * self.R[:, 2]
        d = self.world_from_pixel(u, v) - origin
        return origin, d / np.linalg.norm(d)

    def world_from_pixel(self, u: float, v: float) -> np.ndarray:
        local = np.array([((u + 0.5) / self.W - 0.5) * self.render_width,
                          ((v + 0.5) / self.H - 0.5) * self.render_height, 0.0])
        return self.center + self.R @ local


def draw_overlays(image: np.ndarray, p_meas, p_d, path) -> np.ndarray:
    """The camera frame with the detected marker, the target and the recent pixel path."""
    out = image.copy()
    if len(path) > 1:
        pts = np.round(np.array(path) * 4).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], False, (0, 200, 255), 1, cv2.LINE_AA, shift=2)
    u, v = (int(round(c * 4)) for c in p_d)
    for du, dv in ((1, 1), (1, -1)):
        cv2.line(out, (u - 28 * du, v - 28 * dv), (u + 28 * du, v + 28 * dv), (255, 230, 0), 2,
                 cv2.LINE_AA, shift=2)
    if p_meas is not None:
        u, v = (int(round(c * 4)) for c in p_meas)
        cv2.circle(out, (u, v), 40, (40, 255, 40), 1, cv2.LINE_AA, shift=2)
    return out


def set_target_pixel(loop: Loop, u: float, v: float) -> None:
    loop.p_d_fixed = np.array([u, v], float)
    loop.ellipse = None


def freeze_target(loop: Loop) -> None:
    """Leave the ellipse: hold its current point."""
    if loop.ellipse is not None:
        set_target_pixel(loop, *loop.target(loop.plant.time))


def start_ellipse(loop: Loop) -> None:
    """The Case 1 ellipse: the scenario's, or one around the current target pixel."""
    tgt = loop.scenario.target
    t = loop.plant.time
    if tgt.is_ellipse:
        loop.ellipse = TargetConfig(ellipse_p1=tgt.ellipse_p1, ellipse_p2=tgt.ellipse_p2,
                                    ellipse_omega=tgt.ellipse_omega,
                                    ellipse_minor_px=tgt.ellipse_minor_px, start=t)
    else:
        c = loop.target(t)
        loop.ellipse = TargetConfig(ellipse_p1=(c[0] + 60.0, c[1] - 15.0),
                                    ellipse_p2=(c[0] - 60.0, c[1] + 15.0), start=t)


class App:
    """The viser server, the simulation runner and the publisher, started together."""

    def __init__(self, scenario: Scenario | None = None, host: str = "127.0.0.1",
                 port: int = 8080, realtime: bool = True) -> None:
        self.scenario = scenario or load_scenario(DEFAULT_SCENARIO)
        plant = Plant(self.scenario.scene)
        self.loop = Loop(self.scenario, vision="render", plant=plant, log=False)
        self.runner = RealtimeRunner(self.loop, realtime=realtime)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = self.server.get_port()
        cam = self.scenario.scene.camera
        self.panel = ImagePanel(cam.width, cam.height)
        self.refused: list[str] = []  # inputs refused, with the reason (newest last)
        self._history: collections.deque = collections.deque()
        self._path: collections.deque = collections.deque(maxlen=90)
        self._stop = threading.Event()
        self._publisher: threading.Thread | None = None
        self._dragging = False
        self.images_sent = 0
        self._build_scene(plant)
        self._build_gui()

    # -- life cycle ----------------------------------------------------------------------
    def start(self) -> App:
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
        self.runner.stop()
        self.server.stop()

    def refuse(self, reason: str) -> None:
        self.refused.append(reason)
        del self.refused[:-50]

    # -- the 3D scene --------------------------------------------------------------------
    def _build_scene(self, plant: Plant) -> None:
        sc, scene = self.scenario, self.server.scene
        scene.add_grid("/floor", width=3.0, height=3.0, cell_size=0.25, plane="xy",
                       position=(0.3, 0.0, 0.0))
        m = plant.model
        self._body_ids: dict[str, int] = {}
        self._body_frames: dict[str, viser.FrameHandle] = {}
        meshes = load_visual_meshes()
        placements = [(body, key, 0.0) for key, body in VISUAL_LINKS.items()]
        placements += [(body, "finger", yaw) for body, yaw in FINGERS.items()]
        for body, key, yaw in placements:
            bid = m.body(body).id
            self._body_ids[body] = bid
            frame = scene.add_frame(f"/robot/{body}", show_axes=False)
            self._body_frames[body] = frame
            Rz = np.array([[math.cos(yaw), -math.sin(yaw), 0.0],
                           [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
            for vm in meshes[key]:
                rgb = tuple(int(255 * c) for c in vm.rgba[:3])
                scene.add_mesh_simple(f"/robot/{body}/{vm.name}", vm.vertices @ Rz.T,
                                      vm.faces, color=rgb, flat_shading=False,
                                      **NO_SHADOWS)
        surf = sc.scene.surface
        R_s = surf.rotation
        scene.add_box("/surface", color=(150, 160, 140), **NO_SHADOWS,
                      dimensions=(surf.size[0], surf.size[1], 0.01),
                      position=np.array(surf.point) - 0.005 * R_s[:, 2],
                      wxyz=mat_to_wxyz(R_s))
        cam = self.loop.camera
        scene.add_camera_frustum("/eth_camera", fov=math.radians(sc.scene.camera.fovy_deg),
                                 aspect=cam.width / cam.height, scale=0.12,
                                 color=(40, 40, 40), position=cam.position,
                                 wxyz=mat_to_wxyz(cam.cRb.T))
        self._tool = scene.add_icosphere("/tool_tip", radius=0.014, color=(230, 20, 20))
        self._target = scene.add_icosphere("/target", radius=0.01, color=(255, 220, 0))
        self._force = scene.add_arrows("/force", points=np.zeros((1, 2, 3)),
                                       colors=(255, 120, 0), shaft_radius=0.004,
                                       head_radius=0.01, head_length=0.02)
        self._zeta = scene.add_line_segments("/line_of_sight", points=np.zeros((1, 2, 3)),
                                             colors=(60, 140, 255), thickness=2.0,
                                             thickness_units="screen")
        self._push = scene.add_arrows("/push", points=np.zeros((1, 2, 3)),
                                      colors=(200, 0, 200), shaft_radius=0.004,
                                      head_radius=0.01, head_length=0.02, visible=False)
        blank = np.zeros((cam.height, cam.width, 3), np.uint8)
        self._image = scene.add_image(IMAGE_NODE, blank, self.panel.render_width,
                                      self.panel.render_height, format="jpeg",
                                      jpeg_quality=85, position=self.panel.center,
                                      wxyz=mat_to_wxyz(self.panel.R), cast_shadow=False,
                                      receive_shadow=False)
        self._image.on_click(self._on_image_click)
        grab = plant.data.xipos[m.body("panda_link5").id].copy()
        self._gizmo = scene.add_transform_controls("/gizmo", scale=0.15,
                                                   disable_rotations=True, position=grab)
        self._gizmo.on_update(self._on_drag)  # event.phase: "start", "update", "end"

        self.server.initial_camera.position = VIEW_POSITION
        self.server.initial_camera.look_at = VIEW_LOOK_AT

    # -- the controls --------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        g = self.scenario.gains
        self._status = gui.add_markdown("starting...")
        with gui.add_folder("Run"):
            self._law = gui.add_dropdown("law", ("hvfc", "pvfc"), initial_value=self.loop.law_name)
            self._mode = gui.add_dropdown("target", ("click", "ellipse"),
                                          initial_value="ellipse" if self.loop.ellipse
                                          else "click")
            self._pause = gui.add_button("pause")
            self._resume = gui.add_button("resume")
            self._reset = gui.add_button("reset")
            self._link = gui.add_dropdown("gizmo link", GRAB_LINKS, initial_value="panda_link5")
        with gui.add_folder("Gains"):
            self._sliders = {
                "K_s": gui.add_slider("K_s", 1e-5, 2e-3, 1e-5, float(g.K_s[0])),
                "K_v": gui.add_slider("K_v", 1.0, 100.0, 0.5, float(g.K_v[0])),
                "K_I": gui.add_slider("K_I", 1.0, 100.0, 0.5, float(g.K_I[0])),
                "k_f": gui.add_slider("k_f", 0.1, 5.0, 0.05, float(g.k_f)),
                "f_d": gui.add_slider("f_d [N]", 0.5, 30.0, 0.5, float(self.loop.f_d)),
                "B_d": gui.add_slider("B_d scale", 0.1, 5.0, 0.05, 1.0),
                "K_d": gui.add_slider("K_d scale", 0.1, 5.0, 0.05, 1.0),
            }
        with gui.add_folder("Plots"):
            x = np.zeros(2)
            self._plots = {
                "pixel": gui.add_uplot((x, x), ({"label": "t [s]"},
                                                {"label": "pixel error [px]", "stroke": "red"}),
                                       title="pixel error", aspect=2.0,
                                       scales={"x": {"time": False, "auto": True},
                                               "y": {"auto": True}}),
                "force": gui.add_uplot((x, x, x), ({"label": "t [s]"},
                                                   {"label": "|F_e| [N]", "stroke": "orange"},
                                                   {"label": "f_d [N]", "stroke": "gray"}),
                                       title="contact force", aspect=2.0,
                                       scales={"x": {"time": False, "auto": True},
                                               "y": {"auto": True}}),
                "tau_h": gui.add_uplot((x, x), ({"label": "t [s]"},
                                                {"label": "|tau_h| [Nm]", "stroke": "purple"}),
                                       title="interaction torque", aspect=2.0,
                                       scales={"x": {"time": False, "auto": True},
                                               "y": {"auto": True}}),
                "V": gui.add_uplot((x, x), ({"label": "t [s]"},
                                            {"label": "V [J]", "stroke": "blue"}),
                                   title="vision Lyapunov V", aspect=2.0,
                                   scales={"x": {"time": False, "auto": True},
                                           "y": {"auto": True}}),
            }
        # Callbacks are `async`: viser runs them in order on its event loop. They only
        # validate and queue commands, so they never block it.
        self._law.on_update(self._on_law)
        self._mode.on_update(self._on_mode)
        self._pause.on_click(functools.partial(self._on_pause, True))
        self._resume.on_click(functools.partial(self._on_pause, False))
        self._reset.on_click(self._on_reset)
        self._link.on_update(self._on_link)
        for name, slider in self._sliders.items():
            slider.on_update(functools.partial(self._on_slider, name))

    # -- callbacks: validate, then queue a command ----------------------------------------
    async def _on_pause(self, paused: bool, _event=None) -> None:
        self.runner.set_paused(paused)

    async def _on_image_click(self, event) -> None:
        px = self.panel.pixel_from_ray(event.ray_origin, event.ray_direction)
        if px is None:
            self.refuse("click off the camera image")
            return
        u, v = float(px[0]), float(px[1])
        self.runner.submit(lambda loop: set_target_pixel(loop, u, v))
        if self._mode.value != "click":
            self._mode.value = "click"

    async def _on_slider(self, name: str, _event=None) -> None:
        slider = self._sliders[name]
        value = slider.value
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not math.isfinite(value) or value <= 0):
            self.refuse(f"{name}: {value!r} is not a positive finite number")
            slider.value = self._current_value(name)
            return
        value = float(value)
        if name == "f_d":
            self.runner.submit(lambda loop: setattr(loop, "f_d", value))
            return
        if name in ("B_d", "K_d"):
            base = np.array(PAPER_GAINS[name]) * value
            change = {name: base}
        elif name == "k_f":
            change = {"k_f": value}
        else:
            change = {name: np.full(3, value)}

        def apply(loop: Loop) -> None:
            loop.gains = loop.gains.replace(**change)

        self.runner.submit(apply)

    def _current_value(self, name: str) -> float:
        g: Gains = self.loop.gains
        if name == "f_d":
            return float(self.loop.f_d)
        if name in ("B_d", "K_d"):
            return float(getattr(g, name)[0] / PAPER_GAINS[name][0])
        if name == "k_f":
            return float(g.k_f)
        return float(getattr(g, name)[0])

    async def _on_law(self, _event=None) -> None:
        law = self._law.value
        if law not in ("hvfc", "pvfc"):
            self.refuse(f"law: {law!r}")
            return
        self.runner.submit(lambda loop: setattr(loop, "law_name", law))

    async def _on_mode(self, _event=None) -> None:
        if self._mode.value == "ellipse":
            self.runner.submit(start_ellipse)
        elif self._mode.value == "click":
            self.runner.submit(freeze_target)

    async def _on_reset(self, _event=None) -> None:
        self._history.clear()
        self._path.clear()
        self.runner.reset()

    async def _on_link(self, _event=None) -> None:
        link = self._link.value
        if link not in GRAB_LINKS:
            self.refuse(f"gizmo link: {link!r}")
            return
        self.runner.select_link(link)

    async def _on_drag(self, event) -> None:
        pos = np.array(self._gizmo.position, float)  # copy: viser mutates it in place
        link = self._link.value
        if event.phase == "end":
            self._dragging = False
            self.runner.grab(link, None)
            return
        if not np.all(np.isfinite(pos)):
            self.refuse("gizmo: non-finite position")
            return
        self._dragging = True
        self.runner.grab(link, pos)

    # -- publishing ----------------------------------------------------------------------
    def _publish_loop(self) -> None:
        last_seq, next_plot, next_status = -1, 0.0, 0.0
        while not self._stop.is_set():
            pub = self.runner.latest()
            if pub is None or pub.seq == last_seq:
                time.sleep(0.005)
                continue
            last_seq = pub.seq
            now = time.perf_counter()
            try:
                self._update_scene(pub)
                if now >= next_status:
                    self._update_status(pub)
                    next_status = now + 0.2
                if now >= next_plot:
                    self._update_plots()
                    next_plot = now + 0.1
            except Exception as exc:  # the page must not take the simulation down
                self.refuse(f"publisher: {type(exc).__name__}: {exc}")
            time.sleep(0.01)

    def _update_scene(self, pub: Published) -> None:
        s = pub.snapshot
        self._history.append((s.t, float(np.linalg.norm(s.p_true - s.p_d)),
                              float(np.linalg.norm(s.F_e)), s.f_d,
                              float(np.linalg.norm(s.tau_h)), s.V))
        while self._history and self._history[0][0] < s.t - PLOT_SECONDS:
            self._history.popleft()
        if self._history and self._history[-1][0] < self._history[0][0]:
            self._history.clear()
        self._path.append(s.p_true.copy())
        cam, surf = self.loop.camera, self.scenario.scene.surface
        target = cam.ray_plane_intersection(s.p_d, np.array(surf.point), surf.normal)
        far = s.x + 0.25 * s.zeta
        with self.server.atomic():
            for body, frame in self._body_frames.items():
                bid = self._body_ids[body]
                frame.position = pub.body_pos[bid]
                frame.wxyz = pub.body_quat[bid]
            self._tool.position = s.x
            self._target.visible = target is not None
            if target is not None:
                self._target.position = target
            self._force.points = np.array([[s.x, s.x + FORCE_ARROW_SCALE * s.F_e]])
            self._zeta.points = np.array([[cam.position, far]])
            if pub.grab_point is not None and not self._dragging:
                self._gizmo.position = pub.grab_point
            push = np.linalg.norm(pub.spring_force) > 1e-9
            self._push.visible = bool(push)
            if push and pub.grab_point is not None:
                self._push.points = np.array([[pub.grab_point,
                                               pub.grab_point + 0.01 * pub.spring_force]])
        if pub.image is not None:
            self._image.image = draw_overlays(pub.image, s.p_meas, s.p_d, self._path)
            self.images_sent += 1

    def _update_status(self, pub: Published) -> None:
        s = pub.snapshot
        n = self.scenario.scene.surface.normal
        zn = abs(float(s.zeta @ n))
        lines = [
            f"**t** {s.t:7.2f} s &nbsp; **real-time factor** {pub.rtf:4.2f}"
            + (" &nbsp; **slower than real time**" if pub.behind else "")
            + (" &nbsp; **paused**" if pub.paused else ""),
            f"**pixel error** {np.linalg.norm(s.p_true - s.p_d):6.2f} px &nbsp; "
            f"**\\|F_e\\|** {np.linalg.norm(s.F_e):5.2f} N (f_d {s.f_d:.1f}) &nbsp; "
            f"**\\|tau_h\\|** {np.linalg.norm(s.tau_h):5.2f} Nm",
            f"law **{s.law}**, contact {'yes' if s.in_contact else 'no'}, "
            f"marker {'seen' if s.p_meas is not None else '**lost**'}, "
            f"\\|zeta.n\\| {zn:.2f}",
        ]
        if zn < GRAZING:
            lines.append("**Warning:** the surface normal is nearly perpendicular to the "
                         "line of sight; force control degrades here (Remark 2).")
        if self.refused:
            lines.append(f"last refused input: {self.refused[-1]}")
        self._status.content = "  \n".join(lines)

    def _update_plots(self) -> None:
        if len(self._history) < 2:
            return
        h = np.array(self._history)
        t = h[:, 0]
        lo, hi = t[-1] - PLOT_SECONDS, t[-1]
        scales = {"x": {"time": False, "auto": False, "range": (lo, hi)}, "y": {"auto": True}}
        self._plots["pixel"].data = (t, h[:, 1])
        self._plots["force"].data = (t, h[:, 2], h[:, 3])
        self._plots["tau_h"].data = (t, h[:, 4])
        self._plots["V"].data = (t, h[:, 5])
        for p in self._plots.values():
            p.scales = scales


def serve(scenario_path=None, host: str = "127.0.0.1", port: int = 8080) -> None:
    """Start the app and block until interrupted (Ctrl-C)."""
    scenario = load_scenario(scenario_path or DEFAULT_SCENARIO)
    app = App(scenario, host=host, port=port).start()
    print(f"hvfc_viewer: http://{host}:{app.port}  (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
