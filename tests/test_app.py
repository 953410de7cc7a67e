"""The web app, headless: a websocket client speaking viser's protocol drives the server."""

import contextlib
import gc
import gzip
import math
import os
import socket
import threading
import time
import urllib.request

import cv2
import numpy as np
import pytest
import viser
import viser.transforms as vtf
from conftest import scaled, wait_until
from viser_client import ViserTestClient, free_port, matching

from hvfc_viewer.app.camera_picture import ACK_LABEL, CLICK_LABEL, PICTURE_LABEL
from hvfc_viewer.app.camera_view import Letterbox
from hvfc_viewer.app.page import IMAGE_NODE, App
from hvfc_viewer.app.picture_overlays import CROSS_RGB, RING_RGB, TIP_RGB, TRAIL_RGB, ZETA_RGB
from hvfc_viewer.app.scene_nodes import FORCE_RGB, PUSH_RGB
from hvfc_viewer.app.software_gl import HEAD_JS, HEAD_MARK, client_root, viser_server
from hvfc_viewer.app.views import CAMERA_VIEW_LABEL, ORBIT_VIEW_LABEL, PIP_SIZES
from hvfc_viewer.rig.robot import JOINT_SPEED_LIMITS

MARK_COLOURS = {"zeta": ZETA_RGB, "tip": TIP_RGB, "ring": RING_RGB, "cross": CROSS_RGB,
                "trail": TRAIL_RGB, "force": FORCE_RGB, "push": PUSH_RGB}


def nearest_mark(rgb) -> str:
    """The mark whose colour is nearest `rgb` (an RGB pixel)."""
    rgb = np.asarray(rgb, float)
    return min(MARK_COLOURS, key=lambda k: np.linalg.norm(rgb - MARK_COLOURS[k]))


# a browser that leaves while its stream sends: viser drops the message and warns
pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection:UserWarning")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    a = App(port=free_port(), records_root=tmp_path_factory.mktemp("records")).start()
    yield a
    a.stop()


@contextlib.contextmanager
def connected(app, **kwargs):
    """A test client and the server's view of it (its `ClientView`)."""
    before = {v.client.client_id for v in app.views.all()}
    with ViserTestClient(app.port, **kwargs) as c:
        view = wait_until(lambda: next((v for v in app.views.all()
                                        if v.client.client_id not in before), None),
                          what="the client's view")
        c.scene_node(IMAGE_NODE, timeout=scaled(10.0))  # its own picture-in-picture panel
        yield c, view


@pytest.fixture()
def client(app):
    with connected(app) as (c, _view):
        yield c


@pytest.fixture()
def client_view(app):
    with connected(app) as pair:
        yield pair


def notifications(client, since=0):
    return [m["props"]["body"] for m in client.messages("NotificationShowMessage", since=since)]


def sim_time(app):
    pub = app.runner.latest()
    return -1.0 if pub is None else pub.snapshot.t


def test_scene_and_camera_image_arrive_and_keep_updating(app, client):
    names = client.scene_node_names()
    assert IMAGE_NODE in names
    assert {"/robot/panda_link5", "/robot/panda_hand", "/surface", "/eth_camera", "/gizmo",
            "/force", "/line_of_sight", "/target", "/tool_tip"} <= names
    assert sum(n.startswith("/robot/panda_link5/") for n in names) >= 1  # link meshes
    mark = client.mark()
    msgs = []
    for _ in range(5):
        m = client.wait_for(lambda m: m["type"] == "SceneNodeUpdateMessage"
                            and m["name"] == IMAGE_NODE and "_data" in m["updates"],
                            since=mark, timeout=scaled(5.0))
        msgs.append(m)
        mark = client.mark()
    img = cv2.imdecode(np.frombuffer(msgs[-1]["updates"]["_data"], np.uint8), cv2.IMREAD_COLOR)
    # sent at the size the picture-in-picture panel is drawn: a share of the canvas height
    h = math.ceil(PIP_SIZES["small"] * 480)
    assert img.shape == (h, round(h * 640 / 480), 3)
    assert msgs[0]["updates"]["_data"] != msgs[-1]["updates"]["_data"]  # a live stream
    # robot poses stream too
    mark = client.mark()
    client.wait_for(matching("SetPositionMessage", name="/robot/panda_link5"), since=mark,
                    timeout=scaled(5.0))


