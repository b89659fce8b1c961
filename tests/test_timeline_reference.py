"""``build_timeline`` against a second implementation: one round (and one reply) at a time, in
plain Python loops, from the documented definitions (the module docstrings of
:mod:`hiltime.timeline.rounds`, :mod:`~hiltime.timeline.stages` and
:mod:`~hiltime.timeline.match`), on small random rigs that lose, drop, hold and repeat packets,
with captures that start late or stop early, replies with and without ``seq``, and each of the
plant's ``consumed`` layouts.  Every column, every reply, every count and the end-of-capture
note must agree exactly."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.errors import AnalysisError
from hiltime.schema import FATES, MEASURED_COLUMNS
from hiltime.timeline.rounds import (
    Replies,
    Timeline,
    align_epoch,
    build_timeline,
    check_counters,
    join_replies,
)
from hiltime.timeline.select import Direction

I64 = npt.NDArray[np.int64]
U = -1  # unknown
TS = 5_000_000  # the plant's sample time (ns)
OFF = 3_000_000_123  # controller clock = plant clock + OFF + 150 ppm of the time since T0
T0 = 1_700_000_000_000_000_000


def to_ctrl(t: int) -> int:
    return t + OFF + (t - T0) * 150 // 1_000_000


def to_ref(t: I64) -> I64:
    """The clock map the analyzer would have fitted (controller ns -> plant ns)."""
    t = np.asarray(t, dtype=np.int64)
    return t - OFF - (t - OFF - T0) * 150 // 1_000_150


@dataclass
class Rig:
    po: Direction
    bd: Direction
    pd_: Direction
    bo: Direction
    cov_plant: tuple[int, int] | None
    cov_ctrl_ref: tuple[int, int] | None
    exec_at_bo: tuple[I64, I64] | None
    consumed: str | None
    has_seq: bool
    clock: Callable[[I64], I64] = to_ref  # controller ns -> plant ns


def at_epoch(rig: Rig) -> Rig:
    """The same rig with each clock's first record at 0 ns and the first round 0: a capture of the
    Unix epoch, where 0 is a time and a round like any other (only -1 is unknown)."""
    p = min(int(d.ts_ns.min()) for d in (rig.po, rig.bd) if len(d))
    c = min(int(d.ts_ns.min()) for d in (rig.pd_, rig.bo) if len(d))
    r = min(int(d.round[d.round >= 0].min()) for d in (rig.po, rig.pd_) if (d.round >= 0).any())

    def shift(d: Direction, dt: int, rounds_consumed: bool) -> Direction:
        cons = d.consumed
        if cons is not None and rounds_consumed:
            cons = np.where(cons >= 0, cons - r, cons)
        return Direction(d.name, d.ts_ns - dt, np.where(d.round >= 0, d.round - r, d.round), d.seq, cons)

    def clock(t: I64) -> I64:
        return rig.clock(np.asarray(t, dtype=np.int64) + c) - p

    ex = None if rig.exec_at_bo is None else (rig.exec_at_bo[0] - c, rig.exec_at_bo[1])
    return replace(rig, po=shift(rig.po, p, rig.consumed == "round"), bd=shift(rig.bd, p, False),
                   pd_=shift(rig.pd_, c, False), bo=shift(rig.bo, c, False),
                   cov_plant=None if rig.cov_plant is None else (rig.cov_plant[0] - p, rig.cov_plant[1] - p),
                   cov_ctrl_ref=None if rig.cov_ctrl_ref is None else (rig.cov_ctrl_ref[0] - p, rig.cov_ctrl_ref[1] - p),
                   exec_at_bo=ex, clock=clock)


def _dir(name: str, rows: list[tuple[int, int, int, int]], seq: bool, consumed: bool) -> Direction:
    """Rows ``(ts, round, seq, consumed)`` in capture (time) order."""
    rows = sorted(rows, key=lambda r: r[0])
    a = np.array(rows, dtype=np.int64).reshape(-1, 4)
    return Direction(name, a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy() if seq else None,
                     a[:, 3].copy() if consumed else None)


def make_rig(seed: int, consumed: str | None, late_start: bool, early_stop: bool, with_exec: bool,
             has_seq: bool | None = None) -> Rig:
    """A plant ticking every TS and a controller every 1.03 TS (its own clock), a one-packet
    controller buffer that keeps the first arrival (later ones are dropped), a plant that applies
    the newest reply at each tick (older ones dropped, the last held when nothing is new), wire
    losses both ways, delays up to most of a sample time, a plant capture that misses a send now
    and then and stops before the last replies arrive."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 70))
    r_first = int(rng.integers(0, 10**6))
    has_seq = consumed != "round" if has_seq is None else has_seq
    t_po = [T0 + k * TS + int(rng.integers(0, 200_000)) for k in range(n)]
    arrive = {k: t_po[k] + int(rng.integers(100_000, 4_000_000)) for k in range(n) if rng.random() > 0.1}
    # the controller: ticks on its clock; reads the buffer (one packet: the first to arrive since)
    c_ticks = [to_ctrl(T0) + int(rng.integers(0, TS)) + int(j * TS * 1.03) for j in range(int(n / 1.03) + 2)]
    replies = []  # (seq, round, send time ctrl)
    taken: set[int] = set()
    last = -1
    prev_tick = -(10**30)
    for j, tc in enumerate(c_ticks):
        new = sorted((to_ctrl(a), k) for k, a in arrive.items() if prev_tick < to_ctrl(a) <= tc and k not in taken)
        if new:
            last = new[0][1]
            taken.add(last)
        replies.append((j, r_first + last if last >= 0 else -1, tc + int(rng.integers(50_000, 900_000))))
        prev_tick = tc
    back = {s: to_ref(np.array([t]))[0] + int(rng.integers(100_000, 3_000_000)) for s, _, t in replies
            if rng.random() > 0.1}
    # the plant: at each tick the newest reply arrived since the last one, else the last held
    cons, applied = [], -1
    for k in range(n):
        new_s = [s for s, a in back.items() if a <= t_po[k] and s > applied]
        applied = max(new_s) if new_s else applied
        cons.append(applied if consumed == "seq" else (dict((s, r) for s, r, _ in replies).get(applied, -1)
                                                          if applied >= 0 else -1))
    p_end = t_po[-1] + TS // 2  # the plant capture stops: replies arriving later are not in it
    po_rows = [(t_po[k], r_first + k, U, cons[k]) for k in range(n) if rng.random() > 0.05]
    bd_rows = [(int(a), r, s, U) for s, r, _ in replies if s in back and (a := back[s]) <= p_end]
    c_lo = to_ctrl(t_po[int(n * 0.2)]) if late_start else -(10**30)
    c_hi = to_ctrl(t_po[int(n * 0.8)]) if early_stop else 10**30
    pd_rows = [(to_ctrl(a), r_first + k, U, U) for k, a in arrive.items() if c_lo <= to_ctrl(a) <= c_hi]
    bo_rows = [(t, r, s, U) for s, r, t in replies if c_lo <= t <= c_hi]
    po = _dir("plant out", po_rows, False, consumed is not None)
    bd = _dir("plant in", bd_rows, has_seq, False)
    pd_ = _dir("controller in", pd_rows, False, False)
    bo = _dir("controller out", bo_rows, has_seq, False)
    ts_all = sorted([r[0] for r in po_rows + bd_rows])
    tc_all = sorted([r[0] for r in pd_rows + bo_rows])
    cov_c = (int(to_ref(np.array([tc_all[0]]))[0]), int(to_ref(np.array([tc_all[-1]]))[0])) if tc_all else None
    ex = None
    if with_exec and len(bo):
        keep = rng.random(len(bo)) > 0.2
        ex = (bo.ts_ns[keep].copy(), rng.integers(20_000, 400_000, int(keep.sum())).astype(np.int64))
    return Rig(po, bd, pd_, bo, (ts_all[0], ts_all[-1]), cov_c, ex, consumed, has_seq)


