"""One rig endpoint (the plant or the controller) as its own OS process.

``python -m hiltime.rigrun.endpoint CONFIG.json`` binds its UDP socket, builds
its behaviour (:mod:`hiltime.rigrun.behave`), prints ``ready``, reads
``start T0_NS`` from stdin and then runs the config's ``n_ticks`` ticks at the
absolute ``CLOCK_MONOTONIC`` deadlines ``T0 + round(k * period)``.

The receive side behaves as the profile declares: an application-level FIFO of
capacity ``L`` (the profile's ``receive_buffer``) in front of a small socket
buffer.  The socket is drained into the FIFO continuously -- while waiting for
the next deadline (``select`` on the socket) and just before each tick --
and a datagram that finds the FIFO full is dropped and counted (drop-tail, as
a Simulink / BBB UDP receive block of that depth does).  Kernel drops are
read from the ``SO_RXQ_OVFL`` ancillary counter and from ``/proc/net/udp``.

An injected stall (``--stall``, :mod:`hiltime.rigrun.stall`) stops the loop for its length
right after the wake-up of each tick the config's ``stall_ticks`` lists: the endpoint
blocks without draining its socket, then catches up on the deadlines it missed.  Each
stall's measured start and end go into the arrays.

On SIGTERM/SIGINT the loop stops at the next tick; the statistics and the
per-tick times are written to the config's ``result`` (JSON) and ``arrays``
(``.npz``) paths in every case.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import json
import os
import select
import signal
import socket
import struct
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from ..rig import load_rig
from . import stream
from .behave import Behaviour, EchoController, EchoPlant, QuadControllerSide, QuadPlantSide
from .mavbehave import MavlinkController, MavlinkPlant
from .rt import set_realtime, sleep_until, tick_stats, wait_draining
from .stream import StreamBuffer

SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux value; Python does not export it
#: the kernel's receive timestamp of each datagram (CLOCK_REALTIME ns), the one the captures carry
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux (asm-generic) value, also SCM_TIMESTAMPNS


class ReceiveBuffer:
    """Application FIFO of ``capacity`` datagrams fed from a non-blocking UDP socket."""

    def __init__(self, sock: socket.socket, capacity: int) -> None:
        self.sock = sock
        self.capacity = capacity
        self.fifo: collections.deque[bytes] = collections.deque()
        self.received = 0
        self.app_drops = 0
        self.kernel_drops = 0  # latest SO_RXQ_OVFL value (cumulative per socket)
        self.max_occupancy = 0
        # datagrams the kernel stamped (and the capture shows) before a tick's read had drained the
        # socket, that reached the socket only after it: no capture can tell that the read missed them
        self.late_to_read = 0
        self._read_end_rt = -1  # CLOCK_REALTIME when the last tick's read found the socket empty

    def drain(self) -> None:
        """Move every datagram waiting in the socket into the FIFO (drop-tail when full)."""
        while True:
            try:
                data, anc, _flags, _addr = self.sock.recvmsg(65535, socket.CMSG_SPACE(4) + socket.CMSG_SPACE(16))
            except BlockingIOError:
                return
            for level, kind, cdata in anc:
                if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(cdata) >= 4:
                    self.kernel_drops = struct.unpack("I", cdata[:4])[0]
                elif level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= 16:
                    sec, nsec = struct.unpack("qq", cdata[:16])
                    self.late_to_read += sec * 1_000_000_000 + nsec < self._read_end_rt
            self.received += 1
            if len(self.fifo) >= self.capacity:
                self.app_drops += 1
            else:
                self.fifo.append(data)
                self.max_occupancy = max(self.max_occupancy, len(self.fifo))

    def read(self) -> None:
        """A tick's read: drain the socket and note when it was found empty."""
        self.drain()
        self._read_end_rt = time.time_ns()

    def pop(self) -> bytes | None:
        return self.fifo.popleft() if self.fifo else None

    def wait_until(self, deadline_ns: int, spin_ns: int) -> None:
        """Drain while waiting for the absolute deadline; busy-wait the last ``spin_ns``."""
        wait_draining(self.sock, self.drain, deadline_ns, spin_ns)


