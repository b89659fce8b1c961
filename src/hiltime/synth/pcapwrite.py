"""Fast pcap and pcapng writers (public helpers; other tests use them to make captures).

Both take every record at once: int64-ns timestamps, one contiguous frame
buffer and ``n + 1`` offsets (frame ``i`` is ``frames[offsets[i]:offsets[i+1]]``),
and assemble the file image with vectorised numpy header packing and a compiled
byte-copy kernel, in chunks so that memory stays near the size of the output.

Examples
--------
>>> import io, numpy as np
>>> f = io.BytesIO()
>>> write_pcap(f, np.array([1_500_000_001], np.int64), b"\\x00" * 60, np.array([0, 60]))
>>> len(f.getvalue())
100
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from ..errors import OutputError, ParameterError
from ..outdir import atomic_path
from ._kernels import assemble_records

PCAP_MAGIC_US = 0xA1B2C3D4
PCAP_MAGIC_NS = 0xA1B23C4D
_CHUNK = 1 << 18  # records per assembled chunk

Frames = bytes | bytearray | memoryview | npt.NDArray[np.uint8]


def _as_arrays(ts_ns: npt.ArrayLike, frames: Frames, offsets: npt.ArrayLike) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
    ts = np.asarray(ts_ns)
    if ts.dtype.kind not in "iu":
        raise ParameterError(f"timestamps must be integer nanoseconds, got dtype {ts.dtype}")
    ts = ts.astype(np.int64).reshape(-1)
    buf = np.frombuffer(frames, np.uint8) if not isinstance(frames, np.ndarray) else frames.reshape(-1).view(np.uint8)
    off = np.asarray(offsets, dtype=np.int64).reshape(-1)
    if off.shape[0] != ts.shape[0] + 1:
        raise ParameterError(f"need {ts.shape[0] + 1} offsets for {ts.shape[0]} timestamps, got {off.shape[0]}")
    if off.shape[0] and (off[0] < 0 or off[-1] > buf.shape[0] or np.any(np.diff(off) < 0)):
        raise ParameterError("offsets must be non-decreasing and inside the frame buffer")
    if ts.shape[0] and ts.min() < 0:
        raise ParameterError("timestamps before 1970 cannot be written to pcap")
    return ts, buf, off


@contextmanager
def _open(path_or_file: str | os.PathLike[str] | BinaryIO) -> Iterator[BinaryIO]:
    """A file object; a path is written atomically (temporary file beside it, then os.replace)."""
    if isinstance(path_or_file, str | os.PathLike):
        with atomic_path(path_or_file) as tmp, open(tmp, "wb") as f:
            yield f
    else:
        yield path_or_file


def _records(
    ts_words: npt.NDArray[np.uint32],
    buf: npt.NDArray[np.uint8],
    off: npt.NDArray[np.int64],
    caplen: npt.NDArray[np.int64],
    header_words: int,
    align: int,
    trailer: bool,
) -> Iterator[memoryview]:
    """Yield file-image chunks: per record ``header_words`` u32 words, data (padded), trailer."""
    n = caplen.shape[0]
    hdr = 4 * header_words
    for lo in range(0, n, _CHUNK):
        hi = min(n, lo + _CHUNK)
        cl = np.ascontiguousarray(caplen[lo:hi])
        padded = (cl + (align - 1)) // align * align
        rec = hdr + padded + (4 if trailer else 0)
        starts = np.zeros(hi - lo + 1, np.int64)
        np.cumsum(rec, out=starts[1:])
        out = np.zeros(int(starts[-1]), np.uint8)
        headers = np.ascontiguousarray(ts_words[lo:hi]).astype("<u4").view(np.uint8).reshape(-1, hdr)
        trailers = rec.astype("<u4").view(np.uint8).reshape(-1, 4) if trailer else np.zeros((hi - lo, 0), np.uint8)
        assemble_records(out, starts, headers, buf, np.ascontiguousarray(off[lo:hi]), cl, np.ascontiguousarray(trailers))
        yield memoryview(out.data)


def write_pcap(
    path_or_file: str | os.PathLike[str] | BinaryIO,
    ts_ns: npt.ArrayLike,
    frames: Frames,
    offsets: npt.ArrayLike,
    linktype: int = 1,
    precision: str = "ns",
    snaplen: int = 262144,
) -> None:
    """Write a classic pcap file (little-endian, version 2.4).

    Parameters
    ----------
    path_or_file : path or binary file object
    ts_ns : int64[n]
        Capture time of each record, nanoseconds since the epoch (>= 0).
    frames : bytes-like or uint8 array
        All frames back to back.
    offsets : int64[n + 1]
        Frame ``i`` is ``frames[offsets[i]:offsets[i + 1]]``.
    linktype : int
        LINKTYPE_* of the frames (1 = Ethernet).
    precision : {"ns", "us"}
        Nanosecond magic ``a1b23c4d`` or microsecond magic ``a1b2c3d4``; with
        ``"us"`` timestamps are truncated to the microsecond, as libpcap does.
    snaplen : int
        Frames longer than this are cut to it (``orig_len`` keeps the length).

    Examples
    --------
    >>> import io, numpy as np
    >>> f = io.BytesIO()
    >>> write_pcap(f, [1_000], b"abcd", [0, 4], precision="us")
    >>> f.getvalue()[:4].hex(), len(f.getvalue())
    ('d4c3b2a1', 44)
    """
    if precision not in ("ns", "us"):
        raise ParameterError(f"precision must be 'ns' or 'us', got {precision!r}")
    if not 0 < snaplen <= 0x7FFFFFFF:
        raise ParameterError(f"snaplen must be in 1..2**31-1, got {snaplen}")
    ts, buf, off = _as_arrays(ts_ns, frames, offsets)
    sec = ts // 1_000_000_000
    if ts.shape[0] and sec.max() > 0xFFFFFFFF:
        raise ParameterError("timestamps after 2106 do not fit a pcap record header")
    frac = ts % 1_000_000_000 if precision == "ns" else (ts % 1_000_000_000) // 1000
    origlen = np.diff(off)
    caplen = np.minimum(origlen, snaplen)
    words = np.stack([sec, frac, caplen, origlen], axis=1).astype(np.uint32)
    magic = PCAP_MAGIC_NS if precision == "ns" else PCAP_MAGIC_US
    header = np.array([magic, 0x00040002, 0, 0, snaplen, linktype], dtype="<u4")
    with _open(path_or_file) as f:
        try:
            f.write(header.tobytes())
            for chunk in _records(words, buf, off, caplen, 4, 1, trailer=False):
                f.write(chunk)
        except OSError as exc:
            raise OutputError(f"{getattr(f, 'name', '<file>')}: cannot write: {exc.strerror or exc}") from None


def _option(code: int, value: bytes) -> bytes:
    pad = (-len(value)) % 4
    return code.to_bytes(2, "little") + len(value).to_bytes(2, "little") + value + b"\x00" * pad


def _block(block_type: int, body: bytes) -> bytes:
    total = 12 + len(body)
    return block_type.to_bytes(4, "little") + total.to_bytes(4, "little") + body + total.to_bytes(4, "little")


def write_pcapng(
    path_or_file: str | os.PathLike[str] | BinaryIO,
    ts_ns: npt.ArrayLike,
    frames: Frames,
    offsets: npt.ArrayLike,
    linktype: int = 1,
    snaplen: int = 262144,
    if_name: str | None = None,
    user_appl: str = "hiltime",
    precision: str = "ns",
) -> None:
    """Write a pcapng file: one section, one interface (``if_tsresol`` = 9, ns), EPBs.

    Parameters are those of :func:`write_pcap`; ``if_name`` names the
    interface and ``user_appl`` goes in the section header's ``shb_userappl``.
    ``precision="us"`` writes ``if_tsresol`` = 6 and truncates to the microsecond.

    Examples
    --------
    >>> import io
    >>> f = io.BytesIO()
    >>> write_pcapng(f, [1_000], b"abcd", [0, 4])
    >>> f.getvalue()[:4].hex(), f.getvalue()[8:12].hex()
    ('0a0d0d0a', '4d3c2b1a')
    """
    if not 0 < snaplen <= 0x7FFFFFFF:
        raise ParameterError(f"snaplen must be in 1..2**31-1, got {snaplen}")
    if precision not in ("ns", "us"):
        raise ParameterError(f"precision must be 'ns' or 'us', got {precision!r}")
    ts, buf, off = _as_arrays(ts_ns, frames, offsets)
    tsresol = 9 if precision == "ns" else 6
    if precision == "us":
        ts = ts // 1000
    origlen = np.diff(off)
    caplen = np.minimum(origlen, snaplen)
    n = ts.shape[0]
    block_len = 32 + (caplen + 3) // 4 * 4
    u = ts.astype(np.uint64)
    words = np.stack(
        [
            np.full(n, 6, np.int64),
            block_len,
            np.zeros(n, np.int64),
            (u >> np.uint64(32)).astype(np.int64),
            (u & np.uint64(0xFFFFFFFF)).astype(np.int64),
            caplen,
            origlen,
        ],
        axis=1,
    ).astype(np.uint32)
    shb_opts = _option(4, user_appl.encode()) + _option(0, b"")
    shb = _block(0x0A0D0D0A, (0x1A2B3C4D).to_bytes(4, "little") + (1).to_bytes(2, "little") + (0).to_bytes(2, "little") + (2**64 - 1).to_bytes(8, "little") + shb_opts)
    idb_opts = (_option(2, if_name.encode()) if if_name else b"") + _option(9, bytes([tsresol])) + _option(0, b"")
    idb = _block(1, linktype.to_bytes(2, "little") + b"\x00\x00" + snaplen.to_bytes(4, "little") + idb_opts)
    with _open(path_or_file) as f:
        try:
            f.write(shb + idb)
            for chunk in _records(words, buf, off, caplen, 7, 4, trailer=True):
                f.write(chunk)
        except OSError as exc:
            raise OutputError(f"{getattr(f, 'name', '<file>')}: cannot write: {exc.strerror or exc}") from None


def pcap_bytes(ts_ns: npt.ArrayLike, frames: Frames, offsets: npt.ArrayLike, **kwargs: object) -> bytes:
    """:func:`write_pcap` into memory; returns the file's bytes."""
    f = io.BytesIO()
    write_pcap(f, ts_ns, frames, offsets, **kwargs)  # type: ignore[arg-type]
    return f.getvalue()


def save(path: str | Path, ts_ns: npt.ArrayLike, frames: Frames, offsets: npt.ArrayLike, fmt: str = "pcap", **kwargs: object) -> None:
    """Write ``fmt`` = ``"pcap"`` or ``"pcapng"`` with :func:`write_pcap` / :func:`write_pcapng`."""
    if fmt == "pcap":
        write_pcap(path, ts_ns, frames, offsets, **kwargs)  # type: ignore[arg-type]
    elif fmt == "pcapng":
        write_pcapng(path, ts_ns, frames, offsets, **kwargs)  # type: ignore[arg-type]
    else:
        raise ParameterError(f"capture format must be 'pcap' or 'pcapng', got {fmt!r}")
