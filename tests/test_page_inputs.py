"""The page's input funnel (hvfc_viewer/app/inputs.py): whatever a browser sends, each input
is taken (and the loop's state stays in range) or refused with a reason naming the control;
no traceback, no control broken for the other browsers, the loop runs on; and a browser
leaves nothing behind, whatever the moment it leaves."""

import asyncio
import contextlib
import gc
import math
import threading
import time

import msgpack
import numpy as np
import pytest
from conftest import wait_until
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from viser_client import ViserTestClient, free_port

from hvfc_viewer.app.inputs import InputFunnel, Refused, admit_value, label_of
from hvfc_viewer.app.labels import PAUSE_LABEL, RESUME_LABEL
from hvfc_viewer.app.page import GIZMO_REACH, IMAGE_NODE, App
from hvfc_viewer.app.recorder import RECORD_LABEL
from hvfc_viewer.control.law import F_D_RANGE, GAIN_MAX
from hvfc_viewer.control.layout import LAW_NAMES

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection:UserWarning")

# viser 1.1.1 sets any key of a GUI update on the control's internal state
STATE_KEYS = ("update_cb", "sync_cb", "removed", "props", "is_button", "uuid", "gui_api",
              "update_timestamp", "parent_container_id", "hold_cbs_from_freq")


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    a = App(port=free_port(), records_root=tmp_path_factory.mktemp("records")).start()
    yield a
    a.stop()


@pytest.fixture(scope="module")
def browser(app):
    """A browser connected for the whole module (its own controls are fuzzed too)."""
    with ViserTestClient(app.port) as c:
        c.scene_node(IMAGE_NODE, timeout=10.0)
        view = wait_until(lambda: next(iter(app.views.all()), None), what="its view")
        yield c, view


def controls(app, view):
    """label -> handle of every input of the page a browser can change: the shared ones
    and this browser's own (but the record button, which writes records)."""
    handles = list(app.server.gui._gui_input_handle_from_uuid.values())
    handles += list(view.client.gui._gui_input_handle_from_uuid.values())
    return {h._impl.props.label: h for h in handles if h._impl.props.label != RECORD_LABEL}


def intact(handle, kind) -> bool:
    """The control's state is as viser made it: callbacks callable, not removed, its value
    of its type."""
    impl = handle._impl
    return (isinstance(impl.update_cb, list) and all(callable(cb) for cb in impl.update_cb)
            and (impl.sync_cb is None or callable(impl.sync_cb)) and impl.removed is False
            and type(impl.value) is kind and type(impl.props).__name__.endswith("Props"))


def inject(app, client_id: int, message: dict):
    """Deliver `message` as browser `client_id`'s websocket would (the funnel's decode,
    then the server's and the connection's handlers, on viser's event loop); return what
    the funnel made of it."""
    ws = app.server._websock_server
    decoded = app.inputs.deserialize(msgpack.packb(message, use_bin_type=True))
    connection = app.server.get_clients()[client_id]._websock_connection

    async def handle():
        await ws._handle_incoming_message(client_id, decoded)
        await connection._handle_incoming_message(client_id, decoded)

    asyncio.run_coroutine_threadsafe(handle(), ws._background_event_loop).result(10)
    return decoded


def loop_caught_up(app) -> None:
    """Wait until the loop has applied every command queued before this call."""
    done = threading.Event()
    app.runner.submit(lambda _loop: done.set())
    assert done.wait(5.0), "the loop stopped taking commands"


def in_range(app) -> list[str]:
    """What of the loop's state is out of its admissible range (empty: all in range)."""
    loop, bad = app.loop, []
    if not F_D_RANGE[0] <= loop.f_d <= F_D_RANGE[1]:
        bad.append(f"f_d {loop.f_d}")
    for name, hi in GAIN_MAX.items():
        value = np.atleast_1d(getattr(loop.gains, name))
        if not (np.all(np.isfinite(value)) and np.all(value > 0)
                and np.all(value <= np.asarray(hi) * (1 + 1e-12))):
            bad.append(f"{name} {value}")
    if loop.law_name not in LAW_NAMES:
        bad.append(f"law {loop.law_name}")
    return bad


