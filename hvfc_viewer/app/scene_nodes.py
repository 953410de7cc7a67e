"""The 3D scene both pages draw, the live page (`mirror`) and the replay (`replay_scene`):
the lights and the floor, the robot's links, the surface, the camera's frustum and the
overlays (the tool tip, the target, the F_e arrow, the line of sight zeta). Node names are
the same on both: `/robot/<body>`, `/surface`, `/eth_camera`, `/tool_tip`, `/target`,
`/force`, `/line_of_sight`.

A browser without a GPU draws the page with software WebGL, on cores it shares with the
simulation: every part of a frame counts (benchmarks/bench_page.py). The cost is mostly
per pixel shaded: no shadows, no environment map, a sparse floor grid, the surface in a
cheaper (toon) material; the robot as one mesh per link, decimated for the page further
than for the camera's renderer.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
import viser

from ..rig.camera import PinholeCamera
from ..rig.meshes import load_visual_meshes
from ..rig.scene import SurfaceConfig
from ..rig.world import FINGERS, VISUAL_LINKS

VIEW_POSITION = np.array([1.25, -1.75, 1.25])  # [m] the pages' initial viewpoint
VIEW_LOOK_AT = np.array([0.15, 0.20, 0.50])
# The F_e arrow: long and thick enough to stand out of the hand in the pages' first view
# (at 8 N it reaches 0.24 m above the tip, past the gripper's 0.1 m)
FORCE_ARROW_SCALE = 0.03  # [m/N]
FORCE_SHAFT, FORCE_HEAD = 0.007, (0.018, 0.04)  # [m] shaft radius; head radius, length


def force_arrow(x: np.ndarray, F_e: np.ndarray) -> np.ndarray:
    """The F_e arrow's (start, end) [m]: F_e, the tool's force on the surface, points into
    it; drawn so (head at the tip x) it stands above the surface, not under it."""
    x = np.asarray(x, float)
    return np.array([x - FORCE_ARROW_SCALE * np.asarray(F_e, float), x])


# The overlays' colours, one per mark (the camera view's picture draws them alike:
# picture_overlays, whose LEGEND names them)
TARGET_RGB, TIP_RGB, ZETA_RGB = (255, 220, 0), (230, 20, 20), (60, 140, 255)
FORCE_RGB, PUSH_RGB = (255, 120, 0), (200, 0, 200)
ZETA_LENGTH = 0.25  # [m] the line of sight drawn beyond the tool tip
NO_SHADOWS = dict(cast_shadow=False, receive_shadow=False)
PAGE_MESH_FRACTION = 0.03  # share of the visual meshes' triangles the page draws (~5.8k)
PAGE_MESH_MIN_FACES = 60  # per sub-mesh, so that the thin dark rings survive
FLOOR_SIZE, FLOOR_CELL = 2.0, 0.5  # [m] the floor's grid lines (few: each costs pixels)
FLOOR_CENTER = (0.4, 0.1)  # [m] under the robot and the surface
AMBIENT_LIGHT = 1.2  # intensity of the ambient light that stands in for the environment map
SURFACE_THICKNESS = 0.01  # [m] the slab drawn under the surface's top face


def mat_to_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> quaternion (w, x, y, z), the order of MuJoCo and viser."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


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


def add_stage(server: viser.ViserServer) -> None:
    """Lights, the floor and the initial viewpoint. The default lights' shadow maps and the
    environment map's image-based lighting cost more per frame, in software WebGL, than the
    whole scene: direct lights and an ambient term instead (nothing here casts a shadow);
    the floor as grid lines (thin quads) rather than viser's grid, a shaded plane."""
    scene = server.scene
    scene.configure_default_lights(enabled=True, cast_shadow=False)
    scene.configure_environment_map(hdri=None)
    scene.add_light_ambient("/lights/ambient", intensity=AMBIENT_LIGHT)
    scene.add_line_segments("/floor", floor_lines(FLOOR_SIZE, FLOOR_CELL, FLOOR_CENTER),
                            colors=(190, 190, 190), thickness=1.0, thickness_units="screen")
    server.initial_camera.position = VIEW_POSITION
    server.initial_camera.look_at = VIEW_LOOK_AT


def add_robot(scene: viser.SceneApi, model) -> dict[int, viser.FrameHandle]:
    """The Panda's links (one decimated mesh each) under `/robot/<body>`: {MuJoCo body id:
    its frame}, to be posed from the plant's (or a record's) body poses."""
    frames: dict[int, viser.FrameHandle] = {}
    meshes = load_visual_meshes(PAGE_MESH_FRACTION, PAGE_MESH_MIN_FACES)
    placements = [(body, key, 0.0) for key, body in VISUAL_LINKS.items()]
    placements += [(body, "finger", yaw) for body, yaw in FINGERS.items()]
    for body, key, yaw in placements:
        frame = scene.add_frame(f"/robot/{body}", show_axes=False)
        frames[model.body(body).id] = frame
        scene.add_mesh_trimesh(f"/robot/{body}/mesh", link_mesh(meshes[key], yaw),
                               **NO_SHADOWS)
    return frames


