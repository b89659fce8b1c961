"""The packet table every capture reader returns (:class:`CaptureTable`).

One row per record of the file, in file order, as parallel numpy arrays.  The
packet bytes stay in :attr:`CaptureTable.buffer` (the memory-mapped file for
the native reader); UDP payloads are addressed by offset into it, so nothing
is copied per packet.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ...units import NS_PER_S

if TYPE_CHECKING:  # pandas loads in ~0.3 s: only for .to_pandas(), not for capinfo --json
    import pandas as pd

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
    import pandas as pd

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
    #: :meth:`flow_groups`, computed once (the summary and the protocols both group by flow)
    _groups: FlowGroups | None = field(default=None, init=False, repr=False, compare=False)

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
        if not k:
            return np.zeros(idx.shape[0], dtype=dt), ok
        rows = np.flatnonzero(ok)
        starts = poff[rows] + offset
        if k in (1, 2, 4, 8):
            # one gather of k-byte words from a strided view (stride 1) of the buffer, the raw
            # bytes then read as `dtype`: no (n, k) byte matrix
            words = np.ndarray(shape=(self.buffer.shape[0] - k + 1,), dtype=f"u{k}", buffer=self.buffer,
                               strides=(1,)) if rows.size else np.zeros(0, f"u{k}")
            got = words[starts].view(dt)
        else:
            got = self.buffer[starts[:, None] + np.arange(k, dtype=np.int64)].reshape(-1).view(dt)
        if rows.size == idx.shape[0]:
            return got, ok
        values = np.zeros(idx.shape[0], dtype=dt)
        values[rows] = got
        return values, ok

    def to_pandas(self) -> pd.DataFrame:
        """One row per record; addresses as text (categorical)."""
        import pandas as pd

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
        The table of :meth:`flows`.
        """
        return self.flows().to_pandas()

    def flow_groups(self) -> FlowGroups:
        """The UDP records grouped by flow (computed once per table).

        Examples
        --------
        >>> g = read_capture("plant.pcap").flow_groups()  # doctest: +SKIP
        >>> g.first.size  # doctest: +SKIP
        2
        """
        if self._groups is None:
            udp = self.sport >= 0
            if bool(udp.all()):  # the usual capture: no copies of the address columns
                rows = np.arange(self.n_records, dtype=np.int64)
                codes, first = _group_flows(self.src_ip, self.sport, self.dst_ip, self.dport)
            else:
                rows = np.flatnonzero(udp)
                codes, first = _group_flows(self.src_ip[rows], self.sport[rows], self.dst_ip[rows], self.dport[rows])
            self._groups = FlowGroups(rows, codes, first)
        return self._groups

    def flows(self) -> UdpFlows:
        """The UDP flows as a :class:`UdpFlows` (numpy columns; :meth:`UdpFlows.to_pandas`).

        Examples
        --------
        >>> read_capture("plant.pcap").flows().packets  # doctest: +SKIP
        array([250000, 250000])
        """
        g = self.flow_groups()
        sel, inverse, first_of = g.rows, g.codes, g.first
        if sel.size == 0:
            z = np.empty(0, np.int64)
            return UdpFlows([], z, [], z, z, z, z, np.empty(0, np.float64))
        ts = self.ts_ns if sel.size == self.n_records else self.ts_ns[sel]
        counts = np.bincount(inverse, minlength=first_of.size)
        uniq_rows = sel[first_of]
        first = np.full(first_of.size, np.iinfo(np.int64).max, dtype=np.int64)
        last = np.full(first_of.size, np.iinfo(np.int64).min, dtype=np.int64)
        np.minimum.at(first, inverse, ts)
        np.maximum.at(last, inverse, ts)
        span = (last - first).astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            rate = np.where(span > 0, (counts - 1) * float(NS_PER_S) / span, np.nan)
        order = np.lexsort((first, -counts))  # most packets first, then earliest; stable
        rows = uniq_rows[order]
        return UdpFlows(
            src=[bytes16_to_ip(u) for u in self.src_ip[rows]],
            sport=self.sport[rows].astype(np.int64),
            dst=[bytes16_to_ip(u) for u in self.dst_ip[rows]],
            dport=self.dport[rows].astype(np.int64),
            packets=counts[order].astype(np.int64),
            first_ns=first[order],
            last_ns=last[order],
            rate_pps=rate[order],
        )


@dataclass(frozen=True, eq=False)
class FlowGroups:
    """The UDP records of a capture grouped by (src, sport, dst, dport).

    Attributes
    ----------
    rows : int64[m]
        The records that are UDP datagrams (``sport >= 0``), in file order.
    codes : int64[m]
        The flow of each, numbered in order of first appearance.
    first : int64[k]
        Per flow, its first row (an index into ``rows``).
    """

    rows: I64
    codes: I64
    first: I64


