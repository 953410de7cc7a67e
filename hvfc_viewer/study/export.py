"""`hvfc export RECORD --csv FILE` and `--rerun FILE.rrd`: a record for other tools.

CSV: the 1 kHz log, one row per tick, the columns of log.csv (sim/log.py), each number
written with 17 significant digits, so that it reads back equal to log.npz's float64. Each
column's name ends in its unit (`LOG_UNITS`): `t_s`, `q_0_rad`, `dq_0_rad_s`, `F_e_0_N`,
`tau_0_Nm`, ...; `unitless` for a ratio or a unit vector, `bool` for 0/1, `bits` for the
safety bitmask.

Rerun (rerun-sdk, the `[rerun]` extra): a recording that opens in the Rerun viewer, its
entities a tree, its time the `sim_time` timeline (record time: s from the record's first
tick, sim time itself for a headless run):

    world                         z up
    world/robot/<body>            the link's pose at every camera frame (Transform3D)
    world/robot/<body>/<part>     its visual meshes, once (static Mesh3D)
    world/surface                 the surface's pose (its logged offset), and its slab
    world/tool_tip, world/force   the tool tip Q and F_e (an arrow, EXPORT_ARROW_M_PER_N)
    world/line_of_sight           zeta, from the camera through Q
    world/camera                  the camera's pose, once
    world/camera/image            its pinhole (K, W x H, right-down-forward) and the frames
                                  rendered again from the logged q (JPEG), every
                                  `frame_stride`-th one
    world/camera/image/detection  the marker as the loop detected it then (none: cleared)
    world/camera/image/target     p_d;  .../path: the tip's pixel path over the last
                                  PATH_FRAMES frames
    plots/F_e [N] (x, y, z), plots/F_e_norm, plots/f_d [N], plots/tau_h_norm [Nm],
    plots/V [J], plots/pixel_error [px]: time series at every tick (Scalars)
    events                        the record's events (TextLog)

Rerun's pixel coordinates put the top-left pixel's centre at (0.5, 0.5), ours at (0, 0):
the pinhole's principal point and every 2D point are shifted by half a pixel.
"""

from __future__ import annotations

import json
import math
import pathlib

import cv2
import numpy as np

from ..errors import ConfigError
from ..rig.meshes import load_visual_meshes
from ..rig.world import FINGERS, VISUAL_LINKS
from ..sim.log import LOG_COLUMNS, LOG_FIELDS
from ..sim.record import Record
from .playback import Playback

RERUN_INSTALL = "pip install 'hvfc_viewer[rerun]' (or: pip install rerun-sdk)"
RERUN_MIN = (0, 23)  # rr.Scalars, set_time(duration=), TimeColumn
EXPORT_ARROW_M_PER_N = 0.015  # [m/N] the F_e arrow's length per newton
ZETA_LENGTH = 0.25  # [m] the line of sight drawn beyond the tool tip
PATH_FRAMES = 90  # camera frames of the tip's pixel path drawn with each image
RERUN_PIXEL = 0.5  # [px] Rerun's pixel coordinates minus ours
JPEG_QUALITY = 85
APPLICATION_ID = "hvfc_viewer"
LOG_UNITS = {  # each log field's unit (sim/log.py), the suffix of its CSV columns
    "t": "s", "q": "rad", "dq": "rad_s", "p_meas": "px", "p_true": "px", "p_d": "px",
    "F_e": "N", "F_d": "N", "tau_e": "Nm", "tau_cmd": "Nm", "tau": "Nm", "zeta": "unitless",
    "V": "J", "f_d_ref": "N", "tau_h": "Nm", "contact": "bool", "w": "unitless",
    "safety": "bits", "F_e_true": "N", "tau_e_true": "Nm", "surface_offset": "m",
    "link_contact": "bool",
}


def csv_header_with_units() -> list[str]:
    """The export's column names: log.csv's (a field by its name, or name_0, name_1, ...)
    each followed by its field's unit: t_s, q_0_rad, ..., F_e_0_N, ..."""
    names = []
    for k, c in LOG_COLUMNS.items():
        unit = LOG_UNITS[k]
        w = c.stop - c.start
        names += [f"{k}_{unit}"] if w == 1 else [f"{k}_{j}_{unit}" for j in range(w)]
    return names


