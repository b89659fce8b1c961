"""TCP byte streams from a capture: one per direction, reassembled as the receiver reads it.

Pure functions of the capture's bytes.  For every TCP direction (src, sport -> dst, dport)
the segments are put in sequence order: retransmitted bytes are taken once (the first
copy captured), out-of-order segments wait for the bytes before them, several frames in
a segment and frames split over segments come out as one byte stream.  Each stream byte
is tagged with the record that *delivered* it: the segment that carried it or, when bytes
before it were still missing, the later segment that filled the last hole before it -- the
moment a receiving application could first read it.  In order, that is simply the segment
carrying the byte.

Bytes that no captured segment carries (lost by the capture: the hosts did not miss them,
or the stream would have stalled) are *gaps*: reported with their stream position and
size, never papered over; the stream is split into :attr:`TcpStream.regions` at them so
that no frame is decoded across one.

Supported below TCP: what :mod:`hiltime.io.capture.decode` decodes (Ethernet with VLAN
tags, Linux SLL/SLL2, raw IP, BSD NULL/LOOP; IPv4 with options; IPv6 with extension
headers (hop-by-hop, routing, destination options ... as :func:`hiltime.io.capture.decode.ipv6_walk`
walks them for UDP) before TCP).  TCP inside IP fragments is not reassembled: counted per
host pair (:attr:`TcpStream.fragments`), and the analyzer warns that frames in them are missing.
A new SYN (another initial sequence number) on a port pair starts a new stream: a reconnection
from the same port (PX4 retrying its connect) is read as its own connection.

Examples
--------
>>> streams = tcp_streams(read_capture("px4-sitl.pcap"))  # doctest: +SKIP
>>> frames = mavlink.decode_tcp(streams[0])  # doctest: +SKIP
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .capture import FORMATS
from .capture.decode import ipv6_upper_layer
from .capture.table import CaptureTable, _group_flows, bytes16_to_ip

I64 = npt.NDArray[np.int64]
SYN, FIN, RST = 0x02, 0x01, 0x04
_ETHER_VLAN = (0x8100, 0x88A8, 0x9100)


@dataclass(frozen=True)
class Gap:
    """Stream bytes no captured segment carried."""

    stream_offset: int  # position in the stream (relative sequence number)
    size: int  # bytes missing
    before_record: int  # the first record after the gap (its bytes resume the stream)


@dataclass(eq=False)
class TcpStream:
    """One direction of a TCP connection, reassembled.

    Attributes
    ----------
    src, sport, dst, dport : the direction
    data : uint8[m]
        The captured stream bytes in sequence order (gaps left out).
    piece_data : int64[k]
        Offset in :attr:`data` where each piece starts (a piece = bytes delivered at once).
    piece_record : int64[k]
        The record that delivered the piece.
    regions : list of (start, length)
        Runs of :attr:`data` with no gap inside.
    gaps : list of Gap
    segments, retransmitted, out_of_order, fragments : int
        Segments with payload; those that brought no new byte; those that came before
        bytes ahead of them; TCP records inside IP fragments from this direction's source
        to its destination address (not read: their ports are in the first fragment only).
    syn_seen : bool
        The handshake was captured (else the stream starts at the first captured byte).
    """

    src: str
    sport: int
    dst: str
    dport: int
    data: npt.NDArray[np.uint8]
    piece_data: I64
    piece_record: I64
    regions: list[tuple[int, int]]
    gaps: list[Gap] = field(default_factory=list)
    segments: int = 0
    retransmitted: int = 0
    out_of_order: int = 0
    fragments: int = 0
    syn_seen: bool = False

    def record_at(self, pos: npt.ArrayLike) -> I64:
        """The record that delivered the stream bytes at ``data`` offsets ``pos``.

        Examples
        --------
        >>> s.record_at([0, len(s.data) - 1])  # doctest: +SKIP
        """
        p = np.asarray(pos, dtype=np.int64)
        return self.piece_record[np.searchsorted(self.piece_data, p, side="right") - 1]


@dataclass(eq=False)
class _Segments:
    row: I64
    key: I64  # direction number
    seq: I64
    flags: I64
    data_off: I64  # in the capture buffer
    data_len: I64  # captured payload bytes
    fragments: dict[tuple[bytes, bytes], int]  # (src, dst) address -> TCP records inside IP fragments


def _be16(buf: npt.NDArray[np.uint8], o: I64) -> I64:
    return (buf[o].astype(np.int64) << 8) | buf[o + 1].astype(np.int64)


def _be32(buf: npt.NDArray[np.uint8], o: I64) -> I64:
    return (_be16(buf, o) << 16) | _be16(buf, o + 2)


def _l3_offsets(cap: CaptureTable, rows: I64, record_starts: I64) -> I64:
    """Offset of the IP header in the buffer per row (-1 where the link layer is not read)."""
    buf = cap.buffer
    from_ = np.full(rows.size, -1, np.int64)
    lt = cap.link_type[rows].astype(np.int64)
    starts = record_starts[rows]
    cl = cap.caplen[rows]
    eth = lt == 1
    if eth.any():
        o = np.full(rows.size, 14, np.int64)
        et = np.where(eth & (cl >= 14), _be16(buf, np.where(eth, starts + 12, 0)), -1)
        for _ in range(3):
            tag = np.isin(et, _ETHER_VLAN) & (cl >= o + 4)
            et = np.where(tag, _be16(buf, np.where(tag, starts + o + 2, 0)), et)
            o = np.where(tag, o + 4, o)
        from_ = np.where(eth & np.isin(et, (0x0800, 0x86DD)), starts + o, from_)
    from_ = np.where(lt == 113, starts + 16, from_)
    from_ = np.where(lt == 276, starts + 20, from_)
    from_ = np.where(np.isin(lt, (101, 12, 14, 228, 229)), starts, from_)
    from_ = np.where(np.isin(lt, (0, 108)), starts + 4, from_)
    return from_


def _record_starts(cap: CaptureTable) -> I64:
    """Each record's data offset in the buffer: the table keeps only the UDP payload's, so the
    record headers are walked again (a compiled pass, small beside the decode)."""
    rec = FORMATS[cap.format].parse(cap.buffer, cap.path)
    return rec.data_off


def _segments(cap: CaptureTable) -> tuple[_Segments, list[tuple[bytes, int, bytes, int]]]:
    rows = np.flatnonzero((cap.ip_proto == 6) & (cap.ip_version > 0)).astype(np.int64)
    buf = cap.buffer
    rstart = _record_starts(cap) if rows.size else np.zeros(0, np.int64)
    l3 = _l3_offsets(cap, rows, rstart)
    ok = l3 >= 0
    rows, l3 = rows[ok], l3[ok]
    starts = rstart[rows]
    end = starts + cap.caplen[rows]
    v4 = cap.ip_version[rows] == 4
    total = np.where(v4, _be16(buf, l3 + 2), _be16(buf, np.minimum(l3 + 4, buf.size - 2)) + 40)
    l4 = np.where(v4, l3 + (buf[l3] & 0x0F).astype(np.int64) * 4, -1)
    nh_ok = v4.copy()
    v6 = np.flatnonzero(~v4 & (end >= l3 + 40))
    if v6.size:  # extension headers before TCP: walked as the UDP decoder walks them
        nh, upper = ipv6_upper_layer(buf, l3[v6], end[v6])
        l4[v6] = upper
        nh_ok[v6] = nh == 6
    frag = cap.fragment[rows]
    good = nh_ok & ~frag & (l4 >= 0) & (end >= l4 + 20)
    th = np.where(good, l4, 0)
    doff = (buf[th + 12] >> 4).astype(np.int64) * 4
    good &= (doff >= 20) & (end >= l4 + doff)
    sport = _be16(buf, th)
    dport = _be16(buf, th + 2)
    seq = _be32(buf, th + 4)
    flags = buf[th + 13].astype(np.int64)
    data_off = l4 + doff
    data_len = np.clip(np.minimum(l3 + total, end) - data_off, 0, None)
    src, dst = cap.src_ip[rows], cap.dst_ip[rows]
    nfrag: dict[tuple[bytes, bytes], int] = {}
    for i in np.flatnonzero(frag).tolist():
        pair = (bytes(src[i]), bytes(dst[i]))
        nfrag[pair] = nfrag.get(pair, 0) + 1
    g = np.flatnonzero(good)
    if g.size:
        key, first_of = _group_flows(src[g], sport[g], dst[g], dport[g])
    else:
        key, first_of = np.zeros(0, np.int64), np.zeros(0, np.int64)
    keys = [(bytes(src[g[i]]), int(sport[g[i]]), bytes(dst[g[i]]), int(dport[g[i]])) for i in first_of]
    segs = _Segments(rows[g], key, seq[g], flags[g], data_off[g], data_len[g], nfrag)
    return segs, list(keys)


def _unwrap(seq: I64, isn: int) -> I64:
    """Sequence numbers relative to ``isn``, unwrapped past 2**32: each one the nearest (mod
    2**32) to the one captured before it."""
    if seq.size == 0:
        return seq.astype(np.int64)
    half, full = 1 << 31, 1 << 32
    step = (np.diff(seq, prepend=isn) + half) % full - half
    return np.cumsum(step).astype(np.int64)


def _gather(buf: npt.NDArray[np.uint8], boff: I64, lengths: I64) -> npt.NDArray[np.uint8]:
    """The pieces' bytes, concatenated: one copy of views, no per-byte index array (which would
    be eight times the stream's size)."""
    if int(lengths.sum()) == 0:
        return np.zeros(0, np.uint8)
    return np.concatenate([buf[o : o + n] for o, n in zip(boff.tolist(), lengths.tolist(), strict=True)])


