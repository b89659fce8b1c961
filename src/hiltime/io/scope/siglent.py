"""Siglent SDS1000X-E / SDS2000X CSV.

Layout as read by public Siglent CSV parsers (they detect ``Record Length``
and ``Model Number`` in the metadata and read the samples after a
``Second,Value`` header row)::

    Record Length,Analog:14000,Digital:0,
    Sample Interval,1.000000E-08,
    Vertical Units,V,
    Vertical Scale,1.000000E+00,
    Vertical Offset,0.000000E+00,
    Horizontal Units,S,
    Horizontal Scale,1.000000E-05,
    Model Number,SDS1202X-E,
    Serial Number,SDSMMXXXXXXXXX,
    Software Version,1.3.26,
    Source,CH1,
    Second,Value
    -7.000000E-05,1.600000E-01

Newer firmware writes ``Second,Volt`` for the same row, and prefixes the
per-channel values with the channel (a real SDS1202X-E export, firmware 1.3.26:
``Sample Interval,CH1:0.0000020000000``, ``Vertical Units,CH1:V,,,``,
``Horizontal Units,us,,,`` while the ``Second`` column stays in seconds); the
prefix is dropped before a value is read.
"""

from __future__ import annotations

import re
import warnings

from ...errors import HiltimeWarning
from ._source import Source
from ._trace import (
    ScopeFormat,
    ScopeTrace,
    after,
    head_lines,
    head_text_lines,
    require,
    seconds_ns,
    split_fields,
    volt_scale,
)

NAME = "siglent"
_META = ("Record Length", "Sample Interval", "Model Number", "Vertical Units", "Source", "Horizontal Units")


#: ``CH1:`` / ``Analog:`` before a header value (newer firmware).
_PREFIX = re.compile(r"^(?:C(?:H)?\d|Analog|Digital|D\d{1,2})\s*:\s*", re.IGNORECASE)


def _value(text: str | None) -> str | None:
    return None if text is None else _PREFIX.sub("", text, count=1)


def _is_header(f: list[str]) -> bool:
    return len(f) >= 2 and f[0] == "Second" and f[1] in ("Value", "Volt")


def is_format(head: str) -> bool:
    lines = head_text_lines(head, 60)
    seen_meta = False
    for s in lines:
        f = split_fields(s)
        if _is_header(f):
            return seen_meta
        if f and f[0] in _META:
            seen_meta = True
    return False


def parse(src: Source, path: str) -> ScopeTrace:
    data = src.head
    lines = head_lines(data, 200)
    h = next((i for i, ln in enumerate(lines) if _is_header(ln.fields())), None)
    require(h is not None, path, "header", "no 'Second,Value' row in the first 200 lines")
    assert h is not None
    meta: dict[str, str] = {}
    for ln in lines[:h]:
        f = ln.fields()
        if len(f) >= 2 and f[0]:
            meta.setdefault(f[0], f[1])
    off, no = after(lines, h, data)
    tab = src.table(off, no, b",", path)
    require(tab.empty or tab.nfields >= 2, path, f"line {no}", "expected <seconds>,<value> rows")
    t = tab.times_ns(0, 9)
    name = meta.get("Source") or "CH1"
    tr = ScopeTrace(path=path, format=NAME, channels=[name], metadata=meta)
    tr.analog[name] = (t, tab.floats(1) * volt_scale(_value(meta.get("Vertical Units")) or "V"))
    si = seconds_ns(_value(meta.get("Sample Interval")), path, "Sample Interval")
    if si is not None:
        tr.sample_interval_ns = round(si) or None
    else:
        d = t[1:] - t[:-1]
        tr.sample_interval_ns = int(d[0]) if d.size else None
    tr.t_end_ns = int(t[-1]) if t.size else None
    n = _value(meta.get("Record Length"))
    if n is not None and n.isdigit() and int(n) > 0 and int(n) != t.size:
        warnings.warn(
            f"{path}: header: Record Length {meta['Record Length']} but the file holds {t.size} samples: "
            "the export was cut short (or edited); only the samples present are used", HiltimeWarning, stacklevel=3)
    return tr


FORMATS = [ScopeFormat(NAME, "Siglent SDS CSV (metadata, then Second,Value)", is_format, parse)]
