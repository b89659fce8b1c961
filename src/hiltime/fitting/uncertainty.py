"""Standard errors of the parameters the diagnosis ledger states (``*_se`` keys).

The catalog measures most parameters directly from the captures: a probability is a
count over a number of trials, a typical size is the median of the events' sizes.
These helpers give the standard error of each, so that a ledger states how far its
number may be from the truth.

Examples
--------
>>> round(binomial_se(20, 1000), 5)
0.00443
>>> median_se([1, 2, 3, 4, 5, 6, 7, 8, 9]) > 0
True
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def binomial_se(k: int, n: int) -> float | None:
    """Standard error of the probability ``k / n`` (binomial; with ``k == 0`` or ``k == n``
    the rule-of-three bound ``3 / n`` stands in for the zero the formula would give; None
    without trials)."""
    if n <= 0:
        return None
    p = k / n
    se = float(np.sqrt(p * (1.0 - p) / n))
    return se if 0 < k < n else 3.0 / n


def quantile_se(x: npt.ArrayLike, q: float) -> float | None:
    """Standard error of the ``q`` quantile of ``x``, distribution-free: half the width of
    the order-statistic 68 % confidence interval (ranks ``k q -+ sqrt(k q (1 - q))``);
    None (unknown) for fewer than two values."""
    v = np.sort(np.asarray(x, dtype=np.float64).ravel())
    k = v.size
    if k < 2:
        return None
    half = float(np.sqrt(k * q * (1.0 - q)))
    lo = int(np.clip(np.floor(k * q - half), 0, k - 1))
    hi = int(np.clip(np.ceil(k * q + half), 0, k - 1))
    return float(v[hi] - v[lo]) / 2.0


def median_se(x: npt.ArrayLike) -> float | None:
    """Standard error of the median of ``x`` (:func:`quantile_se` at 0.5)."""
    return quantile_se(x, 0.5)
