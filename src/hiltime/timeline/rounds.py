"""Build the per-round timeline from the four capture points.

For every plant round r (one datagram per plant tick, carrying r):

- ``t_PO`` plant sends r (plant capture), ``t_PD`` it reaches the controller
  host (controller capture, controller clock);
- ``t_BO`` the controller sends the *first* reply carrying r (controller clock),
  ``t_BD`` that same reply reaches the plant host (plant clock);
- ``t_apply`` the plant tick that first applies a reply carrying r, known only
  when the plant reports what it applied (``consumed``) and replies carry ``seq``.

Then Δt_P = t_BD − t_PO and Δt_B = t_BO − t_PD (thesis §3.5.2), Δt_B corrected
for the controller clock's drift, the delivery time T_d = Δt_P − Δt_B (eq. 3.5),
D_q1 = Δt_P − T_d − T_e and D_q2 = T_r − Δt_P (eq. 4.2), and each round's fate.
A quantity the captures or the profile cannot determine is -1 (unknown) in
the arrays and ``<NA>`` in the DataFrame — never guessed.  The columns, their units,
clocks and definitions are those of :mod:`hiltime.schema` (``MEASURED_COLUMNS``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from .. import intsets
from ..errors import AnalysisError
from ..schema import COLUMNS, FATES, MEASURED_COLUMNS, UNKNOWN_INT
from .layout import Layout
from .match import match_by_round
from .select import Direction, wrap_bits

if TYPE_CHECKING:  # pandas loads in ~0.3 s and ~100 MB: only for .to_pandas(), not for --json
    import pandas as pd

I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]
UNK = np.int64(UNKNOWN_INT)

ClockMap = Callable[[I64], I64]


@dataclass
class Replies:
    """Controller replies, one row per reply, joined across the two captures."""

    seq: I64  # controller seq (or -1 when the profile has none)
    round: I64  # round used (-1 = none yet)
    t_BO: I64  # send, controller clock (-1 not in controller capture)
    t_BD: I64  # arrival, plant clock (-1 not in plant capture)
    stale: B  # repeats the previous reply's round or carries none: the controller read an empty buffer
    #: counted in ``wire_loss_rev``: sent, never reached the plant host, sent while it captured
    lost: B = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __len__(self) -> int:
        return int(self.seq.size)

    def to_pandas(self) -> pd.DataFrame:
        """One row per reply (ns, nullable Int64; ``<NA>`` = not in that capture / no seq)."""
        import pandas as pd

        data: dict[str, Any] = {}
        for name in ("seq", "round", "t_BO", "t_BD"):
            arr = getattr(self, name)
            data[name] = pd.array(np.where(arr == UNK, 0, arr), dtype="Int64")
            data[name][arr == UNK] = pd.NA
        data["stale"] = self.stale
        data["lost"] = self.lost if self.lost.size == self.seq.size else np.zeros(self.seq.size, dtype=bool)
        return pd.DataFrame(data)


@dataclass
class Timeline:
    """The per-round timeline (arrays indexed by ``round - first_round``)."""

    cols: dict[str, npt.NDArray[Any]]
    replies: Replies
    counts: dict[str, int | None]
    notes: list[str] = field(default_factory=list)
    layout: Layout = field(default_factory=lambda: Layout(has_seq=True, consumed="seq"))

    @property
    def n_rounds(self) -> int:
        return int(self.cols["round"].size)

    def to_pandas(self) -> pd.DataFrame:
        """One row per plant round, the columns of :data:`hiltime.schema.MEASURED_COLUMNS` in order
        (ns as nullable Int64 with ``<NA>`` = unknown; ``fate`` categorical over ``FATES``)."""
        import pandas as pd

        data: dict[str, Any] = {}
        for name in MEASURED_COLUMNS:
            arr = self.cols[name]
            if COLUMNS[name].dtype == "int64" and name != "round":
                data[name] = pd.array(np.where(arr == UNK, 0, arr), dtype="Int64")
                data[name][arr == UNK] = pd.NA
            elif COLUMNS[name].dtype == "category":
                data[name] = pd.Categorical(arr, categories=list(FATES))
            else:
                data[name] = arr
        return pd.DataFrame(data)


def _first_index_by_key(keys: I64, ts: I64, base: int, n: int) -> I64:
    """For each key in 0..n-1 (keys - base), the index of its earliest row; -1 where absent."""
    out = np.full(n, -1, dtype=np.int64)
    k = keys - base
    m = (k >= 0) & (k < n)
    idx = np.flatnonzero(m)
    if idx.size == 0:
        return out
    order = idx[np.lexsort((ts[idx], k[idx]))]
    kk = k[order]
    first = np.ones(order.size, dtype=bool)
    first[1:] = kk[1:] != kk[:-1]
    out[kk[first]] = order[first]
    return out


def _take(values: I64, index: I64) -> I64:
    out = np.full(index.size, UNK, dtype=np.int64)
    ok = index >= 0
    out[ok] = values[index[ok]]
    return out


def align_epoch(dst: Direction, ref: Direction, bits: int | None) -> None:
    """Shift ``dst`` rounds by whole counter periods to the epoch of ``ref`` (in place)."""
    if bits is None or dst.empty or ref.empty:
        return
    a = dst.round[dst.round >= 0]
    b = ref.round[ref.round >= 0]
    if a.size == 0 or b.size == 0:
        return
    mod = 1 << bits
    k = int(np.rint((np.median(b) - np.median(a)) / mod))
    if k:
        dst.round = np.where(dst.round >= 0, dst.round + k * mod, dst.round)


def check_counters(d: Direction, source: str, field_desc: str) -> None:
    """Raise when a direction's round counter is not a counter (wrong payload layout)."""
    r = d.round[d.round >= 0]
    if r.size < 8:
        return
    steps = np.diff(r)
    good = np.isin(steps, (0, 1)).mean()
    if good < 0.5:
        med = int(np.median(np.abs(steps)))
        raise AnalysisError(
            f"{source}: the round counter makes no sense ({field_desc}): consecutive datagrams "
            f"differ by a median of {med}, not by 1; check the rig profile's payload layout"
        )


