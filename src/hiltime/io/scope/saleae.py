"""Saleae Logic 2 and Logic 1.x CSV exports (digital and analog).

Layouts (Saleae support, "Binary and CSV Export Formats - 2025 Update", and
exports shared publicly, e.g. a Logic 2 8-channel dump on pastebin):

* Logic 2 digital: header ``Time [s],Channel 0,Channel 1,...``; one row per
  time at which any channel changes, times in seconds with 9 decimals
  relative to the capture's zero (e.g. ``289.693153750,0,0,1``); a value ``X``
  means no data (channel off / gap).  The first row holds the initial states.
* Logic 2 analog: the same header, one row per sample, values in volts.
* Logic 1.x: header ``Time[s], Channel 0, Channel 1`` with ``", "`` between
  fields; digital values 0/1 on change rows, or analog voltages per sample.
* Logic 2 with the export option "Use ISO8601 timestamps": the same layout, the
  time column a UTC date-time (``2026-01-30T14:06:09.197352115+00:00``; a real
  export of a 74HC595 bus is in tests/data/scope/real/saleae/), and the channel
  names as the user set them (``Time [s],SER,CLK,RCK``).  Times are then read
  relative to the first row (the capture's start) and the wall-clock start is
  kept in ``metadata["start_utc"]`` / ``metadata["start_epoch_ns"]``.
"""

from __future__ import annotations

import re
from collections.abc import Callable

from ._source import Source
from ._trace import (
    ScopeFormat,
    ScopeTrace,
    after,
    head_lines,
    head_text_lines,
    require,
    split_fields,
    transitions,
    uniform_interval,
)

#: A time field written as an ISO 8601 date-time (Logic 2 "Use ISO8601 timestamps").
_ISO = re.compile(r"^\s*\"?\d{4}-\d\d-\d\d[Tt ]\d\d:\d\d")


def _iso_utc(ns: int) -> str:
    """``2026-01-30T14:06:09.197352115Z`` for ns since the epoch (exact, no float)."""
    import datetime as _dt

    s, frac = divmod(ns, 10**9)
    day = _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC) + _dt.timedelta(seconds=s)
    return f"{day:%Y-%m-%dT%H:%M:%S}.{frac:09d}Z"


def _header(head: str) -> tuple[list[str], list[list[str]], bool] | None:
    lines = head_text_lines(head, 40)
    if not lines:
        return None
    first = lines[0]
    f = split_fields(first)
    if len(f) < 2 or f[0].replace(" ", "") != "Time[s]":
        return None
    logic1 = ", " in first or f[0] == "Time[s]"
    rows = [split_fields(s) for s in lines[1:] if s.strip()]
    rows = [r for r in rows if len(r) == len(f)]
    return f, rows, logic1


def _digital_rows(rows: list[list[str]]) -> bool:
    # Digital exports hold 0/1/X; analog ones voltages with a decimal point.  A
    # damaged digital value ("7") still counts as digital, so that the reader
    # reports its line instead of the file turning into an analog trace.
    return all(len(v) <= 1 and v not in (".", "-") for r in rows for v in r[1:])


def _sniffer(logic1: bool, digital: bool) -> Callable[[str], bool]:
    def is_format(head: str) -> bool:
        h = _header(head)
        if h is None:
            return False
        _, rows, l1 = h
        return l1 == logic1 and _digital_rows(rows) == digital

    return is_format


def _parser(name: str, digital: bool) -> Callable[[Source, str], ScopeTrace]:
    def parse(src: Source, path: str) -> ScopeTrace:
        data = src.head
        lines = head_lines(data, 1)
        require(bool(lines), path, "line 1", "empty file")
        names = lines[0].fields()
        require(len(names) >= 2 and names[0].replace(" ", "") == "Time[s]", path, "line 1", "expected a 'Time [s],<channel>...' header")
        off, no = after(lines, 0, data)
        first = next((ln for ln in head_lines(data, 4)[1:] if ln.text.strip()), None)
        iso = first is not None and bool(_ISO.match(first.text))
        tab = src.table(off, no, b",", path, nfields=len(names))
        meta: dict[str, str] = {}
        if iso:
            t = tab.iso_times_ns(0)
            if t.size:
                t0 = int(t[0])
                t = t - t0
                meta = {"time_format": "ISO 8601 (times relative to the first row)",
                        "start_utc": _iso_utc(t0), "start_epoch_ns": str(t0)}
        else:
            t = tab.times_ns(0, 9)
        tr = ScopeTrace(path=path, format=name, channels=names[1:], metadata=meta)
        for i, ch in enumerate(names[1:], start=1):
            if digital:
                tr.digital[ch] = transitions(t, tab.levels(i))
            else:
                tr.analog[ch] = (t, tab.floats(i))
        if not digital:
            tr.sample_interval_ns = uniform_interval(t)
        tr.t_end_ns = int(t[-1]) if t.size else None
        return tr

    return parse


FORMATS = [
    ScopeFormat("saleae2-digital", "Saleae Logic 2 digital export (Time [s],Channel 0,... on changes)", _sniffer(False, True), _parser("saleae2-digital", True)),
    ScopeFormat("saleae2-analog", "Saleae Logic 2 analog export (Time [s],Channel 0,... volts per sample)", _sniffer(False, False), _parser("saleae2-analog", False)),
    ScopeFormat("saleae1-digital", "Saleae Logic 1.x digital export (Time[s], Channel 0, ...)", _sniffer(True, True), _parser("saleae1-digital", True)),
    ScopeFormat("saleae1-analog", "Saleae Logic 1.x analog export (Time[s], Channel 0, ... volts)", _sniffer(True, False), _parser("saleae1-analog", False)),
]
