"""Stall shapes seen on the real rig (``hiltime rig run`` with a core busy) that
:func:`hiltime.fitting.stalls.find_stalls` must read right: the plant's send lateness
around an OS stall episode, copied from a capture (ms late per tick, 0.06 = on time)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hiltime.fitting.stalls import Stalls, find_stalls

T_S = 5_000_000
#: rounds 650-699 of a rig run with a core busy: three stalls in a row, each caught up
EPISODE_MS = [0.07, 0.06, 0.06, 0.07, 0.07, 0.05, 0.06, 4.47, 29.15, 24.17, 19.18, 14.19, 9.2, 4.21,
              3.01, 16.9, 23.86, 18.88, 13.89, 8.9, 3.91, 7.77, 2.78, 0.93, 8.05, 3.08, 95.44, 98.73,
              *[93.74 - 4.99 * i for i in range(19)], 0.06, 0.07, 0.06]


def _stalls(late_ms: npt.ArrayLike, first: int = 0) -> Stalls:
    """:func:`find_stalls` on ticks ``first, first + 1, ...`` late by ``late_ms`` (ms) on the 5 ms grid."""
    late = np.asarray(late_ms, dtype=np.float64)
    k = np.arange(first, first + late.size)
    return find_stalls(k, k * T_S + np.round(late * 1e6).astype(np.int64), T_S)



def test_a_stall_right_after_a_catch_up_is_not_a_skip() -> None:
    # the episode, then 100 ticks on time, then an injected 40 ms stall caught up
    late_ms = EPISODE_MS + [0.07] * 100 + [40.18 - 5 * i for i in range(8)] + [0.07] * 20
    st = _stalls(late_ms)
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


#: plant rounds 796-831 of a rig run with a core busy (ms late per tick): an OS stall of 39.6 ms at
#: 801, whose catch-up burst began 0.44 ms after the late tick (its step slowed by the load), a
#: second OS stall at 810 right after the burst, then the rig's injected 40 ms stall at 824
BURST_AFTER_SLOW_STEP_MS = [-0.006, -0.007, -0.004, -0.005, -0.005, 39.649, 35.087, 30.232, 25.393, 20.54,
                            15.625, 10.639, 5.65, 0.667, 39.682, 34.737, 29.756, 24.773, 19.814, 14.829,
                            9.844, 4.88, -0.022, -0.006, -0.007, -0.01, -0.01, 0.006, 40.191, 35.26, 30.28,
                            25.297, 20.312, 15.332, 10.347, 5.362, *[0.0] * 30]


def test_a_catch_up_burst_after_a_slow_step_is_not_a_skip() -> None:
    """The burst's first tick sat on a whole period (35.087 ms late, 0.087 off) and came 0.44 ms
    after the late one, more than the 5 % of a period once taken for "right after": read as a skip
    of 5 ticks, which put every later stall 5 ticks late and 25 ms short (test_rig_stall failed)."""
    late_ms = np.array(BURST_AFTER_SLOW_STEP_MS)
    st = _stalls(late_ms, 796)
    assert st.policy == "catch-up"
    assert not st.grid_shift.any()
    events = dict(st.events)
    assert sorted(events) == [801, 810, 824]
    assert abs(events[824] - 40_191_000) < 20_000


#: plant rounds 696-721 of the same run: an OS stall of 44.6 ms whose burst's first tick came 0.3 ms
#: after it (39.9 ms late: on a whole period) and whose second came 3.2 ms later (neither a burst's
#: spacing nor a period), then two more short stalls inside the catch-up
BURST_PAUSED_MS = [0.003, 0.011, -0.005, -0.015, -0.004, 44.602, 39.9, 38.102, 33.245, 28.334, 23.434, 18.507,
                   13.592, 8.658, 3.78, 13.625, 8.814, 3.885, 9.08, 4.132, 0.022, 0.008, 0.232, 0.015, -0.003,
                   0.003, *[0.0] * 30]


def test_a_paused_catch_up_burst_is_not_a_skip() -> None:
    late_ms = np.array(BURST_PAUSED_MS)
    st = _stalls(late_ms, 696)
    assert st.policy == "catch-up"
    assert not st.grid_shift.any()
    assert dict(st.events)[701] == 44_602_000 - int(np.median(late_ms[late_ms < 1]) * 1e6)


def test_a_skip_whose_next_tick_comes_soon_is_still_a_skip() -> None:
    """A skipping loop resumed 0.4 ms before a grid tick runs that tick soon after the late one;
    the tick after it comes a whole period later (no burst), so it stays a skip."""
    k = np.arange(80)
    t = k * T_S + 60_000
    t[30] += 39_600_000                       # late by 39.6 ms; 7 ticks due meanwhile are dropped
    t[31:] += 7 * T_S                         # from then on 7 periods later on the grid
    st = find_stalls(k, t, T_S)
    assert st.policy == "skip" and [g for g, _ in st.events] == [30] and st.missed == 7


#: plant rounds 0-21 of another run with a core busy: the first ticks 2-7 ms late, and a 28 ms stall at
#: 7 caught up by ticks 8-12 run back to back, after which the ticks are late by about a period
START_UNDER_LOAD_MS = [0.22, 0.034, 12.466, 7.491, 2.503, 7.355, 2.376, 28.365, 24.118, 19.134, 14.147, 9.159,
                       4.17, 2.739, 7.061, 3.223, 2.248, 2.507, 9.586, 4.978, -0.008, 3.456, *[0.0] * 100,
                       *[40.05 - 5 * i for i in range(9)], *[0.0] * 30]


def test_a_catch_up_burst_among_late_ticks_is_not_a_skip() -> None:
    """The ticks after the burst sat about a period late (5 of 7 within half a period of it), which
    once read as a steady skip of one tick; the burst itself (ticks a fraction of a period apart) says
    catch-up, and the injected stall 100 ticks later stays at its own tick."""
    late_ms = np.array(START_UNDER_LOAD_MS)
    st = _stalls(late_ms)
    assert st.policy == "catch-up"
    assert not st.grid_shift.any()
    assert 7 in dict(st.events) and 122 in dict(st.events)


#: controller ticks 1297-1310 of a run with a core busy: a 19.5 ms stall, the next tick 4.3 ms later
#: (held again), the rest caught up, then ticks 0.5-8 ms late at random: no skip
LOADED_AFTER_STALL_MS = [0.031, 0.031, 0.252, 19.476, 18.732, 13.734, 8.747, 3.759, 6.534, 7.917, 2.965, 4.226,
                         5.442, 0.457, *[0.0] * 40]


def test_late_ticks_near_a_period_after_a_stall_are_not_a_skip() -> None:
    late_ms = np.array(LOADED_AFTER_STALL_MS)
    st = _stalls(late_ms, 1297)
    assert not st.grid_shift.any() and st.policy == "catch-up"


#: controller ticks 500-514 of a run under ~100 ms stalls (ms late per tick): a 17 ms stall, a 25 ms
#: one at the next tick, a 23 ms one two ticks on and a 12 ms one right after, then the burst that
#: caught them all up
STALLS_IN_A_ROW_MS = [0.007, 0.01, 16.905, 24.644, 19.961, 38.132, 45.205, 40.352, 35.367, 30.384, 25.398,
                      20.412, 15.425, 10.439, 5.452, 0.466, 0.01, 0.009, *[0.0] * 40]


def test_stalls_in_a_row_before_their_burst_are_not_a_skip() -> None:
    """The middle stall's next tick came 0.3 ms after it, 20 ms late: a whole period of the grid,
    as a skipping loop's first tick after a resume is, and it once read as a skip of 4 (every
    later stall then 4 ticks off, the rig's injected one not found); the burst that follows,
    ticks 14 us apart, says catch-up."""
    late_ms = np.array(STALLS_IN_A_ROW_MS + [24.07 - 5 * i for i in range(5)] + [0.0] * 20)
    st = _stalls(late_ms, 500)
    assert st.policy == "catch-up"
    assert not st.grid_shift.any()
    events = dict(st.events)
    assert [g for g in events if g < 510] == [502, 503, 505, 506]
    injected = 500 + len(STALLS_IN_A_ROW_MS)
    assert abs(events[injected] - 24_070_000) < 10_000


#: plant rounds 98-135 of a run with one core busy (ms late per tick): a 5.6 ms stall, a 35 ms one at
#: the next tick, the rig's injected 40 ms stall at the one after, their burst, then another injected
#: one at 126
SHORT_STALL_BEFORE_LONG_ONES_MS = [0.031, 0.021, 0.024, 0.02, 0.021, 0.021, 0.022, 0.031, 5.59, 35.128, 70.545,
                                   *[65.688 - 4.95 * i for i in range(14)], 0.034, 0.034, 0.021,
                                   *[40.369 - 4.95 * i for i in range(9)], 0.03, 0.03, *[0.0] * 30]


def test_a_short_stall_before_longer_ones_is_not_a_skip() -> None:
    """The 5.6 ms stall missed no tick, and its next tick came 35.13 ms late: 7 whole periods, as a
    skipping loop's would; it once read as a skip of 11, and every later stall 11 ticks off (the
    injected ones at 108 and 126 not found)."""
    late_ms = np.array(SHORT_STALL_BEFORE_LONG_ONES_MS)
    st = _stalls(late_ms, 98)
    assert st.policy == "catch-up"
    assert not st.grid_shift.any()
    assert [g for g, _ in st.events] == [106, 107, 108, 126]
