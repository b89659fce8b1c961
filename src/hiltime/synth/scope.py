"""Saleae Logic 2 digital CSV export of the controller's GPIO pin.

Logic 2 writes one row per transition: a header ``Time [s],Channel 0``, a first
row at time 0 with the initial state, then ``<seconds with 9 decimals>,<0|1>``.
Times are relative to the analyzer's own zero (its trigger), not to any host
clock, so whoever reads the file has to align it to the controller capture.

Examples
--------
>>> import io, numpy as np
>>> f = io.StringIO()
>>> t, lv = pulse_transitions(np.array([1000, 9000]), np.array([1027, 9027]), zero_ns=500)
>>> write_saleae_digital(f, t, lv)
>>> print(f.getvalue(), end="")
Time [s],Channel 0
0.000000000,0
0.000000500,1
0.000000527,0
0.000008500,1
0.000008527,0
"""

from __future__ import annotations

import os
from typing import TextIO

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from ..outdir import atomic_write_bytes

I64 = npt.NDArray[np.int64]


def pulse_transitions(start_ns: npt.ArrayLike, end_ns: npt.ArrayLike, zero_ns: int, initial: int = 0) -> tuple[I64, npt.NDArray[np.uint8]]:
    """Transitions of a pin high on ``[start, end)`` of each pulse, relative to ``zero_ns``.

    Returns ``(t_ns, level)`` including the initial row at time 0.  Pulses must
    not overlap and must start after ``zero_ns``; a zero-width pulse is still
    written as two rows at the same time (a scope at finite rate would miss it).
    """
    s = np.asarray(start_ns, dtype=np.int64) - int(zero_ns)
    e = np.asarray(end_ns, dtype=np.int64) - int(zero_ns)
    if s.shape != e.shape:
        raise ParameterError("pulse starts and ends differ in number")
    if s.size and (s.min() <= 0 or np.any(e < s) or np.any(s[1:] < e[:-1])):
        raise ParameterError("pulses must start after the scope's zero, be ordered and not overlap")
    t = np.empty(2 * s.size + 1, np.int64)
    t[0] = 0
    t[1::2] = s
    t[2::2] = e
    level = np.empty(t.shape[0], np.uint8)
    level[0] = initial
    level[1::2] = 1 - initial
    level[2::2] = initial
    return t, level


def _decimal_bytes(t_ns: npt.ArrayLike, suffix: npt.NDArray[np.uint8] | None = None) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
    """Characters of ``[-]S.FFFFFFFFF`` (+ ``suffix`` columns) per row, and which ones are used.

    Built digit by digit with integer arithmetic on whole columns, so that
    500,000 rows take milliseconds (``np.char`` formatting takes seconds).
    """
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    n = t.shape[0]
    a = np.abs(t)
    whole = a // 1_000_000_000
    frac = a % 1_000_000_000
    nd = max(1, len(str(int(whole.max())))) if n else 1
    extra = 0 if suffix is None else suffix.shape[1]
    width = 1 + nd + 1 + 9 + extra
    chars = np.zeros((n, width), np.uint8)
    used = np.ones((n, width), bool)
    chars[:, 0] = ord("-")
    used[:, 0] = t < 0
    rest = whole.copy()
    for i in range(nd - 1, -1, -1):  # integer part, right-aligned, leading zeros unused
        chars[:, 1 + i] = ord("0") + (rest % 10)
        used[:, 1 + i] = (rest > 0) | (i == nd - 1)
        rest //= 10
    chars[:, 1 + nd] = ord(".")
    rest = frac.copy()
    for i in range(8, -1, -1):
        chars[:, 2 + nd + i] = ord("0") + (rest % 10)
        rest //= 10
    if suffix is not None:
        chars[:, width - extra :] = suffix
    return chars, used


def format_seconds(t_ns: npt.ArrayLike) -> npt.NDArray[np.str_]:
    """Exact decimal seconds with 9 decimals from int64 ns (no float rounding).

    Examples
    --------
    >>> format_seconds([0, 1_234_567_891, -5]).tolist()
    ['0.000000000', '1.234567891', '-0.000000005']
    """
    chars, used = _decimal_bytes(t_ns)
    return np.array([row[m].tobytes().decode("ascii") for row, m in zip(chars, used, strict=True)], dtype=np.str_)


def saleae_digital_bytes(t_ns: npt.ArrayLike, level: npt.ArrayLike, channel: str = "Channel 0") -> bytes:
    """The bytes of a Logic 2 digital export of transitions ``(t_ns, level)``."""
    lv = np.asarray(level).reshape(-1)
    if lv.shape[0] != np.asarray(t_ns).reshape(-1).shape[0]:
        raise ParameterError("scope times and levels differ in number")
    if lv.size and not np.isin(lv, (0, 1)).all():
        raise ParameterError("digital levels must be 0 or 1")
    suffix = np.empty((lv.shape[0], 3), np.uint8)
    suffix[:, 0] = ord(",")
    suffix[:, 1] = ord("0") + lv.astype(np.uint8)
    suffix[:, 2] = ord("\n")
    chars, used = _decimal_bytes(t_ns, suffix)
    return f"Time [s],{channel}\n".encode("ascii") + chars[used].tobytes()


def write_saleae_digital(path_or_file: str | os.PathLike[str] | TextIO, t_ns: npt.ArrayLike, level: npt.ArrayLike, channel: str = "Channel 0") -> None:
    """Write transitions ``(t_ns, level)`` as a Logic 2 digital export."""
    data = saleae_digital_bytes(t_ns, level, channel)
    if isinstance(path_or_file, str | os.PathLike):
        atomic_write_bytes(path_or_file, data)
    else:
        path_or_file.write(data.decode("ascii"))
