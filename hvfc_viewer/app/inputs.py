"""The pages' one input funnel: every message a browser sends passes `InputFunnel` before
viser handles it.

viser 1.1.1 trusts its browsers: a GUI update may set any key of a control's internal
state (`{"update_cb": []}` on a button breaks it for every browser until a restart), a
value is cast with the control's type (a string sent to a slider raises in viser's event
loop) and never checked against the control's range or options, and a message it cannot
decode closes the connection with a traceback. So the pages' servers (`software_gl.
viser_server`) decode each incoming message here first: a message that is not one a
browser of these pages sends, or whose fields are not of their declared types with finite
numbers of sane size, or a GUI update that sets anything but a control's `value`, or a
value that is not of the control's type, inside its range (`min`, `max`: the sliders'
ranges are the gains' and f_d's, control/law.py), among its options, or that sets a
disabled control, is refused: viser gets a `Refused` in its place, which no handler
takes. So the control keeps its admitted value in every browser; the sender's own copy is
set back to it (`snap_back`), the sender alone is told why (at most once per
NOTIFY_PERIOD) and the page records the reason (`report`). The page adds its own checks
per message type (`checks`: the gizmo's reach).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import viser
from viser import _messages

NOTIFY_PERIOD = 0.2  # [s] a browser is told of at most one refusal this often (all recorded)
COORD_MAX = 1e4  # [m] a point or direction a browser reports (camera, ray, gizmo): no larger
TEXT_MAX = 1000  # characters of a string a browser sends
PIXELS_MAX = 1 << 16  # a browser's canvas is at most this many pixels wide or tall
VALUE_SHOWN = 40  # characters of a refused value quoted in its reason

Check = Callable[[Any], "str | None"]  # a decoded message -> why it is refused, or None


@dataclasses.dataclass
class Refused:
    """Stands in for a refused message: no viser handler takes it. `snap_back` sets the
    sender's copy of what it tried to change back to the admitted state."""

    reason: str
    snap_back: Callable[[], None] | None = None


def shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= VALUE_SHOWN else text[:VALUE_SHOWN - 3] + "..."


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite(x: Any, bound: float = math.inf) -> bool:
    return _number(x) and math.isfinite(x) and abs(x) <= bound


def _vector(v: Any, n: int, bound: float = COORD_MAX, nonzero: bool = False):
    """`v` as a tuple of `n` floats, each finite and at most `bound` in size (and not all
    zero if `nonzero`), or None."""
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(_finite(x, bound) for x in v):
        return None
    if nonzero and not any(x != 0 for x in v):
        return None
    return tuple(float(x) for x in v)


def _text(s: Any, none: bool = False) -> bool:
    return (none and s is None) or (isinstance(s, str) and len(s) <= TEXT_MAX)


# -- the messages a browser of these pages sends, and their fields' checks ------------------
def _camera(m) -> str | None:
    for name, n, nonzero in (("wxyz", 4, True), ("position", 3, False),
                             ("look_at", 3, False), ("up_direction", 3, True)):
        v = _vector(getattr(m, name), n, nonzero=nonzero)
        if v is None:
            return f"camera: {name} {shown(getattr(m, name))} is not {n} finite numbers" \
                   + (", not all 0" if nonzero else "")
        setattr(m, name, v)
    if not (_finite(m.fov) and 0.0 < m.fov < math.pi):
        return f"camera: fov {shown(m.fov)} is not an angle in (0, pi)"
    for name in ("near", "far"):
        if not (_finite(getattr(m, name), COORD_MAX * 100) and getattr(m, name) > 0):
            return f"camera: {name} {shown(getattr(m, name))} is not a positive distance"
    for name in ("image_height", "image_width"):
        x = getattr(m, name)
        if not (_finite(x, PIXELS_MAX) and x >= 0 and float(x).is_integer()):
            return f"camera: {name} {shown(x)} is not a canvas size in pixels"
        setattr(m, name, int(x))
    return None


def _rays(m, what: str, optional: bool = False) -> str | None:
    for name in ("ray_origin", "ray_direction"):
        value = getattr(m, name)
        if optional and value is None:
            continue
        v = _vector(value, 3, nonzero=name == "ray_direction")
        if v is None:
            return f"{what}: {name} {shown(value)} is not a finite 3D " \
                   + ("direction" if name == "ray_direction" else "point")
        setattr(m, name, v)
    if not _text(m.modifier, none=True):
        return f"{what}: modifier {shown(m.modifier)} is not a key name"
    return None


def _pointer(m) -> str | None:
    points = {"click": 1, "rect-select": 2}.get(m.event_type) if isinstance(
        m.event_type, str) else None
    if points is None:
        return f"pointer: event {shown(m.event_type)} is not 'click' or 'rect-select'"
    if points == 1 and (m.ray_origin is None or m.ray_direction is None):
        return "click: it has no ray"
    screen = m.screen_pos
    if not isinstance(screen, (list, tuple)) or len(screen) != points:
        return f"pointer: screen_pos {shown(screen)} is not {points} point(s)"
    cast = [_vector(p, 2, bound=COORD_MAX) for p in screen]
    if any(p is None for p in cast):
        return f"pointer: screen_pos {shown(screen)} is not finite 2D points"
    m.screen_pos = tuple(cast)
    return _rays(m, "click", optional=points == 2)


