"""Lower convex hull of points sorted by x.

The lower-envelope LP (Moon, Skelly and Towsley 1999) only ever binds on the
vertices of the lower convex hull of each piece's points (Zhang, Liu and Xia
2002), so the LP is solved on those few vertices instead of on every packet.

:func:`lower_hull` prunes in numpy: every point on or above the chord of its two
neighbours is not a strict vertex of the lower hull of the points left, so all of
them go at once, pass after pass (a noisy delay series loses most of its points in
the first few passes); the few left then go through Andrew's monotone chain (the
same turn test), which ends what pruning has not.  No compiler to load: the
analyzer does without numba.  Points with equal x (where the chain's answer
depends on their order) go through the chain itself, compiled.
:func:`monotone_chain` is the chain in Python (the reference the tests compare with).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np
import numpy.typing as npt

#: pruning passes before the chain takes the rest
_PASSES = 48


def _chain(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:  # pragma: no cover
    n = x.shape[0]
    out = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        while m >= 2:
            a = out[m - 2]
            b = out[m - 1]
            # Keep b only if a -> b -> i turns left (strictly convex from below).
            cross = (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a])
            if cross <= 0.0:
                m -= 1
            else:
                break
        out[m] = i
        m += 1
    return out[:m].copy()


@cache
def _compiled_chain() -> Callable[[npt.NDArray[np.float64], npt.NDArray[np.float64]], npt.NDArray[np.int64]]:
    """The chain compiled (numba loads in ~0.5 s and ~90 MB: only for x with ties)."""
    from numba import njit

    return njit(cache=True, nogil=True)(_chain)  # type: ignore[no-any-return]


def monotone_chain(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64],
                   idx: npt.NDArray[np.int64] | None = None) -> npt.NDArray[np.int64]:
    """Andrew's monotone chain over the points ``idx`` (all by default), in Python."""
    order = list(range(x.shape[0])) if idx is None else idx.tolist()
    xs, ys = x.tolist(), y.tolist()
    out: list[int] = []
    for i in order:
        while len(out) >= 2:
            a, b = out[-2], out[-1]
            # keep b only if a -> b -> i turns left (strictly convex from below)
            cross = (xs[b] - xs[a]) * (ys[i] - ys[a]) - (ys[b] - ys[a]) * (xs[i] - xs[a])
            if cross <= 0.0:
                out.pop()
            else:
                break
        out.append(i)
    return np.array(out, dtype=np.int64)


def lower_hull(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """Indices of the lower convex hull vertices of ``(x, y)``.

    ``x`` must be sorted ascending (ties allowed).  Collinear middle points are
    dropped; that never changes a lower envelope.

    Examples
    --------
    >>> import numpy as np
    >>> lower_hull(np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, -1.0, 5.0, 0.0])).tolist()
    [0, 1, 3]
    """
    n = x.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if n > 1 and bool((x[1:] == x[:-1]).any()):
        return _compiled_chain()(x, y)
    idx = np.arange(n, dtype=np.int64)
    for p in range(_PASSES):
        if idx.size < 3:
            return idx
        if p == 0:  # every point: views, not gathers (the same values)
            xa, xb, xi, ya, yb, yi = x[:-2], x[1:-1], x[2:], y[:-2], y[1:-1], y[2:]
        else:
            xa, xb, xi = x[idx[:-2]], x[idx[1:-1]], x[idx[2:]]
            ya, yb, yi = y[idx[:-2]], y[idx[1:-1]], y[idx[2:]]
        # the chain's turn test, with its operands in its order (same rounding)
        drop = (xb - xa) * (yi - ya) - (yb - ya) * (xi - xa) <= 0.0
        if not drop.any():
            return idx
        keep = np.ones(idx.size, dtype=bool)
        keep[1:-1] = ~drop
        idx = idx[keep]
    return monotone_chain(x, y, idx)
