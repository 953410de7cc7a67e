"""A record's files checked as they are read (sim/record.py's `load_record`): every field
the replay and the export use, its type, shape, row count and range. A record is a file
from anywhere (another machine, a crash, a hand edit): whatever it holds, the loader either
returns what the replay and the export can use or raises ConfigError naming the file and
the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile

import numpy as np

from ..errors import ConfigError
from .log import LOG_FIELDS
from .scenario import Scenario, run_duration, scenario_from_dict

RECORD_VERSION = 1
FRAME_COLUMNS = ("index", "t_exposure", "t_delivery", "found", "u", "v")
MAX_IMAGE_PX = 8192  # [px] a camera's width and height at most
MAX_LOG_ROWS = 20_000_000  # ticks: 5.5 h at 1 kHz (a log of 13 GB in memory)
MAX_LOG_VALUE = 1e6  # |value| of the fields the replay draws (m, N, px, rad) at most
DRAWN_FIELDS = ("t", "q", "p_true", "p_d", "F_e", "zeta", "surface_offset")  # all finite
EVENT_NUMBERS = {"start": "f_d", "f_d": "f_d"}  # kind -> a number the replay reads
EVENT_TEXTS = {"law": "law"}  # kind -> a string the replay reads
META_TEXTS = ("law", "vision", "readout", "source", "started_utc")  # strings, if present


def _is_number(x) -> bool:
    """A finite int or float (JSON's true and false are not; nor an int too large for a
    float)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def parse_json(text: str, where: str):
    """JSON text -> value; ConfigError naming `where` if it is not JSON."""
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ConfigError(f"{where}: not valid JSON ({type(exc).__name__}: {exc})") from None


# -- log.npz ---------------------------------------------------------------------------
def read_npz(path, where: str) -> tuple[str, dict[str, np.ndarray]]:
    """log.npz -> (the meta's JSON text, the log's arrays), each array's header (dtype,
    shape) checked before its data is read, so a lying header allocates nothing."""
    try:
        with zipfile.ZipFile(path) as zf:
            members = {i.filename: i for i in zf.infolist()}
            absent = [k for k in ("meta", *LOG_FIELDS) if f"{k}.npy" not in members]
            if absent:
                raise ConfigError(f"{where}: lacks {', '.join(absent)}")
            meta = _read_member(zf, members["meta.npy"], f"{where}: meta", text=True)
            arrays = {k: _read_member(zf, members[f"{k}.npy"], f"{where}: {k}")
                      for k in LOG_FIELDS}
    except ConfigError:
        raise
    except Exception as exc:  # zipfile, zlib and numpy fail on a garbled file in many ways
        raise ConfigError(f"{where}: unreadable ({type(exc).__name__}: {exc})") from None
    text = meta[()]
    return (text.decode("utf-8", "replace") if isinstance(text, bytes) else str(text)), arrays


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str,
                 text: bool = False) -> np.ndarray:
    fmt = np.lib.format
    with zf.open(info) as f:
        version = fmt.read_magic(f)
        if version not in ((1, 0), (2, 0)):
            raise ConfigError(f"{where}: .npy format {version} is not one a log is written in")
        read_header = fmt.read_array_header_1_0 if version == (1, 0) \
            else fmt.read_array_header_2_0
        shape, _fortran, dtype = read_header(f)
        if text:
            if shape != () or dtype.kind not in "US":
                raise ConfigError(f"{where}: expected one string, got {dtype} {shape}")
        elif dtype.kind not in "biuf" or dtype.hasobject:
            raise ConfigError(f"{where}: expected numbers, got {dtype}")
        if shape and shape[0] > MAX_LOG_ROWS:
            raise ConfigError(f"{where}: {shape[0]} rows, more than {MAX_LOG_ROWS}")
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes > info.file_size:
            raise ConfigError(f"{where}: its header says {nbytes} bytes, the file holds "
                              f"{info.file_size}")
    with zf.open(info) as f:
        return fmt.read_array(f, allow_pickle=False)


def check_log(arrays: dict, where: str) -> dict[str, np.ndarray]:
    """Each field float64 of the shape LOG_FIELDS gives, the same rows as t; the fields
    the replay draws finite and within MAX_LOG_VALUE."""
    t = arrays["t"]
    if t.ndim != 1:
        raise ConfigError(f"{where}: t: expected shape (n,), got {t.shape}")
    n = len(t)
    out = {}
    for k, width in LOG_FIELDS.items():
        a = np.asarray(arrays[k])
        expected = (n,) if width == 1 else (n, width)
        if a.shape != expected:
            raise ConfigError(f"{where}: {k}: shape {a.shape}, expected {expected} (t has "
                              f"{n} rows)")
        a = a.astype(float, copy=False)
        if k in DRAWN_FIELDS:
            bad = ~np.isfinite(a) | (np.abs(a) > MAX_LOG_VALUE)
            if bad.any():
                row = int(np.flatnonzero(bad.reshape(n, -1).any(axis=1))[0])
                raise ConfigError(f"{where}: {k}: row {row} is {a[row].tolist()} (not finite "
                                  f"or beyond {MAX_LOG_VALUE:g})")
        out[k] = a
    return out


