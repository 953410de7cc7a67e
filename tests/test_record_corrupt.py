"""Every kind of spoiled record the loader must refuse, each named: `load_record` raises
ConfigError naming the file and the field, and `hvfc export` and `hvfc replay` exit 2 with
that message (no traceback). The kinds count in CORRUPTIONS."""

import json
import struct
import zipfile

import numpy as np
import pytest
from record_samples import DELETE, copy_of, make_sample, with_arrays, with_meta, write_events
from record_samples import write_frames as frames_csv

from hvfc_viewer import cli
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.sim.record import load_record

EYE = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def _forged_rows(rows):
    """q.npy's header claims `rows` rows, its data holds none: refused before any
    allocation."""
    def spoil(s, d):
        with_arrays(s, d, q=DELETE)
        header = repr({"descr": "<f8", "fortran_order": False, "shape": (rows, 7)}).encode()
        header += b" " * (63 - (len(header) + 10) % 64) + b"\n"
        with zipfile.ZipFile(d / "log.npz", "a") as z:
            z.writestr("q.npy", b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header))
                       + header + b"\0" * 64)
    return spoil


def _pickled(s, d):
    with_arrays(s, d, q=np.array([object()] * len(s.arrays["t"]), dtype=object))


def _events(s, d, i, **changes):
    events = [dict(e) for e in s.events]
    for k, v in changes.items():
        if v is DELETE:
            events[i].pop(k)
        else:
            events[i][k] = v
    write_events(d, events)


def _frame(s, d, col, value):
    rows = s.frames.tolist()
    rows[0][col] = value
    frames_csv(d, rows)


def _empty_log(s, d):
    with_arrays(s, d, **{k: v[:0] for k, v in s.arrays.items()})


def _interrupted_save(s, d):
    (d / "log.npz").rename(d / "log.npz.tmp")


def _stream(s, d, name, data: bytes):
    (d / "stream" / name).write_bytes(data)


def _stream_log_nan_q(s, d):
    rows = np.fromfile(d / "stream" / "log.f64", "<f8").reshape(len(s.arrays["t"]), -1)
    rows[5, 1] = np.nan  # q_0 (column 1, after t)
    rows.tofile(d / "stream" / "log.f64")


