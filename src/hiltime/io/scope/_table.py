"""Split the numeric body of a CSV into per-column byte matrices, vectorised and streamed.

The body of every scope CSV is a rectangle of short numeric fields.  Instead
of a Python loop over a million rows, the separators and newlines are located
with numpy, every line is checked to have the same number of fields (a damaged
row is reported by its line number), and each column becomes a zero-padded
``(rows, width)`` uint8 matrix that :mod:`._decimal` parses exactly.

The body is read in blocks of :data:`CHUNK_BYTES` cut at line ends
(:class:`Table`), each split on its own (:class:`Block`), so that memory follows
the values kept (int64 times, float64 volts), not the file: a column is one
pass over the blocks.  Rows are capped at :data:`MAX_COLUMNS` fields and
:data:`MAX_LINE_BYTES` bytes.  Rows out of time order are sorted by time (the
first time column read defines the order) with a warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import IO, Any

import numpy as np
import numpy.typing as npt

from ...errors import HiltimeWarning, InputFileError, ScopeFormatError
from ._decimal import Decimals, parse_decimals, scaled_int, to_float

U8 = npt.NDArray[np.uint8]
I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]

#: A numeric field longer than this is damage, not a number.
MAX_FIELD = 64
#: Most fields a row may have (a 16-channel logic analyzer with analog channels has ~40).
MAX_COLUMNS = 1024
#: Longest line accepted: a row of MAX_COLUMNS short fields fits with room to spare.
MAX_LINE_BYTES = 1 << 20
#: Bytes of the body read and split at a time.
CHUNK_BYTES = 2 << 20
#: Text that stands for "no value" (gaps, overrange) in analog columns.
_NAN_WORDS = {"", "x", "nan", "-nan", "inf", "-inf", "+inf", "infinity", "-infinity", "∞", "+∞", "-∞", "-"}


def matrix_from_strings(values: Sequence[str]) -> U8:
    """A zero-padded ``(width, rows)`` byte matrix from Python strings (tests, small inputs)."""
    raw = [v.encode("utf-8") for v in values]
    w = max((len(r) for r in raw), default=0)
    out = np.zeros((max(w, 1), len(raw)), np.uint8)
    for i, r in enumerate(raw):
        out[: len(r), i] = np.frombuffer(r, np.uint8)
    return out


@dataclass
class Block:
    """Some data rows of a CSV: field boundaries into a block of the file's bytes."""

    path: str
    buf: U8  # the whole file
    starts: I64  # (rows, fields) absolute byte offsets
    ends: I64
    line_no: I64  # (rows,) 1-based line numbers in the file

    @property
    def nrows(self) -> int:
        return int(self.line_no.shape[0])

    @property
    def nfields(self) -> int:
        return int(self.starts.shape[1]) if self.starts.ndim == 2 else 0

    def text(self, row: int, col: int) -> str:
        s, e = int(self.starts[row, col]), int(self.ends[row, col])
        return bytes(self.buf[s:e]).decode("utf-8", "replace").strip().strip('"').strip()

    def matrix(self, col: int) -> U8:
        """Column ``col`` as a zero-padded ``(width, rows)`` byte matrix."""
        s = self.starts[:, col]
        ln = self.ends[:, col] - s
        if ln.size == 0:
            return np.zeros((1, 0), np.uint8)
        w = int(ln.max())
        if w > MAX_FIELD:
            bad = int(np.argmax(ln > MAX_FIELD))
            raise ScopeFormatError(f"{self.path}: line {int(self.line_no[bad])}: field {col + 1} is too long to be a number")
        out = np.zeros((max(w, 1), s.size), np.uint8)
        last = self.buf.size - 1
        for k in range(w):
            row = self.buf[np.minimum(s + k, last)]
            row[ln <= k] = 0
            out[k] = row
        return out

    def _fail(self, d: Decimals, bad: npt.NDArray[np.bool_], col: int, what: str) -> None:
        if bad.any():
            r = int(np.argmax(bad))
            raise ScopeFormatError(
                f"{self.path}: line {int(self.line_no[r])}: {what} {self.text(r, col)!r} in field {col + 1} is not a number"
            )

    def times_ns(self, col: int, shift: int, decimal: int = ord("."), what: str = "time") -> I64:
        """Column ``col`` as exact int64 ``round(value * 10**shift)``; any bad field is an error."""
        d = parse_decimals(self.matrix(col), decimal)
        self._fail(d, ~d.ok, col, what)
        v, over = scaled_int(d, shift)
        if over.any():
            r = int(np.argmax(over))
            raise ScopeFormatError(f"{self.path}: line {int(self.line_no[r])}: {what} {self.text(r, col)!r} is out of range")
        return v

    def iso_times_ns(self, col: int, what: str = "time") -> I64:
        """Column ``col`` of ISO 8601 date-times as exact int64 ns since 1970-01-01 UTC.

        ``YYYY-MM-DDTHH:MM:SS[.fraction][Z|+HH:MM|-HH:MM]`` (``T`` or a space
        between date and time; no offset = UTC); a fraction finer than 1 ns is
        rounded to the ns.  Any other field is an error naming its line.
        """
        m = self.matrix(col).T.astype(np.int64)  # (rows, width)
        n, w = m.shape
        if n == 0:
            return np.zeros(0, np.int64)
        if w < 19:
            m = np.concatenate((m, np.zeros((n, 19 - w), np.int64)), axis=1)
            w = 19
        dig = (m >= 48) & (m <= 57)
        d = m - 48
        pos = [0, 1, 2, 3, 5, 6, 8, 9, 11, 12, 14, 15, 17, 18]
        ok = dig[:, pos].all(axis=1) & (m[:, 4] == 45) & (m[:, 7] == 45) & (m[:, 13] == 58) & (m[:, 16] == 58)
        ok &= (m[:, 10] == 84) | (m[:, 10] == 116) | (m[:, 10] == 32)
        year = d[:, 0] * 1000 + d[:, 1] * 100 + d[:, 2] * 10 + d[:, 3]
        month, day = d[:, 5] * 10 + d[:, 6], d[:, 8] * 10 + d[:, 9]
        hour, minute, sec = d[:, 11] * 10 + d[:, 12], d[:, 14] * 10 + d[:, 15], d[:, 17] * 10 + d[:, 18]
        ok &= (month >= 1) & (month <= 12) & (day >= 1) & (day <= _days_in_month(year, month))
        ok &= (hour <= 23) & (minute <= 59) & (sec <= 60)  # 60: a leap second as written
        # Fraction: '.' at 19, then digits; the first 9 are the ns, the 10th rounds.
        frac_ns = np.zeros(n, np.int64)
        p = np.full(n, 19, np.int64)  # where the offset (or the end) starts
        if w > 19:
            dot = m[:, 19] == 46
            run = np.cumprod(dig[:, 20:], axis=1).astype(bool) & dot[:, None] if w > 20 else np.zeros((n, 0), bool)
            nfrac = run.sum(axis=1)
            ok &= ~dot | (nfrac > 0)
            for k in range(min(9, run.shape[1])):
                frac_ns += np.where(run[:, k], d[:, 20 + k], 0) * 10 ** (8 - k)
            if run.shape[1] > 9:
                frac_ns += np.where(run[:, 9] & (d[:, 29] >= 5), 1, 0)
            p = np.where(dot, 20 + nfrac, 19)
        # Offset: nothing, 'Z', or +HH:MM / -HH:MM / +HHMM at p; then only padding.
        rows = np.arange(n)

        def at(k: I64) -> I64:
            return np.where(k < w, m[rows, np.minimum(k, w - 1)], 0)  # type: ignore[no-any-return]

        c = at(p)
        zulu = (c == 90) | (c == 122)
        sign = np.where(c == 43, 1, np.where(c == 45, -1, 0))
        colon = at(p + 3) == 58
        hh = [at(p + 1), at(p + 2)]
        mm = [np.where(colon, at(p + 4), at(p + 3)), np.where(colon, at(p + 5), at(p + 4))]
        odig = np.ones(n, bool)
        for x in hh + mm:
            odig &= (x >= 48) & (x <= 57)
        off_min = ((hh[0] - 48) * 10 + (hh[1] - 48)) * 60 + (mm[0] - 48) * 10 + (mm[1] - 48)
        has_off = sign != 0
        ok &= ~has_off | (odig & (off_min < 24 * 60))
        stop = np.where(has_off, p + np.where(colon, 6, 5), np.where(zulu, p + 1, p))
        tail = np.arange(w)[None, :] >= stop[:, None]
        ok &= ~(tail & (m != 0) & (m != 32)).any(axis=1)
        if not ok.all():
            r = int(np.argmax(~ok))
            raise ScopeFormatError(
                f"{self.path}: line {int(self.line_no[r])}: {what} {self.text(r, col)!r} in field {col + 1} "
                "is neither a number nor an ISO 8601 date-time")
        days = _days_from_civil(year, month, day)
        secs = days * 86400 + hour * 3600 + minute * 60 + sec - np.where(has_off, sign * off_min * 60, 0)
        lim = (2**63 - 1) // 10**9 - 1
        if (np.abs(secs) >= lim).any():
            r = int(np.argmax(np.abs(secs) >= lim))
            raise ScopeFormatError(f"{self.path}: line {int(self.line_no[r])}: {what} {self.text(r, col)!r} is out of range")
        return (secs * 10**9 + frac_ns).astype(np.int64)

    def integers(self, col: int, what: str = "sample number") -> I64:
        """Column ``col`` as exact integers (no fraction allowed)."""
        d = parse_decimals(self.matrix(col))
        v, over = scaled_int(d, 0)
        frac = d.ok & (d.exp10 < 0) & (d.mant % _pow10(-d.exp10) != 0)
        self._fail(d, ~d.ok | over | frac, col, what)
        return v

    def floats(self, col: int, decimal: int = ord("."), what: str = "value") -> F64:
        """Column ``col`` as float64; blanks and gap/overrange words become NaN/±inf."""
        d = parse_decimals(self.matrix(col), decimal)
        v = to_float(d)
        bad = ~d.ok & ~d.empty
        for r in np.flatnonzero(bad):
            word = self.text(int(r), col).lower()
            if word not in _NAN_WORDS:
                raise ScopeFormatError(
                    f"{self.path}: line {int(self.line_no[r])}: {what} {self.text(int(r), col)!r} in field {col + 1} is not a number"
                )
            v[r] = np.inf if word in ("inf", "+inf", "infinity", "∞", "+∞") else -np.inf if word in ("-inf", "-infinity", "-∞") else np.nan
        return v

    def levels(self, col: int) -> npt.NDArray[np.int8]:
        """Column ``col`` as logic levels: 0, 1, or -1 for no data (``X`` / blank)."""
        mat = self.matrix(col)
        n = mat.shape[1]
        nsig = np.zeros(n, np.int16)
        ch = np.zeros(n, np.uint8)
        for k in range(mat.shape[0]):
            c = mat[k]
            sig = ~((c == 0) | (c == 32) | (c == 13) | (c == 34))
            ch = np.where(sig & (nsig == 0), c, ch)
            nsig += sig
        out = np.full(n, -1, np.int8)
        one = nsig == 1
        out[one & (ch == 48)] = 0
        out[one & (ch == 49)] = 1
        unknown = (nsig == 0) | (one & ((ch == 88) | (ch == 120)))
        bad = (out < 0) & ~unknown
        if bad.any():
            r = int(np.argmax(bad))
            raise ScopeFormatError(f"{self.path}: line {int(self.line_no[r])}: logic level {self.text(r, col)!r} in field {col + 1} is not 0 or 1")
        return out