def _receive(rel: I64, dlen: I64, doff: I64, row: I64, gap_start: dict[int, int],
             start: int) -> tuple[I64, I64, I64, I64, int, int]:
    """The receiver: pieces (stream position, buffer offset, length, delivering record) in
    stream order, and the retransmitted and out-of-order segment counts.

    Segments that never overlap or go back (the usual capture) are pieces as they are,
    vectorized; otherwise a loop with a heap of the segments that came too early.
    """
    end = rel + dlen
    if rel.size == 0 or (rel[0] >= start and bool(np.all(rel[1:] >= np.maximum.accumulate(end)[:-1]))):
        return rel, doff, dlen, row, 0, 0
    nxt = start
    while nxt in gap_start:
        nxt = gap_start[nxt]
    pieces: list[tuple[int, int, int, int]] = []
    pending: list[tuple[int, int, int, int]] = []  # heap of (rel, end, index, record)
    retrans = ooo = 0
    for i in range(rel.size):
        a, b = int(rel[i]), int(end[i])
        if b <= nxt:
            retrans += 1
            continue
        if a > nxt:
            ooo += 1
            heapq.heappush(pending, (a, b, i, int(row[i])))
            continue
        pieces.append((nxt, int(doff[i]) + (nxt - a), b - nxt, int(row[i])))
        nxt = b
        while True:
            while nxt in gap_start:
                nxt = gap_start[nxt]
            if not pending or pending[0][0] > nxt:
                break
            pa, pb, pi, _ = heapq.heappop(pending)
            if pb > nxt:
                pieces.append((nxt, int(doff[pi]) + (nxt - pa), pb - nxt, int(row[i])))
                nxt = pb
    # what a hole that never filled still holds: delivered as it came (after the gap)
    while pending:
        pa, pb, pi, prow = heapq.heappop(pending)
        if pb > nxt:
            nxt = max(nxt, pa)
            pieces.append((nxt, int(doff[pi]) + (nxt - pa), pb - nxt, prow))
            nxt = pb
    arr = np.array(pieces, np.int64).reshape(-1, 4)
    return arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy(), arr[:, 3].copy(), retrans, ooo


