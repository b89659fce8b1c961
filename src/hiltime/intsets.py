"""Set operations on integer arrays, by sorting.

numpy 2's ``np.unique`` (and so ``intersect1d`` / ``union1d``) puts the values of an
integer array in a hash table first; with a million distinct round numbers that is
several times slower than sorting them (numpy's SIMD sort) and dropping repeats.
Same results as the numpy functions for 1-D integer arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.signedinteger[Any]] | npt.NDArray[np.unsignedinteger[Any]]


def unique(a: npt.ArrayLike) -> npt.NDArray[Any]:
    """The sorted distinct values of ``a`` (= ``np.unique(a)`` for integers).

    Examples
    --------
    >>> unique([3, 1, 3, 2]).tolist()
    [1, 2, 3]
    """
    s = np.sort(np.asarray(a).ravel())
    if s.size < 2:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


def intersect(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[Any]:
    """Sorted values in both ``a`` and ``b`` (= ``np.intersect1d(a, b)`` for integers).

    Examples
    --------
    >>> intersect([5, 1, 2, 2], [2, 5, 7]).tolist()
    [2, 5]
    """
    ua, ub = unique(a), unique(b)
    if ua.size == 0 or ub.size == 0:
        return np.intersect1d(ua, ub)  # the dtype numpy gives an empty result
    both = np.sort(np.concatenate((ua, ub)))
    return both[1:][both[1:] == both[:-1]]


def union(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[Any]:
    """Sorted values in ``a`` or ``b`` (= ``np.union1d(a, b)`` for integers).

    Examples
    --------
    >>> union([3, 1], [1, 2]).tolist()
    [1, 2, 3]
    """
    return unique(np.concatenate((np.asarray(a).ravel(), np.asarray(b).ravel())))