def test_the_page_runs_its_head_script_before_viser_and_viser_is_left_as_it_was(app):
    """The served page is viser's client with HEAD_JS first in its <head> (before viser's
    own script), plain or gzipped; the server class viser builds with is its own again."""
    for encoding in ("identity", "gzip"):
        request = urllib.request.Request(f"http://127.0.0.1:{app.port}/?fixedDpr=1",
                                         headers={"Accept-Encoding": encoding})
        with urllib.request.urlopen(request, timeout=scaled(10.0)) as response:
            body = response.read()
            assert response.headers.get("Content-Encoding") == encoding
        html = (gzip.decompress(body) if encoding == "gzip" else body).decode("utf-8")
        ours = html.index(f"<script {HEAD_MARK}>")
        assert html.index("<script", ours + 1) > ours + len(HEAD_JS)  # viser's comes after
        assert html.index("<head>") < ours < html.index("</head>")
        assert HEAD_JS in html
    root = client_root()  # the process's own folder, the same for every server it builds
    assert root == client_root() and (root / "index.html").read_text(encoding="utf-8") == html
    if hasattr(os, "getuid"):
        assert root.stat().st_uid == os.getuid() and root.stat().st_mode & 0o077 == 0
    stock = viser.infra.WebsockServer
    assert stock.__module__.startswith("viser.") and stock.__name__ == "WebsockServer"
    assert type(app.server._websock_server).__mro__[1] is stock  # ours, a subclass of it


def test_servers_built_at_once_all_serve_the_head_script_and_viser_keeps_its_class():
    stock = viser.infra.WebsockServer
    servers, errors = [], []

    def build():
        try:
            servers.append(viser_server("127.0.0.1", free_port()))
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=build) for _ in range(3)]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=scaled(60.0))
        assert not errors and len(servers) == 3
        assert viser.infra.WebsockServer is stock
        for server in servers:
            with urllib.request.urlopen(f"http://127.0.0.1:{server.get_port()}/",
                                        timeout=scaled(10.0)) as response:
                assert f"<script {HEAD_MARK}>".encode() in response.read()
    finally:
        for server in servers:
            server.stop()


def test_click_on_image_sets_the_target_pixel(app, client_view):
    client, view = client_view
    u, v = 347.0, 268.0
    o, d = view.panel.ray_through_pixel(u, v)
    client.click_scene(o, d)
    wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 0.5,
               what="p_d to follow the click")
    assert np.abs(app.loop.p_d_fixed - [u, v]).max() < 1e-6
    assert app.loop.ellipse is None


def test_click_on_the_surface_targets_its_projection(app, client_view):
    client, view = client_view
    surf = app.scenario.scene.surface
    R, n = surf.rotation, surf.normal
    point = np.array(surf.point) + R @ [0.08, -0.05, 0.0]  # on the top face
    origin = point + 0.8 * n + 0.3 * R[:, 0]  # from above, at a slant
    client.click_scene(origin, point - origin)
    expected = app.loop.camera.project(point)[:2]
    wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - expected) < 1e-6,
               what="p_d at the clicked point's projection")
    assert app.loop.ellipse is None


def test_a_click_on_the_arm_in_front_of_the_surface_is_refused(app, client_view):
    """A ray through the hand meets the surface behind it: the click lands on the robot,
    not on the surface (the ray cast against the arm's collision geometry, posed at the
    latest published q), and the target stays; the same surface point seen past the arm
    is taken."""
    client, _view = client_view
    surf = app.scenario.scene.surface
    R, n = surf.rotation, surf.normal
    pub = wait_until(app.runner.latest, what="a published state")
    hand = pub.body_pos[app.loop.plant.model.body("panda_hand").id]
    point = np.array(surf.point) + R @ [0.10, 0.10, 0.0]  # on the top face
    origin = point + 1.5 * (hand - point)  # beyond the hand: the ray passes through it
    before = app.loop.p_d_fixed.copy()
    n_refused, mark = len(app.refused), client.mark()
    client.click_scene(origin, point - origin)
    wait_until(lambda: len(app.refused) > n_refused, what="the refusal")
    assert "lands on the robot" in app.refused[-1]
    client.wait_for(lambda m: m["type"] == "NotificationShowMessage"
                    and "lands on the robot" in m["props"]["body"], since=mark,
                 timeout=scaled(10.0))
    np.testing.assert_array_equal(app.loop.p_d_fixed, before)
    clear = point + 0.8 * n + 0.3 * R[:, 0]  # from above, at a slant, past the arm
    client.click_scene(clear, point - clear)
    expected = app.loop.camera.project(point)[:2]
    wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - expected) < 1e-6,
               what="p_d at the point's projection")


