"""The result of reading a scope CSV, and helpers the format modules share."""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from fractions import Fraction
from math import gcd
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ...errors import ScopeFormatError

if TYPE_CHECKING:
    from ._source import Source

I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]


@dataclass
class ScopeTrace:
    """Channels read from one oscilloscope / logic-analyzer CSV.

    Attributes
    ----------
    path : str
        The file read (or the name given to :func:`parse_scope`).
    format : str
        Format name, a key of :data:`SCOPE_FORMATS` (e.g. ``"saleae2-digital"``).
    channels : list of str
        Channel names in file order (digital and analog together).
    digital : dict
        ``name -> (t_ns int64, level uint8)``: the initial level at the first
        time, then one entry per transition (levels alternate).
    analog : dict
        ``name -> (t_ns int64, volts float64)``: every sample (NaN/±inf where
        the file marks a gap or overrange).
    sample_interval_ns : int or None
        The scope's sample interval when the file states or implies it.
    t_end_ns : int or None
        Time of the last row (the record's end; for transition lists the last
        transition is not the end of the capture).
    metadata : dict
        Header fields as found (model, units, ...), strings.

    All times are int64 ns relative to the scope's own zero (its trigger).
    """

    path: str
    format: str
    channels: list[str]
    digital: dict[str, tuple[I64, U8]] = field(default_factory=dict)
    analog: dict[str, tuple[I64, F64]] = field(default_factory=dict)
    sample_interval_ns: int | None = None
    t_end_ns: int | None = None
    metadata: dict[str, str] = field(default_factory=dict)

    def to_pandas(self) -> Any:
        """Long table: one row per digital transition or analog sample (``channel, kind, t_ns, value``)."""
        import pandas as pd

        parts = []
        for name in self.channels:
            if name in self.digital:
                t, lv = self.digital[name]
                parts.append(pd.DataFrame({"channel": name, "kind": "digital", "t_ns": t, "value": lv.astype(np.float64)}))
            elif name in self.analog:
                t, v = self.analog[name]
                parts.append(pd.DataFrame({"channel": name, "kind": "analog", "t_ns": t, "value": v}))
        if not parts:
            return pd.DataFrame({"channel": [], "kind": [], "t_ns": np.zeros(0, np.int64), "value": []})
        return pd.concat(parts, ignore_index=True)


def transitions(t: I64, level: npt.NDArray[np.int8]) -> tuple[I64, U8]:
    """Reduce per-row levels to the first known level plus every change (``-1`` = no data, dropped)."""
    known = level >= 0
    t, level = t[known], level[known]
    if level.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.uint8)
    change = np.ones(level.size, bool)
    change[1:] = level[1:] != level[:-1]
    return t[change].astype(np.int64), level[change].astype(np.uint8)


