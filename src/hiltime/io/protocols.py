"""Which HIL protocol each flow of a capture speaks, and what it carries (for ``capinfo``).

Per UDP flow and per reassembled TCP direction: the protocol detected (MAVLink v1, v2 or
both; VILLASnode binary samples; else ``None``) and, as Wireshark's protocol hierarchy and
conversation statistics would give it, for MAVLink a message table (message, system,
component, frames, first/last, rate) and a sender table (system/component: frames, and the
frames the 8-bit header ``seq`` says are missing), for VILLAS the samples, sequence gaps and
the origin-to-capture delay (the sender's clock against the capture's).

Detection is by content, not by port: a flow is MAVLink when CRC-checked frames make up at
least half of its payload bytes (a CRC with CRC_EXTRA is a strong test), VILLAS when at
least half of its datagrams parse as whole samples.

Examples
--------
>>> [p.protocol for p in flow_protocols(read_capture("vehicle.pcap"))]  # doctest: +SKIP
['MAVLink v2']
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from . import mavlink, villas
from .capture import FORMATS
from .capture.table import CaptureTable, bytes16_to_ip
from .tcp import TcpStream, tcp_streams

if TYPE_CHECKING:
    import pandas as pd

I64 = npt.NDArray[np.int64]
Row = dict[str, Any]
#: a flow's datagrams must start with a MAVLink marker at least this often to be decoded at all
#: (decoding loads numba; an ordinary capinfo of raw payloads stays without it)
STX_SHARE = 0.25
MAVLINK_SHARE = 0.5
VILLAS_SHARE = 0.5


@dataclass(eq=False)
class FlowProtocol:
    """What one flow carries (see the module docstring).

    Attributes
    ----------
    transport : {"udp", "tcp"}
    src, sport, dst, dport : the flow
    packets, payload_bytes : int
        Datagrams (or TCP segments with data) and their payload bytes (TCP: stream bytes).
    protocol : str or None
        ``"MAVLink v1"``, ``"MAVLink v2"``, ``"MAVLink v1+v2"``, ``"VILLAS"``; None: neither.
    frames, bad_frames, garbage_bytes : int
        MAVLink frames (or VILLAS samples), frames that failed their check, bytes outside frames.
    messages : list of dict
        MAVLink: message, msgid, sysid, compid, frames, first_ns, last_ns, rate_hz.
    senders : list of dict
        MAVLink: sysid, compid, frames, seq_gaps (places the 8-bit header seq jumps ahead),
        seq_lost (frames those jumps skip), seq_repeats, seq_back (steps back: reordering or a
        restart). VILLAS: source_index, samples, the same four for the u32 sequence,
        delay_min_ns / delay_median_ns / delay_max_ns (capture time minus origin timestamp).
    tcp : dict
        TCP only: segments, retransmitted, out_of_order, gaps (stream offset and size).
    """

    transport: str
    src: str
    sport: int
    dst: str
    dport: int
    packets: int
    payload_bytes: int
    protocol: str | None
    frames: int = 0
    bad_frames: int = 0
    garbage_bytes: int = 0
    messages: list[Row] = field(default_factory=list)
    senders: list[Row] = field(default_factory=list)
    tcp: dict[str, Any] = field(default_factory=dict)

    def to_pandas(self) -> pd.DataFrame:
        """The message table (MAVLink) or the sender table (VILLAS)."""
        import pandas as pd  # tables on request only: capinfo runs without pandas

        return pd.DataFrame(self.messages if self.messages else self.senders)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (ns stay ints; a rate that cannot be computed is null)."""
        def rows(table: list[Row]) -> list[Row]:
            return [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                    for r in table]

        out: dict[str, Any] = {
            "transport": self.transport, "src": self.src, "sport": self.sport, "dst": self.dst,
            "dport": self.dport, "packets": self.packets, "payload_bytes": self.payload_bytes,
            "protocol": self.protocol, "frames": self.frames, "bad_frames": self.bad_frames,
            "garbage_bytes": self.garbage_bytes, "messages": rows(self.messages),
            "senders": rows(self.senders),
        }
        if self.transport == "tcp":
            out["tcp"] = self.tcp
        return out

    def to_text(self) -> list[str]:
        """Lines for capinfo's text output."""
        head = (f"  {self.transport.upper()} {self.src}:{self.sport} -> {self.dst}:{self.dport}  "
                f"{self.protocol}  {self.frames} {'samples' if self.protocol == 'VILLAS' else 'frames'}")
        extra = []
        if self.bad_frames:
            extra.append(f"{self.bad_frames} bad")
        if self.garbage_bytes:
            extra.append(f"{self.garbage_bytes} bytes outside frames")
        if self.tcp:
            extra.append(f"{self.tcp['retransmitted']} retransmitted, {self.tcp['out_of_order']} out of order, "
                         f"{len(self.tcp['gaps'])} gaps ({sum(g['size'] for g in self.tcp['gaps'])} bytes lost by the capture)")
        lines = [head + (f"  ({'; '.join(extra)})" if extra else "")]
        for r in self.messages:
            rate = "-" if not np.isfinite(r["rate_hz"]) else f"{r['rate_hz']:.3f} Hz"
            lines.append(f"    {r['message']:<24} sys {r['sysid']:>3} comp {r['compid']:>3}  {r['frames']:>8}  {rate}")
        for d in self.senders:
            if self.protocol == "VILLAS":
                delay = (f"  capture - origin: min {d['delay_min_ns'] / 1e3:.1f} / median "
                         f"{d['delay_median_ns'] / 1e3:.1f} / max {d['delay_max_ns'] / 1e3:.1f} us")
                lines.append(f"    source {d['source_index']}: {d['samples']} samples, "
                             f"{d['seq_lost']} missing by sequence ({d['seq_gaps']} gaps){_odd(d)}{delay}")
            else:
                lines.append(f"    sender sys {d['sysid']} comp {d['compid']}: {d['frames']} frames, "
                             f"{d['seq_lost']} missing by seq ({d['seq_gaps']} gaps){_odd(d)}")
        return lines


