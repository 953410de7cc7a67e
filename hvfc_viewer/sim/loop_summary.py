"""What the loop shows of itself: the summary of its last tick (`Loop.snapshot`) and the
record's meta (`Loop.meta`), read off its parts and the tick's log row."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..rig.robot import TOOL_OFFSET, TOOL_PARENT_FRAME
from .log import column
from .snapshot import LIMIT_NAMES, Snapshot

if TYPE_CHECKING:
    from .loop import Loop

(_T, _Q, _P_TRUE, _P_D, _F_E, _F_D, _TAU_H, _TAU, _ZETA, _V, _W, _SAFETY, _SURFACE) = (
    column(k) for k in ("t", "q", "p_true", "p_d", "F_e", "F_d", "tau_h", "tau", "zeta", "V",
                        "w", "safety", "surface_offset"))


def snapshot_of(loop: Loop, row, terms, frame, p_meas) -> Snapshot:
    """The summary of the tick whose log row is `row` (its model terms, the camera's latest
    frame and its detection)."""
    bits = int(row[_SAFETY])
    return Snapshot(
        t=float(row[_T]), q=row[_Q].copy(), p_meas=None if p_meas is None else p_meas.copy(),
        p_true=row[_P_TRUE].copy(), p_d=row[_P_D].copy(), F_e=row[_F_E].copy(),
        F_d=row[_F_D].copy(), tau_h=row[_TAU_H].copy(), tau=row[_TAU].copy(),
        zeta=row[_ZETA].copy(), V=float(row[_V]), x=terms.x,
        in_contact=loop.controller.in_contact,
        frame_index=-1 if frame is None else frame.index, law=loop.law_name,
        gains=loop.gains, f_d=loop.f_d, refused_commands=loop.guard.rejected,
        vision_weight=float(row[_W]),
        safety_active=tuple(name for name, k in LIMIT_NAMES.items() if bits & (1 << k)),
        stopped=loop.stopped, safety_reason=loop.safety_reason,
        surface_offset=row[_SURFACE].copy())


def meta_of(loop: Loop) -> dict:
    """Everything needed to recompute tau_cmd from the log."""
    cam, sc = loop.camera, loop.scenario
    return dict(
        K=cam.K.tolist(), cRb=cam.cRb.tolist(), ctb=cam.ctb.tolist(),
        width=cam.width, height=cam.height, gains=loop.gains.as_dict(),
        q_d=loop.q_d.tolist(), law=loop.law_name, f_d=loop.f_d, dt=loop.dt,
        urdf=str(loop.robot.urdf), tool_parent_frame=TOOL_PARENT_FRAME,
        tool_offset=TOOL_OFFSET.tolist(), vision=loop.vision, readout=loop.readout,
        fps=sc.scene.camera.fps, latency_frames=sc.scene.camera.latency_frames,
        force_direction=sc.force.direction,
        surface_point=list(sc.scene.surface.point),
        surface_normal=sc.scene.surface.normal.tolist(),
        friction=sc.scene.surface.friction, stiffness=sc.scene.surface.stiffness,
        mass_scale=sc.mass_scale, payload_kg=sc.scene.payload_kg,
        force_bound=loop.force_bound, safety_stops=loop.safety_stops,
        safety_reason=loop.safety_reason, robot=loop.robot_url, dry_run=loop.dry_run,
        robot_error=loop.robot_error)


def ellipse_dict(e) -> dict:
    """An ellipse target (a TargetConfig) as its events record it."""
    return dict(p1=list(e.ellipse_p1), p2=list(e.ellipse_p2), omega=e.ellipse_omega,
                minor_px=e.ellipse_minor_px, start=e.start)
