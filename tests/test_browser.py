"""The app in a real browser: Debian's chromium, headless, driven by playwright.

One server and one page (1280x800) for the module, put back before and after each test
as it was opened (`known_state`): clicks through the camera view, on the surface in the 3D
view, on the picture-in-picture image after orbiting; the camera image the page shows
changing, counted in the page; the page at 1280x720 (the layout at every size, the keys:
tests/test_page_layout.py). Timeouts are in seconds of a quiet
machine (conftest's `scaled`); how often the page shows an image is the benchmark's
(benchmarks/bench_server.py --browser), not a test's.
Outside CI the module skips when there is no chromium; with CI=true it must run.
"""

import math
import pathlib
import time

import browser_tests
import numpy as np
import page_probe
import pytest
from browser_tests import ms
from conftest import scaled, wait_until
from page_probe import (
    CAMERA_POSE_JS,
    CANVAS_MSAA_JS,
    CANVAS_RATIO_JS,
    CANVAS_RECT_JS,
    IMAGE_POINT_JS,
    NODE_POSITION_JS,
    PAGE_FRAMES_JS,
    PICTURE_JS,
    WORLD_TO_SCREEN_JS,
)
from viser_client import free_port

from hvfc_viewer.app.camera_view import Letterbox, ViewerPose
from hvfc_viewer.app.controls import start_ellipse
from hvfc_viewer.app.labels import (
    CAMERA_VIEW_LABEL,
    HELP_LABEL,
    ORBIT_VIEW_LABEL,
    PAUSE_LABEL,
    RESET_LABEL,
)
from hvfc_viewer.app.page import IMAGE_NODE, App
from hvfc_viewer.app.page_script import STATUS_TEXT
from hvfc_viewer.app.picture_overlays import ZETA_RGB
from hvfc_viewer.app.software_gl import (
    FPS_QUERY,
    FULL_PAGE_QUERY,
    LIGHT_PAGE_QUERY,
    LIGHT_PIXEL_RATIO,
    MSAA_QUERY,
    SOFTWARE_FPS,
)

ARTIFACTS = pathlib.Path(__file__).resolve().parent.parent / "artifacts"
VIEWPORT = {"width": 1280, "height": 800}
SHOWN_IMAGES = 10  # new camera images the page shows in each view: the stream is live

pytestmark = browser_tests.MARKS
browser_tests.skip_without_chromium()


def new_context(browser, viewport=VIEWPORT):
    """A browser context whose waits (clicks, locators) are scaled to the machine."""
    context = browser.new_context(viewport=viewport)
    context.set_default_timeout(ms(30))
    return context


def open_probed(page, url: str) -> dict:
    """Load `url`, put the probe in, wait for its first camera image; the page's state."""
    state = page_probe.open_page(page, url, timeout_s=scaled(60))
    page_probe.install(page, IMAGE_NODE, timeout_ms=ms(30))
    page.wait_for_function("() => window.__hvfcProbe.changes > 0", timeout=ms(60))
    return state


@pytest.fixture(scope="module")
def session():
    from playwright.sync_api import sync_playwright

    app = App(port=free_port()).start()
    try:
        with sync_playwright() as pw:
            browser = page_probe.launch(pw)
            context = new_context(browser)
            try:
                page = context.new_page()
                open_probed(page, f"http://127.0.0.1:{app.port}")
                view = only_view(app)
                yield app, browser, page, view
            finally:
                context.close()  # before server.stop(), else stop() blocks ~6 s
                browser.close()
    finally:
        app.stop()


@pytest.fixture(scope="module")
def first_pose(session) -> ViewerPose:
    """The page's orbit camera as the session opened it (before any test)."""
    return ViewerPose.of(session[3].client.camera)


