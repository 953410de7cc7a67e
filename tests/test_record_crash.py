"""Records that survive crashes: the page's recording streamed to its folder as it goes (a
SIGKILL loses at most the last moments, and what is left loads as a partial record that
replays and exports), final files written atomically, a recording of no tick neither
written nor announced, the replay's time input clamped."""

import dataclasses
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import viser
from conftest import wait_until
from record_samples import copy_of, make_sample
from viser_client import ViserTestClient, free_port, matching

from hvfc_viewer.app.recorder import RECORD_LABEL, Recorder
from hvfc_viewer.errors import ConfigError
from hvfc_viewer.sim.log import ROW_WIDTH
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.realtime import RealtimeRunner
from hvfc_viewer.sim.record import load_record, record_meta, write_record
from hvfc_viewer.sim.scenario import load_scenario
from hvfc_viewer.study.export import export_csv
from hvfc_viewer.study.playback import Playback

KILL_AFTER_S = 3.0  # [s] of recording, then SIGKILL
MAX_LOSS_S = 1.0  # [s] a SIGKILL while recording loses at most this much of the record


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return make_sample(tmp_path_factory.mktemp("sample"))


def _loop(log=False):
    sc = dataclasses.replace(load_scenario("default"), duration=1.0)
    return Loop.from_scenario(sc, vision="project", log=log)


def test_drains_hand_over_every_row_event_and_frame_once():
    loop = _loop()
    try:
        loop.start_recording()
        parts = [loop.drain_recording()]  # before the first tick: nothing
        assert len(parts[0][0]) == 0 and parts[0][1] == []
        for n in (7, 40, 1, 90):
            for _ in range(n):
                loop.tick()
            if n == 40:
                loop.reset()  # the record goes on through a reset
            parts.append(loop.drain_recording())
        loop.tick()
        parts.append(loop.drain_recording())  # the stop's tail
        log, events, frames = loop.stop_recording()
    finally:
        loop.plant.close()
    assert log.n == 139 and [len(p[0]) for p in parts] == [0, 7, 40, 1, 90, 1]
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), log.rows[: log.n])
    assert sum((p[1] for p in parts), []) == events and "reset" in [e["kind"] for e in events]
    assert sum((p[2] for p in parts), []) == frames and len(frames) >= 4


def test_a_stream_cut_anywhere_loads_as_a_partial_record(sample, tmp_path):
    from hvfc_viewer.app.replay import status_text

    folder = copy_of(sample.partial, tmp_path / "record")
    stream = folder / "stream"
    cut = 123 * 8 * ROW_WIDTH + 77  # inside row 123
    (stream / "log.f64").write_bytes((stream / "log.f64").read_bytes()[:cut])
    text = (stream / "events.jsonl").read_bytes()
    (stream / "events.jsonl").write_bytes(text[: text.rindex(b"\n", 0, -1) + 9])  # torn line
    rec = load_record(folder)
    assert rec.partial and rec.ticks == 123 and len(rec.events) == len(sample.events) - 1
    assert rec.note.startswith("partial record: its recording was interrupted; 123 ticks")
    np.testing.assert_array_equal(rec.log["q"], sample.arrays["q"][:123])
    rows = np.loadtxt(export_csv(rec, tmp_path / "out.csv"), delimiter=",", skiprows=1)
    assert rows.shape == (123, ROW_WIDTH)
    pb = Playback(rec)
    try:
        assert np.isfinite(pb.body_poses(122).pos).all()
        assert status_text(pb, 122, pb.frame_before(122)).startswith("**partial record**")
    finally:
        pb.close()


def test_a_save_cut_short_leaves_no_half_old_half_new_record(sample, tmp_path, monkeypatch):
    folder = copy_of(sample.whole, tmp_path / "record")
    meta = load_record(folder).meta
    loop = _loop(log=True)
    try:
        for _ in range(50):
            loop.tick()

        def killed(*_args, **_kwargs):
            raise KeyboardInterrupt  # as far as the files go, a kill at this moment

        monkeypatch.setattr(np, "savez_compressed", killed)
        with pytest.raises(KeyboardInterrupt):
            write_record(folder, record_meta(loop), loop.log, loop.events, loop.frames)
    finally:
        loop.plant.close()
    with pytest.raises(ConfigError, match="interrupted while it was being saved .* log.npz.tmp"):
        load_record(folder)
    monkeypatch.undo()
    assert not (folder / "metrics.json").exists()  # the old run's, removed with it
    write_record(folder, meta, _FakeLog(sample.arrays), sample.events, sample.frames.tolist())
    assert load_record(folder).ticks == 200 and not list(folder.glob("*.tmp"))


class _FakeLog:
    """A Log's face for write_record, from a record's arrays."""

    def __init__(self, arrays):
        from hvfc_viewer.sim.log import LOG_FIELDS

        self.n = len(arrays["t"])
        self.rows = np.concatenate([np.reshape(arrays[k], (self.n, w))
                                    for k, w in LOG_FIELDS.items()], axis=1)
        self._arrays = arrays

    def arrays(self):
        return self._arrays


