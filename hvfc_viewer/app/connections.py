"""Every connected browser's own view (`views.ClientView`), and no other browser's.

viser runs the connect and disconnect callbacks on its thread pool, so a browser can leave
while its view is being made: its disconnect then comes first, or during. A view is kept
only if its browser is still connected once the view is made; a disconnect that finds no
view remembers the browser, whose view is then dropped as soon as it is made. So a
browser leaves nothing behind, whatever the moment it leaves (a view held ~0.9 MB).
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable

import numpy as np
import viser

from ..rig.camera import PinholeCamera
from .views import ClientView

GONE_KEPT = 1024  # browsers that left before their view was made, remembered (newest last)


class Views:
    """The `ClientView` of every connected browser, and of no other (module docstring)."""

    def __init__(self, server: viser.ViserServer, camera: PinholeCamera, fovy: float,
                 gui_order: float,
                 refuse: Callable[[str, viser.ClientHandle], None] | None = None,
                 want_frame: Callable[[bool, int], None] = lambda depth, scale: None,
                 on_pixel: Callable[[float, float, viser.ClientHandle], None] | None = None,
                 on_leave: Callable[[], None] = lambda: None) -> None:
        """`on_leave` is called after each browser that leaves (`heap.MemoryTrim.request`)."""
        self._server, self.camera, self.fovy, self.gui_order = server, camera, fovy, gui_order
        self._refuse, self._want_frame, self._on_pixel = refuse, want_frame, on_pixel
        self._on_leave = on_leave
        self._views: dict[int, ClientView] = {}
        self._gone: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._lock = threading.Lock()
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def _connected(self, cid: int) -> bool:
        return cid in self._server.get_clients()

    def _left(self, cid: int) -> bool:
        """Whether browser `cid` has left (forgetting that it was remembered as gone)."""
        gone = cid in self._gone
        self._gone.pop(cid, None)
        return gone or not self._connected(cid)

    def _connect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        with self._lock:
            if self._left(cid):
                return
        try:
            view = ClientView(client, self.camera, self.fovy, self.gui_order,
                              connected=lambda: self._connected(cid),
                              refuse=self._refuse, want_frame=self._want_frame,
                              on_pixel=self._on_pixel)
        except Exception as exc:  # noqa: BLE001  (it left while its view was made)
            if self._connected(cid) and self._refuse is not None:
                self._refuse(f"the view of browser {cid}: {type(exc).__name__}: {exc}",
                             None)
            return
        with self._lock:
            keep = not self._left(cid)
            if keep:
                self._views[cid] = view
        if not keep:
            view.close()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        with self._lock:
            view = self._views.pop(cid, None)
            if view is None:  # its view is being made, or will be: drop it then
                self._gone[cid] = None
                while len(self._gone) > GONE_KEPT:
                    self._gone.popitem(last=False)
        if view is not None:
            view.close()
        self._on_leave()

    def get(self, client_id: int) -> ClientView | None:
        with self._lock:
            return self._views.get(client_id)

    def all(self) -> list[ClientView]:
        with self._lock:
            return list(self._views.values())

    def wants_picture(self) -> bool:
        """Whether a browser is in a camera view (and so needs the camera view's picture)."""
        return any(view.mode == "camera" for view in self.all())

    def offer(self, frame: np.ndarray, picture: np.ndarray | None = None) -> None:
        for view in self.all():
            view.offer(frame, picture)

    def close(self) -> None:
        for view in self.all():
            view.close()
