"""The page a newcomer reads at a glance, on any screen, in a real browser (Debian's
chromium, headless, software WebGL, through playwright): the layout at 1280x720, 800x1000
and 390x844 (the status and the help button in view, no control's text cut, no panel over
the camera image), the keys, a click refused during a safe stop, and a newcomer's first
minute (open the page, read what to do, click, the tip on the target within 1 px, help in
one action). Timeouts are in seconds of a quiet machine (conftest's `scaled`).

The screenshots these tests take are the docs' pictures: with PAGE_FIGURES_ENV set to a
folder (docs/page_figures.py sets it to docs/figures) they are written there, else to
artifacts/. Outside CI the module skips when there is no chromium; with CI=true it runs.
"""

import os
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
    CANVAS_RECT_JS,
    CLIPPED_JS,
    IMAGE_POINT_JS,
    PANELS_JS,
    PICTURE_JS,
)
from viser_client import free_port

from hvfc_viewer.app.labels import CAMERA_VIEW_LABEL, HELP_LABEL, ORBIT_VIEW_LABEL, RESUME_LABEL
from hvfc_viewer.app.page import IMAGE_NODE, App
from hvfc_viewer.app.page_script import STATUS_TEXT

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAGE_FIGURES_ENV = "HVFC_PAGE_FIGURES"
SIZES = [(1280, 720), (800, 1000), (390, 844)]
NEWCOMER_VIEWPORT = {"width": 1280, "height": 800}
HELP_TITLE = "What am I looking at?"  # the help modal's title (help.py)


pytestmark = browser_tests.MARKS
browser_tests.skip_without_chromium()


def figure(name: str) -> str:
    """Where the screenshot `name` goes: the docs' figures folder if asked, else artifacts."""
    folder = pathlib.Path(os.environ.get(PAGE_FIGURES_ENV) or ROOT / "artifacts")
    folder.mkdir(parents=True, exist_ok=True)
    return str(folder / name)


@pytest.fixture(scope="module")
def served():
    from playwright.sync_api import sync_playwright

    app = App(port=free_port()).start()
    try:
        with sync_playwright() as pw:
            browser = page_probe.launch(pw)
            try:
                yield app, browser
            finally:
                browser.close()
    finally:
        app.stop()


def open_page(app, browser, viewport):
    """A new page at `viewport`, loaded, with its first camera image shown."""
    context = browser.new_context(viewport=viewport)
    context.set_default_timeout(ms(30))
    page = context.new_page()
    t0 = time.monotonic()
    page_probe.open_page(page, f"http://127.0.0.1:{app.port}", timeout_s=scaled(60))
    page_probe.install(page, IMAGE_NODE, timeout_ms=ms(30))
    page.wait_for_function("() => window.__hvfcProbe.changes > 0", timeout=ms(60))
    page.locator(f"text={STATUS_TEXT} >> visible=true").first.wait_for(timeout=ms(30))
    return context, page, time.monotonic() - t0


def view_of(app, page):
    """The server's view of `page`: the newest browser's (each test opens its own)."""
    return wait_until(lambda: (vs := app.views.all()) and max(vs, key=lambda v: v.client.client_id),
                      30, "the page's view")


def in_viewport(box, w, h) -> bool:
    return box is not None and box["x"] >= 0 and box["y"] >= 0 \
        and box["x"] + box["width"] <= w + 0.5 and box["y"] + box["height"] <= h + 0.5


def visible_first(locator):
    """The first of `locator`'s matches that is visible (None: none)."""
    for k in range(locator.count()):
        if locator.nth(k).is_visible():
            return locator.nth(k)
    return None


def box_of(locator) -> dict | None:
    """The bounding box of `locator`'s first visible match (None: none, or it went)."""
    match = visible_first(locator)
    return match.bounding_box() if match is not None else None


def picture_rect(page, view) -> list[float]:
    """[left, top, right, bottom] (CSS px) of the camera image the page shows: the camera
    view's picture (its letterboxed image), or the picture-in-picture panel."""
    if view.mode == "camera":
        shown = page.evaluate(PICTURE_JS)
        left, top, width, height = shown["rect"]
        s = min(width / shown["W"], height / shown["H"])
        w, h = s * shown["W"], s * shown["H"]
        return [left + (width - w) / 2, top + (height - h) / 2,
                left + (width + w) / 2, top + (height + h) / 2]
    corners = [page.evaluate(IMAGE_POINT_JS, [IMAGE_NODE, u, v, 640, 480])
               for u, v in ((-0.5, -0.5), (639.5, 479.5))]
    (x0, y0), (x1, y1) = corners
    return [min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)]