def test_clicks_off_image_and_surface_are_refused_to_that_client_only(app):
    with connected(app) as (a, view_a), connected(app) as (b, _view_b):
        before = app.loop.p_d_fixed.copy()
        n_refused = len(app.refused)
        marks = a.mark(), b.mark()
        surf = app.scenario.scene.surface
        o, d = view_a.panel.ray_through_pixel(320, 240)
        a.click_scene(o, -d)  # pointing away from the panel and the surface
        p = np.array(surf.point)
        a.click_scene(p + surf.normal + 5.0 * surf.rotation[:, 0], -surf.normal)  # beside it
        a.click_scene(p - surf.normal, surf.normal)  # at its underside
        wait_until(lambda: len(notifications(a, marks[0])) >= 3, what="three notifications")
        said = notifications(a, marks[0])
        assert said == app.refused[n_refused:n_refused + 3]
        assert "not on the surface" in said[1] and "top face" in said[2]
        time.sleep(0.3)
        assert notifications(b, marks[1]) == []  # the other browser is not told
        t0 = sim_time(app)
        wait_until(lambda: sim_time(app) > t0 + 0.2, what="the loop to keep running")
        np.testing.assert_array_equal(app.loop.p_d_fixed, before)


@pytest.mark.parametrize("u, v, why", [(float("nan"), 3.0, "finite"),
                                        (640.5, 10.0, "outside"), (-2.0, 10.0, "outside")])
def test_request_target_refuses_bad_pixels(app, u, v, why):
    before = app.loop.p_d_fixed.copy()
    assert not app.controls.request_target(u, v)
    assert why in app.refused[-1]
    time.sleep(0.05)
    np.testing.assert_array_equal(app.loop.p_d_fixed, before)


def test_target_admission_is_asked_and_its_refusal_told(app, client_view):
    client, view = client_view
    asked = []

    def admission(u, v):
        asked.append((u, v))
        return "not reachable" if u > 400 else None

    real = app.controls.admission
    app.controls.admission = admission
    try:
        mark = client.mark()
        client.click_scene(*view.panel.ray_through_pixel(500.0, 200.0))
        wait_until(lambda: notifications(client, mark), what="the refusal")
        assert "not reachable" in notifications(client, mark)[0]
        client.click_scene(*view.panel.ray_through_pixel(300.0, 200.0))
        wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - [300, 200]) < 1e-6,
                   what="the admitted target")
        assert [round(u) for u, _ in asked] == [500, 300]
    finally:
        app.controls.admission = real


def camera_messages(client, since):
    return [m for m in client.messages(since=since) if m["type"].startswith("SetCamera")]


def last_camera(client, since):
    """The camera pose the server last set on `client` (position, look_at, up, fov)."""
    fields = {"SetCameraPositionMessage": ("position", "position"),
              "SetCameraLookAtMessage": ("look_at", "look_at"),
              "SetCameraUpDirectionMessage": ("up_direction", "position"),  # viser's name
              "SetCameraFovMessage": ("fov", "fov")}
    out = {}
    for m in camera_messages(client, since):
        if m["type"] in fields:
            key, field = fields[m["type"]]
            out[key] = np.array(m[field], float)
    return out