# --- the second implementation, one round at a time --------------------------------------------


def _first_per_round(d: Direction, r0: int, n: int) -> list[int]:
    """Per round, the index of its earliest packet (the first in capture order on a tie)."""
    out = [U] * n
    for i in range(len(d)):
        k = int(d.round[i]) - r0
        if 0 <= k < n and (out[k] == U or d.ts_ns[i] < d.ts_ns[out[k]]):
            out[k] = i
    return out


def _replies(bo: Direction, bd: Direction, to: Any) -> dict[str, list[Any]]:
    with_seq = bool((len(bo) and bo.seq is not None) or (len(bd) and bd.seq is not None))
    if with_seq:
        keys = sorted({int(s) for d in (bo, bd) if d.seq is not None for s in d.seq if s >= 0})
        rows = {k: {"seq": k, "round": U, "t_BO": U, "t_BD": U} for k in keys}
        for d, col in ((bo, "t_BO"), (bd, "t_BD")):
            if d.seq is None:
                continue
            for i in range(len(d)):
                row = rows.get(int(d.seq[i]))
                if row is not None and row[col] == U:  # the first occurrence wins
                    row[col] = int(d.ts_ns[i])
                    if row["round"] == U:
                        row["round"] = int(d.round[i])
        out = [rows[k] for k in keys]
    elif len(bo) == 0 or len(bd) == 0 or to is None:
        src, col = (bo, "t_BO") if len(bo) else (bd, "t_BD")
        out = [{"seq": U, "round": int(src.round[i]), "t_BO": U, "t_BD": U} for i in range(len(src))]
        for i, row in enumerate(out):
            row[col] = int(src.ts_ns[i])
    else:  # per round, backwards: the last arrival to the last send before it (within 4 TS)
        sent = [int(v) for v in to(bo.ts_ns)]
        partner = {}
        for r in {int(v) for v in bo.round} | {int(v) for v in bd.round}:
            s = sorted((sent[i], i) for i in range(len(bo)) if bo.round[i] == r)
            a = sorted((int(bd.ts_ns[i]), i) for i in range(len(bd)) if bd.round[i] == r)
            i, j = len(a) - 1, len(s) - 1
            while i >= 0 and j >= 0:
                if s[j][0] > a[i][0]:
                    j -= 1
                elif a[i][0] - s[j][0] > 4 * TS:
                    i -= 1
                else:
                    partner[a[i][1]] = s[j][1]
                    i, j = i - 1, j - 1
        back = {v: k for k, v in partner.items()}
        rows_k = [(sent[i], {"seq": U, "round": int(bo.round[i]), "t_BO": int(bo.ts_ns[i]),
                             "t_BD": int(bd.ts_ns[back[i]]) if i in back else U}) for i in range(len(bo))]
        rows_k += [(int(bd.ts_ns[i]), {"seq": U, "round": int(bd.round[i]), "t_BO": U, "t_BD": int(bd.ts_ns[i])})
                   for i in range(len(bd)) if i not in partner]
        out = [row for _, row in sorted(rows_k, key=lambda kr: kr[0])]  # stable: sends first on a tie
    seqs = [r["seq"] for r in out]
    for i, row in enumerate(out):
        if i == 0:
            row["stale"] = row["round"] < 0
        else:
            cur, prev = row["round"], out[i - 1]["round"]
            row["stale"] = cur == prev or cur < 0
            if with_seq and not (seqs[i] - seqs[i - 1] == 1 or cur < 0):
                row["stale"] = False
    return {k: [r[k] for r in out] for k in ("seq", "round", "t_BO", "t_BD", "stale")}


