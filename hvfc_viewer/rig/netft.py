"""An ATI Net F/T wrist sensor over RDT (Raw Data Transfer, UDP port 49152), as a
`ForceTorqueSensor`.

RDT, big-endian: a request is uint16 header 0x1234, uint16 command, uint32 sample count
(command 2 starts high-speed streaming of that many records, 0 = until stopped; 0 stops;
0x42 sets the software bias); each record is uint32 rdt_sequence, uint32 ft_sequence,
uint32 status, then Fx Fy Fz Tx Ty Tz as int32 counts. Counts divide by the calibration's
counts per force / per torque (the sensor's web page: 1000000 each on many).

`read()` is non-blocking at the loop's rate: it drains what has arrived and returns the
newest wrench; only when nothing arrives for `timeout` s does it raise DeviceLostError.
"""

from __future__ import annotations

import select
import socket
import struct
import time
from urllib.parse import urlsplit

import numpy as np

from hvfc_viewer.rig.device import DeviceError, DeviceLostError

RDT_PORT = 49152
RDT_HEADER = 0x1234
CMD_STOP = 0x0000
CMD_START_HIGH_SPEED = 0x0002
CMD_SET_BIAS = 0x0042
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")
STATUS_ERROR = 0x80000000  # the status word's top bit: the sensor reports a fault


def parse_netft_url(url: str) -> tuple[str, int]:
    """("HOST", PORT) of "netft://HOST[:PORT]"; ValueError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme != "netft" or not parts.hostname:
        raise ValueError(f"a Net F/T sensor is given as netft://HOST[:PORT], not {url!r}")
    try:
        port = parts.port or RDT_PORT
    except ValueError as exc:
        raise ValueError(f"bad port in {url!r}: {exc}") from exc
    return parts.hostname, port


class NetFTSensor:
    """The Net F/T at `url` streaming at its own rate (up to 7 kHz); `sequence` and
    `ft_sequence` are the last record's counters, `dropped` the records missing from the
    rdt_sequence so far."""

    def __init__(self, url: str, counts_per_force: float = 1e6,
                 counts_per_torque: float = 1e6, timeout: float = 0.5) -> None:
        if counts_per_force <= 0 or counts_per_torque <= 0:
            raise ValueError("counts_per_force and counts_per_torque must be > 0, got "
                             f"{counts_per_force}, {counts_per_torque}")
        self.host, self.port = parse_netft_url(url)
        self.url = url
        self.timeout = float(timeout)
        self._scale = np.array([1.0 / counts_per_force] * 3 + [1.0 / counts_per_torque] * 3)
        self.sequence: int | None = None
        self.ft_sequence: int | None = None
        self.status = 0
        self.dropped = 0
        self.records = 0
        self._wrench = np.zeros(6)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.connect((self.host, self.port))
        self._socket.setblocking(False)
        self._send(CMD_START_HIGH_SPEED, 0)
        self._last_arrival = time.monotonic()

    def _send(self, command: int, count: int = 0) -> None:
        self._socket.send(REQUEST.pack(RDT_HEADER, command, count))

    def bias(self) -> None:
        """Zero the sensor's readings at the present load (its software bias)."""
        self._send(CMD_SET_BIAS, 0)

    def _take(self, packet: bytes) -> None:
        if len(packet) != RECORD.size:
            raise DeviceError("netft_bad_record", f"{self.url} sent {len(packet)} bytes, an "
                              f"RDT record has {RECORD.size}")
        rdt_sequence, ft_sequence, status, *counts = RECORD.unpack(packet)
        if self.sequence is not None and rdt_sequence > self.sequence + 1:
            self.dropped += rdt_sequence - self.sequence - 1
        self.sequence, self.ft_sequence, self.status = rdt_sequence, ft_sequence, status
        self.records += 1
        self._wrench = np.asarray(counts, float) * self._scale

    def _drain(self) -> int:
        taken = 0
        while True:
            try:
                packet = self._socket.recv(64)
            except BlockingIOError:
                return taken
            except ConnectionRefusedError as exc:  # ICMP port unreachable: nobody there
                raise DeviceLostError("netft_lost", f"{self.url} refuses RDT: {exc}") from exc
            self._take(packet)
            taken += 1

    def read(self) -> np.ndarray:
        """The newest wrench (6): force [N], torque [N m], sensor frame."""
        now = time.monotonic()
        if self._drain():
            self._last_arrival = now
        elif now - self._last_arrival > self.timeout or self.sequence is None:
            # Nothing new: wait for a record up to the rest of the timeout, then give up.
            remaining = self.timeout - (now - self._last_arrival)
            ready, _, _ = select.select([self._socket], [], [], max(remaining, 0.0))
            if not ready or not self._drain():
                raise DeviceLostError("netft_lost", f"no record from {self.url} for "
                                      f"{self.timeout} s")
            self._last_arrival = time.monotonic()
        if self.status & STATUS_ERROR:
            raise DeviceError("netft_status", f"{self.url} reports status 0x{self.status:08x}")
        return self._wrench.copy()

    def close(self) -> None:
        try:
            self._send(CMD_STOP, 0)
        except OSError:
            pass  # the sensor is gone already
        self._socket.close()

    def __enter__(self) -> NetFTSensor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
