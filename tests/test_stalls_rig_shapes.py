"""Stall shapes seen on the real rig (``hiltime rig run`` with a core busy) that
:func:`hiltime.fitting.stalls.find_stalls` must read right: the plant's send lateness
around an OS stall episode, copied from a capture (ms late per tick, 0.06 = on time)."""

from __future__ import annotations

import numpy as np

from hiltime.fitting.stalls import find_stalls

T_S = 5_000_000
#: rounds 650-699 of a rig run with a core busy: three stalls in a row, each caught up
EPISODE_MS = [0.07, 0.06, 0.06, 0.07, 0.07, 0.05, 0.06, 4.47, 29.15, 24.17, 19.18, 14.19, 9.2, 4.21,
              3.01, 16.9, 23.86, 18.88, 13.89, 8.9, 3.91, 7.77, 2.78, 0.93, 8.05, 3.08, 95.44, 98.73,
              *[93.74 - 4.99 * i for i in range(19)], 0.06, 0.07, 0.06]


def test_a_stall_right_after_a_catch_up_is_not_a_skip() -> None:
    # the episode, then 100 ticks on time, then an injected 40 ms stall caught up
    late_ms = EPISODE_MS + [0.07] * 100 + [40.18 - 5 * i for i in range(8)] + [0.07] * 20
    k = np.arange(len(late_ms))
    t = k * T_S + np.round(np.array(late_ms) * 1e6).astype(np.int64)
    st = find_stalls(k, t, T_S)
    assert st.policy == "catch-up"
    assert not st.grid_shift.any()  # nothing was skipped: the rounds stay on their grid
    injected = len(EPISODE_MS) + 100
    assert dict(st.events)[injected] == 40_180_000 - int(np.median(np.array(late_ms)[np.array(late_ms) < 1]) * 1e6)


def test_a_skipping_loop_is_still_a_skip() -> None:
    # stalled 12 ms at tick 30 and the 2 ticks missed were dropped: 2 periods later from then on
    k = np.arange(80)
    t = k * T_S + 60_000
    t[30] += 12_000_000
    t[31:] += 2 * T_S
    st = find_stalls(k, t, T_S)
    assert st.policy == "skip" and st.events == [(30, 12_000_000)] and st.missed == 2


def test_a_catch_up_stall_of_whole_periods_is_not_a_skip() -> None:
    """The rig injects stalls of exactly 40 ms at 5 ms: the burst's first tick then sits on a
    whole period of the grid, as a skipping loop's next tick would -- but it runs right after."""
    from hiltime.fitting.stalls import find_stalls

    tp, n = 5_000_000, 300
    t = [k * tp + 50_000 for k in range(n)]
    for first in (100, 112):  # two such stalls, the second 3 ticks after the first's burst
        resume = first * tp + 40_000_000 + 50_000
        for i, k in enumerate(range(first, first + 9)):  # the late tick and the 8 it missed, 10 us apart
            t[k] = resume + i * 10_000
    st = find_stalls(list(range(n)), t, tp)
    assert st.policy == "catch-up"
    assert [g for g, _ in st.events] == [100, 112]
    assert all(abs(length - 40_000_000) < 100_000 for _, length in st.events)
