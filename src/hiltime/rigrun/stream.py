"""The rig endpoints' TCP side (``--transport tcp``): PX4 SITL's simulator link.

The plant (the simulator) listens on its port and accepts one connection; the
controller (the flight stack) binds its own port and connects, as PX4 connects to
port 4560.  :class:`StreamBuffer` is :class:`~hiltime.rigrun.endpoint.ReceiveBuffer`
for a byte stream: it reads whatever the socket holds, cuts it into whole MAVLink
frames (:mod:`hiltime.io.mavlink`) and queues one item per frame of the direction's
keying message (HIL_SENSOR / HIL_ACTUATOR_CONTROLS), the frames after it (TIMESYNC,
HEARTBEAT) riding along; a full FIFO drops the item, as the UDP side drops a
datagram.  TCP itself loses nothing, so ``kernel_drops`` stays 0.
"""

from __future__ import annotations

import collections
import socket
import time

import numpy as np

from ..io.mavlink import decode_bytes, frame_length, message_id
from .rt import wait_draining

CONNECT_TIMEOUT_S = 10.0


def listen(bind: tuple[str, int]) -> socket.socket:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(bind)
    srv.listen(1)
    return srv


def accept(srv: socket.socket) -> socket.socket:
    srv.settimeout(CONNECT_TIMEOUT_S)
    conn, _ = srv.accept()
    srv.close()
    return _ready(conn)


def connect(bind: tuple[str, int], peer: tuple[str, int]) -> socket.socket:
    """Connect from ``bind`` to ``peer``, retrying while the peer is not listening yet."""
    end = time.monotonic() + CONNECT_TIMEOUT_S
    while True:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(bind)
        try:
            s.connect(peer)
            return _ready(s)
        except (ConnectionRefusedError, OSError):
            s.close()
            if time.monotonic() > end:
                raise
            time.sleep(0.05)


def _ready(s: socket.socket) -> socket.socket:
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # one tick's frames go out at once, as PX4 sets it
    s.settimeout(None)
    return s


class StreamBuffer:
    """Application FIFO of ``capacity`` message groups fed from a TCP socket (see the module docstring)."""

    def __init__(self, sock: socket.socket, capacity: int, key_message: str) -> None:
        self.sock = sock
        self.capacity = capacity
        self.key = message_id(key_message)
        self.fifo: collections.deque[bytes] = collections.deque()
        self.pending = b""
        self.carry = b""  # frames after an item that already left the FIFO: delivered with the next one
        self.received = 0
        self.app_drops = 0
        self.kernel_drops = 0
        self.max_occupancy = 0
        self.dropping = False  # the frames after a dropped item go with it
        self.late_to_read: int | None = None  # not measured: a segment's frames are stamped as one

    def read(self) -> None:
        """A tick's read: drain the socket."""
        self.drain()

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            if not data:
                break  # the peer closed
            self.pending += data
        if not self.pending:
            return
        t = decode_bytes(self.pending)
        if not len(t):
            return
        ends = t.offset + frame_length(t)
        whole = ends <= len(self.pending)
        for off, end, mid in zip(t.offset[whole].tolist(), ends[whole].tolist(), t.msgid[whole].tolist(), strict=True):
            frame = self.pending[off:end]
            if mid == self.key:
                self.received += 1
                if len(self.fifo) >= self.capacity:
                    self.app_drops += 1
                    self.dropping = True
                else:
                    self.fifo.append(frame)
                    self.max_occupancy = max(self.max_occupancy, len(self.fifo))
                    self.dropping = False
            elif self.dropping:
                continue  # rides with a dropped item
            elif self.fifo:
                self.fifo[-1] += frame
            else:
                self.carry += frame
        self.pending = self.pending[int(np.max(ends[whole])):] if whole.any() else self.pending

    def pop(self) -> bytes | None:
        if not self.fifo:
            return None
        item = self.carry + self.fifo.popleft()
        self.carry = b""
        return item

    def wait_until(self, deadline_ns: int, spin_ns: int) -> None:
        wait_draining(self.sock, self.drain, deadline_ns, spin_ns)


__all__ = ["StreamBuffer", "accept", "connect", "listen"]
