"""hvfc export: the CSV's columns with their units, and the MP4 video (decoded with PyAV:
its frame count, size and pictures), both views, from the command line."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import require_extra

from hvfc_viewer.errors import ConfigError
from hvfc_viewer.sim.log import LOG_FIELDS, csv_header
from hvfc_viewer.study import export, video

RUN_S = 1.5  # [s] the record's simulated time


def hvfc(*args):
    return subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def record_dir(tmp_path_factory):
    from hvfc_viewer.sim.runner import run
    from hvfc_viewer.sim.scenario import load_scenario

    out = tmp_path_factory.mktemp("record")
    run(load_scenario("default"), vision="project", duration=RUN_S, out=out)
    return out


def test_every_log_field_has_a_unit_and_the_names_keep_log_csvs_order():
    assert set(export.LOG_UNITS) == set(LOG_FIELDS)
    with_units = export.csv_header_with_units()
    plain = csv_header()
    assert len(with_units) == len(plain) == sum(LOG_FIELDS.values())
    for name, unitless_name in zip(with_units, plain, strict=True):
        field = next(k for k in LOG_FIELDS if unitless_name == k
                     or unitless_name.rsplit("_", 1)[0] == k)
        assert name == f"{unitless_name}_{export.LOG_UNITS[field]}"
    assert with_units[:3] == ["t_s", "q_0_rad", "q_1_rad"]
    assert "F_e_2_N" in with_units and "dq_6_rad_s" in with_units and "V_J" in with_units


def test_the_units_are_documented_in_records_md():
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "records.md").read_text()
    for field, unit in export.LOG_UNITS.items():
        assert f"`{field}` | `{unit}`" in page, field


def test_mp4_target_view_and_speed_are_checked():
    with pytest.raises(ConfigError, match="must end in .mp4"):
        video.check_mp4_target("out.avi")
    with pytest.raises(ConfigError, match="--view: expected one of camera, 3d"):
        video.check_mp4_target("out.mp4", "top")
    for bad in (0.0, 100.0, float("nan"), True):
        with pytest.raises(ConfigError, match="--speed"):
            video.check_mp4_target("out.mp4", "camera", bad)
    assert video.frame_count(1.499, 1.0) == 45 and video.frame_count(1.499, 2.0) == 23
    assert video.frame_count(0.0, 1.0) == 1


@pytest.mark.slow
def test_csv_export_from_the_command_line_has_units_and_says_partial(record_dir, tmp_path):
    r = hvfc("export", record_dir, "--csv", tmp_path / "log.csv")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.splitlines()[-1])
    assert summary["partial"] is False and summary["csv"] == str(tmp_path / "log.csv")
    lines = (tmp_path / "log.csv").read_text().splitlines()
    assert lines[0] == ",".join(export.csv_header_with_units())
    assert len(lines) == 1 + int(round(RUN_S * 1000))
    t = np.loadtxt(tmp_path / "log.csv", delimiter=",", skiprows=1, usecols=0)
    assert t[0] == 0.0 and t[-1] == pytest.approx(RUN_S - 0.001)


@pytest.mark.slow
@pytest.mark.parametrize("view,speed", [("camera", 1.0), ("3d", 2.0)])
def test_mp4_decodes_with_its_frames_size_and_moving_pictures(record_dir, tmp_path, view,
                                                              speed):
    av = require_extra("av", "video")
    out = tmp_path / f"{view}.mp4"
    r = hvfc("export", record_dir, "--mp4", out, "--view", view, "--speed", speed)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.splitlines()[-1])["mp4"]
    duration = RUN_S - 0.001  # [s] record time of the last tick
    expected = int(np.floor(duration * video.VIDEO_FPS / speed)) + 1  # 45, 23
    assert summary["frames"] == expected
    assert not (tmp_path / f"{view}.mp4.tmp.mp4").exists()
    with av.open(str(out)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.average_rate == video.VIDEO_FPS
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == expected
    width, height = (640, 480)  # the default camera's; the 3d view's VIEW_3D_SIZE
    assert frames[0].shape == (height, width, 3)
    first, last = frames[0].astype(int), frames[-1].astype(int)
    assert np.abs(first - last).mean() > 1.0  # the arm moved, the caption's time changed
    assert last.mean() > 20.0  # a picture, not a black frame


@pytest.mark.slow
def test_mp4_camera_view_shows_the_target_cross(record_dir, tmp_path):
    """The first camera frame's marks: the target's yellow cross at p_d."""
    require_extra("av", "video")
    from hvfc_viewer.sim.record import load_record
    from hvfc_viewer.study.playback import Playback

    rec = load_record(record_dir)
    pb = Playback(rec)
    try:
        view = video.CameraView(pb)
        tick = pb.tick_at(0.5)
        image = view.render(tick)
        u, v = (int(round(c)) for c in rec.log["p_d"][tick])
        patch = image[v - 6: v + 7, u - 6: u + 7].reshape(-1, 3).astype(int)
        yellow = (patch[:, 0] > 200) & (patch[:, 1] > 180) & (patch[:, 2] < 90)
        assert yellow.sum() >= 10
    finally:
        pb.close()
