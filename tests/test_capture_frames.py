"""Builders of frames and pcap/pcapng files for the capture tests (plus checks of the builders).

Everything is written from the format specifications with ``struct`` so the
tests do not depend on the reader under test; scapy checks the frames below.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import ipaddress
import struct
from dataclasses import dataclass, field
from pathlib import Path

# ---------------------------------------------------------------- L2-L4 frames


def udp(sport: int, dport: int, payload: bytes, length: int | None = None) -> bytes:
    ln = 8 + len(payload) if length is None else length
    return struct.pack(">HHHH", sport, dport, ln, 0) + payload


def ipv4(src: str, dst: str, proto: int, payload: bytes, *, options: bytes = b"", mf: bool = False,
         frag_off: int = 0, ident: int = 1, total_length: int | None = None, tos: int = 0, ttl: int = 64) -> bytes:
    assert len(options) % 4 == 0
    ihl = 5 + len(options) // 4
    tl = 4 * ihl + len(payload) if total_length is None else total_length
    ff = (0x2000 if mf else 0) | (frag_off // 8)
    hdr = struct.pack(">BBHHHBBH4s4s", 0x40 | ihl, tos, tl, ident, ff, ttl, proto, 0,
                      ipaddress.IPv4Address(src).packed, ipaddress.IPv4Address(dst).packed)
    return hdr + options + payload


def ipv6(src: str, dst: str, nh: int, payload: bytes, *, ext: list[tuple[int, bytes]] | None = None) -> bytes:
    """IPv6 with extension headers ``ext`` = [(type, body)] in order; body excludes nh/len bytes."""
    chain = b""
    types = [t for t, _ in (ext or [])] + [nh]
    for k, (t, body) in enumerate(ext or []):
        nxt = types[k + 1]
        if t == 44:  # fragment header: fixed 8 bytes, body = 6 bytes (offset/flags, id)
            assert len(body) == 6
            chain += bytes([nxt, 0]) + body
        elif t == 51:  # AH: length in 4-byte units minus 2
            assert (len(body) + 2) % 4 == 0
            chain += bytes([nxt, (len(body) + 2) // 4 - 2]) + body
        else:
            assert (len(body) + 2) % 8 == 0
            chain += bytes([nxt, (len(body) + 2) // 8 - 1]) + body
    first = types[0]
    plen = len(chain) + len(payload)
    return (struct.pack(">IHBB", 0x60000000, plen, first, 64) + ipaddress.IPv6Address(src).packed
            + ipaddress.IPv6Address(dst).packed + chain + payload)


def frag6(offset: int, more: bool, ident: int = 7) -> tuple[int, bytes]:
    return 44, struct.pack(">HI", (offset // 8) << 3 | (1 if more else 0), ident)


def eth(ethertype: int, payload: bytes, *, vlans: list[tuple[int, int]] | None = None,
        pad_to: int = 0) -> bytes:
    tags = b"".join(struct.pack(">HH", tpid, vid) for tpid, vid in (vlans or []))
    # 802.1Q layout: dst, src, [TPID, TCI]..., ethertype
    frame = b"\x02\x00\x00\x00\x00\x01" + b"\x02\x00\x00\x00\x00\x02"
    frame += tags + struct.pack(">H", ethertype) + payload
    return frame.ljust(pad_to, b"\x00")


def sll(proto: int, payload: bytes) -> bytes:
    return struct.pack(">HHH8sH", 0, 1, 6, b"\x02\x00\x00\x00\x00\x01\x00\x00", proto) + payload


def sll2(proto: int, payload: bytes) -> bytes:
    return struct.pack(">HHIHBB8s", proto, 0, 2, 1, 0, 6, b"\x02\x00\x00\x00\x00\x01\x00\x00") + payload


def null(af: int, payload: bytes, big: bool = False) -> bytes:
    return struct.pack(">I" if big else "<I", af) + payload


def loop(af: int, payload: bytes) -> bytes:
    return struct.pack(">I", af) + payload


# ---------------------------------------------------------------- files


def pcap_file(records: list[tuple[int, bytes]], *, linktype: int = 1, nano: bool = False,
              big: bool = False, snaplen: int = 65535, origlen: dict[int, int] | None = None,
              version: tuple[int, int] = (2, 4)) -> bytes:
    """A pcap file of ``records`` = [(ts_ns, data)]; ``origlen`` overrides by record index."""
    o = ">" if big else "<"
    magic = 0xA1B23C4D if nano else 0xA1B2C3D4
    out = [struct.pack(f"{o}IHHiIII", magic, version[0], version[1], 0, 0, snaplen, linktype)]
    for i, (ts, data) in enumerate(records):
        sec, frac = divmod(ts, 1_000_000_000)
        if not nano:
            frac //= 1000
        ol = (origlen or {}).get(i, len(data))
        out.append(struct.pack(f"{o}IIII", sec, frac, len(data), ol) + data)
    return b"".join(out)


def _opt(code: int, value: bytes, o: str) -> bytes:
    return struct.pack(f"{o}HH", code, len(value)) + value + b"\x00" * (-len(value) % 4)


def _block(btype: int, body: bytes, o: str) -> bytes:
    body += b"\x00" * (-len(body) % 4)
    tl = 12 + len(body)
    return struct.pack(f"{o}II", btype, tl) + body + struct.pack(f"{o}I", tl)


@dataclass
class Iface:
    linktype: int = 1
    snaplen: int = 65535
    tsresol: int | None = None  # the raw if_tsresol byte
    tsoffset: int | None = None  # seconds


@dataclass
class Section:
    big: bool = False
    interfaces: list[Iface] = field(default_factory=lambda: [Iface()])
    # ("epb", iface, ts_units, data[, origlen]) | ("spb", data[, origlen]) |
    # ("opb", iface, ts_units, data) | ("raw", btype, body) | ("idb", Iface)
    blocks: list[tuple] = field(default_factory=list)


def pcapng_file(sections: list[Section]) -> bytes:
    out = []
    for s in sections:
        o = ">" if s.big else "<"
        shb = struct.pack(f"{o}IHHq", 0x1A2B3C4D, 1, 0, -1) + _opt(0, b"", o)
        out.append(_block(0x0A0D0D0A, shb, o))

        def idb(itf: Iface, o: str = o) -> bytes:
            opts = b""
            if itf.tsresol is not None:
                opts += _opt(9, bytes([itf.tsresol]), o)
            if itf.tsoffset is not None:
                opts += _opt(14, struct.pack(f"{o}q", itf.tsoffset), o)
            if opts:
                opts += _opt(0, b"", o)
            return _block(1, struct.pack(f"{o}HHI", itf.linktype, 0, itf.snaplen) + opts, o)

        for itf in s.interfaces:
            out.append(idb(itf))
        for b in s.blocks:
            kind = b[0]
            if kind == "epb":
                _, itf_id, t, data, *rest = b
                ol = rest[0] if rest else len(data)
                body = struct.pack(f"{o}IIIII", itf_id, t >> 32, t & 0xFFFFFFFF, len(data), ol) + data
                out.append(_block(6, body, o))
            elif kind == "opb":
                _, itf_id, t, data = b
                body = struct.pack(f"{o}HHIIII", itf_id, 0, t >> 32, t & 0xFFFFFFFF, len(data), len(data)) + data
                out.append(_block(2, body, o))
            elif kind == "spb":
                _, data, *rest = b
                ol = rest[0] if rest else len(data)
                out.append(_block(3, struct.pack(f"{o}I", ol) + data, o))
            elif kind == "raw":
                out.append(_block(b[1], b[2], o))
            elif kind == "idb":
                out.append(idb(b[1]))
            else:
                raise ValueError(kind)
    return b"".join(out)


# ---------------------------------------------------------------- libpcap itself, via ctypes (an oracle)


class _Timeval(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_usec", ctypes.c_long)]


class _PktHdr(ctypes.Structure):
    _fields_ = [("ts", _Timeval), ("caplen", ctypes.c_uint32), ("len", ctypes.c_uint32)]


def libpcap() -> ctypes.CDLL | None:
    for cand in (ctypes.util.find_library("pcap"), "libpcap.so.1", "libpcap.so.0.8", "libpcap.so"):
        if not cand:
            continue
        try:
            lib = ctypes.CDLL(cand)
        except OSError:
            continue
        lib.pcap_open_offline_with_tstamp_precision.restype = ctypes.c_void_p
        lib.pcap_open_offline_with_tstamp_precision.argtypes = [ctypes.c_char_p, ctypes.c_uint, ctypes.c_char_p]
        lib.pcap_next_ex.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.POINTER(_PktHdr)),
                                     ctypes.POINTER(ctypes.c_void_p)]
        lib.pcap_close.argtypes = [ctypes.c_void_p]
        return lib
    return None


def libpcap_read(lib: ctypes.CDLL, path: Path) -> tuple[list[tuple[int, int, int]], bool]:
    """Records (ts_ns, caplen, len) as libpcap delivers them at nanosecond precision; error flag."""
    err = ctypes.create_string_buffer(512)
    p = lib.pcap_open_offline_with_tstamp_precision(str(path).encode(), 1, err)  # 1 = nano
    assert p, err.value
    out = []
    hdr = ctypes.POINTER(_PktHdr)()
    data = ctypes.c_void_p()
    try:
        while True:
            r = lib.pcap_next_ex(p, ctypes.byref(hdr), ctypes.byref(data))
            if r != 1:
                return out, r == -1
            h = hdr.contents
            out.append((h.ts.tv_sec * 10**9 + h.ts.tv_usec, h.caplen, h.len))
    finally:
        lib.pcap_close(p)



# ---------------------------------------------------------------- checks of the builders


def test_frames_parse_in_scapy() -> None:
    from scapy.layers.inet import IP, UDP
    from scapy.layers.inet6 import IPv6
    from scapy.layers.l2 import Dot1Q, Ether

    f = eth(0x8100, b"", vlans=[])  # plain build sanity
    assert len(f) == 14
    v = eth(0x0800, ipv4("10.0.0.1", "10.0.0.2", 17, udp(1000, 2000, b"hello")),
            vlans=[(0x8100, 5), (0x8100, 6)])
    p = Ether(v)
    assert p[Dot1Q].vlan == 5 and p[UDP].sport == 1000 and bytes(p[UDP].payload) == b"hello"
    q = IPv6(ipv6("2001:db8::1", "2001:db8::2", 17, udp(7, 9, b"xy"), ext=[(0, b"\x01\x04\x00\x00\x00\x00")]))
    assert q[UDP].dport == 9 and q.src == "2001:db8::1"
    r = IP(ipv4("1.2.3.4", "5.6.7.8", 17, udp(1, 2, b"z"), options=b"\x01\x01\x01\x00"))
    assert r.ihl == 6 and r[UDP].sport == 1


def test_pcapng_builder_reads_in_scapy(tmp_path) -> None:
    from scapy.utils import RawPcapNgReader

    data = pcapng_file([Section(blocks=[("epb", 0, 1_000_000, b"\x00" * 20)])])
    p = tmp_path / "x.pcapng"
    p.write_bytes(data)
    with RawPcapNgReader(str(p)) as r:
        pkts = list(r)
    assert len(pkts) == 1 and pkts[0][0] == b"\x00" * 20