HIGHLIGHT_LINKS = tuple(f"panda_link{i}" for i in range(1, 8))  # the links a gizmo pushes
HIGHLIGHT_OPACITY = 0.55
HIGHLIGHT_GROWTH = 1.03  # a little larger than the link, so that it shows over it


def add_highlights(scene: viser.SceneApi, model) -> dict[str, viser.MeshHandle]:
    """Each pushable link's mesh again, in the push's colour, see-through and hidden, under
    `/robot/<body>/highlight`: {body name: its handle}; shown while that link is pushed."""
    meshes = load_visual_meshes(PAGE_MESH_FRACTION, PAGE_MESH_MIN_FACES)
    out: dict[str, viser.MeshHandle] = {}
    for key, body in VISUAL_LINKS.items():
        if body not in HIGHLIGHT_LINKS:
            continue
        mesh = link_mesh(meshes[key], 0.0)
        out[body] = scene.add_mesh_simple(
            f"/robot/{body}/highlight", mesh.vertices * HIGHLIGHT_GROWTH, mesh.faces,
            color=PUSH_RGB, opacity=HIGHLIGHT_OPACITY, visible=False, **NO_SHADOWS)
    return out


def pose_robot(frames: dict[int, viser.FrameHandle], pos: np.ndarray,
               quat: np.ndarray) -> None:
    """Pose the links from (nbody, 3) positions and (nbody, 4) quaternions (w, x, y, z)."""
    for bid, frame in frames.items():
        frame.position = pos[bid]
        frame.wxyz = quat[bid]


class Overlays:
    """The surface (movable by an offset), the camera's frustum and the overlays of one
    state: the tool tip, the target on the surface, F_e and zeta."""

    def __init__(self, scene: viser.SceneApi, surface: SurfaceConfig, camera: PinholeCamera,
                 fovy_deg: float) -> None:
        self.surface, self.camera = surface, camera
        self._point = np.array(surface.point, float)
        self._offset = np.zeros(3)  # the surface's, as last drawn
        self._surface = scene.add_box(
            "/surface", color=(150, 160, 140), material="toon3", **NO_SHADOWS,
            dimensions=(surface.size[0], surface.size[1], SURFACE_THICKNESS),
            position=self._slab_centre(self._offset), wxyz=mat_to_wxyz(surface.rotation))
        scene.add_camera_frustum("/eth_camera", fov=math.radians(fovy_deg),
                                 aspect=camera.width / camera.height, scale=0.12,
                                 color=(40, 40, 40), position=camera.position,
                                 wxyz=mat_to_wxyz(camera.cRb.T))
        self._tool = scene.add_icosphere("/tool_tip", radius=0.014, color=TIP_RGB)
        self._target = scene.add_icosphere("/target", radius=0.01, color=TARGET_RGB)
        self._force = scene.add_arrows("/force", points=np.zeros((1, 2, 3)),
                                       colors=FORCE_RGB, shaft_radius=FORCE_SHAFT,
                                       head_radius=FORCE_HEAD[0], head_length=FORCE_HEAD[1])
        self._zeta = scene.add_line_segments("/line_of_sight", points=np.zeros((1, 2, 3)),
                                             colors=ZETA_RGB, thickness=2.0,
                                             thickness_units="screen")

    def _slab_centre(self, offset: np.ndarray) -> np.ndarray:
        return self._point + offset - 0.5 * SURFACE_THICKNESS * self.surface.normal

    def target_point(self, p_d: np.ndarray, surface_offset: np.ndarray) -> np.ndarray | None:
        """[m] where p_d's ray meets the surface moved by `surface_offset` (None: never)."""
        return self.camera.ray_plane_intersection(p_d, self._point + surface_offset,
                                                  self.surface.normal)

    def show(self, x: np.ndarray, F_e: np.ndarray, zeta: np.ndarray, p_d: np.ndarray,
             surface_offset: np.ndarray) -> None:
        """Move the overlays to a state (call inside `server.atomic()`): the tip at `x`,
        the target where p_d's ray meets the surface (moved by `surface_offset`)."""
        if not np.array_equal(surface_offset, self._offset):
            self._offset = np.array(surface_offset, float)
            self._surface.position = self._slab_centre(self._offset)
        target = self.target_point(p_d, self._offset)
        self._tool.position = x
        self._target.visible = target is not None
        if target is not None:
            self._target.position = target
        self._force.points = np.array([force_arrow(x, F_e)])
        self._zeta.points = np.array([[self.camera.position, x + ZETA_LENGTH * zeta]])