def join_replies(bo: Direction, bd: Direction, to_ref: ClockMap | None, ts_ns: int) -> Replies:
    """Join controller-out and plant-in replies: by ``seq`` when replies carry it, else by
    round and time (each plant-in reply to the latest controller-out reply with the same round
    sent before it)."""
    has_seq = (not bo.empty and bo.seq is not None) or (not bd.empty and bd.seq is not None)
    if has_seq:
        s_bo = bo.seq if bo.seq is not None else np.empty(0, np.int64)
        s_bd = bd.seq if bd.seq is not None else np.empty(0, np.int64)
        keys = intsets.union(s_bo[s_bo >= 0], s_bd[s_bd >= 0]).astype(np.int64)
        n = keys.size
        t_bo = np.full(n, UNK, np.int64)
        t_bd = np.full(n, UNK, np.int64)
        rnd = np.full(n, UNK, np.int64)
        if s_bo.size:
            m = s_bo >= 0
            pos = np.searchsorted(keys, s_bo[m])
            # first occurrence wins (duplicates were removed already)
            t_bo[pos[::-1]] = bo.ts_ns[m][::-1]
            rnd[pos[::-1]] = bo.round[m][::-1]
        if s_bd.size:
            m = s_bd >= 0
            pos = np.searchsorted(keys, s_bd[m])
            t_bd[pos[::-1]] = bd.ts_ns[m][::-1]
            fill = rnd[pos[::-1]] == UNK
            rnd[pos[::-1][fill]] = bd.round[m][::-1][fill]
        seq = keys
    else:
        seq, rnd, t_bo, t_bd = _join_by_time(bo, bd, to_ref, ts_ns)
    stale = np.zeros(seq.size, dtype=bool)
    if seq.size:
        stale[0] = rnd[0] < 0
        prev = rnd[:-1]
        cur = rnd[1:]
        # a reply's round is always read from its payload (-1 = none yet), never unknown:
        # two "none yet" replies in a row are two empty reads
        stale[1:] = (cur == prev) | (cur < 0)
        if has_seq:
            # a gap in seq hides replies: only consecutive seqs tell an empty read for sure
            consecutive = np.diff(seq) == 1
            stale[1:] &= consecutive | (cur < 0)
    return Replies(seq=seq, round=rnd, t_BO=t_bo, t_BD=t_bd, stale=stale)


