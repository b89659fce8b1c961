"""The stages of :func:`hiltime.timeline.rounds.build_timeline`, one function each.

1. :func:`round_span` — the rounds the plant's datagrams cover;
2. :func:`forward` — each round's first send (``t_PO``) and arrival (``t_PD``);
3. :func:`first_replies` — the first reply carrying each round (``t_BO``, ``t_BD``, ``reply_seq``);
4. :func:`exec_times` — the scope's execution time of that reply's step (``T_e``);
5. :func:`intervals` — Δt_P, Δt_B (drift-corrected), the one-way delays, T_d and D_q1 (eq. 3.5, 4.2);
6. :func:`plant_side` — what the plant applied at each tick (``t_apply``, its drops and empty reads);
7. :func:`fates` — what became of each round (:data:`hiltime.schema.FATES`);
8. :func:`counts` — losses, drops and empty reads, None where the captures cannot tell.

Every array is indexed by ``round - r0`` and holds -1 where unknown (:mod:`hiltime.schema`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from .. import intsets
from ..errors import AnalysisError
from ..schema import FATES, UNKNOWN_INT
from .select import Direction

if TYPE_CHECKING:  # the type only: rounds.py builds the timeline from these stages
    from .rounds import Replies

I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]
UNK = np.int64(UNKNOWN_INT)
ClockMap = Callable[[I64], I64]


def first_index_by_key(keys: I64, ts: I64, base: int, n: int) -> I64:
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


def take(values: I64, index: I64) -> I64:
    """``values[index]``, -1 where ``index`` is -1."""
    out = np.full(index.size, UNK, dtype=np.int64)
    ok = index >= 0
    out[ok] = values[index[ok]]
    return out


@dataclass(frozen=True)
class Coverage:
    """When each host was capturing (plant clock), to tell a lost packet from one unseen."""

    plant: tuple[int, int] | None
    controller_ref: tuple[int, int] | None
    sample_time_ns: int

    def controller(self, t_ref: I64) -> B:
        """Sent early enough that the controller's capture would show its arrival."""
        if self.controller_ref is None:
            return np.zeros(t_ref.size, dtype=bool)
        a, b = self.controller_ref
        return (t_ref >= a) & (t_ref <= b - 2 * self.sample_time_ns)

    def at_plant(self, t_ref: I64) -> B:
        """Sent early enough that the plant's capture would show its arrival."""
        if self.plant is None:
            return np.zeros(t_ref.size, dtype=bool)
        a, b = self.plant
        return (t_ref >= a) & (t_ref <= b - 4 * self.sample_time_ns)


def round_span(po: Direction, pd_: Direction) -> tuple[int, int]:
    """``(r0, n)``: the first round and the number of rounds the plant's datagrams cover."""
    have = [d.round[d.round >= 0] for d in (po, pd_) if not d.empty]
    if not have or all(h.size == 0 for h in have):
        raise AnalysisError("no plant-to-controller datagram carries a round counter")
    r0 = int(min(int(h.min()) for h in have if h.size))
    r1 = int(max(int(h.max()) for h in have if h.size))
    return r0, r1 - r0 + 1


def forward(po: Direction, pd_: Direction, r0: int, n: int) -> tuple[I64, I64, I64]:
    """``(ipo, t_PO, t_PD)``: per round, the index of its first plant send, and the times of its
    first send and first arrival at the controller."""
    ipo = first_index_by_key(po.round, po.ts_ns, r0, n) if not po.empty else np.full(n, -1, np.int64)
    ipd = first_index_by_key(pd_.round, pd_.ts_ns, r0, n) if not pd_.empty else np.full(n, -1, np.int64)
    t_PO = take(po.ts_ns, ipo) if not po.empty else np.full(n, UNK, np.int64)
    t_PD = take(pd_.ts_ns, ipd) if not pd_.empty else np.full(n, UNK, np.int64)
    return ipo, t_PO, t_PD


