"""L2-L4 decoding of capture records: link layer -> IPv4/IPv6 -> UDP.

Pure functions of the file's bytes plus the record index (offset, caplen, link
type).  Two engines implement the same rules: vectorised numpy gathers (the
default: loading numba costs more than it saves on one file; plain Ethernet/IPv4/UDP
records take a fast path) and a numba kernel (one pass per record); tests assert
they agree.

Rules
-----
* Ethernet (1): up to 3 VLAN tags of type 0x8100/0x88a8/0x9100, then 0x0800/0x86dd.
* Linux cooked SLL (113, protocol at byte 14, 16-byte header) and SLL2 (276,
  protocol at byte 0, 20-byte header).
* Raw IP (101, and DLT_RAW 12/14 as libpcap maps them): IPv4 or IPv6 by the
  version nibble; LINKTYPE_IPV4 (228) / IPV6 (229) must carry that version.
* BSD NULL (0): address family in the writer's byte order (read little-endian,
  swapped when the upper 16 bits are set, as tcpdump does); LOOP (108): network
  order.  AF_INET = 2; AF_INET6 = 10, 24, 28 or 30 (Linux, BSDs, Darwin).
* IPv4: IHL honoured (options skipped); IPv6: hop-by-hop, routing, destination
  options, mobility, HIP, shim6, AH and fragment headers skipped.
* A fragment is MF set or a non-zero offset (IPv4), or any IPv6 fragment
  header; only a first fragment can carry the UDP header.
* UDP needs its 8-byte header captured and a length >= 8; the payload length is
  ``min(UDP length - 8, bytes captured)``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]


DECODED_LINK_TYPES: dict[int, str] = {
    0: "NULL",
    1: "EN10MB",
    12: "RAW",
    14: "RAW",
    101: "RAW",
    108: "LOOP",
    113: "LINUX_SLL",
    228: "IPV4",
    229: "IPV6",
    276: "LINUX_SLL2",
}

LINK_TYPE_NAMES: dict[int, str] = {
    **DECODED_LINK_TYPES,
    6: "IEEE802_5",
    8: "SLIP",
    9: "PPP",
    10: "FDDI",
    50: "PPP_HDLC",
    104: "C_HDLC",
    105: "IEEE802_11",
    107: "FRELAY",
    119: "PRISM_HEADER",
    127: "IEEE802_11_RADIO",
    129: "ARCNET_LINUX",
    138: "APPLE_IP_OVER_IEEE1394",
    143: "DOCSIS",
    147: "USER0",
    192: "PPI",
    195: "IEEE802_15_4",
    220: "USB_LINUX_MMAPPED",
    239: "NFLOG",
    249: "USBPCAP",
    258: "PKTAP",
}


def link_type_name(lt: int) -> str:
    """A LINKTYPE_* value as tcpdump names it (the number if unknown).

    Examples
    --------
    >>> link_type_name(113), link_type_name(4242)
    ('LINUX_SLL', '4242')
    """
    return LINK_TYPE_NAMES.get(int(lt), str(int(lt)))


@dataclass
class Decoded:
    """Per-record L3/L4 fields; see :class:`~hiltime.io.capture.table.CaptureTable`."""

    ip_version: npt.NDArray[np.int8]
    src_ip: npt.NDArray[np.bytes_]
    dst_ip: npt.NDArray[np.bytes_]
    ip_proto: npt.NDArray[np.int16]
    fragment: npt.NDArray[np.bool_]
    sport: npt.NDArray[np.int32]
    dport: npt.NDArray[np.int32]
    payload_off: npt.NDArray[np.int64]
    payload_len: npt.NDArray[np.int32]


def _empty(n: int, payload_off: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """The output columns, preset to "none"; ``payload_off`` given: decode into it in place."""
    return (
        np.zeros(n, dtype=np.int8),
        np.zeros((n, 16), dtype=np.uint8),
        np.zeros((n, 16), dtype=np.uint8),
        np.full(n, -1, dtype=np.int16),
        np.zeros(n, dtype=np.bool_),
        np.full(n, -1, dtype=np.int32),
        np.full(n, -1, dtype=np.int32),
        np.full(n, -1, dtype=np.int64) if payload_off is None else payload_off,
        np.zeros(n, dtype=np.int32),
    )


def _finish(parts: tuple[np.ndarray, ...]) -> Decoded:
    ipv, src, dst, proto, frag, sp, dp, poff, plen = parts
    return Decoded(ipv, src.view("S16").reshape(-1), dst.view("S16").reshape(-1),
                   proto, frag, sp, dp, poff, plen)


def decode_numba(buf: npt.NDArray[np.uint8], data_off: npt.NDArray[np.int64],
                 caplen: npt.NDArray[np.int64], link_type: npt.NDArray[np.int32],
                 in_place: bool = False) -> Decoded:
    """Decode with the compiled kernel (:func:`hiltime.io.capture._kernels.decode_kernel`).

    Examples
    --------
    >>> d = decode_numba(buf, data_off, caplen, link_type)  # doctest: +SKIP
    """
    from . import _kernels  # numba loads in ~0.5 s: only when this engine is asked for

    parts = _empty(data_off.shape[0], payload_off=data_off if in_place else None)
    if data_off.shape[0]:
        _kernels.decode_kernel(buf, data_off, caplen, link_type, *parts)
    return _finish(parts)


class _Bytes:
    """Gathers of integers at arbitrary byte offsets of one buffer.

    Each width is a strided view (stride 1 byte) over the same memory, so a
    16/32/64-bit field is one gather instead of one per byte.  The views are in
    the machine's byte order (numpy gathers a byte-swapped dtype several times
    slower); big-endian values are swapped after the gather, raw words (bytes
    to copy as they are) not at all.
    """

    def __init__(self, buf: npt.NDArray[np.uint8]) -> None:
        b = np.asarray(buf)  # a plain ndarray: np.memmap adds overhead to every operation
        self.u8v = b
        self.w16 = self._view(b, np.uint16)
        self.w32 = self._view(b, np.uint32)
        self.w64 = self._view(b, np.uint64)

    @staticmethod
    def _view(b: np.ndarray, dt: type[np.unsignedinteger[Any]]) -> np.ndarray:
        k = np.dtype(dt).itemsize
        m = max(b.shape[0] - k + 1, 0)
        return np.ndarray(shape=(m,), dtype=dt, buffer=b if m else np.zeros(k, np.uint8), strides=(1,))

    def u8(self, idx: np.ndarray) -> np.ndarray:
        return self.u8v[idx].astype(np.int64)

    def u16(self, idx: np.ndarray) -> np.ndarray:
        """Big-endian 16-bit values."""
        v = self.w16[idx]
        return (v.byteswap() if _LITTLE else v).astype(np.int64)

    def u32(self, idx: np.ndarray, big: bool = True) -> np.ndarray:
        v = self.w32[idx]
        return (v.byteswap() if big == _LITTLE else v).astype(np.int64)

    def raw32(self, idx: np.ndarray) -> np.ndarray:
        return self.w32[idx]

    def raw64(self, idx: np.ndarray) -> np.ndarray:
        return self.w64[idx]


_LITTLE = sys.byteorder == "little"
#: bytes 00 00 ff ff (the ::ffff: of an IPv4-mapped address, bytes 8-11) as a raw 32-bit word
_V4_MAPPED_WORD = np.frombuffer(b"\x00\x00\xff\xff", dtype=np.uint32)[0]


def decode_numpy(buf: npt.NDArray[np.uint8], data_off: npt.NDArray[np.int64],
                 caplen: npt.NDArray[np.int64], link_type: npt.NDArray[np.int32]) -> Decoded:
    """Decode with vectorised numpy gathers (same rules as :func:`decode_numba`).

    The records that are the rule (Ethernet, IPv4 without options, not a fragment,
    UDP) are decoded from one gather of their first 42 bytes; every other record
    goes through the general rules (:func:`_decode_general`).

    Examples
    --------
    >>> d = decode_numpy(buf, data_off, caplen, link_type)  # doctest: +SKIP
    """
    n = data_off.shape[0]
    parts = _empty(n)
    if n == 0:
        return _finish(parts)
    base = data_off.astype(np.int64, copy=False)
    cl = caplen.astype(np.int64, copy=False)
    # the usual file has nothing else: slices, not index arrays (several times faster to assign)
    all_cand = bool((link_type == 1).all()) and int(cl.min()) >= _PLAIN
    cand = None if all_cand else np.flatnonzero((link_type == 1) & (cl >= _PLAIN))
    m = n if cand is None else cand.size
    fast = np.zeros(n, np.bool_)
    # in chunks: the 42-byte heads of a chunk stay in the cache (and in memory already paged in)
    for a in range(0, m, _CHUNK):
        b = min(a + _CHUNK, m)
        rows: slice | I64 = slice(a, b) if cand is None else cand[a:b]
        ok, head = _plain_udp4(buf, base[rows])
        if cand is not None and not bool(ok.all()):
            rows = cand[a:b][ok]
            head = head[ok]
            fast[rows] = True
        else:
            # a slice over the whole chunk (several times faster to assign than an index array);
            # its other records get their columns from the general rules below, over these
            fast[rows] = ok
        _plain_fields(parts, rows, head, base, cl)
    if bool(fast.all()):
        return _finish(parts)
    B = _Bytes(buf)
    rest = np.flatnonzero(~fast)
    other = _decode_general(B, base[rest], cl[rest], link_type[rest].astype(np.int64))
    for out, part in zip(parts, other, strict=True):
        out[rest] = part
    return _finish(parts)


#: Ethernet + IPv4 (no options) + UDP headers: the bytes the fast path reads
_PLAIN = 42
#: records per chunk of the fast path
_CHUNK = 1 << 16


def _at(head: npt.NDArray[np.uint8], offset: int, dtype: npt.DTypeLike) -> np.ndarray:
    """The field at byte ``offset`` of every row of ``head`` (a strided view, no copy)."""
    if not head.shape[0]:
        return np.zeros(0, dtype)
    return np.ndarray(shape=(head.shape[0],), dtype=dtype, buffer=head, offset=offset, strides=(head.shape[1],))


def _plain_fields(parts: tuple[np.ndarray, ...], rows: slice | I64, head: npt.NDArray[np.uint8],
                  base: I64, cl: I64) -> None:
    """Fill the output columns at ``rows`` from the records' first 42 bytes (plain IPv4/UDP)."""
    ipv, src, dst, proto_out, _, sp, dp, poff, plen = parts
    ipv[rows] = 4
    proto_out[rows] = 17
    src32, dst32 = src.view(np.uint32), dst.view(np.uint32)  # (n, 4) raw words
    src32[rows, 2] = _V4_MAPPED_WORD
    dst32[rows, 2] = _V4_MAPPED_WORD
    src32[rows, 3] = _at(head, 26, np.uint32)  # raw: the address bytes as they are
    dst32[rows, 3] = _at(head, 30, np.uint32)
    sp[rows] = _at(head, 34, ">u2")
    dp[rows] = _at(head, 36, ">u2")
    poff[rows] = base[rows] + _PLAIN
    plen[rows] = np.minimum(_at(head, 38, ">u2").astype(np.int64) - 8, cl[rows] - _PLAIN)