# (name, which sample, spoil(sample, folder), what the message must say)
CORRUPTIONS = [
    ("log.npz empty", "whole", lambda s, d: (d / "log.npz").write_bytes(b""),
     "log.npz: unreadable"),
    ("a .npy saved as log.npz", "whole", lambda s, d: np.save(d / "log.npy", np.zeros(3))
     or (d / "log.npy").rename(d / "log.npz"), "log.npz: unreadable"),
    ("log.npz cut in half", "whole", lambda s, d: (d / "log.npz").write_bytes(
        (d / "log.npz").read_bytes()[:30000]), "log.npz: unreadable"),
    ("log.npz bytes flipped", "whole", lambda s, d: (d / "log.npz").write_bytes(
        bytes(b ^ 0x5A if 4000 < i < 4100 else b
              for i, b in enumerate((d / "log.npz").read_bytes()))), "log.npz"),
    ("meta a JSON list", "whole", lambda s, d: with_meta_text(s, d, "[1, 2]"),
     "log.npz: meta: expected a table"),
    ("meta not JSON", "whole", lambda s, d: with_meta_text(s, d, "{nope"),
     "log.npz: meta: not valid JSON"),
    ("meta nested 100000 deep", "whole", lambda s, d: with_meta_text(s, d, "[" * 100000),
     "log.npz: meta: not valid JSON"),
    ("record_version 2", "whole", lambda s, d: with_meta(s, d, record_version=2),
     "meta.record_version"),
    ("dt 0", "whole", lambda s, d: with_meta(s, d, dt=0), "meta.dt"),
    ("dt negative", "whole", lambda s, d: with_meta(s, d, dt=-0.001), "meta.dt"),
    ("dt a string", "whole", lambda s, d: with_meta(s, d, dt="0.001"), "meta.dt"),
    ("dt NaN", "whole", lambda s, d: with_meta(s, d, dt=float("nan")), "meta.dt"),
    ("dt missing", "whole", lambda s, d: with_meta(s, d, dt=DELETE), "meta.dt"),
    ("dt an int too large for a float", "whole", lambda s, d: with_meta(s, d, dt=10**400),
     "meta.dt"),
    ("K missing", "whole", lambda s, d: with_meta(s, d, K=DELETE), "meta.K"),
    ("K 2x2", "whole", lambda s, d: with_meta(s, d, K=[[1, 0], [0, 1]]), "meta.K"),
    ("K with NaN", "whole", lambda s, d: with_meta(s, d, K=[[float("nan")] * 3] * 3), "meta.K"),
    ("K with a string", "whole", lambda s, d: with_meta(s, d, K=[["1", 0, 0], [0, 1, 0],
                                                                [0, 0, 1]]), "meta.K"),
    ("K not a pinhole", "whole", lambda s, d: with_meta(s, d, K=[[0, 0, 0]] * 3), "meta.K"),
    ("cRb not a rotation", "whole", lambda s, d: with_meta(s, d, cRb=[[1, 1, 1]] * 3),
     "meta.cRb"),
    ("cRb a reflection", "whole", lambda s, d: with_meta(s, d, cRb=[EYE[0], EYE[1],
                                                                   [0, 0, -1]]), "meta.cRb"),
    ("ctb of 2", "whole", lambda s, d: with_meta(s, d, ctb=[0.0, 1.0]), "meta.ctb"),
    ("width 1e9", "whole", lambda s, d: with_meta(s, d, width=10**9), "meta.width"),
    ("width 0", "whole", lambda s, d: with_meta(s, d, width=0), "meta.width"),
    ("width 640.5", "whole", lambda s, d: with_meta(s, d, width=640.5), "meta.width"),
    ("width true", "whole", lambda s, d: with_meta(s, d, width=True), "meta.width"),
    ("height a string", "whole", lambda s, d: with_meta(s, d, height="480"), "meta.height"),
    ("f_d a string", "whole", lambda s, d: with_meta(s, d, f_d="8"), "meta.f_d"),
    ("law a number", "whole", lambda s, d: with_meta(s, d, law=3), "meta.law"),
    ("duration NaN", "whole", lambda s, d: with_meta(s, d, duration=float("nan")),
     "meta.duration"),
    ("scenario a list", "whole", lambda s, d: with_meta(s, d, scenario=[1]), "meta.scenario"),
    ("scenario missing", "whole", lambda s, d: with_meta(s, d, scenario=DELETE),
     "meta.scenario"),
    ("scenario's camera a number", "whole", lambda s, d: with_meta(
        s, d, scenario={**s.meta["scenario"], "camera": 3}), "meta.scenario"),
    ("scenario's camera width 1e9", "whole", lambda s, d: with_meta(s, d, scenario={
        **s.meta["scenario"], "camera": {**s.meta["scenario"]["camera"], "width": 10**9}}),
     "meta.scenario"),
    ("q missing", "whole", lambda s, d: with_arrays(s, d, q=DELETE), "log.npz: lacks q"),
    ("q fewer rows than t", "whole", lambda s, d: with_arrays(s, d, q=s.arrays["q"][:10]),
     "log.npz: q: shape (10, 7)"),
    ("q 6 wide", "whole", lambda s, d: with_arrays(s, d, q=s.arrays["q"][:, :6]), "log.npz: q"),
    ("t 2-D", "whole", lambda s, d: with_arrays(s, d, t=s.arrays["t"][:, None]),
     "log.npz: t: expected shape (n,)"),
    ("q with NaN", "whole", lambda s, d: with_arrays(
        s, d, q=np.where(np.arange(len(s.arrays["q"]))[:, None] == 7, np.nan, s.arrays["q"])),
     "log.npz: q: row 7"),
    ("p_d with inf", "whole", lambda s, d: with_arrays(s, d, p_d=s.arrays["p_d"] * np.inf),
     "log.npz: p_d: row 0"),
    ("surface_offset 1e300", "whole", lambda s, d: with_arrays(
        s, d, surface_offset=s.arrays["surface_offset"] + 1e300), "log.npz: surface_offset"),
    ("V of strings", "whole", lambda s, d: with_arrays(s, d, V=s.arrays["V"].astype(str)),
     "log.npz: V: expected numbers"),
    ("q pickled objects", "whole", _pickled, "log.npz: q: expected numbers"),
    ("q's header claims 1e12 rows", "whole", _forged_rows(10**12),
     "log.npz: q: 1000000000000 rows, more than"),
    ("q's header claims 1e6 rows", "whole", _forged_rows(10**6),
     "log.npz: q: its header says 56000000 bytes"),
    ("no tick (0 rows)", "whole", _empty_log, "the log is empty"),
    ("events.json a table", "whole", lambda s, d: write_events(d, {"a": 1}),
     "events.json: expected a list"),
    ("events.json not JSON", "whole", lambda s, d: (d / "events.json").write_text("[{"),
     "events.json: not valid JSON"),
    ("events.json not UTF-8", "whole", lambda s, d: (d / "events.json").write_bytes(b"\xff["),
     "events.json: unreadable"),
    ("an event not a table", "whole", lambda s, d: write_events(d, [1]),
     "events.json: event 0: expected a table"),
    ("an event without t", "whole", lambda s, d: _events(s, d, 0, t=DELETE), "event 0: t"),
    ("an event's t NaN", "whole", lambda s, d: _events(s, d, 1, t=float("nan")), "event 1: t"),
    ("an event's kind a number", "whole", lambda s, d: _events(s, d, 0, kind=4),
     "event 0: kind"),
    ("start without f_d", "whole", lambda s, d: _events(s, d, 2, f_d=DELETE),
     "event 2 (start): f_d"),
    ("law event's law a list", "whole", lambda s, d: _events(s, d, 0, law=[]),
     "event 0 (law): law"),
    ("frames.csv without its header", "whole", lambda s, d: frames_csv(d, s.frames, "a,b"),
     "frames.csv: its first line"),
    ("frames.csv of 5 columns", "whole", lambda s, d: frames_csv(d, s.frames[:, :5],
                                                                 "index,t_exposure,t_delivery,"
                                                                 "found,u,v"), "frames.csv"),
    ("a frame found 0.5", "whole", lambda s, d: _frame(s, d, 3, 0.5), "frame 0: found"),
    ("a frame's t_exposure NaN", "whole", lambda s, d: _frame(s, d, 1, "nan"),
     "frame 0: index, t_exposure"),
    ("a frame found without u", "whole", lambda s, d: _frame(s, d, 4, "nan"), "frame 0: u, v"),
    ("frames.csv with words", "whole", lambda s, d: _frame(s, d, 2, "soon"),
     "frames.csv: malformed"),
    ("metrics.json a list", "whole", lambda s, d: (d / "metrics.json").write_text("[]"),
     "metrics.json: expected a table"),
    ("metrics.json not JSON", "whole", lambda s, d: (d / "metrics.json").write_text("{"),
     "metrics.json: not valid JSON"),
    ("killed while saving", "whole", _interrupted_save, "interrupted while it was being saved"),
    ("events.json missing", "whole", lambda s, d: (d / "events.json").unlink(),
     "not a record (missing events.json)"),
    ("stream/meta.json missing", "partial", lambda s, d: (d / "stream" / "meta.json").unlink(),
     "stream/meta.json: missing"),
    ("stream/meta.json not JSON", "partial", lambda s, d: _stream(s, d, "meta.json", b"{"),
     "stream/meta.json: not valid JSON"),
    ("stream/meta.json's dt 0", "partial", lambda s, d: _stream(
        s, d, "meta.json", json.dumps({**s.meta, "dt": 0}).encode()),
     "stream/meta.json: meta.dt"),
    ("stream/events.jsonl garbled", "partial", lambda s, d: _stream(
        s, d, "events.jsonl", b'{"t": 0, "kind": "law", "law": "hvfc"}\n{garbled\n{}\n'),
     "stream/events.jsonl line 2"),
    ("stream/log.f64 empty", "partial", lambda s, d: _stream(s, d, "log.f64", b""),
     "stream/log.f64: the log is empty"),
    ("stream/log.f64 with a NaN q", "partial", _stream_log_nan_q, "stream/log.f64: q: row 5"),
    ("stream/frames.f64 NaN times", "partial", lambda s, d: _stream(
        s, d, "frames.f64", np.full(6, np.nan).tobytes()), "stream/frames.f64: frame 0"),
]


