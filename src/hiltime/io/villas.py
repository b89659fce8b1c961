"""VILLASnode binary samples (``villas.binary``) from bytes -> :class:`SampleTable`.

The layout, as VILLASnode defines it (``include/villas/formats/msg_format.hpp``, struct
``Message``; ``lib/formats/villas_binary.cpp``, ``villas_binary_sscan``), all in network
byte order (``msg_ntoh``)::

    offset 0   u8   version (4 bits, MSG_VERSION = 2), type (2 bits: 0 data, 1 start, 2 stop), 2 reserved
    offset 1   u8   source_index
    offset 2   u16  length: number of 4-byte values
    offset 4   u32  sequence
    offset 8   u32  origin timestamp, seconds since the epoch
    offset 12  u32  origin timestamp, nanoseconds
    offset 16  length x 4 bytes: float32 or int32 values (which one is the node's configuration)

Several samples may follow one another in a datagram (``villas_binary_sscan`` reads them
until the datagram ends); a datagram whose length is not a multiple of 4 is refused.  The
version's place in byte 0 depends on how the sender's compiler laid out the bit field: the
struct puts it in the high nibble on a little-endian host, and VILLASnode's own recorded
``etc/labs/lab3.pcap`` has it in the low nibble (``0x02``); both are accepted, reported
as ``version``.  A datagram that does not parse as whole samples is kept out of the table
and counted (``bad_datagrams``, ``garbage_bytes``).

Examples
--------
>>> raw = bytes.fromhex("02000001 00000007 590b4af2 27fe4ccd 36a7c5ac")
>>> t = decode_bytes(raw)
>>> t.sequence.tolist(), t.origin_ns.tolist(), t.n_values.tolist()
([7], [1493912306670977229], [1])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from .capture.table import CaptureTable

if TYPE_CHECKING:
    import pandas as pd

I64 = npt.NDArray[np.int64]
HEADER = 16
MSG_VERSION = 2


def _version(b0: int) -> int:
    """MSG_VERSION in either nibble (see the module docstring); -1 if neither is a version."""
    if b0 >> 4 == MSG_VERSION and (b0 >> 2) & 3 <= 2:
        return b0 >> 4
    if b0 & 0x0F == MSG_VERSION and (b0 >> 4) & 3 <= 2:
        return b0 & 0x0F
    return -1


_VERSION_LUT = np.array([_version(b) for b in range(256)], dtype=np.int8)


def version_of(first: npt.NDArray[np.uint8]) -> npt.NDArray[np.int8]:
    """The message version a header's first byte gives (-1: not a VILLAS header)."""
    return _VERSION_LUT[first]


def _walk(buf: npt.NDArray[np.uint8], starts: I64, lengths: I64) -> tuple[I64, I64, int, int]:
    """(region, offset) of every sample of the regions that parse whole, bad regions, their bytes.

    Vectorized over regions: one step reads the next header of every region still going, so
    the steps are as many as the most samples in one datagram.
    """
    ok = (lengths > 0) & (lengths % 4 == 0)
    end = starts + lengths
    pos = starts.copy()
    active = np.flatnonzero(ok)
    found_r: list[I64] = []
    found_o: list[I64] = []
    while active.size:
        p = pos[active]
        fits = p + HEADER <= end[active]
        good = fits & (_VERSION_LUT[buf[np.where(fits, p, 0)]] >= 0)
        ok[active[~good]] = False
        active, p = active[good], p[good]
        nxt = p + HEADER + 4 * ((buf[p + 2].astype(np.int64) << 8) | buf[p + 3].astype(np.int64))
        over = nxt > end[active]
        ok[active[over]] = False
        active, p, nxt = active[~over], p[~over], nxt[~over]
        found_r.append(active)
        found_o.append(p)
        pos[active] = nxt
        active = active[nxt < end[active]]
    region = np.concatenate(found_r) if found_r else np.zeros(0, np.int64)
    off = np.concatenate(found_o) if found_o else np.zeros(0, np.int64)
    keep = ok[region]
    region, off = region[keep], off[keep]
    order = np.argsort(off, kind="stable")
    bad = ~ok
    return region[order], off[order], int(np.count_nonzero(bad)), int(lengths[bad].sum())


