"""A small headless websocket client for viser 1.1.1, for tests that drive a viser app
without a browser.

viser ships no Python client. This one speaks the same protocol as the bundled browser
client (``viser/client/src/WebsocketClientWorker.ts``):

* Connect to ``ws://HOST:PORT`` with the single subprotocol ``viser-v<viser.__version__>``.
  The server closes any other version with code 1002.
* Send a ``ViewerCameraMessage`` first: the server only registers the client (in
  ``server.get_clients()``, and as the ``client`` of GUI / click events) once it has one.
* Server -> client frames (``viser/infra/_infra.py::_message_producer``) are binary::

      [8 bytes] decompressed size of the msgpack payload (little-endian uint64)
      [8 bytes] compressed size N of the msgpack payload (little-endian uint64)
      [N bytes] zstd-compressed msgpack {"messages": [...], "timestampSec": float,
                                         "binaryBufferLengths": [int, ...]}
      [padding] to 8-byte alignment, then each binary buffer (each 8-byte aligned)

  numpy arrays inside a message are replaced by ``{"__binary_index": i, "dtype": "<f4"}``
  placeholders that point into the trailing buffers; they are decoded here to *flat*
  numpy arrays (as in the browser, which builds flat typed arrays). ``bytes`` fields
  (e.g. JPEG/PNG image data) are plain msgpack bin values.
* Like the browser, the client answers the server's ``LocalStorageGetItemRequestMessage``
  (here always "no such key"), so a server that paces its stream on these round trips
  keeps streaming to it (``answer_storage=False`` to stay silent, as a stuck page would).
* Client -> server messages are plain ``msgpack.encode(message)``: no header, no
  compression, one websocket binary frame per message. A message is a map of the message
  dataclass's fields plus ``"type": <class name>``.  The server decodes it with
  ``Message.deserialize``; an unknown type, an unknown field or a missing field raises
  inside the server's receive task and tears the whole connection down, so every outgoing
  message is checked locally against viser's own deserializer first.

Usage::

    with ViserTestClient(server.get_port()) as client:
        client.gui_id("Gain")                      # waits for the GUI element
        client.send_gui_value("Gain", 3.0)         # as a browser slider would
        client.click_button("Reset")
        client.click_scene_node("/cam/img", (0, 0, 1), (0, 0, -1))
        client.click_scene((0, 0, 1), (0, 0, -1), screen_pos=(0.5, 0.5))  # scene.on_click
        client.drag_transform_controls("/tc", [(0.1, 0, 0), (0.2, 0, 0)])
        mark = client.mark()
        ...                                        # change something on the server
        client.wait_for(matching("SceneNodeUpdateMessage", name="/cam/img"), since=mark)

Received messages are kept as dicts exactly as decoded (treat them as read-only).
"""

from __future__ import annotations

import copy
import re
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Collection, Sequence
from typing import Any

import msgpack
import numpy as np
import viser
import viser._messages as _vm
import zstandard
from viser.infra._messages import wire_field_names
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

__all__ = ["ViserTestClient", "decode_frame", "free_port", "matching"]

Message = dict[str, Any]
Predicate = Callable[[Message], bool]

HEADER_SIZE = 16
# The page's pinned status (app/status.py) as a user reads it: its numbers by name
STATUS_NUMBERS = {"pixel_error": re.compile(r"pixel error \*\*([0-9.]+) px\*\*"),
                  "rtf": re.compile(r"RTF \*\*([0-9.]+)\*\*"),
                  "t": re.compile(r"· t ([0-9.]+) s")}
SUBPROTOCOL = f"viser-v{viser.__version__}"

# Message classes, by wire type name, taken from viser itself so they cannot drift.
_MESSAGE_CLASSES: dict[str, type] = _vm.Message._subclass_from_type_string()
SCENE_NODE_CREATE_TYPES = frozenset(
    n for n, c in _MESSAGE_CLASSES.items() if issubclass(c, _vm._CreateSceneNodeMessage)
)
GUI_CREATE_TYPES = frozenset(
    n for n, c in _MESSAGE_CLASSES.items() if issubclass(c, _vm._CreateGuiComponentMessage)
)