# -- the funnel on its own -------------------------------------------------------------
def test_a_control_takes_values_of_its_type_inside_its_range_only(app):
    f_d, law = app.controls.sliders["f_d"], app.controls.law
    assert (f_d._impl.props.min, f_d._impl.props.max) == F_D_RANGE
    assert app.controls.sliders["K_v"]._impl.props.max == math.log10(GAIN_MAX["K_v"])  # (log)
    assert admit_value(f_d, 12) == (12.0, None)
    for bad, why in ((200.0, "outside"), (1e308, "outside"), (0.0, "outside"),
                     (float("nan"), "finite"), (float("inf"), "finite"), ("abc", "number"),
                     (True, "number"), (None, "number"), ([1.0], "number")):
        value, reason = admit_value(f_d, bad)
        assert value is None and reason.startswith("f_d [N]: ") and why in reason
    assert admit_value(law, "pvfc") == ("pvfc", None)
    assert "law: 'abc' is not one of" in admit_value(law, "abc")[1]
    assert admit_value(app.controls.pause, True) == (True, None)
    assert "pause" in admit_value(app.controls.pause, "x")[1]
    assert "occlusion" in admit_value(app.controls.occlusion, 1)[1]


def test_what_no_browser_sends_is_refused_without_a_server():
    funnel = InputFunnel()  # not attached: no control is known
    raw = msgpack.packb({"type": "GuiUpdateMessage", "uuid": "x", "updates": {"value": 1}})
    assert isinstance(funnel.deserialize(raw), Refused)
    for junk in (b"", b"\xc1", msgpack.packb([1, 2]), msgpack.packb({"type": "Nope"}),
                 msgpack.packb({"type": "ViewerCameraMessage"}),
                 msgpack.packb({"type": "ResetGuiMessage"}),
                 msgpack.packb({"type": "GuiFormDirtyMessage", "uuid": "x"})):
        assert isinstance(funnel.deserialize(junk), Refused), junk
    assert funnel.refused == 8 and funnel.taken == 0


# -- through the websocket: the defects as found -----------------------------------------
def notifications(client, since=0):
    return [m["props"]["body"] for m in client.messages("NotificationShowMessage", since=since)]


@pytest.mark.parametrize("label, bad, why", [
    ("f_d [N]", 200.0, "outside its range [0.5, 30]"), ("f_d [N]", 1e308, "outside"),
    ("K_s", 1e308, "outside"), ("K_v", 1e6, "outside"), ("k_f", 50, "outside"),
    ("f_d [N]", "abc", "not a number"), ("law", "abc", "not one of"),
    ("gizmo link", "panda_link9", "not one of"), ("target", "abc", "not one of")])
def test_a_refused_value_snaps_back_in_every_browser_and_only_its_sender_is_told(
        app, browser, capfd, label, bad, why):
    a, _ = browser
    handle = controls(app, browser[1])[label]
    before, n = handle.value, len(app.refused)
    with ViserTestClient(app.port) as b:
        marks = a.mark(), b.mark()
        time.sleep(NOTIFY_GAP)
        a.send_gui_value(label, bad)
        wait_until(lambda: notifications(a, marks[0]), what="the sender to be told")
        said = notifications(a, marks[0])[0]
        assert said.startswith(label) and why in said and app.refused[n] == said
        assert label in app.controls.status.content or wait_until(
            lambda: said in app.controls.status.content, what="the status line")
        uuid = a.gui_id(label)
        wait_until(lambda: a.gui_element(uuid)["value"] == before, what="the snap back")
        time.sleep(0.2)
        assert b.gui_element(uuid)["value"] == before  # the other browser never saw it
        assert notifications(b, marks[1]) == []
    assert handle.value == before and not in_range(app)
    assert app.runner.alive and not app.runner.errors
    assert "Traceback" not in capfd.readouterr().err


