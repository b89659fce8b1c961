"""MAVLink v1/v2 frames from bytes -> :class:`FrameTable`; message fields on request.

Pure functions of bytes.  The reference is pymavlink (its ``common`` dialect, which also
gives every message's name, CRC_EXTRA and field layout here); the tests decode every
frame of every test file with both and compare name, system, component, sequence and
field values.

API
---
``decode(buf, starts, lengths, records=None) -> FrameTable``
    Frames in byte regions of one buffer (a UDP payload per region, or a reassembled TCP
    stream as one region).  Several frames per region; bytes that are no frame are kept
    out of the table and counted (``garbage_bytes``; ``cut_frames`` for frames the
    region's end cut).
``decode_bytes(data) -> FrameTable``
    The same for one ``bytes`` object (one region).
``decode_capture(cap, rows=None) -> FrameTable``
    The UDP payloads of a :class:`~hiltime.io.capture.CaptureTable` (all UDP records, or
    ``rows``); ``FrameTable.record`` is then the capture's record index.
``fields(table, "HIL_SENSOR", ["time_usec"], sysid=None, compid=None) -> MessageFields``
    Vectorized field values of the frames of one message whose CRC checked, with
    ``.frame`` (rows of the table) and ``.record``; array fields come as 2-D arrays.

Frame table columns (one row per frame, in buffer order): ``record``, ``offset`` (of the
start marker in the buffer), ``version`` (1 or 2), ``payload_len`` (as sent: v2 senders
drop trailing zero bytes, which :func:`fields` puts back), ``seq``, ``sysid``,
``compid``, ``msgid``, ``status`` (:data:`STATUS`: ok, bad CRC, unknown message id
whose CRC cannot be checked, unsupported v2 flags), ``crc_ok`` and ``signed`` (the v2
13-byte signature is present; it is skipped, not verified: there is no key).

Reading follows pymavlink's ``robust_parsing``: a frame whose header is whole is
consumed whole even when its CRC fails, so a bad frame is one row with ``crc_ok`` False
and never shifts the frames after it.

Examples
--------
>>> t = decode_bytes(bytes.fromhex("fe0900010000040000000203517f03ca41"))
>>> t.names().tolist(), t.sysid.tolist(), bool(t.crc_ok[0])
(['HEARTBEAT'], [1], True)
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from functools import cache
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from . import _mavlink_wire as _k
from ._mavlink_wire import BAD_CRC, BAD_FLAGS, OK, STX_V1, STX_V2, UNKNOWN_MSGID
from .capture.table import CaptureTable
from .tcp import TcpStream

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "BAD_CRC", "BAD_FLAGS", "OK", "STATUS", "STX_V1", "STX_V2", "UNKNOWN_MSGID", "FieldLayout",
    "FrameTable", "MessageFields", "MessageType", "decode", "decode_bytes", "decode_capture",
    "decode_tcp", "dialect", "fields", "frame_length", "message_id",
]

I64 = npt.NDArray[np.int64]

#: Frame status codes and what they mean.
STATUS = {OK: "ok", BAD_CRC: "bad CRC", UNKNOWN_MSGID: "unknown message id",
          BAD_FLAGS: "unsupported incompat flags"}

#: struct codes of pymavlink's unpackers -> numpy little-endian dtypes
_DTYPES = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4", "Q": "<u8",
           "q": "<i8", "f": "<f4", "d": "<f8", "c": "S1", "s": "S1"}


@dataclass(frozen=True)
class FieldLayout:
    """Where one field sits in a message's (un-truncated) payload."""

    name: str
    offset: int
    dtype: str
    count: int  # array length (1 for a scalar); strings: their length, dtype S1


@dataclass(frozen=True)
class MessageType:
    """A message of the dialect: id, name, CRC_EXTRA, full payload size and fields."""

    msgid: int
    name: str
    crc_extra: int
    size: int
    fields: dict[str, FieldLayout]


def _layout(fmt: str, names: list[str]) -> tuple[int, dict[str, FieldLayout]]:
    tokens = re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<>=!@"))
    if len(tokens) != len(names):
        raise ValueError(f"pymavlink layout {fmt!r} does not match fields {names}")
    out: dict[str, FieldLayout] = {}
    off = 0
    for (cnt, code), name in zip(tokens, names, strict=True):
        count = int(cnt or 1)
        out[name] = FieldLayout(name, off, _DTYPES[code], count)
        off += struct.calcsize("<" + (cnt or "") + code)
    return off, out