def pictures(client, since):
    """The camera view's pictures sent to `client` (decoded, RGB), oldest first."""
    uuid = client.gui_id(PICTURE_LABEL)
    return [cv2.cvtColor(cv2.imdecode(np.frombuffer(m["updates"]["_data"], np.uint8),
                                      cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            for m in client.messages("GuiUpdateMessage", since=since)
            if m["uuid"] == uuid and "_data" in m["updates"]]


def scripts(client, since):
    return [m["source"] for m in client.messages("RunJavascriptMessage", since=since)]


def test_camera_view_and_3d_view_switch_per_client(app):
    wide = dict(image_width=1280, image_height=800, position=(1.0, -2.0, 1.5),
                look_at=(0.2, 0.1, 0.4), up_direction=(0.0, 0.0, 1.0),
                wxyz=(1.0, 0.0, 0.0, 0.0))
    # the tip at rest on its target (it barely moves between a frame and the reading below)
    wait_until(lambda: (p := app.runner.latest()) is not None and p.snapshot.in_contact
               and np.linalg.norm(p.snapshot.p_true - p.snapshot.p_d) < 1.0, 30,
               what="the tip at rest on its target")
    with connected(app, camera=wide) as (a, view_a), connected(app) as (b, view_b):
        marks = a.mark(), b.mark()
        a.click_button(CAMERA_VIEW_LABEL)
        wait_until(lambda: view_a.mode == "camera" and pictures(a, marks[0]),
                   what="a's camera view")
        assert view_a.wanted() == (True, 1)  # the full frame and its depth image
        assert view_b.wanted() == (False, 2)
        assert any(".enter()" in js for js in scripts(a, marks[0]))  # the page's picture
        cam = app.loop.camera
        got = last_camera(a, marks[0])
        np.testing.assert_allclose(got["position"], cam.position, atol=1e-9)
        forward = got["look_at"] - got["position"]
        np.testing.assert_allclose(forward / np.linalg.norm(forward), cam.cRb[2], atol=1e-9)
        np.testing.assert_allclose(got["up_direction"], -cam.cRb[1], atol=1e-9)
        box = Letterbox.fit(640, 480, 1280 / 800)
        assert (box.padded_W, box.padded_H) == (768, 480)
        assert got["fov"] == pytest.approx(math.radians(45.0))  # pads sideways: camera's fovy
        # the picture: the camera image (the page letterboxes it), with the 3D scene's
        # overlays drawn in: zeta, seen end-on, a blue dot on the tip's pixel. The dot is
        # 3 screen px in radius (1.8 image px here) and JPEG's halved chroma pales it: the
        # tip's pixel is nearer zeta's colour than any other mark's
        picture = pictures(a, marks[0])[-1]
        assert picture.shape == (480, 640, 3)
        u, v = np.round(cam.pixel(app.runner.latest().snapshot.x)).astype(int)
        assert nearest_mark(picture[v, u]) == "zeta", picture[v, u]
        wait_until(lambda: app.runner.latest().depth is not None, 5.0,
                   "a frame with its depth (the overlays' occlusion)")
        assert view_b.mode == "orbit"
        assert camera_messages(b, marks[1]) == []  # b's view is untouched
        assert pictures(b, marks[1]) == []
        assert not any(".enter()" in js for js in scripts(b, marks[1]))
        # a click on the picture (the page sends its pixel) sets p_d there; one on the
        # letterbox is refused, and only a is told
        u, v = 273.0, 397.0  # towards a corner of the admitted region
        a.send_gui_value(CLICK_LABEL, (u, v, 1.0))
        wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 1e-6,
                   what="p_d at the clicked pixel")
        mark, mark_b = a.mark(), b.mark()
        a.send_gui_value(CLICK_LABEL, (-3.0, 200.0, 2.0))
        wait_until(lambda: notifications(a, mark), what="the letterbox refusal")
        assert "letterbox" in notifications(a, mark)[0]
        assert notifications(b, mark_b) == []
        a.send_gui_value(CLICK_LABEL, (-3.0, 200.0, 2.0))  # no new click: nothing
        # a scene click in the camera view lands on the same pixel through the letterbox
        u, v = 301.0, 352.0
        x, y = box.screen_from_pixel(u, v)
        a.click_scene((0, 0, 0), (0, 0, 1), screen_pos=(x, y))
        wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 1e-6,
                   what="p_d at the clicked pixel")
        # the page says when it has shown a picture: the next one follows at once
        n = view_a.images_sent
        a.send_gui_value(ACK_LABEL, 1)
        wait_until(lambda: view_a.images_sent > n, 2.0, "the next picture, on its answer")
        # the user drags the view away: the camera view puts it back
        mark = a.mark()
        a.send_camera(**{**wide, "position": (2.0, 0.0, 2.0)})
        wait_until(lambda: "position" in last_camera(a, mark), what="the camera put back")
        np.testing.assert_allclose(last_camera(a, mark)["position"], cam.position, atol=1e-9)
        a.send_camera(**{**wide, "position": tuple(cam.position),
                         "look_at": tuple(cam.position + cam.cRb[2]),
                         "up_direction": tuple(-cam.cRb[1]), "fov": math.radians(45.0)})
        mark = a.mark()
        a.click_scene((0, 0, 0), (0, 0, 1), screen_pos=(0.02, 0.5))
        wait_until(lambda: notifications(a, mark), what="the letterbox refusal")
        assert "letterbox" in notifications(a, mark)[0]
        # back: a's previous orbit view, b still untouched
        mark = a.mark()
        a.click_button(ORBIT_VIEW_LABEL)
        wait_until(lambda: view_a.mode == "orbit" and camera_messages(a, mark))
        wait_until(lambda: "up_direction" in last_camera(a, mark))
        got = last_camera(a, mark)
        np.testing.assert_allclose(got["position"], wide["position"])
        np.testing.assert_allclose(got["look_at"], wide["look_at"])
        np.testing.assert_allclose(got["up_direction"], wide["up_direction"])
        assert any(".leave()" in js for js in scripts(a, mark))
        sent = len(pictures(a, mark))
        time.sleep(0.5)
        assert len(pictures(a, mark)) == sent  # no picture after the camera view
        assert camera_messages(b, marks[1]) == []


