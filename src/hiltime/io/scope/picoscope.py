"""PicoScope 6 / 7 CSV and text export.

Layout (as read by public PicoScope readers, e.g. PhyPraKit's
``readPicoScope``: names row, units row, an empty row, then samples)::

    Time,Channel A,Channel B
    (ms),(V),(mV)

    -0.50000000,0.01234567,-3.20000000

PicoScope writes with the Windows locale: where the decimal mark is a comma
the separator is ``;`` (``Zeit;Kanal A`` / ``(ms);(V)`` / ``-0,50000000;0,0123``).
Overrange samples are written as ``∞`` / ``-∞``.  Units: the time unit (s, ms,
us/µs, ns) applies to the whole column; channel units (V, mV, ...) are
converted to volts.
"""

from __future__ import annotations

import re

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
    uniform_interval,
    volt_scale,
)

NAME = "picoscope"
_UNIT = re.compile(r"^\(.*\)$")


def _sep(line: str) -> str:
    return ";" if line.count(";") >= max(1, line.count(",")) else ("\t" if "\t" in line else ",")


def is_format(head: str) -> bool:
    lines = head_text_lines(head, 3)
    if len(lines) < 2:
        return False
    sep = _sep(lines[0])
    f1, f2 = split_fields(lines[0], sep), split_fields(lines[1], sep)
    return len(f1) >= 2 and len(f2) == len(f1) and all(_UNIT.match(u) for u in f2 if u) and bool(f2[0])


def parse(src: Source, path: str) -> ScopeTrace:
    data = src.head
    lines = head_lines(data, 3)
    require(len(lines) >= 2, path, "line 2", "expected a '(ms),(V),...' units row")
    sep = _sep(lines[0].text)
    names, units = lines[0].fields(sep), lines[1].fields(sep)
    require(len(names) >= 2 and len(units) == len(names), path, "line 2", "the units row does not match the names row")
    shift = time_shift(units[0])
    require(shift is not None, path, "line 2", f"unknown time unit {units[0]!r}")
    assert shift is not None
    # PicoScope 6 leaves an empty row after the units; some versions do not.
    off, no = after(lines, 2 if len(lines) > 2 and not lines[2].text.strip() else 1, data)
    decimal = ord(",") if sep == ";" else ord(".")
    tab = src.table(off, no, sep.encode(), path, nfields=len(names))
    t = tab.times_ns(0, shift, decimal)
    tr = ScopeTrace(path=path, format=NAME, channels=names[1:], metadata={"time_unit": units[0].strip("()")})
    for k, name in enumerate(names[1:], start=1):
        tr.analog[name] = (t, tab.floats(k, decimal) * volt_scale(units[k]))
    tr.sample_interval_ns = uniform_interval(t)
    tr.t_end_ns = int(t[-1]) if t.size else None
    return tr


FORMATS = [ScopeFormat(NAME, "PicoScope 6/7 CSV (names, (units), samples; ';' with decimal commas)", is_format, parse)]