def put_back(session, pose: ViewerPose) -> None:
    """The session as it was opened: the loop running and clicking targets (no ellipse),
    the 3D view at its first pose, its buttons as the page shows them then."""
    app, _browser, page, view = session
    app.runner.set_paused(False)
    app.runner.submit(lambda loop: setattr(loop, "ellipse", None))
    view.leave_camera_view()  # (nothing, in the 3D view)
    with view.client.atomic():
        pose.apply(view.client.camera)
    camera_button = page.get_by_role("button", name=CAMERA_VIEW_LABEL)
    orbit_button = page.get_by_role("button", name=ORBIT_VIEW_LABEL)
    wait_until(lambda: view.mode == "orbit" and camera_button.is_enabled()
               and orbit_button.is_disabled()
               and page_probe.camera_is(page, pose.position, pose.look_at), 30,
               "the page back in the 3D view at its first pose")
    wait_until(lambda: app.loop.ellipse is None and (p := app.runner.latest()) is not None
               and not p.paused, 10, "the loop running, clicking targets")


@pytest.fixture(autouse=True)
def known_state(session, first_pose):
    """Each test starts from the session as it was opened, and leaves it so, even failed."""
    put_back(session, first_pose)
    try:
        yield
    finally:
        put_back(session, first_pose)


def only_view(app):
    """The one browser's view, once the page's reload (no GPU: app/software_gl.py) has
    left only its last connection."""
    views = app.views.all
    return wait_until(lambda: views()[0] if len(views()) == 1 else None, 30, "one page")


def tip_error(app, pixel) -> float:
    return float(np.linalg.norm(app.runner.latest().snapshot.p_true - pixel))


def settle(app, seconds=60):
    """Wait for the tip to rest on its target pixel."""
    wait_until(lambda: tip_error(app, app.runner.latest().snapshot.p_d) < 0.5, seconds,
               "the tip to settle on its target")


def test_a_click_in_camera_view_moves_the_tip_to_that_pixel(session):
    app, _browser, page, view = session
    settle(app)
    orbit_pose = page.evaluate(CAMERA_POSE_JS)
    page.get_by_role("button", name=CAMERA_VIEW_LABEL).click()
    wait_until(lambda: view.mode == "camera", 10, "the camera view")
    r0 = page_probe.read(page)
    page.wait_for_function(f"() => window.__hvfcProbe.changes > {r0['changes'] + 2}",
                           timeout=ms(60))  # the camera image is shown, and changing
    # the picture fills the canvas (letterboxed), over the paused 3D scene
    left, top, width, height = page.evaluate(CANVAS_RECT_JS)
    shown = page.evaluate(PICTURE_JS)
    assert shown["shown"] and shown["count"] == 2 and (shown["W"], shown["H"]) == (640, 480)
    np.testing.assert_allclose(shown["rect"], [left, top, width, height], atol=0.5)
    assert shown["canvas"] == "hidden"
    frames = page_probe.read(page)["frames"]
    time.sleep(1.0)
    assert page_probe.read(page)["frames"] == frames  # no WebGL frame while it is shown
    box = Letterbox.fit(640, 480, width / height)
    assert box == view.letterbox
    p0 = app.runner.latest().snapshot.p_true
    u, v = float(np.round(p0[0] - 22.0)), float(np.round(p0[1] + 14.0))
    x, y = box.screen_from_pixel(u, v)
    page.mouse.click(left + x * width, top + y * height)
    wait_until(lambda: app.loop.ellipse is None
               and np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 1.0, 10,
               "p_d at the clicked pixel")
    assert np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 1.0
    assert tip_error(app, [u, v]) > 20.0
    wait_until(lambda: tip_error(app, [u, v]) < 2.0, 60, "the tip to reach the pixel")
    time.sleep(1.0)  # and it stays there
    assert tip_error(app, [u, v]) < 2.0
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser_camera_view.png"))
    # the letterbox is not the image: a click there is refused, and this page is told
    assert box.left > 4 or box.top > 4  # the canvas is not 4:3
    n = len(app.refused)
    if box.left > 4:
        page.mouse.click(left + 2, top + height / 2)
    else:
        page.mouse.click(left + width / 2, top + height - 3)
    wait_until(lambda: len(app.refused) > n, 10, "the refusal")
    assert "letterbox" in app.refused[-1]
    page.get_by_text("letterbox").first.wait_for(timeout=ms(10))  # the notification
    page.get_by_role("button", name=ORBIT_VIEW_LABEL).click()
    wait_until(lambda: view.mode == "orbit", 10, "the 3D view")
    # back to this page's orbit view, as it was, drawn again
    wait_until(lambda: np.allclose(np.concatenate(page.evaluate(CAMERA_POSE_JS)),
                                   np.concatenate(orbit_pose), atol=1e-3), 10,
               "the orbit view to come back")
    assert not page.evaluate(PICTURE_JS)["shown"]
    frames = page_probe.read(page)["frames"]
    page.wait_for_function(f"() => window.__hvfcProbe.frames > {frames}", timeout=ms(10))