def export_csv(record: Record, path: str | pathlib.Path) -> pathlib.Path:
    """Write the record's log as CSV (17 significant digits: log.npz's values exactly),
    its header `csv_header_with_units()`."""
    path = pathlib.Path(path)
    cols = [np.asarray(record.log[k], float).reshape(record.ticks, LOG_FIELDS[k])
            for k in LOG_COLUMNS]
    rows = np.concatenate(cols, axis=1) if cols else np.zeros((0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, delimiter=",", header=",".join(csv_header_with_units()), comments="",
               fmt="%.17g")
    return path


def import_rerun():
    """The rerun module; ConfigError saying how to install it when it is absent or old."""
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError(f"export --rerun needs the [rerun] extra (rerun-sdk), which is not "
                          f"installed: {RERUN_INSTALL}") from None
    version = tuple(int(p) for p in rr.__version__.split(".")[:2] if p.isdigit())
    if version < RERUN_MIN:
        raise ConfigError(f"export --rerun: rerun-sdk {rr.__version__} is older than "
                          f"{'.'.join(map(str, RERUN_MIN))}: {RERUN_INSTALL} --upgrade")
    return rr


def check_rerun_target(path: str | pathlib.Path, frame_stride: int = 2) -> pathlib.Path:
    """The .rrd file's path, and the frame stride, checked (ConfigError naming them)."""
    path = pathlib.Path(path)
    if path.suffix != ".rrd":
        raise ConfigError(f"export --rerun {path}: the file must end in .rrd")
    if isinstance(frame_stride, bool) or not (isinstance(frame_stride, int)
                                              and frame_stride >= 1):
        raise ConfigError(f"export --frame-stride: expected an integer >= 1, "
                          f"got {frame_stride!r}")
    return path


def _jpeg(image_rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals per vertex: the area-weighted mean of its faces' normals (for shading;
    a viewer draws a mesh without them unlit, white links on a white background)."""
    v = vertices[faces]
    face_n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # length: twice the area
    n = np.zeros_like(vertices)
    for j in range(3):
        np.add.at(n, faces[:, j], face_n)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _blueprint():
    """The viewer's default layout: the rig in 3D and the events beside the camera image
    and the plots (the live page's four)."""
    import rerun.blueprint as rrb

    def plot(name, *paths):
        return rrb.TimeSeriesView(name=name, origin="/", contents=list(paths))

    return rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(rrb.Spatial3DView(name="rig", origin="world"),
                     rrb.TextLogView(name="events", origin="events"), row_shares=[4, 1]),
        rrb.Vertical(rrb.Spatial2DView(name="camera", origin="world/camera/image"),
                     plot("pixel error [px]", "plots/pixel_error"),
                     plot("|F_e| and f_d [N]", "plots/F_e_norm", "plots/f_d"),
                     plot("|tau_h| [Nm]", "plots/tau_h_norm"), plot("V [J]", "plots/V"),
                     row_shares=[3, 1, 1, 1, 1]),
        column_shares=[3, 2]))


def _log_static(rec, rr, pb: Playback) -> None:
    """The tree's parts that do not move: the axes, the meshes, the camera, the slab."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    meshes = load_visual_meshes()
    placements = [(body, key, 0.0) for key, body in VISUAL_LINKS.items()]
    placements += [(body, "finger", yaw) for body, yaw in FINGERS.items()]
    for body, key, yaw in placements:
        Rz = np.array([[math.cos(yaw), -math.sin(yaw), 0.0],
                       [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        for vm in meshes[key]:
            vertices = vm.vertices @ Rz.T
            rec.log(f"world/robot/{body}/{vm.name}",
                    rr.Mesh3D(vertex_positions=vertices, triangle_indices=vm.faces,
                              vertex_normals=vertex_normals(vertices, vm.faces),
                              albedo_factor=np.asarray(vm.rgba, float)), static=True)
    surf = pb.scenario.scene.surface
    rec.log("world/surface/slab", rr.Boxes3D(half_sizes=[[0.5 * surf.size[0],
                                                          0.5 * surf.size[1], 0.005]],
                                             centers=[[0.0, 0.0, -0.005]],
                                             colors=[[150, 160, 140]], fill_mode="solid"),
            static=True)
    cam = pb.camera
    rec.log("world/camera", rr.Transform3D(translation=cam.position, mat3x3=cam.cRb.T),
            static=True)
    K = cam.K.copy()
    K[:2, 2] += RERUN_PIXEL
    rec.log("world/camera/image", rr.Pinhole(image_from_camera=K,
                                             resolution=[cam.width, cam.height],
                                             camera_xyz=rr.ViewCoordinates.RDF,
                                             image_plane_distance=0.2), static=True)


def _log_series(rec, rr, pb: Playback) -> None:
    """The time series, every tick, as columns."""
    log, n = pb.log, pb.ticks
    times = [rr.TimeColumn("sim_time", duration=np.arange(n) * pb.dt)]
    series = {
        "plots/F_e": np.asarray(log["F_e"], float),
        "plots/F_e_norm": np.linalg.norm(log["F_e"], axis=1),
        "plots/f_d": pb.set_point_series(),
        "plots/tau_h_norm": np.linalg.norm(log["tau_h"], axis=1),
        "plots/V": np.asarray(log["V"], float),
        "plots/pixel_error": np.linalg.norm(log["p_true"] - log["p_d"], axis=1),
    }
    for path, values in series.items():
        rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values))


def _log_poses(rec, rr, pb: Playback, ticks: np.ndarray) -> int:
    """The links' poses, Q, F_e, zeta and p_d at `ticks`; returns how many ticks."""
    m = pb.plant.model
    bodies = {b: m.body(b).id for b in [*VISUAL_LINKS.values(), *FINGERS]}
    pos = {b: np.empty((len(ticks), 3)) for b in bodies}
    quat = {b: np.empty((len(ticks), 4)) for b in bodies}
    tool = np.empty((len(ticks), 3))
    surface = np.empty((len(ticks), 3))
    for i, tick in enumerate(ticks):
        poses = pb.body_poses(int(tick))
        for b, bid in bodies.items():
            pos[b][i] = poses.pos[bid]
            quat[b][i] = np.roll(poses.quat[bid], -1)  # wxyz -> Rerun's xyzw
        tool[i] = poses.tool
        surface[i] = pb.log["surface_offset"][tick]
    times = [rr.TimeColumn("sim_time", duration=ticks * pb.dt)]
    for b in bodies:
        rec.send_columns(f"world/robot/{b}", indexes=times,
                         columns=rr.Transform3D.columns(translation=pos[b], quaternion=quat[b]))
    surf = pb.scenario.scene.surface
    if np.any(surface != 0.0):  # a moving surface: its pose over time (static data would
        rec.send_columns("world/surface", indexes=times,  # hide it), else once
                         columns=rr.Transform3D.columns(
                             translation=np.array(surf.point) + surface,
                             mat3x3=np.repeat(surf.rotation[None], len(ticks), axis=0)))
    else:
        rec.log("world/surface", rr.Transform3D(translation=surf.point,
                                                mat3x3=surf.rotation), static=True)
    log = pb.log
    cam = pb.camera.position
    for i, tick in enumerate(ticks):
        rec.set_time("sim_time", duration=float(tick * pb.dt))
        x = tool[i]
        rec.log("world/tool_tip", rr.Points3D([x], radii=0.012, colors=[[230, 20, 20]]))
        rec.log("world/force", rr.Arrows3D(origins=[x],
                                           vectors=[EXPORT_ARROW_M_PER_N * log["F_e"][tick]],
                                           colors=[[255, 120, 0]]))
        rec.log("world/line_of_sight", rr.LineStrips3D(
            [[cam, x + ZETA_LENGTH * log["zeta"][tick]]], colors=[[60, 140, 255]]))
        rec.log("world/camera/image/target", rr.Points2D(
            [log["p_d"][tick] + RERUN_PIXEL], radii=4.0, colors=[[255, 230, 0]]))
    return len(ticks)