def reference(rig: Rig) -> tuple[dict[str, list[Any]], dict[str, list[Any]], dict[str, int | None], list[str]]:
    po, bd, pd_, bo = rig.po, rig.bd, rig.pd_, rig.bo
    rounds = [int(r) for d in (po, pd_) for r in d.round if r >= 0]
    r0, n = min(rounds), max(rounds) - min(rounds) + 1
    ipo, ipd = _first_per_round(po, r0, n), _first_per_round(pd_, r0, n)
    t_PO = [int(po.ts_ns[i]) if i != U else U for i in ipo]
    t_PD = [int(pd_.ts_ns[i]) if i != U else U for i in ipd]
    rep = _replies(bo, bd, rig.clock)
    nrep = len(rep["seq"])
    ifirst = [U] * n
    for i in range(nrep):
        k = rep["round"][i] - r0
        if rep["round"][i] >= 0 and 0 <= k < n and ifirst[k] == U:
            ifirst[k] = i
    t_BO = [rep["t_BO"][i] if i != U else U for i in ifirst]
    t_BD = [rep["t_BD"][i] if i != U else U for i in ifirst]
    reply_seq = [rep["seq"][i] if i != U else U for i in ifirst]
    te_of: dict[int, int] = {}
    if rig.exec_at_bo is not None:
        for t, e in zip(*rig.exec_at_bo, strict=True):
            te_of.setdefault(int(t), int(e))
    T_e = [te_of.get(t, U) if t >= 0 else U for t in t_BO]

    def ref(t: int) -> int:
        return int(rig.clock(np.array([t]))[0])

    c: dict[str, list[Any]] = {k: [U] * n for k in ("dt_P", "dt_B", "dt_B_corr", "d_fwd", "d_rev", "T_d", "D_q1",
                                                     "t_apply", "consumed", "T_r", "D_q2")}
    for k in range(n):
        if t_BD[k] >= 0 and t_PO[k] >= 0:
            c["dt_P"][k] = t_BD[k] - t_PO[k]
        if t_BO[k] >= 0 and t_PD[k] >= 0:
            c["dt_B"][k] = t_BO[k] - t_PD[k]
            c["dt_B_corr"][k] = ref(t_BO[k]) - ref(t_PD[k])
        if t_PD[k] >= 0 and t_PO[k] >= 0:
            c["d_fwd"][k] = ref(t_PD[k]) - t_PO[k]
        if t_BO[k] >= 0 and t_BD[k] >= 0:
            c["d_rev"][k] = t_BD[k] - ref(t_BO[k])
        if c["dt_P"][k] != U and c["dt_B_corr"][k] != U:
            c["T_d"][k] = c["dt_P"][k] - c["dt_B_corr"][k]
            c["D_q1"][k] = c["dt_P"][k] - c["T_d"][k] - (T_e[k] if T_e[k] != U else 0)

    # the plant side: what each tick applied
    known = rig.consumed is not None and po.consumed is not None and (
        rig.consumed == "round" or any(s >= 0 for s in rep["seq"]))
    plant_empty, applied = [False] * n, [False] * n
    drops: int | None = None
    empty_reads: int | None = None
    if known:
        assert po.consumed is not None
        cons = [int(po.consumed[i]) if i != U else U for i in ipo]
        c["consumed"] = cons
        app_round = [U] * n
        if rig.consumed == "round":
            app_round = [cons[k] if ipo[k] != U else U for k in range(n)]
        else:
            for k in range(n):
                seen = ipo[k] != U
                held = k > 0 and cons[k] == cons[k - 1] and cons[k] >= 0 and ipo[k - 1] != U
                plant_empty[k] = seen and (cons[k] < 0 or held)
            empty_reads = sum(plant_empty)
            round_of = dict(zip(rep["seq"], rep["round"], strict=True))
            for k in range(n):
                if cons[k] >= 0 and cons[k] in round_of and not plant_empty[k]:
                    app_round[k] = round_of[cons[k]]
            applied_seqs = {v for v in cons if v >= 0}
            drops = 0
            if applied_seqs:
                drops = sum(1 for i in range(nrep) if rep["t_BD"][i] >= 0 and 0 <= rep["seq"][i] < max(applied_seqs)
                            and rep["seq"][i] not in applied_seqs)
        for tick in range(n):  # in tick order: the first tick that applies a round
            r = app_round[tick]
            if r >= 0 and 0 <= r - r0 < n and c["t_apply"][r - r0] == U:
                c["t_apply"][r - r0] = t_PO[tick]
        applied = [v >= 0 for v in c["t_apply"]]
    for k in range(n):
        if c["t_apply"][k] >= 0 and t_PO[k] >= 0:
            c["T_r"][k] = c["t_apply"][k] - t_PO[k]
        if c["T_r"][k] != U and c["dt_P"][k] != U:
            c["D_q2"][k] = c["T_r"][k] - c["dt_P"][k]

    # fates, in the documented order of precedence
    def at_ctrl_cov(t: int) -> bool:
        return rig.cov_ctrl_ref is not None and rig.cov_ctrl_ref[0] <= t <= rig.cov_ctrl_ref[1] - 2 * TS

    def at_plant_cov(t: int) -> bool:
        return rig.cov_plant is not None and rig.cov_plant[0] <= t <= rig.cov_plant[1] - 4 * TS

    used = [False] * n
    for r in rep["round"]:
        if r >= 0 and 0 <= r - r0 < n:
            used[r - r0] = True
    valid = [r for r in rep["round"] if r >= 0]
    last_used = max(valid) - r0 if valid else -1
    last_applied = max((k for k in range(n) if applied[k]), default=-1)
    fate, lost_fwd = [], [False] * n
    for k in range(n):
        f = "unknown"
        sent, at_c = t_PO[k] >= 0, t_PD[k] >= 0
        if sent and not at_c and not used[k]:
            lost_fwd[k] = at_ctrl_cov(t_PO[k])
            f = "lost_fwd" if lost_fwd[k] else ("outside_capture" if rig.cov_ctrl_ref is not None else "unknown")
        if at_c and not used[k]:
            f = "dropped_controller" if k < last_used else "in_flight"
        if len(pd_) == 0 and sent and not used[k]:
            f = "unknown"
        if used[k] and t_BD[k] >= 0:
            f = "delivered"
        if used[k] and t_BD[k] < 0 and t_BO[k] >= 0:
            if at_plant_cov(ref(t_BO[k])):
                f = "lost_rev"
            else:
                f = "in_flight" if rig.cov_plant is not None else "unknown"
        if known:
            if used[k] and t_BD[k] >= 0 and not applied[k]:
                f = "dropped_plant" if k < last_applied else "in_flight"
            if applied[k]:
                f = "applied"
        fate.append(f)
    c_empty = [bool(rep["stale"][ifirst[k] - 1]) if ifirst[k] not in (U, 0) else False for k in range(n)]
    lost_rev = sum(1 for i in range(nrep) if rep["t_BO"][i] >= 0 and rep["t_BD"][i] < 0 and at_plant_cov(ref(rep["t_BO"][i])))
    counts: dict[str, int | None] = {
        "wire_loss_fwd": sum(lost_fwd) if len(po) and len(pd_) else None,
        "wire_loss_rev": lost_rev if len(bo) and len(bd) else None,
        "controller_buffer_drops": fate.count("dropped_controller") if (len(bo) or len(bd)) and len(pd_) else None,
        "plant_buffer_drops": drops,
        "controller_empty_reads": sum(rep["stale"]) if len(bo) or (bd.seq is not None and len(bd)) else None,
        "plant_empty_reads": empty_reads,
    }
    # the end-of-capture note: rounds left in flight that reached a host before its last send
    sends = [t for t in rep["t_BO"] if t >= 0]
    ctrl = sum(1 for k in range(n) if fate[k] == "in_flight" and t_PD[k] >= 0 and t_BO[k] < 0 and t_BD[k] < 0
               and sends and t_PD[k] < max(sends))
    p_sends = [t for t in t_PO if t >= 0]
    plant = sum(1 for k in range(n) if fate[k] == "in_flight" and t_BD[k] >= 0 and p_sends and t_BD[k] < max(p_sends))
    note = [f"{v} round(s) reached the {h} before its last send and were never used"
            for v, h in ((ctrl, "controller"), (plant, "plant")) if v]
    cols = {"round": list(range(r0, r0 + n)), "t_PO": t_PO, "t_PD": t_PD, "t_BO": t_BO, "t_BD": t_BD,
            "reply_seq": reply_seq, "T_e": T_e, "fate": fate, "controller_empty": c_empty, "stale": c_empty,
            "plant_empty": plant_empty, **c}
    return cols, rep, counts, note