def test_the_camera_view_shows_the_overlays_in_register(session):
    """The 3D scene's overlays are drawn into the picture where their points project: at
    the tool tip's screen point the page shows zeta, seen end-on (a blue dot)."""
    app, _browser, page, view = session
    assert view.mode == "orbit"
    settle(app)
    page.get_by_role("button", name=CAMERA_VIEW_LABEL).click()  # (known_state leaves it)
    wait_until(lambda: view.mode == "camera", 10, "the camera view")
    r0 = page_probe.read(page)
    page.wait_for_function(f"() => window.__hvfcProbe.changes > {r0['changes'] + 2}",
                           timeout=ms(60))
    time.sleep(0.5)
    left, top, width, height = page.evaluate(CANVAS_RECT_JS)
    x, y = view.letterbox.screen_from_pixel(*app.loop.camera.pixel(
        app.runner.latest().snapshot.x))
    colour = page_probe.screen_colour(page, left + x * width, top + y * height)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser_camera_view_overlays.png"))
    assert np.abs(colour - ZETA_RGB).max() < 60, colour


def test_a_click_on_the_surface_in_3d_moves_the_tip_to_its_projection(session):
    app, _browser, page, view = session
    assert view.mode == "orbit"
    settle(app)
    cam, surf = app.loop.camera, app.scenario.scene.surface
    p0 = app.runner.latest().snapshot.p_true
    # beside the tip where the viewer sees the surface (up and to the right, the hand hides it)
    point = cam.ray_plane_intersection(p0 + [-30.0, 18.0], np.array(surf.point), surf.normal)
    target = cam.project(point)[:2]  # the clicked point's projection
    x, y = page.evaluate(WORLD_TO_SCREEN_JS, [float(c) for c in point])
    page.mouse.click(x, y)
    wait_until(lambda: app.loop.ellipse is None
               and np.linalg.norm(app.loop.p_d_fixed - target) < 3.0, 10,
               "p_d near the clicked point's projection")
    wait_until(lambda: tip_error(app, target) < 3.0, 60, "the tip to reach it")
    time.sleep(1.0)
    assert tip_error(app, target) < 3.0
    page.screenshot(path=str(ARTIFACTS / "browser_surface_click.png"))


def test_the_picture_in_picture_image_takes_a_click_after_orbiting(session):
    app, _browser, page, view = session
    assert view.mode == "orbit"
    before = view.panel.center.copy()
    left, top, width, height = page.evaluate(CANVAS_RECT_JS)
    page.mouse.move(left + 0.55 * width, top + 0.3 * height)  # orbit: drag across the scene
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(left + (0.55 + 0.02 * k) * width, top + (0.3 + 0.005 * k) * height)
    page.mouse.up()
    wait_until(lambda: np.linalg.norm(view.panel.center - before) > 0.05, 10,
               "the panel to follow the orbit")

    def page_has_the_panel():  # where the server put it, and no newer move on the way
        shown = np.array(page.evaluate(NODE_POSITION_JS, IMAGE_NODE))
        return np.linalg.norm(shown - view.panel.center) < 1e-4

    wait_until(page_has_the_panel, 10, "the page to show the panel where the server put it")
    time.sleep(0.5)
    assert page_has_the_panel()
    p0 = np.round(app.runner.latest().snapshot.p_true)
    for u, v in (p0 + [-30.0, 18.0], p0 + [24.0, -16.0]):  # near the tip: on the surface
        u, v = float(u), float(v)
        x, y = page.evaluate(IMAGE_POINT_JS, [IMAGE_NODE, u, v, 640, 480])
        assert left < x < left + width and top < y < top + height
        page.mouse.click(x, y)
        wait_until(lambda u=u, v=v: np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 2.0, 10,
                   "p_d at the clicked pixel of the panel")
    page.screenshot(path=str(ARTIFACTS / "browser_orbited.png"))