def proc_udp_drops(port: int) -> int | None:
    """The ``drops`` column of /proc/self/net/udp for the socket bound to ``port``."""
    try:
        lines = Path("/proc/self/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        cols = line.split()
        if len(cols) >= 13 and int(cols[1].split(":")[1], 16) == port:
            return int(cols[12])
    return None


def _send(sock: socket.socket, data: bytes, peer: tuple[str, int]) -> bool:
    """Send one datagram; if the send buffer is full, wait up to 2 ms for room once."""
    try:
        sock.sendto(data, peer)
        return True
    except BlockingIOError:
        pass
    except OSError:
        return False
    select.select([], [sock], [], 0.002)
    try:
        sock.sendto(data, peer)
        return True
    except OSError:
        return False


def _send_stream(sock: socket.socket, data: bytes) -> bool:
    """Write one tick's frames to the TCP stream (blocking until the kernel took them all)."""
    try:
        sock.sendall(data)
        return True
    except OSError:
        return False


def run_endpoint(cfg: dict[str, Any], t0_ns: int, n_ticks: int, sock: socket.socket, behaviour: Behaviour,
                 key_message: str | None = None) -> dict[str, Any]:
    """The periodic loop; returns statistics and saves per-tick arrays.

    ``key_message``: a TCP connection (``sock`` connected) whose stream is cut into
    message groups at that MAVLink message (:class:`~hiltime.rigrun.stream.StreamBuffer`).
    """
    stop = False

    def _stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    buf: ReceiveBuffer | StreamBuffer = (ReceiveBuffer(sock, int(cfg["fifo_capacity"])) if key_message is None
                                         else StreamBuffer(sock, int(cfg["fifo_capacity"]), key_message))
    peer = (cfg["peer"][0], int(cfg["peer"][1]))
    period = float(cfg["period_ns"])
    spin = int(cfg["spin_ns"])
    deadline = np.zeros(n_ticks, dtype=np.int64)
    wake = np.zeros(n_ticks, dtype=np.int64)
    end = np.zeros(n_ticks, dtype=np.int64)
    popped = np.zeros(n_ticks, dtype=bool)
    stall_at = {int(k) for k in cfg.get("stall_ticks", [])}
    stall_ns = int(cfg.get("stall_length_ns", 0))
    stalls: list[tuple[int, int, int]] = []  # (tick, start, end), CLOCK_MONOTONIC ns
    sent = 0
    send_errors = 0
    sent_at = np.zeros(n_ticks, dtype=bool)
    n = 0  # ticks run
    gc.collect()
    gc.disable()  # no collector pauses inside the loop (it allocates little; re-enabled below)
    for k in range(n_ticks):
        if stop:
            break
        d = t0_ns + int(round(k * period))
        buf.wait_until(d, spin)
        if k in stall_at:  # stopped at the deadline, as a preempted process is: no drain, no work
            s0 = time.monotonic_ns()
            sleep_until(s0 + stall_ns)
            stalls.append((k, s0, time.monotonic_ns()))
        w = time.monotonic_ns()
        behaviour.before(k)
        buf.read()
        packet = buf.pop()
        out = behaviour.step(k, packet)
        if out is not None:
            if (_send(sock, out, peer) if key_message is None else _send_stream(sock, out)):
                sent += 1
                sent_at[k] = True
            else:
                send_errors += 1
        behaviour.after(k)
        end[k] = time.monotonic_ns()
        deadline[k], wake[k], popped[k] = d, w, packet is not None
        n = k + 1
    gc.enable()
    # what came after the last tick is counted as received, not as the buffer's drops: the loop
    # that would have read it has ended (a full FIFO at the end once counted a burst that came
    # after the host's last send as dropped, which no capture can show)
    received, drops = buf.received, buf.app_drops
    buf.drain()
    received_after_end, buf.app_drops = buf.received - received, drops
    # the run is over: give up real-time priority before the bookkeeping, so that the
    # impairment bridge (one priority below) is not starved while it delivers the last frames
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    stats = tick_stats(deadline[:n], wake[:n], end[:n])
    arrays: dict[str, Any] = {"deadline": deadline[:n], "wake": wake[:n], "end": end[:n], "popped": popped[:n],
                              "stalls": np.array(stalls, dtype=np.int64).reshape(-1, 3)}
    arrays.update(behaviour.arrays(n))
    np.savez(cfg["arrays"], **arrays)
    return {
        "role": cfg["role"],
        "ticks": n,
        "interrupted": bool(stop),
        "sent": sent,
        "send_errors": send_errors,
        "received": buf.received,
        "app_drops": buf.app_drops,
        "empty_reads": int(n - popped[:n].sum()),
        # ticks that found nothing and sent nothing: no capture shows them (the MAVLink lockstep
        # controller sends nothing before its first sensor message, nor after a last empty read)
        "empty_reads_unsent": int((~popped[:n] & ~sent_at[:n]).sum()),
        "received_after_end": received_after_end,
        "fifo_capacity": buf.capacity,
        "fifo_max_occupancy": buf.max_occupancy,
        "kernel_drops_rxq_ovfl": buf.kernel_drops,
        "late_to_read": buf.late_to_read,  # None over TCP
        "kernel_drops_proc_net_udp": proc_udp_drops(int(cfg["bind"][1])) if key_message is None else None,
        "socket_rcvbuf_bytes": sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF),
        "tick": stats.to_dict(),
        "model_errors": int(getattr(behaviour, "errors", 0)),
    }


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    cfg = json.loads(Path(args[0]).read_text())
    rig = load_rig(cfg["rig"])
    n_ticks = int(cfg["n_ticks"])
    behaviour: Behaviour
    if cfg["mode"] == "mavlink":
        assert rig.messages is not None  # the runner checked the profile
        p2c, c2p = rig.messages.plant_to_controller, rig.messages.controller_to_plant
        behaviour = (MavlinkPlant(p2c, c2p, rig.sample_time_ns, int(cfg["seed"])) if cfg["role"] == "plant"
                     else MavlinkController(c2p, p2c, bool(cfg["lockstep"]), float(cfg["drift_ppm"])))
    elif cfg["role"] == "plant":
        tx, rx = rig.plant_to_controller, rig.controller_to_plant
        if cfg["mode"] == "quadcopter":
            behaviour = QuadPlantSide(tx, rx, rig.sample_time_ns, int(cfg["seed"]), n_ticks)
        else:
            behaviour = EchoPlant(tx, rx)
    else:
        tx, rx = rig.controller_to_plant, rig.plant_to_controller
        behaviour = QuadControllerSide(tx, rx, rig.sample_time_ns) if cfg["mode"] == "quadcopter" else EchoController(tx, rx)
    bind, peer = (cfg["bind"][0], int(cfg["bind"][1])), (cfg["peer"][0], int(cfg["peer"][1]))
    key_message = None
    if cfg.get("transport") == "tcp":
        assert rig.messages is not None  # the runner allows TCP for MAVLink profiles only
        incoming = rig.messages.controller_to_plant if cfg["role"] == "plant" else rig.messages.plant_to_controller
        key_message = incoming.message
        # the simulator listens (and says ready), the flight stack then connects (PX4 SITL)
        server = stream.listen(bind) if cfg["role"] == "plant" else None
        sock = server if server is not None else stream.connect(bind, peer)
    else:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(cfg["socket_buffer"]))
        sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 18)  # a stalled receiver must not fail our sends
        sock.bind(bind)
        sock.setblocking(False)
    sched = set_realtime(int(cfg.get("rt_priority", 0)))
    print("ready", flush=True)
    if key_message is not None and cfg["role"] == "plant":
        sock = stream.accept(sock)  # the runner starts the controller once we are ready
    line = sys.stdin.readline().split()
    if len(line) != 2 or line[0] != "start":
        return 1  # the parent went away before starting us
    result = run_endpoint(cfg, int(line[1]), n_ticks, sock, behaviour, key_message)
    result["sched"] = sched.__dict__
    Path(cfg["result"]).write_text(json.dumps(result))
    sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