def _build(rig: Rig) -> Timeline:
    return build_timeline(rig.po, rig.bd, rig.pd_, rig.bo, sample_time_ns=TS, to_ref=rig.clock,
                          coverage_plant=rig.cov_plant, coverage_controller_ref=rig.cov_ctrl_ref,
                          exec_at_bo=rig.exec_at_bo, consumed=rig.consumed, has_seq=rig.has_seq)


def _agree(rig: Rig) -> Timeline:
    tl = _build(rig)
    cols, rep, counts, note = reference(rig)
    for name, want in cols.items():
        got = tl.cols[name]
        assert [str(v) if name == "fate" else (bool(v) if got.dtype == bool else int(v)) for v in got] == want, name
    for name, want in rep.items():
        assert [bool(v) if name == "stale" else int(v) for v in getattr(tl.replies, name)] == want, name
    assert tl.counts == counts
    edge = [x for x in tl.notes if x.startswith("at the end of the captures")]
    if not note:
        assert not edge, edge
    else:
        assert len(edge) == 1 and all(part in edge[0] for part in note), (note, edge)
    return tl


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), layout=st.sampled_from([("seq", True), ("round", False), (None, True),
                                                                 (None, False)]),
       late_start=st.booleans(), early_stop=st.booleans(), with_exec=st.booleans(), epoch=st.booleans())