NOTIFY_GAP = 0.25  # [s] more than the funnel's NOTIFY_PERIOD: the next refusal is told


@pytest.mark.parametrize("label, updates", [
    ("pause", {"update_cb": []}), ("reset", {"removed": True}),
    ("K_v", {"sync_cb": "x"}), ("law", {"props": 5}),
    ("K_I", {"value": 3.0, "update_cb": None})])
def test_a_browser_may_change_a_controls_value_and_nothing_else(app, browser, capfd, label,
                                                                 updates):
    a, view = browser
    handle = controls(app, view)[label]
    kind = type(handle._impl.value)
    time.sleep(NOTIFY_GAP)
    mark = a.mark()
    a.send_message("GuiUpdateMessage", uuid=a.gui_id(label), updates=updates)
    wait_until(lambda: notifications(a, mark), what="the refusal")
    assert notifications(a, mark)[0].startswith(f"{label}: a browser may change only its value")
    assert intact(handle, kind)
    # the control still works, for every browser
    with ViserTestClient(app.port) as b:
        if label in ("pause", "reset"):
            t0 = app.runner.latest().snapshot.t
            b.click_button(label)
            if label == "pause":
                wait_until(lambda: app.runner.latest().paused, what="pause")
                b.click_button("resume")
                wait_until(lambda: not app.runner.latest().paused, what="resume")
            else:
                wait_until(lambda: app.runner.latest().snapshot.t < t0, what="the reset")
        elif label == "law":
            b.send_gui_value("law", "pvfc")
            wait_until(lambda: app.loop.law_name == "pvfc", what="the law")
            b.send_gui_value("law", "hvfc")
            wait_until(lambda: app.loop.law_name == "hvfc", what="the law back")
        else:
            value = 11.0 if label == "K_v" else 7.0
            b.send_gui_value(label, math.log10(value))  # (a log-scale slider)
            wait_until(lambda: np.allclose(getattr(app.loop.gains, label), value))
            b.send_gui_value(label, math.log10(10.0))
    assert app.runner.alive and not app.runner.errors
    assert "Traceback" not in capfd.readouterr().err


def test_gizmo_drags_beyond_reach_or_not_finite_are_refused(app, browser, capfd):
    a, _ = browser
    grab = app.runner.latest().grab_point
    time.sleep(NOTIFY_GAP)
    mark, n = a.mark(), app.inputs.refused
    far = grab + [GIZMO_REACH + 1.0, 0.0, 0.0]
    a.drag_transform_controls("/gizmo", [far], release=False)
    wait_until(lambda: notifications(a, mark), what="the refusal")
    assert "gizmo" in notifications(a, mark)[0] and "from the point it pulls" in \
        notifications(a, mark)[0]
    a.send_message("TransformControlsUpdateMessage", name="/gizmo", owner="",
                   wxyz=[1.0, 0.0, 0.0, 0.0], position=[float("nan"), 0.0, 0.0])
    a.release_transform_controls("/gizmo")
    wait_until(lambda: app.inputs.refused >= n + 2, what="both refusals")
    time.sleep(0.2)
    assert np.linalg.norm(app.runner.latest().spring_force) == 0.0
    assert np.all(np.isfinite(app.mirror.gizmo.position))
    assert app.runner.alive and "Traceback" not in capfd.readouterr().err