def test_picture_in_picture_follows_the_viewer_and_can_be_hidden(app, client_view):
    client, view = client_view
    mark = client.mark()
    client.send_camera(position=(2.0, 1.0, 1.2), look_at=(0.3, 0.1, 0.4),
                       wxyz=(0.5, -0.5, 0.5, 0.5))
    wait_until(lambda: np.allclose(view.client.camera.position, (2.0, 1.0, 1.2)))
    node = wait_until(lambda: (n := client.scene_node(IMAGE_NODE)) and np.allclose(
        n.get("position"), view.panel.center) and n, what="the panel to move along")
    # it faces the viewer, PIP_DISTANCE ahead, at its share of the view's height
    R = view.panel.R
    np.testing.assert_allclose(R, vtf.SO3(np.array((0.5, -0.5, 0.5, 0.5))).as_matrix(),
                               atol=1e-12)
    ahead = (np.array(node["position"]) - np.array((2.0, 1.0, 1.2))) @ R[:, 2]
    assert ahead == pytest.approx(0.05)
    fov = view.client.camera.fov
    share = view.panel.render_height / (2 * ahead * math.tan(fov / 2))
    assert share == pytest.approx(PIP_SIZES["small"])
    o, d = view.panel.ray_through_pixel(290.0, 215.0)
    client.click_scene(o, d)
    wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - [290, 215]) < 1e-6)
    client.send_gui_value("camera image", "large")
    wait_until(lambda: view.panel.render_height / (2 * ahead * math.tan(fov / 2))
               == pytest.approx(PIP_SIZES["large"]), what="the large panel")
    client.send_gui_value("camera image", "hidden")
    wait_until(lambda: client.scene_node(IMAGE_NODE).get("visible") is False,
               what="the panel hidden")
    n_refused = len(app.refused)
    client.click_scene(*view.panel.ray_through_pixel(290.0, 215.0))  # not there any more
    wait_until(lambda: len(app.refused) > n_refused, what="the click to miss")
    assert client.messages(since=mark)


