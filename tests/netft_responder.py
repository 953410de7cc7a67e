"""A Net F/T stand-in for tests: answers RDT requests on 127.0.0.1 (an ephemeral port by
default) by streaming a known wrench, as the sensor does (see hvfc_viewer/rig/netft.py).

`counts` is the wrench in counts (6 int32); records go out every `period` s with
rdt_sequence counting from 1 (`skip` leaves some sequence numbers out, as lost packets),
and `stop()` ends it all, as a sensor whose cable is pulled.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")


class NetFTResponder:
    def __init__(self, counts=(1000000, -2000000, 3500000, 10000, -20000, 30000),
                 period: float = 0.001, port: int = 0, status: int = 0,
                 skip: frozenset[int] = frozenset()) -> None:
        self.counts = tuple(int(c) for c in counts)
        self.period = period
        self.status = status
        self.skip = skip
        self.requests: list[tuple[int, int, int]] = []
        self.sent = 0
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind(("127.0.0.1", port))
        self._socket.settimeout(0.01)
        self.port = self._socket.getsockname()[1]
        self._running = True
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"netft://127.0.0.1:{self.port}"

    def _serve(self) -> None:
        client, remaining, sequence, next_send = None, 0, 0, 0.0
        while self._running:
            try:
                packet, address = self._socket.recvfrom(64)
                header, command, count = REQUEST.unpack(packet)
                self.requests.append((header, command, count))
                if header == 0x1234 and command == 0x0002:
                    client, remaining, next_send = address, count or -1, time.monotonic()
                elif header == 0x1234 and command == 0x0000:
                    client = None
            except (TimeoutError, struct.error):
                pass
            while client is not None and remaining != 0 and time.monotonic() >= next_send:
                sequence += 1
                next_send += self.period
                if sequence in self.skip:
                    continue
                record = RECORD.pack(sequence, sequence * 3, self.status, *self.counts)
                try:
                    self._socket.sendto(record, client)
                except OSError:
                    return
                self.sent += 1
                remaining -= 1 if remaining > 0 else 0
            if client is not None:
                self._socket.settimeout(max(next_send - time.monotonic(), 1e-4))
            else:
                self._socket.settimeout(0.01)

    def stop(self) -> None:
        self._running = False
        self._thread.join(timeout=2)
        self._socket.close()

    def __enter__(self) -> NetFTResponder:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