@cache
def dialect() -> dict[int, MessageType]:
    """pymavlink's common dialect as message types by id (built once).

    Examples
    --------
    >>> m = dialect()[107]
    >>> m.name, m.crc_extra, m.size, m.fields["time_usec"].dtype
    ('HIL_SENSOR', 108, 65, '<u8')
    """
    # pymavlink's dialect module takes ~30 ms to import: only when frames are named, not per capinfo
    from pymavlink.dialects.v20 import common

    out: dict[int, MessageType] = {}
    for msgid, cls in common.mavlink_map.items():
        size, layout = _layout(cls.unpacker.format, list(cls.ordered_fieldnames))
        out[int(msgid)] = MessageType(int(msgid), str(cls.msgname), int(cls.crc_extra), size, layout)
    return out


@cache
def _luts() -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.bool_], npt.NDArray[np.object_]]:
    d = dialect()
    top = max(d) + 1
    crc = np.zeros(top, np.uint8)
    known = np.zeros(top, np.bool_)
    names = np.empty(top, dtype=object)
    for i, m in d.items():
        crc[i], known[i], names[i] = m.crc_extra, True, m.name
    return crc, known, names


def message_id(name: str) -> int:
    """The id of a message of the common dialect, by name.

    Examples
    --------
    >>> message_id("HIL_ACTUATOR_CONTROLS")
    93
    """
    for m in dialect().values():
        if m.name == name:
            return m.msgid
    raise KeyError(f"unknown MAVLink message {name!r} (not in the common dialect)")


@dataclass(eq=False)
class FrameTable:
    """MAVLink frames found in a buffer: one row per frame (see the module docstring)."""

    record: I64
    offset: I64
    version: npt.NDArray[np.int8]
    payload_len: npt.NDArray[np.int16]
    seq: npt.NDArray[np.uint8]
    sysid: npt.NDArray[np.uint8]
    compid: npt.NDArray[np.uint8]
    msgid: npt.NDArray[np.int32]
    status: npt.NDArray[np.int8]
    signed: npt.NDArray[np.bool_]
    buffer: npt.NDArray[np.uint8] = field(repr=False)
    garbage_bytes: int = 0
    cut_frames: int = 0

    def __len__(self) -> int:
        return int(self.offset.shape[0])

    @property
    def crc_ok(self) -> npt.NDArray[np.bool_]:
        """The frame's CRC checked against its message's CRC_EXTRA."""
        return self.status == OK

    def names(self) -> npt.NDArray[np.object_]:
        """Message name per frame (``"UNKNOWN_<id>"`` outside the common dialect)."""
        _, known, lut = _luts()
        inside = self.msgid < known.shape[0]
        out = np.empty(len(self), dtype=object)
        ids = self.msgid[inside]
        out[inside] = lut[ids]
        miss = np.flatnonzero(~inside | (out == None))  # noqa: E711 - element-wise
        for i in miss:
            out[i] = f"UNKNOWN_{int(self.msgid[i])}"
        return out

    def payload_offset(self) -> I64:
        """Offset of each frame's payload in :attr:`buffer`."""
        return self.offset + np.where(self.version == 1, _k.HEADER_V1, _k.HEADER_V2)

    def to_pandas(self) -> pd.DataFrame:
        """One row per frame; ``name`` and ``status`` as text (categorical)."""
        import pandas as pd  # tables on request only: capinfo runs without pandas

        status_names = [STATUS[s] for s in sorted(STATUS)]
        return pd.DataFrame({
            "record": self.record, "offset": self.offset, "version": self.version,
            "payload_len": self.payload_len, "seq": self.seq, "sysid": self.sysid,
            "compid": self.compid, "msgid": self.msgid,
            "name": pd.Categorical(self.names()),
            "status": pd.Categorical.from_codes(self.status.astype(np.int64), categories=pd.Index(status_names)),
            "crc_ok": self.crc_ok, "signed": self.signed,
        })