@dataclass(eq=False)
class UdpFlows:
    """The UDP flows of a capture, most packets first (ties: the earliest first).

    Attributes
    ----------
    src, dst : list of str
        Addresses as text.
    sport, dport, packets, first_ns, last_ns : int64[k]
        Ports, packet count, first and last timestamp (ns since the epoch).
    rate_pps : float64[k]
        ``(packets - 1) / (last - first)`` in packets per second; NaN for one packet.
    """

    src: list[str]
    sport: npt.NDArray[np.int64]
    dst: list[str]
    dport: npt.NDArray[np.int64]
    packets: npt.NDArray[np.int64]
    first_ns: npt.NDArray[np.int64]
    last_ns: npt.NDArray[np.int64]
    rate_pps: npt.NDArray[np.float64]

    COLUMNS = ("src", "sport", "dst", "dport", "packets", "first_ns", "last_ns", "rate_pps")

    def __len__(self) -> int:
        return len(self.src)

    def to_pandas(self) -> pd.DataFrame:
        """One row per flow (the columns of :data:`COLUMNS`)."""
        import pandas as pd

        if not len(self):
            return pd.DataFrame({c: pd.Series(dtype=object if c in ("src", "dst") else "int64")
                                 for c in self.COLUMNS}).astype({"rate_pps": "float64"})
        return pd.DataFrame({c: getattr(self, c) for c in self.COLUMNS})

    def to_records(self) -> list[dict[str, Any]]:
        """JSON-ready rows: ints stay ints, a NaN rate is None."""
        cols = [getattr(self, c) if isinstance(getattr(self, c), list) else getattr(self, c).tolist()
                for c in self.COLUMNS]
        return [{c: (None if isinstance(v, float) and v != v else v) for c, v in zip(self.COLUMNS, row, strict=True)}
                for row in zip(*cols, strict=True)]


def _group_flows(src: npt.NDArray[np.bytes_], sport: npt.NDArray[np.integer[Any]],
                 dst: npt.NDArray[np.bytes_], dport: npt.NDArray[np.integer[Any]]) -> tuple[I64, I64]:
    """Group rows by (src, sport, dst, dport) in O(n): hash, factorize, verify.

    The four keys are mixed into one 64-bit hash per row (each 16-byte address
    as two words), which :func:`_factorize` numbers.
    Every row is then compared with its group's first row, so a hash collision
    cannot merge two flows: if one is ever found, the rows are grouped exactly
    by the (sorting) structured-array path instead.  Returns each row's group
    number and the first row of every group, groups in order of first appearance.
    """
    n = len(sport)
    a = np.ascontiguousarray(src).view(np.uint64).reshape(n, 2)
    b = np.ascontiguousarray(dst).view(np.uint64).reshape(n, 2)
    ports = (np.asarray(sport, np.uint64) << np.uint64(16)) | np.asarray(dport, np.uint64)
    # a word that is the same in every row (the zeros of IPv4-mapped addresses) tells no flow
    # from another: it is neither hashed nor checked
    words = [w for w in (a[:, 0], a[:, 1], b[:, 0], b[:, 1], ports) if not n or not bool((w == w[0]).all())]
    h = np.full(n, 0x9E3779B97F4A7C15, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for word in words:
            h ^= word
            h *= np.uint64(0xBF58476D1CE4E5B9)
            h ^= h >> np.uint64(31)
    codes, first_of = _factorize(h)
    same = np.ones(n, np.bool_)
    for word in words:
        # the group's first value at every row: a gather from a few rows (in cache), then one pass
        same &= word == word[first_of][codes]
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


#: :func:`_factorize` peels off this many groups one by one before sorting what is left
_PEEL = 16


def _factorize(h: npt.NDArray[np.uint64]) -> tuple[I64, I64]:
    """Number the distinct values of ``h`` in order of first appearance; also each group's first row.

    A capture has a few flows with most of its packets: those are taken one at a time
    (the group of the first row not yet numbered; one comparison per remaining row),
    and only what is left after :data:`_PEEL` groups is sorted (``np.unique``).
    """
    n = h.shape[0]
    codes = np.empty(n, dtype=np.int64)
    firsts: list[int] = []
    rest = np.arange(n, dtype=np.int64)
    hr = h
    while rest.size and len(firsts) < _PEEL:
        firsts.append(int(rest[0]))
        same = hr == hr[0]
        codes[rest[same]] = len(firsts) - 1
        keep = ~same
        rest, hr = rest[keep], hr[keep]
    if rest.size:
        _, first_sorted, inverse = np.unique(hr, return_index=True, return_inverse=True)
        order = np.argsort(first_sorted, kind="stable")  # renumber by first appearance
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        codes[rest] = rank[inverse.ravel()] + len(firsts)
        firsts += rest[first_sorted[order]].tolist()
    return codes, np.array(firsts, dtype=np.int64)