def test_the_loop_renders_each_frame_at_the_size_the_browsers_draw_it(app, client_view):
    """A panel drawn no taller than half the camera's height gets a frame at half its
    resolution (the loop's thread renders it in about 0.6 of the time); a larger panel,
    the full frame; a hidden panel, none: the loop renders no frame nobody shows."""
    client, view = client_view
    wait_until(lambda: len(app.views.all()) == 1, what="the other browsers gone")
    assert view.client.camera.image_height == 480  # the small panel: 173 px tall
    assert view.wanted() == (False, 2)
    pub = wait_until(lambda: (p := app.runner.latest()).image_scale == 2 and p,
                     what="a frame at half resolution")
    assert pub.image.shape == (240, 320, 3)
    mark = client.mark()
    m = client.wait_for(lambda m: m["type"] == "SceneNodeUpdateMessage"
                        and m["name"] == IMAGE_NODE and "_data" in m["updates"],
                        since=mark, timeout=5.0)
    img = cv2.imdecode(np.frombuffer(m["updates"]["_data"], np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (173, 231, 3)  # sent at the size it is drawn, from 240 rows
    client.send_gui_value("camera image", "large")  # 346 px tall: the full frame
    wait_until(lambda: view.wanted() == (False, 1), what="the large panel")
    pub = wait_until(lambda: (p := app.runner.latest()).image_scale == 1 and p,
                     what="a full frame")
    assert pub.image.shape == (480, 640, 3)
    client.send_gui_value("camera image", "hidden")
    wait_until(lambda: view.wanted() is None, what="the panel hidden")
    time.sleep(scaled(0.5))  # (a frame asked for before: rendered, or still wanted)
    wait_until(lambda: not app.runner.frame_wanted, what="the frame asked for before")
    seq = app.runner.latest().image_seq
    time.sleep(1.0)
    assert app.runner.latest().image_seq == seq
    client.send_gui_value("camera image", "small")
    wait_until(lambda: app.runner.latest().image_seq > seq, what="frames again")


def test_a_bad_picture_in_picture_choice_is_refused_to_its_browser(app, client_view):
    client, view = client_view
    mark, n = client.mark(), len(app.refused)
    client.send_gui_value("camera image", "huge")
    wait_until(lambda: len(app.refused) > n, what="the refusal")
    assert "camera image" in app.refused[-1] and "'huge'" in app.refused[-1]
    wait_until(lambda: notifications(client, mark), what="the browser to be told")
    assert view.pip_size == "small" and view.pip_choice.value == "small"


def test_every_plot_has_units(client):
    plots = [m for m in client.messages("GuiUplotMessage")]
    assert len(plots) == 4
    for m in plots:
        assert "[" in m["props"]["title"]
        assert all("[" in series["label"] for series in m["props"]["series"])


def test_a_browser_that_does_not_answer_gets_few_images(app):
    """Pacing: the next frame goes to a browser only once it has taken the previous one
    (or after PING_TIMEOUT); a page that answers keeps streaming."""
    from hvfc_viewer.app.views import PING_ROUND_TRIPS, PING_TIMEOUT

    with connected(app, answer_storage=False) as (mute, mute_view), \
            connected(app) as (live, live_view):
        time.sleep(0.5)
        n0, m0, w0 = mute_view.images_sent, live_view.images_sent, time.monotonic()
        wait_until(lambda: live_view.images_sent - m0 > 9, 3.0, "the page that answers")
        n1, wall = mute_view.images_sent, time.monotonic() - w0  # (at most 3 s, quiet)
        assert n1 - n0 <= wall / (PING_TIMEOUT * PING_ROUND_TRIPS) + 1, (n1 - n0, wall)


def test_slider_reaches_the_controller_gains(app, client):
    client.send_gui_value("K_v", math.log10(20.0))  # (a log-scale slider)
    wait_until(lambda: np.allclose(app.loop.gains.K_v, 20.0), what="K_v = 20")
    client.send_gui_value("B_d scale", 2.0)
    wait_until(lambda: np.allclose(app.loop.gains.B_d, [16, 16, 16, 16, 16, 10, 10]),
               what="B_d doubled")
    client.send_gui_value("f_d [N]", 6.0)
    wait_until(lambda: app.loop.f_d == 6.0, what="f_d = 6")
    client.send_gui_value("K_v", 1.0)
    client.send_gui_value("B_d scale", 1.0)
    client.send_gui_value("f_d [N]", 8.0)
    wait_until(lambda: app.loop.f_d == 8.0 and np.allclose(app.loop.gains.K_v, 10.0))


@pytest.mark.parametrize("bad", [float("nan"), -3.0, 3.0, float("inf")])  # K_I's log10
def test_bad_slider_values_are_refused(app, client, bad):
    before = app.loop.gains
    n = len(app.refused)
    mark = client.mark()
    client.send_gui_value("K_I", bad)
    wait_until(lambda: len(app.refused) > n, what="a refusal")
    assert "K_I" in app.refused[-1]
    wait_until(lambda: notifications(client, mark), what="the browser to be told")
    assert "K_I" in notifications(client, mark)[0]
    t0 = sim_time(app)
    wait_until(lambda: sim_time(app) > t0 + 0.2, what="the loop to keep running")
    np.testing.assert_array_equal(app.loop.gains.K_I, before.K_I)
    assert app.runner.alive and not app.runner.errors


def test_gizmo_drag_pushes_the_link_and_release_stops(app, client):
    grab = app.runner.latest().grab_point
    client.drag_transform_controls("/gizmo", [grab + [0.0, 0.06, 0.0]], release=False)
    pub = wait_until(lambda: (p := app.runner.latest()) is not None
                     and np.linalg.norm(p.snapshot.tau_h) > 1.0 and p, what="a push")
    assert np.linalg.norm(pub.spring_force) > 1.0
    # tau_h = tau_e + J^T F_e is the push's J_5^T f (the contact part cancels)
    client.release_transform_controls("/gizmo")
    wait_until(lambda: np.linalg.norm(app.runner.latest().spring_force) == 0.0,
               what="the release")
    time.sleep(0.1)
    assert np.linalg.norm(app.runner.latest().snapshot.tau_h) < 0.05
    assert app.loop.plant.disturbance() is None


def test_law_dropdown_pause_resume_and_reset(app, client):
    client.send_gui_value("law", "pvfc")
    wait_until(lambda: app.loop.law_name == "pvfc", what="the law to switch")
    client.send_gui_value("law", "extended")
    wait_until(lambda: app.loop.law_name == "extended", what="the extended law")
    client.send_gui_value("law", "hvfc")
    wait_until(lambda: app.loop.law_name == "hvfc", what="the law to switch back")
    client.click_button("pause")
    wait_until(lambda: app.runner.latest().paused, what="pause")
    t0 = sim_time(app)
    time.sleep(0.3)
    assert sim_time(app) == pytest.approx(t0, abs=0.002)
    client.click_button("resume")
    wait_until(lambda: sim_time(app) > t0 + 0.1, what="resume")
    client.click_button("reset")
    wait_until(lambda: 0.0 <= sim_time(app) < t0, what="reset to t = 0")
    client.send_gui_value("target", "ellipse")
    wait_until(lambda: app.loop.ellipse is not None, what="the ellipse")
    client.send_gui_value("target", "click")
    wait_until(lambda: app.loop.ellipse is None, what="back to click mode")


def test_several_clients_see_the_same_simulation(app):
    with connected(app) as (a, _), connected(app) as (b, view_b):
        u, v = 300.0, 280.0
        o, d = view_b.panel.ray_through_pixel(u, v)
        b.click_scene(o, d)  # any client can steer
        wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 0.5)
        for c in (a, b):
            mark = c.mark()
            c.wait_for(lambda m: m["type"] == "SceneNodeUpdateMessage"
                       and m["name"] == IMAGE_NODE, since=mark, timeout=scaled(5.0))


def test_realtime_pacing_with_one_client(app, client):
    """The loop runs, paced: never ahead of the wall clock (a lag under MAX_LAG is made
    up); how fast it runs is the benchmark's (test_realtime: the pacing, exact)."""
    from hvfc_viewer.sim.realtime import MAX_LAG

    t_wall, t_sim = time.perf_counter(), app.loop.plant.time
    time.sleep(2.0)
    ran, wall = app.loop.plant.time - t_sim, time.perf_counter() - t_wall
    pub = app.runner.latest()
    assert 0.0 < ran <= wall + MAX_LAG + 0.002, (ran, wall)
    assert math.isfinite(pub.rtf) and pub.rtf > 0.0


def test_stop_leaves_no_thread_or_port_behind():
    port = free_port()
    before = {t.ident for t in threading.enumerate()}
    a = App(port=port).start()
    with ViserTestClient(port) as c:
        c.wait_for(lambda m: m["type"] == "SceneNodeUpdateMessage", timeout=scaled(5.0))
    t0 = time.perf_counter()
    a.stop()
    assert time.perf_counter() - t0 < scaled(5.0)  # (not a timeout of its own: ~6 s)
    wait_until(lambda: {t.ident for t in threading.enumerate() if t.is_alive()} <= before,
               timeout=5.0, what="threads to end")
    assert gc.get_freeze_count() == 0  # its startup heap given back to the collector
    with socket.socket() as s:  # nothing listens on the port any more (a server could
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # bind it again at once)
        s.bind(("127.0.0.1", port))
        s.listen()


def test_the_pages_record_button_writes_a_record_under_its_root(app, client):
    from hvfc_viewer.app.recorder import RECORD_LABEL
    from hvfc_viewer.sim.record import load_record

    button = client.gui_id(RECORD_LABEL)
    client.click_button(button)
    wait_until(lambda: app.loop.recording, what="the loop to record")
    # count the recorded ticks themselves: the published snapshot's time may predate the
    # record's first tick by a publish period
    wait_until(lambda: (log := app.loop.log) is not None and log.n >= 300,
               what="0.3 s recorded")
    mark = client.mark()
    client.click_button(button)
    note = client.wait_for(lambda m: m["type"] == "NotificationShowMessage"
                           and m["props"]["title"].startswith("Record"), since=mark,
                           timeout=30)
    folder = app.recorder.wait()
    assert note["props"]["title"] == "Record saved", note["props"]
    assert folder is not None and folder.parent == app.recorder.root
    assert folder.name.endswith("-default") and str(folder.resolve()) in note["props"]["body"]
    rec = load_record(folder)
    assert rec.ticks >= 300 and rec.meta["source"] == "page"
    assert not app.loop.recording and app.loop.log is None


def test_a_click_the_tool_cannot_reach_is_refused_to_its_browser_and_the_arm_stays(app):
    """Issue 9's failure 2: a click at pixel (20, 20), the floor beside the surface, used to
    send the arm flailing at its torque limits."""
    with connected(app) as (a, view_a), connected(app) as (b, _view_b):
        target = np.array([347.0, 268.0])
        a.click_scene(*view_a.panel.ray_through_pixel(*target))
        wait_until(lambda: np.abs(app.loop.p_d_fixed - target).max() < 1e-6,
                   what="an admitted target first")
        before = app.loop.p_d_fixed.copy()
        marks = a.mark(), b.mark()
        n_refused = len(app.refused)
        a.click_scene(*view_a.panel.ray_through_pixel(20.0, 20.0))
        wait_until(lambda: notifications(a, marks[0]), what="the refusal, to its browser")
        said = notifications(a, marks[0])[0]
        assert "(20.0, 20.0)" in said and "off the surface" in said
        assert len(app.refused) == n_refused + 1 and said in app.refused[-1]
        t0 = sim_time(app)
        wait_until(lambda: sim_time(app) > t0 + 0.5, what="the loop to run on")
        assert notifications(b, marks[1]) == []  # the other browser is not told
        np.testing.assert_array_equal(app.loop.p_d_fixed, before)  # the target stayed
        s = app.runner.latest().snapshot
        assert not s.stopped and np.abs(s.tau).max() < 60.0  # no flailing at the limits


def test_an_ellipse_that_leaves_the_admissible_set_is_refused(app, client):
    """The ellipse mode's path around the current target, checked point by point: near the
    surface's edge it leaves it, and the page stays in click mode."""
    from hvfc_viewer.app.controls import page_ellipse

    adm = app.loop.admission
    cols = [u for u in range(200, 640, 10) if adm.check((u, 268.0)).ok]
    u_edge = float(max(cols))  # the last admitted pixel towards the surface's +u edge
    assert adm.check((u_edge, 268.0)).ok
    assert app.controls.request_target(u_edge, 268.0)
    wait_until(lambda: abs(app.loop.p_d_fixed[0] - u_edge) < 1e-6, what="the edge target")
    wait_until(lambda: abs(app.runner.latest().snapshot.p_d[0] - u_edge) < 1e-6,
               what="the edge target published")
    assert app.controls.ellipse_admission(page_ellipse(app.loop, (u_edge, 268.0)))
    mark = client.mark()
    client.send_gui_value("target", "ellipse")
    wait_until(lambda: notifications(client, mark), what="the ellipse's refusal")
    assert "ellipse" in notifications(client, mark)[0]
    assert "leaves the admissible set" in notifications(client, mark)[0]
    time.sleep(0.1)
    assert app.loop.ellipse is None and app.controls.mode.value == "click"
    app.controls.request_target(347.0, 268.0)  # back where the other tests expect it
    wait_until(lambda: np.abs(app.loop.p_d_fixed - [347.0, 268.0]).max() < 1e-6,
               what="the target back")


def test_a_safe_stop_is_shown_with_its_reason_and_reset_clears_it(app, client):
    def overspeed(loop):  # a fault: joint 4 at twice its speed limit
        loop.plant.data.qvel[3] = 2.0 * JOINT_SPEED_LIMITS[3]

    app.runner.submit(overspeed)
    wait_until(lambda: app.runner.latest().snapshot.stopped, what="the safe stop")
    reason = app.runner.latest().snapshot.safety_reason
    assert "speed" in reason
    wait_until(lambda: "SAFE STOP" in app.controls.status.content, what="the status line")
    assert reason in app.controls.banner.content and app.controls.banner.visible
    assert "reset" in app.controls.banner.content
    t0 = sim_time(app)
    wait_until(lambda: sim_time(app) > t0 + 0.3, what="the loop to run on, stopped")
    assert app.loop.stopped
    client.click_button("reset")
    wait_until(lambda: not app.loop.stopped and sim_time(app) < t0, what="reset clears it")
    wait_until(lambda: "SAFE STOP" not in app.controls.status.content,
               what="the status line cleared")
    assert app.loop.safety_stops >= 1  # counted, and cleared



def test_the_occlusion_toggle_hides_the_marker_the_tip_holds_and_resumes(app, client):
    from hvfc_viewer.app.controls import OCCLUSION_LABEL

    wait_until(lambda: app.runner.latest().snapshot.p_meas is not None, what="the marker")
    try:
        client.send_gui_value(OCCLUSION_LABEL, True)
        wait_until(lambda: app.runner.latest().snapshot.vision_weight == 0.0,
                   what="servoing to fade out")
        assert app.runner.latest().snapshot.p_meas is None
        wait_until(lambda: "marker **lost**" in app.controls.status.content,
                   what="the status line to say so")
        held = app.runner.latest().snapshot.p_true.copy()
        t0 = sim_time(app)
        wait_until(lambda: sim_time(app) > t0 + 1.0, what="a second hidden")
        s = app.runner.latest().snapshot
        assert np.linalg.norm(s.p_true - held) < 2.0  # the tip holds its place
        assert s.p_meas is None
    finally:
        client.send_gui_value(OCCLUSION_LABEL, False)
    wait_until(lambda: app.runner.latest().snapshot.vision_weight == 1.0,
               what="servoing to resume")
    assert app.runner.latest().snapshot.p_meas is not None
    wait_until(lambda: "marker seen" in app.controls.status.content, what="marker seen")
    n = len(app.runner.errors)
    app.runner.submit(lambda loop: loop.set_marker_hidden("yes"))  # a bad command
    wait_until(lambda: len(app.runner.errors) > n, what="the bad command recorded")
    assert "marker hidden: expected true or false, got 'yes'" in app.runner.errors[-1]
    assert not app.loop.marker_hidden
    t1 = sim_time(app)
    wait_until(lambda: sim_time(app) > t1 + 0.1, what="the loop to run on")
