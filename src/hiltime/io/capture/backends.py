"""Alternative capture backends: scapy and tshark (through pyshark).

They read the file with their own code and dissect with their own layers, so
they are independent checks of the native reader (the tests compare them on
timestamps, lengths, UDP 5-tuples and payloads).  Both are slow (scapy ~10^4,
pyshark ~10^2-10^3 packets/s) and meant for cross-checks, not for analysis.

The table they return has the same columns; its :attr:`buffer` is the
records' bytes back to back (not the file), so ``payload_off`` points there.
Damage is whatever the tool reports (scapy stops silently at a truncated
record; tshark's error message is kept).  Link types are those the tool
reports for the file (scapy: the pcap header / interface list).
"""

from __future__ import annotations

import os
import subprocess
from decimal import Decimal
from typing import Any

import numpy as np

from ...errors import CaptureFormatError, InputFileError, ParameterError
from .formats import regular_file_size, sniff_format
from .table import CaptureTable, Damage, ip_to_bytes16


class _Rows:
    """Accumulates per-record values, then builds a :class:`CaptureTable`."""

    def __init__(self) -> None:
        self.cols: dict[str, list[Any]] = {k: [] for k in (
            "ts_ns", "caplen", "origlen", "link_type", "interface", "ip_version", "src_ip",
            "dst_ip", "ip_proto", "fragment", "sport", "dport", "payload_off", "payload_len")}
        self.chunks: list[bytes] = []
        self.pos = 0

    def add(self, raw: bytes, *, ts_ns: int, origlen: int, link_type: int, interface: int = 0,
            ip_version: int = 0, src: bytes = b"", dst: bytes = b"", proto: int = -1,
            fragment: bool = False, sport: int = -1, dport: int = -1,
            payload_at: int = -1, payload_len: int = 0) -> None:
        c = self.cols
        c["ts_ns"].append(ts_ns)
        c["caplen"].append(len(raw))
        c["origlen"].append(origlen)
        c["link_type"].append(link_type)
        c["interface"].append(interface)
        c["ip_version"].append(ip_version)
        c["src_ip"].append(src)
        c["dst_ip"].append(dst)
        c["ip_proto"].append(proto)
        c["fragment"].append(fragment)
        c["sport"].append(sport)
        c["dport"].append(dport)
        c["payload_off"].append(self.pos + payload_at if payload_at >= 0 else -1)
        c["payload_len"].append(payload_len if payload_at >= 0 else 0)
        self.chunks.append(raw)
        self.pos += len(raw)

    def table(self, path: str, fmt: str, damage: list[Damage], notes: list[str]) -> CaptureTable:
        c = self.cols
        buf = np.frombuffer(b"".join(self.chunks) or b"\x00", dtype=np.uint8)
        types: dict[str, Any] = {"ts_ns": np.int64, "caplen": np.int64, "origlen": np.int64, "link_type": np.int32,
                 "interface": np.int32, "ip_version": np.int8, "src_ip": "S16", "dst_ip": "S16",
                 "ip_proto": np.int16, "fragment": np.bool_, "sport": np.int32, "dport": np.int32,
                 "payload_off": np.int64, "payload_len": np.int32}
        arrays = {k: np.array(c[k], dtype=types[k]) for k in c}
        return CaptureTable(path=path, format=fmt, buffer=buf, damage=damage, notes=notes, **arrays)