def _connections(s: _Segments, idx: I64) -> list[I64]:
    """The segments ``idx`` of one direction split into connections: a SYN with another sequence
    number than the SYN before it starts a new one (a retransmitted SYN has the same)."""
    syn = idx[(s.flags[idx] & SYN) != 0]
    if syn.size == 0:
        return [idx]
    seqs = s.seq[syn]
    new = syn[np.concatenate(([True], seqs[1:] != seqs[:-1]))]
    cuts = np.searchsorted(idx, new)
    parts = np.split(idx, cuts)
    return [p for p in parts if p.size]


def _reassemble(cap: CaptureTable, s: _Segments, m: I64, names: tuple[bytes, int, bytes, int]) -> TcpStream:
    row, seq, flags = s.row[m], s.seq[m], s.flags[m]
    doff, dlen = s.data_off[m], s.data_len[m]
    syn = np.flatnonzero(flags & SYN)
    syn_seen = syn.size > 0
    isn = int(seq[syn[0]]) + 1 if syn_seen else int(seq[np.flatnonzero(dlen > 0)[0]]) if (dlen > 0).any() else 0
    rel = _unwrap(seq, isn)
    rel = np.where(flags & SYN, rel + 1, rel)  # a SYN's payload (rare) starts after it
    carry = np.flatnonzero(dlen > 0)
    row, rel, doff, dlen = row[carry], rel[carry], doff[carry], dlen[carry]
    # pass 1: what the capture covers at all; holes never filled are gaps
    order = np.lexsort((np.arange(rel.size), rel))
    cov_end = np.maximum.accumulate(rel[order] + dlen[order]) if rel.size else rel
    hole_at = np.flatnonzero(rel[order][1:] > cov_end[:-1]) if rel.size > 1 else np.zeros(0, np.int64)
    gaps_sp = [(int(cov_end[i]), int(rel[order][i + 1])) for i in hole_at]
    if syn_seen and rel.size and int(rel[order][0]) > 0:
        gaps_sp.insert(0, (0, int(rel[order][0])))
    gap_start = {a: b for a, b in gaps_sp}
    # pass 2: the receiver, in capture order
    start = 0 if syn_seen else (int(rel[order][0]) if rel.size else 0)
    pos, boff, lengths, prow, retrans, ooo = _receive(rel, dlen, doff, row, gap_start, start)
    piece_data = (np.cumsum(lengths) - lengths).astype(np.int64)
    data = _gather(cap.buffer, boff, lengths)
    # regions: split where the stream position jumps (a gap)
    jump = np.flatnonzero(pos[1:] != pos[:-1] + lengths[:-1]) + 1
    cuts = np.concatenate(([0], piece_data[jump], [data.size])).astype(np.int64) if pos.size else np.zeros(0, np.int64)
    regions = [(int(a), int(b - a)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    gaps = []
    for a, b in gaps_sp:
        after = int(np.searchsorted(pos, b, side="left"))
        gaps.append(Gap(a - start, b - a, int(prow[after]) if after < pos.size else -1))
    src, sport, dst, dport = names
    return TcpStream(bytes16_to_ip(src), sport, bytes16_to_ip(dst), dport, data, piece_data,
                     prow, regions, gaps,
                     int(carry.size), retrans, ooo, s.fragments.get((src, dst), 0), bool(syn_seen))


def tcp_streams(cap: CaptureTable) -> list[TcpStream]:
    """Every TCP direction of ``cap``, reassembled, in order of first appearance.

    Examples
    --------
    >>> [(s.sport, s.dport, len(s.data), len(s.gaps)) for s in tcp_streams(cap)]  # doctest: +SKIP
    [(4560, 50312, 10240, 0), (50312, 4560, 2048, 0)]
    """
    segs, names = _segments(cap)
    return [_reassemble(cap, segs, part, names[k]) for k in range(len(names))
            for part in _connections(segs, np.flatnonzero(segs.key == k))]