def _log_frames(rec, rr, pb: Playback, frames: np.ndarray) -> int:
    """The camera frames `frames` (rows of Record.frames), rendered again."""
    for k in frames:
        tick = int(pb.frame_ticks[k])
        image = pb.render_frame(int(k))
        rec.set_time("sim_time", duration=float(tick * pb.dt))
        rec.log("world/camera/image", rr.EncodedImage(contents=_jpeg(image),
                                                      media_type="image/jpeg"))
        det = pb.logged_detection(int(k))
        if det is None:
            rec.log("world/camera/image/detection", rr.Clear(recursive=False))
        else:
            rec.log("world/camera/image/detection", rr.Points2D(
                [det + RERUN_PIXEL], radii=6.0, colors=[[40, 255, 40]]))
        path = pb.path_before(tick, PATH_FRAMES) + RERUN_PIXEL
        rec.log("world/camera/image/path", rr.LineStrips2D([path], colors=[[0, 200, 255]]))
    return len(frames)


def export_rerun(record: Record, path: str | pathlib.Path, frame_stride: int = 2,
                 playback: Playback | None = None) -> dict:
    """Write the record as a Rerun recording (.rrd); returns a summary (the file, its
    size, the images, the pose ticks). `frame_stride`: every how many camera frames an
    image is exported (2: half of them, to bound the file: ~25 kB each)."""
    rr = import_rerun()
    path = check_rerun_target(path, frame_stride)
    path.parent.mkdir(parents=True, exist_ok=True)
    own = playback is None
    pb = playback or Playback(record)
    try:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{record.folder.name}")
        if hasattr(rec, "set_log_time_enabled"):  # rerun-sdk >= 0.24
            rec.set_log_time_enabled(False)  # the export's wall clock means nothing here
        rec.save(path, default_blueprint=_blueprint())
        _log_static(rec, rr, pb)
        _log_series(rec, rr, pb)
        frames = np.flatnonzero(pb.frame_ticks >= 0)
        ticks = np.unique(np.append(pb.frame_ticks[frames], pb.ticks - 1)).astype(np.int64)
        n_poses = _log_poses(rec, rr, pb, ticks)
        for e, tick in zip(record.events, pb.event_ticks, strict=True):
            if tick >= 0:
                rec.set_time("sim_time", duration=float(tick * pb.dt))
                data = {k: v for k, v in e.items() if k not in ("t", "tick", "kind")}
                rec.log("events", rr.TextLog(f"{e['kind']} {json.dumps(data)}"))
        n_images = _log_frames(rec, rr, pb, frames[::frame_stride])
        rec.flush()
        rec.disconnect()
    finally:
        if own:
            pb.close()
    return {"file": str(path), "bytes": path.stat().st_size, "images": n_images,
            "pose_ticks": n_poses, "ticks": pb.ticks, "rerun_sdk": rr.__version__}
