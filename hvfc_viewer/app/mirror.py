"""The 3D scene of the page, shared by every browser: a mirror of the simulation (robot,
surface, camera, target, the F_e arrow, the line of sight zeta, the push) and the nullspace
gizmo; the 2D overlays of the camera image; where a click ray meets the surface. It draws
what the loop published; it never reads the plant's MjData. (The camera image itself is
each browser's own: `views`.)
"""

from __future__ import annotations

import collections
import math

import cv2
import numpy as np
import trimesh
import viser

from ..rig.camera import PinholeCamera
from ..rig.meshes import load_visual_meshes
from ..rig.plant import Plant
from ..rig.scene import SurfaceConfig
from ..rig.world import FINGERS, VISUAL_LINKS
from ..sim.scenario import Scenario
from .realtime import Published

VIEW_POSITION = np.array([1.25, -1.75, 1.25])  # [m] the page's initial viewpoint
VIEW_LOOK_AT = np.array([0.15, 0.20, 0.50])
FORCE_ARROW_SCALE = 0.015  # [m/N]
PATH_SECONDS = 3.0  # [s] of the tip's pixel path drawn on the camera image
# A browser without a GPU draws the page with software WebGL, on cores it shares with the
# simulation: every part of a frame counts (benchmarks/bench_page.py). The cost is mostly
# per pixel shaded: no shadows, no environment map, a sparse floor grid, the surface in a
# cheaper (toon) material; the robot as one mesh per link, decimated for the page further
# than for the camera's renderer.
NO_SHADOWS = dict(cast_shadow=False, receive_shadow=False)
PAGE_MESH_FRACTION = 0.03  # share of the visual meshes' triangles the page draws (~5.8k)
PAGE_MESH_MIN_FACES = 60  # per sub-mesh, so that the thin dark rings survive
FLOOR_SIZE, FLOOR_CELL = 2.0, 0.5  # [m] the floor's grid lines (few: each costs pixels)
FLOOR_CENTER = (0.4, 0.1)  # [m] under the robot and the surface
AMBIENT_LIGHT = 1.2  # intensity of the ambient light that stands in for the environment map


def mat_to_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> quaternion (w, x, y, z), the order of MuJoCo and viser."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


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


def floor_lines(size: float, cell: float, center_xy) -> np.ndarray:
    """(N, 2, 3) segments [m] of a square grid on the floor (z = 0) around `center_xy`."""
    n = int(round(size / cell))
    ticks = (np.arange(n + 1) * cell - 0.5 * size)
    cx, cy = center_xy
    lo, hi = -0.5 * size, 0.5 * size
    along_y = [[(cx + t, cy + lo, 0.0), (cx + t, cy + hi, 0.0)] for t in ticks]
    along_x = [[(cx + lo, cy + t, 0.0), (cx + hi, cy + t, 0.0)] for t in ticks]
    return np.array(along_y + along_x)


