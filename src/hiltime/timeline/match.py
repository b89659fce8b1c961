"""Match replies without ``seq`` to their arrivals: per round, in order, latest send first.

A reply that carries no ``seq`` is known at the plant host only by the round it
carries, and a controller that read an empty buffer sends that round again (a stale
reply).  Each arrival carrying round r is matched to a send carrying r, order kept
(the wire is FIFO but for rare reordering), going backwards: the last arrival to the
last send before it, the arrival before that to the last *earlier* send before it, and
so on.  A send no arrival is matched to was lost on the wire; every arrival has a
partner unless its send is not in the controller's capture (or more than ``max_delay``
before it).  The counts per round are exact whichever replies of a chain were lost;
only which of two replies of the same round was lost can be ambiguous (when one was
delayed past the next one's send).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]


def _match(s_key: I64, s_t: I64, a_key: I64, a_t: I64,
           max_delay: np.int64) -> I64:  # pragma: no cover, no mutate block (numba compiles it, no trampoline)
    out = np.full(a_key.shape[0], -1, np.int64)
    i = a_key.shape[0] - 1
    j = s_key.shape[0] - 1
    while i >= 0 and j >= 0:
        if a_key[i] > s_key[j]:
            i -= 1  # no send carries this round
        elif a_key[i] < s_key[j]:
            j -= 1  # a send carrying a round no (remaining) arrival carries: lost
        elif s_t[j] > a_t[i]:
            j -= 1  # sent after this arrival: lost (or its arrival is not in the capture)
        elif a_t[i] - s_t[j] > max_delay:
            i -= 1  # every remaining send of this round is older still
        else:
            out[i] = j
            i -= 1
            j -= 1
    return out


@cache
def _compiled() -> Callable[..., I64]:
    """:func:`_match` compiled: numba loads in ~0.5 s and ~90 MB, only for replies without seq."""
    from numba import njit

    return njit(cache=True, nogil=True)(_match)  # type: ignore[no-any-return]


def match_by_round(send_round: I64, send_t: I64, arr_round: I64, arr_t: I64, max_delay_ns: int) -> I64:
    """For each arrival, the index of its send (-1: none), matching per round as the
    module docstring says.  Times in one clock (ns); rounds as int64 keys (-1 = none yet
    is a key like any other).

    Examples
    --------
    >>> import numpy as np
    >>> a = np.array
    >>> # round 7 sent twice (the second a stale reply), only the second arrives
    >>> match_by_round(a([7, 7]), a([0, 5000]), a([7]), a([5100]), 4000).tolist()
    [1]
    >>> # the first delayed past the second's send, both arrive: each to its own send
    >>> match_by_round(a([7, 7]), a([0, 5000]), a([7, 7]), a([5050, 5100]), 20000).tolist()
    [0, 1]
    """
    sr = np.asarray(send_round, np.int64)
    st = np.asarray(send_t, np.int64)
    ar = np.asarray(arr_round, np.int64)
    at = np.asarray(arr_t, np.int64)
    so = np.lexsort((st, sr))
    ao = np.lexsort((at, ar))
    m = _compiled()(np.ascontiguousarray(sr[so]), np.ascontiguousarray(st[so]), np.ascontiguousarray(ar[ao]),
               np.ascontiguousarray(at[ao]), np.int64(max_delay_ns))
    out = np.full(ar.size, -1, np.int64)
    ok = m >= 0
    out[ao[ok]] = so[m[ok]]
    return out


__all__ = ["match_by_round"]