def _node_click(m) -> str | None:
    if not (_text(m.name) and _text(m.owner)):
        return "click: not a scene node's name"
    if m.instance_index is not None and not (isinstance(m.instance_index, int)
                                             and not isinstance(m.instance_index, bool)
                                             and 0 <= m.instance_index < 1 << 31):
        return f"click: instance {shown(m.instance_index)} is not an index"
    screen = _vector(m.screen_pos, 2)
    if screen is None:
        return f"click: screen_pos {shown(m.screen_pos)} is not a finite 2D point"
    m.screen_pos = screen
    return _rays(m, "click")


def _gizmo(m) -> str | None:
    if not (_text(m.name) and _text(m.owner)):
        return "gizmo: not a scene node's name"
    for name, n, nonzero in (("wxyz", 4, True), ("position", 3, False)):
        v = _vector(getattr(m, name), n, nonzero=nonzero)
        if v is None:
            return f"gizmo: {name} {shown(getattr(m, name))} is not {n} finite numbers " \
                   f"of at most {COORD_MAX:g}" + (", not all 0" if nonzero else "")
        setattr(m, name, v)
    return None


def _names(m) -> str | None:
    return None if _text(m.name) and _text(m.owner) else "gizmo: not a scene node's name"


def _storage(m) -> str | None:
    ok = _text(m.request_uuid) and _text(m.error, none=True) and (
        m.value is None or isinstance(m.value, str))
    return None if ok else "local storage answer: not strings"


def _render(m) -> str | None:
    ok = isinstance(m.payload, bytes) and _text(m.render_uuid)
    return None if ok else "render answer: not bytes"


FIELD_CHECKS: dict[type, Check] = {
    _messages.ViewerCameraMessage: _camera,
    _messages.ScenePointerMessage: _pointer,
    _messages.SceneNodeClickMessage: _node_click,
    _messages.TransformControlsUpdateMessage: _gizmo,
    _messages.TransformControlsDragStartMessage: _names,
    _messages.TransformControlsDragEndMessage: _names,
    _messages.LocalStorageGetItemResponseMessage: _storage,
    _messages.GetRenderResponseMessage: _render,
}  # and GuiUpdateMessage (`admit_value`); any other type is refused


# -- a control's value -----------------------------------------------------------------
def label_of(handle) -> str:
    return str(getattr(handle._impl.props, "label", None) or handle._impl.uuid)


