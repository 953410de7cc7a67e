"""Tests for the headless viser websocket test client (tests/viser_client.py), against a
real, minimal viser server: no browser involved."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
import viser
from viser_client import ViserTestClient, decode_frame, free_port, matching

RAY_ORIGIN = (0.125, -0.25, 3.0)
_DIR = np.array([0.01, 0.02, -1.0])
RAY_DIRECTION = tuple(float(x) for x in _DIR / np.linalg.norm(_DIR))


class Recorder:
    """Thread-safe list of callback events with a blocking wait."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.items: list[Any] = []

    def __call__(self, item: Any) -> None:
        with self._cond:
            self.items.append(item)
            self._cond.notify_all()

    def wait(self, n: int = 1, timeout: float = 5.0) -> list[Any]:
        with self._cond:
            if not self._cond.wait_for(lambda: len(self.items) >= n, timeout):
                raise AssertionError(f"expected {n} callback events, got {self.items!r}")
            return list(self.items)


class App:
    """The minimal viser app under test, with every callback recorded."""

    def __init__(self) -> None:
        self.server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
        self.slider = self.server.gui.add_slider(
            "Gain", min=0.0, max=10.0, step=0.5, initial_value=2.0
        )
        self.button = self.server.gui.add_button("Reset")
        self.image = self.server.scene.add_image(
            "/cam/img", np.full((4, 6, 3), 128, np.uint8), render_width=1.0, render_height=1.5
        )
        self.gizmo = self.server.scene.add_transform_controls("/gizmo", scale=0.5)

        self.slider_events = Recorder()
        self.button_events = Recorder()
        self.click_events = Recorder()
        self.gizmo_events = Recorder()
        self.slider.on_update(lambda e: self.slider_events((e.client_id, e.target.value)))
        self.button.on_click(lambda e: self.button_events(e.client_id))
        self.image.on_click(
            lambda e: self.click_events(
                (e.client_id, e.ray_origin, e.ray_direction, e.screen_pos, e.instance_index)
            )
        )

        # async: awaited on the event loop, so phases are recorded in order.
        @self.gizmo.on_update
        async def _(e: viser.TransformControlsEvent) -> None:
            self.gizmo_events((e.phase, tuple(e.target.position), tuple(e.target.wxyz)))

    def client_ids(self) -> list[int]:
        return list(self.server.get_clients())


@pytest.fixture
def app() -> Iterator[App]:
    a = App()
    yield a
    a.server.stop()


@pytest.fixture
def client(app: App) -> Iterator[ViserTestClient]:
    with ViserTestClient(app.server.get_port(), timeout=5.0) as c:
        yield c


