"""The one place where scope CSV formats are registered, sniffed and read (ObsPy-style)."""

from __future__ import annotations

import os
from typing import IO

from ...errors import ParameterError, ScopeFormatError
from . import keysight, picoscope, rigol, saleae, siglent, sigrok, tektronix
from ._source import SNIFF_BYTES, Source, from_bytes, from_file, open_regular
from ._trace import ScopeFormat, ScopeTrace, decode

#: Bytes of the file's start given (decoded) to every sniffer.
HEAD_BYTES = SNIFF_BYTES

#: Every supported format by name, in sniffing order (most specific first).
SCOPE_FORMATS: dict[str, ScopeFormat] = {
    f.name: f
    for mod in (sigrok, tektronix, siglent, keysight, rigol, picoscope, saleae)
    for f in mod.FORMATS
}


def sniff(data: bytes) -> str | None:
    """Name of the first format whose ``is_format`` accepts the head of ``data``, or None.

    Examples
    --------
    >>> sniff(b"Time [s],Channel 0\\n0.000000000,0\\n0.000100000,1\\n")
    'saleae2-digital'
    >>> sniff(b"hello\\n") is None
    True
    """
    raw = data[:HEAD_BYTES]
    if len(data) > HEAD_BYTES and b"\n" in raw:
        raw = raw[: raw.rfind(b"\n")]  # never hand a sniffer half a line
    head = decode(raw)
    for name, fmt in SCOPE_FORMATS.items():
        if fmt.is_format(head):
            return name
    return None


def parse_scope(data: bytes, name: str = "<bytes>", format: str | None = None) -> ScopeTrace:
    """Parse the bytes of a scope CSV (sniffed unless ``format`` is given).

    Raises :class:`~hiltime.errors.ScopeFormatError` for a file in no known
    format (listing the supported ones) or a damaged row (naming its line).

    Examples
    --------
    >>> tr = parse_scope(b"x-axis,1\\nsecond,Volt\\n-1.000000E-06,+0.0E+00\\n+0.0E+00,+3.30000E+00\\n", "k.csv")
    >>> tr.format, tr.analog["1"][0].tolist(), tr.analog["1"][1].tolist()
    ('keysight', [-1000, 0], [0.0, 3.3])
    >>> parse_scope(b"nothing here\\n", "n.csv")
    Traceback (most recent call last):
    ...
    hiltime.errors.ScopeFormatError: n.csv: not a known oscilloscope / logic-analyzer CSV (supported: sigrok, tektronix, tektronix-tds, siglent, keysight, rigol, picoscope, saleae2-digital, saleae2-analog, saleae1-digital, saleae1-analog)
    """
    return _parse(from_bytes(data, name), name, format)


def _parse(src: Source, name: str, format: str | None) -> ScopeTrace:
    if format is not None:
        if format not in SCOPE_FORMATS:
            raise ParameterError(f"unknown scope format {format!r} (supported: {', '.join(SCOPE_FORMATS)})")
        fmt = format
    else:
        found = sniff(src.head)
        if found is None:
            raise ScopeFormatError(f"{name}: not a known oscilloscope / logic-analyzer CSV (supported: {', '.join(SCOPE_FORMATS)})")
        fmt = found
    try:
        return SCOPE_FORMATS[fmt].parse(src, name)
    except (IndexError, KeyError, ValueError, ArithmeticError) as exc:
        if isinstance(exc, ScopeFormatError):
            raise
        raise ScopeFormatError(f"{name}: not readable as {fmt}: {exc}") from None


def read_scope(path: str | os.PathLike[str] | IO[bytes] | IO[str], format: str | None = None) -> ScopeTrace:
    """Read an oscilloscope / logic-analyzer CSV into a :class:`ScopeTrace`.

    Only the file's head is read to decide its format; the body is then read
    in blocks, so memory follows the samples kept.  A path must name a regular
    file: a FIFO, a device or a socket is refused (one line) before any read.

    Parameters
    ----------
    path
        File path, or an open file (binary or text; a file that cannot seek is read whole).
    format
        One of :data:`SCOPE_FORMATS`; sniffed from the file's head when None.

    Examples
    --------
    >>> import io
    >>> tr = read_scope(io.BytesIO(b"Time [s],Channel 0\\n0.000000000,0\\n0.000100000,1\\n0.000100027,0\\n"))
    >>> tr.format, tr.channels, tr.digital["Channel 0"][0].tolist()
    ('saleae2-digital', ['Channel 0'], [0, 100000, 100027])
    """
    if isinstance(path, str | os.PathLike):
        name = os.fspath(path)
        with open_regular(name) as f:
            return _parse(from_file(f, name), name, format)
    name = str(getattr(path, "name", "<stream>"))
    seekable = bool(getattr(path, "seekable", lambda: False)())
    probe = path.read(0)
    if isinstance(probe, bytes) and seekable:
        return _parse(from_file(path, name), name, format)  # type: ignore[arg-type]
    raw = path.read()
    return parse_scope(raw.encode("utf-8") if isinstance(raw, str) else bytes(raw), name, format)
