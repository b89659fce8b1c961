"""Keysight (Agilent) InfiniiVision 1000/2000/3000/4000 X-Series CSV.

Layout of the front-panel "CSV" waveform save (InfiniiVision 2000 X-Series
User's Guide, "CSV and ASCII XY file structure"; the same two header rows are
handled by many public lab scripts)::

    x-axis,1,2
    second,Volt,Volt
    -1.000000E-03,+0.0E+00,-402.010E-06
    -995.000E-06,-80.402009E-03,+1.206030E-03

Row 1 names the columns (the channel numbers, or ``D0``... on MSO models),
row 2 their units; fields may be empty where a channel has no sample yet.
"""

from __future__ import annotations

import numpy as np

from ._source import Source
from ._trace import (
    ScopeFormat,
    ScopeTrace,
    after,
    head_lines,
    head_text_lines,
    require,
    split_fields,
    time_shift,
    transitions,
    uniform_interval,
    volt_scale,
)

NAME = "keysight"


def is_format(head: str) -> bool:
    lines = head_text_lines(head, 3)
    if len(lines) < 2:
        return False
    f1, f2 = split_fields(lines[0]), split_fields(lines[1])
    return len(f1) >= 2 and f1[0].lower() == "x-axis" and bool(f2) and f2[0].lower() in ("second", "seconds", "s")


def parse(src: Source, path: str) -> ScopeTrace:
    data = src.head
    lines = head_lines(data, 2)
    require(len(lines) == 2, path, "line 2", "expected a 'second,Volt,...' units row")
    names, units = lines[0].fields(), lines[1].fields()
    require(len(names) >= 2 and names[0].lower() == "x-axis", path, "line 1", "expected an 'x-axis,1,...' header")
    off, no = after(lines, 1, data)
    tab = src.table(off, no, b",", path)
    require(tab.empty or tab.nfields >= len(names), path, f"line {no}", f"expected {len(names)} fields")
    shift = time_shift("s" if units[0].lower().startswith("second") else units[0])
    t = tab.times_ns(0, 9 if shift is None else shift)
    tr = ScopeTrace(path=path, format=NAME, channels=[n for n in names[1:] if n])
    for k, name in enumerate(names[1:], start=1):
        if not name:
            continue
        unit = units[k] if k < len(units) else "Volt"
        if name.upper().startswith("D") and name[1:].isdigit():
            tr.digital[name] = transitions(t, tab.levels(k))
        else:
            v = tab.floats(k) * volt_scale(unit)
            ok = ~np.isnan(v)  # drop the empty fields before a channel's first sample
            tr.analog[name] = (t[ok], v[ok])
    tr.sample_interval_ns = uniform_interval(t)
    tr.t_end_ns = int(t[-1]) if t.size else None
    return tr


FORMATS = [ScopeFormat(NAME, "Keysight InfiniiVision CSV (x-axis,1,2 / second,Volt,Volt)", is_format, parse)]
