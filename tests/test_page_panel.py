"""The page's panel, headless: the help, the pause/resume toggle, the SAFE STOP banner and
its notification, the refusals while paused or stopped, the log-scale gains and restore
defaults, the record's download and the screenshot (a websocket client speaking viser's
protocol drives the server, as in test_app.py)."""

import io
import math
import time
import zipfile

import cv2
import numpy as np
import pytest
import test_app
from conftest import scaled, wait_until
from test_app import connected, notifications, sim_time
from viser_client import matching

from hvfc_viewer.app.gain_controls import LOG_GAINS, nicest, readable
from hvfc_viewer.app.help import LAW_LINES, PAPER
from hvfc_viewer.app.hints import CLICK_TEXT, WAITING_TEXT
from hvfc_viewer.app.labels import (
    CLOSE_HELP_LABEL,
    HELP_LABEL,
    PAUSE_LABEL,
    RESET_LABEL,
    RESTORE_DEFAULTS_LABEL,
    RESUME_LABEL,
)
from hvfc_viewer.app.recorder import DOWNLOAD_LABEL, RECORD_LABEL
from hvfc_viewer.app.screenshot import SCREENSHOT_LABEL
from hvfc_viewer.rig.robot import JOINT_SPEED_LIMITS

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection:UserWarning")
app, client = test_app.app, test_app.client  # the page and a browser, as test_app's

TARGET = (300.0, 280.0)  # [px] a pixel the tool reaches from the default start


def label_of(client, handle) -> str:
    return client.gui_element(handle._impl.uuid)["props"]["label"]


def downloads(client, since=0) -> dict[str, bytes]:
    """filename -> content of each file download received since `since`."""
    starts = {m["transfer_uuid"]: m for m in
              client.messages("FileTransferStartDownload", since=since)}
    parts: dict[str, dict[int, bytes]] = {}
    for m in client.messages("FileTransferPart", since=since):
        parts.setdefault(m["transfer_uuid"], {})[m["part_index"]] = m["content"]
    return {s["filename"]: b"".join(parts[u][k] for k in range(s["part_count"]))
            for u, s in starts.items()
            if len(parts.get(u, {})) == s["part_count"]}


def safe_stop(app):
    """A fault: joint 4 at twice its speed limit (the safety layer stops the arm)."""
    def overspeed(loop):
        loop.plant.data.qvel[3] = 2.0 * JOINT_SPEED_LIMITS[3]

    app.runner.submit(overspeed)
    wait_until(lambda: app.runner.latest().snapshot.stopped, what="the safe stop")


def reset_and_wait(app, client):
    t0 = sim_time(app)
    client.click_button(RESET_LABEL)
    wait_until(lambda: not app.loop.stopped and 0.0 <= sim_time(app) < t0,
               what="the reset")


def test_help_opens_a_modal_with_each_law_and_closes(app, client):
    mark = client.mark()
    client.click_button(HELP_LABEL)
    modal = client.wait_for("GuiModalMessage", since=mark, timeout=scaled(5.0))
    text = client.wait_for(lambda m: m["type"] == "GuiMarkdownMessage"
                           and m["container_uuid"] == modal["uuid"], since=mark,
                           timeout=scaled(5.0))["props"]["_markdown"]
    for law, line in LAW_LINES.items():
        assert f"**{law}**: {line}" in text
    assert PAPER in text and "p_d" in text and "zeta" in text and "nullspace" in text
    for key in ("**Space**", "**R**", "**C**", "**H**", "**Esc**"):
        assert key in text
    client.click_button(HELP_LABEL)  # a second press keeps the one modal
    time.sleep(0.2)
    assert len(client.messages("GuiModalMessage", since=mark)) == 1
    client.click_button(CLOSE_HELP_LABEL)
    client.wait_for(matching("GuiCloseModalMessage", uuid=modal["uuid"]), since=mark,
                    timeout=scaled(5.0))
    assert not app.controls.help.is_open(next(iter(app.server.get_clients())))


def test_the_pause_toggle_says_what_it_does_and_pauses_and_resumes(app, client):
    toggle = app.controls.pause
    assert label_of(client, toggle) == PAUSE_LABEL
    client.click_button(PAUSE_LABEL)
    wait_until(lambda: app.runner.latest().paused, what="pause")
    wait_until(lambda: label_of(client, toggle) == RESUME_LABEL, what="the label: resume")
    t0 = sim_time(app)
    time.sleep(0.3)
    assert sim_time(app) == pytest.approx(t0, abs=0.002)
    assert "**paused**" in app.controls.status.content or wait_until(
        lambda: "**paused**" in app.controls.status.content, what="the status")
    client.click_button(RESUME_LABEL)
    wait_until(lambda: sim_time(app) > t0 + 0.1, what="resume")
    wait_until(lambda: label_of(client, toggle) == PAUSE_LABEL, what="the label: pause")
    app.runner.set_paused(True)  # paused elsewhere: the label follows
    try:
        wait_until(lambda: label_of(client, toggle) == RESUME_LABEL, what="the label")
    finally:
        app.runner.set_paused(False)
    wait_until(lambda: label_of(client, toggle) == PAUSE_LABEL, what="the label back")