def first_replies(rep: Replies, r0: int, n: int) -> tuple[I64, I64, I64, I64]:
    """``(ifirst, t_BO, t_BD, reply_seq)`` of the first reply carrying each round, by reply order."""
    valid = rep.round >= 0
    order = np.arange(len(rep), dtype=np.int64)
    ifirst = first_index_by_key(np.where(valid, rep.round, -(10**18)), order, r0, n)
    return ifirst, take(rep.t_BO, ifirst), take(rep.t_BD, ifirst), take(rep.seq, ifirst)


def exec_times(exec_at_bo: tuple[I64, I64] | None, t_BO: I64) -> I64:
    """``T_e`` of the step that sent each round's first reply: ``exec_at_bo`` maps reply send
    times (controller clock, sorted) to the scope's execution time of that step."""
    T_e = np.full(t_BO.size, UNK, np.int64)
    if exec_at_bo is not None and exec_at_bo[0].size:
        bo_ts, te = exec_at_bo
        known = t_BO >= 0
        pos = np.clip(np.searchsorted(bo_ts, t_BO[known]), 0, bo_ts.size - 1)
        hit = bo_ts[pos] == t_BO[known]
        T_e[known] = np.where(hit, te[pos], UNK)
    return T_e


def intervals(t_PO: I64, t_PD: I64, t_BO: I64, t_BD: I64, T_e: I64, to_ref: ClockMap | None) -> dict[str, I64]:
    """``dt_P``, ``dt_B``, ``dt_B_corr`` (drift-corrected), ``d_fwd``, ``d_rev``, ``T_d`` (eq. 3.5)
    and ``D_q1`` (eq. 4.2); without a clock fit the one-way delays are unknown."""
    n = t_PO.size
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
    D_q1 = np.where(T_d != UNK, dt_P - T_d - np.where(T_e != UNK, T_e, 0), UNK)
    return {"dt_P": dt_P, "dt_B": dt_B, "dt_B_corr": dt_B_corr, "d_fwd": d_fwd, "d_rev": d_rev, "T_d": T_d, "D_q1": D_q1}


@dataclass
class PlantSide:
    """What the plant applied at each tick (from its ``consumed`` field)."""

    known: bool  # the profile and the captures tell what each tick applied
    t_apply: I64  # send of the round whose tick first applies a reply carrying r
    applied: B
    consumed: I64  # what tick r applied (seq or round, as the profile says)
    plant_empty: B
    drops: int | None
    empty_reads: int | None


def plant_side(po: Direction, ipo: I64, t_PO: I64, rep: Replies, consumed: str | None, r0: int) -> PlantSide:
    """The plant side: ``consumed = "round"`` (the round the applied reply carried: its first tick
    applies the round; drops and empty reads unknown), ``"seq"`` (the applied reply's seq: mapped
    to its round through the replies) or None (nothing known)."""
    n = t_PO.size
    out = PlantSide(known=False, t_apply=np.full(n, UNK, np.int64), applied=np.zeros(n, dtype=bool),
                    consumed=np.full(n, UNK, np.int64), plant_empty=np.zeros(n, dtype=bool), drops=None,
                    empty_reads=None)
    if consumed is None or po.consumed is None or not (consumed == "round" or (rep.seq >= 0).any()):
        return out
    out.known = True
    cons = take(po.consumed, ipo)  # consumed at plant tick r (-1 none/unknown)
    out.consumed = cons
    if consumed == "round":
        ticks = np.flatnonzero((ipo >= 0) & (cons >= 0))
        first_apply = first_index_by_key(cons[ticks], ticks.astype(np.int64), r0, n)
    else:
        # plant empty read: the tick applied nothing new (value held, or none after a first)
        seen_tick = ipo >= 0
        prev = np.concatenate([[UNK], cons[:-1]])
        prev_seen = np.concatenate([[False], seen_tick[:-1]])
        held = (cons == prev) & (cons >= 0) & prev_seen  # the last value, held: nothing new in the buffer
        out.plant_empty = seen_tick & ((cons < 0) | held)  # none yet = nothing ever arrived
        out.empty_reads = int(out.plant_empty.sum())
        # applied seq -> the round that reply carried
        pos = np.clip(np.searchsorted(rep.seq, np.where(cons >= 0, cons, 0)), 0, max(len(rep) - 1, 0))
        hit = (cons >= 0) & (rep.seq[pos] == cons) if len(rep) else np.zeros(n, bool)
        app_round = np.where(hit, rep.round[pos], UNK)
        ticks = np.flatnonzero(hit & ~out.plant_empty & (app_round >= 0))
        first_apply = first_index_by_key(app_round[ticks], ticks.astype(np.int64), r0, n)
        # plant buffer drops: replies that reached the plant, never applied, before the last applied
        applied_seqs = intsets.unique(cons[cons >= 0])
        out.drops = 0
        if applied_seqs.size:
            reached = (rep.t_BD >= 0) & (rep.seq >= 0) & (rep.seq < int(applied_seqs.max()))
            out.drops = int((reached & ~np.isin(rep.seq, applied_seqs)).sum())
    has = first_apply >= 0
    out.t_apply[has] = t_PO[ticks[first_apply[has]]]
    out.applied = has & (out.t_apply >= 0)
    return out


