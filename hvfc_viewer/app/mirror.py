"""The 3D scene of the page, shared by every browser: a mirror of the simulation (the
robot, surface, camera, target, the F_e arrow and the line of sight zeta, drawn by
`scene_nodes` as the replay draws them; the push) and the nullspace gizmo; the 2D overlays
of the camera image; where a click ray meets the surface. It draws what the loop
published; it never reads the plant's MjData. (The camera image itself is each browser's
own: `views`.)
"""

from __future__ import annotations

import collections

import numpy as np
import viser

from ..rig.camera import PinholeCamera
from ..rig.plant import Plant
from ..rig.scene import SurfaceConfig
from ..sim.realtime import Published
from ..sim.scenario import Scenario
from ..study.marks import PATH_SECONDS, draw_overlays  # noqa: F401  (the replay's, a record's)
from .camera_frames import CameraFrame, ScenePicture
from .picture_overlays import PUSH_ARROW_SCALE
from .scene_nodes import Overlays, add_highlights, add_robot, add_stage, pose_robot

GIZMO_SCALE = 0.3  # [m] the gizmo's arrows: as long as a link, so that it is found
GIZMO_HINT = "drag the arrows: push {link}"
HINT_OFFSET = np.array([0.0, 0.0, 1.1 * GIZMO_SCALE])  # [m] the hint, above the gizmo


