"""Command-line value types that refuse what cannot be meant, at the edge.

Each is an ``argparse`` ``type=`` callable: a bad value becomes one usage line
naming the option, the value and the allowed range (``hiltime fit: error:
argument --seed: -1: must be an integer in 0..4294967295``), exit code 2,
before any work starts.

Examples
--------
>>> seed("7"), int_in(1, 10)("3"), float_in(-1.0, 1.0)("0.5")
(7, 3, 0.5)
>>> seed("-1")
Traceback (most recent call last):
argparse.ArgumentTypeError: '-1': must be an integer in 0..4294967295
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

#: Seeds are 32-bit: what every RNG here (numpy, numba, the rig's endpoints) takes as it is.
SEED_MAX = 2**32 - 1


def _int(text: str, lo: int, hi: int) -> int:
    try:
        value = int(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: must be an integer in {lo}..{hi}") from None
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"{text!r}: must be an integer in {lo}..{hi}")
    return value


def seed(text: str) -> int:
    """A random seed: an integer in 0..:data:`SEED_MAX`."""
    return _int(text, 0, SEED_MAX)


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An integer in ``lo..hi`` (both included)."""

    def parse(text: str) -> int:
        return _int(text, lo, hi)

    parse.__name__ = f"integer {lo}..{hi}"
    return parse


def float_in(lo: float, hi: float, *, open_hi: bool = False) -> Callable[[str], float]:
    """A finite float in ``[lo, hi]`` (``[lo, hi)`` with ``open_hi``)."""
    span = f"[{lo:g}, {hi:g}{')' if open_hi else ']'}"

    def parse(text: str) -> float:
        try:
            value = float(str(text).strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: must be a number in {span}") from None
        if not math.isfinite(value) or not lo <= value <= hi or (open_hi and value == hi):
            raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number in {span}")
        return value

    parse.__name__ = f"number in {span}"
    return parse
