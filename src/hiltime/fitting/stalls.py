"""Process stalls read from the captures: ticks far later than their deadline.

A process that is stopped (preempted, a busy host) runs its due tick late, when it
resumes.  What it does next tells the policy: a loop on absolute deadlines runs the
missed ticks back to back (``catch-up``: a burst of sends a fraction of a period apart,
after which the ticks are back on their grid); a loop that skips drops them (``skip``:
from then on every tick is a whole number of periods later on the grid).  A tick that
is late by less than half a period is left to tick jitter.

:func:`find_stalls` works on one host's ticks (the plant's sends, the controller's
tick times) and returns the stalls as the model's :class:`~hiltime.model.effects.Stall`
wants them: ``(grid tick index, length ns)``.

Examples
--------
>>> import numpy as np
>>> k = np.arange(20)
>>> t = k * 5_000_000
>>> t[8:11] = [62_000_000, 62_100_000, 62_200_000]   # stalled at tick 8, caught up
>>> s = find_stalls(k, t, 5_000_000)
>>> s.policy, s.events
('catch-up', [(8, 22000000)])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from .observe import Measurement
from .pieces import step_free_local, tick_residuals

I64 = npt.NDArray[np.int64]
#: a tick of a catch-up burst is at least this late (a tick on its deadline is not)
BURST_LATE_NS = 20_000


@dataclass
class Stalls:
    """Stalls of one host.

    Attributes
    ----------
    policy : str
        ``"catch-up"``, ``"skip"``, or ``"either"`` when no stall missed a tick (then
        the policies behave alike).
    events : list of (grid index, length ns)
        Where each stall starts (the host's tick grid, skipped ticks counted) and how long
        it holds the tick that was due.
    items : list of int
        Position (in the input arrays) of the first late tick of each stall.
    affected : bool array
        Input ticks that belong to a stall (the late tick and its catch-up burst).
    spacing_ns : int64 array
        Tick-to-tick times inside the catch-up bursts.
    missed : int
        Ticks that were due while the process was stopped, beyond the first.
    grid_shift : int64 array
        Per input tick, the ticks skipped before it (its grid index = index + shift).
    """

    policy: str
    events: list[tuple[int, int]]
    items: list[int]
    affected: npt.NDArray[np.bool_]
    spacing_ns: I64 = field(default_factory=lambda: np.empty(0, np.int64))
    missed: int = 0
    grid_shift: I64 = field(default_factory=lambda: np.empty(0, np.int64))

    def summary(self, period_ns: int, span_s: float) -> dict[str, Any]:
        """Count, rate, lengths (ns) and missed ticks, for the ledger."""
        lens = np.array([n for _, n in self.events], dtype=np.float64)
        return {
            "stalls": len(self.events),
            "per_minute": round(len(self.events) / max(span_s, 1e-9) * 60.0, 3),
            "length_median_ns": float(np.median(lens)) if lens.size else 0.0,
            "length_max_ns": float(lens.max()) if lens.size else 0.0,
            "missed_ticks": int(self.missed),
            "catch_up_spacing_median_ns": float(np.median(self.spacing_ns)) if self.spacing_ns.size else None,
        }


def find_stalls(index: npt.ArrayLike, tick_ns: npt.ArrayLike, period_ns: int, base_ns: float | None = None) -> Stalls:
    """The stalls in one host's tick times.

    Parameters
    ----------
    index : int array
        The ticks' numbers in order (plant rounds, controller seqs; gaps = unseen ticks).
    tick_ns : int array
        Their times (send times are fine: the execution time is part of ``base_ns``).
    period_ns : int
        The host's sample time.
    base_ns : float, optional
        ``tick - index * period`` of a tick on time (default: the median of those within
        half a period of the smallest; a skipping loop's later ticks are all later).

    Returns
    -------
    Stalls
    """
    idx = np.asarray(index, dtype=np.int64)
    t = np.asarray(tick_ns, dtype=np.int64)
    n = idx.size
    affected = np.zeros(n, bool)
    if n < 3:
        return Stalls("either", [], [], affected, grid_shift=np.zeros(n, np.int64))
    tp = int(period_ns)
    r = (t - idx * tp).astype(np.float64)
    if base_ns is None:
        low = r[r <= r.min() + tp / 2.0]
        base = float(np.median(low))
    else:
        base = float(base_ns)
    r -= base
    thr = tp / 2.0
    shift = 0.0  # periods skipped so far (ns): a skipping loop's later ticks sit on a later grid tick
    skipped = 0
    events: list[tuple[int, int]] = []
    items: list[int] = []
    spacing: list[int] = []
    missed = 0
    shift_at = np.zeros(n, np.int64)
    policies: set[str] = set()
    i = 0
    while i < n:
        late = np.flatnonzero(r[i:] - shift > thr)
        if late.size == 0:
            break
        j = i + int(late[0])
        grid = int(idx[j]) + skipped
        length = float(r[j] - shift)
        m = int(length // tp)  # ticks due before the resume, beyond the late one
        # what follows tells the policy: a catch-up loop is back on its grid once it has run the
        # m missed ticks; a skipping loop sits m periods later on the grid from now on
        later = np.flatnonzero(idx[j + 1:] > idx[j] + m)[:7] + j + 1
        jump = float(np.median(r[later] - shift)) if later.size else 0.0
        k = int(round(jump / tp))
        policy = "either"
        q = j + 1
        # ... and most of those ticks sit there (a skipping loop stalled again among them keeps
        # the rest): a catch-up loop stalled again right after its burst has later ticks late by
        # a median that may also be near k periods (seen on the real rig under load: 3, 17, 24,
        # 19, 14, 9, 4 ms late after a 29 ms stall, read as a skip of 3)
        # "sit there" within a fifth of a period: a loaded machine's ticks were 2-7 ms late for a
        # while (5 of 7 within half a period of one period late) with no skip at all
        on_jump = np.abs(r[later] - shift - k * tp) < 0.2 * tp
        steady = later.size > 0 and int(on_jump.sum()) >= 0.7 * later.size
        # a skipping loop stalled again among those later ticks is still a skip: its next tick
        # sits on a whole period of its grid (a catch-up's runs off it, a stall again after its
        # burst too) -- unless it ran right after the late one: that is a catch-up burst, whose
        # first tick also sits on a whole period when the stall lasted whole periods (the rig
        # injects stalls of exactly 40 ms at 5 ms)
        # "right after": within 5 % of a period, or followed by a tick earlier on the grid than it
        # (a catch-up's next tick comes sooner than a period; a skipping loop's, on its grid, never
        # does): under load the late tick's own step took 0.3-0.44 ms and the burst paused 3 ms
        nxt = float(r[j + 1] - shift) if j + 1 < n else 0.0
        falls_back = j + 2 < n and idx[j + 2] == idx[j + 1] + 1 and r[j + 2] - r[j + 1] < -0.1 * tp
        back_to_back = j + 1 < n and (t[j + 1] - t[j] < 0.05 * tp or falls_back)
        on_grid = nxt > thr and abs(nxt - round(nxt / tp) * tp) <= 0.05 * tp and not back_to_back
        # two gaps in a row under half a period, from the late tick on up to the later ticks: a
        # catch-up burst, which a skipping loop never runs (after a resume it waits for each deadline:
        # one short gap at most, to the first), whatever the later ticks look like (at a run's start
        # under load they were all 2-7 ms late: 'steady' at one period, read as a skip; under ~100 ms
        # stalls a 17 ms stall, a 25 ms one the next tick and a 23 ms one two ticks on, then the burst
        # of all three: the middle one read as a skip of 4, every later stall misplaced by 4 ticks)
        # (whatever this stall's own length: a 5.6 ms stall, then 35 and 40 ms ones at the next two
        # ticks and their burst, once read as a skip of 11)
        burst = _two_short_gaps(idx, t, j, int(later[-1]) + 1 if later.size else j + 3, thr)
        if m >= 1 and k >= 1 and abs(jump - k * tp) < thr and (steady or on_grid) and not burst:
            policy = "skip"
            shift += k * tp
            skipped += k
            missed += k
            shift_at[j + 1:] = skipped
        else:
            # the catch-up burst: consecutive ticks less than half a period apart, still late
            # (the first tick back on its deadline may also come soon after the last late one)
            while q < n and idx[q] == idx[q - 1] + 1 and t[q] - t[q - 1] < thr and r[q] - shift > BURST_LATE_NS:
                spacing.append(int(t[q] - t[q - 1]))
                q += 1
            if m >= 1 and (q > j + 1 or later.size):  # nothing after it: the capture ended
                policy = "catch-up"                       # in the stall, its policy unknown
                missed += q - j - 1
        policies.add(policy)
        events.append((grid, int(round(length))))
        items.append(j)
        affected[j:q] = True
        i = q
    chosen = "skip" if "skip" in policies and "catch-up" not in policies else (
        "catch-up" if "catch-up" in policies else "either")
    return Stalls(chosen, events, items, affected, np.asarray(spacing, dtype=np.int64), missed, shift_at)


def _two_short_gaps(idx: I64, t: I64, start: int, stop: int, short: float) -> bool:
    """Whether ticks ``start`` .. ``stop - 1`` hold three consecutive ticks two gaps under ``short``."""
    i, x = idx[start:stop], t[start:stop]
    if i.size < 3:
        return False
    near = (np.diff(i) == 1) & (np.diff(x) < short)
    return bool((near[1:] & near[:-1]).any())


def plant_stalls(m: Measurement) -> tuple[Stalls, npt.NDArray[np.bool_], I64]:
    """The plant's stalls (from its send times of a :class:`~hiltime.fitting.observe.Measurement`),
    the rounds they cover and per round the plant ticks skipped before it; cached on ``m``."""
    key = "_plant_stalls"
    if key not in m.__dict__:
        po = m.cols["t_PO"]
        k = np.flatnonzero(po >= 0)
        st = find_stalls(k, po[k] - m.t0_ns, m.plant_period_ns)
        rounds = np.zeros(po.size, bool)
        rounds[k[st.affected]] = True
        shift = np.zeros(po.size, np.int64)
        if k.size:
            shift[k] = st.grid_shift
            shift = np.maximum.accumulate(shift)  # unknown sends: the shift so far
        m.__dict__[key] = (st, rounds, shift)
    return m.__dict__[key]  # type: ignore[no-any-return]


def controller_stalls(m: Measurement) -> Stalls:
    """The controller's stalls (from its tick times, without clock steps); cached on ``m``."""

    key = "_ctrl_stalls"
    if key not in m.__dict__:
        osc0, _ = tick_residuals(m)
        osc = step_free_local(m, m.ctrl_tick_local)
        m.__dict__[key] = find_stalls(m.ctrl_seq, osc, m.controller_period_ns, base_ns=float(osc0))
    return m.__dict__[key]  # type: ignore[no-any-return]
