"""The registered capture formats and the file checks every reader makes (a leaf module).

:data:`FORMATS` maps a format's name to its ``is_format(head)`` sniffer and its
``parse(buf, name)`` reader; :func:`sniff_format` names the format of a file's first bytes;
:func:`regular_file_size` refuses what is not a regular file.  The native reader
(:mod:`hiltime.io.capture`) and the optional backends (:mod:`.backends`) both use them.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ...errors import CaptureFormatError, InputFileError
from . import pcap, pcapng
from .records import Records

__all__ = ["FORMATS", "Format", "regular_file_size", "sniff_format"]


class Format(NamedTuple):
    """A registered capture format."""

    is_format: Callable[[bytes], bool]
    parse: Callable[[npt.NDArray[np.uint8], str], Records]


FORMATS: dict[str, Format] = {
    pcap.NAME: Format(pcap.is_format, pcap.parse),
    pcapng.NAME: Format(pcapng.is_format, pcapng.parse),
}

#: What a path that is not a regular file is, for the error line.
_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def regular_file_size(name: str, what: str = "a capture file") -> int:
    """Size of the regular file ``name``; a one-line error for anything else.

    A FIFO or a device is named as what it is (reading one would block or never end), a
    missing or unreadable file as such.

    Examples
    --------
    >>> regular_file_size("/dev/null")
    Traceback (most recent call last):
    ...
    hiltime.errors.InputFileError: /dev/null: is a character device, not a capture file
    """
    try:
        st = os.stat(name)
    except OSError as exc:
        raise InputFileError(f"{name}: cannot read: {exc.strerror or exc}") from None
    for test, kind in _KINDS:
        if test(st.st_mode):
            hint = ": save it to a regular file first" if kind.startswith("a FIFO") else ""
            raise InputFileError(f"{name}: is {kind}, not {what}{hint}")
    return int(st.st_size)


def sniff_format(head: bytes, name: str = "<input>") -> str:
    """Name of the format whose sniffer accepts ``head``.

    Raises
    ------
    CaptureFormatError
        No format matches; the message lists the supported ones.

    Examples
    --------
    >>> sniff_format(bytes.fromhex("4d3cb2a1"))
    'pcap'
    """
    for fmt, entry in FORMATS.items():
        if entry.is_format(head):
            return fmt
    raise CaptureFormatError(
        f"{name}: offset 0: not a capture file in a supported format "
        f"(supported: {', '.join(FORMATS)}; first bytes {head[:8].hex() or 'none'})"
    )
