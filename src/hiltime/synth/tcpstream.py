"""A model run's messages as one TCP connection, what tcpdump on each host records (PX4 SITL's link).

The controller (the flight stack) connects to the plant (the simulator listens, PX4 SITL's
port 4560): SYN, SYN-ACK, ACK a millisecond before the first message.  Each direction is a
byte stream of the messages' frames, one write per message at its send time; the write
goes out as one segment or, now and then (``split_prob``), as two (the frame split at a
random byte, both parts leaving at the write's time and the first arriving a little before
the second).  Every segment carries the right sequence number and, as ACK, the bytes of
the other direction its host had received by then; the receiver acknowledges each write
with a pure ACK 20-60 us after it (Linux's quick ACKs on an interactive connection).
Nothing is lost (a lost segment would be retransmitted: the model's wire loss has no TCP
meaning, and :func:`hiltime.simulate` refuses it).  A frame's last byte arrives at its
message's arrival time, so the analyzer's frame times are the UDP pair's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .frames import FrameBatch
from .tcpframes import ACK, MSS_OPTION, PSH, SYN, tcp_batch

I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]
#: The handshake's and the pure ACKs' one-way time on the link (ns).
CONTROL_DELAY_NS = 60_000


@dataclass
class Messages:
    """One direction's messages: ``frames[i]`` sent at ``send_true[i]`` (true time), captured by
    the sender at ``send_local[i]`` and by the receiver at ``recv_local[i]`` (each its own clock)."""

    frames: U8
    index: I64
    send_true: I64
    recv_true: I64
    send_local: I64
    recv_local: I64
    kind: int


@dataclass
class _Segs:
    msg: I64
    off: I64  # in the frame
    length: I64
    last: npt.NDArray[np.bool_]
    start: I64  # stream offset
    send_true: I64
    recv_true: I64
    send_local: I64
    recv_local: I64


def _segments(m: Messages, rng: np.random.Generator, split_prob: float) -> _Segs:
    n, size = m.frames.shape
    split: npt.NDArray[np.bool_] = (rng.random(n) < split_prob) & (size > 1)
    cut = rng.integers(1, max(size, 2), n)
    n_split = int(np.count_nonzero(split))
    msg = np.concatenate([np.flatnonzero(split), np.arange(n)])
    off = np.concatenate([np.zeros(n_split, np.int64), np.where(split, cut, 0)])
    length = np.concatenate([cut[split], np.where(split, size - cut, size)])
    last = np.concatenate([np.zeros(n_split, np.bool_), np.ones(n, np.bool_)])
    order = np.lexsort((off, msg))
    msg, off, length, last = msg[order], off[order], length[order], last[order]
    # a first part arrives 1-5 us before the rest (never before it was sent)
    lead = np.where(last, 0, np.minimum(rng.integers(1_000, 5_000, msg.size), np.maximum(m.recv_true[msg] - m.send_true[msg] - 1, 0)))
    return _Segs(msg, off, length, last, msg * size + off, m.send_true[msg], m.recv_true[msg] - lead,
                 m.send_local[msg], m.recv_local[msg] - lead)


def _delivered(s: _Segs, at_true: I64) -> I64:
    """Stream bytes of ``s`` its receiver had at each of the times ``at_true`` (in-order arrivals)."""
    order = np.argsort(s.recv_true, kind="stable")
    ends = np.maximum.accumulate((s.start + s.length)[order]) if s.msg.size else np.zeros(0, np.int64)
    k = np.searchsorted(s.recv_true[order], at_true, side="right")
    return np.where(k > 0, ends[np.maximum(k - 1, 0)] if ends.size else 0, 0)


def _sent(s: _Segs, at_true: I64) -> I64:
    """Stream bytes of ``s`` sent by each of the times ``at_true`` (the next sequence number)."""
    ends = np.maximum.accumulate(s.start + s.length) if s.msg.size else np.zeros(0, np.int64)
    k = np.searchsorted(s.send_true, at_true, side="right")
    return np.where(k > 0, ends[np.maximum(k - 1, 0)] if ends.size else 0, 0)


def tcp_connection(
    fwd: Messages, rev: Messages, hosts: dict[str, tuple[str, str, int]], to_local: Callable[[I64], I64],
    rng: np.random.Generator, split_prob: float = 0.05,
) -> tuple[list[FrameBatch], list[I64], list[FrameBatch], list[I64]]:
    """The connection as each host's capture sees it: (plant batches, their indices, controller
    batches, their indices); indices are the message's round or tick, -1 for handshake and ACKs.

    ``fwd`` travels plant -> controller, ``rev`` controller -> plant; ``hosts`` gives each role's
    (mac, address, port); ``to_local`` maps true time to the controller's clock (the plant's is true
    time).  A segment with a message's first part only has the kind ``fwd.kind + 2`` /
    ``rev.kind + 2``: counting a kind counts messages.
    """
    isn = {"plant": int(rng.integers(0, 1 << 32)), "controller": int(rng.integers(0, 1 << 32))}
    segs = {"plant": _segments(fwd, rng, split_prob), "controller": _segments(rev, rng, split_prob)}
    other = {"plant": "controller", "controller": "plant"}
    msgs = {"plant": fwd, "controller": rev}
    out: dict[str, tuple[list[FrameBatch], list[I64]]] = {"plant": ([], []), "controller": ([], [])}
    ip_ids = {r: int(rng.integers(0, 65536)) for r in out}

    def local(role: str, true: I64) -> I64:
        return np.asarray(to_local(true), np.int64) if role == "controller" else np.asarray(true, np.int64)

    def emit(sender: str, send_local: I64, recv_local: I64, payload: U8, seq: I64, ack: I64, flags: int,
             kind: int, index: I64, options: bytes = b"") -> None:
        mac, addr, port = hosts[sender]
        omac, oaddr, oport = hosts[other[sender]]
        ids = (ip_ids[sender] + np.arange(seq.size)) % 65536
        ip_ids[sender] += seq.size
        b = tcp_batch(send_local, payload, mac, omac, addr, oaddr, port, oport, seq=seq, ack=ack, flags=flags,
                      options=options, ip_id=ids, kind=kind)
        out[sender][0].append(b)
        out[sender][1].append(index)
        out[other[sender]][0].append(FrameBatch(recv_local, b.rows, kind))
        out[other[sender]][1].append(index)

    # the handshake, the controller connecting
    t0 = int(min(fwd.send_true.min(initial=1 << 62), rev.send_true.min(initial=1 << 62))) - 1_000_000
    steps = [("controller", SYN, isn["controller"], 0, MSS_OPTION), ("plant", SYN | ACK, isn["plant"], isn["controller"] + 1, MSS_OPTION),
             ("controller", ACK, isn["controller"] + 1, isn["plant"] + 1, b"")]
    for i, (who, flags, seq0, ack0, opt) in enumerate(steps):
        t = np.array([t0 + i * (CONTROL_DELAY_NS + 20_000)], np.int64)
        emit(who, local(who, t), local(other[who], t + CONTROL_DELAY_NS), np.zeros((1, 0), np.uint8),
             np.array([seq0]), np.array([ack0]), flags, 4, np.array([-1]), opt)
    for role in ("plant", "controller"):
        s, m, o = segs[role], msgs[role], other[role]
        ack = isn[o] + 1 + _delivered(segs[o], s.send_true)
        for last in (False, True):  # a write's first part before its rest when both leave at once
            for size in np.unique(s.length).tolist():
                k = np.flatnonzero((s.length == size) & (s.last == last))
                if not k.size:
                    continue
                pay = m.frames[s.msg[k][:, None], s.off[k][:, None] + np.arange(size)]
                emit(role, s.send_local[k], s.recv_local[k], pay, isn[role] + 1 + s.start[k], ack[k],
                     ACK | PSH if last else ACK, m.kind if last else m.kind + 2, m.index[s.msg[k]])
        # the receiver's pure ACK of each write
        w = np.flatnonzero(s.last)
        t_ack = s.recv_true[w] + rng.integers(20_000, 60_000, w.size)
        emit(o, local(o, t_ack), local(role, t_ack + CONTROL_DELAY_NS), np.zeros((w.size, 0), np.uint8),
             isn[o] + 1 + _sent(segs[o], t_ack), isn[role] + 1 + _delivered(s, t_ack), ACK, 4, np.full(w.size, -1, np.int64))
    return out["plant"][0], out["plant"][1], out["controller"][0], out["controller"][1]


__all__ = ["Messages", "tcp_connection"]