def surface_hit(surface: SurfaceConfig, origin, direction,
                offset=None) -> tuple[np.ndarray | None, str]:
    """Where a click ray (world origin [m], direction) meets the top face of the surface
    slab (the rectangle `surface.size` around `surface.point`, moved by `offset` [m]), or
    (None, why not)."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    if o.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(o))
                                                   and np.all(np.isfinite(d))):
        return None, "the click ray is not a finite 3D ray"
    n, R, p0 = surface.normal, surface.rotation, np.array(surface.point)
    if offset is not None:
        p0 = p0 + np.asarray(offset, float)
    denom = float(d @ n)
    if denom >= -1e-9:  # parallel to the face, or looking at it from below
        return None, "the click does not reach the surface's top face"
    s = float((p0 - o) @ n) / denom
    if s <= 0.0:
        return None, "the surface is behind the viewer"
    hit = o + s * d
    x, y, _ = R.T @ (hit - p0)
    if abs(x) > 0.5 * surface.size[0] or abs(y) > 0.5 * surface.size[1]:
        return None, "the click is not on the surface"
    return hit, ""


class SceneMirror:
    """The page's 3D scene, built once from the scenario and the plant's model, then moved
    to each published state by `update`."""

    def __init__(self, server: viser.ViserServer, scenario: Scenario, plant: Plant,
                 camera: PinholeCamera) -> None:
        self.server, self.scenario, self.camera = server, scenario, camera
        self.path: collections.deque = collections.deque()  # (t [s], pixel), oldest first
        scene = server.scene
        add_stage(server)
        self._frames = add_robot(scene, plant.model)
        self.overlays = Overlays(scene, scenario.scene.surface, camera,
                                 scenario.scene.camera.fovy_deg)
        self._push = scene.add_arrows("/push", points=np.zeros((1, 2, 3)),
                                      colors=(200, 0, 200), shaft_radius=0.004,
                                      head_radius=0.01, head_length=0.02, visible=False)
        grab = plant.data.xipos[plant.model.body("panda_link5").id].copy()
        self.gizmo = scene.add_transform_controls("/gizmo", scale=GIZMO_SCALE, line_width=4.0,
                                                  disable_rotations=True, position=grab)
        # its hint beside it, and the pushed link lit while the push lasts (its force in N)
        self._hint = scene.add_label("/gizmo_hint", GIZMO_HINT.format(link="panda_link5"),
                                     position=grab + HINT_OFFSET, anchor="bottom-center")
        self._highlights = add_highlights(scene, plant.model)
        model = plant.model
        self._coms = {name: (model.body(name).id, model.body_ipos[model.body(name).id].copy())
                      for name in self._highlights}
        self._lit: str | None = None
        self._hint_text = ""

    def update(self, pub: Published, dragging: bool) -> None:
        """Move the scene to `pub`; the gizmo follows the grab point unless it is dragged."""
        s = pub.snapshot
        with self.server.atomic():
            pose_robot(self._frames, pub.body_pos, pub.body_quat)
            self.overlays.show(s.x, s.F_e, s.zeta, s.p_d, s.surface_offset)
            if pub.grab_point is not None and not dragging:
                self.gizmo.position = pub.grab_point
                self._hint.position = pub.grab_point + HINT_OFFSET
            push = np.linalg.norm(pub.spring_force) > 1e-9
            self._push.visible = bool(push)
            if push and pub.grab_point is not None:
                tip = pub.grab_point + PUSH_ARROW_SCALE * pub.spring_force
                self._push.points = np.array([[pub.grab_point, tip]])
            self._show_push(pub, bool(push) and dragging)

    def grabbed_link(self, pub: Published) -> str | None:
        """The link whose centre of mass is the published grab point (None: no grab)."""
        if pub.grab_point is None:
            return None
        best, far = None, np.inf
        for name, (bid, ipos) in self._coms.items():
            w, x, y, z = pub.body_quat[bid]
            R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                          [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                          [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            d = float(np.linalg.norm(pub.body_pos[bid] + R @ ipos - pub.grab_point))
            if d < far:
                best, far = name, d
        return best

    def _show_push(self, pub: Published, pushing: bool) -> None:
        """The gizmo's hint, or while a push lasts its force [N]; the pushed link lit."""
        link = self.grabbed_link(pub)
        lit = link if pushing else None
        if lit != self._lit:
            for name, handle in self._highlights.items():
                handle.visible = name == lit
            self._lit = lit
        text = (f"push {np.linalg.norm(pub.spring_force):.1f} N on {link}" if pushing
                else GIZMO_HINT.format(link=link or "the arm"))
        if text != self._hint_text:
            self._hint.text = text
            self._hint_text = text

    def record(self, pub: Published) -> None:
        """Keep the tip's pixel over the last PATH_SECONDS (call for every publication)."""
        s = pub.snapshot
        path = self.path
        if path and s.t < path[-1][0]:  # a reset
            path.clear()
        path.append((s.t, s.p_true.copy()))
        while path[0][0] < s.t - PATH_SECONDS:
            path.popleft()

    def camera_frame(self, pub: Published) -> CameraFrame | None:
        """The published display frame (unmarked, at its resolution) with what its 2D
        marks show (detection, p_d, the tip's recent pixel path), or None before the first
        frame: each browser draws the marks at the size it shows it (views)."""
        if pub.image is None:
            return None
        seen = pub.image_snapshot or pub.snapshot  # the frame's moment (p_d: the newest)
        p_meas = None if seen.p_meas is None else np.array(seen.p_meas, float)
        return CameraFrame(pub.image, pub.image_scale, p_meas,
                           np.array(pub.snapshot.p_d, float),
                           tuple(p for _, p in self.path), np.array(seen.x, float))

    def picture_frame(self, pub: Published, frame: CameraFrame) -> ScenePicture:
        """`frame` (a full-resolution `camera_frame`) as the camera view's picture: with
        the 3D scene's overlays, hidden where the frame's depth (if it has one) shows
        something in front; drawn for each browser's size when it is sent."""
        s = pub.snapshot
        seen = pub.image_snapshot or s  # the frame's moment: the tip and F_e it shows
        target = self.overlays.target_point(s.p_d, s.surface_offset)
        push = None
        if pub.grab_point is not None and np.linalg.norm(pub.spring_force) > 1e-9:
            push = (pub.grab_point.copy(), pub.spring_force.copy())
        return ScenePicture(frame, self.camera, pub.depth, np.array(seen.x, float),
                            np.array(seen.F_e, float), target, push)