def decode(buf: npt.NDArray[np.uint8], starts: npt.ArrayLike, lengths: npt.ArrayLike,
           records: npt.ArrayLike | None = None) -> FrameTable:
    """Every MAVLink frame in the regions ``buf[starts[i] : starts[i] + lengths[i]]``.

    Parameters
    ----------
    buf : uint8 array
        The bytes (e.g. a capture file's buffer).
    starts, lengths : int arrays
        One region per datagram (or per reassembled stream); a frame never spans two.
    records : int array, optional
        A number per region, copied to ``FrameTable.record`` (default: the region index).

    Examples
    --------
    >>> hb = bytes.fromhex("fe0900010000040000000203517f03ca41")
    >>> buf = np.frombuffer(b"xx" + hb + hb, np.uint8)
    >>> t = decode(buf, [0], [buf.size])
    >>> len(t), t.garbage_bytes, t.offset.tolist()
    (2, 2, [2, 19])
    """
    b = np.ascontiguousarray(buf, dtype=np.uint8)
    s = np.ascontiguousarray(starts, dtype=np.int64).reshape(-1)
    ln = np.ascontiguousarray(lengths, dtype=np.int64).reshape(-1)
    if s.shape != ln.shape:
        raise ValueError("starts and lengths differ in length")
    if s.size and (int(s.min()) < 0 or int((s + ln).max()) > b.shape[0] or int(ln.min()) < 0):
        raise ValueError("a region lies outside the buffer")
    from . import _mavlink_kernel  # numba loads in ~0.5 s: only when frames are decoded

    crc, known, _ = _luts()
    counts = np.zeros(2, np.int64)

    def cols(n: int) -> tuple[np.ndarray, ...]:
        return (np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int8),
                np.empty(n, np.int16), np.empty(n, np.uint8), np.empty(n, np.uint8),
                np.empty(n, np.uint8), np.empty(n, np.int32), np.empty(n, np.int8),
                np.empty(n, np.bool_))

    n = _mavlink_kernel.walk(b, s, ln, False, crc, known, *cols(0), counts)  # type: ignore[call-arg]
    out = cols(int(n))
    _mavlink_kernel.walk(b, s, ln, True, crc, known, *out, counts)  # type: ignore[call-arg]
    region, off, ver, plen, seq, sysid, compid, msgid, status, signed = out
    rec = region if records is None else np.asarray(records, dtype=np.int64).reshape(-1)[region]
    return FrameTable(rec, off, ver, plen, seq, sysid, compid, msgid, status, signed, b,
                      int(counts[0]), int(counts[1]))


def decode_bytes(data: bytes | bytearray | memoryview) -> FrameTable:
    """:func:`decode` of one byte string (one region).

    Examples
    --------
    >>> len(decode_bytes(b"no mavlink here"))
    0
    """
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    return decode(buf, [0], [buf.size])


def decode_capture(cap: CaptureTable, rows: npt.ArrayLike | None = None) -> FrameTable:
    """The MAVLink frames in the UDP payloads of ``cap`` (records ``rows``, default all UDP).

    ``FrameTable.record`` is the capture's record index.

    Examples
    --------
    >>> frames = decode_capture(read_capture("vehicle.pcap"))  # doctest: +SKIP
    """
    idx = np.flatnonzero(cap.payload_off >= 0) if rows is None else np.asarray(rows, np.int64).reshape(-1)
    idx = idx[cap.payload_off[idx] >= 0]
    return decode(cap.buffer, cap.payload_off[idx], cap.payload_len[idx].astype(np.int64), idx)


@dataclass(eq=False)
class MessageFields:
    """Field values of the frames of one message (see :func:`fields`)."""

    message: str
    frame: I64
    record: I64
    values: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def to_pandas(self) -> pd.DataFrame:
        """One row per frame; array fields as ``name_0``, ``name_1`` ...; strings decoded."""
        import pandas as pd  # tables on request only

        cols: dict[str, object] = {"frame": self.frame, "record": self.record}
        for k, v in self.values.items():
            if v.ndim == 1:
                cols[k] = v
            else:
                for j in range(v.shape[1]):
                    cols[f"{k}_{j}"] = v[:, j]
        return pd.DataFrame(cols)


