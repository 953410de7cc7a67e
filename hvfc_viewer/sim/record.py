"""A run's record: a folder that holds enough to look at the run again.

    log.npz       the 1 kHz log (sim/log.py's columns), and `meta`: the camera, the gains at
                  the start, q_d, the law, the URDF and tool frame, the scenario as it was
                  read (`scenario`) and run (`duration`, `vision`, `readout`)
    log.csv       the same log as CSV
    events.json   what changed during the run, in order: {"t": [s], "tick": k, "kind": ...}
                  with kind "law", "gains" (all of them), "f_d", "target" (a pixel),
                  "ellipse", "push" / "release" (the page's gizmo), "reset", "safe_stop"
                  (its reason), "pause" / "resume"; the first ones ("law", "gains",
                  "start": f_d and the target) give the start
    frames.csv    each camera frame: index, t_exposure, t_delivery [s], found, u, v [px] (the
                  detection as delivered, noise included)
    metrics.json  the run's metrics (headless runs; a page record has them too)
    stream/       while the page records: `meta.json` (the meta at the start) and the log's
                  rows, the events and the frames appended as they come (`RecordStream`),
                  so that a crash loses at most the last moments; removed once the files
                  above are written. A folder with stream/ but no log.npz is a partial
                  record (its recording was interrupted): `load_record` reads what it holds.

Each file is written as NAME.tmp, then renamed over NAME (a crash leaves the old file or the
new one, never half of one), log.npz last: a record is whole once its log.npz is there.

Camera images are not stored: replay renders them again from the logged q (deterministic;
tests/test_records.py holds the re-rendered detections to the logged ones).
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .log import ROW_WIDTH, csv_header, split_rows
from .record_check import (
    FRAME_COLUMNS,
    MAX_LOG_ROWS,
    RECORD_VERSION,
    check_events,
    check_frames,
    check_log,
    check_meta,
    check_metrics,
    parse_json,
    read_npz,
)
from .scenario import Scenario

__all__ = ["FRAME_COLUMNS", "RECORD_VERSION", "Record", "RecordStream", "load_record",
           "record_meta", "save_record", "write_record"]

FILES = ("log.npz", "log.csv", "events.json", "frames.csv")
STREAM_DIR = "stream"
STREAM_LOG, STREAM_EVENTS, STREAM_FRAMES = "log.f64", "events.jsonl", "frames.f64"
_F64 = np.dtype("<f8")


def save_record(loop, out: str | pathlib.Path, metrics: dict | None = None,
                parts: tuple | None = None) -> pathlib.Path:
    """Write `loop`'s record into the folder `out` (made if needed); returns it. `parts`:
    (log, events, frames) as `stop_recording` returned them (default: the loop's own)."""
    log, events, frames = parts if parts is not None else (loop.log, loop.events, loop.frames)
    return write_record(out, record_meta(loop), log, events, frames, metrics)


def record_meta(loop) -> dict:
    """The record's `meta`: the loop's (`Loop.meta`) with the scenario as read and run."""
    meta = loop.meta()
    sc = loop.scenario
    meta.update(record_version=RECORD_VERSION, scenario=sc.doc, duration=sc.duration,
                seed=sc.seed)
    return meta


def _write_atomic(path: pathlib.Path, write) -> None:
    """`write(file)` into path.tmp, then rename it over `path` (a crash leaves the old file
    or the new one, never half of one)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_record(out: str | pathlib.Path, meta: dict, log, events: list, frames: list,
                 metrics: dict | None = None) -> pathlib.Path:
    """Write a record's files into the folder `out` (made if needed) from what a loop
    recorded (`Loop.stop_recording`) and `record_meta`, on any thread; returns `out`. Each
    file atomically, log.npz last (removed first: a record written over is never half old,
    half new); then the streamed parts, if any, are removed."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "log.npz").unlink(missing_ok=True)
    rows = log.rows[: log.n]
    _write_atomic(out / "log.csv", lambda f: np.savetxt(
        f, rows, delimiter=",", header=",".join(csv_header()), comments="", fmt="%.9g"))
    text = "[\n" + ",\n".join(json.dumps(e) for e in events) + "\n]\n"
    _write_atomic(out / "events.json", lambda f: f.write(text.encode()))
    frames = np.array(frames, float).reshape(-1, len(FRAME_COLUMNS))
    _write_atomic(out / "frames.csv", lambda f: np.savetxt(
        f, frames, delimiter=",", header=",".join(FRAME_COLUMNS), comments="", fmt="%.9g"))
    if metrics is not None:
        text_m = json.dumps(metrics, indent=2) + "\n"
        _write_atomic(out / "metrics.json", lambda f: f.write(text_m.encode()))
    else:
        (out / "metrics.json").unlink(missing_ok=True)
    _write_atomic(out / "log.npz", lambda f: np.savez_compressed(
        f, meta=np.array(json.dumps(meta)), **log.arrays()))
    shutil.rmtree(out / STREAM_DIR, ignore_errors=True)
    return out


class RecordStream:
    """A recording's parts appended to `folder/stream/` as they come (one writer thread):
    the meta at the start, then the log's rows, the events and the frames. Nothing is
    written before the first rows (a recording stopped at once leaves no folder)."""

    def __init__(self, folder: str | pathlib.Path, meta: dict) -> None:
        self.dir = pathlib.Path(folder) / STREAM_DIR
        self.meta = meta
        self.rows = 0  # log rows written
        self._files: dict | None = None

    def append(self, rows: np.ndarray, events: list, frames: list) -> None:
        """Append (n, ROW_WIDTH) log rows and their events and frames; flushed to the OS
        (a killed process loses nothing written here)."""
        if self._files is None:
            if not len(rows):
                return
            self.dir.mkdir(parents=True, exist_ok=True)
            text = json.dumps(self.meta)
            _write_atomic(self.dir / "meta.json", lambda f: f.write(text.encode()))
            self._files = {name: open(self.dir / name, "ab")
                           for name in (STREAM_LOG, STREAM_EVENTS, STREAM_FRAMES)}
        f = self._files
        f[STREAM_LOG].write(np.ascontiguousarray(rows, _F64).tobytes())
        f[STREAM_FRAMES].write(np.array(frames, _F64).reshape(-1, len(FRAME_COLUMNS))
                               .tobytes())
        f[STREAM_EVENTS].write("".join(json.dumps(e) + "\n" for e in events).encode())
        for file in f.values():
            file.flush()
        self.rows += len(rows)

    def close(self) -> None:
        for file in (self._files or {}).values():
            file.close()
        self._files = None


@dataclass(frozen=True)
class Record:
    folder: pathlib.Path
    meta: dict
    log: dict  # name -> float64 array, as Log.arrays() gives them
    events: list
    frames: np.ndarray  # (n, 6), columns FRAME_COLUMNS
    metrics: dict | None
    scenario: Scenario  # as it was run (the file's table, the run's duration)
    partial: bool = False  # its recording was interrupted: what stream/ held
    note: str = ""  # why it is partial ("" for a whole record)

    @property
    def ticks(self) -> int:
        return len(self.log["t"])


def _read_text(path: pathlib.Path, where: str) -> str:
    try:
        return path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: unreadable ({type(exc).__name__}: {exc})") from None


def _read_frames_csv(path: pathlib.Path, where: str) -> np.ndarray:
    lines = _read_text(path, where).splitlines()
    header = ",".join(FRAME_COLUMNS)
    if not lines or lines[0].strip() != header:
        raise ConfigError(f"{where}: its first line must be the header {header}")
    body = [line for line in lines[1:] if line.strip()]
    if not body:
        return np.zeros((0, len(FRAME_COLUMNS)))
    try:
        return np.loadtxt(body, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise ConfigError(f"{where}: malformed ({exc})") from None


def _read_saved(folder: pathlib.Path, name: str) -> tuple:
    """A whole record's files: (meta, log arrays, events, frames, metrics), unchecked."""
    missing = [f for f in FILES if not (folder / f).is_file()]
    if missing:
        raise ConfigError(f"{name}: not a record (missing {', '.join(missing)})")
    meta_text, arrays = read_npz(folder / "log.npz", f"{name}: log.npz")
    meta = parse_json(meta_text, f"{name}: log.npz: meta")
    events = parse_json(_read_text(folder / "events.json", f"{name}: events.json"),
                        f"{name}: events.json")
    frames = _read_frames_csv(folder / "frames.csv", f"{name}: frames.csv")
    m = folder / "metrics.json"
    metrics = (parse_json(_read_text(m, f"{name}: metrics.json"), f"{name}: metrics.json")
               if m.is_file() else None)
    return meta, arrays, events, frames, metrics


def _read_floats(path: pathlib.Path, width: int, where: str) -> np.ndarray:
    """An appended file of float64 rows, a torn last row dropped."""
    rows = path.stat().st_size // (8 * width) if path.is_file() else 0
    if rows > MAX_LOG_ROWS:
        raise ConfigError(f"{where}: {rows} rows, more than {MAX_LOG_ROWS}")
    return np.fromfile(path, _F64, count=rows * width).reshape(rows, width) if rows else \
        np.zeros((0, width))


def _read_stream(folder: pathlib.Path, name: str) -> tuple:
    """A partial record's stream/: (meta, log arrays, events, frames, None), unchecked but
    for torn ends (a last row or line cut short by the crash is dropped)."""
    d, where = folder / STREAM_DIR, f"{name}: {STREAM_DIR}/"
    if not (d / "meta.json").is_file():
        raise ConfigError(f"{where}meta.json: missing (a partial record keeps its meta there)")
    meta = parse_json(_read_text(d / "meta.json", f"{where}meta.json"), f"{where}meta.json")
    rows = _read_floats(d / STREAM_LOG, ROW_WIDTH, f"{where}{STREAM_LOG}")
    frames = _read_floats(d / STREAM_FRAMES, len(FRAME_COLUMNS), f"{where}{STREAM_FRAMES}")
    text = _read_text(d / STREAM_EVENTS, f"{where}{STREAM_EVENTS}") \
        if (d / STREAM_EVENTS).is_file() else ""
    lines = text.split("\n")[:-1]  # the piece after the last newline: torn, or empty
    events = [parse_json(line, f"{where}{STREAM_EVENTS} line {i + 1}")
              for i, line in enumerate(lines)]
    return meta, split_rows(rows), events, frames, None


def load_record(folder: str | pathlib.Path) -> Record:
    """Read a record, or what a crash left of one (`Record.partial`), every field checked
    (sim/record_check.py); ConfigError naming the file and the field that is wrong."""
    folder = pathlib.Path(folder)
    name = f"record {folder}"
    if not folder.is_dir():
        raise ConfigError(f"{name}: no such folder (a record is a run's folder: "
                          f"hvfc run --out DIR, hvfc experiment, the page's record button)")
    partial = not (folder / "log.npz").is_file() and (folder / STREAM_DIR).is_dir()
    if partial:
        meta, arrays, events, frames, metrics = _read_stream(folder, name)
        files = {k: f"{name}: {STREAM_DIR}/{v}" for k, v in (
            ("log", STREAM_LOG), ("meta", "meta.json"), ("events", STREAM_EVENTS),
            ("frames", STREAM_FRAMES))}
    else:
        left = sorted(p.name for p in folder.glob("*.tmp"))
        if left and not (folder / "log.npz").is_file():
            raise ConfigError(f"{name}: interrupted while it was being saved (no log.npz; "
                              f"left: {', '.join(left)})")
        meta, arrays, events, frames, metrics = _read_saved(folder, name)
        files = {"log": f"{name}: log.npz", "meta": f"{name}: log.npz",
                 "events": f"{name}: events.json", "frames": f"{name}: frames.csv"}
    scenario = check_meta(meta, files["meta"])
    log = check_log(arrays, files["log"])
    events = check_events(events, files["events"])
    frames = check_frames(frames, files["frames"])
    if metrics is not None:
        check_metrics(metrics, f"{name}: metrics.json")
    ticks = len(log["t"])
    if ticks == 0:
        when = ": interrupted before its first rows were streamed" if partial else ""
        raise ConfigError(f"{files['log']}: the log is empty (no tick recorded{when})")
    note = ""
    if partial:
        note = (f"partial record: its recording was interrupted; {ticks} ticks "
                f"({ticks * meta['dt']:.1f} s) streamed before it stopped")
    return Record(folder, meta, log, events, frames, metrics, scenario, partial, note)
