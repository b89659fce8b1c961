"""Rigol DS1000Z / MSO1000Z / DS2000 CSV (and the older DS1000E layout).

Layout of the front-panel / web CSV export as found in public Rigol CSV
readers (e.g. the ``X,CH1,CH2,Start,Increment`` layout handled by
vidavidorra/rigol-csv-analyser and lab scripts)::

    X,CH1,CH2,Start,Increment,
    Sequence,Volt,Volt,-6.000000e-03,2.000000e-06
    0,2.40e-01,3.28e+00,
    1,2.00e-01,3.24e+00,

Time of sample ``X`` = Start + X * Increment.  The older DS1000E writes
``X,CH1,`` / ``Second,Volt,`` and the time itself in the first column (a real
DS1102E export is in tests/data/scope/real/rigol/); the DS1000B (DS1204B)
writes the same with an empty first name, ``,CH1,CH2,CH3,CH4`` /
``Second,Volt,Volt,Volt,Volt``, and ends every sample row with ``, ``.
"""

from __future__ import annotations

import re
from fractions import Fraction

import numpy as np

from ...errors import ScopeFormatError
from ._source import Source
from ._trace import (
    ScopeFormat,
    ScopeTrace,
    after,
    head_lines,
    head_text_lines,
    require,
    scaled_times,
    seconds_ns,
    split_fields,
    volt_scale,
)

NAME = "rigol"
#: Channel names of the DS1000B header, whose time column has no name (``,CH1,CH2,...``).
_CHANNEL = re.compile(r"(CH\d|MATH|FFT|REF[A-D]?|D\d{1,2})")


def _first_name_ok(f1: list[str]) -> bool:
    if not f1 or len(f1) < 2 or not f1[1]:
        return False
    if f1[0] == "X":
        return True
    return f1[0] == "" and all(_CHANNEL.fullmatch(n) for n in f1[1:] if n)


def is_format(head: str) -> bool:
    lines = head_text_lines(head, 3)
    if len(lines) < 2:
        return False
    f1, f2 = split_fields(lines[0]), split_fields(lines[1])
    if not _first_name_ok(f1):
        return False
    if "Start" in f1 and "Increment" in f1 and f2 and f2[0] == "Sequence":
        return True
    return bool(f2) and f2[0].lower() == "second"


def _ns(text: str, path: str, what: str) -> Fraction:
    ns = seconds_ns(text, path, what)
    if ns is None:
        raise ScopeFormatError(f"{path}: line 2: {what} {text!r} is not a number")
    return ns


def parse(src: Source, path: str) -> ScopeTrace:
    data = src.head
    lines = head_lines(data, 2)
    require(len(lines) == 2, path, "line 2", "expected a 'Sequence,Volt,...' or 'Second,Volt,...' units row")
    f1, f2 = lines[0].fields(), lines[1].fields()
    require(_first_name_ok(f1), path, "line 1", "expected an 'X,CH1,...' header")
    cols = [(k, n) for k, n in enumerate(f1) if k > 0 and n and n not in ("Start", "Increment")]
    off, no = after(lines, 1, data)
    tab = src.table(off, no, b",", path)
    require(tab.nfields >= 1 + len(cols), path, f"line {no}", f"expected {1 + len(cols)} fields")
    meta: dict[str, str] = {}
    interval: int | None = None
    if f2 and f2[0] == "Sequence" and f1[0] == "X":
        require("Start" in f1 and "Increment" in f1 and len(f2) > max(f1.index("Start"), f1.index("Increment")), path, "line 2", "missing Start/Increment values")
        start = _ns(f2[f1.index("Start")], path, "Start")
        inc = _ns(f2[f1.index("Increment")], path, "Increment")
        meta["start_s"], meta["increment_s"] = f2[f1.index("Start")], f2[f1.index("Increment")]
        x = tab.integers(0, "sample number")
        # Start and Increment are exact rationals in ns: round once per sample.
        t = scaled_times(x, inc.numerator, inc.denominator, round(start), path, "sample time")
        interval = round(inc) or None
    else:
        t = tab.times_ns(0, 9)
        d = np.diff(t)
        interval = int(np.median(d)) if d.size else None
    t = np.asarray(t, dtype=np.int64)
    tr = ScopeTrace(path=path, format=NAME, channels=[n for _, n in cols], sample_interval_ns=interval, metadata=meta)
    for k, name in cols:
        unit = f2[k] if k < len(f2) else "V"
        tr.analog[name] = (t, tab.floats(k) * volt_scale(unit))
    tr.t_end_ns = int(t[-1]) if t.size else None
    return tr


FORMATS = [ScopeFormat(NAME, "Rigol DS/MSO CSV (X,CH1,...,Start,Increment)", is_format, parse)]