def overlap(a, b) -> float:
    """[CSS px^2] the area two [left, top, right, bottom] rectangles share."""
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


SCROLL_PANEL_JS = """() => {
  const areas = [...document.querySelectorAll('.mantine-ScrollArea-viewport')]
    .filter((e) => e.scrollHeight > e.clientHeight + 1);
  for (const e of areas) e.scrollTop = e.scrollHeight;
  return areas.map((e) => e.scrollTop);
}"""


def test_the_status_stays_in_view_when_the_panel_scrolls(served):
    """At 1280x720 the Plots tab is taller than the window: the panel scrolled to its end,
    the status is still inside the viewport, at the panel's top."""
    app, browser = served
    w, h = 1280, 720
    context, page, _ = open_page(app, browser, {"width": w, "height": h})
    try:
        status = wait_until(lambda: visible_first(page.get_by_text(STATUS_TEXT)), 30,
                            "the status")
        top_before = status.bounding_box()["y"]
        page.get_by_role("tab", name="Plots").click()
        wait_until(lambda: page.evaluate("() => window.__hvfcPage.pinned"), 30,
                   "the status pinned")
        scrolled = wait_until(lambda: (s := page.evaluate(SCROLL_PANEL_JS)) and max(s) > 100
                              and s, 30, "the panel scrolled")
        time.sleep(0.5)
        box = visible_first(page.get_by_text(STATUS_TEXT)).bounding_box()
        assert in_viewport(box, w, h), (box, scrolled)
        assert abs(box["y"] - top_before) < 20, (box, top_before, scrolled)
    finally:
        context.close()