def _join_by_time(bo: Direction, bd: Direction, to_ref: ClockMap | None, ts_ns: int) -> tuple[I64, I64, I64, I64]:
    if bo.empty or bd.empty or to_ref is None:
        src = bo if not bo.empty else bd
        n = len(src)
        t_bo = src.ts_ns.copy() if src is bo else np.full(n, UNK, np.int64)
        t_bd = src.ts_ns.copy() if src is bd else np.full(n, UNK, np.int64)
        return np.full(n, UNK, np.int64), src.round.copy(), t_bo, t_bd
    sent_ref = np.asarray(to_ref(bo.ts_ns), dtype=np.int64)
    # per round, in order, latest send first (see timeline.match): stale replies carry the
    # same round, so a lost one is told from a delivered one by the count, not by time alone
    partner = match_by_round(bo.round, sent_ref, bd.round, bd.ts_ns, 4 * ts_ns)
    ok = partner >= 0
    jj = partner[ok]
    ii = np.flatnonzero(ok)
    t_bd = np.full(len(bo), UNK, np.int64)
    t_bd[jj] = bd.ts_ns[ii]
    matched_bd = np.zeros(len(bd), dtype=bool)
    matched_bd[ii] = True
    # plant-in replies with no controller-out partner (controller capture ended / started later)
    extra = np.flatnonzero(~matched_bd)
    n_extra = extra.size
    seq = np.full(len(bo) + n_extra, UNK, np.int64)
    rnd = np.concatenate([bo.round, bd.round[extra]])
    t_bo = np.concatenate([bo.ts_ns, np.full(n_extra, UNK, np.int64)])
    t_bd_all = np.concatenate([t_bd, bd.ts_ns[extra]])
    # order by best-known time in the reference clock
    key = np.where(t_bo >= 0, np.concatenate([sent_ref, np.zeros(n_extra, np.int64)]), t_bd_all)
    order = np.argsort(key, kind="stable")
    return seq[order], rnd[order], t_bo[order], t_bd_all[order]