def _rate(n: int, first: int, last: int) -> float:
    """Mean rate of a periodic stream, Hz; NaN (null in JSON) for one frame or no time span."""
    return (n - 1) * 1e9 / (last - first) if last > first else float("nan")


def _odd(d: Row) -> str:
    parts = [f"{d[k]} {w}" for k, w in (("seq_repeats", "repeated"), ("seq_back", "stepping back")) if d[k]]
    return (", " + ", ".join(parts)) if parts else ""


def _seq_steps(seq: I64, modulo: int) -> Row:
    """A sender's counter, step by step (mod ``modulo``): ``seq_gaps`` steps forward by more
    than one and the ``seq_lost`` values they skip; ``seq_repeats`` (same value again) and
    ``seq_back`` (a step back of less than half the range: reordering or a restart), which
    lose nothing."""
    d = np.diff(seq) % modulo
    gap = (d > 1) & (d < modulo // 2)
    return {"seq_gaps": int(np.count_nonzero(gap)), "seq_lost": int((d[gap] - 1).sum()),
            "seq_repeats": int(np.count_nonzero(d == 0)), "seq_back": int(np.count_nonzero(d >= modulo // 2))}


def _groups(key: I64) -> tuple[I64, list[I64]]:
    """Distinct keys in order of first appearance, and the rows of each (in row order)."""
    uniq, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rows = np.argsort(inverse.ravel(), kind="stable")
    bounds = np.cumsum(np.bincount(inverse.ravel(), minlength=uniq.size))
    parts = np.split(rows, bounds[:-1])
    return uniq[order], [parts[i] for i in order]


def _mavlink_tables(frames: mavlink.FrameTable, ts: I64) -> tuple[list[Row], list[Row]]:
    ok = np.flatnonzero(frames.crc_ok)
    names = frames.names()[ok]
    msgid, sysid, compid = (frames.msgid[ok].astype(np.int64), frames.sysid[ok].astype(np.int64),
                            frames.compid[ok].astype(np.int64))
    t = ts[ok]
    msgs: list[Row] = []
    for _, rows in zip(*_groups((msgid << 16) | (sysid << 8) | compid), strict=True):
        n, first, last = int(rows.size), int(t[rows].min()), int(t[rows].max())
        r0 = int(rows[0])
        msgs.append({"message": str(names[r0]), "msgid": int(msgid[r0]), "sysid": int(sysid[r0]),
                     "compid": int(compid[r0]), "frames": n, "first_ns": first, "last_ns": last,
                     "rate_hz": _rate(n, first, last)})
    msgs.sort(key=lambda r: (-r["frames"], r["first_ns"]))
    seq = frames.seq[ok].astype(np.int64)
    senders: list[Row] = []
    for key, rows in sorted(zip(*_groups((sysid << 8) | compid), strict=True), key=lambda kr: int(kr[0])):
        senders.append({"sysid": int(key) >> 8, "compid": int(key) & 0xFF, "frames": int(rows.size),
                        **_seq_steps(seq[rows], 256)})
    return msgs, senders


def _villas_senders(samples: villas.SampleTable, ts: I64) -> list[Row]:
    out: list[Row] = []
    for src in np.unique(samples.source_index):
        m = samples.source_index == src
        delay = ts[m] - samples.origin_ns[m]
        out.append({"source_index": int(src), "samples": int(m.sum()), **_seq_steps(samples.sequence[m], 1 << 32),
                    "delay_min_ns": int(delay.min()), "delay_median_ns": int(np.median(delay)),
                    "delay_max_ns": int(delay.max())})
    return out


def _classify(transport: str, ends: tuple[str, int, str, int], packets: int, nbytes: int,
              frames: mavlink.FrameTable | None, ts_frames: I64,
              samples: villas.SampleTable | None, ts_samples: I64) -> FlowProtocol:
    ok = frames.crc_ok if frames is not None else np.zeros(0, np.bool_)
    good_bytes = int(mavlink.frame_length(frames)[ok].sum()) if frames is not None else 0
    if frames is not None and nbytes and good_bytes >= MAVLINK_SHARE * nbytes:
        versions = sorted(set(frames.version[ok].tolist()))
        proto = "MAVLink " + "+".join(f"v{v}" for v in versions)
        msgs, senders = _mavlink_tables(frames, ts_frames)
        return FlowProtocol(transport, *ends, packets, nbytes, proto, int(ok.sum()), int((~ok).sum()),
                            frames.garbage_bytes, msgs, senders)
    if samples is not None and packets and len(samples) and \
            (packets - samples.bad_datagrams) >= VILLAS_SHARE * packets:
        return FlowProtocol(transport, *ends, packets, nbytes, "VILLAS", len(samples), 0,
                            samples.garbage_bytes, [], _villas_senders(samples, ts_samples))
    return FlowProtocol(transport, *ends, packets, nbytes, None)


def _looks_like(cap: CaptureTable, udp: I64) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Per UDP row: the payload starts with a MAVLink marker; it starts with a VILLAS header."""
    buf, off, ln = cap.buffer, cap.payload_off[udp], cap.payload_len[udp]
    first = buf[np.minimum(off, buf.size - 1)] if buf.size else np.zeros(udp.size, np.uint8)
    stx = ((first == mavlink.STX_V1) | (first == mavlink.STX_V2)) & (ln > 0)
    vil = np.zeros(udp.size, np.bool_)
    r = np.flatnonzero((villas.version_of(first) >= 0) & (ln >= villas.HEADER) & (ln % 4 == 0))
    if r.size:
        o = off[r]
        n = (buf[o + 2].astype(np.int64) << 8) | buf[o + 3].astype(np.int64)
        vil[r] = villas.HEADER + 4 * n <= ln[r]
    return stx, vil


def _native_buffer(cap: CaptureTable) -> bool:
    """The table addresses the file's own bytes (the native reader), so TCP can be walked."""
    fmt = FORMATS.get(cap.format)
    return fmt is not None and fmt.is_format(bytes(cap.buffer[:16]))


def _tcp_flow(cap: CaptureTable, s: TcpStream) -> FlowProtocol:
    frames = mavlink.decode_tcp(s)
    tcp = {"segments": s.segments, "retransmitted": s.retransmitted, "out_of_order": s.out_of_order,
           "syn_seen": s.syn_seen, "fragments": s.fragments,
           "gaps": [{"stream_offset": g.stream_offset, "size": g.size} for g in s.gaps]}
    fp = _classify("tcp", (s.src, s.sport, s.dst, s.dport), s.segments, int(s.data.size),
                   frames, cap.ts_ns[frames.record], None, np.zeros(0, np.int64))
    fp.tcp = tcp
    return fp


def flow_protocols(cap: CaptureTable) -> list[FlowProtocol]:
    """The UDP flows that speak a HIL protocol, and every TCP direction, busiest first per transport.

    A UDP flow is looked at only when its datagrams start with a MAVLink marker (a quarter of
    them) or a VILLAS header (half): the others are in ``udp_flows`` and not repeated here.

    Examples
    --------
    >>> flows = flow_protocols(read_capture("ipal_transcriber-MAVLink.pcap"))  # doctest: +SKIP
    >>> flows[0].protocol, flows[0].messages["message"].tolist()[:2]  # doctest: +SKIP
    ('MAVLink v2', ['HEARTBEAT', 'SYS_STATUS'])
    """
    out: list[FlowProtocol] = []
    groups = cap.flow_groups()  # the same grouping as the summary's udp_flows (computed once)
    udp, codes = groups.rows, groups.codes
    stx, vil = _looks_like(cap, udp)
    k = groups.first.size
    size = np.bincount(codes, minlength=k)
    n_stx = np.bincount(codes[stx], minlength=k)
    n_vil = np.bincount(codes[vil], minlength=k)
    # only the flows with enough such datagrams are decoded (the others cannot pass): capinfo stays fast
    want = np.flatnonzero((n_stx >= STX_SHARE * size) | (n_vil >= VILLAS_SHARE * size))
    if want.size:
        firsts = groups.first[want]
        for f in want[np.lexsort((firsts, -size[want]))]:  # busiest first, then the earliest
            rows = udp[codes == f]
            r0 = int(rows[0])
            ends = (bytes16_to_ip(cap.src_ip[r0]), int(cap.sport[r0]), bytes16_to_ip(cap.dst_ip[r0]),
                    int(cap.dport[r0]))
            frames = mavlink.decode_capture(cap, rows) if n_stx[f] >= STX_SHARE * rows.size else None
            samples = villas.decode_capture(cap, rows) if n_vil[f] >= VILLAS_SHARE * rows.size else None
            fp = _classify("udp", ends, int(rows.size), int(cap.payload_len[rows].sum()), frames,
                           cap.ts_ns[frames.record] if frames is not None else np.zeros(0, np.int64),
                           samples, cap.ts_ns[samples.record] if samples is not None else np.zeros(0, np.int64))
            if fp.protocol is not None:
                out.append(fp)
    if np.any(cap.ip_proto == 6) and _native_buffer(cap):
        out.extend(_tcp_flow(cap, s) for s in tcp_streams(cap))
    return out


def protocols_text(flows: list[FlowProtocol]) -> str:
    """capinfo's text lines for the flows whose protocol was detected.

    Examples
    --------
    >>> protocols_text([])
    'Protocols:           none detected'
    """
    found = [f for f in flows if f.protocol is not None]
    if not found:
        return "Protocols:           none detected"
    lines = [f"Protocols:           {len(found)} flows"]
    for f in found:
        lines += f.to_text()
    return "\n".join(lines)