def fates(t_PO: I64, t_PD: I64, t_BO: I64, t_BD: I64, rep: Replies, r0: int, plant: PlantSide, cov: Coverage,
          to_ref: ClockMap | None, controller_captured: bool) -> tuple[npt.NDArray[np.str_], B]:
    """``(fate, lost_fwd)``: each round's fate, and the rounds lost on the wire plant -> controller."""
    n = t_PO.size
    valid = rep.round >= 0
    used = np.zeros(n, dtype=bool)
    rr = rep.round[valid] - r0
    used[rr[(rr >= 0) & (rr < n)]] = True
    last_used = int(rep.round[valid].max()) - r0 if valid.any() else -1

    fate = np.full(n, _FATE["unknown"], dtype=np.int8)  # codes: names at the end (an object array is slow)
    at_ctrl = t_PD >= 0
    sent_known = t_PO >= 0
    # forward
    lost_fwd = sent_known & ~at_ctrl & ~used & cov.controller(t_PO)
    fate[lost_fwd] = _FATE["lost_fwd"]
    outside = sent_known & ~at_ctrl & ~used & ~cov.controller(t_PO)
    fate[outside] = _FATE["outside_capture"] if cov.controller_ref is not None else _FATE["unknown"]
    # at the controller but never used
    idx = np.arange(n)
    never_used = at_ctrl & ~used
    fate[never_used & (idx < last_used)] = _FATE["dropped_controller"]
    fate[never_used & (idx >= last_used)] = _FATE["in_flight"]
    if not controller_captured:  # a round never used may be lost or dropped
        fate[sent_known & ~used] = _FATE["unknown"]
    # used: follow its first reply
    first_bd = t_BD >= 0
    first_bo = t_BO >= 0
    fate[used & first_bd] = _FATE["delivered"]
    t_bo_ref = np.full(n, UNK, np.int64)
    if to_ref is not None and first_bo.any():
        t_bo_ref[first_bo] = to_ref(t_BO[first_bo])
    cov_p = cov.at_plant(np.where(first_bo, t_bo_ref, np.where(t_PO >= 0, t_PO, 0)))
    fate[used & ~first_bd & first_bo & cov_p] = _FATE["lost_rev"]
    fate[used & ~first_bd & first_bo & ~cov_p] = _FATE["in_flight"] if cov.plant is not None else _FATE["unknown"]
    if plant.known:
        last_applied_round = int(np.flatnonzero(plant.applied).max()) if plant.applied.any() else -1
        delivered_not_applied = used & first_bd & ~plant.applied
        fate[delivered_not_applied & (idx < last_applied_round)] = _FATE["dropped_plant"]
        fate[delivered_not_applied & (idx >= last_applied_round)] = _FATE["in_flight"]
        fate[plant.applied] = _FATE["applied"]
    return _fate_names(fate), lost_fwd


