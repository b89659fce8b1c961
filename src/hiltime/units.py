"""Time conversions at the edges.

Inside hiltime every time is an int64 count of nanoseconds.  These helpers are
the only places where seconds (float) turn into nanoseconds and back: reading
a rig profile or a CLI option, and writing JSON or plot axes.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000
NS_PER_US = 1_000


def s_to_ns(seconds: float) -> int:
    """Convert seconds (a user-facing float) to integer nanoseconds, rounding to nearest."""
    return int(round(float(seconds) * NS_PER_S))


def ns_to_s(ns: int | float | np.integer | np.floating) -> float:
    """Convert nanoseconds to float seconds, for JSON and plots only."""
    return float(ns) / NS_PER_S


def ns_array_to_s(ns: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Vectorised :func:`ns_to_s`; keeps NaN for unknown values."""
    return np.asarray(ns, dtype=np.float64) / NS_PER_S


def parse_duration_ns(text: str) -> int:
    """Parse ``'1ms'``, ``'300us'``, ``'0.2 ms'``, ``'5e-3'`` (seconds) into ns.

    Examples
    --------
    >>> parse_duration_ns("1ms"), parse_duration_ns("300us"), parse_duration_ns("2")
    (1000000, 300000, 2000000000)
    """
    t = text.strip().lower().replace(" ", "")
    for suffix, scale in (("ns", 1), ("us", NS_PER_US), ("µs", NS_PER_US), ("ms", NS_PER_MS), ("s", NS_PER_S)):
        if t.endswith(suffix):
            num = t[: -len(suffix)]
            try:
                return int(round(float(num) * scale))
            except ValueError:
                raise ValueError(f"not a duration: {text!r}") from None
    try:
        return int(round(float(t) * NS_PER_S))
    except ValueError:
        raise ValueError(f"not a duration: {text!r}") from None


def format_duration(ns: int | float | np.integer | np.floating, digits: int = 4) -> str:
    """A duration in ns as text with a unit a reader can take in (ns, us, ms or s).

    Examples
    --------
    >>> format_duration(250), format_duration(12_345), format_duration(4_900_000), format_duration(-2.5e9)
    ('250 ns', '12.35 us', '4.9 ms', '-2.5 s')
    """
    v = float(ns)
    if v != v:  # NaN
        return "unknown"
    a = abs(v)
    for unit, scale in (("s", NS_PER_S), ("ms", NS_PER_MS), ("us", NS_PER_US)):
        if a >= scale:
            return f"{v / scale:.{digits}g} {unit}"
    return f"{v:.{digits}g} ns"