def test_build_timeline_is_the_round_by_round_definition(seed: int, layout: tuple[str | None, bool],
                                                          late_start: bool, early_stop: bool, with_exec: bool,
                                                          epoch: bool) -> None:
    rig = make_rig(seed, layout[0], late_start, early_stop, with_exec, has_seq=layout[1])
    _agree(at_epoch(rig) if epoch else rig)


@pytest.mark.parametrize("consumed", ["seq", "round", None])
def test_a_rig_at_the_epoch_is_timed_like_any_other(consumed: str | None) -> None:
    """Time 0 and round 0 are known values: shifted to the epoch, each rig's intervals, counts
    and fates are those of the rig itself (and the reference's)."""
    for seed in range(12):
        rig = make_rig(seed, consumed, seed % 3 == 0, seed % 4 == 0, seed % 2 == 0)
        tl, te = _agree(rig), _agree(at_epoch(rig))
        assert 0 in te.cols["t_PO"] or 0 in te.replies.t_BD  # the plant's first record, and the controller's
        assert 0 in te.cols["t_PD"] or 0 in te.replies.t_BO
        assert te.counts == tl.counts and list(te.cols["fate"]) == list(tl.cols["fate"])
        for name in ("dt_P", "dt_B", "dt_B_corr", "d_fwd", "d_rev", "T_d", "D_q1", "T_r", "D_q2", "T_e"):
            assert te.cols[name].tolist() == tl.cols[name].tolist(), name