@pytest.mark.parametrize("size", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_the_page_is_usable_at_any_size(served, size):
    """The status and the help button inside the viewport; no button's or label's text
    cut (its scrollWidth within its clientWidth); the camera image inside the canvas and
    under no panel (the control panel, a notification); on a phone the drawer folded and
    the camera view open."""
    app, browser = served
    w, h = size
    context, page, _ = open_page(app, browser, {"width": w, "height": h})
    try:
        view = view_of(app, page)
        phone = w < 576
        if phone:
            wait_until(lambda: view.mode == "camera", 30, "the phone's camera view")
            state = wait_until(lambda: (s := page.evaluate("() => window.__hvfcPage"))
                               and s["folded"] and s, 30, "the phone's drawer folded")
            assert state["cameraView"], state
            # (the tip at rest: the same picture again is not sent again, so it may not
            # change; it is shown, over the paused 3D canvas)
            wait_until(lambda: page.evaluate(PICTURE_JS)["shown"], 30, "the phone's picture")
        # (the phone's bar copies the status twice a second: a match may be replaced
        # between finding it and reading its box, so each is read again until both hold)
        wait_until(lambda: in_viewport(box_of(page.get_by_text(STATUS_TEXT)), w, h), 10,
                   "the status in view")
        wait_until(lambda: in_viewport(box_of(page.get_by_role("button", name=HELP_LABEL)),
                                       w, h), 10, "the help button in view")
        time.sleep(1.0)
        assert page.evaluate(CLIPPED_JS) == []
        left, top, cw, ch = page.evaluate(CANVAS_RECT_JS)
        picture = picture_rect(page, view)
        assert picture[0] >= left - 1 and picture[1] >= top - 1
        assert picture[2] <= left + cw + 1 and picture[3] <= top + ch + 1, (picture, cw, ch)
        for panel in page.evaluate(PANELS_JS):
            assert overlap(picture, panel["rect"]) < 1.0, (panel, picture)
        page.screenshot(path=figure(f"page_{w}x{h}.png"))
    finally:
        context.close()


def test_keys_press_the_buttons_and_arrows_on_a_control_leave_the_camera(served):
    """H opens the help and Esc closes it; Space pauses and resumes; C opens the camera
    view and goes back; an arrow key turns viser's 3D camera on the canvas, not on a
    focused button."""
    app, browser = served
    context, page, _ = open_page(app, browser, {"width": 1280, "height": 720})
    try:
        view = view_of(app, page)
        page.evaluate("""() => { const i = document.createElement('input');
          i.type = 'text'; i.id = 'hvfc-test-field'; document.body.appendChild(i); }""")
        page.locator("#hvfc-test-field").focus()  # typing in a text field: no key acts
        page.keyboard.type("h c")
        time.sleep(0.5)
        assert page.locator("#hvfc-test-field").input_value() == "h c"
        assert page.get_by_role("dialog").count() == 0 and view.mode == "orbit"
        page.mouse.click(5, 5)  # (the canvas's corner: nothing under it takes a click)
        page.keyboard.press("h")
        dialog = page.get_by_role("dialog")
        dialog.wait_for(timeout=ms(10))
        assert HELP_TITLE in dialog.inner_text()
        page.screenshot(path=figure("help.png"))
        page.keyboard.press("Escape")
        dialog.wait_for(state="hidden", timeout=ms(10))
        page.mouse.click(5, 5)
        page.keyboard.press(" ")
        wait_until(lambda: app.runner.latest().paused, 10, "paused by Space")
        resume = page.get_by_role("button", name=RESUME_LABEL, exact=True)
        wait_until(resume.is_visible, 10, "the page's toggle showing resume")
        page.keyboard.press(" ")
        wait_until(lambda: not app.runner.latest().paused, 10, "resumed by Space")
        camera = page.get_by_role("button", name=CAMERA_VIEW_LABEL)
        page.keyboard.press("c")
        wait_until(lambda: view.mode == "camera", 10, "the camera view by C")
        orbit = page.get_by_role("button", name=ORBIT_VIEW_LABEL)
        wait_until(orbit.is_enabled, 10, "the page's 3D view button enabled")
        page.keyboard.press("c")
        wait_until(lambda: view.mode == "orbit", 10, "the 3D view by C")
        wait_until(camera.is_enabled, 10, "the page's camera view button enabled")
        time.sleep(1.0)
        before = np.concatenate(page.evaluate(CAMERA_POSE_JS))
        camera.focus()
        page.keyboard.down("ArrowLeft")
        time.sleep(1.0)
        page.keyboard.up("ArrowLeft")
        time.sleep(0.5)
        assert view.mode == "orbit"  # (an arrow is not C)
        np.testing.assert_allclose(np.concatenate(page.evaluate(CAMERA_POSE_JS)), before,
                                   atol=1e-6)
        page.evaluate("() => document.activeElement && document.activeElement.blur()")
        page.keyboard.down("ArrowLeft")  # on the canvas it does turn the camera
        time.sleep(1.0)
        page.keyboard.up("ArrowLeft")
        wait_until(lambda: np.abs(np.concatenate(page.evaluate(CAMERA_POSE_JS))
                                  - before).max() > 1e-3, 10, "the arrow to turn the camera")
    finally:
        context.close()


def test_a_click_during_a_safe_stop_is_refused_with_its_reason(served):
    app, browser = served
    context, page, _ = open_page(app, browser, {"width": 1280, "height": 720})
    try:
        view = view_of(app, page)
        app.runner.submit(lambda loop: loop.controller.stop_robot("a stop the test asked for"))
        wait_until(lambda: app.runner.latest().snapshot.stopped, 10, "the safe stop")
        p_d = app.loop.p_d_fixed.copy()
        n = len(app.refused)
        p0 = app.runner.latest().snapshot.p_true
        x, y = page.evaluate(IMAGE_POINT_JS, [IMAGE_NODE, float(p0[0] - 30),
                                              float(p0[1] + 20), 640, 480])
        page.mouse.click(x, y)
        wait_until(lambda: len(app.refused) > n, 10, "the refusal")
        assert "safe stop" in app.refused[-1].lower(), app.refused[-1]
        page.get_by_text("SAFE STOP").first.wait_for(timeout=ms(10))
        assert np.array_equal(app.loop.p_d_fixed, p_d)
        assert view.mode == "orbit"
    finally:
        app.runner.reset()
        wait_until(lambda: not app.runner.latest().snapshot.stopped, 30, "the reset")
        context.close()


def test_a_newcomers_first_minute(served):
    """Open the page, read what to do, click where it says, the tip on that pixel within
    1 px, and help in one action; the wall times are printed (pytest -s), not asserted."""
    app, browser = served
    wait_until(lambda: (p := app.runner.latest()) is not None and float(np.linalg.norm(
        p.snapshot.p_true - p.snapshot.p_d)) < 0.5, 60, "the tip at rest")
    context, page, loaded_s = open_page(app, browser, NEWCOMER_VIEWPORT)
    try:
        view = view_of(app, page)
        page.get_by_text("Click the camera image to move the tip").first.wait_for(
            timeout=ms(30))
        page.screenshot(path=figure("page.png"))
        page.get_by_role("button", name=CAMERA_VIEW_LABEL).click()
        wait_until(lambda: view.mode == "camera", 10, "the camera view")
        r0 = page_probe.read(page)
        page.wait_for_function(f"() => window.__hvfcProbe.changes > {r0['changes'] + 2}",
                               timeout=ms(60))
        page.screenshot(path=figure("camera_view.png"))
        left, top, width, height = page.evaluate(CANVAS_RECT_JS)
        p0 = app.runner.latest().snapshot.p_true
        u, v = float(np.round(p0[0] - 36.0)), float(np.round(p0[1] + 22.0))
        x, y = view.letterbox.screen_from_pixel(u, v)
        t_click = time.monotonic()
        page.mouse.click(left + x * width, top + y * height)
        wait_until(lambda: np.linalg.norm(app.loop.p_d_fixed - [u, v]) < 1.0, 10,
                   "p_d at the clicked pixel")
        time.sleep(0.3)
        page.screenshot(path=figure("camera_click.png"))
        reached = wait_until(lambda: float(np.linalg.norm(
            app.runner.latest().snapshot.p_true - app.loop.p_d_fixed)) < 1.0, 60,
            "the tip within 1 px of the target")
        reach_s = time.monotonic() - t_click
        time.sleep(1.0)
        error = float(np.linalg.norm(app.runner.latest().snapshot.p_true - app.loop.p_d_fixed))
        assert reached and error < 1.0, error
        page.screenshot(path=figure("camera_reached.png"))
        t_help = time.monotonic()
        page.get_by_role("button", name=HELP_LABEL).first.click()  # one action
        page.get_by_role("dialog").wait_for(timeout=ms(10))
        help_s = time.monotonic() - t_help
        print(f"first minute: page with its first image {loaded_s:.1f} s, click -> tip "
              f"within 1 px {reach_s:.1f} s (settled {error:.2f} px), help {help_s:.1f} s; "
              f"load average {page_probe.load_average():.2f}")
        page.keyboard.press("Escape")
        page.get_by_role("dialog").wait_for(state="hidden", timeout=ms(10))
        page.get_by_role("button", name=ORBIT_VIEW_LABEL).click()
        wait_until(lambda: view.mode == "orbit", 10, "the 3D view")
        gains = page.get_by_role("tab", name="Gains")
        if gains.count():  # the docs' panel picture shows the gains (the panel's tab)
            gains.first.click()
            time.sleep(1.0)
        panel = page.locator("[data-dock-region]").first
        if panel.count():
            panel.screenshot(path=figure("panel.png"))
    finally:
        context.close()


# -- the geometry and the marks behind the layout, without a browser --------------------
def test_marks_are_drawn_two_screen_pixels_wide_at_the_size_shown():
    """The detection's ring on a panel drawn 130 px tall (the light page's small panel at
    720 px) and on a camera view's picture shown at 0.3 screen px per pixel: its line is
    at least LINE_PX screen pixels wide; settled on one pixel, the cross keeps clear of
    the ring (its nearest pixel outside the ring's line)."""
    import cv2

    from hvfc_viewer.app.picture_overlays import LINE_PX, RING_RGB, draw_marks

    p = np.array([320.0, 240.0])
    for (h, w), scale, screen in (((130, 173), 130 / 480, 1.0), ((480, 640), 1.0, 0.3)):
        out = draw_marks(np.zeros((h, w, 3), np.uint8), p, p, [], scale, screen)
        c = (p + 0.5) * scale - 0.5
        row = out[int(round(c[1])), :, :]
        ring = np.nonzero((np.abs(row.astype(int) - RING_RGB).max(axis=1) < 60)
                          & (np.arange(w) > c[0]))[0]
        assert ring.size * screen >= LINE_PX - 0.5, (h, ring)
        yellow = cv2.inRange(out, np.array([150, 130, 0]), np.array([255, 255, 80]))
        v, u = np.nonzero(yellow)
        nearest = np.hypot(u - c[0], v - c[1]).min()
        assert nearest > ring.max() - c[0], (nearest, ring)


def test_the_picture_in_picture_moves_off_the_tip():
    """A tip behind the lower-left panel: that corner hides it, the upper-left does not;
    a narrow canvas caps the panel at half its width."""
    import math

    import viser.transforms as vtf

    from hvfc_viewer.app.camera_view import pip_panel
    from hvfc_viewer.app.pip_place import PIP_TIP_CLEARANCE, pip_hides, pip_in_corner, pip_share

    position, fov, aspect = np.array([0.0, -2.0, 0.5]), math.radians(50.0), 1.33
    R = vtf.SO3.from_x_radians(-math.pi / 2).as_matrix()  # looking along +y, z up
    share = pip_share("small", aspect, 640, 480)
    base = pip_panel(640, 480, position, R, fov, aspect, share)
    tip = position + 10.0 * (base.center - position)  # behind the panel's centre
    assert pip_hides(base, tip, position, fov, PIP_TIP_CLEARANCE)
    upper = pip_in_corner(base, "upper-left", R, fov, aspect)
    assert not pip_hides(upper, tip, position, fov, PIP_TIP_CLEARANCE)
    assert (R.T @ (upper.center - position))[1] < (R.T @ (base.center - position))[1]
    assert share == 0.36
    assert pip_share("small", 0.476, 640, 480) == pytest.approx(0.5 * 0.476 * 0.75)


def test_a_flat_plot_keeps_a_readable_range():
    from hvfc_viewer.app.plots import MIN_TOP, y_range

    assert y_range(np.full(50, 3.781), MIN_TOP["pixel"]) == (0.0, pytest.approx(4.1591))
    assert y_range(np.full(50, 0.02), MIN_TOP["pixel"]) == (0.0, 2.0)
    assert y_range(np.array([np.nan, 1.0]), 0.5) == (0.0, pytest.approx(1.1))


def test_zooming_onto_the_tip_never_hides_it_behind_the_picture_in_picture(served):
    """The view turned so that the tip sits where the lower-left panel is: the panel goes
    to another corner, and the page shows the tip outside it."""
    import math

    from page_probe import WORLD_TO_SCREEN_JS

    from hvfc_viewer.app.camera_view import ViewerPose

    app, browser = served
    context, page, _ = open_page(app, browser, {"width": 1280, "height": 720})
    try:
        view = view_of(app, page)
        assert view.pip_corner == "lower-left"
        tip = app.runner.latest().snapshot.x.copy()
        camera = view.client.camera
        position = tip + np.array([0.25, -0.35, 0.25])  # close: zoomed in onto the tip
        forward = (tip - position) / np.linalg.norm(tip - position)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        half = np.linalg.norm(tip - position) * math.tan(0.5 * camera.fov)
        look_at = tip + 0.6 * half * (camera.aspect * right + up)  # the tip lower left
        with view.client.atomic():
            ViewerPose(position, look_at, np.array([0.0, 0.0, 1.0]), camera.fov).apply(camera)
        wait_until(lambda: view.pip_corner != "lower-left", 20, "the panel in another corner")

        def tip_outside():
            x, y = page.evaluate(WORLD_TO_SCREEN_JS, [float(c) for c in tip])
            r = picture_rect(page, view)
            return not (r[0] <= x <= r[2] and r[1] <= y <= r[3]) and (x, y)

        x, y = wait_until(tip_outside, 20, "the page to show the tip outside the panel")
        left, top, width, height = page.evaluate(CANVAS_RECT_JS)
        assert x < left + 0.5 * width and y > top + 0.5 * height  # it is lower left
        page.screenshot(path=figure("page_zoomed.png"))
    finally:
        context.close()