def with_meta_text(s, d, text):
    from record_samples import write_npz

    write_npz(d, None, s.arrays, meta_text=text)


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return make_sample(tmp_path_factory.mktemp("sample"))


def test_the_sample_records_load(sample):
    whole, partial = load_record(sample.whole), load_record(sample.partial)
    assert whole.ticks == partial.ticks == 200 and not whole.partial and partial.partial
    assert "interrupted" in partial.note and whole.metrics == {"steps": 200}
    for k, v in whole.log.items():
        np.testing.assert_array_equal(v, partial.log[k], err_msg=k)
    np.testing.assert_allclose(whole.frames, partial.frames, rtol=1e-8)  # frames.csv: %.9g
    assert whole.events == partial.events


@pytest.mark.parametrize("name, which, spoil, says", CORRUPTIONS,
                         ids=[c[0] for c in CORRUPTIONS])
def test_a_spoiled_record_is_refused_naming_its_file_and_field(sample, tmp_path, capsys,
                                                               name, which, spoil, says):
    folder = copy_of(getattr(sample, which), tmp_path / "record")
    spoil(sample, folder)
    with pytest.raises(ConfigError) as refused:
        load_record(folder)
    message = str(refused.value)
    assert message.startswith(f"record {folder}: ") and says in message, message
    capsys.readouterr()
    for argv in (["export", str(folder), "--csv", str(tmp_path / "out.csv")],
                 ["replay", str(folder), "--port", "0"]):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert f"hvfc: error: {message}" in err, err
    assert not (tmp_path / "out.csv").exists()


def test_the_console_script_exits_2_on_a_record_without_ticks(sample, tmp_path):
    import subprocess
    import sys

    folder = copy_of(sample.whole, tmp_path / "record")
    _empty_log(sample, folder)
    for args in (["export", str(folder), "--csv", str(tmp_path / "x.csv")],
                 ["replay", str(folder)]):
        r = subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *args],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert "the log is empty (no tick recorded)" in r.stderr
    assert not (tmp_path / "x.csv").exists()