def test_bad_camera_clicks_and_undecodable_messages_end_nothing(app, browser, capfd):
    a, view = browser
    n = app.inputs.refused
    for camera in ({"fov": float("nan")}, {"position": (1e300, 0.0, 0.0)},
                   {"wxyz": (0.0, 0.0, 0.0, 0.0)}, {"image_height": -5}):
        a.send_camera(**camera)
    a.send_message("ScenePointerMessage", event_type="click", ray_origin=None,
                   ray_direction=None, screen_pos=[[0.5, 0.5]], modifier=None)
    a._ws.send(msgpack.packb({"type": "ScenePointerMessage", "event_type": "click",
                              "ray_origin": "x", "ray_direction": [0, 0, 1],
                              "screen_pos": [[0.5, 0.5]], "modifier": None}))
    a._ws.send(b"\x93\x01\x02")  # msgpack, but no message
    a._ws.send(msgpack.packb({"type": "GuiUpdateMessage", "uuid": 5, "updates": []}))
    wait_until(lambda: app.inputs.refused >= n + 8, what="eight refusals")
    assert math.isfinite(view.client.camera.fov) and np.all(
        np.abs(view.client.camera.position) < 1e4)
    mark = a.mark()  # the connection is still up and served
    a.wait_for(lambda m: m["type"] == "SceneNodeUpdateMessage" and m["name"] == IMAGE_NODE,
               since=mark, timeout=5.0)
    assert app.runner.alive and "Traceback" not in capfd.readouterr().err


# -- fuzzed ------------------------------------------------------------------------------
LEAF = (st.none() | st.booleans() | st.integers(-2 ** 63, 2 ** 64 - 1)
        | st.floats(allow_nan=True, allow_infinity=True) | st.floats(-100.0, 100.0)
        | st.text(max_size=12) | st.binary(max_size=8))
ANY_VALUE = st.recursive(LEAF, lambda inner: st.lists(inner, max_size=4)
                         | st.dictionaries(st.text(max_size=6), inner, max_size=3),
                         max_leaves=8)
EXTRA_KEYS = st.dictionaries(st.sampled_from(STATE_KEYS) | st.text(max_size=8), ANY_VALUE,
                             max_size=2)


def valid_values(handle):
    """Values the control takes: the fuzz reaches the accepted side too."""
    impl = handle._impl
    options = getattr(impl.props, "options", None)
    if impl.is_button:
        return st.just(True)
    if options is not None:
        return st.sampled_from(tuple(options))
    if isinstance(impl.value, bool):
        return st.booleans()
    if isinstance(impl.value, int):
        return st.integers(0, 1000)
    if isinstance(impl.value, tuple):
        n = len(impl.value)
        return st.lists(st.floats(-10.0, 700.0), min_size=n, max_size=n)
    lo, hi = impl.props.min, impl.props.max
    return st.floats(lo, hi) if lo is not None and hi is not None else st.floats(-1e3, 1e3)


@st.composite
def gui_updates(draw, handles):
    """(label, updates): any value or one the control takes, extra keys or none, or no
    value at all."""
    label = draw(st.sampled_from(sorted(handles)))
    value = draw(valid_values(handles[label]) if draw(st.booleans()) else ANY_VALUE)
    extra = draw(EXTRA_KEYS)
    return label, ({"value": value, **extra} if draw(st.integers(0, 4)) else extra)


TOGGLED = {PAUSE_LABEL: RESUME_LABEL, RESUME_LABEL: PAUSE_LABEL}  # one button, two labels


def fuzz_one(app, view, label, updates):
    handles = controls(app, view)
    handle = handles[label] if label in handles else handles[TOGGLED[label]]
    label = label_of(handle)
    kinds = {name: type(h._impl.value) for name, h in handles.items()}
    n = app.inputs.refused
    decoded = inject(app, view.client.client_id,
                     {"type": "GuiUpdateMessage", "uuid": handle._impl.uuid,
                      "updates": updates})
    loop_caught_up(app)
    if isinstance(decoded, Refused):
        # (the refusal names the control, and a vector control's element: "label[k]: ")
        assert app.inputs.refused == n + 1 and app.refused[-1].startswith(
            (f"{label}: ", f"{label}[")), \
            (label, updates, app.refused[-1])
    else:
        assert set(updates) == {"value"}
        assert handle._impl.value == decoded.updates["value"] or handle._impl.is_button \
            or label == "target"  # (an ellipse refused: back to click)
    assert not in_range(app), (label, updates, in_range(app))
    for name, h in handles.items():
        assert intact(h, kinds[name]), name
    assert app.runner.alive and not app.runner.errors, app.runner.errors


