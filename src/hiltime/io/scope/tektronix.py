"""Tektronix CSV: the MSO/DPO/MDO/TBS "metadata block then TIME row" layout and
the older TDS "Record Length / Sample Interval" column layout.

* ``tektronix`` (MSO/DPO 2000-5000, MDO3000/4000, TBS): key,value rows
  (``Model,MDO3014``, ``Waveform Type,ANALOG``, ``Sample Interval,4e-09``,
  ``Record Length,1e+07``, ``Vertical Units,V``, ``Label,...``), then a row
  ``TIME,CH1[,CH2...]`` and the samples.  Several waveform blocks may sit side
  by side, each starting with its own ``TIME`` column and with its metadata
  keys in the same column (an MDO3014 export with an ANALOG block and a
  DIGITAL block ``TIME,D11,...,D0`` is published in a CTF write-up).
* ``tektronix-tds`` (TDS1000/2000, TPS): every row is
  ``<key>,<value>,<unit>,<time>,<volts>,``; the first ~18 rows carry
  Record Length, Sample Interval, Trigger Point, Source, Vertical Units, ...,
  Model Number, Serial Number, Firmware Version in the first three columns.
"""

from __future__ import annotations

import warnings

import numpy as np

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
    time_shift,
    transitions,
    uniform_interval,
    volt_scale,
)

_META_KEYS = ("Model", "Firmware Version", "Waveform Type", "Record Length", "Sample Interval", "Point Format", "Horizontal Units")


def _interval_ns(text: str | None, path: str) -> int | None:
    ns = seconds_ns(text, path, "Sample Interval")
    return (round(ns) or None) if ns is not None else None


def is_format(head: str) -> bool:
    lines = head_text_lines(head, 120)
    seen_meta = False
    for s in lines:
        f = split_fields(s)
        if not f:
            continue
        if f[0] in _META_KEYS:
            seen_meta = True
        if f[0].upper() == "TIME" and len(f) >= 2 and f[1]:
            return seen_meta
    return False


def parse(src: Source, path: str) -> ScopeTrace:
    data = src.head
    lines = head_lines(data, 400)
    h = next((i for i, ln in enumerate(lines) if (f := ln.fields()) and f[0].upper() == "TIME" and len(f) >= 2), None)
    require(h is not None, path, "header", "no 'TIME,CH1,...' row in the first 400 lines")
    assert h is not None
    hf = lines[h].fields()
    meta_rows = [ln.fields() for ln in lines[:h]]
    meta: dict[str, str] = {}
    for r in meta_rows:
        if len(r) >= 2 and r[0] and r[0] not in meta:
            meta[r[0]] = r[1]

    def block_value(key: str, b: int, col: int) -> str | None:
        # A block's keys sit in its TIME column; values in the columns to the right.
        for r in meta_rows:
            if len(r) > col and r[b] == key and r[col]:
                return r[col]
        return None

    tcols = [k for k, f in enumerate(hf) if f.upper() == "TIME"]
    off, no = after(lines, h, data)
    tab = src.table(off, no, b",", path)
    require(tab.nfields >= max(tcols) + 2 or tab.empty, path, f"line {no}", "fewer fields than the TIME row names")
    tr = ScopeTrace(path=path, format="tektronix", channels=[], metadata=meta)
    ends: list[int] = []
    for bi, b in enumerate(tcols):
        stop = tcols[bi + 1] if bi + 1 < len(tcols) else len(hf)
        chans = [(k, hf[k]) for k in range(b + 1, stop) if hf[k] and k < tab.nfields]
        hunit = block_value("Horizontal Units", b, b + 1) or "s"
        shift = time_shift(hunit)
        t = tab.times_ns(b, 9 if shift is None else shift)
        wtype = (block_value("Waveform Type", b, b + 1) or "ANALOG").upper()
        interval = _interval_ns(block_value("Sample Interval", b, b + 1), path)
        if tr.sample_interval_ns is None:
            tr.sample_interval_ns = interval or uniform_interval(t)
        for k, name in chans:
            tr.channels.append(name)
            if wtype == "DIGITAL":
                tr.digital[name] = transitions(t, tab.levels(k))
            else:
                unit = block_value("Vertical Units", b, k) or "V"
                tr.analog[name] = (t, tab.floats(k) * volt_scale(unit))
        _check_record_length(block_value("Record Length", b, b + 1), int(t.size), path)
        if t.size:
            ends.append(int(t[-1]))
    tr.t_end_ns = max(ends) if ends else None
    return tr


def _check_record_length(text: str | None, rows: int, path: str) -> None:
    """Warn when a block holds fewer or more samples than its ``Record Length`` states.

    A scope writes every point of its record; a file with fewer rows was cut
    short (a copy that stopped, a file truncated by hand), so the trace read
    is only a part of the record.
    """
    try:
        n = float(text) if text else None
    except ValueError:
        return
    if n is None or not n.is_integer() or n <= 0 or int(n) == rows:
        return
    warnings.warn(
        f"{path}: header: Record Length {text} but the file holds {rows} samples: "
        "the export was cut short (or edited); only the samples present are used",
        HiltimeWarning, stacklevel=3)


def is_format_tds(head: str) -> bool:
    lines = head_text_lines(head, 2)
    if not lines:
        return False
    f = split_fields(lines[0])
    if len(f) < 5 or f[0] != "Record Length":
        return False
    try:
        float(f[3]), float(f[4])
    except ValueError:
        return False
    return True


def parse_tds(src: Source, path: str) -> ScopeTrace:
    data = src.head
    lines = head_lines(data, 40)
    require(bool(lines), path, "line 1", "empty file")
    meta: dict[str, str] = {}
    for ln in lines:
        f = ln.fields()
        if len(f) >= 2 and f[0] and f[0] not in meta:
            meta[f[0]] = f[1]
    tab = src.table(lines[0].offset, 1, b",", path)
    require(tab.nfields >= 5, path, "line 1", "expected <key>,<value>,<unit>,<time>,<value> rows")
    shift = time_shift(meta.get("Horizontal Units", "s"))
    t = tab.times_ns(3, 9 if shift is None else shift)
    name = meta.get("Source") or "CH1"
    v = tab.floats(4) * volt_scale(meta.get("Vertical Units", "V"))
    tr = ScopeTrace(path=path, format="tektronix-tds", channels=[name], metadata=meta)
    tr.analog[name] = (np.asarray(t, np.int64), v)
    tr.sample_interval_ns = _interval_ns(meta.get("Sample Interval"), path) or uniform_interval(t)
    tr.t_end_ns = int(t[-1]) if t.size else None
    _check_record_length(meta.get("Record Length"), int(t.size), path)
    return tr


FORMATS = [
    ScopeFormat("tektronix", "Tektronix MSO/DPO/MDO/TBS CSV (metadata block, then TIME,CH1,...)", is_format, parse),
    ScopeFormat("tektronix-tds", "Tektronix TDS/TPS CSV (Record Length, Sample Interval ... columns)", is_format_tds, parse_tds),
]
