"""Where a scope CSV's bytes come from: a bounded head for sniffing and headers, the body streamed.

A reader must know what it is reading before it reads it all: only the first
:data:`HEADER_BYTES` are read to sniff the format and parse the header rows;
the body is then read in blocks (:class:`~._table.Table`).  Files that are not
regular files (a FIFO, ``/dev/zero``, a socket) are refused before a byte is
read: they can block forever or never end.
"""

from __future__ import annotations

import io
import os
import stat
from dataclasses import dataclass
from typing import IO

from ...errors import InputFileError, ScopeFormatError
from ._table import Table

#: Bytes of the file's start read before anything else: every header row must lie within them.
HEADER_BYTES = 256 * 1024
#: Bytes of the head given (decoded) to the sniffers.
SNIFF_BYTES = 16384

_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


@dataclass
class Source:
    """An open scope CSV: its head (cut at a line end) and the file to stream the body from."""

    f: IO[bytes]
    path: str
    head: bytes
    mac: bool  # classic-Mac line ends (CR only): read as LF

    def table(self, offset: int, first_line_no: int, sep: bytes, path: str, nfields: int | None = None) -> Table:
        """The data rows from byte ``offset`` (a line start within :attr:`head`) on."""
        return Table(self.f, offset, first_line_no, sep, path, nfields, self.mac)


def from_file(f: IO[bytes], path: str) -> Source:
    """Read the head of an open binary file (positioned at its start; seekable)."""
    try:
        raw = f.read(HEADER_BYTES + 1)
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    head = raw[:HEADER_BYTES]
    mac = b"\n" not in head[:SNIFF_BYTES] and b"\r" in head[:SNIFF_BYTES]
    if mac:
        head = head.replace(b"\r", b"\n")
    if len(raw) > HEADER_BYTES:  # more follows: never hand a parser half a line
        cut = head.rfind(b"\n")
        if cut < 0:
            raise ScopeFormatError(f"{path}: line 1: longer than {HEADER_BYTES // 1024} KiB: not an oscilloscope / logic-analyzer CSV")
        head = head[: cut + 1]
    return Source(f, path, head, mac)


def from_bytes(data: bytes, path: str) -> Source:
    """A source over bytes in memory."""
    return from_file(io.BytesIO(data), path)


def open_regular(name: str) -> IO[bytes]:
    """Open ``name`` for reading if it is a regular file; a one-line error for anything else.

    Opened non-blocking first, so that a FIFO without a writer cannot hang the open.
    """
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise InputFileError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise InputFileError(f"{name}: is a directory, not a scope CSV") from None
    except OSError as exc:
        raise InputFileError(f"{name}: cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise InputFileError(f"{name}: is a directory, not a scope CSV")
        if not stat.S_ISREG(st.st_mode):
            kind = next((k for test, k in _KINDS if test(st.st_mode)), "not a regular file")
            raise InputFileError(f"{name}: is {kind}, not a regular file: save the scope export to a file and give that file")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