def run_fuzz(app, browser, examples):
    _, view = browser
    # (the help's close button lives only while its modal is open: the fuzz's controls are
    # the page's without it, whatever a test before left open)
    app.controls.help.close(view.client.client_id)
    @settings(max_examples=examples, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(gui_updates(controls(app, view)))
    def fuzz(drawn):
        fuzz_one(app, view, *drawn)

    try:
        fuzz()
    finally:
        view.leave_camera_view()
        app.controls.help.close(view.client.client_id)
        app.runner.set_paused(False)
    t0 = app.runner.latest().snapshot.t
    wait_until(lambda: app.runner.latest().snapshot.t > t0 + 0.1, what="the loop running")


def test_every_control_fuzzed_a_little(app, browser, capfd):
    run_fuzz(app, browser, 50)
    assert "Traceback" not in capfd.readouterr().err


@pytest.mark.slow
def test_every_control_fuzzed(app, browser, capfd):
    run_fuzz(app, browser, 1000)
    assert "Traceback" not in capfd.readouterr().err


@pytest.mark.parametrize("seed", range(3))
def test_fuzzed_values_through_the_websocket(app, browser, capfd, seed):
    """A smaller batch through the real websocket: each value refused (told, the
    control's value kept) or taken; other browsers' controls intact, the loop running."""
    import random

    a, view = browser
    rnd = random.Random(seed)
    labels = sorted(set(controls(app, view)) - {"reset", "pause", "camera view (through "
                                                "the eye-to-hand camera)"})
    values = [None, True, 0, -1, 2 ** 62, 1e308, float("nan"), float("-inf"), "abc", "",
              [1.0, 2.0], {"a": 1}, 3.5, 0.75]
    n = app.inputs.refused + app.inputs.taken
    for _ in range(40):
        label = rnd.choice(labels)
        updates = {"value": rnd.choice(values)}
        if rnd.random() < 0.3:
            updates[rnd.choice(STATE_KEYS)] = rnd.choice(values)
        a.send_message("GuiUpdateMessage", uuid=a.gui_id(label), updates=updates)
    wait_until(lambda: app.inputs.refused + app.inputs.taken >= n + 40, what="all 40 seen")
    loop_caught_up(app)
    assert not in_range(app)
    with ViserTestClient(app.port) as b:  # a new browser finds every control as it was
        for label, h in controls(app, view).items():
            if h._impl.gui_api is app.server.gui and not h._impl.is_button:
                assert b.gui_element(b.gui_id(label))["value"] == pytest.approx(h.value)
    assert app.runner.alive and not app.runner.errors
    assert "Traceback" not in capfd.readouterr().err


# -- connections -------------------------------------------------------------------------
def test_a_browser_that_leaves_before_its_view_is_made_leaves_none(app):
    class Gone:  # a browser viser has already let go of
        client_id = 10 ** 9

    app.views._disconnect(Gone())  # its disconnect came first
    app.views._connect(Gone())
    assert app.views.get(Gone.client_id) is None and Gone.client_id not in app.views._gone


def test_quick_connections_leave_no_view_behind(app, browser):
    before = len(app.views.all())
    for k in range(40):
        c = ViserTestClient(app.port, wait_for_replay=False)
        if k % 2:
            with contextlib.suppress(TimeoutError, ConnectionError):
                c.wait_for("ReplayDoneMessage", timeout=2.0)
        c.close()
    wait_until(lambda: len(app.views.all()) == before and len(app.server.get_clients())
               == before, what="every view gone", timeout=20)
    assert len(app.views._gone) <= 40
    # the server's startup heap is out of the collector's reach, and the memory freed after
    # the browsers left goes back to the system (`app/heap.py`)
    assert gc.get_freeze_count() > 10_000
    if app.memory_trim.can_trim:
        wait_until(lambda: app.memory_trim.trims >= 1, what="a memory trim", timeout=10)
