"""The record loader fuzzed (hypothesis): copies of a small valid record, whole or partial,
spoiled at random (a meta key of a wrong type, non-finite, huge or missing; a log field of
another shape, row count or dtype, or with NaN, inf or huge values; events and frames
garbled; any file truncated, its bytes flipped, replaced or removed). Every one is either
refused by a ConfigError naming the folder and the file or field, or accepted, and then the
replay's and the export's machinery reads it: the CSV export writes every tick, the
playback's poses are finite, the status line, the plots' series and the overlays are made.
The quick subset runs QUICK_EXAMPLES, the slow one SLOW_EXAMPLES."""

import dataclasses
import json
import pathlib
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from record_samples import DELETE, copy_of, make_sample, with_arrays, with_meta, write_events

from hvfc_viewer.app.mirror import draw_overlays
from hvfc_viewer.app.replay import status_text
from hvfc_viewer.app.replay_scene import plot_series
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.rig.plant import Plant
from hvfc_viewer.sim.log import LOG_FIELDS, ROW_WIDTH
from hvfc_viewer.sim.record import load_record
from hvfc_viewer.sim.record_check import MAX_IMAGE_PX
from hvfc_viewer.study.export import export_csv
from hvfc_viewer.study.playback import Playback

QUICK_EXAMPLES, SLOW_EXAMPLES = 50, 1000
FUZZ = dict(deadline=None, database=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

JUNK = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.just(10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 0.5, 1e-9, 1e9, 1e308, -1e308, 8193, 640, 480]),
    st.text(max_size=6), st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.lists(st.lists(st.one_of(st.floats(), st.integers(-3, 3), st.text(max_size=2)),
                      max_size=4), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(-3, 3), max_size=3),
)
JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(), st.integers(),
                              st.text(max_size=5)),
                    lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.text(max_size=5), inner, max_size=4), max_leaves=12)
CELLS = st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1", "2", "0.5", "1e400", "x", ""])


@dataclasses.dataclass(frozen=True)
class Spoil:
    what: str  # for the report of a failing example
    which: str  # "whole" or "partial"
    names: tuple  # a refusal names one of these
    apply: object = dataclasses.field(repr=False)  # apply(sample, folder)


def _meta_spoil(draw, sample, which="whole"):
    meta = sample.meta
    path = [draw(st.sampled_from(sorted(meta)))]
    while isinstance((node := _at(meta, path)), dict) and node and draw(st.booleans()):
        path.append(draw(st.sampled_from(sorted(node))))
    value = draw(st.one_of(st.just(DELETE), JUNK))
    changed = json.loads(json.dumps(meta))
    parent = _at(changed, path[:-1])
    if value is DELETE:
        parent.pop(path[-1])
    else:
        parent[path[-1]] = value

    def apply(s, d):
        if which == "whole":
            with_meta(s, d, **{k: changed.get(k, DELETE) for k in meta})
        else:
            (d / "stream" / "meta.json").write_text(json.dumps(changed))

    file = "log.npz" if which == "whole" else "stream/meta.json"
    return Spoil(f"meta.{'.'.join(path)} = {value!r}", which, (f"{file}: meta.{path[0]}",),
                 apply)


def _at(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _log_spoil(draw, sample):
    field = draw(st.sampled_from(sorted(LOG_FIELDS)))
    a = sample.arrays[field]
    n = len(a)
    op = draw(st.sampled_from(["delete", "rows", "width", "dtype", "value", "scalar", "3d"]))
    if op == "delete":
        new = DELETE
    elif op == "rows":
        new = np.resize(a, (draw(st.integers(0, 2 * n)), *a.shape[1:]))
    elif op == "width":
        new = np.zeros((n, draw(st.integers(0, 9))))
    elif op == "dtype":
        new = a.astype(draw(st.sampled_from([str, bool, np.int8, np.complex128, np.float32])))
    elif op == "value":
        new = a.copy()
        new.reshape(n, -1)[draw(st.integers(0, n - 1)), 0] = draw(
            st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e7, 1e-300, 0.0]))
    elif op == "scalar":
        new = np.float64(draw(st.floats()))
    else:
        new = np.zeros((n, 2, 2))
    names = (f"log.npz: {field}", "log.npz: lacks", *(["(t has"] if field == "t" else []))
    return Spoil(f"{field}: {op}", "whole", names,
                 lambda s, d: with_arrays(s, d, **{field: new}))


def _events_spoil(draw, sample):
    if draw(st.booleans()):
        doc = draw(JSON)
        return Spoil(f"events.json = {doc!r}", "whole", ("events.json",),
                     lambda s, d: write_events(d, doc))
    events = [dict(e) for e in sample.events]
    i = draw(st.integers(0, len(events)))
    if i == len(events):
        events.append(draw(st.dictionaries(st.sampled_from(["t", "kind", "f_d", "law", "tick"]),
                                           JUNK, max_size=4)))
    else:
        key = draw(st.sampled_from(sorted(events[i]) + ["t", "kind", "f_d", "law"]))
        value = draw(st.one_of(st.just(DELETE), JUNK))
        if value is DELETE:
            events[i].pop(key, None)
        else:
            events[i][key] = value
    return Spoil(f"events {events[i]!r} at {i}", "whole", ("events.json",),
                 lambda s, d: write_events(d, events))


