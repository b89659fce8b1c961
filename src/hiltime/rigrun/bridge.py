"""The userspace impairment bridge (used where the kernel has no ``netem``).

Runs in the middle network namespace: two AF_PACKET raw sockets on the veth
ends facing the plant (``a``) and the controller (``b``).  Every frame read on
one end is given a hold time by :meth:`Impairment.sample` (seeded RNG, one
stream per direction) and pushed on that direction's heap of (release time,
frame); frames are written to the other end when their time comes.  Frames
whose hold times cross are reordered, as with netem's jitter.

Run as ``python -m hiltime.rigrun.bridge CONFIG.json``; prints ``ready`` once
both sockets are bound, stops on SIGTERM/SIGINT and writes its statistics as
JSON to the config's ``result`` path.
"""

from __future__ import annotations

import gc
import heapq
import json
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

from .impair import Impairment
from .machine import realtime_minus_monotonic
from .rt import set_realtime

ETH_P_ALL = 0x0003
SOL_PACKET = 263
PACKET_IGNORE_OUTGOING = 23
PACKET_OUTGOING = 4
SO_TIMESTAMPNS = 35  # Linux; the cmsg type SCM_TIMESTAMPNS has the same value
SPIN_NS = 50_000  # busy-wait this close to a release time


def _packet_socket(ifname: str) -> socket.socket:
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    try:
        s.setsockopt(SOL_PACKET, PACKET_IGNORE_OUTGOING, 1)
    except OSError:
        pass  # old kernel: outgoing frames are filtered by pkttype below
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    # kernel receive timestamps: hold times count from the frame's arrival, not from our wake-up
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    s.bind((ifname, 0))
    s.setblocking(False)
    return s


def _is_ipv4_udp(frame: bytes) -> bool:
    return len(frame) >= 34 and frame[12:14] == b"\x08\x00" and frame[23] == 17


def run_bridge(cfg: dict[str, Any]) -> dict[str, Any]:
    """Forward frames between ``cfg['a']`` and ``cfg['b']`` until SIGTERM; return stats."""
    imp = Impairment(**cfg["impair"])
    stop = False

    def _stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    sched = set_realtime(int(cfg.get("rt_priority", 0)))
    socks = [_packet_socket(cfg["a"]), _packet_socket(cfg["b"])]
    rngs = [np.random.default_rng([imp.seed, d]) for d in (0, 1)]
    names = ["a_to_b", "b_to_a"]
    stats: dict[str, dict[str, int]] = {
        n: {"received": 0, "forwarded": 0, "lost": 0, "held_at_stop": 0,
            "udp_received": 0, "udp_forwarded": 0, "udp_lost": 0} for n in names
    }
    rt_off = realtime_minus_monotonic()
    heap: list[tuple[int, int, int, bytes]] = []  # (release ns, tie-break, out socket, frame)
    lateness: list[int] = []
    counter = 0
    gc.collect()
    gc.freeze()  # no collector pauses while frames are held: the loop allocates little
    gc.disable()
    print("ready", flush=True)
    while not stop:
        now = time.monotonic_ns()
        timeout = 0.2 if not heap else max(0.0, (heap[0][0] - SPIN_NS - now) / 1e9)
        try:
            readable, _, _ = select.select(socks, [], [], timeout)
        except InterruptedError:
            continue
        for d, s in enumerate(socks):
            if s not in readable:
                continue
            while True:
                try:
                    frame, anc, _flags, addr = s.recvmsg(65535, socket.CMSG_SPACE(16))
                except BlockingIOError:
                    break
                if addr[2] == PACKET_OUTGOING:
                    continue
                t_in = time.monotonic_ns()
                for level, kind, data in anc:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
                        sec, nsec = struct.unpack("qq", data[:16])
                        t_in = min(t_in, sec * 1_000_000_000 + nsec - rt_off)
                st = stats[names[d]]
                udp = _is_ipv4_udp(frame)
                st["received"] += 1
                st["udp_received"] += udp
                hold = imp.sample(rngs[d])
                if hold is None:
                    st["lost"] += 1
                    st["udp_lost"] += udp
                    continue
                counter += 1
                heapq.heappush(heap, (t_in + hold, counter, 1 - d, frame))
        # release what is due, busy-waiting the last few tens of microseconds
        while heap and heap[0][0] - time.monotonic_ns() <= SPIN_NS:
            release, _, out, frame = heapq.heappop(heap)
            while (now := time.monotonic_ns()) < release:
                pass
            st = stats[names[1 - out]]
            udp = _is_ipv4_udp(frame)
            try:
                socks[out].send(frame)
            except OSError:
                st["lost"] += 1
                st["udp_lost"] += udp
                continue
            if udp:  # the frame is on the peer's veth during send(); stray link-up frames excluded
                lateness.append(now - release)
            st["forwarded"] += 1
            st["udp_forwarded"] += udp
    for _, _, out, _ in heap:
        stats[names[1 - out]]["held_at_stop"] += 1
    late = np.array(lateness or [0], dtype=np.int64)
    return {
        "sched": sched.__dict__,
        "directions": stats,
        "release_lateness_p25_ns": int(np.percentile(late, 25)),
        "release_lateness_p50_ns": int(np.percentile(late, 50)),
        "release_lateness_p75_ns": int(np.percentile(late, 75)),
        "release_lateness_p99_ns": int(np.percentile(late, 99)),
        "release_lateness_max_ns": int(late.max()),
    }


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    cfg = json.loads(Path(args[0]).read_text())
    result = run_bridge(cfg)
    Path(cfg["result"]).write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