@pytest.mark.parametrize("mode", ["orbit", "camera"])
def test_the_camera_image_the_page_shows_changes_often(session, mode):
    """Counted in the page, while the tip follows the ellipse: the frame drawn shows a
    camera image other than the last one, SHOWN_IMAGES times, in either view, and no more
    images than the server sent. How many a second is printed (the benchmark's figure)."""
    app, _browser, page, view = session
    app.runner.submit(start_ellipse)
    if mode == "camera":
        page.get_by_role("button", name=CAMERA_VIEW_LABEL).click()
        wait_until(lambda: view.mode == "camera", 10, "the camera view")
    wait_until(lambda: app.loop.ellipse is not None, 10, "the ellipse")
    time.sleep(1.0)
    r0, s0, w0 = page_probe.read(page), app.runner.latest().snapshot.t, time.perf_counter()
    n0 = view.images_sent
    page.wait_for_function(f"() => window.__hvfcProbe.changes >= "
                           f"{r0['changes'] + SHOWN_IMAGES}", timeout=ms(30))
    r1, s1, w1 = page_probe.read(page), app.runner.latest().snapshot.t, time.perf_counter()
    sent = view.images_sent - n0
    rates = page_probe.rates(r0, r1)
    figures = (f"{mode} view ({page.url.split('/')[-1] or 'plain URL'}): "
               f"{rates['changes']:.1f} images shown a second (sent {sent / (w1 - w0):.1f}; "
               f"page drew {rates['frames']:.1f} frames a second, real-time factor "
               f"{(s1 - s0) / (w1 - w0):.3f}, load average {page_probe.load_average():.2f}; "
               f"the view's stream: {view.stream_error or 'running'})")
    print(figures)  # (pytest -s or -rP shows it)
    assert r1["changes"] - r0["changes"] >= SHOWN_IMAGES, figures
    assert sent >= SHOWN_IMAGES - 1, figures  # (one may have been on its way at r0)
    assert s1 > s0, figures  # the ellipse's simulation runs on