@dataclass(eq=False)
class SampleTable:
    """VILLASnode samples: one row per sample, in buffer order.

    Attributes
    ----------
    record : int64[n]
        The datagram's record (capture row) or region number.
    offset : int64[n]
        Offset of the sample's header in :attr:`buffer`.
    version, type, source_index : int8/int8/uint8[n]
    n_values : int64[n]
        Values in the sample (4 bytes each).
    sequence : int64[n]
        The sender's sample counter (u32).
    origin_ns : int64[n]
        The origin timestamp (ns since the epoch, on the sender's clock).
    bad_datagrams, garbage_bytes : int
        Regions that do not parse as whole samples, and their bytes.
    """

    record: I64
    offset: I64
    version: npt.NDArray[np.int8]
    type: npt.NDArray[np.int8]
    source_index: npt.NDArray[np.uint8]
    n_values: I64
    sequence: I64
    origin_ns: I64
    buffer: npt.NDArray[np.uint8] = field(repr=False)
    bad_datagrams: int = 0
    garbage_bytes: int = 0

    def __len__(self) -> int:
        return int(self.offset.shape[0])

    def values(self, i: int, dtype: str = ">f4") -> np.ndarray:
        """The values of sample ``i`` (``">f4"`` float, or ``">i4"``/``">u4"`` integers)."""
        o = int(self.offset[i]) + HEADER
        return self.buffer[o : o + 4 * int(self.n_values[i])].view(dtype).astype(np.dtype(dtype).newbyteorder("="))

    def to_pandas(self) -> pd.DataFrame:
        """One row per sample."""
        import pandas as pd  # tables on request only: capinfo runs without pandas

        return pd.DataFrame({
            "record": self.record, "offset": self.offset, "version": self.version, "type": self.type,
            "source_index": self.source_index, "n_values": self.n_values, "sequence": self.sequence,
            "origin_ns": self.origin_ns,
        })


def _be(buf: npt.NDArray[np.uint8], off: I64, k: int) -> I64:
    v = np.zeros(off.shape[0], np.int64)
    for j in range(k):
        v = (v << 8) | buf[off + j].astype(np.int64)
    return v


def decode(buf: npt.NDArray[np.uint8], starts: npt.ArrayLike, lengths: npt.ArrayLike,
           records: npt.ArrayLike | None = None) -> SampleTable:
    """Every sample in the datagrams ``buf[starts[i] : starts[i] + lengths[i]]``.

    Examples
    --------
    >>> buf = np.frombuffer(bytes.fromhex("02000000 00000001 00000002 00000003"), np.uint8)
    >>> t = decode(buf, [0], [16])
    >>> t.sequence.tolist(), t.origin_ns.tolist(), t.n_values.tolist()
    ([1], [2000000003], [0])
    """
    b = np.ascontiguousarray(buf, dtype=np.uint8)
    s = np.ascontiguousarray(starts, dtype=np.int64).reshape(-1)
    ln = np.ascontiguousarray(lengths, dtype=np.int64).reshape(-1)
    if s.shape != ln.shape:
        raise ValueError("starts and lengths differ in length")
    if s.size and (int(s.min()) < 0 or int(ln.min()) < 0 or int((s + ln).max()) > b.shape[0]):
        raise ValueError("a region lies outside the buffer")
    region, off, bad, bad_bytes = _walk(b, s, ln)
    b0 = b[off].astype(np.int64)
    ver = _VERSION_LUT[b0]
    typ = np.where(b0 >> 4 == ver, (b0 >> 2) & 3, (b0 >> 4) & 3).astype(np.int8)
    rec = region if records is None else np.asarray(records, np.int64).reshape(-1)[region]
    origin = _be(b, off + 8, 4) * 1_000_000_000 + _be(b, off + 12, 4)
    return SampleTable(rec, off, ver, typ, b[off + 1].copy(), _be(b, off + 2, 2), _be(b, off + 4, 4),
                       origin, b, bad, bad_bytes)


def decode_bytes(data: bytes | bytearray | memoryview) -> SampleTable:
    """:func:`decode` of one datagram."""
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    return decode(buf, [0], [buf.size])


def decode_capture(cap: CaptureTable, rows: npt.ArrayLike | None = None) -> SampleTable:
    """The samples in the UDP payloads of ``cap`` (records ``rows``, default all UDP).

    Examples
    --------
    >>> samples = decode_capture(read_capture("lab3.pcap"))  # doctest: +SKIP
    """
    idx = np.flatnonzero(cap.payload_off >= 0) if rows is None else np.asarray(rows, np.int64).reshape(-1)
    idx = idx[cap.payload_off[idx] >= 0]
    return decode(cap.buffer, cap.payload_off[idx], cap.payload_len[idx].astype(np.int64), idx)


def is_villas(payload: bytes) -> bool:
    """The datagram parses as whole VILLASnode binary samples.

    Examples
    --------
    >>> is_villas(bytes.fromhex("02000000 00000001 00000002 00000003")), is_villas(b"hello")
    (True, False)
    """
    return len(decode_bytes(payload)) > 0