def _plain_udp4(buf: npt.NDArray[np.uint8], base: I64) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.uint8]]:
    """Which Ethernet records (>= 42 bytes captured) are IPv4 without options, unfragmented, UDP, length >= 8.

    Also returns the first 42 bytes of every record, (k, 42): one gather of 42-byte items
    (a strided view of the buffer, stride 1) reads each record's headers in one go,
    where a gather per field would read its cache lines again for every field.
    """
    m = buf.shape[0] - _PLAIN + 1
    rows = np.ndarray(shape=(max(m, 0),), dtype=f"V{_PLAIN}", buffer=buf if m > 0 else np.zeros(_PLAIN, np.uint8),
                      strides=(1,))
    head = rows[base].view(np.uint8).reshape(-1, _PLAIN)
    ok = (head[:, 12] == 0x08) & (head[:, 13] == 0x00) & (head[:, 14] == 0x45)  # IPv4, IHL 5
    ok &= ((head[:, 20] & 0x3F) == 0) & (head[:, 21] == 0)  # no MF, offset 0
    ok &= head[:, 23] == 17  # UDP
    ok &= _at(head, 38, ">u2") >= 8  # UDP length
    return ok, head


def ipv6_walk(B: _Bytes, hdr: I64, end: I64) -> tuple[I64, I64, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Walk IPv6 extension headers: (upper-layer protocol, its buffer offset, fragment, first fragment).

    ``hdr``: buffer offsets of IPv6 headers (40 bytes captured), ``end``: where each record's
    captured bytes end.  Hop-by-hop, routing, destination options, mobility, HIP, shim6, AH and
    fragment headers are skipped (at most 16); protocol -2 where a header is cut by the capture.
    The UDP decoder and the TCP reassembly (:mod:`hiltime.io.tcp`) both use it.
    """
    n = hdr.shape[0]
    frag = np.zeros(n, dtype=np.bool_)
    first = np.ones(n, dtype=np.bool_)
    nh = B.u8(hdr + 6)
    p = hdr + 40
    for _ in range(16):
        gen = np.isin(nh, (0, 43, 60, 135, 139, 140))
        fr = nh == 44
        ah = nh == 51
        active = gen | fr | ah
        if not active.any():
            break
        need = np.where(fr, 8, 2)
        cut = active & (end < p + need)
        nh = np.where(cut, -2, nh)
        a = np.flatnonzero(active & ~cut)
        pa = p[a]
        nxt = B.u8(pa)
        hl = B.u8(pa + 1)
        is_fr = fr[a]
        is_ah = ah[a]
        step = np.where(is_fr, 8, np.where(is_ah, (hl + 2) * 4, (hl + 1) * 8))
        fa = a[is_fr]
        if fa.size:
            frag[fa] = True
            first[fa] = (B.u16(p[fa] + 2) & 0xFFF8) == 0
        nh[a] = nxt
        p[a] += step
    return nh, p, frag, first


def ipv6_upper_layer(buf: npt.NDArray[np.uint8], hdr: I64, end: I64) -> tuple[I64, I64]:
    """(upper-layer protocol, its offset in ``buf``) of the IPv6 headers at ``hdr``: :func:`ipv6_walk`.

    Examples
    --------
    >>> hdr = bytes([0x60, 0, 0, 0, 0, 28, 0, 64]) + bytes(32) + bytes([6, 0]) + bytes(6)  # hop-by-hop, then TCP
    >>> ipv6_upper_layer(np.frombuffer(hdr + bytes(20), np.uint8), np.array([0]), np.array([68]))
    (array([6]), array([48]))
    """
    nh, upper, _, _ = ipv6_walk(_Bytes(buf), np.asarray(hdr, np.int64), np.asarray(end, np.int64))
    return nh, upper


def _decode_general(B: _Bytes, base: I64, cl: I64, lt: I64) -> tuple[np.ndarray, ...]:
    """The decoding rules for every link type and IP header, on the records given."""
    n = base.shape[0]
    parts = _empty(n)
    ipv, src, dst, proto_out, frag, sp, dp, poff, plen = parts
    l3 = np.full(n, -1, dtype=np.int64)
    fam = np.full(n, -1, dtype=np.int64)  # 0 = by version nibble

    def set_family(rows: np.ndarray, et: np.ndarray, hdr: int | np.ndarray) -> None:
        f = np.where(et == 0x0800, 4, np.where(et == 0x86DD, 6, -1))
        fam[rows] = f
        l3[rows] = np.where(f > 0, hdr, -1)

    # Ethernet with VLAN tags
    r = np.flatnonzero((lt == 1) & (cl >= 14))
    if r.size:
        et = B.u16(base[r] + 12)
        o = np.full(r.size, 14, dtype=np.int64)
        for _ in range(3):
            tag = (et == 0x8100) | (et == 0x88A8) | (et == 0x9100)
            short = tag & (cl[r] < o + 4)
            et = np.where(short, -1, et)
            t = np.flatnonzero(tag & ~short)
            if t.size == 0:
                break
            et[t] = B.u16(base[r[t]] + o[t] + 2)
            o[t] += 4
        set_family(r, et, o)
    r = np.flatnonzero((lt == 113) & (cl >= 16))
    if r.size:
        set_family(r, B.u16(base[r] + 14), 16)
    r = np.flatnonzero((lt == 276) & (cl >= 20))
    if r.size:
        set_family(r, B.u16(base[r]), 20)
    raw = np.isin(lt, (101, 12, 14))
    l3[raw] = 0
    fam[raw] = 0
    for code, version in ((228, 4), (229, 6)):
        m = lt == code
        l3[m] = 0
        fam[m] = version
    r = np.flatnonzero(((lt == 0) | (lt == 108)) & (cl >= 4))
    if r.size:
        b = base[r]
        le = B.u32(b, big=False)
        be = B.u32(b)
        af = np.where((lt[r] == 108) | ((le & 0xFFFF0000) != 0), be, le)
        f = np.where(af == 2, 4, np.where(np.isin(af, (10, 24, 28, 30)), 6, -1))
        fam[r] = f
        l3[r] = np.where(f > 0, 4, -1)

    ok = (l3 >= 0) & (cl > l3)
    r = np.flatnonzero(ok)
    ver = B.u8(base[r] + l3[r]) >> 4
    f = np.where(fam[r] == 0, ver, fam[r])
    keep = f == ver
    r, f = r[keep], f[keep]
    l4 = np.full(n, -1, dtype=np.int64)
    first = np.ones(n, dtype=np.bool_)

    # IPv4
    v4 = r[f == 4]
    if v4.size:
        o = base[v4] + l3[v4]
        avail = cl[v4] - l3[v4]
        good = avail >= 20
        v4, o, avail = v4[good], o[good], avail[good]
        ihl = (B.u8(o) & 0x0F) * 4
        good = (ihl >= 20) & (avail >= ihl)
        v4, o, ihl = v4[good], o[good], ihl[good]
        ipv[v4] = 4
        src32, dst32 = src.view(np.uint32), dst.view(np.uint32)  # (n, 4) raw words
        src32[v4, 2] = _V4_MAPPED_WORD  # ::ffff:a.b.c.d
        dst32[v4, 2] = _V4_MAPPED_WORD
        src32[v4, 3] = B.raw32(o + 12)
        dst32[v4, 3] = B.raw32(o + 16)
        proto_out[v4] = B.u8(o + 9)
        ff = B.u16(o + 6)
        frag[v4] = ((ff & 0x2000) != 0) | ((ff & 0x1FFF) != 0)
        first[v4] = (ff & 0x1FFF) == 0
        l4[v4] = l3[v4] + ihl

    # IPv6 with extension headers
    v6 = r[f == 6]
    if v6.size:
        v6 = v6[cl[v6] - l3[v6] >= 40]
        o = base[v6] + l3[v6]
        ipv[v6] = 6
        src64, dst64 = src.view(np.uint64), dst.view(np.uint64)  # (n, 2) raw words
        src64[v6, 0] = B.raw64(o + 8)
        src64[v6, 1] = B.raw64(o + 16)
        dst64[v6, 0] = B.raw64(o + 24)
        dst64[v6, 1] = B.raw64(o + 32)
        nh, pabs, isfrag, isfirst = ipv6_walk(B, o, base[v6] + cl[v6])
        frag[v6] = isfrag
        first[v6] = isfirst
        good = nh != -2
        v6, nh, p = v6[good], nh[good], (pabs - base[v6])[good]
        proto_out[v6] = nh
        l4[v6] = p

    u = np.flatnonzero((proto_out == 17) & first & (l4 >= 0) & (cl >= l4 + 8))
    if u.size:
        o = base[u] + l4[u]
        ulen = B.u16(o + 4)
        good = ulen >= 8
        u, o, ulen = u[good], o[good], ulen[good]
        sp[u] = B.u16(o)
        dp[u] = B.u16(o + 2)
        poff[u] = o + 8
        plen[u] = np.minimum(ulen - 8, cl[u] - l4[u] - 8)
    return parts


ENGINES = {"numba": decode_numba, "numpy": decode_numpy}


def decode(buf: npt.NDArray[np.uint8], data_off: npt.NDArray[np.int64],
           caplen: npt.NDArray[np.int64], link_type: npt.NDArray[np.int32],
           engine: str = "numpy", in_place: bool = False) -> tuple[Decoded, list[str]]:
    """Decode every record and say what could not be decoded.

    With ``in_place`` (numba engine), ``data_off`` is consumed: it becomes the
    payload-offset column, which saves a column of temporaries the size of the
    record count.

    Returns
    -------
    decoded : Decoded
    notes : list of str
        One line per undecoded link type (with its record count), and the
        number of IP fragments.

    Examples
    --------
    >>> frame = bytes(12) + b"\x08\x06" + bytes(28)  # an ARP frame
    >>> buf = np.frombuffer(frame, np.uint8)
    >>> d, notes = decode(buf, np.array([0]), np.array([len(frame)]), np.array([1], np.int32))
    >>> int(d.ip_version[0]), int(d.sport[0]), notes
    (0, -1, [])
    """
    try:
        fn = ENGINES[engine]
    except KeyError:
        raise ValueError(f"unknown decode engine {engine!r} (have: {', '.join(ENGINES)})") from None
    if in_place and engine == "numba" and data_off.dtype == np.int64 and data_off.flags.c_contiguous and data_off.flags.writeable:
        d = decode_numba(buf, data_off, caplen, link_type, in_place=True)
    else:
        d = fn(buf, data_off, caplen, link_type)
    notes: list[str] = []
    if link_type.size:
        lo, hi = int(link_type.min()), int(link_type.max())
        if lo == hi:  # the usual case; np.unique would sort a copy of the column
            types, counts = [lo], [int(link_type.size)]
        else:
            ut, uc = np.unique(link_type, return_counts=True)
            types, counts = ut.tolist(), uc.tolist()
        for t, c in zip(types, counts, strict=True):
            if t not in DECODED_LINK_TYPES:
                notes.append(f"link type {t} ({link_type_name(t)}) not decoded: {c} records")
    nfrag = int(np.count_nonzero(d.fragment))
    if nfrag:
        nudp = int(np.count_nonzero(d.fragment & (d.ip_proto == 17)))
        notes.append(f"{nfrag} IP fragments ({nudp} UDP); only first fragments give UDP ports, "
                     "datagrams are not reassembled")
    return d, notes
