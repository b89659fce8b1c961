"""Vectorised Ethernet / IPv4 / IPv6 / TCP frames (one length per batch), as :mod:`.frames` builds UDP.

Examples
--------
>>> import numpy as np
>>> b = tcp_batch([0], np.zeros((1, 4), np.uint8), "02:00:00:00:00:01", "02:00:00:00:00:02",
...               "10.0.0.1", "10.0.0.2", 4560, 50000, seq=[1], ack=[7], flags=0x18)
>>> b.rows.shape, int(b.rows[0, 47])
((1, 58), 24)
"""

from __future__ import annotations

import ipaddress

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from .frames import (
    ETH_IPV4,
    ETH_IPV6,
    FrameBatch,
    _ethernet,
    _ones_complement_fold,
    _put_u16,
    _word_sum,
    internet_checksum,
)

U8 = npt.NDArray[np.uint8]
SYN, ACK, PSH = 0x02, 0x10, 0x08
#: The SYN's options: MSS 1460 (what a Linux host on Ethernet offers).
MSS_OPTION = bytes([2, 4, 0x05, 0xB4])


def _put_u32(rows: U8, col: int, values: npt.ArrayLike) -> None:
    v = np.asarray(values, dtype=np.int64) & 0xFFFFFFFF
    for k in range(4):
        rows[:, col + k] = ((v >> (8 * (3 - k))) & 0xFF).astype(np.uint8)


def tcp_batch(
    ts_ns: npt.ArrayLike, payload: npt.ArrayLike, src_mac: str, dst_mac: str, src_ip: str, dst_ip: str,
    sport: int, dport: int, *, seq: npt.ArrayLike, ack: npt.ArrayLike, flags: int, window: int = 502,
    options: bytes = b"", ip_id: npt.ArrayLike | None = None, ttl: int = 64, kind: int = 0,
) -> FrameBatch:
    """TCP segments carrying the rows of ``payload`` (``uint8[n, m]``, ``m`` may be 0).

    ``seq``/``ack`` are the absolute 32-bit numbers (taken mod 2**32); every segment of the
    batch has the same ``flags`` and ``options`` (a multiple of 4 bytes).  Checksums are
    correct (IPv4 header, TCP over the pseudo header); IPv4 has DF set.
    """
    ts = np.asarray(ts_ns, dtype=np.int64).reshape(-1)
    pl = np.asarray(payload, dtype=np.uint8)
    if pl.ndim != 2 or pl.shape[0] != ts.shape[0] or len(options) % 4:
        raise ParameterError(f"payload must be uint8[{ts.shape[0]}, m] and options a multiple of 4 bytes")
    n, m = pl.shape
    src, dst = ipaddress.ip_address(src_ip), ipaddress.ip_address(dst_ip)
    if src.version != dst.version:
        raise ParameterError(f"mixed IP versions: {src_ip} -> {dst_ip}")
    th = 20 + len(options)
    seg_len = th + m
    if src.version == 4:
        l3 = 20
        rows = _ethernet(n, 14 + l3 + seg_len, src_mac, dst_mac, ETH_IPV4)
        ip = rows[:, 14:34]
        ip[:, 0] = 0x45
        _put_u16(ip, 2, l3 + seg_len)
        _put_u16(ip, 4, np.zeros(n) if ip_id is None else np.asarray(ip_id))
        ip[:, 6] = 0x40
        ip[:, 8] = ttl
        ip[:, 9] = 6
        ip[:, 12:16] = np.frombuffer(src.packed, np.uint8)
        ip[:, 16:20] = np.frombuffer(dst.packed, np.uint8)
        _put_u16(ip, 10, internet_checksum(ip))
    else:
        l3 = 40
        rows = _ethernet(n, 14 + l3 + seg_len, src_mac, dst_mac, ETH_IPV6)
        ip = rows[:, 14:54]
        ip[:, 0] = 0x60
        _put_u16(ip, 4, seg_len)
        ip[:, 6] = 6
        ip[:, 7] = ttl
        ip[:, 8:24] = np.frombuffer(src.packed, np.uint8)
        ip[:, 24:40] = np.frombuffer(dst.packed, np.uint8)
    width = 4 if src.version == 4 else 16
    pseudo = sum(int.from_bytes(a.packed[i : i + 2]) for a in (src, dst) for i in range(0, width, 2)) + 6 + seg_len
    tcp = rows[:, 14 + l3 :]
    _put_u16(tcp, 0, sport)
    _put_u16(tcp, 2, dport)
    _put_u32(tcp, 4, seq)
    _put_u32(tcp, 8, ack)
    tcp[:, 12] = (th // 4) << 4
    tcp[:, 13] = flags
    _put_u16(tcp, 14, window)
    if options:
        tcp[:, 20:th] = np.frombuffer(options, np.uint8)
    tcp[:, th:] = pl
    _put_u16(tcp, 16, _ones_complement_fold(_word_sum(tcp) + np.uint64(pseudo)))
    return FrameBatch(ts_ns=ts, rows=rows, kind=kind)


__all__ = ["ACK", "MSS_OPTION", "PSH", "SYN", "tcp_batch"]