def test_a_recording_of_no_tick_is_neither_written_nor_announced(tmp_path):
    loop = _loop()
    runner = RealtimeRunner(loop, realtime=True)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    recorder = Recorder(server, runner, "default", root=tmp_path / "records")
    runner.set_paused(True)  # no tick between the two presses
    runner.start()
    try:
        with ViserTestClient(server.get_port()) as c:
            button = c.gui_id(RECORD_LABEL)
            mark = c.mark()
            c.click_button(button)
            wait_until(lambda: loop.recording, what="the loop to record")
            c.click_button(button)
            note = c.wait_for(matching("NotificationShowMessage"), since=mark, timeout=10)
            assert recorder.wait() is None
        assert note["props"]["title"] == "Nothing recorded"
        assert "no record written" in note["props"]["body"]
        assert not (tmp_path / "records").exists() or not any((tmp_path / "records").iterdir())
        assert recorder.saved == [] and recorder.state == "idle" and not runner.errors
    finally:
        runner.stop()
        server.stop()


@pytest.mark.slow
def test_the_recorder_streams_while_recording_and_the_stop_makes_it_whole(tmp_path):
    loop = _loop()
    runner = RealtimeRunner(loop, realtime=True)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    recorder = Recorder(server, runner, "default", root=tmp_path / "records")
    runner.start()
    try:
        folder = recorder.start()
        wait_until(lambda: (folder / "stream" / "log.f64").is_file()
                   and load_record(folder).ticks >= 600, what="0.6 s streamed")
        during = load_record(folder)
        assert during.partial and loop.recording
        recorder.stop()
        assert recorder.wait() == folder
    finally:
        runner.stop()
        server.stop()
    assert not recorder.errors, recorder.errors
    whole = load_record(folder)
    assert not whole.partial and not (folder / "stream").exists()
    assert whole.metrics is not None and whole.ticks > during.ticks
    for k, v in during.log.items():  # what was streamed is the record's beginning
        np.testing.assert_array_equal(whole.log[k][: during.ticks], v, err_msg=k)
    assert whole.events[: len(during.events)] == during.events


CHILD = """
import sys, time
import viser
from hvfc_viewer.sim.realtime import RealtimeRunner
from hvfc_viewer.app.recorder import Recorder
from hvfc_viewer.sim.loop import Loop
from hvfc_viewer.sim.scenario import load_scenario

loop = Loop.from_scenario(load_scenario("default"), vision="project", log=False)
runner = RealtimeRunner(loop, realtime=True)
server = viser.ViserServer(host="127.0.0.1", port=int(sys.argv[2]), verbose=False)
recorder = Recorder(server, runner, "default", root=sys.argv[1])
runner.start()
print("folder", recorder.start(), flush=True)
while True:  # the ticks recorded so far, for the parent to compare with what survives
    log = loop.log
    print("ticks", 0 if log is None else log.n, flush=True)
    time.sleep(0.01)
"""


@pytest.mark.slow
def test_a_sigkill_while_recording_loses_at_most_a_second(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path), str(free_port())],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    seen = {"ticks": 0, "since": None, "folder": None}

    def read():
        for line in proc.stdout:
            key, _, value = line.strip().partition(" ")
            if key == "folder":
                seen["folder"] = value
            elif key == "ticks" and int(value) > 0:
                seen["ticks"] = int(value)
                seen["since"] = seen["since"] or time.monotonic()

    threading.Thread(target=read, daemon=True).start()
    try:
        wait_until(lambda: seen["since"] and time.monotonic() - seen["since"] > KILL_AFTER_S,
                   timeout=120, what="3 s of recording")
        recorded = seen["ticks"]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    rec = load_record(seen["folder"])
    dt = rec.meta["dt"]
    loss_s = (recorded - rec.ticks) * dt
    print(f"record_loss_s {loss_s:.3f} ({recorded} ticks recorded, {rec.ticks} survived)")
    assert rec.partial and "interrupted" in rec.note
    assert rec.ticks >= recorded - round(MAX_LOSS_S / dt), loss_s
    assert math.isfinite(loss_s) and loss_s <= MAX_LOSS_S
    assert [e["kind"] for e in rec.events[:3]] == ["law", "gains", "start"]
    assert len(rec.frames) >= 30 * (rec.ticks * dt - 0.1)
    assert export_csv(rec, tmp_path / "out.csv").stat().st_size > 0


@pytest.mark.slow
def test_the_replays_time_input_is_clamped_and_ignores_non_numbers(sample):
    from hvfc_viewer.app.replay import ReplayPage

    page = ReplayPage(sample.partial, port=free_port()).start()
    last = page.playback.ticks - 1
    try:
        page.wait_shown(0)
        with ViserTestClient(page.port) as c:
            status = page.status._impl.uuid
            wait_until(lambda: "partial record" in c.gui_element(status)["props"]["_markdown"],
                       what="the status to say partial record")
            # a browser's 1e308: refused by the pages' input funnel, or clamped here
            c.send_gui_value("time", 1e308)
            c.send_gui_value("time", 0.1)
            page.wait_shown(100)
            wait_until(lambda: 0.0 <= c.gui_element("time")["value"] <= page.playback.duration,
                       what="the browser's slider inside the record")
        # the slider's callback given what a browser could send (the funnel aside)
        page.seek(1e308, from_slider=True)
        page.wait_shown(last)
        assert page.slider.value == pytest.approx(page.playback.duration)  # put back
        page.seek(-1e308, from_slider=True)
        page.wait_shown(0)
        for value in (float("nan"), float("inf"), "soon", None):
            page.seek(value, from_slider=True)
        page.seek(0.05)
        page.wait_shown(50)
        assert not page.errors, page.errors
    finally:
        page.stop()