def test_a_click_and_a_drag_while_paused_are_refused_with_the_reason(app):
    with connected(app) as (c, view):
        before = app.loop.p_d_fixed.copy()
        c.click_button(PAUSE_LABEL)
        wait_until(lambda: app.runner.paused, what="pause")
        try:
            mark, n = c.mark(), len(app.refused)
            c.click_scene(*view.panel.ray_through_pixel(*TARGET))
            wait_until(lambda: notifications(c, mark), what="the refusal")
            said = notifications(c, mark)[0]
            assert "paused" in said and RESUME_LABEL in said and app.refused[n] == said
            time.sleep(1.1)  # (the funnel tells a browser at most once per NOTIFY_PERIOD)
            mark = c.mark()
            grab = app.runner.latest().grab_point
            c.drag_transform_controls("/gizmo", [grab + [0.0, 0.05, 0.0]] * 3, release=False)
            wait_until(lambda: notifications(c, mark), what="the drag's refusal")
            assert notifications(c, mark)[0].startswith("gizmo: the run is paused")
            assert len(notifications(c, mark)) == 1  # once per drag
            c.release_transform_controls("/gizmo")
            assert np.linalg.norm(app.runner.latest().spring_force) == 0.0
            np.testing.assert_array_equal(app.loop.p_d_fixed, before)
        finally:
            app.runner.set_paused(False)


def test_a_safe_stop_shows_a_banner_tells_every_browser_once_and_refuses_clicks(app):
    with connected(app) as (a, view_a), connected(app) as (b, _view_b):
        marks = a.mark(), b.mark()
        before = app.loop.p_d_fixed.copy()
        safe_stop(app)
        reason = app.runner.latest().snapshot.safety_reason
        wait_until(lambda: app.controls.banner.visible, what="the banner")
        banner = app.controls.banner.content
        assert "SAFE STOP" in banner and reason in banner and "reset" in banner
        for c, mark in zip((a, b), marks, strict=True):
            c.wait_for(lambda m: m["type"] == "NotificationShowMessage"
                       and m["props"]["title"] == "SAFE STOP", since=mark,
                       timeout=scaled(5.0))
        time.sleep(1.0)  # five refreshes of the status later: still one each
        for c, mark in zip((a, b), marks, strict=True):
            titles = [m["props"]["title"] for m in c.messages("NotificationShowMessage",
                                                               since=mark)]
            assert titles.count("SAFE STOP") == 1, titles
            said = [m["props"]["body"] for m in c.messages("NotificationShowMessage",
                                                            since=mark)
                    if m["props"]["title"] == "SAFE STOP"][0]
            assert reason in said and "reset" in said
        mark = a.mark()
        a.click_scene(*view_a.panel.ray_through_pixel(*TARGET))
        wait_until(lambda: [n for n in notifications(a, mark) if "SAFE STOP" in n],
                   what="the click's refusal")
        said = [n for n in notifications(a, mark) if "SAFE STOP" in n][0]
        assert reason in said and "reset clears it" in said
        np.testing.assert_array_equal(app.loop.p_d_fixed, before)
        reset_and_wait(app, a)
        wait_until(lambda: not app.controls.banner.visible, what="the banner gone")


@pytest.mark.parametrize("name, value", [("K_s", 1.2e-4), ("K_v", 20.0), ("K_I", 34.0),
                                         ("k_f", 0.7)])
def test_log_sliders_set_their_gain_exactly_and_refuse_out_of_range(app, client, name,
                                                                    value):
    assert name in LOG_GAINS
    slider = app.controls.sliders[name]
    lo, hi = slider._impl.props.min, slider._impl.props.max
    try:
        for sent in (math.log10(value), round(math.log10(value), 2)):  # exact, the grid's
            client.send_gui_value(name, sent)
            wait_until(lambda: abs(float(np.atleast_1d(getattr(app.loop.gains, name))[0])
                                   / value - 1.0) < 1e-6, what=f"{name} = {value}")
        wait_until(lambda: f"{name} **{readable(value)}**" in app.controls.gains.values.content,
                   what="the values line")
        before, n = app.loop.gains, len(app.refused)
        client.send_gui_value(name, hi + 1.0)
        wait_until(lambda: len(app.refused) > n, what="the refusal")
        assert app.refused[-1].startswith(f"{name}: ") and "outside its range" in \
            app.refused[-1]
        client.send_gui_value(name, lo - 1.0)
        wait_until(lambda: len(app.refused) > n + 1, what="the refusal")
        time.sleep(0.1)
        assert app.loop.gains.as_dict() == before.as_dict()
    finally:
        client.click_button(RESTORE_DEFAULTS_LABEL)
        wait_until(lambda: app.loop.gains.as_dict() == app.scenario.gains.as_dict(),
                   what="the defaults")


def test_a_log_slider_lands_on_the_nicest_number_of_its_step():
    assert nicest(-3.92) == 1.2e-4 and nicest(1.53) == 34.0 and nicest(-0.15) == 0.7
    assert nicest(1.0) == 10.0 and nicest(1.30) == 20.0 and nicest(0.04) == 1.1
    assert nicest(-2.70) == 2e-3 and nicest(0.30) == 2.0
    assert readable(1.2e-4) == "1.2e-4" and readable(34.0) == "34" and readable(0.5) == "0.5"