def _frames_spoil(draw, sample):
    rows = [[repr(x) for x in r] for r in sample.frames.tolist()]
    op = draw(st.sampled_from(["cell", "drop", "extra", "header"]))
    header = "index,t_exposure,t_delivery,found,u,v"
    if op == "cell":
        rows[draw(st.integers(0, len(rows) - 1))][draw(st.integers(0, 5))] = draw(CELLS)
    elif op == "drop":
        rows[draw(st.integers(0, len(rows) - 1))].pop()
    elif op == "extra":
        rows.append(draw(st.lists(CELLS, max_size=8)))
    else:
        header = draw(st.text(max_size=12))
    text = header + "\n" + "\n".join(",".join(r) for r in rows) + "\n"
    return Spoil(f"frames.csv: {op}", "whole", ("frames.csv",),
                 lambda s, d: (d / "frames.csv").write_text(text))


def _file_spoil(draw, sample, which):
    folder = getattr(sample, which)
    files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    name = draw(st.sampled_from(files))
    size = (folder / name).stat().st_size
    op = draw(st.sampled_from(["truncate", "flip", "replace", "delete"]))
    at = draw(st.integers(0, max(size - 1, 0)))
    xor = draw(st.integers(1, 255))
    junk = draw(st.binary(max_size=64))

    def apply(s, d):
        path = d / name
        data = path.read_bytes()
        if op == "truncate":
            path.write_bytes(data[:at])
        elif op == "flip" and data:
            path.write_bytes(data[:at] + bytes([data[at] ^ xor]) + data[at + 1:])
        elif op == "replace":
            path.write_bytes(junk)
        elif op == "delete":
            path.unlink()

    return Spoil(f"{name}: {op} at {at} (^{xor}, {junk!r})", which, (name,), apply)


@st.composite
def spoils(draw, sample):
    kind = draw(st.sampled_from(["meta", "log", "events", "frames", "file", "partial file",
                                 "partial meta"]))
    if kind == "meta":
        return _meta_spoil(draw, sample)
    if kind == "partial meta":
        return _meta_spoil(draw, sample, "partial")
    if kind == "log":
        return _log_spoil(draw, sample)
    if kind == "events":
        return _events_spoil(draw, sample)
    if kind == "frames":
        return _frames_spoil(draw, sample)
    return _file_spoil(draw, sample, "partial" if kind == "partial file" else "whole")


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return make_sample(tmp_path_factory.mktemp("sample"))


@pytest.fixture(scope="module")
def plant():
    """One plant for every example's playback (building one each would be the test)."""
    with Plant() as p:
        yield p


def read_as_the_replay_and_export_do(rec, plant, out: pathlib.Path) -> None:
    """What the replay page and `hvfc export --csv` read of an accepted record."""
    rows = np.loadtxt(export_csv(rec, out / "log.csv"), delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape == (rec.ticks, ROW_WIDTH)
    pb = Playback(rec, plant=plant)
    cam = pb.camera
    assert 1 <= cam.width <= MAX_IMAGE_PX and 1 <= cam.height <= MAX_IMAGE_PX
    assert pb.tick_at(1e308) == rec.ticks - 1 and pb.tick_at(-1e308) == 0
    assert np.isfinite(pb.set_point_series()).all()
    x, series = plot_series(pb)
    assert all(len(y) == len(x) for ys in series.values() for y in ys)
    image = np.zeros((48, 64, 3), np.uint8)
    for tick in sorted({0, rec.ticks // 2, rec.ticks - 1}):
        poses = pb.body_poses(tick)
        assert all(np.isfinite(a).all() for a in (poses.pos, poses.quat, poses.tool))
        k = pb.frame_before(tick)
        assert -1 <= k < len(rec.frames)
        assert status_text(pb, tick, k)
        path = pb.path_before(tick, 30)
        p_meas = rec.log["p_meas"][tick]
        draw_overlays(image, None if np.isnan(p_meas).any() else p_meas, rec.log["p_d"][tick],
                      path)


def check(sample, plant, spoil: Spoil) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = copy_of(getattr(sample, spoil.which), pathlib.Path(tmp) / "record")
        spoil.apply(sample, folder)
        kind = spoil.what.split(":")[0].split(" ")[0]  # for --hypothesis-show-statistics
        try:
            rec = load_record(folder)
        except ConfigError as exc:
            message = str(exc)
            assert message.startswith(f"record {folder}: "), message
            assert any(n in message for n in spoil.names), (message, spoil)
            event(f"{spoil.which} {kind}: refused")
            return
        event(f"{spoil.which} {kind}: accepted" + (" (partial)" if rec.partial else ""))
        read_as_the_replay_and_export_do(rec, plant, pathlib.Path(tmp))


@given(data=st.data())
@settings(max_examples=QUICK_EXAMPLES, **FUZZ)
def test_a_spoiled_record_is_refused_by_name_or_read_quick(sample, plant, data):
    check(sample, plant, data.draw(spoils(sample)))


@pytest.mark.slow
@given(data=st.data())
@settings(max_examples=SLOW_EXAMPLES, **FUZZ)
def test_a_spoiled_record_is_refused_by_name_or_read(sample, plant, data):
    check(sample, plant, data.draw(spoils(sample)))
