"""Records: a run recorded (headless, and by the page's record button), loaded, replayed to
the same states (body poses, re-rendered camera frames), exported to CSV and to Rerun, and
the replay page served and stepped over viser's websocket."""

import copy
import datetime as dt
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import require_extra, wait_until
from viser_client import ViserTestClient, free_port, matching

from hvfc_viewer.errors import ConfigError
from hvfc_viewer.sim.log import LOG_FIELDS
from hvfc_viewer.sim.record import load_record, save_record
from hvfc_viewer.sim.scenario import load_scenario, scenario_from_dict
from hvfc_viewer.study.playback import Playback, match_ticks

RUN_S = 1.2  # [s] simulated: the first touch comes at ~0.6 s
CHECK_TICKS = (0, 1, 299, 450, 555, 800, 1100, 1199)  # ticks whose plant state is kept


def hvfc(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def _scenario():
    """The default scenario, short, with the marker occluded for 0.1 s and the surface
    moving 1 cm/s down for 0.4 s (so the replay has both to redraw)."""
    doc = copy.deepcopy(load_scenario("default").doc)
    doc["duration"] = RUN_S
    doc["occlusion"] = [{"start": 0.40, "stop": 0.50}]
    doc["surface_motion"] = [{"start": 0.30, "stop": 0.70, "velocity": [0.0, 0.0, -0.01]}]
    return scenario_from_dict(doc)


@pytest.fixture(scope="module")
def headless(tmp_path_factory):
    """A headless run's record, and the plant's body poses after the kept ticks (the
    kinematics of that tick's q: MuJoCo's step computes them before it integrates)."""
    from hvfc_viewer.sim.loop import Loop
    from hvfc_viewer.sim.runner import compute_metrics

    loop = Loop.from_scenario(_scenario(), vision="render", readout="window")
    kept = {}
    try:
        for k in range(int(round(RUN_S / loop.dt))):
            loop.tick()
            if k in CHECK_TICKS:
                d = loop.plant.data
                kept[k] = (d.xpos.copy(), d.xquat.copy(), loop.plant.surface_offset().copy())
        out = tmp_path_factory.mktemp("headless") / "run"
        save_record(loop, out, compute_metrics(loop, 1.0))
    finally:
        loop.plant.close()
    return out, kept


# -- quick: the pieces -------------------------------------------------------------------
def test_match_ticks_follows_resets_in_order():
    dt = 0.001
    t = np.concatenate([np.arange(0, 100) * dt, np.arange(0, 50) * dt])  # a reset at row 100
    frames = [0.0, 0.033, 0.066, 0.099, 0.0, 0.033]  # the camera restarts after the reset
    np.testing.assert_array_equal(match_ticks(t, dt, frames, strict=True),
                                  [0, 33, 66, 99, 100, 133])
    # events: many at one tick, a reset moves to the next run, an event past the end: -1
    times = [0.0, 0.0, 0.050, 0.020, 0.0, 0.010, 0.2]
    resets = [False, False, False, False, True, False, False]
    np.testing.assert_array_equal(match_ticks(t, dt, times, resets=resets),
                                  [0, 0, 50, -1, -1, 110, -1])
    # the 0.020 event came after 0.050 in the same run: no row (time does not go back)


def test_a_bad_record_exits_2_naming_what_is_wrong(tmp_path):
    r = hvfc("replay", str(tmp_path / "nope"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"record {tmp_path / 'nope'}: no such folder" in r.stderr
    r = hvfc("export", str(tmp_path), "--csv", str(tmp_path / "x.csv"))
    assert r.returncode == 2
    assert "not a record (missing log.npz, log.csv, events.json, frames.csv)" in r.stderr
    for name in ("log.npz", "log.csv", "events.json", "frames.csv"):
        (tmp_path / name).write_text("garbage\n")
    with pytest.raises(ConfigError, match="log.npz: unreadable"):
        load_record(tmp_path)
    r = hvfc("export", str(tmp_path / "nope"))
    assert r.returncode == 2
    assert "give --csv FILE, --rerun FILE.rrd, --mp4 FILE.mp4 or several" in r.stderr


def test_export_without_the_rerun_extra_says_how_to_install_it(monkeypatch):
    from hvfc_viewer.study import export

    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun raises ImportError
    with pytest.raises(ConfigError, match=r"\[rerun\] extra .* pip install 'hvfc_viewer\[rerun\]'"):
        export.import_rerun()
    with pytest.raises(ConfigError, match="must end in .rrd"):
        export.check_rerun_target("out.txt")
    with pytest.raises(ConfigError, match="frame-stride: expected an integer >= 1, got 0"):
        export.check_rerun_target("out.rrd", 0)


def test_the_server_names_record_folders_utc_and_unique(tmp_path):
    from hvfc_viewer.app.recorder import record_folder

    now = dt.datetime(2025, 3, 4, 5, 6, 7, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    f = record_folder(tmp_path, "assets/scenarios/case1_ellipse.toml", now)
    assert f == tmp_path / "20250304T030607Z-case1_ellipse"
    f.mkdir()
    assert record_folder(tmp_path, "case1_ellipse", now).name == "20250304T030607Z-case1_ellipse-2"
    assert record_folder(tmp_path, "../../etc passwd", now).parent == tmp_path


def column(chunks, name):
    """(sim_time [ns], values) of one component over an entity's chunks, in time order
    (rows of the chunks without it left out: how the SDK batches rows into chunks varies)."""
    rows = []
    for c in chunks:
        batch = c.to_record_batch()
        if name not in batch.schema.names:
            continue
        times = batch.column("sim_time").cast("int64").to_pylist()
        rows += [(t, v) for t, v in zip(times, batch.column(name).to_pylist(), strict=True)
                 if v is not None]
    rows.sort(key=lambda r: r[0])
    return np.array([r[0] for r in rows]), [r[1] for r in rows]


# -- slow: a headless run's record -------------------------------------------------------
@pytest.mark.slow
def test_replay_poses_equal_the_plants_at_each_tick(headless):
    folder, kept = headless
    rec = load_record(folder)
    assert rec.ticks == int(round(RUN_S / 0.001))
    assert [e["kind"] for e in rec.events[:3]] == ["law", "gains", "start"]
    pb = Playback(rec)
    try:
        worst = 0.0
        for tick, (xpos, xquat, offset) in kept.items():
            poses = pb.body_poses(tick)
            worst = max(worst, np.abs(poses.pos - xpos).max(), np.abs(poses.quat - xquat).max())
            np.testing.assert_array_equal(pb.plant.surface_offset(), offset)
        assert worst < 1e-12, worst
        assert np.abs(kept[1199][2][2] + 0.004).max() < 1e-9  # the surface moved 4 mm down
    finally:
        pb.close()


@pytest.mark.slow
def test_rerendered_frames_give_the_logged_detections(headless):
    rec = load_record(headless[0])
    pb = Playback(rec)
    try:
        assert np.all(pb.frame_ticks >= 0) and len(pb.frame_ticks) == 36
        errors, hidden = [], 0
        for k in range(len(rec.frames)):
            det, logged = pb.detect_frame(k), pb.logged_detection(k)
            assert det.found == (logged is not None), k
            if det.found:
                errors.append(np.abs(det.pixel - logged).max())
            else:
                hidden += 1
        # the occluder hides frames 12..14 (0.40 <= t < 0.50); all others are found
        assert hidden == 3
        assert max(errors) < 0.1, max(errors)
    finally:
        pb.close()


@pytest.mark.slow
def test_csv_export_holds_the_numbers_of_log_npz(headless, tmp_path):
    folder = headless[0]
    r = hvfc("export", str(folder), "--csv", str(tmp_path / "log.csv"))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[-1])["csv"] == str(tmp_path / "log.csv")
    header = (tmp_path / "log.csv").read_text().splitlines()[0]
    from hvfc_viewer.study.export import csv_header_with_units
    assert header == ",".join(csv_header_with_units())  # log.csv's names with their units
    rows = np.loadtxt(tmp_path / "log.csv", delimiter=",", skiprows=1)
    with np.load(folder / "log.npz") as z:
        c = 0
        for k, w in LOG_FIELDS.items():
            expected = z[k].reshape(len(rows), w)
            assert np.array_equal(rows[:, c:c + w], expected, equal_nan=True), k
            c += w
    assert c == rows.shape[1]


@pytest.mark.slow
def test_rerun_export_is_written_and_reads_back(headless, tmp_path):
    require_extra("rerun", "rerun")
    from rerun.chunk import RrdReader

    from hvfc_viewer.study.export import RERUN_PIXEL, export_rerun

    rec = load_record(headless[0])
    pb = Playback(rec)
    try:
        summary = export_rerun(rec, tmp_path / "run.rrd", frame_stride=2, playback=pb)
        rows, static, chunks = {}, {}, {}
        for c in RrdReader(tmp_path / "run.rrd").stream():
            path = c.entity_path.lstrip("/")
            rows[path] = rows.get(path, 0) + c.num_rows
            static[path] = c.is_static
            chunks.setdefault(path, []).append(c)
        assert summary["bytes"] == (tmp_path / "run.rrd").stat().st_size > 0
        expected = {"world", "world/camera", "world/camera/image", "world/surface",
                    "world/surface/slab", "world/camera/image/detection",
                    "world/camera/image/target", "world/camera/image/path", "world/force",
                    "world/tool_tip", "world/line_of_sight", "events", "plots/F_e",
                    "plots/F_e_norm", "plots/f_d", "plots/tau_h_norm", "plots/V",
                    "plots/pixel_error", *(f"world/robot/panda_link{i}" for i in range(8)),
                    "world/robot/panda_hand"}
        assert expected <= set(rows), expected - set(rows)
        meshes = [p for p in rows if p.startswith("world/robot/panda_link5/")]
        assert meshes and all(static[p] for p in meshes)
        n_frames = len(rec.frames)
        assert summary["images"] == (n_frames + 1) // 2 == rows["world/camera/image/path"]
        assert rows["world/camera/image"] == summary["images"] + 1  # + the static pinhole
        assert rows["world/robot/panda_link5"] == summary["pose_ticks"] == n_frames + 1
        assert rows["plots/tau_h_norm"] == rows["plots/V"] == rec.ticks
        # the link's translation at its pose ticks is the replay's, and the time is right
        t_ns, translation = column(chunks["world/robot/panda_link5"], "Transform3D:translation")
        ticks = np.append(pb.frame_ticks, rec.ticks - 1)
        bid = pb.plant.model.body("panda_link5").id
        np.testing.assert_array_equal(t_ns, ticks * 1_000_000)
        for i in (0, 7, len(ticks) - 1):
            pos = pb.body_poses(int(ticks[i])).pos[bid]
            assert np.abs(np.array(translation[i]) - pos).max() < 1e-6  # stored as float32
        # the detections: those of the exported frames (every other), cleared where none
        t_ns, points = column(chunks["world/camera/image/detection"], "Points2D:positions")
        exported = np.arange(0, len(rec.frames), 2)
        found = [k for k in exported if pb.logged_detection(k) is not None]
        assert len(found) == len(exported) - 2  # frames 12 and 14 are occluded
        by_time = dict(zip(t_ns.tolist(), points, strict=True))
        for k in found:
            got = np.array(by_time[int(pb.frame_ticks[k]) * 1_000_000][0]) - RERUN_PIXEL
            assert np.abs(got - pb.logged_detection(k)).max() < 1e-4
    finally:
        pb.close()


# -- slow: the replay page over the websocket --------------------------------------------
@pytest.mark.slow
def test_replay_page_serves_seeks_steps_and_plays(headless, monkeypatch):
    import types

    from hvfc_viewer.app import replay
    from hvfc_viewer.app.replay import ReplayPage

    page = ReplayPage(headless[0], port=free_port()).start()
    pb = page.playback
    try:
        page.wait_shown(0)
        with ViserTestClient(page.port) as c:
            assert {"/robot/panda_link5", "/surface", "/force", "/line_of_sight", "/target",
                    "/tool_tip", "/eth_camera"} <= c.scene_node_names()
            image_id = c.gui_id("camera")

            def image_after(mark):
                return c.wait_for(lambda m: m["type"] == "GuiUpdateMessage"
                                  and m["uuid"] == image_id and "_data" in m["updates"],
                                  since=mark, timeout=10)["updates"]["_data"]

            bid = pb.plant.model.body("panda_link5").id
            mark = c.mark()
            c.send_gui_value("time", 0.9)  # as a browser's slider does
            page.wait_shown(900)
            moved = c.wait_for(matching("SetPositionMessage", name="/robot/panda_link5"),
                               since=mark, timeout=10)
            assert np.abs(np.array(moved["position"]) - pb.body_poses(900).pos[bid]).max() < 1e-6
            at_09 = image_after(mark)
            # the plots' cursor: three points inserted at the shown time
            plot = c.wait_for(lambda m: m["type"] == "GuiUpdateMessage"
                              and "data" in m["updates"], since=mark, timeout=10)
            assert np.count_nonzero(np.isclose(plot["updates"]["data"][0], 0.9)) >= 3
            mark = c.mark()
            c.send_gui_value("time", 0.2)
            page.wait_shown(200)
            assert image_after(mark) != at_09  # another camera frame
            surface = c.scene_node("/surface")["position"]
            # steps: a frame forward lands on the next camera frame's tick; 0.1 s back
            c.click_button("forward 1 frame")
            nxt = int(pb.frame_ticks[pb.frame_ticks > 200][0])
            page.wait_shown(nxt)
            c.click_button("back 1 frame")
            page.wait_shown(int(pb.frame_ticks[pb.frame_ticks <= 200][-1]))
            c.click_button("back 0.1 s")
            wait_until(lambda: page.shown_tick == int(pb.frame_ticks[pb.frame_ticks <= 200][-1])
                       - 100, what="0.1 s back")
            c.click_button("forward 0.1 s")
            wait_until(lambda: page.shown_tick == int(pb.frame_ticks[pb.frame_ticks <= 200][-1]),
                       what="0.1 s forward")
            # the surface moved down between 0.3 s and 0.7 s: the page moves it too
            c.send_gui_value("time", 1.1)
            page.wait_shown(1100)
            wait_until(lambda: abs(c.scene_node("/surface")["position"][2] - surface[2] + 0.004)
                       < 1e-6, what="the surface 4 mm lower")
            # play at 0.25x: a quarter of a second of record per second of wall time, on
            # a player's clock of the test's own (exact, however busy the machine)
            play = c.gui_id("play")
            c.send_gui_value("speed", "0.25x")
            c.send_gui_value("time", 0.1)
            page.wait_shown(100)
            wall = [1000.0]  # [s] the player's clock, moved by the test alone
            monkeypatch.setattr(replay, "time", types.SimpleNamespace(
                perf_counter=lambda: wall[0], monotonic=time.monotonic, sleep=time.sleep))
            c.click_button(play)
            # (the player has taken the request: its play clock starts at 1000 s)
            wait_until(lambda: page.playing and page._request is None, what="play to start")
            for seconds in (1.0, 2.0):  # of wall time
                wall[0] = 1000.0 + seconds
                wait_until(lambda s=seconds: page.shown_tick >= 100 + 0.25 * s / pb.dt - 1,
                           what=f"{0.25 * seconds} s of record played")
                assert page.shown_tick - 100 == pytest.approx(0.25 * seconds / pb.dt, abs=1)
            c.click_button(play)  # pause
            wait_until(lambda: not page.playing, what="pause")
            monkeypatch.undo()  # the wall clock again
            time.sleep(0.2)
            paused_at = page.shown_tick
            time.sleep(0.3)
            assert page.shown_tick == paused_at
            # at 4x it plays to the end and stops there
            c.send_gui_value("speed", "4x")
            c.click_button(play)
            wait_until(lambda: page.shown_tick == pb.ticks - 1, what="the end")
            wait_until(lambda: not page.playing, what="a stop at the end")
            wait_until(lambda: c.gui_element(play)["props"]["label"] == "play",
                       what="the button to read play again")
        assert not page.errors, page.errors
    finally:
        page.stop()


# -- slow: the page's record button ------------------------------------------------------
@pytest.mark.slow
def test_page_recorder_writes_a_record_that_replays(tmp_path):
    import viser

    from hvfc_viewer.app.recorder import RECORD_LABEL, STOP_LABEL, Recorder
    from hvfc_viewer.sim.loop import Loop
    from hvfc_viewer.sim.realtime import RealtimeRunner

    loop = Loop.from_scenario(_scenario(), vision="render", log=False)
    runner = RealtimeRunner(loop, realtime=False)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    recorder = Recorder(server, runner, scenario_name="default", root=tmp_path / "records")
    runner.start()
    try:
        with ViserTestClient(server.get_port()) as c:
            wait_until(lambda: loop.plant.time > 0.2, what="the loop to run")
            button = c.gui_id(RECORD_LABEL)
            mark = c.mark()
            c.click_button(button)
            c.wait_for(lambda m: m["type"] == "GuiUpdateMessage" and m["uuid"] == button
                       and m["updates"].get("label") == STOP_LABEL, since=mark)
            try:
                wait_until(lambda: loop.recording, what="the loop to record")
            except TimeoutError as exc:  # say what the loop thread was doing
                pub = runner.latest()
                raise AssertionError(f"{exc}: loop thread alive {runner.alive()}, t = "
                                     f"{loop.plant.time:.3f} s, errors {runner.errors}, "
                                     f"paused {pub and pub.paused}") from exc
            t_start = loop.plant.time
            wait_until(lambda: loop.plant.time > t_start + 0.3, what="0.3 s recorded")
            runner.submit(lambda lp: lp.set_target_pixel(330.0, 250.0))
            # the plant's body poses, seen by a command at the start of a tick, are the
            # kinematics of the last tick's q (MuJoCo's step computes them before it
            # integrates): the row before the one about to be written
            seen = []
            runner.submit(lambda lp: seen.append((lp.log.n - 1, lp.plant.data.xpos.copy(),
                                                  lp.plant.data.xquat.copy())))
            wait_until(lambda: loop.plant.time > t_start + 0.5, what="0.5 s recorded")
            runner.reset()  # the record goes on through a reset
            wait_until(lambda: any(e["kind"] == "reset" for e in loop.events[-20:])
                       and 0.25 < loop.plant.time < t_start + 0.4, what="0.25 s after the reset")
            runner.submit(lambda lp: seen.append((lp.log.n - 1, lp.plant.data.xpos.copy(),
                                                  lp.plant.data.xquat.copy())))
            wait_until(lambda: len(seen) == 2, what="the second pose")
            mark = c.mark()
            c.click_button(button)
            note = c.wait_for(matching("NotificationShowMessage"), since=mark, timeout=30)
            folder = recorder.wait()
            assert folder is not None and folder.parent == tmp_path / "records"
            assert folder.name.endswith("-default")
            assert str(folder.resolve()) in note["props"]["body"]
            c.wait_for(lambda m: m["type"] == "GuiUpdateMessage" and m["uuid"] == button
                       and m["updates"].get("label") == RECORD_LABEL, since=mark)
        assert not loop.recording and loop.log is None and not recorder.errors
    finally:
        runner.stop()
        server.stop()
    rec = load_record(folder)
    assert rec.meta["source"] == "page" and rec.metrics is not None
    assert [e["kind"] for e in rec.events[:3]] == ["law", "gains", "start"]
    kinds = [e["kind"] for e in rec.events]
    assert "target" in kinds and "reset" in kinds
    t = rec.log["t"]
    # it starts at the tick the loop began it (sim time > 0), and time goes back once
    assert 0.2 < t[0] == rec.events[0]["t"] <= t_start
    assert np.count_nonzero(np.diff(t) < 0) == 1
    pb = Playback(rec)
    try:
        # the target event's tick: from there p_d is the clicked pixel
        i = kinds.index("target")
        tick = int(pb.event_ticks[i])
        assert tick > 0 and np.allclose(rec.log["p_d"][tick], [330.0, 250.0])
        assert not np.allclose(rec.log["p_d"][tick - 1], [330.0, 250.0])
        # the replay's body poses are the plant's, before and after the reset
        assert seen[0][0] < int(np.flatnonzero(np.diff(t) < 0)[0]) < seen[1][0]
        for tick, xpos, xquat in seen:
            poses = pb.body_poses(tick)
            assert np.abs(poses.pos - xpos).max() < 1e-12
            assert np.abs(poses.quat - xquat).max() < 1e-12
        # every frame, before and after the reset, found in the log and re-rendered
        assert np.all(pb.frame_ticks >= 0)
        errors = []
        for k in range(len(rec.frames)):
            det, logged = pb.detect_frame(k), pb.logged_detection(k)
            assert det.found == (logged is not None), k
            if det.found:
                errors.append(np.abs(det.pixel - logged).max())
        assert len(errors) > 10 and max(errors) < 0.1, max(errors)
    finally:
        pb.close()


@pytest.mark.slow
def test_hvfc_replay_serves_the_record_on_the_port_it_prints(headless):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "hvfc_viewer.cli", "replay",
                             str(headless[0]), "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        while "hvfc replay:" not in line:  # viser prints its own banner first
            line = proc.stdout.readline()
            assert line or proc.poll() is None, proc.stderr.read()
        assert f"{headless[0]} at http://127.0.0.1:{port}" in line
        with ViserTestClient(port) as c:
            assert c.gui_element("time")["props"]["max"] == pytest.approx(RUN_S - 0.001)
            assert "/robot/panda_link5" in c.scene_node_names()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
