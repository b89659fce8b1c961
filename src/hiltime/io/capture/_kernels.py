"""numba kernels: the sequential walks over record/block headers, and the L2-L4 decode.

Walking a pcap file is inherently sequential (each record's length says where the
next starts), so it is a compiled loop; it runs twice (count, then fill) so that
no over-sized arrays are allocated.  The decode kernel is one pass per record;
:mod:`.decode` has the vectorised numpy equivalent, and the benchmark compares them.
``cache=True`` keeps the compiled code in ``__pycache__`` between runs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# walk status codes: defined beside the record index (numba-free), so that reading their
# meaning does not load the compiler
from .records import (  # noqa: F401 - re-exported for the format modules
    NG_BAD_BOM,
    NG_BAD_LENGTH,
    NG_OK,
    NG_TOO_BIG,
    NG_TRAILER,
    NG_TRUNC_BODY,
    NG_TRUNC_HEADER,
    PCAP_OK,
    PCAP_TOO_BIG,
    PCAP_TRUNC_DATA,
    PCAP_TRUNC_HEADER,
)

NG_MAX_BLOCK = 16 * 1024 * 1024  # libpcap's INITIAL_MAX_BLOCKSIZE


@njit(cache=True, inline="always")
def _u32(buf, o, big):  # type: ignore[no-untyped-def]
    if big:
        return (np.int64(buf[o]) << 24) | (np.int64(buf[o + 1]) << 16) | (np.int64(buf[o + 2]) << 8) | np.int64(buf[o + 3])
    return (np.int64(buf[o + 3]) << 24) | (np.int64(buf[o + 2]) << 16) | (np.int64(buf[o + 1]) << 8) | np.int64(buf[o])


@njit(cache=True, inline="always")
def _s32(v):  # type: ignore[no-untyped-def]
    return v - 4294967296 if v >= 2147483648 else v


@njit(cache=True)
def walk_pcap(buf, start, big, hdrsize, nano, snapshot, maxsnap, lengths_mode, fill,
              ts_ns, data_off, caplen, origlen):  # pragma: no cover - compiled
    """Walk pcap records from ``start``; fill the arrays when ``fill``.

    Returns (n_records, status, status_offset, status_value, n_over_snap, first_over_snap_off).
    ``lengths_mode``: 0 as stored, 1 caplen/len swapped, 2 swapped when caplen > len.
    """
    n = 0
    pos = start
    end = buf.shape[0]
    n_over = 0
    first_over = -1
    scale = 1 if nano else 1000
    while True:
        if pos == end:
            return n, PCAP_OK, pos, 0, n_over, first_over
        if end - pos < hdrsize:
            return n, PCAP_TRUNC_HEADER, pos, end - pos, n_over, first_over
        # tv_sec is unsigned 32-bit (the pcap specification, as Wireshark reads it: 1970..2106);
        # libpcap 1.10 sign-extends it (2038-01-19 onwards read as 1901..1969): the one
        # difference from libpcap.  The fraction is sign-extended as libpcap does (a fraction
        # >= 2**31 is invalid either way).
        sec = _u32(buf, pos, big)
        frac = _s32(_u32(buf, pos + 4, big))
        cl = _u32(buf, pos + 8, big)
        ol = _u32(buf, pos + 12, big)
        if lengths_mode == 1 or (lengths_mode == 2 and cl > ol):
            cl, ol = ol, cl
        if cl > maxsnap:
            return n, PCAP_TOO_BIG, pos, cl, n_over, first_over
        data = pos + hdrsize
        if end - data < cl:
            return n, PCAP_TRUNC_DATA, pos, cl, n_over, first_over
        keep = cl
        if cl > snapshot:
            # libpcap reads `snapshot` bytes, discards the rest, reports caplen = snapshot
            keep = snapshot
            if first_over < 0:
                first_over = pos
            n_over += 1
        if fill:
            ts_ns[n] = sec * 1000000000 + frac * scale
            data_off[n] = data
            caplen[n] = keep
            origlen[n] = ol
        n += 1
        pos = data + cl


@njit(cache=True)
def walk_pcapng(buf, start, big, fill, blk_off, blk_type, blk_len, blk_big):  # pragma: no cover
    """Walk pcapng blocks from ``start`` (an SHB), switching byte order at each SHB.

    Returns (n_blocks, status, status_offset, status_value).
    """
    n = 0
    pos = start
    end = buf.shape[0]
    while True:
        if pos == end:
            return n, NG_OK, pos, 0
        if end - pos < 8:
            return n, NG_TRUNC_HEADER, pos, end - pos
        btype = _u32(buf, pos, big)
        if btype == 0x0A0D0D0A:  # palindromic: an SHB reads the same in both orders
            if end - pos < 12:
                return n, NG_TRUNC_HEADER, pos, end - pos
            b0 = buf[pos + 8]
            if b0 == 0x4D and buf[pos + 9] == 0x3C and buf[pos + 10] == 0x2B and buf[pos + 11] == 0x1A:
                big = False
            elif b0 == 0x1A and buf[pos + 9] == 0x2B and buf[pos + 10] == 0x3C and buf[pos + 11] == 0x4D:
                big = True
            else:
                return n, NG_BAD_BOM, pos, 0
        tlen = _u32(buf, pos + 4, big)
        if tlen < 12 or tlen % 4 != 0:
            return n, NG_BAD_LENGTH, pos, tlen
        if tlen > NG_MAX_BLOCK:
            return n, NG_TOO_BIG, pos, tlen
        if end - pos < tlen:
            return n, NG_TRUNC_BODY, pos, tlen
        if _u32(buf, pos + tlen - 4, big) != tlen:
            return n, NG_TRAILER, pos, tlen
        if fill:
            blk_off[n] = pos
            blk_type[n] = btype
            blk_len[n] = tlen
            blk_big[n] = big
        n += 1
        pos += tlen


@njit(cache=True)
def pcapng_packet_fields(buf, off, btype, blen, big, local_id, ts, caplen, origlen, data_off,
                         short):  # pragma: no cover - compiled
    """Fixed fields of EPB (6), SPB (3) and OPB (2) blocks at ``off`` (one pass, in place).

    ``caplen`` of an SPB is its packet length here (the caller caps it by the
    interface's snapshot length); ``short`` marks blocks too small for their fields.
    """
    for i in range(off.shape[0]):
        o = off[i]
        t = btype[i]
        b = big[i]
        if t == 3:
            if blen[i] < 16:
                short[i] = True
                continue
            local_id[i] = 0
            ts[i] = 0
            ln = _u32(buf, o + 8, b)
            caplen[i] = ln
            origlen[i] = ln
            data_off[i] = o + 12
            continue
        if blen[i] < 32:
            short[i] = True
            continue
        if t == 6:
            local_id[i] = _u32(buf, o + 8, b)
        elif b:
            local_id[i] = (np.int64(buf[o + 8]) << 8) | np.int64(buf[o + 9])
        else:
            local_id[i] = (np.int64(buf[o + 9]) << 8) | np.int64(buf[o + 8])
        ts[i] = (np.uint64(_u32(buf, o + 12, b)) << np.uint64(32)) | np.uint64(_u32(buf, o + 16, b))
        caplen[i] = _u32(buf, o + 20, b)
        origlen[i] = _u32(buf, o + 24, b)
        data_off[i] = o + 28


@njit(cache=True, inline="always")
def _u16be(buf, o):
    return (np.int64(buf[o]) << 8) | np.int64(buf[o + 1])


@njit(cache=True)
def decode_kernel(buf, data_off, caplen, link_type, ip_version, src, dst, ip_proto,
                  fragment, sport, dport, payload_off, payload_len):  # pragma: no cover
    """Decode L2 (per link type), IPv4/IPv6 and UDP of every record, in place.

    The rules are those of :func:`hiltime.io.capture.decode.decode_numpy`; the
    two are tested to agree.  Returns nothing; output arrays must be pre-set to
    their "none" values (0, -1, False); ``payload_off`` may be ``data_off`` itself.
    """
    n = data_off.shape[0]
    for i in range(n):
        base = data_off[i]
        # payload_off may be data_off itself (decoded in place, no temporary column): record
        # i's offset is read above, before its payload offset is written
        payload_off[i] = -1
        cl = caplen[i]
        lt = link_type[i]
        l3 = -1
        fam = 0  # 4, 6, or 0 = from the version nibble, -1 = not IP
        if lt == 1:  # Ethernet, with up to 3 VLAN tags
            if cl < 14:
                continue
            et = _u16be(buf, base + 12)
            o = 14
            k = 0
            while (et == 0x8100 or et == 0x88A8 or et == 0x9100) and k < 3:
                if cl < o + 4:
                    et = -1
                    break
                et = _u16be(buf, base + o + 2)
                o += 4
                k += 1
            if et == 0x0800:
                fam = 4
            elif et == 0x86DD:
                fam = 6
            else:
                continue
            l3 = o
        elif lt == 113:  # Linux cooked v1: protocol at 14, header 16
            if cl < 16:
                continue
            et = _u16be(buf, base + 14)
            if et == 0x0800:
                fam = 4
            elif et == 0x86DD:
                fam = 6
            else:
                continue
            l3 = 16
        elif lt == 276:  # Linux cooked v2: protocol at 0, header 20
            if cl < 20:
                continue
            et = _u16be(buf, base)
            if et == 0x0800:
                fam = 4
            elif et == 0x86DD:
                fam = 6
            else:
                continue
            l3 = 20
        elif lt == 101 or lt == 12 or lt == 14:
            l3 = 0
        elif lt == 228:
            l3 = 0
            fam = 4
        elif lt == 229:
            l3 = 0
            fam = 6
        elif lt == 0 or lt == 108:  # BSD NULL (writer's byte order) / LOOP (network order)
            if cl < 4:
                continue
            af = _u32(buf, base, lt == 108)
            if lt == 0 and (af & 0xFFFF0000) != 0:
                af = _u32(buf, base, True)
            if af == 2:
                fam = 4
            elif af == 10 or af == 24 or af == 28 or af == 30:
                fam = 6
            else:
                continue
            l3 = 4
        else:
            continue
        if cl <= l3:
            continue
        ver = buf[base + l3] >> 4
        if fam == 0:
            fam = ver
        if fam != ver:
            continue
        o = base + l3
        avail = cl - l3
        l4 = -1
        proto = -1
        first_frag = True
        if fam == 4:
            if avail < 20:
                continue
            ihl = (buf[o] & 0x0F) * 4
            if ihl < 20 or avail < ihl:
                continue
            ip_version[i] = 4
            src[i, 10] = 0xFF
            src[i, 11] = 0xFF
            dst[i, 10] = 0xFF
            dst[i, 11] = 0xFF
            for j in range(4):
                src[i, 12 + j] = buf[o + 12 + j]
                dst[i, 12 + j] = buf[o + 16 + j]
            proto = int(buf[o + 9])
            ip_proto[i] = proto
            ff = _u16be(buf, o + 6)
            if (ff & 0x2000) != 0 or (ff & 0x1FFF) != 0:
                fragment[i] = True
                first_frag = (ff & 0x1FFF) == 0
            l4 = l3 + ihl
        elif fam == 6:
            if avail < 40:
                continue
            ip_version[i] = 6
            for j in range(16):
                src[i, j] = buf[o + 8 + j]
                dst[i, j] = buf[o + 24 + j]
            nh = int(buf[o + 6])
            p = l3 + 40
            # walk extension headers (hop-by-hop, routing, fragment, AH, dest opts, mobility)
            for _ in range(16):
                if nh == 0 or nh == 43 or nh == 60 or nh == 135 or nh == 139 or nh == 140:
                    if cl < p + 2:
                        nh = -2
                        break
                    nxt = int(buf[base + p])
                    p += (int(buf[base + p + 1]) + 1) * 8
                    nh = nxt
                elif nh == 44:
                    if cl < p + 8:
                        nh = -2
                        break
                    fragment[i] = True
                    fo = _u16be(buf, base + p + 2)
                    first_frag = (fo & 0xFFF8) == 0
                    nh = int(buf[base + p])
                    p += 8
                elif nh == 51:
                    if cl < p + 2:
                        nh = -2
                        break
                    nxt = int(buf[base + p])
                    p += (int(buf[base + p + 1]) + 2) * 4
                    nh = nxt
                else:
                    break
            if nh == -2:
                continue  # extension headers cut off by the snapshot: protocol unknown
            proto = nh
            ip_proto[i] = proto
            l4 = p
        if proto != 17 or not first_frag or cl < l4 + 8:
            continue
        ulen = _u16be(buf, base + l4 + 4)
        if ulen < 8:
            continue
        sport[i] = _u16be(buf, base + l4)
        dport[i] = _u16be(buf, base + l4 + 2)
        payload_off[i] = base + l4 + 8
        have = cl - l4 - 8
        payload_len[i] = ulen - 8 if ulen - 8 < have else have