@pytest.mark.parametrize("consumed", ["seq", "round", None])
def test_the_random_rigs_show_every_fate_and_count(consumed: str | None) -> None:
    """The generator exercises what the comparison is for: over 40 rigs every fate the layout can
    give appears, and every count is nonzero somewhere."""
    fates: set[str] = set()
    counts: dict[str, int] = {}
    for seed in range(40):
        tl = _agree(make_rig(seed, consumed, seed % 3 == 0, seed % 4 == 0, seed % 2 == 0))
        fates |= {str(f) for f in tl.cols["fate"]}
        for k, v in tl.counts.items():
            counts[k] = counts.get(k, 0) + (v or 0)
    want = {"lost_fwd", "lost_rev", "dropped_controller", "in_flight", "outside_capture"}
    # where the plant says what it applied, a delivered round is applied, dropped or in flight
    want |= {"delivered"} if consumed is None else {"applied"}
    if consumed == "seq":
        want |= {"dropped_plant"}
    assert want <= fates, want - fates
    assert fates <= set(FATES)
    nonzero = {"wire_loss_fwd", "wire_loss_rev", "controller_buffer_drops", "controller_empty_reads"}
    if consumed == "seq":
        nonzero |= {"plant_buffer_drops", "plant_empty_reads"}
    assert all(counts[k] > 0 for k in nonzero), counts


@pytest.mark.parametrize("missing", ["po", "pd_", "bo", "bd"])
def test_a_missing_capture_direction_is_unknown_not_zero(missing: str) -> None:
    rig = make_rig(5, "seq", False, False, True)
    d = getattr(rig, missing)
    empty = Direction(d.name, d.ts_ns[:0], d.round[:0], None if d.seq is None else d.seq[:0],
                      None if d.consumed is None else d.consumed[:0])
    setattr(rig, missing, empty)
    if missing in ("po", "bd"):
        rig.cov_plant = (int(rig.bd.ts_ns.min() if len(rig.bd) else rig.po.ts_ns.min()),
                         int(rig.bd.ts_ns.max() if len(rig.bd) else rig.po.ts_ns.max()))
    _agree(rig)


# --- the smaller parts --------------------------------------------------------------------------


def _d(rounds: list[int], name: str = "x") -> Direction:
    return Direction(name, np.arange(len(rounds), dtype=np.int64) * TS, np.array(rounds, dtype=np.int64))


def test_align_epoch_shifts_by_whole_counter_periods() -> None:
    ref = _d([65536 * 3 + 10, 65536 * 3 + 11, 65536 * 3 + 12])
    dst = _d([-1, 9, 10, 11])
    align_epoch(dst, ref, 16)
    assert dst.round.tolist() == [-1, 65536 * 3 + 9, 65536 * 3 + 10, 65536 * 3 + 11]  # "none yet" stays
    back = _d([5 + 512, 6 + 512, 7 + 512])
    align_epoch(back, _d([5, 6]), 8)  # two periods back
    assert back.round.tolist() == [5, 6, 7]
    near = _d([100, 101])
    align_epoch(near, _d([100 + 100, 101 + 100]), 8)  # 100 of 256 apart: under half a period
    assert near.round.tolist() == [100, 101]
    far = _d([100, 101])
    align_epoch(far, _d([100 + 156, 101 + 156]), 8)  # 156 of 256: rounds to one period
    assert far.round.tolist() == [356, 357]
    for bits, other in ((None, ref), (16, _d([])), (16, _d([-1, -1]))):
        same = _d([9, 10])
        align_epoch(same, other, bits)
        assert same.round.tolist() == [9, 10]