def unsure_at_end(fate: npt.NDArray[np.str_], t_PO: I64, t_PD: I64, t_BO: I64, t_BD: I64, rep: Replies) -> str | None:
    """A note on the rounds left ``in_flight`` that the buffer-drop counts may be missing.

    A round that reached a host before that host's last send and was never used was
    either dropped at the full buffer or still queued when the run ended: the captures
    cannot tell (a stall between the last pop and the last send makes both look alike),
    so :func:`fates` leaves it in flight and the drop count does not include it.
    """
    left = fate == "in_flight"
    sends = rep.t_BO[rep.t_BO >= 0]
    at_ctrl = left & (t_PD >= 0) & (t_BO < 0) & (t_BD < 0)
    ctrl = int((at_ctrl & (t_PD < sends.max())).sum()) if sends.size else 0
    plant_sends = t_PO[t_PO >= 0]
    plant = int((left & (t_BD >= 0) & (t_BD < plant_sends.max())).sum()) if plant_sends.size else 0
    parts = [f"{k} round(s) reached the {host} before its last send and were never used"
             for k, host in ((ctrl, "controller"), (plant, "plant")) if k]
    if not parts:
        return None
    counts = " and ".join(c for k, c in ((ctrl, "controller_buffer_drops"), (plant, "plant_buffer_drops")) if k)
    return (f"at the end of the captures {' and '.join(parts)}: each was dropped at a full buffer or still queued, "
            f"which the captures cannot tell, so they are left in flight and {counts} may be low by as many")


#: fate -> its code in :func:`fates` (the index in :data:`hiltime.schema.FATES`)
_FATE = {f: np.int8(i) for i, f in enumerate(FATES)}


def _fate_names(codes: npt.NDArray[np.int8]) -> npt.NDArray[np.str_]:
    """The fates of ``codes`` as strings, as wide as the longest one present (as ``astype(str)`` had it)."""
    present = np.flatnonzero(np.bincount(codes, minlength=len(FATES)))
    width = max((len(FATES[i]) for i in present), default=1)
    return np.array(FATES, dtype=f"<U{width}")[codes]


def controller_empty(rep: Replies, ifirst: I64) -> B:
    """The reply just before the first reply carrying r was stale: the controller read empty."""
    out = np.zeros(ifirst.size, dtype=bool)
    if len(rep):
        has_first = ifirst > 0
        out[has_first] = rep.stale[ifirst[has_first] - 1]
    return out


def counts(po: Direction, bd: Direction, pd_: Direction, bo: Direction, rep: Replies, fate: npt.NDArray[np.str_],
           lost_fwd: B, plant: PlantSide, cov: Coverage, to_ref: ClockMap | None) -> dict[str, int | None]:
    """Losses, drops and empty reads; None where the captures given cannot tell."""
    ctrl_known = not bo.empty or not bd.empty
    rev_complete = not bo.empty  # counts from the controller's own capture see every reply
    return {
        "wire_loss_fwd": int(lost_fwd.sum()) if (not po.empty and not pd_.empty) else None,
        "wire_loss_rev": rev_loss(rep, cov, to_ref) if (not bo.empty and not bd.empty) else None,
        "controller_buffer_drops": int((fate == "dropped_controller").sum()) if (ctrl_known and not pd_.empty) else None,
        "plant_buffer_drops": plant.drops,
        "controller_empty_reads": int(rep.stale.sum()) if (rev_complete or (bd.seq is not None and ctrl_known)) else None,
        "plant_empty_reads": plant.empty_reads,
    }


def rev_loss(rep: Replies, cov: Coverage, to_ref: ClockMap | None) -> int | None:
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
    rep.lost = sent & (rep.t_BD < 0) & cov.at_plant(t_ref)
    return int(rep.lost.sum())
