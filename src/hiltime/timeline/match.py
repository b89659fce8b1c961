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

import numpy as np
import numpy.typing as npt
from numba import njit

I64 = npt.NDArray[np.int64]


@njit(cache=True, nogil=True)
def _match(s_key: I64, s_t: I64, a_key: I64, a_t: I64, max_delay: np.int64) -> I64:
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
    m = _match(np.ascontiguousarray(sr[so]), np.ascontiguousarray(st[so]), np.ascontiguousarray(ar[ao]),
               np.ascontiguousarray(at[ao]), np.int64(max_delay_ns))
    out = np.full(ar.size, -1, np.int64)
    ok = m >= 0
    out[ao[ok]] = so[m[ok]]
    return out


def count_ticks(send_local_ns: I64, period_ns: int, window: int = 9) -> I64:
    """Controller tick numbers of replies without ``seq``, from their send times in the
    controller's own clock (sorted), 0 = the first: one tick per reply, plus the ticks
    that sent nothing (or whose reply the capture missed) where the send times skip a
    period.  The residual against one reply per period is median-filtered over
    ``window`` replies before its steps are counted, so that one late reply (an overrun)
    does not count as a skipped tick, and a clock step of less than half a period or a
    slightly wrong period adds nothing.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.array([0, 5, 10, 20, 25, 30, 37, 40, 45, 50, 55, 60, 65]) * 1000
    >>> count_ticks(t, 5000, window=3).tolist()
    [0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13]
    """
    from scipy.ndimage import median_filter

    t = np.asarray(send_local_ns, np.int64)
    n = t.size
    idx = np.arange(n, dtype=np.int64)
    if n < 2 or period_ns <= 0:
        return idx
    resid = (t - t[0] - idx * np.int64(period_ns)).astype(np.float64)
    smooth = median_filter(resid, size=max(1, min(window, n)), mode="nearest")
    d = np.diff(smooth)
    # a jump may be spread over a few consecutive differences: count each run of large
    # ones by its running sum (so that a clock step beside a skipped tick is not one)
    big = np.abs(d) > period_ns / 4
    c = np.cumsum(np.where(big, d, 0.0))
    start = big & ~np.concatenate([[False], big[:-1]])
    first = np.maximum.accumulate(np.where(start, np.arange(d.size), 0))  # where the current run began
    base = (c - d)[first]  # the sum before it
    in_run = np.maximum(np.rint(np.where(big, c - base, 0.0) / period_ns), 0.0)
    # skipped ticks so far = the completed runs' counts + the current run's running count
    last = big & ~np.concatenate([big[1:], [False]])
    done = np.cumsum(np.where(last, in_run, 0.0)) - np.where(last, in_run, 0.0)
    skipped = np.maximum.accumulate(done + np.where(big, in_run, 0.0)).astype(np.int64)
    return idx + np.concatenate([[0], skipped])


__all__ = ["count_ticks", "match_by_round"]