def test_a_page_without_a_gpu_switches_itself_to_the_lighter_page(session):
    """Chromium here draws with software WebGL (SwiftShader). The page's head script, run
    before viser's client, puts the plain URL at pixel ratio 0.5 (viser's fixedDpr; its own
    adaptive ratio stops at 0.75) without a reload, and has viser's 3D canvas made without
    multisampling; the canvas has 0.5 drawing-buffer pixels per CSS pixel and shows the
    camera image. A URL that names a ratio keeps it (`?fixedDpr=1`, every pixel), the
    panel's link leads to the lighter page from there, and `?msaa=1` keeps multisampling.
    Its frames are paced: at most SOFTWARE_FPS a second, unless `?fps=0`."""
    app, browser, page, _view = session  # the session's page was opened at the plain URL
    state = page.evaluate(page_probe.GL_STATE_JS)
    assert state["software"] and not state["switching"], state
    assert state["early"] and not state["msaa"], state  # the head script ran, not the reload
    assert "SwiftShader" in state["renderer"]
    assert page.url.endswith("/" + LIGHT_PAGE_QUERY)
    assert page.evaluate(CANVAS_RATIO_JS) == pytest.approx(LIGHT_PIXEL_RATIO, abs=0.01)
    assert page.evaluate(CANVAS_MSAA_JS) is False
    assert state["fps"] == SOFTWARE_FPS, state
    frames = page.evaluate(PAGE_FRAMES_JS, 3000)
    assert frames["paced"] and frames["perSecond"] <= SOFTWARE_FPS + 0.5, frames
    context = new_context(browser)
    try:
        full = context.new_page()

        def load(query):
            return page_probe.open_page(full, f"http://127.0.0.1:{app.port}/{query}",
                                        scaled(60))

        state = load(FULL_PAGE_QUERY)
        assert state["software"] and not state["switching"], state
        assert full.url.endswith("/" + FULL_PAGE_QUERY)
        page_probe.install(full, IMAGE_NODE, ms(30))
        full.wait_for_function("() => window.__hvfcProbe.changes > 2", timeout=ms(60))
        assert full.evaluate(CANVAS_RATIO_JS) == pytest.approx(1.0, abs=0.01)
        assert full.evaluate(CANVAS_MSAA_JS) is False
        link = full.get_by_role("link", name="lighter page")
        link.wait_for(timeout=ms(30))
        assert link.get_attribute("href") == LIGHT_PAGE_QUERY
        link.click()
        full.wait_for_url(f"**/{LIGHT_PAGE_QUERY}", timeout=ms(30))
        page_probe.install(full, IMAGE_NODE, ms(30))
        full.wait_for_function("() => window.__hvfcProbe.changes > 2", timeout=ms(60))
        assert full.evaluate(CANVAS_RATIO_JS) == pytest.approx(LIGHT_PIXEL_RATIO, abs=0.01)
        state = load(f"?{MSAA_QUERY}")
        assert state["early"] and state["msaa"], state
        assert full.url.endswith(f"/?{MSAA_QUERY}&{LIGHT_PAGE_QUERY[1:]}")
        page_probe.install(full, IMAGE_NODE, ms(30))
        assert full.evaluate(CANVAS_MSAA_JS) is True
        state = load(f"?{FPS_QUERY}")
        assert state["fps"] == 0, state
        assert full.url.endswith(f"/?{FPS_QUERY}&{LIGHT_PAGE_QUERY[1:]}")
        page_probe.install(full, IMAGE_NODE, ms(30))
        assert not full.evaluate(PAGE_FRAMES_JS, 500)["paced"]  # the browser's own frames
    finally:
        context.close()


def test_the_page_is_usable_at_1280x720(session):
    """Status, help, camera image and run buttons in view without scrolling (the other
    sizes, and the text of every control: tests/test_page_layout.py)."""
    app, browser, _page, _view = session
    context = new_context(browser, {"width": 1280, "height": 720})
    try:
        page = context.new_page()
        open_probed(page, f"http://127.0.0.1:{app.port}")
        page.get_by_text(STATUS_TEXT).first.wait_for(timeout=ms(30))

        def in_view(locator):
            b = locator.bounding_box()
            return b is not None and b["y"] >= 0 and b["y"] + b["height"] <= 720 \
                and b["x"] >= 0 and b["x"] + b["width"] <= 1280

        for what in (page.get_by_text(STATUS_TEXT).first,
                     page.get_by_role("button", name=HELP_LABEL),
                     page.get_by_role("button", name=CAMERA_VIEW_LABEL),
                     page.get_by_role("button", name=PAUSE_LABEL, exact=True),
                     page.get_by_role("button", name=RESET_LABEL, exact=True)):
            assert in_view(what), what
        # the picture-in-picture image, corner to corner, inside the canvas and the window
        left, top, width, height = page.evaluate(CANVAS_RECT_JS)
        for u, v in ((0.0, 0.0), (639.0, 479.0)):
            x, y = page.evaluate(IMAGE_POINT_JS, [IMAGE_NODE, u, v, 640, 480])
            assert 0 <= x <= min(1280, left + width) and 0 <= y <= min(720, top + height)
        page.screenshot(path=str(ARTIFACTS / "browser_1280x720.png"))
    finally:
        context.close()
    assert math.isfinite(app.runner.latest().rtf)