def _sniff(path: str) -> str:
    regular_file_size(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not head:
        raise CaptureFormatError(f"{path}: offset 0: empty file (0 bytes), not a capture")
    return sniff_format(head, path)


def read_scapy(path: str) -> CaptureTable:
    """Read with scapy's ``PcapReader`` and dissect with scapy's layers."""
    import scapy.layers.inet  # noqa: F401  (registers the link types)
    import scapy.layers.inet6  # noqa: F401
    import scapy.layers.l2  # noqa: F401
    from scapy.layers.inet import IP, UDP
    from scapy.layers.inet6 import (
        IPv6,
        IPv6ExtHdrDestOpt,
        IPv6ExtHdrFragment,
        IPv6ExtHdrHopByHop,
        IPv6ExtHdrRouting,
    )
    from scapy.utils import PcapReader

    fmt = _sniff(path)
    ext = (IPv6ExtHdrHopByHop, IPv6ExtHdrRouting, IPv6ExtHdrDestOpt, IPv6ExtHdrFragment)
    rows = _Rows()
    damage: list[Damage] = []
    try:
        reader = PcapReader(path)
    except Exception as exc:  # scapy raises Scapy_Exception for anything it cannot open
        raise CaptureFormatError(f"{path}: offset 0: scapy cannot read it: {exc}") from None
    with reader:
        lt_file = int(getattr(reader, "linktype", -1))  # pcap only
        for pkt in reader:
            raw = bytes(pkt.original) if getattr(pkt, "original", None) else bytes(pkt)
            ts_ns = int(Decimal(pkt.time) * 10**9)
            lt = lt_file
            fields: dict[str, Any] = {}
            ip = pkt.getlayer(IP)
            ip6 = pkt.getlayer(IPv6)
            # the outermost IP layer decides (an ICMP error's quoted header does not count)
            outer = ip if ip is not None and (ip6 is None or _depth(pkt, ip) < _depth(pkt, ip6)) else ip6
            upper: Any = None
            if outer is not None and isinstance(outer, IP):
                fields.update(ip_version=4, src=ip_to_bytes16(outer.src), dst=ip_to_bytes16(outer.dst),
                              proto=int(outer.proto), fragment=bool(int(outer.flags) & 1 or outer.frag))
                upper = outer.payload
            elif outer is not None:
                nh = int(outer.nh)
                layer = outer.payload
                frag = False
                while isinstance(layer, ext):
                    frag = frag or isinstance(layer, IPv6ExtHdrFragment)
                    nh = int(layer.nh)
                    layer = layer.payload
                fields.update(ip_version=6, src=ip_to_bytes16(outer.src), dst=ip_to_bytes16(outer.dst),
                              proto=nh, fragment=frag)
                upper = layer
            if upper is not None and type(upper) is UDP:
                udp_bytes = bytes(upper)
                fields.update(sport=int(upper.sport), dport=int(upper.dport),
                              payload_at=len(raw) - len(udp_bytes) + 8,
                              payload_len=len(bytes(upper.payload)) - len(_padding(upper)))
            rows.add(raw, ts_ns=ts_ns, origlen=int(pkt.wirelen or len(raw)), link_type=lt, **fields)
        if lt_file < 0:
            # pcapng: scapy does not say which interface a packet came from; its
            # interface list (filled while reading) gives the link type if there is one
            types = {int(i[0]) for i in getattr(reader, "interfaces", []) if isinstance(i, tuple) and i}
            if len(types) == 1:
                rows.cols["link_type"] = [types.pop()] * len(rows.cols["link_type"])
    return rows.table(path, fmt, damage, ["read by scapy"])


def _depth(pkt: Any, layer: Any) -> int:
    d, cur = 0, pkt
    while cur is not None and cur is not layer and cur.payload:
        cur = cur.payload
        d += 1
    return d


def _padding(layer: Any) -> bytes:
    from scapy.packet import Padding

    pad = layer.getlayer(Padding)
    return bytes(pad) if pad is not None else b""


def read_pyshark(path: str) -> CaptureTable:
    """Read with tshark (through pyshark's JSON output, raw bytes included)."""
    import pyshark

    fmt = _sniff(path)
    rows = _Rows()
    damage: list[Damage] = []
    # no reassembly: like the native reader, a first fragment shows its own UDP header
    prefs = {"ip.defragment": "FALSE", "ipv6.defragment": "FALSE"}
    cap = pyshark.FileCapture(path, keep_packets=False, include_raw=True, use_json=True,
                              override_prefs=prefs)
    error = ""
    try:
        for pkt in cap:
            raw = pkt.get_raw_packet()
            fi = pkt.frame_info
            sec, _, frac = str(fi.time_epoch).partition(".")
            ts_ns = int(sec) * 10**9 + int((frac + "000000000")[:9])
            fields: dict[str, Any] = {}
            names = [layer.layer_name for layer in pkt.layers]
            if "ip" in names and ("ipv6" not in names or names.index("ip") < names.index("ipv6")):
                ip = pkt.ip
                off = int(ip.frag_offset) if hasattr(ip, "frag_offset") else 0
                mf = int(str(ip.flags), 16) & 0x1 if hasattr(ip, "flags") else 0
                fields.update(ip_version=4, src=ip_to_bytes16(ip.src), dst=ip_to_bytes16(ip.dst),
                              proto=int(ip.proto), fragment=bool(off or mf))
            elif "ipv6" in names:
                ip6 = pkt.ipv6
                fields.update(ip_version=6, src=ip_to_bytes16(ip6.src), dst=ip_to_bytes16(ip6.dst),
                              fragment=hasattr(ip6, "fraghdr"))
            if "udp" in names:
                udp = pkt.udp
                fields.update(sport=int(udp.srcport), dport=int(udp.dstport), proto=17)
                pr = udp.get_field("payload_raw") if "payload_raw" in udp.field_names else None
                if pr:
                    fields.update(payload_at=int(pr[1]), payload_len=int(pr[2]))
                else:  # empty payload: it starts right after the header
                    hdr = udp.get_field("srcport_raw")
                    fields.update(payload_at=int(hdr[1]) + 8, payload_len=0)
            rows.add(raw, ts_ns=ts_ns, origlen=int(fi.len), link_type=-1, **fields)
    except (subprocess.SubprocessError, OSError) as exc:
        error = f"tshark failed: {exc}"
    except Exception as exc:  # pyshark raises tshark's complaints as its own exception types
        error = f"tshark stopped: {_tshark_error(exc)}"
    finally:
        try:
            cap.close()
        except Exception as exc:  # a cut-off file: tshark exits 2 after the last good packet
            error = error or f"tshark stopped: {_tshark_error(exc)}"
            cap._running_processes.clear()  # do not raise again from pyshark's __del__
    if error:
        damage.append(Damage(-1, f"{path}: {error.rstrip('.')}; {len(rows.chunks)} packets before it kept", True))
    return rows.table(path, fmt, damage, ["read by tshark (pyshark)"])


def _tshark_error(exc: BaseException) -> str:
    """tshark's own last error line from a pyshark exception, else the exception's first line."""
    text = str(exc)
    for line in text.splitlines():
        if line.startswith("Last error line:"):
            return line.removeprefix("Last error line:").strip()
    return text.splitlines()[0] if text else repr(exc)


def read_with(backend: str, source: Any) -> CaptureTable:
    """Dispatch to a backend; they take paths only."""
    if not isinstance(source, (str, os.PathLike)):
        raise ParameterError(f"the {backend} backend reads paths, not file objects")
    path = os.fspath(source)
    if not os.path.isfile(path):
        raise InputFileError(f"{path}: no such file")
    if backend == "scapy":
        return read_scapy(path)
    if backend == "pyshark":
        return read_pyshark(path)
    raise ParameterError(f"unknown capture backend {backend!r}")