DEFAULT_CAMERA: dict[str, Any] = {
    # T_world_camera, OpenCV convention (+Z forward): identity rotation 3 m behind the
    # origin, looking at it. Values are arbitrary but self-consistent.
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (0.0, 0.0, -3.0),
    "fov": 0.8726646259971648,  # 50 degrees, vertical, radians (as the browser sends it)
    "near": 0.01,
    "far": 1000.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": (0.0, 0.0, 0.0),
    "up_direction": (0.0, -1.0, 0.0),
}


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (the OS may hand it out again; viser itself
    silently moves to the next port if it is taken, so always read ``server.get_port()``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def matching(type_name: str | None = None, **fields: Any) -> Predicate:
    """Predicate for :meth:`ViserTestClient.wait_for`: message of ``type_name`` (if given)
    whose top-level ``fields`` equal the given values, e.g.
    ``matching("SceneNodeUpdateMessage", name="/img")``."""

    def predicate(message: Message) -> bool:
        if type_name is not None and message.get("type") != type_name:
            return False
        return all(k in message and message[k] == v for k, v in fields.items())

    parts = ([repr(type_name)] if type_name is not None else []) + [
        f"{k}={v!r}" for k, v in fields.items()
    ]
    predicate.__qualname__ = predicate.__name__ = f"matching({', '.join(parts)})"
    return predicate


def _describe(predicate: Predicate | str) -> str:
    if isinstance(predicate, str):
        return f"type {predicate!r}"
    return getattr(predicate, "__qualname__", repr(predicate))


def _resolve_placeholders(obj: Any, buffers: list[np.ndarray]) -> Any:
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            return buffers[obj["__binary_index"]].view(np.dtype(obj["dtype"])).copy()
        return {k: _resolve_placeholders(v, buffers) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_resolve_placeholders(v, buffers) for v in obj]
    return obj


def decode_frame(
    raw: bytes, decompressor: zstandard.ZstdDecompressor | None = None
) -> dict[str, Any]:
    """Decode one server -> client websocket frame into
    ``{"messages": [...], "timestampSec": float, "binaryBufferLengths": [...]}``, with
    binary placeholders replaced by flat numpy arrays."""
    if len(raw) < HEADER_SIZE:
        raise ValueError(f"viser frame too short for its 16-byte header: {len(raw)} bytes")
    inner_size = int.from_bytes(raw[0:8], "little")
    compressed_size = int.from_bytes(raw[8:16], "little")
    end = HEADER_SIZE + compressed_size
    if end > len(raw):
        raise ValueError(f"viser frame header says {compressed_size} compressed bytes, "
                         f"but only {len(raw) - HEADER_SIZE} follow")
    dctx = decompressor if decompressor is not None else zstandard.ZstdDecompressor()
    inner = dctx.decompress(raw[HEADER_SIZE:end], max_output_size=inner_size)
    if len(inner) != inner_size:
        raise ValueError(f"zstd payload decompressed to {len(inner)} bytes, "
                         f"header says {inner_size}")
    payload = msgpack.unpackb(inner, raw=False, strict_map_key=False)

    lengths = payload.get("binaryBufferLengths") or []
    raw_view = np.frombuffer(raw, dtype=np.uint8)
    buffers: list[np.ndarray] = []
    offset = end
    for length in lengths:
        offset += (8 - offset % 8) % 8
        if offset + length > len(raw):
            raise ValueError("binary buffer runs past the end of the viser frame")
        buffers.append(raw_view[offset:offset + length])
        offset += length
    if buffers:
        payload["messages"] = [_resolve_placeholders(m, buffers) for m in payload["messages"]]
    return payload


def _to_wire(value: Any) -> Any:
    """numpy / tuples -> plain msgpack-able Python values (what JSON-ish JS would send)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_to_wire(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    return value


def _vec(value: Any, n: int, what: str) -> list[float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{what} must have {n} components, got {value!r}")
    return [float(x) for x in arr]


class ViserTestClient:
    """Synchronous test client for a viser 1.1.1 server. See the module docstring.

    Connecting sends a viewer-camera message and, unless ``wait_for_replay=False``, waits
    for ``ReplayDoneMessage`` -- so the whole initial scene and GUI are in
    :meth:`messages` when the constructor returns. A background thread receives and
    decodes frames; all query methods are thread-safe.
    """

    def __init__(
        self,
        port: int,
        host: str = "127.0.0.1",
        timeout: float = 10.0,
        *,
        camera: dict[str, Any] | None = None,
        wait_for_replay: bool = True,
        answer_storage: bool = True,
        unlogged: Collection[str] = (),
    ) -> None:
        self.url = f"ws://{host}:{port}"
        self.timeout = timeout
        self._cond = threading.Condition()
        self._log: list[Message] = []
        self._frames = 0
        self._receive_error: BaseException | None = None
        self._closed_info: str | None = None  # set once the connection is gone
        self._closing = False
        self._answer_storage = answer_storage
        # Message types applied to the GUI / scene state but not kept in the receive log
        # (a long-running client: the stream of updates would grow it without bound).
        self._unlogged = frozenset(unlogged)
        self._decompressor = zstandard.ZstdDecompressor()
        # Reduced state (updated by the receiver thread, under self._cond).
        self._gui: dict[str, Message] = {}  # uuid -> create message with updates applied
        self._scene: dict[tuple[str, str], Message] = {}  # (name, owner) -> node state
        self._click_bindings: dict[tuple[str, str], list] = {}

        self._ws: ClientConnection = connect(
            self.url,
            subprotocols=[Subprotocol(SUBPROTOCOL)],
            compression=None,  # the server disables permessage-deflate too
            max_size=None,
            open_timeout=timeout,
            close_timeout=min(timeout, 5.0),
            ping_interval=None,  # no keepalive thread
        )
        self._receiver = threading.Thread(
            target=self._receive_loop, name=f"ViserTestClient-recv:{port}", daemon=True
        )
        self._receiver.start()
        try:
            self.send_camera(**(camera or {}))
            if wait_for_replay:
                self.wait_for("ReplayDoneMessage", timeout=timeout)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Close the websocket (clean close handshake) and join the receiver thread.
        Idempotent."""
        with self._cond:
            if self._closing:
                return
            self._closing = True
        self._ws.close()
        self._receiver.join(timeout=self.timeout)
        if self._receiver.is_alive():
            raise RuntimeError("viser test client receiver thread did not stop")

    def __enter__(self) -> ViserTestClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        with self._cond:
            return self._closed_info is None and not self._closing

    def owned_threads(self) -> list[threading.Thread]:
        """Every thread this client started (receiver + the websockets library's own)."""
        threads = [self._receiver]
        for attr in ("recv_events_thread", "keepalive_thread"):
            t = getattr(self._ws, attr, None)
            if isinstance(t, threading.Thread):
                threads.append(t)
        return threads

    def _receive_loop(self) -> None:
        try:
            while True:
                try:
                    raw = self._ws.recv()
                except ConnectionClosed:
                    break
                try:
                    if not isinstance(raw, bytes):
                        raise ValueError(f"unexpected text frame from viser: {raw[:80]!r}")
                    messages = decode_frame(raw, self._decompressor)["messages"]
                except Exception as e:  # keep receiving; surface the error on waits
                    with self._cond:
                        if self._receive_error is None:
                            self._receive_error = e
                        self._cond.notify_all()
                    continue
                with self._cond:
                    self._frames += 1
                    for m in messages:
                        if m.get("type") not in self._unlogged:
                            self._log.append(m)
                        self._apply(m)
                    self._cond.notify_all()
                if self._answer_storage:
                    for m in messages:
                        if m.get("type") == "LocalStorageGetItemRequestMessage":
                            self._answer_storage_request(m)
        except BaseException as e:  # pragma: no cover - defensive
            with self._cond:
                self._receive_error = self._receive_error or e
        finally:
            code, reason = self._ws.close_code, self._ws.close_reason
            with self._cond:
                self._closed_info = (
                    "closed by this client" if self._closing
                    else f"closed by the server (code={code}, reason={reason!r})"
                )
                self._cond.notify_all()

    def _answer_storage_request(self, m: Message) -> None:
        try:
            self.send_message("LocalStorageGetItemResponseMessage", value=None, error=None,
                              request_uuid=m["request_uuid"])
        except (ConnectionError, ConnectionClosed):
            pass

    def _apply(self, m: Message) -> None:
        """Reduce one received message into the GUI / scene mirrors."""
        t = m.get("type")
        if t in GUI_CREATE_TYPES:
            self._gui[m["uuid"]] = copy.deepcopy(m)
        elif t == "GuiRemoveMessage":
            self._gui.pop(m["uuid"], None)
        elif t == "ResetGuiMessage":
            self._gui.clear()
        elif t == "GuiUpdateMessage" and m["uuid"] in self._gui:
            self._apply_updates(self._gui[m["uuid"]], m["updates"])
        elif t in SCENE_NODE_CREATE_TYPES:
            key = (m["name"], m.get("owner", ""))
            self._scene[key] = copy.deepcopy(m)
            self._click_bindings.pop(key, None)
        elif t == "RemoveSceneNodeMessage":
            key = (m["name"], m.get("owner", ""))
            self._scene.pop(key, None)
            self._click_bindings.pop(key, None)
        elif "name" in m and (m["name"], m.get("owner", "")) in self._scene:
            key = (m["name"], m.get("owner", ""))
            node = self._scene[key]
            if t == "SceneNodeUpdateMessage":
                self._apply_updates(node, m["updates"])
            elif t == "SetPositionMessage":
                node["position"] = m["position"]
            elif t == "SetOrientationMessage":
                node["wxyz"] = m["wxyz"]
            elif t == "SetSceneNodeVisibilityMessage":
                node["visible"] = m["visible"]
            elif t == "SetSceneNodeClickBindingsMessage":
                self._click_bindings[key] = list(m["bindings"])

    @staticmethod
    def _apply_updates(state: Message, updates: dict[str, Any]) -> None:
        props = state.setdefault("props", {})
        for k, v in updates.items():
            if k != "props" and k in state:
                state[k] = v  # e.g. "value" lives at the top level of GUI messages
            else:
                props[k] = v

    # -------------------------------------------------------------- received state

    def mark(self) -> int:
        """Index of the next message to arrive; pass as ``since=`` to only consider
        messages received after this point. Take the mark *before* triggering the
        server-side change, or the message may already be in."""
        with self._cond:
            return len(self._log)

    def messages(self, type_name: str | None = None, *, since: int = 0) -> list[Message]:
        """Decoded messages received so far (optionally of one type / after a mark), in
        arrival order. Each is a dict of the message's fields plus ``"type"``."""
        with self._cond:
            log = self._log[since:]
        return [m for m in log if type_name is None or m.get("type") == type_name]

    def count(self, type_name: str) -> int:
        with self._cond:
            return sum(1 for m in self._log if m.get("type") == type_name)

    def frame_count(self) -> int:
        with self._cond:
            return self._frames

    def wait_for(
        self,
        predicate: Predicate | str,
        timeout: float | None = None,
        *,
        since: int = 0,
    ) -> Message:
        """Return the first message at index >= ``since`` in the receive log that satisfies
        ``predicate`` -- by default that includes messages that arrived *before* the call;
        pass ``since=client.mark()`` (taken before the action) for "new messages only".
        ``predicate`` is a callable on the message dict (a KeyError/IndexError inside it
        counts as "no match") or a message type name.

        Raises TimeoutError after ``timeout`` seconds (default: the client's), and
        ConnectionError at once if the connection is gone and nothing matched."""
        if isinstance(predicate, str):
            predicate = matching(predicate)
        fn: Predicate = predicate
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        index = since
        with self._cond:
            while True:
                while index < len(self._log):
                    m = self._log[index]
                    index += 1
                    try:
                        if fn(m):
                            return m
                    except (KeyError, IndexError):
                        pass
                if self._receive_error is not None:
                    raise RuntimeError(
                        "viser test client failed to decode a frame"
                    ) from self._receive_error
                if self._closed_info is not None:
                    raise ConnectionError(
                        f"no message matching {_describe(fn)} (since #{since}) and the "
                        f"connection is {self._closed_info}"
                    )
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    recent = Counter(m.get("type") for m in self._log[since:])
                    raise TimeoutError(
                        f"no message matching {_describe(fn)} within {timeout:.1f}s "
                        f"(scanned {len(self._log) - since} messages since #{since}: "
                        f"{dict(recent) or 'none'})"
                    )
                self._cond.wait(remaining)

    def _wait_until(self, compute: Callable[[], Any], timeout: float | None) -> Any:
        """Poll ``compute`` (under the lock, on every new message) until it returns
        something other than None; return None after ``timeout``."""
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                result = compute()
                if result is not None:
                    return result
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closed_info is not None:
                    return None
                self._cond.wait(remaining)

    def _gui_matches(self, label_or_id: str) -> list[str]:
        if label_or_id in self._gui:
            return [label_or_id]
        return [
            uuid for uuid, m in self._gui.items()
            if (m.get("props") or {}).get("label") == label_or_id
        ]

    def gui_id(self, label: str, timeout: float | None = None) -> str:
        """uuid of the live GUI element with this label (or this uuid), waiting up to
        ``timeout`` for it to arrive. KeyError if absent, ValueError if ambiguous."""
        with self._cond:
            found = self._wait_until(lambda: self._gui_matches(label) or None, timeout)
            if not found:
                labels = sorted(
                    str((m.get("props") or {}).get("label")) for m in self._gui.values()
                )
                raise KeyError(f"no GUI element labelled {label!r}; known labels: {labels}")
            if len(found) > 1:
                kinds = [(u, self._gui[u]["type"]) for u in found]
                raise ValueError(f"GUI label {label!r} is ambiguous: {kinds}; pass a uuid")
            return found[0]

    def gui_element(self, label_or_id: str, timeout: float | None = None) -> Message:
        """Current client-side state of a GUI element: its create message (``type``,
        ``uuid``, ``value``, ``props``...) with later GuiUpdateMessages applied."""
        uuid = self.gui_id(label_or_id, timeout)
        with self._cond:
            return copy.deepcopy(self._gui[uuid])

    def find_gui(self, predicate: Callable[[Message], bool]) -> Message | None:
        """A copy of the first GUI element (create message with updates applied) for
        which ``predicate`` is true, or None."""
        with self._cond:
            for m in self._gui.values():
                try:
                    if predicate(m):
                        return copy.deepcopy(m)
                except (KeyError, IndexError, TypeError):
                    pass
        return None

    def status(self) -> dict[str, float] | None:
        """The pinned status's numbers (`STATUS_NUMBERS`: pixel_error [px], rtf, t [s]), or
        None before it shows them all (the RTF is not shown while paused)."""
        m = self.find_gui(lambda g: "pixel error" in g["props"]["_markdown"])
        if m is None:
            return None
        text = m["props"]["_markdown"]
        found = {name: rx.search(text) for name, rx in STATUS_NUMBERS.items()}
        if any(f is None for f in found.values()):
            return None
        return {name: float(f.group(1)) for name, f in found.items()}

    def _effective_variant(self, name: str) -> Message | None:
        # The browser's display rule: real client > real broadcast > virtual client >
        # virtual broadcast (owner "" is the broadcast scope, server.scene).
        variants = [m for (n, _), m in self._scene.items() if n == name]
        if not variants:
            return None
        return min(variants, key=lambda m: (bool(m.get("virtual")), m.get("owner", "") == ""))

    def scene_node_names(self, include_virtual: bool = False) -> set[str]:
        """Names of the scene nodes currently in the client's scene (created and not
        removed). Auto-created intermediate parent frames are "virtual" and excluded
        unless ``include_virtual``."""
        with self._cond:
            return {
                name for (name, _), m in self._scene.items()
                if include_virtual or not m.get("virtual")
            }

    def scene_node(self, name: str, timeout: float | None = None) -> Message:
        """Current client-side state of a scene node (its create message with later
        SceneNodeUpdate / SetPosition / SetOrientation / visibility messages applied),
        waiting up to ``timeout`` for it to exist. KeyError if it never does."""
        with self._cond:
            node = self._wait_until(lambda: self._effective_variant(name), timeout)
            if node is None:
                raise KeyError(
                    f"no scene node {name!r}; known: {sorted(n for n, _ in self._scene)}"
                )
            return copy.deepcopy(node)

    # ---------------------------------------------------------------------- sending

    def send_message(self, type_name: str, **fields: Any) -> None:
        """Send one client -> server message, as the browser does: plain msgpack of the
        fields plus ``"type"``. Validated first with viser's own deserializer (a message
        the server can't decode would kill the connection)."""
        payload = {k: _to_wire(v) for k, v in fields.items()}
        payload["type"] = type_name
        data = msgpack.packb(payload, use_bin_type=True)
        try:
            _vm.Message.deserialize(data)
        except Exception as e:
            cls = _MESSAGE_CLASSES.get(type_name)
            expected = (
                list(wire_field_names(cls)) if cls else "unknown type"
            )
            raise ValueError(
                f"viser could not decode {type_name} with fields {sorted(fields)} "
                f"(expected {expected}): {type(e).__name__}: {e}"
            ) from e
        with self._cond:
            if self._closed_info is not None or self._closing:
                raise ConnectionError(
                    f"cannot send {type_name}: connection is {self._closed_info or 'closing'}"
                )
        self._ws.send(data)

    def send_camera(self, **overrides: Any) -> None:
        """Send a ViewerCameraMessage (DEFAULT_CAMERA with ``overrides``)."""
        unknown = set(overrides) - set(DEFAULT_CAMERA)
        if unknown:
            raise TypeError(f"unknown camera fields {sorted(unknown)}")
        self.send_message("ViewerCameraMessage", **{**DEFAULT_CAMERA, **overrides})

    def send_gui_value(self, label_or_id: str, value: Any) -> None:
        """Set a GUI input's value as the browser does when a slider / number / text /
        dropdown / checkbox / vector / color input changes: a GuiUpdateMessage with
        ``updates={"value": value}``. The server casts to the handle's value type."""
        uuid = self.gui_id(label_or_id)
        value = _to_wire(value)
        self.send_message("GuiUpdateMessage", uuid=uuid, updates={"value": value})
        with self._cond:  # the browser updates its own copy; the server won't echo it
            if uuid in self._gui:
                self._gui[uuid]["value"] = value

    def click_button(self, label_or_id: str, *, force: bool = False) -> None:
        """Click a GUI button: GuiUpdateMessage ``updates={"value": True}`` (exactly what
        the browser's onClick sends). Refuses a disabled / non-button element unless
        ``force``."""
        uuid = self.gui_id(label_or_id)
        with self._cond:
            element = self._gui[uuid]
            if not force and element["type"] != "GuiButtonMessage":
                raise ValueError(f"{label_or_id!r} is a {element['type']}, not a button")
            if not force and (element.get("props") or {}).get("disabled"):
                raise ValueError(f"button {label_or_id!r} is disabled")
        self.send_message("GuiUpdateMessage", uuid=uuid, updates={"value": True})

    def click_scene_node(
        self,
        name: str,
        ray_origin: Sequence[float],
        ray_direction: Sequence[float],
        *,
        screen_pos: Sequence[float] = (0.5, 0.5),
        instance_index: int | None = None,
        modifier: str | None = None,
    ) -> None:
        """Click a scene node: SceneNodeClickMessage with the given world-frame ray and
        normalized OpenCV screen position. Like the browser, only clicks nodes that have
        click bindings (i.e. a server-side ``on_click``)."""
        node = self.scene_node(name)
        key = (name, node.get("owner", ""))
        # The bindings message follows the create message; allow it a moment to land.
        bindings = self._wait_until(
            lambda: self._click_bindings.get(key) or None, min(self.timeout, 0.5)
        )
        if not bindings:
            raise ValueError(f"scene node {name!r} is not clickable (no on_click callback)")
        self.send_message(
            "SceneNodeClickMessage",
            name=name,
            instance_index=instance_index,
            ray_origin=_vec(ray_origin, 3, "ray_origin"),
            ray_direction=_vec(ray_direction, 3, "ray_direction"),
            screen_pos=_vec(screen_pos, 2, "screen_pos"),
            modifier=modifier,
            owner=node.get("owner", ""),
        )

    def click_scene(
        self,
        ray_origin: Sequence[float],
        ray_direction: Sequence[float],
        *,
        screen_pos: Sequence[float] = (0.5, 0.5),
        modifier: str | None = None,
    ) -> None:
        """A click in the canvas, as the browser reports it to the server's scene-level
        ``on_click`` callbacks: ScenePointerMessage with the world-frame ray and the
        normalized OpenCV screen position (0..1 across the canvas)."""
        self.send_message(
            "ScenePointerMessage",
            event_type="click",
            ray_origin=_vec(ray_origin, 3, "ray_origin"),
            ray_direction=_vec(ray_direction, 3, "ray_direction"),
            screen_pos=[_vec(screen_pos, 2, "screen_pos")],
            modifier=modifier,
        )

    def _transform_controls_owner(self, name: str) -> str:
        node = self.scene_node(name)
        if node["type"] != "TransformControlsMessage":
            raise ValueError(f"scene node {name!r} is a {node['type']}, not transform controls")
        return node.get("owner", "")

    def drag_transform_controls(
        self,
        name: str,
        positions: Sequence[Sequence[float]],
        wxyz: Sequence[float] | Sequence[Sequence[float]] = (1.0, 0.0, 0.0, 0.0),
        release: bool = True,
    ) -> None:
        """Drag a transform-controls gizmo as the browser's PivotControls does:
        TransformControlsDragStartMessage, one TransformControlsUpdateMessage per position
        (``wxyz`` is one quaternion for all, or one per position), then
        TransformControlsDragEndMessage if ``release``. The server sets the handle's
        ``position``/``wxyz`` and fires ``on_update`` with phase start/update/end."""
        owner = self._transform_controls_owner(name)
        quats = np.asarray(wxyz, dtype=float)
        if quats.shape == (4,):
            quats = np.tile(quats, (len(positions), 1))
        if quats.shape != (len(positions), 4):
            raise ValueError("wxyz must be one quaternion or one per position")
        self.send_message("TransformControlsDragStartMessage", name=name, owner=owner)
        for position, q in zip(positions, quats, strict=True):
            pos = _vec(position, 3, "position")
            self.send_message(
                "TransformControlsUpdateMessage",
                name=name, wxyz=[float(x) for x in q], position=pos, owner=owner,
            )
            with self._cond:  # the browser moves its own gizmo; the server won't echo
                node = self._scene.get((name, owner))
                if node is not None:
                    node["position"], node["wxyz"] = pos, [float(x) for x in q]
        if release:
            self.release_transform_controls(name)

    def release_transform_controls(self, name: str) -> None:
        """End a drag started with ``drag_transform_controls(..., release=False)``."""
        owner = self._transform_controls_owner(name)
        self.send_message("TransformControlsDragEndMessage", name=name, owner=owner)