def _days_in_month(year: I64, month: I64) -> I64:
    leap = ((year % 4 == 0) & (year % 100 != 0)) | (year % 400 == 0)
    base = np.array([31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31], np.int64)[np.clip(month, 1, 12) - 1]
    return base + ((month == 2) & leap).astype(np.int64)  # type: ignore[no-any-return]


def _days_from_civil(y: I64, m: I64, d: I64) -> I64:
    """Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm), vectorised."""
    y = y - (m <= 2)
    era = np.floor_divide(y, 400)
    yoe = y - era * 400
    mp = (m + 9) % 12
    doy = (153 * mp + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468  # type: ignore[no-any-return]


def _pow10(e: I64) -> I64:
    return np.array([10**i for i in range(19)], dtype=np.int64)[np.clip(e, 0, 18)]


def split_table(data: bytes, offset: int, first_line_no: int, sep: bytes, path: str, nfields: int | None = None) -> Block:
    """Locate every field of the rows from byte ``offset`` on.

    Blank lines are skipped; every other line must have the same number of
    fields as the first (or ``nfields``), else :class:`ScopeFormatError` names
    the line.  ``first_line_no`` is the 1-based line number at ``offset``.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    body = buf[offset:]
    nl = np.flatnonzero(body == 10)
    starts = np.concatenate(([0], nl + 1)).astype(np.int64)
    ends = np.concatenate((nl, [body.size])).astype(np.int64)
    line_no = first_line_no + np.arange(starts.size, dtype=np.int64)
    cr = (ends > starts) & (body[np.clip(ends - 1, 0, max(body.size - 1, 0))] == 13) if body.size else np.zeros(starts.size, bool)
    ends = ends - cr.astype(np.int64)
    sepb = sep[0]
    sp = np.flatnonzero(body == sepb).astype(np.int64)
    li = np.searchsorted(starts, sp, side="right") - 1
    counts = np.bincount(li, minlength=starts.size)
    blank = ends <= starts
    # A line holding only separators (",,,,") carries no data either.
    blank |= (ends - starts) == counts
    keep = ~blank
    if not keep.any():
        return Block(path, buf, np.zeros((0, nfields or 1), np.int64), np.zeros((0, nfields or 1), np.int64), np.zeros(0, np.int64))
    k = nfields if nfields is not None else int(counts[np.argmax(keep)]) + 1
    if k > MAX_COLUMNS:
        r = int(np.argmax(keep))
        raise ScopeFormatError(f"{path}: line {int(line_no[r])}: {k} fields: more columns than a scope CSV has (at most {MAX_COLUMNS})")
    bad = keep & (counts != k - 1)
    if bad.any():
        r = int(np.argmax(bad))
        raise ScopeFormatError(f"{path}: line {int(line_no[r])}: expected {k} fields, found {int(counts[r]) + 1}")
    sp_keep = sp[keep[li]].reshape(-1, k - 1) if k > 1 else np.zeros((int(keep.sum()), 0), np.int64)
    ls, le = starts[keep], ends[keep]
    fs = np.concatenate((ls[:, None], sp_keep + 1), axis=1) + offset
    fe = np.concatenate((sp_keep, le[:, None]), axis=1) + offset
    return Block(path, buf, fs, fe, line_no[keep])


class Table:
    """The data rows of a CSV from byte ``offset`` of a file on, read block by block.

    Column accessors (:meth:`times_ns`, :meth:`integers`, :meth:`floats`,
    :meth:`levels`) each make one pass over the blocks; a body that fits in
    one block is split once and kept.
    """

    def __init__(self, f: IO[bytes], offset: int, first_line_no: int, sep: bytes, path: str,
                 nfields: int | None = None, mac: bool = False) -> None:
        self.f, self.offset, self.first_line_no, self.sep, self.path, self.mac = f, offset, first_line_no, sep, path, mac
        self._k = nfields
        self._nrows: int | None = None
        self._perm: I64 | None = None
        self._keyed = False  # a time column has fixed the row order
        self._cached: Block | None = None
        first = next(self._blocks(), None)
        self._first_rows = 0 if first is None else first.nrows
        if first is not None and first.nrows:
            self._k = first.nfields

    # -- reading -------------------------------------------------------------------------------------
    def _read(self, pos: int, size: int) -> bytes:
        try:
            self.f.seek(pos)
            data = self.f.read(size)
        except OSError as exc:
            raise InputFileError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        return data.replace(b"\r", b"\n") if self.mac else data

    def _blocks(self) -> Iterator[Block]:
        if self._cached is not None:
            yield self._cached
            return
        pos, line_no, carry, first = self.offset, self.first_line_no, b"", True
        while True:
            chunk = self._read(pos, CHUNK_BYTES)
            pos += len(chunk)
            buf = carry + chunk
            at_end = len(chunk) < CHUNK_BYTES  # a regular file reads short only at its end
            if not at_end:
                cut = buf.rfind(b"\n")
                if cut < 0:
                    if len(buf) > MAX_LINE_BYTES:
                        raise ScopeFormatError(f"{self.path}: line {line_no}: longer than {MAX_LINE_BYTES >> 20} MiB: not a row of a scope CSV")
                    carry = buf
                    continue
                buf, carry = buf[: cut + 1], buf[cut + 1 :]
            blk = split_table(buf, 0, line_no, self.sep, self.path, self._k)
            if blk.nrows and self._k is None:
                self._k = blk.nfields
            line_no += buf.count(b"\n")
            if first and at_end:
                self._cached = blk  # the whole body in one block: split once, keep it
            first = False
            yield blk
            if at_end:
                return

    def _column(self, get: Callable[[Block], Any]) -> Any:
        """One column over every block, joined (into one array sized once the row count is known)."""
        if self._nrows is None:
            parts = [get(b) for b in self._blocks() if b.nrows]
            n = sum(int(p.shape[0]) for p in parts)
            self._nrows = n
            return np.concatenate(parts) if parts else None
        out: Any = None
        pos = 0
        for b in self._blocks():
            if not b.nrows:
                continue
            x = get(b)
            if out is None:
                out = np.empty(self._nrows, dtype=x.dtype)
            if pos + x.shape[0] > out.shape[0]:
                pos += x.shape[0]
                break
            out[pos : pos + x.shape[0]] = x
            pos += x.shape[0]
        if pos != self._nrows:  # each column is a pass over the file
            raise InputFileError(f"{self.path}: the file changed while it was read ({self._nrows} rows, then {pos} or more)")
        return out

    # -- shape ---------------------------------------------------------------------------------------
    @property
    def nfields(self) -> int:
        return self._k or 0

    @property
    def empty(self) -> bool:
        """No data row at all (known from the first block)."""
        return self._first_rows == 0 and self.nrows == 0

    @property
    def nrows(self) -> int:
        if self._nrows is None:
            self._nrows = sum(b.nrows for b in self._blocks())
        return self._nrows

    # -- columns -------------------------------------------------------------------------------------
    def _cat(self, col: Any, dtype: Any) -> Any:
        out = col if col is not None else np.zeros(0, dtype)
        return out if self._perm is None else out[self._perm]

    def _order(self, t: I64) -> I64:
        """The first time column read fixes the row order (sorted by time, with a warning)."""
        if self._keyed:
            if self._perm is not None:
                t = t[self._perm]
            if t.size > 1 and bool((t[1:] < t[:-1]).any()):
                raise ScopeFormatError(f"{self.path}: the time columns disagree on the order of the rows")
            return t
        self._keyed = True
        back = np.flatnonzero(t[1:] < t[:-1]) if t.size > 1 else np.zeros(0, np.int64)
        if back.size:
            self._perm = np.argsort(t, kind="stable").astype(np.int64)
            warnings.warn(
                f"{self.path}: line {self._line_of(int(back[0]) + 1)}: rows out of time order ({back.size} place(s) where "
                "time goes back): sorted by time; check how the file was exported", HiltimeWarning, stacklevel=3)
            t = t[self._perm]
        return t

    def _line_of(self, row: int) -> int:
        for b in self._blocks():
            if row < b.nrows:
                return int(b.line_no[row])
            row -= b.nrows
        return -1

    def times_ns(self, col: int, shift: int, decimal: int = ord("."), what: str = "time") -> I64:
        """Column ``col`` as exact int64 ``round(value * 10**shift)``; any bad field is an error."""
        t = self._column(lambda b: b.times_ns(col, shift, decimal, what))
        return self._order(t if t is not None else np.zeros(0, np.int64))

    def iso_times_ns(self, col: int, what: str = "time") -> I64:
        """Column ``col`` of ISO 8601 date-times as exact int64 ns since the Unix epoch (UTC)."""
        t = self._column(lambda b: b.iso_times_ns(col, what))
        return self._order(t if t is not None else np.zeros(0, np.int64))

    def integers(self, col: int, what: str = "sample number", key: bool = True) -> I64:
        """Column ``col`` as exact integers (no fraction allowed); a ``key`` column orders the rows like a time."""
        v = self._column(lambda b: b.integers(col, what))
        if key:
            return self._order(v if v is not None else np.zeros(0, np.int64))
        return self._cat(v, np.int64)  # type: ignore[no-any-return]

    def floats(self, col: int, decimal: int = ord("."), what: str = "value") -> F64:
        """Column ``col`` as float64; blanks and gap/overrange words become NaN/±inf."""
        return self._cat(self._column(lambda b: b.floats(col, decimal, what)), np.float64)  # type: ignore[no-any-return]

    def levels(self, col: int) -> npt.NDArray[np.int8]:
        """Column ``col`` as logic levels: 0, 1, or -1 for no data (``X`` / blank)."""
        return self._cat(self._column(lambda b: b.levels(col)), np.int8)  # type: ignore[no-any-return]