@pytest.mark.slow
def test_restore_defaults_after_extreme_gains_then_a_click_reaches_its_target(app, client):
    sc = app.scenario
    client.send_gui_value("law", "pvfc")
    client.send_gui_value("K_s", -2.70)  # (its top: 2e-3)
    client.send_gui_value("K_v", 0.0)
    client.send_gui_value("K_I", 0.0)
    client.send_gui_value("f_d [N]", 30.0)
    wait_until(lambda: app.loop.f_d == 30.0 and app.loop.gains.K_s[0] == 2e-3
               and app.loop.gains.K_v[0] == 1.0 and app.loop.law_name == "pvfc",
               what="the extreme gains")
    client.click_button(RESTORE_DEFAULTS_LABEL)
    wait_until(lambda: app.loop.gains.as_dict() == sc.gains.as_dict()
               and app.loop.f_d == sc.force.f_d and app.loop.law_name == sc.law,
               what="the scenario's gains, f_d and law")
    time.sleep(0.3)  # the sliders' own callbacks have run: the gains stay exact
    assert app.loop.gains.as_dict() == sc.gains.as_dict()
    assert client.gui_element("K_s")["value"] == -3.92  # (its grid: the gain stays exact)
    assert client.gui_element("law")["value"] == sc.law
    assert client.gui_element("target")["value"] == "click"
    if app.loop.stopped:  # (the extreme gains may have stopped it before the restore)
        reset_and_wait(app, client)
    with connected(app) as (c, view):
        c.click_scene(*view.panel.ray_through_pixel(*TARGET))
        wait_until(lambda: np.abs(app.loop.p_d_fixed - TARGET).max() < 1e-6, what="p_d")
        stops = []

        def reached():
            s = app.runner.latest().snapshot
            stops.append(s.stopped)
            return np.linalg.norm(s.p_true - np.asarray(TARGET)) < 1.0

        wait_until(reached, timeout=30.0, what="the tip at the target (< 1 px)")
        assert not any(stops) and not app.loop.stopped


def test_the_last_record_downloads_as_a_zip_of_its_folder(app, client):
    assert client.gui_element(DOWNLOAD_LABEL)["props"]["disabled"]
    client.click_button(RECORD_LABEL)
    wait_until(lambda: (log := app.loop.log) is not None and log.n >= 300,
               what="0.3 s recorded")
    client.click_button(app.recorder.button._impl.uuid)
    wait_until(lambda: app.recorder.saved, what="the record saved", timeout=30)
    folder = app.recorder.wait()
    wait_until(lambda: not client.gui_element(DOWNLOAD_LABEL)["props"]["disabled"],
               what="the download button enabled")
    mark = client.mark()
    client.click_button(DOWNLOAD_LABEL)
    got = wait_until(lambda: downloads(client, mark), what="the download")
    assert list(got) == [f"{folder.name}.zip"]
    with zipfile.ZipFile(io.BytesIO(got[f"{folder.name}.zip"])) as archive:
        names = set(archive.namelist())
        events = archive.read(f"{folder.name}/events.json")
    files = {f"{folder.name}/{p.relative_to(folder).as_posix()}"
             for p in folder.rglob("*") if p.is_file()}
    assert names == files and len(files) >= 3
    assert events == (folder / "events.json").read_bytes()
    assert f"{folder.name}/log.npz" in names


def test_the_screenshot_is_a_png_of_the_cameras_size(app, client):
    mark = client.mark()
    client.click_button(SCREENSHOT_LABEL)
    got = wait_until(lambda: downloads(client, mark), what="the screenshot",
                     timeout=scaled(15.0))
    (name, data), = got.items()
    assert name.startswith("hvfc-camera-") and name.endswith(".png")
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (app.loop.camera.height, app.loop.camera.width, 3)
    assert image.std() > 10.0  # a picture, not a blank


def test_the_first_visit_hint_waits_for_the_camera_then_for_a_click(app):
    with connected(app) as (c, view):
        cid = view.client.client_id
        hint = wait_until(lambda: c.find_gui(
            lambda m: m["type"] == "GuiMarkdownMessage"
            and m["props"]["_markdown"] in (WAITING_TEXT, CLICK_TEXT)), what="the hint")
        wait_until(lambda: app.hints.text(cid) == CLICK_TEXT, what="the click hint")
        c.click_scene(*view.panel.ray_through_pixel(*TARGET))
        wait_until(lambda: app.hints.text(cid) is None, what="the hint gone")
        c.wait_for(matching("GuiRemoveMessage", uuid=hint["uuid"]), timeout=scaled(5.0))


def test_the_ellipse_refusal_names_the_target_once(app):
    from hvfc_viewer.app.controls import page_ellipse

    reason = app.controls.ellipse_admission(page_ellipse(app.loop, (20.0, 20.0)))
    assert reason.startswith("target: the ellipse leaves the admissible set")
    assert reason.count("ellipse") == 1