def build_timeline(
    po: Direction,
    bd: Direction,
    pd_: Direction,
    bo: Direction,
    *,
    sample_time_ns: int,
    to_ref: ClockMap | None,
    coverage_plant: tuple[int, int] | None,
    coverage_controller_ref: tuple[int, int] | None,
    exec_at_bo: tuple[I64, I64] | None = None,
    consumed: str | None = None,
    has_seq: bool | None = None,
) -> Timeline:
    """Assemble the per-round table from the four selected directions.

    ``to_ref`` maps controller-clock ns to plant-clock ns (from the clock fit);
    ``coverage_*`` are the time spans (plant clock) during which each host was
    capturing, so that a missing packet is told apart from one sent while the
    other side was not listening.  ``consumed`` says what the plant's ``consumed``
    field holds: ``"seq"`` (the applied reply's seq), ``"round"`` (the round the applied
    reply carried: replies without seq) or None (no such field); ``has_seq``: the
    replies carry ``seq`` (default: whether the selected replies have it).
    """
    if has_seq is None:
        has_seq = bo.seq is not None or bd.seq is not None
    lay = Layout(has_seq=bool(has_seq), consumed=consumed)
    notes: list[str] = list(lay.notes(matched=not bo.empty and not bd.empty))
    have = [d.round[d.round >= 0] for d in (po, pd_) if not d.empty]
    if not have or all(h.size == 0 for h in have):
        raise AnalysisError("no plant-to-controller datagram carries a round counter")
    r0 = int(min(int(h.min()) for h in have if h.size))
    r1 = int(max(int(h.max()) for h in have if h.size))
    n = r1 - r0 + 1
    rounds = np.arange(r0, r1 + 1, dtype=np.int64)

    ipo = _first_index_by_key(po.round, po.ts_ns, r0, n) if not po.empty else np.full(n, -1, np.int64)
    ipd = _first_index_by_key(pd_.round, pd_.ts_ns, r0, n) if not pd_.empty else np.full(n, -1, np.int64)
    t_PO = _take(po.ts_ns, ipo) if not po.empty else np.full(n, UNK, np.int64)
    t_PD = _take(pd_.ts_ns, ipd) if not pd_.empty else np.full(n, UNK, np.int64)

    rep = join_replies(bo, bd, to_ref, sample_time_ns)
    # first reply carrying each round, by reply order
    valid_rep = rep.round >= 0
    rep_order = np.arange(len(rep), dtype=np.int64)
    ifirst = _first_index_by_key(np.where(valid_rep, rep.round, -(10**18)), rep_order, r0, n)
    t_BO = _take(rep.t_BO, ifirst)
    t_BD = _take(rep.t_BD, ifirst)
    reply_seq = _take(rep.seq, ifirst)

    # T_e of the first reply's step
    T_e = np.full(n, UNK, np.int64)
    if exec_at_bo is not None and exec_at_bo[0].size:
        bo_ts, te = exec_at_bo  # reply send times (controller clock, sorted) -> T_e of that step
        known = t_BO >= 0
        pos = np.clip(np.searchsorted(bo_ts, t_BO[known]), 0, bo_ts.size - 1)
        hit = bo_ts[pos] == t_BO[known]
        vals = np.where(hit, te[pos], UNK)
        T_e[known] = vals

    # --- drift-corrected controller interval, delivery time, queuing delay
    dt_P = np.where((t_BD >= 0) & (t_PO >= 0), t_BD - t_PO, UNK)
    dt_B = np.where((t_BO >= 0) & (t_PD >= 0), t_BO - t_PD, UNK)
    dt_B_corr = np.full(n, UNK, np.int64)
    d_fwd = np.full(n, UNK, np.int64)
    d_rev = np.full(n, UNK, np.int64)
    if to_ref is not None:
        okb = dt_B != UNK
        if okb.any():
            dt_B_corr[okb] = to_ref(t_BO[okb]) - to_ref(t_PD[okb])
        okf = (t_PD >= 0) & (t_PO >= 0)
        if okf.any():
            d_fwd[okf] = to_ref(t_PD[okf]) - t_PO[okf]
        okr = (t_BO >= 0) & (t_BD >= 0)
        if okr.any():
            d_rev[okr] = t_BD[okr] - to_ref(t_BO[okr])
    else:
        dt_B_corr = dt_B.copy()
    T_d = np.where((dt_P != UNK) & (dt_B_corr != UNK), dt_P - dt_B_corr, UNK)
    te_known = T_e != UNK
    D_q1 = np.where(T_d != UNK, dt_P - T_d - np.where(te_known, T_e, 0), UNK)

    # --- the plant side: what it applied at each tick (needs consumed + seq)
    t_apply = np.full(n, UNK, np.int64)
    plant_empty = np.zeros(n, dtype=bool)
    plant_applied_seq = np.full(n, UNK, np.int64)
    plant_side_known = consumed is not None and po.consumed is not None and (consumed == "round" or (rep.seq >= 0).any())
    applied_mask = np.zeros(n, dtype=bool)
    plant_drops: int | None = None
    plant_empty_reads: int | None = None
    if plant_side_known and consumed == "round" and po.consumed is not None:
        # consumed = the round the applied reply carried: its first tick applies the round
        cons = _take(po.consumed, ipo)
        plant_applied_seq = cons
        ticks = np.flatnonzero((ipo >= 0) & (cons >= 0))
        first_apply = _first_index_by_key(cons[ticks], ticks.astype(np.int64), r0, n)
        has = first_apply >= 0
        t_apply[has] = t_PO[ticks[first_apply[has]]]
        applied_mask = has & (t_apply >= 0)
        # a held round is an empty read or a stale reply applied: plant drops and empty reads unknown
    elif plant_side_known and po.consumed is not None:
        cons = _take(po.consumed, ipo)  # consumed seq at plant tick r (-1 none/unknown)
        plant_applied_seq = cons
        # plant empty read: the tick applied nothing new (value held, or none after a first)
        seen_tick = ipo >= 0
        prev = np.concatenate([[UNK], cons[:-1]])
        prev_seen = np.concatenate([[False], seen_tick[:-1]])
        held = (cons == prev) & (cons >= 0) & prev_seen  # the last value, held: nothing new in the buffer
        plant_empty = seen_tick & ((cons < 0) | held)  # none yet = nothing ever arrived
        plant_empty_reads = int(plant_empty.sum())
        # map applied seq -> round used by that reply
        s_sorted = rep.seq
        pos = np.searchsorted(s_sorted, np.where(cons >= 0, cons, 0))
        pos = np.clip(pos, 0, max(len(rep) - 1, 0))
        hit = (cons >= 0) & (len(rep) > 0) & (s_sorted[pos] == cons) if len(rep) else np.zeros(n, bool)
        app_round = np.where(hit, rep.round[pos], UNK)
        fresh = hit & ~plant_empty & (app_round >= 0)
        # first tick applying each round
        ticks = np.flatnonzero(fresh)
        ar = app_round[ticks]
        first_apply = _first_index_by_key(ar, ticks.astype(np.int64), r0, n)
        has = first_apply >= 0
        k_idx = ticks[first_apply[has]]
        t_apply[has] = t_PO[k_idx]
        applied_mask = has & (t_apply >= 0)
        # plant buffer drops: replies that reached the plant and were never applied, before the last applied
        applied_seqs = intsets.unique(cons[cons >= 0])
        if applied_seqs.size:
            last_applied = int(applied_seqs.max())
            reached = (rep.t_BD >= 0) & (rep.seq >= 0) & (rep.seq < last_applied)
            plant_drops = int((reached & ~np.isin(rep.seq, applied_seqs)).sum())
        else:
            plant_drops = 0
    T_r = np.where((t_apply >= 0) & (t_PO >= 0), t_apply - t_PO, UNK)
    D_q2 = np.where((T_r != UNK) & (dt_P != UNK), T_r - dt_P, UNK)

    # --- fates and counts
    used = np.zeros(n, dtype=bool)
    rr = rep.round[valid_rep] - r0
    rr = rr[(rr >= 0) & (rr < n)]
    used[rr] = True
    last_used = int(rep.round[valid_rep].max()) - r0 if valid_rep.any() else -1

    def covered_ctrl(t_ref: I64) -> B:
        if coverage_controller_ref is None:
            return np.zeros(t_ref.size, dtype=bool)
        a, b = coverage_controller_ref
        return (t_ref >= a) & (t_ref <= b - 2 * sample_time_ns)

    def covered_plant(t_ref: I64) -> B:
        if coverage_plant is None:
            return np.zeros(t_ref.size, dtype=bool)
        a, b = coverage_plant
        return (t_ref >= a) & (t_ref <= b - 4 * sample_time_ns)

    fate = np.full(n, "unknown", dtype=object)
    at_ctrl = t_PD >= 0
    sent_known = t_PO >= 0
    # forward
    lost_fwd = sent_known & ~at_ctrl & ~used & covered_ctrl(t_PO)
    fate[lost_fwd] = "lost_fwd"
    outside = sent_known & ~at_ctrl & ~used & ~covered_ctrl(t_PO)
    fate[outside] = "outside_capture" if coverage_controller_ref is not None else "unknown"
    # at the controller but never used
    idx = np.arange(n)
    never_used = at_ctrl & ~used
    fate[never_used & (idx < last_used)] = "dropped_controller"
    fate[never_used & (idx >= last_used)] = "in_flight"
    if pd_.empty:  # no controller capture: a round never used may be lost or dropped
        fate[sent_known & ~used] = "unknown"
    # used: follow its first reply
    first_bd = t_BD >= 0
    first_bo = t_BO >= 0
    fate[used & first_bd] = "delivered"
    t_bo_ref = np.full(n, UNK, np.int64)
    if to_ref is not None and first_bo.any():
        t_bo_ref[first_bo] = to_ref(t_BO[first_bo])
    cov_p = covered_plant(np.where(first_bo, t_bo_ref, np.where(t_PO >= 0, t_PO, 0)))
    fate[used & ~first_bd & first_bo & cov_p] = "lost_rev"
    fate[used & ~first_bd & first_bo & ~cov_p] = "in_flight" if coverage_plant is not None else "unknown"
    if plant_side_known:
        last_applied_round = int(np.flatnonzero(applied_mask).max()) if applied_mask.any() else -1
        delivered_not_applied = used & first_bd & ~applied_mask
        fate[delivered_not_applied & (idx < last_applied_round)] = "dropped_plant"
        fate[delivered_not_applied & (idx >= last_applied_round)] = "in_flight"
        fate[applied_mask] = "applied"

    controller_empty = np.zeros(n, dtype=bool)
    if len(rep):
        # a stale reply just before the first reply carrying r: the controller read empty
        has_first = ifirst > 0
        controller_empty[has_first] = rep.stale[ifirst[has_first] - 1]

    ctrl_known = not bo.empty or not bd.empty
    rev_complete = not bo.empty  # counts from the controller's own capture see every reply
    counts: dict[str, int | None] = {
        "wire_loss_fwd": int(lost_fwd.sum()) if (not po.empty and not pd_.empty) else None,
        "wire_loss_rev": _rev_loss(rep, covered_plant, to_ref) if (not bo.empty and not bd.empty) else None,
        "controller_buffer_drops": int((fate == "dropped_controller").sum()) if (ctrl_known and not pd_.empty) else None,
        "plant_buffer_drops": plant_drops,
        "controller_empty_reads": int(rep.stale.sum()) if (rev_complete or (bd.seq is not None and ctrl_known)) else None,
        "plant_empty_reads": plant_empty_reads,
    }
    if not rev_complete and ctrl_known and counts["controller_empty_reads"] is not None:
        notes.append("controller capture missing: controller empty reads counted from the replies that reached the plant")

    cols: dict[str, npt.NDArray[Any]] = {
        "round": rounds,
        "t_PO": t_PO,
        "t_PD": t_PD,
        "t_BO": t_BO,
        "t_BD": t_BD,
        "t_apply": t_apply,
        "reply_seq": reply_seq,
        "dt_P": dt_P,
        "dt_B": dt_B,
        "dt_B_corr": dt_B_corr,
        "d_fwd": d_fwd,
        "d_rev": d_rev,
        "T_d": T_d,
        "D_q1": D_q1,
        "D_q2": D_q2,
        "T_r": T_r,
        "T_e": T_e,
        "consumed": plant_applied_seq,
        "fate": fate.astype(str),
        "controller_empty": controller_empty,
        "plant_empty": plant_empty,
        "stale": controller_empty,
    }
    return Timeline(cols=cols, replies=rep, counts=counts, notes=notes, layout=lay)


def _rev_loss(rep: Replies, covered_plant: Callable[[I64], B], to_ref: ClockMap | None) -> int | None:
    """``wire_loss_rev``; marks the replies counted in ``rep.lost``.  None without a clock fit
    (a send time cannot be placed in the plant capture's span)."""
    sent = rep.t_BO >= 0
    rep.lost = np.zeros(len(rep), dtype=bool)
    if to_ref is None:
        return None
    if not sent.any():
        return 0
    t_ref = np.full(len(rep), UNK, np.int64)
    t_ref[sent] = to_ref(rep.t_BO[sent])
    rep.lost = sent & (rep.t_BD < 0) & covered_plant(t_ref)
    return int(rep.lost.sum())


__all__ = ["Replies", "Timeline", "align_epoch", "build_timeline", "check_counters", "join_replies", "wrap_bits"]
