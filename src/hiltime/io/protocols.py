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
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from . import mavlink, villas
from .capture import FORMATS
from .capture.table import CaptureTable, bytes16_to_ip
from .tcp import TcpStream, tcp_streams

I64 = npt.NDArray[np.int64]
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
    messages : pandas.DataFrame
        MAVLink: message, msgid, sysid, compid, frames, first_ns, last_ns, rate_hz.
    senders : pandas.DataFrame
        MAVLink: sysid, compid, frames, seq_gaps (places the header seq jumps), seq_lost
        (frames those jumps skip). VILLAS: source_index, samples, seq_gaps, seq_lost,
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
    messages: pd.DataFrame = field(default_factory=pd.DataFrame)
    senders: pd.DataFrame = field(default_factory=pd.DataFrame)
    tcp: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (ns stay ints; a rate that cannot be computed is null)."""
        def rows(df: pd.DataFrame) -> list[dict[str, Any]]:
            return [{str(k): (None if isinstance(v, float) and not np.isfinite(v) else
                         (v.item() if hasattr(v, "item") else v)) for k, v in r.items()}
                    for r in df.to_dict(orient="records")]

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
        for r in self.messages.itertuples(index=False):
            rate = "-" if not np.isfinite(r.rate_hz) else f"{r.rate_hz:.3f} Hz"  # type: ignore[arg-type]
            lines.append(f"    {r.message:<24} sys {r.sysid:>3} comp {r.compid:>3}  {r.frames:>8}  {rate}")
        senders: list[dict[str, Any]] = [{str(k): v for k, v in d.items()}
                                         for d in self.senders.to_dict(orient="records")]
        for d in senders:
            if self.protocol == "VILLAS":
                delay = ("" if d["delay_median_ns"] is None or pd.isna(d["delay_median_ns"]) else
                         f"  capture - origin: min {d['delay_min_ns'] / 1e3:.1f} / median "
                         f"{d['delay_median_ns'] / 1e3:.1f} / max {d['delay_max_ns'] / 1e3:.1f} us")
                lines.append(f"    source {d['source_index']}: {d['samples']} samples, "
                             f"{d['seq_lost']} missing by sequence ({d['seq_gaps']} gaps){delay}")
            else:
                lines.append(f"    sender sys {d['sysid']} comp {d['compid']}: {d['frames']} frames, "
                             f"{d['seq_lost']} missing by seq ({d['seq_gaps']} gaps)")
        return lines


def _rate(n: I64, first: I64, last: I64) -> npt.NDArray[np.float64]:
    span = (last - first).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(span > 0, (n - 1) * 1e9 / span, np.nan)


def _seq_gaps(seq: I64, modulo: int) -> tuple[int, int]:
    """(jumps, frames skipped) of a sender's counter; a repeat or a step back is a jump, not a loss."""
    if seq.size < 2:
        return 0, 0
    d = np.diff(seq) % modulo
    jump = d != 1
    lost = np.where(jump & (d != 0) & (d < modulo // 2), d - 1, 0)
    return int(np.count_nonzero(jump)), int(lost.sum())


def _mavlink_tables(frames: mavlink.FrameTable, ts: I64) -> tuple[pd.DataFrame, pd.DataFrame]:
    ok = np.flatnonzero(frames.crc_ok)
    names = frames.names()[ok]
    key = pd.DataFrame({"message": names, "msgid": frames.msgid[ok].astype(np.int64),
                        "sysid": frames.sysid[ok].astype(np.int64), "compid": frames.compid[ok].astype(np.int64),
                        "ts": ts[ok]})
    g = key.groupby(["message", "msgid", "sysid", "compid"], sort=False)["ts"]
    msgs = g.agg(frames="size", first_ns="min", last_ns="max").reset_index()
    msgs["rate_hz"] = _rate(msgs["frames"].to_numpy(), msgs["first_ns"].to_numpy(), msgs["last_ns"].to_numpy())
    msgs = msgs.sort_values(["frames", "first_ns"], ascending=[False, True], ignore_index=True)
    senders = []
    seq = frames.seq[ok].astype(np.int64)
    by_sender: dict[Any, Any] = key.groupby(["sysid", "compid"], sort=True).indices
    for (s, c), idx in by_sender.items():
        jumps, lost = _seq_gaps(seq[idx], 256)
        senders.append({"sysid": int(s), "compid": int(c), "frames": int(idx.size), "seq_gaps": jumps, "seq_lost": lost})
    return msgs, pd.DataFrame(senders, columns=["sysid", "compid", "frames", "seq_gaps", "seq_lost"])


def _villas_senders(samples: villas.SampleTable, ts: I64) -> pd.DataFrame:
    out = []
    for src in np.unique(samples.source_index):
        m = samples.source_index == src
        jumps, lost = _seq_gaps(samples.sequence[m], 1 << 32)
        delay = ts[m] - samples.origin_ns[m]
        out.append({"source_index": int(src), "samples": int(m.sum()), "seq_gaps": jumps, "seq_lost": lost,
                    "delay_min_ns": int(delay.min()), "delay_median_ns": int(np.median(delay)),
                    "delay_max_ns": int(delay.max())})
    return pd.DataFrame(out)


def _classify(transport: str, ends: tuple[str, int, str, int], packets: int, nbytes: int,
              frames: mavlink.FrameTable, ts_frames: I64,
              samples: villas.SampleTable | None, ts_samples: I64) -> FlowProtocol:
    ok = frames.crc_ok
    good_bytes = int(mavlink.frame_length(frames)[ok].sum())
    if nbytes and good_bytes >= MAVLINK_SHARE * nbytes:
        versions = sorted(set(frames.version[ok].tolist()))
        proto = "MAVLink " + "+".join(f"v{v}" for v in versions)
        msgs, senders = _mavlink_tables(frames, ts_frames)
        return FlowProtocol(transport, *ends, packets, nbytes, proto, int(ok.sum()), int((~ok).sum()),
                            frames.garbage_bytes, msgs, senders)
    if samples is not None and packets and len(samples) and \
            (packets - samples.bad_datagrams) >= VILLAS_SHARE * packets:
        return FlowProtocol(transport, *ends, packets, nbytes, "VILLAS", len(samples), 0,
                            samples.garbage_bytes, pd.DataFrame(), _villas_senders(samples, ts_samples))
    return FlowProtocol(transport, *ends, packets, nbytes, None)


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
    """The protocol of every UDP flow and TCP direction of ``cap``, busiest first per transport.

    Examples
    --------
    >>> flows = flow_protocols(read_capture("ipal_transcriber-MAVLink.pcap"))  # doctest: +SKIP
    >>> flows[0].protocol, flows[0].messages["message"].tolist()[:2]  # doctest: +SKIP
    ('MAVLink v2', ['HEARTBEAT', 'SYS_STATUS'])
    """
    out: list[FlowProtocol] = []
    udp = np.flatnonzero(cap.sport >= 0)
    if udp.size:
        keys = pd.DataFrame({"src": cap.src_ip[udp], "sport": cap.sport[udp], "dst": cap.dst_ip[udp],
                             "dport": cap.dport[udp]})
        groups: dict[Any, Any] = keys.groupby(["src", "sport", "dst", "dport"], sort=False).indices
        items = sorted(groups.items(), key=lambda kv: (-kv[1].size, kv[1][0]))
        for key, idx in items:
            src, sport, dst, dport = key
            rows = udp[idx]
            frames = mavlink.decode_capture(cap, rows)
            samples = villas.decode_capture(cap, rows)
            ends = (bytes16_to_ip(src), int(sport), bytes16_to_ip(dst), int(dport))
            out.append(_classify("udp", ends, int(rows.size), int(cap.payload_len[rows].sum()),
                                 frames, cap.ts_ns[frames.record], samples, cap.ts_ns[samples.record]))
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
