"""Each browser's first-visit hint, under the panel's status: "waiting for the camera..."
until the first camera image has been sent to that browser, then "Click the camera image
to move the tip" until that browser's first target is taken; then the hint goes.

viser runs connect and disconnect callbacks on its thread pool, so a browser can leave
while its hint is being made: a hint made for a browser no longer connected is dropped.
"""

from __future__ import annotations

import threading

import viser

WAITING_TEXT = "*waiting for the camera...*"
CLICK_TEXT = "**Click the camera image to move the tip.**"


class Hints:
    """The first-visit hint of every connected browser (module docstring)."""

    def __init__(self, server: viser.ViserServer, order: float) -> None:
        self._server, self._order = server, order
        self._lock = threading.Lock()
        self._hints: dict[int, tuple[viser.GuiMarkdownHandle, list[bool]]] = {}
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def text(self, client_id: int) -> str | None:
        """The hint browser `client_id` shows now (None: none)."""
        with self._lock:
            hint = self._hints.get(client_id)
            return None if hint is None else hint[0].content

    def _connect(self, client: viser.ClientHandle) -> None:
        markdown = client.gui.add_markdown(WAITING_TEXT, order=self._order)
        cid = client.client_id
        with self._lock:
            if cid in self._server.get_clients():
                self._hints[cid] = (markdown, [False, False])  # (image seen, clicked)
                return
        markdown.remove()  # (it left meanwhile)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._hints.pop(client.client_id, None)

    def image_sent(self, client_id: int) -> None:
        """A camera image has gone to browser `client_id`."""
        self._advance(client_id, 0)

    def clicked(self, client: viser.ClientHandle | None) -> None:
        """Browser `client` has set a target."""
        if client is not None:
            self._advance(client.client_id, 1)

    def _advance(self, client_id: int, step: int) -> None:
        with self._lock:
            hint = self._hints.get(client_id)
            if hint is None or hint[1][step]:
                return
            hint[1][step] = True
            markdown, (seen, clicked) = hint
            if clicked:
                del self._hints[client_id]
        if clicked:
            markdown.remove()
        elif seen:
            markdown.content = CLICK_TEXT