def test_check_counters_refuses_a_field_that_does_not_count() -> None:
    check_counters(_d(list(range(20))), "p.pcap", "u32 at 0")
    check_counters(_d([0, 0, 1, 1, 2, 9, 3, 3, 4]), "p.pcap", "u32 at 0")  # steps of 0 and 1 count
    check_counters(_d([5, 900, 3, 77, 1, 8, 2]), "p.pcap", "u32 at 0")  # under 8 values: not judged
    rng = np.random.default_rng(0)
    with pytest.raises(AnalysisError, match=r"p\.pcap: the round counter makes no sense \(u32 at 0\): consecutive "
                                            r"datagrams differ by a median of 1000, not by 1"):
        check_counters(_d([-1, *(10**6 + np.cumsum(rng.choice([1000, -1000], 30))).tolist()]), "p.pcap", "u32 at 0")
    # exactly half the steps 0 or 1: still a counter (a half-corrupt field is refused only below)
    check_counters(_d([0, 1, 2, 3, 4, 50, 100, 150, 200]), "p.pcap", "u32 at 0")
    with pytest.raises(AnalysisError):
        check_counters(_d([0, 1, 2, 3, 50, 100, 150, 200, 250]), "p.pcap", "u32 at 0")


def test_join_by_seq_takes_the_first_copy_and_rounds_from_either_side() -> None:
    bo = Direction("bo", np.array([10, 20, 25, 30]), np.array([-1, 7, 8, 8]), np.array([0, 1, 1, 2]))
    bd = Direction("bd", np.array([15, 26, 36, 40]), np.array([-1, 7, 8, 9]), np.array([0, 1, 2, 3]))
    rep = join_replies(bo, bd, to_ref, TS)
    assert rep.seq.tolist() == [0, 1, 2, 3]
    assert rep.t_BO.tolist() == [10, 20, 30, U]  # seq 1 twice: the first copy
    assert rep.t_BD.tolist() == [15, 26, 36, 40]
    assert rep.round.tolist() == [-1, 7, 8, 9]  # seq 3 only at the plant: its round from there
    assert rep.stale.tolist() == [True, False, False, False]
    gap = Direction("bo", np.array([10, 20, 30, 40]), np.array([7, 7, 7, -1]), np.array([0, 1, 5, 6]))
    # 0 -> 1 consecutive: an empty read; 1 -> 5 hides replies: not told; none yet is always stale
    assert join_replies(gap, _d([]), None, TS).stale.tolist() == [False, True, False, True]


def test_replies_and_timeline_to_pandas_keep_unknown_as_na() -> None:
    tl = _agree(make_rig(3, "seq", True, True, True))
    df = tl.to_pandas()
    assert list(df.columns) == list(MEASURED_COLUMNS)
    assert list(df["fate"].cat.categories) == list(FATES)
    for name in MEASURED_COLUMNS:
        arr = tl.cols[name]
        if name != "round" and arr.dtype == np.int64:
            assert df[name].dtype == "Int64", name
            assert (df[name].isna().to_numpy() == (arr == U)).all(), name
            assert (df[name][arr != U].to_numpy(dtype=np.int64) == arr[arr != U]).all(), name
    assert df["round"].dtype == np.int64 and (df["round"].to_numpy() == tl.cols["round"]).all()
    rp = tl.replies.to_pandas()
    assert list(rp.columns) == ["seq", "round", "t_BO", "t_BD", "stale", "lost"]
    assert (rp["t_BD"].isna().to_numpy() == (tl.replies.t_BD == U)).all()
    assert rp["lost"].tolist() == tl.replies.lost.tolist() and rp["lost"].sum() == tl.counts["wire_loss_rev"]
    bare = Replies(seq=np.array([1, 2]), round=np.array([3, U]), t_BO=np.array([U, 5]), t_BD=np.array([6, U]),
                   stale=np.array([False, True]))
    bp = bare.to_pandas()
    assert bp["lost"].tolist() == [False, False] and bp["round"].isna().tolist() == [False, True]
    assert bp["t_BO"].tolist()[1] == 5 and len(bare) == 2
