"""The packet table every capture reader returns (:class:`CaptureTable`).

One row per record of the file, in file order, as parallel numpy arrays.  The
packet bytes stay in :attr:`CaptureTable.buffer` (the memory-mapped file for
the native reader); UDP payloads are addressed by offset into it, so nothing
is copied per packet.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ...units import NS_PER_S

I64 = npt.NDArray[np.int64]

_V4_MAPPED_PREFIX = b"\x00" * 10 + b"\xff\xff"


@dataclass(frozen=True)
class Damage:
    """Damage found in a capture file.

    Attributes
    ----------
    offset : int
        Byte offset in the file where the damage starts.
    message : str
        One line saying what is wrong (and what was kept).
    stopped : bool
        Reading stopped here (libpcap reports an error); later bytes are unused.
    """

    offset: int
    message: str
    stopped: bool = False


def ip_to_bytes16(address: str | ipaddress.IPv4Address | ipaddress.IPv6Address) -> bytes:
    """Return the 16-byte form used in ``CaptureTable.src_ip``/``dst_ip``.

    IPv4 addresses become IPv4-mapped IPv6 (``::ffff:a.b.c.d``).

    Examples
    --------
    >>> ip_to_bytes16("10.0.0.1").hex()
    '00000000000000000000ffff0a000001'
    """
    ip = ipaddress.ip_address(address) if isinstance(address, str) else address
    if ip.version == 4:
        return _V4_MAPPED_PREFIX + ip.packed
    return ip.packed


def bytes16_to_ip(raw: bytes | np.bytes_) -> str:
    """Format a 16-byte address from a :class:`CaptureTable` as text.

    numpy ``S16`` scalars drop trailing zero bytes, so shorter input is padded;
    ``b''`` (no address) gives ``''``.  IPv4-mapped addresses print as IPv4.

    Examples
    --------
    >>> bytes16_to_ip(ip_to_bytes16("192.168.1.2"))
    '192.168.1.2'
    >>> bytes16_to_ip(ip_to_bytes16("2001:db8::"))
    '2001:db8::'
    """
    b = bytes(raw)
    if not b:
        return ""
    b = b.ljust(16, b"\x00")
    if b[:12] == _V4_MAPPED_PREFIX:
        return str(ipaddress.IPv4Address(b[12:]))
    return str(ipaddress.IPv6Address(b))


def _addr_strings(values: npt.NDArray[np.bytes_]) -> pd.Categorical[str]:
    """Addresses as a categorical of strings (formats each distinct value once)."""
    uniq, inverse = np.unique(values, return_inverse=True)
    # distinct S16 values format to distinct strings (b'' and all-zero are one value)
    names = [bytes16_to_ip(u) for u in uniq]
    return pd.Categorical.from_codes(inverse.ravel().astype(np.int64), categories=pd.Index(names))


@dataclass(eq=False)  # arrays: element-wise == would make dataclass equality ambiguous
class CaptureTable:
    """Packets of one capture file as parallel arrays (one row per record).

    Attributes
    ----------
    path : str
        The file read (or ``"<file object>"``).
    format : str
        ``"pcap"`` or ``"pcapng"``.
    ts_ns : int64[n]
        Record timestamps, ns since the epoch, exactly as libpcap delivers them.
    caplen, origlen : int64[n]
        Captured and original (wire) length of each record.
    link_type : int32[n]
        LINKTYPE_* of the record's interface (as stored in the file).
    interface : int32[n]
        Interface index (pcapng: running index over all sections; pcap: 0).
    ip_version : int8[n]
        4, 6, or 0 (not IP or link type not decoded).
    src_ip, dst_ip : S16[n]
        16 raw address bytes; IPv4 as IPv4-mapped IPv6; empty when not IP.
    ip_proto : int16[n]
        IP protocol / final IPv6 next header; -1 if not IP.
    fragment : bool[n]
        The record is an IP fragment (MF set or offset != 0, or IPv6 fragment header).
    sport, dport : int32[n]
        UDP ports; -1 when the record is not a decodable UDP datagram
        (a first fragment counts when its UDP header was captured).
    payload_off : int64[n]
        Offset of the UDP payload in :attr:`buffer`, -1 if none.
    payload_len : int32[n]
        Captured UDP payload bytes: ``min(UDP length - 8, bytes captured)``; 0 if none.
    buffer : uint8 array
        The file's bytes (read once from the file; never memory-mapped).
    damage : list of Damage
        Damage found (the records before it are all here).
    notes : list of str
        Remarks that are not damage (undecoded link types, fragments, ...).
    """

    path: str
    format: str
    ts_ns: npt.NDArray[np.int64]
    caplen: npt.NDArray[np.int64]
    origlen: npt.NDArray[np.int64]
    link_type: npt.NDArray[np.int32]
    interface: npt.NDArray[np.int32]
    ip_version: npt.NDArray[np.int8]
    src_ip: npt.NDArray[np.bytes_]
    dst_ip: npt.NDArray[np.bytes_]
    ip_proto: npt.NDArray[np.int16]
    fragment: npt.NDArray[np.bool_]
    sport: npt.NDArray[np.int32]
    dport: npt.NDArray[np.int32]
    payload_off: npt.NDArray[np.int64]
    payload_len: npt.NDArray[np.int32]
    buffer: npt.NDArray[np.uint8]
    damage: list[Damage] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def n_records(self) -> int:
        """Number of records read."""
        return int(self.ts_ns.shape[0])

    def __len__(self) -> int:
        return self.n_records

    def payload(self, i: int) -> bytes:
        """The captured UDP payload of record ``i`` (``b''`` if none)."""
        off = int(self.payload_off[i])
        if off < 0:
            return b""
        return bytes(self.buffer[off : off + int(self.payload_len[i])])

    def udp_field(
        self, index: npt.ArrayLike, offset: int, dtype: npt.DTypeLike
    ) -> tuple[np.ndarray, npt.NDArray[np.bool_]]:
        """Read a fixed-size field at ``offset`` into the UDP payload of records ``index``.

        Parameters
        ----------
        index : int array
            Record indices.
        offset : int
            Byte offset of the field within the UDP payload.
        dtype : numpy dtype
            The field's type, with its byte order (e.g. ``">u4"``).

        Returns
        -------
        values : ndarray of ``dtype``
            The field per record (0 where not ``ok``).
        ok : bool array
            False where the record has no UDP payload or it is too short.

        Examples
        --------
        >>> seq, ok = cap.udp_field(np.flatnonzero(cap.dport == 5000), 0, ">u4")  # doctest: +SKIP
        """
        idx = np.asarray(index, dtype=np.int64)
        dt = np.dtype(dtype)
        k = dt.itemsize
        if offset < 0:
            raise ValueError("offset must be >= 0")
        poff = self.payload_off[idx]
        ok = (poff >= 0) & (self.payload_len[idx].astype(np.int64) >= offset + k)
        raw = np.zeros((idx.shape[0], k), dtype=np.uint8)
        rows = np.flatnonzero(ok)
        if rows.size:
            starts = poff[rows] + offset
            raw[rows] = self.buffer[starts[:, None] + np.arange(k, dtype=np.int64)]
        values = raw.reshape(-1).view(dt) if k else np.zeros(idx.shape[0], dtype=dt)
        return values, ok

    def to_pandas(self) -> pd.DataFrame:
        """One row per record; addresses as text (categorical)."""
        return pd.DataFrame(
            {
                "ts_ns": self.ts_ns,
                "caplen": self.caplen,
                "origlen": self.origlen,
                "link_type": self.link_type,
                "interface": self.interface,
                "ip_version": self.ip_version,
                "src": _addr_strings(self.src_ip),
                "dst": _addr_strings(self.dst_ip),
                "ip_proto": self.ip_proto,
                "fragment": self.fragment,
                "sport": self.sport,
                "dport": self.dport,
                "payload_off": self.payload_off,
                "payload_len": self.payload_len,
            }
        )

    def udp_flows(self) -> pd.DataFrame:
        """UDP flows (src, sport, dst, dport) with packet counts, first/last ns and rate.

        ``rate_pps`` is ``(packets - 1) / (last - first)`` in packets per second
        (NaN for a single packet), i.e. the mean rate of a periodic flow.
        """
        cols = ["src", "sport", "dst", "dport", "packets", "first_ns", "last_ns", "rate_pps"]
        sel = np.flatnonzero(self.sport >= 0)
        if sel.size == 0:
            return pd.DataFrame({c: pd.Series(dtype=object if c in ("src", "dst") else "int64")
                                 for c in cols}).astype({"rate_pps": "float64"})
        inverse, first_of = _group_flows(self.src_ip[sel], self.sport[sel], self.dst_ip[sel], self.dport[sel])
        counts = np.bincount(inverse, minlength=first_of.size)
        uniq_rows = sel[first_of]
        ts = self.ts_ns[sel]
        first = np.full(first_of.size, np.iinfo(np.int64).max, dtype=np.int64)
        last = np.full(first_of.size, np.iinfo(np.int64).min, dtype=np.int64)
        np.minimum.at(first, inverse, ts)
        np.maximum.at(last, inverse, ts)
        span = (last - first).astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            rate = np.where(span > 0, (counts - 1) * float(NS_PER_S) / span, np.nan)
        df = pd.DataFrame(
            {
                "src": [bytes16_to_ip(u) for u in self.src_ip[uniq_rows]],
                "sport": self.sport[uniq_rows].astype(np.int64),
                "dst": [bytes16_to_ip(u) for u in self.dst_ip[uniq_rows]],
                "dport": self.dport[uniq_rows].astype(np.int64),
                "packets": counts.astype(np.int64),
                "first_ns": first,
                "last_ns": last,
                "rate_pps": rate,
            }
        )
        return df.sort_values(["packets", "first_ns"], ascending=[False, True], ignore_index=True)


def _group_flows(src: npt.NDArray[np.bytes_], sport: npt.NDArray[np.integer[Any]],
                 dst: npt.NDArray[np.bytes_], dport: npt.NDArray[np.integer[Any]]) -> tuple[I64, I64]:
    """Group rows by (src, sport, dst, dport) in O(n): hash, factorize, verify.

    The four keys are mixed into one 64-bit hash per row (each 16-byte address
    as two words), which pandas factorizes with its hash table in one pass.
    Every row is then compared with its group's first row, so a hash collision
    cannot merge two flows: if one is ever found, the rows are grouped exactly
    by the (sorting) structured-array path instead.  Returns each row's group
    number and the first row of every group, groups in order of first appearance.
    """
    n = len(sport)
    a = np.ascontiguousarray(src).view(np.uint64).reshape(n, 2)
    b = np.ascontiguousarray(dst).view(np.uint64).reshape(n, 2)
    ports = (np.asarray(sport, np.uint64) << np.uint64(16)) | np.asarray(dport, np.uint64)
    h = np.full(n, 0x9E3779B97F4A7C15, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for word in (a[:, 0], a[:, 1], b[:, 0], b[:, 1], ports):
            h ^= word
            h *= np.uint64(0xBF58476D1CE4E5B9)
            h ^= h >> np.uint64(31)
    codes, _ = pd.factorize(h, sort=False)
    codes = codes.astype(np.int64)
    # factorize numbers groups in order of first appearance: a row opens a group
    # exactly where its code exceeds every code before it
    prev_max = np.maximum.accumulate(np.concatenate(([-1], codes[:-1])))
    first_of = np.flatnonzero(codes > prev_max).astype(np.int64)
    head = first_of[codes]
    same = (a == a[head]).all(axis=1) & (b == b[head]).all(axis=1) & (ports == ports[head])
    if bool(same.all()):
        return codes, first_of
    return _group_flows_exact(src, sport, dst, dport)


def _group_flows_exact(src: npt.NDArray[np.bytes_], sport: npt.NDArray[np.integer[Any]],
                       dst: npt.NDArray[np.bytes_], dport: npt.NDArray[np.integer[Any]]) -> tuple[I64, I64]:
    """:func:`_group_flows` by sorting structured rows: slower, and no hash at all."""
    n = len(sport)
    keys = np.empty(n, dtype=[("src", "S16"), ("sport", "i4"), ("dst", "S16"), ("dport", "i4")])
    keys["src"], keys["sport"], keys["dst"], keys["dport"] = src, sport, dst, dport
    _, first_sorted, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first_sorted, kind="stable")  # renumber by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[inverse.ravel()].astype(np.int64), first_sorted[order].astype(np.int64)
