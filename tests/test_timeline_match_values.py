"""Replies without seq matched to their sends (:func:`hiltime.timeline.match.match_by_round`): the
compiled merge over all rounds equals the module docstring's rule applied round by round in plain
Python, on shuffled inputs with stale repeats, losses, reordering, ties and the delay limit itself."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.timeline.match import match_by_round


def _by_round(sr: list[int], st_: list[int], ar: list[int], at: list[int], max_delay: int) -> list[int]:
    """The rule, one round at a time: arrivals and sends of the round in time order (capture order
    among equal times); from the last arrival backwards, each to the latest send not after it and
    not before the one matched after it, unless that send is more than ``max_delay`` older."""
    out = [-1] * len(ar)
    for r in set(ar):
        sends = sorted((t, k) for k, (q, t) in enumerate(zip(sr, st_, strict=True)) if q == r)
        arrs = sorted((t, k) for k, (q, t) in enumerate(zip(ar, at, strict=True)) if q == r)
        i, j = len(arrs) - 1, len(sends) - 1
        while i >= 0 and j >= 0:
            (ta, ka), (ts, ks) = arrs[i], sends[j]
            if ts > ta:
                j -= 1  # sent after this arrival
            elif ta - ts > max_delay:
                i -= 1  # every earlier send is older still
            else:
                out[ka] = ks
                i, j = i - 1, j - 1
    return out


chains = st.lists(st.tuples(st.integers(0, 2), st.booleans(), st.integers(0, 12_000)), min_size=0, max_size=50)


@settings(max_examples=120, deadline=None)
@given(chains, st.integers(0, 2**32), st.sampled_from([5_000, 9_000, 20_000]), st.integers(0, 3))
def test_match_equals_the_rule_round_by_round(chain: list[tuple[int, bool, int]], seed: int, max_delay: int,
                                              strays: int) -> None:
    rng = np.random.default_rng(seed)
    sr, st_, ar, at = [], [], [], []
    rnd = -1  # the sender's "none yet" value is a round like any other
    for j, (step, lost, delay) in enumerate(chain):
        rnd += step == 0  # a new round, or the same one again (a stale reply)
        sr.append(rnd)
        st_.append(j * 5_000)
        if not lost:
            ar.append(rnd)
            at.append(j * 5_000 + delay)  # delays up to past two periods, and exactly the limit
    ar += [10**6 + k for k in range(strays)]  # arrivals whose round no send carries
    at += [int(x) for x in rng.integers(0, 300_000, strays)]
    ps, pa = rng.permutation(len(sr)), rng.permutation(len(ar))  # capture order is not round order
    a = np.array
    sr_, st2 = [sr[k] for k in ps], [st_[k] for k in ps]
    ar_, at2 = [ar[k] for k in pa], [at[k] for k in pa]
    got = match_by_round(a(sr_, np.int64), a(st2, np.int64), a(ar_, np.int64), a(at2, np.int64), max_delay)
    assert got.dtype == np.int64 and got.tolist() == _by_round(sr_, st2, ar_, at2, max_delay)


def test_exactly_the_delay_limit_matches() -> None:
    a = np.array
    assert match_by_round(a([3]), a([100]), a([3, 3]), a([100 + 7_000, 100 + 7_001]), 7_000).tolist() == [0, -1]
    assert match_by_round(a([3]), a([100]), a([3]), a([100 + 7_000]), 7_000).tolist() == [0]
    assert match_by_round(a([3]), a([100]), a([3]), a([100 + 7_001]), 7_000).tolist() == [-1]
    assert match_by_round(a([3]), a([100]), a([3]), a([99]), 7_000).tolist() == [-1]  # before its send