# -- meta ------------------------------------------------------------------------------
def _matrix(meta: dict, key: str, shape: tuple, where: str) -> np.ndarray:
    """meta[key] as an array of `shape`: nested lists of finite numbers, nothing else."""
    def fits(v, dims) -> bool:
        if not dims:
            return _is_number(v)
        return isinstance(v, list) and len(v) == dims[0] and all(fits(x, dims[1:]) for x in v)

    value = meta.get(key)
    if not fits(value, shape):
        raise ConfigError(f"{where}: meta.{key}: expected {shape} finite numbers, got "
                          f"{_short(value)}")
    return np.array(value, float)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_meta(meta, where: str) -> Scenario:
    """The meta's fields the replay and the export read, checked; returns its scenario
    (the run's: the file's table with the run's duration)."""
    if not isinstance(meta, dict):
        raise ConfigError(f"{where}: meta: expected a table, got {type(meta).__name__}")
    if meta.get("record_version") != RECORD_VERSION:
        raise ConfigError(f"{where}: meta.record_version {meta.get('record_version')!r}: "
                          f"this hvfc_viewer reads version {RECORD_VERSION}")
    dt = meta.get("dt")
    if not (_is_number(dt) and 1e-6 <= dt <= 1.0):
        raise ConfigError(f"{where}: meta.dt: expected a number of seconds in [1e-6, 1], "
                          f"got {_short(dt)}")
    K = _matrix(meta, "K", (3, 3), where)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.array_equal(K[2], [0.0, 0.0, 1.0])):
        raise ConfigError(f"{where}: meta.K: expected a pinhole matrix (fx, fy > 0, last "
                          f"row 0 0 1), got {K.tolist()}")
    R = _matrix(meta, "cRb", (3, 3), where)
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ConfigError(f"{where}: meta.cRb: not a rotation matrix")
    ctb = _matrix(meta, "ctb", (3,), where)
    if np.linalg.norm(ctb) > MAX_LOG_VALUE:
        raise ConfigError(f"{where}: meta.ctb: {ctb.tolist()} is beyond {MAX_LOG_VALUE:g} m")
    for key in ("width", "height"):
        v = meta.get(key)
        if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_IMAGE_PX):
            raise ConfigError(f"{where}: meta.{key}: expected an integer number of pixels "
                              f"in [1, {MAX_IMAGE_PX}], got {_short(v)}")
    if not _is_number(meta.get("f_d")):
        raise ConfigError(f"{where}: meta.f_d: expected a finite number [N], got "
                          f"{_short(meta.get('f_d'))}")
    for key in META_TEXTS:
        if key in meta and not isinstance(meta[key], str):
            raise ConfigError(f"{where}: meta.{key}: expected a string, got "
                              f"{_short(meta[key])}")
    doc = meta.get("scenario")
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: meta.scenario: expected a table, got {_short(doc)}")
    duration = meta.get("duration")
    if not _is_number(duration):
        raise ConfigError(f"{where}: meta.duration: expected a finite number [s], got "
                          f"{_short(duration)}")
    try:
        duration = run_duration("meta.duration", duration)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    try:
        return dataclasses.replace(scenario_from_dict(doc), duration=duration)
    except ConfigError as exc:
        raise ConfigError(f"{where}: meta.scenario: {exc}") from None
    except Exception as exc:  # the scenario's own checks should say it; if not, say this
        raise ConfigError(f"{where}: meta.scenario: not a valid scenario "
                          f"({type(exc).__name__}: {exc})") from None


# -- events, frames, metrics -----------------------------------------------------------
def check_events(events, where: str) -> list[dict]:
    """A list of tables, each with a finite t and a string kind, and the fields the replay
    reads of some kinds (EVENT_NUMBERS, EVENT_TEXTS)."""
    if not isinstance(events, list):
        raise ConfigError(f"{where}: expected a list of events, got {type(events).__name__}")
    for i, e in enumerate(events):
        if not isinstance(e, dict):
            raise ConfigError(f"{where}: event {i}: expected a table, got {_short(e)}")
        if not _is_number(e.get("t")):
            raise ConfigError(f"{where}: event {i}: t: expected a finite number [s], got "
                              f"{_short(e.get('t'))}")
        kind = e.get("kind")
        if not isinstance(kind, str):
            raise ConfigError(f"{where}: event {i}: kind: expected a string, got "
                              f"{_short(kind)}")
        if kind in EVENT_NUMBERS and not _is_number(e.get(EVENT_NUMBERS[kind])):
            raise ConfigError(f"{where}: event {i} ({kind}): {EVENT_NUMBERS[kind]}: expected "
                              f"a finite number, got {_short(e.get(EVENT_NUMBERS[kind]))}")
        if kind in EVENT_TEXTS and not isinstance(e.get(EVENT_TEXTS[kind]), str):
            raise ConfigError(f"{where}: event {i} ({kind}): {EVENT_TEXTS[kind]}: expected "
                              f"a string, got {_short(e.get(EVENT_TEXTS[kind]))}")
    return events


def check_frames(frames: np.ndarray, where: str) -> np.ndarray:
    """(n, 6) floats: index, t_exposure and t_delivery finite, found 0 or 1, u and v
    finite where found."""
    cols = len(FRAME_COLUMNS)
    if frames.ndim != 2 or frames.shape[1] != cols:
        raise ConfigError(f"{where}: expected {cols} columns ({', '.join(FRAME_COLUMNS)}), "
                          f"got shape {frames.shape}")
    found = frames[:, 3]
    checks = (
        ("index, t_exposure, t_delivery", np.isfinite(frames[:, :3]).all(axis=1)),
        ("found", (found == 0.0) | (found == 1.0)),
        ("u, v", (found == 0.0) | np.isfinite(frames[:, 4:]).all(axis=1)),
    )
    for name, ok in checks:
        if not ok.all():
            row = int(np.flatnonzero(~ok)[0])
            raise ConfigError(f"{where}: frame {row}: {name}: {frames[row].tolist()} (the "
                              f"times finite, found 0 or 1, u and v finite where found)")
    return frames


def check_metrics(metrics, where: str) -> dict:
    if not isinstance(metrics, dict):
        raise ConfigError(f"{where}: expected a table of metrics, got "
                          f"{type(metrics).__name__}")
    return metrics