def _wait_until(condition, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def test_initial_gui_and_scene_arrive(app: App, client: ViserTestClient) -> None:
    # The constructor waited for the end of the replay, so everything is already in.
    assert client.count("ReplayDoneMessage") == 1
    assert client.gui_id("Gain", timeout=0) == app.slider._impl.uuid
    assert client.gui_id("Reset", timeout=0) == app.button._impl.uuid
    slider = client.gui_element("Gain")
    assert slider["type"] == "GuiSliderMessage"
    assert slider["value"] == 2.0
    assert (slider["props"]["min"], slider["props"]["max"], slider["props"]["step"]) == (0, 10, 0.5)
    assert client.gui_element("Reset")["type"] == "GuiButtonMessage"
    with pytest.raises(KeyError, match="no GUI element labelled 'Nope'"):
        client.gui_id("Nope", timeout=0)

    names = client.scene_node_names()
    assert {"/cam/img", "/gizmo", "/WorldAxes"} <= names
    assert "/cam" not in names  # auto-created parent frame: "virtual"
    assert "/cam" in client.scene_node_names(include_virtual=True)
    assert client.scene_node("/gizmo")["type"] == "TransformControlsMessage"
    assert client.scene_node("/gizmo")["props"]["scale"] == 0.5

    (image_msg,) = client.messages("ImageMessage")
    assert image_msg["name"] == "/cam/img"
    assert image_msg["props"]["_format"] == "jpeg"  # "auto" -> JPEG for RGB
    assert image_msg["props"]["render_height"] == 1.5
    decoded = cv2.imdecode(np.frombuffer(image_msg["props"]["_data"], np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (4, 6, 3)
    assert np.abs(decoded.astype(int) - 128).max() <= 3

    # Sending the camera message is what makes the server count us as connected.
    assert _wait_until(lambda: len(app.client_ids()) == 1)


def test_image_update_is_received_and_decodes(app: App, client: ViserTestClient) -> None:
    def image_data_update(m: dict) -> bool:
        return (m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/cam/img"
                and "_data" in m["updates"])

    rgb = np.zeros((8, 10, 3), np.uint8)
    rgb[...] = (200, 50, 10)
    mark = client.mark()
    app.image.image = rgb
    update = client.wait_for(image_data_update, since=mark)
    bgr = cv2.imdecode(np.frombuffer(update["updates"]["_data"], np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape == (8, 10, 3)
    assert np.abs(bgr[..., ::-1].astype(int) - rgb).max() <= 8  # JPEG is lossy
    assert client.scene_node("/cam/img")["props"]["_data"] == update["updates"]["_data"]

    # RGBA switches "auto" to PNG: a _format update, then lossless data.
    rgba = np.random.default_rng(0).integers(0, 256, (5, 7, 4), dtype=np.uint8)
    mark = client.mark()
    app.image.image = rgba
    update = client.wait_for(image_data_update, since=mark)
    client.wait_for(
        lambda m: m["name"] == "/cam/img" and m["updates"].get("_format") == "png", since=mark
    )
    bgra = cv2.imdecode(np.frombuffer(update["updates"]["_data"], np.uint8), cv2.IMREAD_UNCHANGED)
    assert bgra.shape == (5, 7, 4)
    np.testing.assert_array_equal(cv2.cvtColor(bgra, cv2.COLOR_BGRA2RGBA), rgba)
    assert client.scene_node("/cam/img")["props"]["_format"] == "png"


def test_binary_buffers_decode_to_numpy(app: App, client: ViserTestClient) -> None:
    # 5x3 float16 points = 30 bytes, so the colors buffer needs alignment padding.
    points = np.arange(15, dtype=np.float32).reshape(5, 3) * 0.25
    colors = np.arange(15, dtype=np.uint8).reshape(5, 3) * 10
    mark = client.mark()
    app.server.scene.add_point_cloud("/pc", points=points, colors=colors, point_size=0.02)
    msg = client.wait_for(matching("PointCloudMessage", name="/pc"), since=mark)
    got_points, got_colors = msg["props"]["points"], msg["props"]["colors"]
    assert got_points.dtype == np.float16 and got_colors.dtype == np.uint8
    np.testing.assert_array_equal(got_points.reshape(5, 3), points)
    np.testing.assert_array_equal(got_colors.reshape(5, 3), colors)
    assert "/pc" in client.scene_node_names()

    app.server.scene.remove_by_name("/pc")
    client.wait_for(matching("RemoveSceneNodeMessage", name="/pc"), since=mark)
    assert "/pc" not in client.scene_node_names()


def test_slider_value_reaches_server_handle_and_callback(
    app: App, client: ViserTestClient
) -> None:
    client.send_gui_value("Gain", 7.5)
    (client_id, value), = app.slider_events.wait(1)
    assert value == 7.5
    assert app.slider.value == 7.5
    assert client_id in app.client_ids()

    # The browser's JS numbers arrive as msgpack ints; the server casts to float.
    client.send_gui_value(app.slider._impl.uuid, 3)
    assert app.slider_events.wait(2)[1][1] == 3.0
    assert isinstance(app.slider.value, float) and app.slider.value == 3.0
    assert client.gui_element("Gain")["value"] == 3


def test_button_click_fires_callback(app: App, client: ViserTestClient) -> None:
    client.click_button("Reset")
    (client_id,) = app.button_events.wait(1)
    assert client_id in app.client_ids()
    client.click_button("Reset")
    assert len(app.button_events.wait(2)) == 2
    with pytest.raises(ValueError, match="not a button"):
        client.click_button("Gain")


def test_scene_node_click_reaches_on_click_with_same_ray(
    app: App, client: ViserTestClient
) -> None:
    client.click_scene_node("/cam/img", RAY_ORIGIN, RAY_DIRECTION, screen_pos=(0.25, 0.75))
    (client_id, origin, direction, screen_pos, instance_index), = app.click_events.wait(1)
    assert client_id in app.client_ids()
    np.testing.assert_allclose(origin, RAY_ORIGIN, atol=1e-6, rtol=0)
    np.testing.assert_allclose(direction, RAY_DIRECTION, atol=1e-6, rtol=0)
    np.testing.assert_allclose(screen_pos, (0.25, 0.75), atol=1e-6, rtol=0)
    assert instance_index is None
    # Like the browser, refuse nodes without click bindings.
    with pytest.raises(ValueError, match="not clickable"):
        client.click_scene_node("/gizmo", RAY_ORIGIN, RAY_DIRECTION)


def test_transform_controls_drag_phases_and_final_pose(
    app: App, client: ViserTestClient
) -> None:
    positions = [(0.1, 0.0, 0.0), (0.2, 0.1, 0.0), (0.3, 0.2, 0.05)]
    half = np.deg2rad(30.0) / 2
    wxyz = (float(np.cos(half)), 0.0, 0.0, float(np.sin(half)))
    client.drag_transform_controls("/gizmo", positions, wxyz=wxyz)
    events = app.gizmo_events.wait(len(positions) + 2)
    assert [phase for phase, _, _ in events] == ["start", "update", "update", "update", "end"]
    for (_, pos, _), expected in zip(events[1:-1], positions, strict=True):
        np.testing.assert_allclose(pos, expected, atol=1e-9)
    np.testing.assert_allclose(events[-1][1], positions[-1], atol=1e-9)  # "end" pose
    np.testing.assert_allclose(app.gizmo.position, positions[-1], atol=1e-9)
    np.testing.assert_allclose(app.gizmo.wxyz, wxyz, atol=1e-9)
    assert client.scene_node("/gizmo")["position"] == list(positions[-1])

    # release=False leaves the drag open until release_transform_controls().
    client.drag_transform_controls("/gizmo", [(1.0, 2.0, 3.0)], release=False)
    events = app.gizmo_events.wait(7)
    assert [phase for phase, _, _ in events[5:]] == ["start", "update"]
    client.release_transform_controls("/gizmo")
    assert app.gizmo_events.wait(8)[-1][0] == "end"
    np.testing.assert_allclose(app.gizmo.position, (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="not transform controls"):
        client.drag_transform_controls("/cam/img", [(0.0, 0.0, 0.0)])


def test_bad_messages_and_timeouts_fail_clearly(app: App, client: ViserTestClient) -> None:
    # A message viser can't decode would kill the connection server-side: caught locally.
    with pytest.raises(ValueError, match="could not decode GuiUpdateMessage"):
        client.send_message("GuiUpdateMessage", uuid=client.gui_id("Gain"), updates={}, bogus=1)
    with pytest.raises(ValueError, match="could not decode NoSuchMessage"):
        client.send_message("NoSuchMessage")
    with pytest.raises(TimeoutError, match=r"no message matching matching\('NoSuchMessage'\)"):
        client.wait_for("NoSuchMessage", timeout=0.1)
    # ...and the connection is still good.
    client.send_gui_value("Gain", 9.0)
    assert app.slider_events.wait(1)[0][1] == 9.0
    assert client.connected


def test_decode_frame_rejects_truncated_frames() -> None:
    with pytest.raises(ValueError, match="16-byte header"):
        decode_frame(b"\x00" * 8)
    with pytest.raises(ValueError, match="compressed bytes"):
        decode_frame((10).to_bytes(8, "little") + (99).to_bytes(8, "little") + b"xx")


def test_clean_shutdown_leaves_no_client_threads() -> None:
    before = set(threading.enumerate())
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    server.gui.add_button("Reset")
    client = ViserTestClient(server.get_port(), timeout=5.0)
    assert client.gui_id("Reset")
    owned = client.owned_threads()
    assert owned and all(t.is_alive() for t in owned)
    assert _wait_until(lambda: len(server.get_clients()) == 1)

    client.close()
    client.close()  # idempotent
    assert not client.connected
    assert [t.name for t in owned if t.is_alive()] == []
    assert _wait_until(lambda: len(server.get_clients()) == 0)

    t0 = time.monotonic()
    server.stop()
    assert time.monotonic() - t0 < 5.0

    def leftover_threads() -> list[str]:
        # Anything new still alive, except viser's own callback pool (shut down with
        # wait=False, so its idle workers may linger briefly; not ours either way).
        return [t.name for t in threading.enumerate()
                if t not in before and not t.name.startswith("ThreadPoolExecutor")]

    assert _wait_until(lambda: not leftover_threads(), 2.0), leftover_threads()


def test_server_stop_is_reported_not_hung() -> None:
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    client = ViserTestClient(server.get_port(), timeout=5.0)
    try:
        t0 = time.monotonic()
        server.stop()
        assert time.monotonic() - t0 < 5.0
        with pytest.raises(ConnectionError, match="closed by the server"):
            client.wait_for("NoSuchMessage", timeout=5.0)
        assert time.monotonic() - t0 < 5.0
        with pytest.raises(ConnectionError, match="cannot send ViewerCameraMessage"):
            client.send_camera()
    finally:
        client.close()
    assert not any(t.is_alive() for t in client.owned_threads())
