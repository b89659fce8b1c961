"""hiltime.intsets (sorting) equals numpy's set functions (hash tables) on integer arrays."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime import intsets

ints = st.lists(st.integers(-(2**62), 2**62) | st.integers(-5, 5), max_size=60).map(lambda v: np.array(v, np.int64))


@settings(max_examples=200, deadline=None)
@given(ints, ints)
def test_same_as_numpy(a: np.ndarray, b: np.ndarray) -> None:
    for ours, theirs in ((intsets.unique(a), np.unique(a)), (intsets.intersect(a, b), np.intersect1d(a, b)),
                         (intsets.union(a, b), np.union1d(a, b))):
        assert ours.dtype == theirs.dtype and np.array_equal(ours, theirs)
