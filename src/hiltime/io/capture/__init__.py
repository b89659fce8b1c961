"""Capture files (pcap, pcapng) -> :class:`CaptureTable`.

One entry point, :func:`read_capture`; each format is a module with an
``is_format(head)`` sniffer and a ``parse(buf, name)`` reader, registered in
:data:`FORMATS`.  The native backend reads the file once (no memory map: a
file truncated under a map kills the process with SIGBUS), walks the record
headers (:mod:`.walk`: vectorised guesses, each verified; the compiled loop for
files without a pattern) and decodes L2-L4 with numpy gathers; the
``scapy`` and ``pyshark`` backends are independent readings of the same file
(see :mod:`.backends`).
"""

from __future__ import annotations

import io
import os
import stat
import warnings
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from ...errors import CaptureFormatError, HiltimeWarning, InputFileError, ParameterError
from ...memtrim import small_pages
from .decode import decode, link_type_name
from .formats import FORMATS, Format, regular_file_size, sniff_format
from .records import Records
from .table import CaptureTable, Damage, bytes16_to_ip, ip_to_bytes16

__all__ = [
    "BACKENDS",
    "FORMATS",
    "CaptureTable",
    "Format",
    "Damage",
    "bytes16_to_ip",
    "ip_to_bytes16",
    "link_type_name",
    "load_buffer",
    "read_capture",
    "regular_file_size",
    "sniff_format",
]


BACKENDS = ("native", "scapy", "pyshark")

Source = str | os.PathLike[str] | BinaryIO


_READ_CHUNK = 1 << 24


def _read_whole(name: str) -> npt.NDArray[np.uint8]:
    """The file's bytes as they are now, read once (not memory-mapped).

    A memory map of a file that someone truncates while it is being read kills the
    process with SIGBUS, with no message; a read just returns fewer bytes: what was
    there is parsed (its last record then shows as truncated damage), with a warning.
    """
    regular_file_size(name)
    try:
        # non-blocking open: a path swapped for a FIFO since the stat must not hang here
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with open(fd, "rb", buffering=0) as fh:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise InputFileError(f"{name}: is no longer a regular file, not a capture file")
            size = int(st.st_size)
            if size == 0:
                raise CaptureFormatError(f"{name}: offset 0: empty file (0 bytes), not a capture")
            buf = np.empty(size, dtype=np.uint8)
            view = memoryview(buf.data)
            got = 0
            while got < size:
                k = fh.readinto(view[got:min(size, got + _READ_CHUNK)])
                if not k:
                    break
                got += k
    except OSError as exc:
        raise InputFileError(f"{name}: cannot read: {exc.strerror or exc}") from None
    if got < size:
        if got == 0:
            raise CaptureFormatError(f"{name}: offset 0: the file was emptied while being read, not a capture")
        warnings.warn(f"{name}: offset {got}: the file shrank from {size} to {got} bytes while being read; "
                      "what was there is read", HiltimeWarning, stacklevel=3)
        buf = buf[:got].copy()
    return buf


def load_buffer(source: Source) -> tuple[npt.NDArray[np.uint8], str]:
    """The bytes of a capture: read once from a path (not memory-mapped), a copy for a file object.

    Raises
    ------
    InputFileError
        The file is missing or unreadable, or not a regular file (a FIFO, a device, a
        directory: each named as what it is).
    CaptureFormatError
        The file is empty.

    Examples
    --------
    >>> import io
    >>> buf, name = load_buffer(io.BytesIO(bytes.fromhex("d4c3b2a1")))
    >>> buf.shape, name
    ((4,), '<file object>')
    """
    if isinstance(source, (str, os.PathLike)):
        name = os.fspath(source)
        return _read_whole(name), name
    name = str(getattr(source, "name", "<file object>"))
    try:
        data = source.read()
    except (OSError, io.UnsupportedOperation) as exc:
        raise InputFileError(f"{name}: cannot read: {exc}") from None
    if not data:
        raise CaptureFormatError(f"{name}: offset 0: empty file (0 bytes), not a capture")
    return np.frombuffer(bytes(data), dtype=np.uint8), name


def table_from_records(rec: Records, buf: npt.NDArray[np.uint8], name: str,
                       engine: str = "numpy") -> CaptureTable:
    """Decode L2-L4 of indexed records into a :class:`CaptureTable`.

    Examples
    --------
    >>> buf, name = load_buffer("x.pcap")  # doctest: +SKIP
    >>> table = table_from_records(pcap.parse(buf, name), buf, name)  # doctest: +SKIP
    """
    # the record offsets are needed only to decode: decode into them (peak memory = table)
    d, notes = decode(buf, rec.data_off, rec.caplen, rec.link_type, engine=engine, in_place=True)
    return CaptureTable(
        path=name, format=rec.format, ts_ns=rec.ts_ns, caplen=rec.caplen, origlen=rec.origlen,
        link_type=rec.link_type, interface=rec.interface, ip_version=d.ip_version,
        src_ip=d.src_ip, dst_ip=d.dst_ip, ip_proto=d.ip_proto, fragment=d.fragment,
        sport=d.sport, dport=d.dport, payload_off=d.payload_off, payload_len=d.payload_len,
        buffer=buf, damage=list(rec.damage), notes=list(rec.notes) + notes,
    )


def read_capture(source: Source, backend: str = "native", *, engine: str = "numpy",
                 warn: bool = True) -> CaptureTable:
    """Read a pcap or pcapng file into a :class:`CaptureTable`.

    Parameters
    ----------
    source : path or binary file object
        The capture (a regular file: a FIFO or a device is refused, named as what it is).
        Paths are read once into memory, not memory-mapped.
    backend : {"native", "scapy", "pyshark"}
        Who reads the file: the native reader (fast, default), scapy, or
        tshark through pyshark (slow; for cross-checks).
    engine : {"numpy", "numba"}
        Native backend only: the L2-L4 decoder (same results; numpy is the default:
        loading numba costs more than it saves on one file).
    warn : bool
        Issue a :class:`~hiltime.errors.HiltimeWarning` per damage found.

    Returns
    -------
    CaptureTable
        Every record in file order; damage in ``.damage``, remarks in ``.notes``.

    Raises
    ------
    CaptureFormatError
        Not a capture in a supported format, or its file header is damaged.
    InputFileError
        The file cannot be read.

    Examples
    --------
    >>> cap = read_capture("captures/plant.pcap")  # doctest: +SKIP
    >>> cap.udp_flows()  # doctest: +SKIP
    """
    if backend == "native":
        with small_pages():  # the file and its columns: no huge-page compaction on a loaded machine
            buf, name = load_buffer(source)
            fmt = sniff_format(bytes(buf[:16]), name)
            rec = FORMATS[fmt].parse(buf, name)
            table = table_from_records(rec, buf, name, engine=engine)
    elif backend in ("scapy", "pyshark"):
        from . import backends

        table = backends.read_with(backend, source)
    else:
        raise ParameterError(f"unknown capture backend {backend!r} (have: {', '.join(BACKENDS)})")
    if warn:
        for dmg in table.damage:
            warnings.warn(dmg.message, HiltimeWarning, stacklevel=2)
    return table