def link_mesh(parts, yaw: float) -> trimesh.Trimesh:
    """One link's coloured sub-meshes as one mesh with vertex colours (one draw call),
    turned by `yaw` [rad] about the link's z (the right finger)."""
    Rz = np.array([[math.cos(yaw), -math.sin(yaw), 0.0],
                   [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    meshes = []
    for vm in parts:
        mesh = trimesh.Trimesh(vm.vertices @ Rz.T, vm.faces, process=False)
        rgba = np.array([round(255 * c) for c in vm.rgba], np.uint8)
        mesh.visual.vertex_colors = np.tile(rgba, (len(vm.vertices), 1))
        meshes.append(mesh)
    return trimesh.util.concatenate(meshes)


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


class SceneMirror:
    """The page's 3D scene, built once from the scenario and the plant's model, then moved
    to each published state by `update`."""

    def __init__(self, server: viser.ViserServer, scenario: Scenario, plant: Plant,
                 camera: PinholeCamera) -> None:
        self.server, self.scenario, self.camera = server, scenario, camera
        self.path: collections.deque = collections.deque()  # (t [s], pixel), oldest first
        scene = server.scene
        # Drawn with software WebGL, the default lights' shadow maps and the environment
        # map's image-based lighting cost more per frame than the whole scene: direct
        # lights and an ambient term instead (nothing here casts a shadow).
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.configure_environment_map(hdri=None)
        scene.add_light_ambient("/lights/ambient", intensity=AMBIENT_LIGHT)
        # the floor as grid lines (thin quads) rather than viser's grid, a shaded plane
        scene.add_line_segments("/floor", floor_lines(FLOOR_SIZE, FLOOR_CELL, FLOOR_CENTER),
                                colors=(190, 190, 190), thickness=1.0,
                                thickness_units="screen")
        m = plant.model
        self._body_ids: dict[str, int] = {}
        self._body_frames: dict[str, viser.FrameHandle] = {}
        meshes = load_visual_meshes(PAGE_MESH_FRACTION, PAGE_MESH_MIN_FACES)
        placements = [(body, key, 0.0) for key, body in VISUAL_LINKS.items()]
        placements += [(body, "finger", yaw) for body, yaw in FINGERS.items()]
        for body, key, yaw in placements:
            bid = m.body(body).id
            self._body_ids[body] = bid
            frame = scene.add_frame(f"/robot/{body}", show_axes=False)
            self._body_frames[body] = frame
            scene.add_mesh_trimesh(f"/robot/{body}/mesh", link_mesh(meshes[key], yaw),
                                   **NO_SHADOWS)
        surf = scenario.scene.surface
        R_s = surf.rotation
        self._surface_offset = np.zeros(3)  # as last drawn (a scripted surface motion)
        self._surface = scene.add_box("/surface", color=(150, 160, 140), material="toon3",
                                      **NO_SHADOWS,
                                      dimensions=(surf.size[0], surf.size[1], 0.01),
                                      position=np.array(surf.point) - 0.005 * R_s[:, 2],
                                      wxyz=mat_to_wxyz(R_s))
        scene.add_camera_frustum("/eth_camera",
                                 fov=math.radians(scenario.scene.camera.fovy_deg),
                                 aspect=camera.width / camera.height, scale=0.12,
                                 color=(40, 40, 40), position=camera.position,
                                 wxyz=mat_to_wxyz(camera.cRb.T))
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
        grab = plant.data.xipos[m.body("panda_link5").id].copy()
        self.gizmo = scene.add_transform_controls("/gizmo", scale=0.15,
                                                  disable_rotations=True, position=grab)
        server.initial_camera.position = VIEW_POSITION
        server.initial_camera.look_at = VIEW_LOOK_AT

    def update(self, pub: Published, dragging: bool) -> None:
        """Move the scene to `pub`; the gizmo follows the grab point unless it is dragged."""
        s = pub.snapshot
        cam, surf = self.camera, self.scenario.scene.surface
        point = np.array(surf.point) + s.surface_offset
        target = cam.ray_plane_intersection(s.p_d, point, surf.normal)
        moved = not np.array_equal(s.surface_offset, self._surface_offset)
        far = s.x + 0.25 * s.zeta
        with self.server.atomic():
            for body, frame in self._body_frames.items():
                bid = self._body_ids[body]
                frame.position = pub.body_pos[bid]
                frame.wxyz = pub.body_quat[bid]
            if moved:
                self._surface.position = point - 0.005 * surf.normal
                self._surface_offset = s.surface_offset.copy()
            self._tool.position = s.x
            self._target.visible = target is not None
            if target is not None:
                self._target.position = target
            self._force.points = np.array([[s.x, s.x + FORCE_ARROW_SCALE * s.F_e]])
            self._zeta.points = np.array([[cam.position, far]])
            if pub.grab_point is not None and not dragging:
                self.gizmo.position = pub.grab_point
            push = np.linalg.norm(pub.spring_force) > 1e-9
            self._push.visible = bool(push)
            if push and pub.grab_point is not None:
                self._push.points = np.array([[pub.grab_point,
                                               pub.grab_point + 0.01 * pub.spring_force]])

    def record(self, pub: Published) -> None:
        """Keep the tip's pixel over the last PATH_SECONDS (call for every publication)."""
        s = pub.snapshot
        path = self.path
        if path and s.t < path[-1][0]:  # a reset
            path.clear()
        path.append((s.t, s.p_true.copy()))
        while path[0][0] < s.t - PATH_SECONDS:
            path.popleft()

    def camera_frame(self, pub: Published) -> np.ndarray | None:
        """The published display frame with its 2D overlays (detection, p_d, the tip's
        recent pixel path), or None before the first frame."""
        s = pub.snapshot
        if pub.image is None:
            return None
        return draw_overlays(pub.image, s.p_meas, s.p_d, [p for _, p in self.path])