def uniform_interval(t: I64) -> int | None:
    """The sample interval if ``t`` is (nearly) uniformly sampled, else None.

    The median step, if every step is within 1 % of it (at least 1 ns).  Steps are
    counted by value a million at a time, so that a long record costs no copies of itself.

    Examples
    --------
    >>> uniform_interval(np.array([0, 10, 20, 31, 40])), uniform_interval(np.array([0, 10, 50]))
    (10, None)
    """
    if t.size < 2:
        return None
    counts: dict[int, int] = {}
    step = 1 << 20
    for i in range(0, t.size - 1, step):
        vals, cnt = np.unique(np.diff(t[i : i + step + 1]), return_counts=True)
        for v, c in zip(vals.tolist(), cnt.tolist(), strict=True):
            counts[v] = counts.get(v, 0) + c
        if len(counts) > 100_000:
            return None  # far too many different steps to be uniform
    vals_s = sorted(counts)
    cum = np.cumsum([counts[v] for v in vals_s])
    n = int(cum[-1])

    def nth(k: int) -> int:
        return vals_s[int(np.searchsorted(cum, k, side="right"))]

    med = int((nth(n // 2) + nth((n - 1) // 2)) / 2)  # as int(np.median(steps))
    if med <= 0:
        return None
    tol = max(1, med // 100)
    return med if abs(vals_s[0] - med) <= tol and abs(vals_s[-1] - med) <= tol else None


@dataclass
class Line:
    """One header line: its text, its byte offset and its 1-based number."""

    text: str
    offset: int
    number: int

    def fields(self, sep: str = ",") -> list[str]:
        return split_fields(self.text, sep)


def decode(raw: bytes) -> str:
    """Header text: UTF-8 (BOM dropped), else Latin-1 (PicoScope's ``µs`` on Windows)."""
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def head_lines(data: bytes, count: int) -> list[Line]:
    """The first ``count`` lines with their byte offsets (CR stripped)."""
    out: list[Line] = []
    pos = 3 if data.startswith(b"\xef\xbb\xbf") else 0
    for i in range(count):
        if pos >= len(data):
            break
        nl = data.find(b"\n", pos)
        end = len(data) if nl < 0 else nl
        out.append(Line(decode(data[pos:end]).rstrip("\r"), pos, i + 1))
        pos = end + 1
    return out


def after(lines: list[Line], i: int, data: bytes) -> tuple[int, int]:
    """Byte offset and line number of the line after ``lines[i]``."""
    ln = lines[i]
    nl = data.find(b"\n", ln.offset)
    return (len(data) if nl < 0 else nl + 1), ln.number + 1


def head_text_lines(head: str, count: int = 60) -> list[str]:
    """Sniffer helper: the first lines of a head (BOM and CR dropped)."""
    return [s.rstrip("\r") for s in head.lstrip("\ufeff").split("\n")[:count]]


def split_fields(text: str, sep: str = ",") -> list[str]:
    """Fields of one header line (CSV quoting honoured; stray CR/NUL never an error)."""
    try:
        row = next(csv.reader([text], delimiter=sep), [])
    except csv.Error:
        row = text.replace("\r", "").replace("\0", "").split(sep)
    return [f.strip() for f in row]


#: Largest |time| in ns that int64 holds (about 292 years).
_NS_LIMIT = 2**63 - 1


def seconds_ns(text: str | None, path: str, what: str) -> Fraction | None:
    """Exact ns of a header value in seconds (``'1.000000E-08'`` -> 10); None when it is no number.

    A number beyond the int64 ns range (``1e999999999``, ``inf``) is damage:
    :class:`ScopeFormatError` naming the field, never an arithmetic error.

    Examples
    --------
    >>> seconds_ns("1.000000E-08", "f.csv", "Sample Interval"), seconds_ns("n/a", "f.csv", "Sample Interval")
    (Fraction(10, 1), None)
    """
    if text is None or not text.strip():
        return None
    try:
        d = Decimal(text.strip())
    except (InvalidOperation, ValueError):
        return None
    if d.is_nan():
        return None
    if not d.is_finite() or (d != 0 and d.adjusted() > 10):
        raise ScopeFormatError(f"{path}: header: {what} {text.strip()!r} is out of range (more than 10^10 s)")
    if d == 0 or d.adjusted() < -15:
        return Fraction(0)  # far below a nanosecond: no Fraction with a huge denominator
    ns = Fraction(d) * 10**9
    if abs(ns) > _NS_LIMIT:
        raise ScopeFormatError(f"{path}: header: {what} {text.strip()!r} is out of range (more than 10^10 s)")
    return ns


def scaled_times(k: I64, num: int, den: int, t0: int, path: str, what: str) -> I64:
    """``t0 + round(k * num / den)`` for int64 ``k``, exact, or an error when it leaves the int64 range.

    ``num / den`` is a positive-or-negative rational number of ns per unit of ``k``
    (a sample interval); the arithmetic is done where it cannot wrap.

    Examples
    --------
    >>> scaled_times(np.array([0, 1, 2]), 125, 3, 10, "f.csv", "time").tolist()
    [10, 52, 93]
    """
    k = np.asarray(k, dtype=np.int64)
    if k.size == 0:
        return k
    g = gcd(num, den) or 1
    num, den = num // g, den // g
    kmax = int(np.abs(k).max())
    if 2 * kmax * abs(num) + den >= 2**62 and abs(num) > 1:
        # Reduce the rational to one with a small numerator (error far below a nanosecond per sample).
        f = Fraction(num, den).limit_denominator(max(1, 2**62 // max(1, 4 * kmax * (abs(num) // den + 1))))
        num, den = f.numerator, f.denominator
    if 2 * kmax * abs(num) + den >= 2**62 or abs(t0) + kmax * abs(num) // den + 1 >= 2**62:
        raise ScopeFormatError(f"{path}: {what}s beyond the int64 nanosecond range (about 146 years)")
    return (t0 + (2 * k * num + den) // (2 * den)).astype(np.int64)


def require(cond: bool, path: str, where: str, what: str) -> None:
    if not cond:
        raise ScopeFormatError(f"{path}: {where}: {what}")


_TIME_UNITS_NS_EXP = {"s": 9, "ms": 6, "us": 3, "µs": 3, "μs": 3, "ns": 0, "ps": -3, "fs": -6}
_VOLT_SCALE = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "uv": 1e-6, "µv": 1e-6, "μv": 1e-6, "kv": 1e3}


def time_shift(unit: str) -> int | None:
    """Power of ten taking a time in ``unit`` to ns (``"ms" -> 6``), None if unknown."""
    u = unit.strip().strip("()[]").strip()
    return _TIME_UNITS_NS_EXP.get(u, _TIME_UNITS_NS_EXP.get(u.lower()))


def volt_scale(unit: str) -> float:
    """Factor taking a value in ``unit`` to volts; 1 for unknown units (kept as written)."""
    return _VOLT_SCALE.get(unit.strip().strip("()[]").strip().lower(), 1.0)


@dataclass(frozen=True)
class ScopeFormat:
    """One registered format: a sniffer over the decoded head and a parser of a :class:`~._source.Source`."""

    name: str
    description: str
    is_format: Callable[[str], bool]
    parse: Callable[[Source, str], ScopeTrace]
