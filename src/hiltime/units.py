"""Time conversions at the edges.

Inside hiltime every time is an int64 count of nanoseconds.  These helpers are
the only places where seconds (float) turn into nanoseconds and back: reading
a rig profile or a CLI option, and writing JSON or plot axes.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .errors import ParameterError

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000
NS_PER_US = 1_000

#: Largest duration or time (either sign) accepted from a user: 1e9 s, about 31.7 years.
#: Far beyond any rig run, and small enough that sums and differences of a few such values
#: stay inside int64 nanoseconds (which end at 9.2e18 ns = 292 years).
MAX_DURATION_S = 1e9
MAX_DURATION_NS = int(MAX_DURATION_S) * NS_PER_S
RANGE_TEXT = f"a finite number of seconds within +-{MAX_DURATION_S:g} s"


def s_to_ns(seconds: float, what: str = "time") -> int:
    """Convert seconds (a user-facing float) to integer nanoseconds, rounding to nearest.

    Raises :class:`~hiltime.errors.ParameterError` (naming ``what``, the value and
    the allowed range) for NaN, infinity, or more than :data:`MAX_DURATION_S`.

    Examples
    --------
    >>> s_to_ns(0.005)
    5000000
    >>> s_to_ns(float("inf"), "sample_time")
    Traceback (most recent call last):
    hiltime.errors.ParameterError: sample_time: inf: must be a finite number of seconds within +-1e+09 s
    """
    try:
        x = float(seconds)
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(f"{what}: {seconds!r}: not a number of seconds") from None
    if not math.isfinite(x) or abs(x) > MAX_DURATION_S:
        raise ParameterError(f"{what}: {seconds!r}: must be {RANGE_TEXT}")
    return int(round(x * NS_PER_S))


def ns_to_s(ns: int | float | np.integer | np.floating) -> float:
    """Convert nanoseconds to float seconds, for JSON and plots only."""
    return float(ns) / NS_PER_S


def ns_array_to_s(ns: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Vectorised :func:`ns_to_s`; keeps NaN for unknown values."""
    return np.asarray(ns, dtype=np.float64) / NS_PER_S


def parse_duration_ns(text: str) -> int:
    """Parse ``'1ms'``, ``'300us'``, ``'0.2 ms'``, ``'5e-3'`` (seconds) into ns.

    Raises :class:`~hiltime.errors.ParameterError` (a ``ValueError``) naming the
    text and the allowed form and range: a finite number with an optional unit
    (ns, us, ms, s), at most :data:`MAX_DURATION_S` either way.

    Examples
    --------
    >>> parse_duration_ns("1ms"), parse_duration_ns("300us"), parse_duration_ns("2")
    (1000000, 300000, 2000000000)
    >>> parse_duration_ns("inf")
    Traceback (most recent call last):
    hiltime.errors.ParameterError: not a duration: 'inf' (must be a finite number of seconds within +-1e+09 s, or with a unit: 5ms, 300us)
    """
    bad = f"not a duration: {text!r} (must be {RANGE_TEXT}, or with a unit: 5ms, 300us)"
    t = str(text).strip().lower().replace(" ", "")
    num, scale = t, NS_PER_S
    for suffix, sc in (("ns", 1), ("us", NS_PER_US), ("µs", NS_PER_US), ("ms", NS_PER_MS), ("s", NS_PER_S)):
        if t.endswith(suffix):
            num, scale = t[: -len(suffix)], sc
            break
    try:
        x = float(num)
    except (ValueError, OverflowError):
        raise ParameterError(bad) from None
    if not math.isfinite(x) or abs(x) * scale > MAX_DURATION_NS:
        raise ParameterError(bad)
    return int(round(x * scale))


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


def format_params(params: object) -> str:
    """Effect parameters as text with units: ``*_ns`` keys as durations, ``*_ppm`` as ppm.

    Examples
    --------
    >>> format_params({"size_ns": 1_000_000, "at_ns": 3e9, "drift_ppm": -40.0, "host": "plant", "prob": 0.01})
    'size=1 ms, at=3 s, drift=-40 ppm, host=plant, prob=0.01'
    >>> format_params({"fwd": {"prob": 0.002, "extra_median_ns": 2.3e6}})
    'fwd: (prob=0.002, extra_median=2.3 ms)'
    >>> format_params({"steps": [{"time_s": 30.0, "size_ns": -1_000_000}]})
    'steps: (time=30 s, size=-1 ms)'
    """
    if isinstance(params, dict):
        parts = []
        for k, v in params.items():
            key = str(k)
            if isinstance(v, dict | list | tuple):
                parts.append(f"{key}: ({format_params(v)})")
            elif key.endswith("_ns") and isinstance(v, int | float) and not isinstance(v, bool):
                parts.append(f"{key[:-3]}={format_duration(v)}")
            elif key.endswith("_s") and isinstance(v, int | float) and not isinstance(v, bool):
                parts.append(f"{key[:-2]}={format_duration(v * NS_PER_S)}")
            elif key.endswith("_ppm") and isinstance(v, int | float):
                parts.append(f"{key[:-4]}={v:.4g} ppm")
            elif key.endswith("_pct") and isinstance(v, int | float):
                parts.append(f"{key[:-4]}={v:.4g} %")
            elif isinstance(v, float):
                parts.append(f"{key}={v:.4g}")
            else:
                parts.append(f"{key}={v}")
        return ", ".join(parts)
    if isinstance(params, list | tuple):
        return "; ".join(format_params(p) if isinstance(p, dict | list | tuple) else str(p) for p in params)
    return str(params)