def admit_value(handle, value: Any) -> tuple[Any, str | None]:
    """(the value cast to the control's type, None) if `value` is one the control
    `handle` takes from a browser: of its type, finite, inside its range, among its
    options, and the control enabled; else (None, why not, naming the control)."""
    impl, name = handle._impl, label_of(handle)
    props, current = impl.props, impl.value
    if getattr(props, "disabled", False):
        return None, f"{name}: it is disabled"
    if impl.is_button:
        if value is not True:
            return None, f"{name}: a click is true, not {shown(value)}"
        return True, None
    options = getattr(props, "options", None)
    if options is not None:
        if not isinstance(value, str) or value not in options:
            return None, f"{name}: {shown(value)} is not one of {tuple(options)}"
        return value, None
    if isinstance(current, bool):
        if not isinstance(value, bool):
            return None, f"{name}: {shown(value)} is not true or false"
        return value, None
    if isinstance(current, str):
        if not _text(value):
            return None, f"{name}: {shown(value)} is not a text of at most {TEXT_MAX} characters"
        return value, None
    if isinstance(current, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(current):
            return None, f"{name}: {shown(value)} is not {len(current)} numbers"
        lo, hi = _per_item(props, "min", len(current)), _per_item(props, "max", len(current))
        cast = []
        for k, (c, x) in enumerate(zip(current, value, strict=True)):
            x, reason = _scalar(f"{name}[{k}]", type(c), x, lo[k], hi[k])
            if reason:
                return None, reason
            cast.append(x)
        return tuple(cast), None
    if _number(current):
        return _scalar(name, type(current), value, getattr(props, "min", None),
                       getattr(props, "max", None))
    return None, f"{name}: not an input this page takes from a browser"


def _per_item(props, key: str, n: int) -> tuple:
    bound = getattr(props, key, None)
    return tuple(bound) if isinstance(bound, (list, tuple)) else (bound,) * n


def _scalar(name: str, typ: type, x: Any, lo, hi) -> tuple[Any, str | None]:
    if not _number(x):
        return None, f"{name}: {shown(x)} is not a number"
    if not math.isfinite(x):
        return None, f"{name}: {shown(x)} is not a finite number"
    if typ is int:
        if not float(x).is_integer() or abs(x) > 2 ** 53:
            return None, f"{name}: {shown(x)} is not a whole number"
        x = int(x)
    else:
        x = float(x)
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        return None, f"{name}: {shown(x)} is outside its range [{lo:g}, {hi:g}]" \
            if lo is not None and hi is not None else f"{name}: {shown(x)} is out of range"
    return x, None


class InputFunnel:
    """One server's funnel (module docstring). `deserialize` stands in for viser's message
    class in its receive loop; `refused_from` runs, on viser's event loop, for each
    message refused, with the sender's id. `report(reason, client)` is where a refusal
    goes (default: a notification to the sender, `client` None when it is not told)."""

    def __init__(self) -> None:
        self.server: viser.ViserServer | None = None
        self.report: Callable[[str, viser.ClientHandle | None], None] = _notify
        self.checks: dict[type, Check] = {}  # the page's own, after the fields' checks
        self.taken = 0  # messages let through
        self.refused = 0  # messages refused
        self.last_reason: str | None = None
        self._told: dict[int, float] = {}  # client id -> monotonic time it was last told

    def attach(self, server: viser.ViserServer) -> None:
        """The server whose controls GUI updates are checked against (till then, refused)."""
        self.server = server

    # -- viser's receive loop -----------------------------------------------------------
    def deserialize(self, raw: bytes):
        """The message in `raw`, its fields checked (and cast), or a `Refused`."""
        try:
            message = _messages.Message.deserialize(raw)
        except Exception as exc:  # noqa: BLE001  (msgspec's, a missing field, an unknown type)
            return self._refuse(f"a message viser cannot decode ({type(exc).__name__})")
        try:
            if isinstance(message, _messages.GuiUpdateMessage):
                return self._gui_update(message)
            check = FIELD_CHECKS.get(type(message))
            if check is None:
                return self._refuse(f"a {type(message).__name__}, which these pages do "
                                    f"not take from a browser")
            reason = check(message) or (self.checks[type(message)](message)
                                        if type(message) in self.checks else None)
            if reason:
                return self._refuse(reason, self._gizmo_back(message))
        except Exception as exc:  # noqa: BLE001  (a check must not end the connection)
            return self._refuse(f"a {type(message).__name__} that could not be checked "
                                f"({type(exc).__name__}: {exc})")
        self.taken += 1
        return message

    def _refuse(self, reason: str, snap_back=None) -> Refused:
        self.refused += 1
        self.last_reason = reason
        return Refused(reason, snap_back)

    def _gui_update(self, message):
        uuid, updates = message.uuid, message.updates
        handle = self._control(uuid) if isinstance(uuid, str) else None
        if handle is None:
            return self._refuse(f"an update of {shown(uuid)}, which is no control of "
                                f"this page")
        name = label_of(handle)
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            keys = sorted(map(str, updates)) if isinstance(updates, dict) else shown(updates)
            return self._refuse(f"{name}: a browser may change only its value, not {keys}",
                                self._value_back(handle))
        value, reason = admit_value(handle, updates["value"])
        if reason:
            return self._refuse(reason, self._value_back(handle))
        message.updates = {"value": value}
        self.taken += 1
        return message

    def _control(self, uuid: str):
        """The GUI input `uuid`: the server's or a connected browser's own."""
        server = self.server
        if server is None:
            return None
        handle = server.gui._gui_input_handle_from_uuid.get(uuid)
        if handle is None:
            for client in server.get_clients().values():
                handle = client.gui._gui_input_handle_from_uuid.get(uuid)
                if handle is not None:
                    break
        return None if handle is None or handle._impl.removed else handle

    @staticmethod
    def _value_back(handle) -> Callable[[], None]:
        def back() -> None:  # the admitted value, to the browsers that show this control
            impl = handle._impl
            if not impl.is_button and not impl.removed:
                impl.gui_api._websock_interface.queue_message(
                    _messages.GuiUpdateMessage(impl.uuid, {"value": impl.value}))
        return back

    def _gizmo_back(self, message) -> Callable[[], None] | None:
        server = self.server
        if (server is None or not isinstance(message, _messages.TransformControlsUpdateMessage)
                or message.owner != ""):
            return None
        handle = server.scene._handle_from_transform_controls_name.get(message.name)
        if handle is None:
            return None

        def back() -> None:  # where the server has it
            server._websock_server.queue_message(_messages.SetPositionMessage(
                handle.name, tuple(float(x) for x in handle.position)))
        return back

    # -- viser's event loop -------------------------------------------------------------
    def refused_from(self, client_id: int, refused: Refused) -> None:
        """Set the sender's copy back, and report the refusal (the sender told at most
        once per NOTIFY_PERIOD)."""
        if refused.snap_back is not None:
            refused.snap_back()
        client = self.server.get_clients().get(client_id) if self.server else None
        now = time.monotonic()
        if client is not None and now - self._told.get(client_id, -math.inf) < NOTIFY_PERIOD:
            client = None
        if client is not None:
            self._told[client_id] = now
            if len(self._told) > 1024:  # browsers long gone
                for cid in [c for c, t in self._told.items() if now - t > NOTIFY_PERIOD]:
                    del self._told[cid]
        self.report(refused.reason, client)


def _notify(reason: str, client: viser.ClientHandle | None) -> None:
    if client is not None:
        try:
            client.add_notification("Refused", reason, color="red", auto_close_seconds=6.0)
        except Exception:  # noqa: BLE001  (the browser has gone)
            pass
