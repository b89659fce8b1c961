r"""Eq. 3.4 of the thesis as an exact per-round identity.

The thesis (§3.2) argues that a round trip normally takes ``(n + 1) T_s``, that
each read of an empty buffer adds one sample time and each packet dropped at a
full buffer removes one, and sums this up as eq. 3.4,
``T_r = (n_1 + n_2 + n_d - n_e + 1) T_s`` — whose signs, in the extracted text,
contradict that very prose.  hiltime states it exactly, counted in plant ticks.
For every round r that is applied at plant tick k (FIFO buffers, in-order wires)::

    k - r = 1 + n1 + n2 + n_f + n_e - n_d        (so T_r + plant exec of r = (k - r) T_s
                                                   when the plant ticks are periodic)

with the terms taken at the moment plant tick r executes (time t = t_PI(r), after
its pop; events at t on either host — arrivals, controller ticks — count as before):

``n1``
    replies waiting in the plant's buffer;
``n2``
    plant packets waiting in the controller's buffer;
``n_f``
    messages in flight ahead of P_r: plant packets with index < r not yet arrived
    (lost ones up to their would-be arrival), plus replies of controller ticks at or
    before t that have not yet arrived (step in progress or on the wire; stale
    replies from empty reads included);
``n_d``
    how many of those ``n2 + n_f`` items never consume a plant tick: lost on the
    wire, dropped at a full buffer, or (plant packets) whose reply is lost/dropped;
``n_e``
    plant ticks strictly between r and k that apply nothing from the items above:
    the plant's empty reads, and stale replies — from controller empty reads after
    t — popped by the plant.

Why it holds: with FIFO buffers and wires, every item ahead of P_r is resolved
before P_r's reply; each plant tick strictly between r and k either pops one of
the ``n1 + n2 + n_f - n_d`` items that do reach the plant, or is one of the
``n_e`` ticks.  The thesis's "+1 per empty read" is ``n_e``; its "-1 per drop" is
``n_d``; its ``n`` is ``n1 + n2`` (plus what is on the wire, ``n_f``, which the
thesis neglects because delivery is short compared to ``T_s``).

The terms here are computed independently of k — from occupancy counts
(arrivals accepted minus pops up to t, by merging sorted times) and per-packet
fates via prefix sums — so checking the identity against the engine's apply tick
is a real check.  ``n_e`` uses the arrival time of the applied reply: the plant's
empty reads between r and k are exactly those before that arrival.  For rounds
that are not applied ``n_e`` is -1.  When the premises fail (a ``newest`` read
policy, or packets overtaking on a wire) all five terms are -1.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from ..interrupts import interruptible
from .trace import Trace

I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

TERMS = ("n1", "n2", "n_f", "n_e", "n_d")


@njit(cache=True, nogil=True)
def _count_le(sorted_times, t, ptr):  # type: ignore[no-untyped-def]
    while ptr < sorted_times.shape[0] and sorted_times[ptr] <= t:
        ptr += 1
    return ptr


@njit(cache=True, nogil=True)
def _subset_sorted(values, mask):  # type: ignore[no-untyped-def]
    """values[mask], sorted (already sorted on an in-order wire: then no sort)."""
    n = 0
    for i in range(values.shape[0]):
        if mask[i]:
            n += 1
    out = np.empty(n, np.int64)
    q = 0
    ok = True
    for i in range(values.shape[0]):
        if mask[i]:
            out[q] = values[i]
            if q > 0 and out[q] < out[q - 1]:
                ok = False
            q += 1
    if not ok:
        out = np.sort(out)
    return out


@njit(cache=True, nogil=True)
def _is_sorted(x):  # type: ignore[no-untyped-def]
    for i in range(1, x.shape[0]):
        if x[i] < x[i - 1]:
            return False
    return True


@njit(cache=True, nogil=True)
def _terms_setup(plant_tick, ctrl_tick, fwd_arr, fwd_lost, f_dropped, f_popped_by, c_popped,
                 p_popped, rev_arr, rev_lost, r_dropped, r_popped_by,
                 fb, cum_plant_empty, cum_stale):  # type: ignore[no-untyped-def]
    # Premise: the packets that are not lost arrive in seq order on both wires, so
    # counts "arrived by t" are pointers in index order; lost packets (whose
    # would-be arrival may be anywhere) and the bad packets' resolution times are
    # kept in small sorted side arrays.
    n = plant_tick.shape[0]
    nc = ctrl_tick.shape[0]
    big = np.iinfo(np.int64).max
    ctrl_end = ctrl_tick[nc - 1] if nc > 0 else np.iinfo(np.int64).min
    # fb[i]: plant packet i never consumes a plant tick (fb, cum_* are preallocated)
    n_bad_fwd = 0
    n_lost_fwd = 0
    for i in range(n):
        j = f_popped_by[i]
        bad = fwd_lost[i] or f_dropped[i] or j < 0 or rev_lost[j] or r_dropped[j] or r_popped_by[j] < 0
        fb[i] = bad
        n_bad_fwd += bad
        n_lost_fwd += fwd_lost[i]
    bad_fwd_res = np.empty(n_bad_fwd, np.int64)  # when a bad packet's fate at the controller is sealed
    lost_fwd = np.empty(n_lost_fwd, np.int64)
    q = 0
    ql = 0
    for i in range(n):
        if fb[i]:
            j = f_popped_by[i]
            if fwd_lost[i] or f_dropped[i]:
                bad_fwd_res[q] = fwd_arr[i]
            elif j < 0:
                # never popped: still in the buffer at the end, or it arrived after the
                # controller's last tick (then it left the system on arrival, unread)
                bad_fwd_res[q] = fwd_arr[i] if fwd_arr[i] > ctrl_end else big
            else:
                bad_fwd_res[q] = ctrl_tick[j]
            q += 1
            if fwd_lost[i]:
                lost_fwd[ql] = fwd_arr[i]
                ql += 1
    if not _is_sorted(bad_fwd_res):
        bad_fwd_res = np.sort(bad_fwd_res)
    if not _is_sorted(lost_fwd):
        lost_fwd = np.sort(lost_fwd)
    lost_rev = _subset_sorted(rev_arr, rev_lost)
    cum_plant_empty[0] = 0
    for k in range(n):
        cum_plant_empty[k + 1] = cum_plant_empty[k] + (1 if p_popped[k] < 0 else 0)
    cum_stale[0] = 0  # controller empty reads whose reply the plant popped
    for j in range(nc):
        cum_stale[j + 1] = cum_stale[j] + (1 if c_popped[j] < 0 and r_popped_by[j] >= 0 else 0)
    return bad_fwd_res, lost_fwd, lost_rev


#: Pointers and counts carried from one chunk of rounds to the next (see ``_terms_run``).
_STATE = ("pf", "f_arrived", "f_acc", "pr", "r_arrived", "r_acc", "r_bad_arrived", "pc", "c_pops",
          "c_bad", "p_lf", "p_lr", "p_bf", "fwd_bad_before")
#: Rounds per call of the compiled loop: a few ms each, so that Ctrl-C (handled between calls)
#: stops the run at once whatever its length.
CHUNK_ROUNDS = 1 << 18


@njit(cache=True, nogil=True)
def _terms_run(lo, hi, st, plant_tick, ctrl_tick, fwd_arr, fwd_lost, f_dropped, c_popped,
               rev_arr, rev_lost, r_dropped, r_popped_by, applied_seq, out, fb, cum_plant_empty,
               cum_stale, bad_fwd_res, lost_fwd, lost_rev):  # type: ignore[no-untyped-def]
    """Rounds ``lo <= r < hi``; ``st`` holds the pointers and counts (``_STATE``), in and out."""
    n = plant_tick.shape[0]
    nc = ctrl_tick.shape[0]
    ctrl_end = ctrl_tick[nc - 1] if nc > 0 else np.iinfo(np.int64).min
    n1, n2, nf, ne, nd = out[0], out[1], out[2], out[3], out[4]
    pf = st[0]          # plant packets scanned (index order)
    f_arrived = st[1]   # ... of them arrived (not lost) by t
    f_acc = st[2]       # ... and accepted into the controller buffer
    pr = st[3]          # replies scanned (index order)
    r_arrived = st[4]
    r_acc = st[5]
    r_bad_arrived = st[6]  # replies arrived by t that never consume a plant tick (not lost)
    pc = st[7]          # controller ticks at or before t
    c_pops = st[8]
    c_bad = st[9]       # replies of those ticks that never consume a plant tick
    p_lf = st[10]
    p_lr = st[11]
    p_bf = st[12]
    fwd_bad_before = st[13]  # bad plant packets with index < r
    for r in range(lo, hi):
        t = plant_tick[r]
        while pf < n and (fwd_lost[pf] or fwd_arr[pf] <= t):
            if not fwd_lost[pf]:
                f_arrived += 1
                if not f_dropped[pf] and fwd_arr[pf] <= ctrl_end:
                    f_acc += 1
            pf += 1
        while pr < nc and (rev_lost[pr] or rev_arr[pr] <= t):
            if not rev_lost[pr]:
                r_arrived += 1
                if not r_dropped[pr]:
                    r_acc += 1
                if r_dropped[pr] or r_popped_by[pr] < 0:
                    r_bad_arrived += 1
            pr += 1
        while pc < nc and ctrl_tick[pc] <= t:
            if c_popped[pc] >= 0:
                c_pops += 1
            if rev_lost[pc] or r_dropped[pc] or r_popped_by[pc] < 0:
                c_bad += 1
            pc += 1
        p_lf = _count_le(lost_fwd, t, p_lf)
        p_lr = _count_le(lost_rev, t, p_lr)
        p_bf = _count_le(bad_fwd_res, t, p_bf)
        if r > 0 and fb[r - 1]:
            fwd_bad_before += 1
        plant_pops = (r + 1) - cum_plant_empty[r + 1]
        n1[r] = r_acc - plant_pops
        n2[r] = f_acc - c_pops
        nf[r] = (r - (f_arrived + p_lf)) + (pc - (r_arrived + p_lr))
        nd[r] = (fwd_bad_before - p_bf) + (c_bad - (r_bad_arrived + p_lr))
        ja = applied_seq[r]
        if ja < 0:
            ne[r] = -1
        else:
            # e = plant ticks before the applied reply's arrival: a binary search, not a
            # pointer walked both ways (that walk made the loop quadratic on odd inputs)
            e = np.searchsorted(plant_tick, rev_arr[ja], side="left")
            ne[r] = (cum_plant_empty[e] - cum_plant_empty[r + 1]) + (cum_stale[ja] - cum_stale[pc])
    st[0], st[1], st[2], st[3], st[4], st[5], st[6] = pf, f_arrived, f_acc, pr, r_arrived, r_acc, r_bad_arrived
    st[7], st[8], st[9], st[10], st[11], st[12], st[13] = pc, c_pops, c_bad, p_lf, p_lr, p_bf, fwd_bad_before


@interruptible
def eq34_terms(
    tr: Trace,
    f_popped_by: I64,
    f_dropped: B,
    c_popped: I64,
    p_popped: I64,
    r_popped_by: I64,
    r_dropped: B,
    applied_seq: I64,
    rev_arrival_ns: I64 | None = None,
    chunk: int | None = None,
) -> dict[str, I64]:
    """The five terms for every round, from the per-item fates of a queue-core run.

    Parameters are the fates: which controller tick popped each plant packet
    (``f_popped_by``), drops at the controller (``f_dropped``), what each
    controller / plant tick popped (``c_popped`` / ``p_popped``), which plant
    tick popped each reply (``r_popped_by``), drops at the plant (``r_dropped``),
    and the seq of the reply that applied each round (``applied_seq``, -1 if none).
    Requires :attr:`Trace.in_order` (checked by the caller).  The rounds are done ``chunk``
    (default :data:`CHUNK_ROUNDS`) at a time (the result does not depend on it), so that Ctrl-C is never kept waiting.
    """
    rev_arr = tr.rev_arrival_ns if rev_arrival_ns is None else rev_arrival_ns
    n, nc = tr.n_rounds, tr.n_ctrl
    out = np.empty((len(TERMS), n), dtype=np.int64)  # numpy-allocated: huge pages, fewer faults
    fb, cpe, cst = np.empty(n, np.bool_), np.empty(n + 1, np.int64), np.empty(nc + 1, np.int64)
    side = _terms_setup(
        tr.plant_tick_ns, tr.ctrl_tick_ns, tr.fwd_arrival_ns, tr.fwd_lost, f_dropped, f_popped_by,
        c_popped, p_popped, rev_arr, tr.rev_lost, r_dropped, r_popped_by, fb, cpe, cst,
    )
    st = np.zeros(len(_STATE), np.int64)
    step = max(int(CHUNK_ROUNDS if chunk is None else chunk), 1)
    for lo in range(0, n, step):  # Python between chunks: a pending SIGINT is raised here
        _terms_run(lo, min(n, lo + step), st, tr.plant_tick_ns, tr.ctrl_tick_ns, tr.fwd_arrival_ns,
                   tr.fwd_lost, f_dropped, c_popped, rev_arr, tr.rev_lost, r_dropped, r_popped_by,
                   applied_seq, out, fb, cpe, cst, *side)
    return dict(zip(TERMS, out, strict=True))