def fields(table: FrameTable, message: str, names: list[str] | tuple[str, ...] | None = None, *,
           sysid: int | None = None, compid: int | None = None) -> MessageFields:
    """Values of ``names`` (default: all fields) in the CRC-checked frames of ``message``.

    Truncated v2 payloads are zero-extended, as the MAVLink 2 specification (and pymavlink)
    read them.  Scalars come as 1-D arrays, arrays as 2-D ``(frames, length)``; a char
    array comes as ``S<length>`` bytes with its trailing NULs dropped.

    Raises
    ------
    KeyError
        The message or a field is not in the common dialect (the message names them).

    Examples
    --------
    >>> t = decode_bytes(bytes.fromhex("fe0900010000040000000203517f03ca41"))
    >>> fields(t, "HEARTBEAT", ["type", "autopilot", "mavlink_version"]).values
    {'type': array([2], dtype=uint8), 'autopilot': array([3], dtype=uint8), 'mavlink_version': array([3], dtype=uint8)}
    """
    mid = message_id(message)
    mt = dialect()[mid]
    want = list(mt.fields) if names is None else list(names)
    for n in want:
        if n not in mt.fields:
            raise KeyError(f"MAVLink message {message} has no field {n!r} (fields: {', '.join(mt.fields)})")
    sel = (table.msgid == mid) & table.crc_ok
    if sysid is not None:
        sel &= table.sysid == sysid
    if compid is not None:
        sel &= table.compid == compid
    rows = np.flatnonzero(sel)
    poff = table.offset[rows] + np.where(table.version[rows] == 1, _k.HEADER_V1, _k.HEADER_V2)
    plen = table.payload_len[rows].astype(np.int64)
    values: dict[str, np.ndarray] = {}
    for n in want:
        f = mt.fields[n]
        values[n] = _gather(table.buffer, poff, plen, f)
    return MessageFields(message, rows.astype(np.int64), table.record[rows], values)


def _gather(buf: npt.NDArray[np.uint8], poff: I64, plen: I64, f: FieldLayout) -> np.ndarray:
    """One field of every frame: bytes past the sent payload read as zero."""
    dt = np.dtype(f.dtype)
    width = dt.itemsize * f.count
    k = poff.shape[0]
    rel = f.offset + np.arange(width, dtype=np.int64)
    if k and bool((plen >= f.offset + width).all()):  # the usual case: nothing truncated
        raw = buf[poff[:, None] + rel]
    else:
        inside = rel[None, :] < plen[:, None]
        idx = np.where(inside, poff[:, None] + rel, 0)
        raw = np.where(inside, buf[idx] if buf.size else 0, 0).astype(np.uint8)
    raw = np.ascontiguousarray(raw, dtype=np.uint8).reshape(k, width)
    if dt.kind == "S":
        return np.array([bytes(r).rstrip(b"\x00") for r in raw], dtype=f"S{f.count}")
    vals = raw.view(dt).reshape(k, f.count) if k else np.zeros((0, f.count), dt)
    return vals[:, 0].astype(dt.newbyteorder("=")) if f.count == 1 else vals.astype(dt.newbyteorder("="))


def frame_length(table: FrameTable) -> I64:
    """Bytes of each frame on the wire (header, payload, CRC, signature)."""
    return (np.where(table.version == 1, _k.HEADER_V1, _k.HEADER_V2) + table.payload_len.astype(np.int64)
            + 2 + np.where(table.signed, _k.SIGNATURE_LEN, 0))


def decode_tcp(stream: TcpStream) -> FrameTable:
    """The frames of a reassembled TCP direction (:func:`hiltime.io.tcp.tcp_streams`).

    No frame is read across a gap in the stream; ``FrameTable.record`` is the record that
    delivered the frame's last byte (the capture time at which the receiver had it whole).
    ``FrameTable.offset`` is into ``stream.data``.

    Examples
    --------
    >>> frames = decode_tcp(tcp_streams(read_capture("sitl.pcap"))[0])  # doctest: +SKIP
    """
    starts = np.array([r[0] for r in stream.regions], np.int64)
    lengths = np.array([r[1] for r in stream.regions], np.int64)
    t = decode(stream.data, starts, lengths)
    t.record = stream.record_at(t.offset + frame_length(t) - 1) if len(t) else t.record
    return t
