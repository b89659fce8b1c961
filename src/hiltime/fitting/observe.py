"""The quantities that fitting and diagnosis compare, measured and simulated alike.

:class:`Measurement` holds an :class:`~hiltime.analysis.Analysis` together with the
model-time origin ``t0`` (epoch ns of plant tick 0) and the controller tick times
read from the captures (and the scope).  :class:`Observables` is what is compared:
per-round values, per-tick samples and counts, computed by :func:`observe_measurement`
from the analyzer's timeline and by :func:`observe_result` from a model run with the
*same* definitions: those of :mod:`hiltime.schema`, which the model's result shares (``T_r``
ends at the plant's send of the applying round in both).

Examples
--------
>>> from hiltime.fitting.observe import load_measurement   # doctest: +SKIP
>>> m = load_measurement("captures/sim-slow")              # doctest: +SKIP
>>> sorted(m.obs.counts)[:2]                               # doctest: +SKIP
['ctrl_dropped', 'ctrl_empty']
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..analysis import Analysis, analyze
from ..clock import ClockFit
from ..errors import AnalysisError
from ..inputs import find_capture_dir
from ..timeline.layout import Layout
from ..timeline.rounds import Timeline

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]

#: per-round values compared as distributions (KS) and, some, as low-pass filtered series
VALUE_NAMES = ("T_r", "D_q1", "D_q2", "dt_P", "d_fwd", "d_rev", "offset")
#: per-controller-step samples
SAMPLE_NAMES = ("T_e", "tick_interval", "plant_lag")
#: event counts
COUNT_NAMES = ("fwd_lost", "rev_lost", "ctrl_dropped", "plant_dropped", "ctrl_empty", "plant_empty",
               "fwd_reordered", "rev_reordered")


@dataclass
class Observables:
    """Compared quantities of one run (measured or simulated); ns as float64, NaN = unknown.

    Attributes
    ----------
    values : dict of name -> float64[n_rounds]
        ``T_r`` (send of the applying round minus send of the round), ``D_q1``
        (controller-buffer wait), ``D_q2`` (``T_r - dt_P``), ``dt_P`` (``t_BD - t_PO``),
        ``d_fwd`` / ``d_rev`` (one-way delivery times), ``offset`` (``t_PD - t_PO`` in the
        raw clocks: the controller clock's offset plus the forward delay).
    samples : dict of name -> float64 array
        ``T_e`` (controller execution times), ``tick_interval`` (consecutive controller
        tick times minus the controller period, controller clock), ``plant_lag`` (plant
        send times minus the nominal tick grid).
    counts : dict of name -> int
        Wire losses, buffer drops, empty reads, reordered arrivals per direction.
    unknown : frozenset of str
        Counts (and values) the captures cannot determine with this payload layout
        (their entry in ``counts`` is 0, a placeholder): left out of every comparison.
    """

    values: dict[str, F64]
    samples: dict[str, F64]
    counts: dict[str, int]
    unknown: frozenset[str] = frozenset()

    @property
    def n_rounds(self) -> int:
        return int(len(self.values["T_r"]))

    def count_text(self, name: str) -> str:
        """A count for a message: the number, or "unknown" (not determinable with the layout)."""
        return "unknown" if name in self.unknown else str(self.counts[name])

    @property
    def plant_side(self) -> bool:
        """The plant tick that applied each round is measured (T_r): the plant buffer shows."""
        return "T_r" not in self.unknown

    def head(self, n: int) -> Observables:
        """The first ``n`` rounds' values (samples and counts unchanged)."""
        return Observables({k: v[:n] for k, v in self.values.items()}, dict(self.samples), dict(self.counts),
                           self.unknown)


def plant_lag(t_po: npt.ArrayLike, t0: int, period_ns: int) -> F64:
    """Plant send times minus the nominal tick grid ``t0 + k Tp``: execution time plus any
    lateness of the tick (the plant's ticks themselves are not captured)."""
    po = np.asarray(t_po, dtype=np.int64)
    k = np.arange(po.size, dtype=np.int64)
    ok = po >= 0
    return (po[ok] - t0 - k[ok] * period_ns).astype(np.float64)


def _f(x: npt.ArrayLike, ok: npt.ArrayLike) -> F64:
    a = np.asarray(x, dtype=np.float64)
    return np.where(np.asarray(ok, dtype=bool), a, np.nan)


def _inversions(t: npt.ArrayLike) -> int:
    """Arrivals earlier than some arrival of a lower seq (known times only)."""
    a = np.asarray(t, dtype=np.int64)
    a = a[a >= 0]
    if a.size < 2:
        return 0
    return int((a[1:] < np.maximum.accumulate(a)[:-1]).sum())


def _tick_intervals(tick: npt.ArrayLike, seq: npt.ArrayLike, period_ns: int) -> F64:
    t = np.asarray(tick, dtype=np.int64)
    s = np.asarray(seq, dtype=np.int64)
    ok = (t >= 0) & (s >= 0)
    t, s = t[ok], s[ok]
    if t.size < 2:
        return np.empty(0)
    o = np.argsort(s, kind="stable")
    t, s = t[o], s[o]
    step = np.diff(s) == 1
    # 5 us bins: the scope's edges are not exact, the model's ticks are
    return np.round((np.diff(t)[step] - period_ns) / 5_000.0) * 5_000.0


@dataclass
class Measurement:
    """A capture pair prepared for fitting: the analysis and the model-time frame.

    Attributes
    ----------
    analysis : hiltime.analysis.Analysis
    t0_ns : int
        Epoch (plant clock) of plant tick 0 of the first round: model time = epoch - t0.
    plant_period_ns, controller_period_ns : int
        From the rig profile.
    has_scope : bool
        Execution times were measured (scope aligned).
    obs : Observables
        The measured quantities.
    ctrl_seq, ctrl_tick_local, ctrl_send_local, ctrl_exec, rev_arrival : arrays
        Per controller reply (seq order): its seq, the controller tick and send times
        (controller clock, model time), execution time (-1 unknown), arrival at the
        plant host (plant clock, model time; -1 lost / not seen).
    """

    analysis: Analysis
    t0_ns: int
    plant_period_ns: int
    controller_period_ns: int
    has_scope: bool
    obs: Observables
    ctrl_seq: I64
    ctrl_tick_local: I64
    ctrl_send_local: I64
    ctrl_exec: I64
    rev_arrival: I64
    source: str = ""
    notes: list[str] = field(default_factory=list)
    exec_fill_ns: int = 0
    replay_cache: Any = field(default=None, repr=False)  # the replay trace, built once

    @property
    def n_rounds(self) -> int:
        return self.obs.n_rounds

    @property
    def clock(self) -> ClockFit:
        """The controller clock's fit (:func:`measurement_from_analysis` refuses an analysis without one)."""
        fit = self.analysis.clock
        assert fit is not None
        return fit

    @property
    def cols(self) -> dict[str, Any]:
        return self.analysis.timeline.cols


def _estimate_t0(cols: dict[str, Any], rep: Any, period: int, consumed: str | None = "seq") -> int:
    """Epoch of plant tick 0.  Upper bound: every send is after its tick
    (``t_PO[k] - k*Tp``); lower bound: every applied reply arrived before the tick
    that applied it (with ``consumed`` holding rounds: the first reply carrying the
    round arrived before the first tick applying it).  The plant's execution time is
    not in the captures: take the lower bound when it is within 60 us of the upper
    one, else upper - 60 us."""
    k = np.arange(len(cols["round"]), dtype=np.int64)
    po = cols["t_PO"]
    ok = po >= 0
    if not ok.any():
        raise AnalysisError("no plant send time in the plant capture: cannot place the plant's ticks")
    upper = int((po[ok] - k[ok] * period).min())
    cons = cols["consumed"]
    lower = None
    if consumed == "round" and (cons >= 0).any():
        ticks = np.flatnonzero((cons >= 0) & ok)
        i = cons[ticks] - int(cols["round"][0])
        inside = (i >= 0) & (i < k.size)
        ticks, i = ticks[inside], i[inside]
        arr = cols["t_BD"][i]
        hit = arr >= 0
        if hit.any():
            lower = int((arr[hit] - ticks[hit] * period).max())
    elif consumed is not None and rep is not None and len(rep) and (cons >= 0).any():
        seq_sorted = rep.seq
        fresh = np.flatnonzero((cons >= 0) & ~cols["plant_empty"] & ok)
        pos = np.clip(np.searchsorted(seq_sorted, cons[fresh]), 0, len(rep) - 1)
        hit = (seq_sorted[pos] == cons[fresh]) & (rep.t_BD[pos] >= 0)
        if hit.any():
            lower = int((rep.t_BD[pos[hit]] - fresh[hit] * period).max())
    guess = upper - 60_000
    if lower is not None and lower > guess:
        guess = min(lower, upper - 1)
    return guess


def _exec_without_scope(c: dict[str, Any], rseq: I64, bo: I64, stale: npt.NDArray[np.bool_], period_ns: int,
                        rs: I64 | None = None) -> int:
    """The controller's execution time bracketed by the captures when there is no scope.

    A tick pops only packets that arrived before it, so ``exec <= t_BO - t_PD`` of every
    popped round (upper bound); tick j that read an empty buffer (stale reply j) found
    nothing, so a packet that arrived before reply j was sent arrived after tick j:
    ``exec >= send_j - t_PD`` (lower bound).  Midpoint of the bracket; the upper bound
    less 1 ns when there is no lower bound.  When the upper bound exceeds a tenth of the
    period (a queue that never empties: no packet is popped right after it arrives), the
    captures do not bound it and 0 is taken (ticks at the sends)."""
    pd_ = c["t_PD"]
    rs = c["reply_seq"] if rs is None else rs
    ok = (pd_ >= 0) & (rs >= 0) & (c["t_BO"] >= 0)
    if not ok.any() or rseq.size == 0:
        return 0
    upper = int((c["t_BO"][ok] - pd_[ok]).min())
    if upper > period_ns // 10:
        return 0
    prev = rs[ok] - 1
    pos = np.clip(np.searchsorted(rseq, prev), 0, rseq.size - 1)
    hit = (rseq[pos] == prev) & (prev >= 0) & stale[pos]
    send_prev = bo[pos[hit]]
    arr = pd_[ok][hit]
    before = arr < send_prev
    if before.any():
        lower = int((send_prev[before] - arr[before]).max())
        if lower < upper:
            return max((lower + upper) // 2, 0)
    return max(upper - 1, 0)


#: the analyzer's count names -> the compared count names
COUNT_OF = {"wire_loss_fwd": "fwd_lost", "wire_loss_rev": "rev_lost", "controller_buffer_drops": "ctrl_dropped",
            "plant_buffer_drops": "plant_dropped", "controller_empty_reads": "ctrl_empty",
            "plant_empty_reads": "plant_empty"}


def unknown_counts(layout: Layout) -> frozenset[str]:
    """The compared counts (and per-round values) a payload layout cannot determine."""
    return frozenset(COUNT_OF.get(q, q) for q in layout.unknown())


def reply_ticks(timeline: Timeline) -> tuple[I64, I64]:
    """(per reply, per round): the controller tick of each reply and of each round's first
    reply.  Replies with ``seq`` carry it; without, the controller capture's replies are
    numbered in send order, 0 = the first captured: one reply per tick that ran, as the
    model numbers its controller ticks (a tick dropped after a stall and a reply missing
    from the controller's own capture look alike in the captures; both are a tick the
    model does not have); -1 where unknown (a reply only the plant saw)."""
    rep = timeline.replies
    c = timeline.cols
    if timeline.layout.has_seq:
        return np.asarray(rep.seq, dtype=np.int64), np.asarray(c["reply_seq"], dtype=np.int64)
    seq = np.full(len(rep), -1, np.int64)
    sent = np.flatnonzero(np.asarray(rep.t_BO) >= 0)
    order = sent[np.argsort(np.asarray(rep.t_BO)[sent], kind="stable")]
    t_sorted = np.asarray(rep.t_BO)[order]
    seq[order] = np.arange(order.size, dtype=np.int64)
    # each round's first reply: its send time is the round's t_BO
    t_bo = np.asarray(c["t_BO"], dtype=np.int64)
    rs = np.full(t_bo.size, -1, np.int64)
    known = t_bo >= 0
    if t_sorted.size and known.any():
        pos = np.clip(np.searchsorted(t_sorted, t_bo[known]), 0, t_sorted.size - 1)
        hit = t_sorted[pos] == t_bo[known]
        rs[np.flatnonzero(known)[hit]] = seq[order][pos[hit]]
    return seq, rs


def measurement_from_analysis(analysis: Analysis, source: str = "") -> Measurement:
    """Prepare an :class:`~hiltime.analysis.Analysis` for fitting (see :class:`Measurement`)."""
    a = analysis
    if a.clock is None:
        raise AnalysisError(f"{source or 'captures'}: the controller clock could not be fitted: need both captures")
    c = a.timeline.cols
    rep = a.timeline.replies
    tp = int(a.rig.plant.sample_time_ns)
    tc = int(a.rig.controller.sample_time_ns)
    n = len(c["round"])
    if n < 50:
        raise AnalysisError(f"{source or 'captures'}: only {n} rounds: too few to fit a model (need >= 50)")
    lay = a.timeline.layout
    t0 = _estimate_t0(c, rep, tp, lay.consumed)
    has_scope = bool((c["T_e"] >= 0).any())
    # per-round values, the analyzer's definitions
    po, pd_ = c["t_PO"], c["t_PD"]
    values = {
        "T_r": _f(c["T_r"], c["T_r"] >= 0),
        "D_q1": _f(c["D_q1"], c["D_q1"] != -1),
        "D_q2": _f(c["D_q2"], c["D_q2"] != -1),
        "dt_P": _f(c["dt_P"], c["dt_P"] != -1),
        "d_fwd": _f(c["d_fwd"], c["d_fwd"] != -1),
        "d_rev": _f(c["d_rev"], c["d_rev"] != -1),
        "offset": _f(pd_ - po, (pd_ >= 0) & (po >= 0)),
    }
    # controller replies in seq order, model time
    seq, rs = reply_ticks(a.timeline)
    okr = (seq >= 0) & (rep.t_BO >= 0)
    o = np.argsort(seq[okr], kind="stable")
    rseq = seq[okr][o]
    bo = np.asarray(rep.t_BO)[okr][o]
    rbd = np.asarray(rep.t_BD)[okr][o]
    exec_r = np.full(rseq.size, -1, np.int64)
    # T_e per reply: the timeline attaches it to the first reply of each round
    te = c["T_e"]
    have = (te >= 0) & (rs >= 0)
    if have.any() and rseq.size:
        pos = np.clip(np.searchsorted(rseq, rs[have]), 0, rseq.size - 1)
        hit = rseq[pos] == rs[have]
        exec_r[pos[hit]] = te[have][hit]
    if has_scope and (exec_r >= 0).any():
        fill = int(np.median(exec_r[exec_r >= 0]))
    else:
        fill = _exec_without_scope(c, rseq, bo, np.asarray(rep.stale)[okr][o], tc, rs)
    tick = bo - np.where(exec_r >= 0, exec_r, fill)
    t_bo_first = np.where((c["t_BO"] >= 0), c["t_BO"] - np.where(te >= 0, te, fill), -1)
    samples = {
        "T_e": np.asarray(a.exec_ns, dtype=np.float64) if (has_scope and a.exec_ns is not None) else np.empty(0),
        "tick_interval": _tick_intervals(t_bo_first, rs, tc),
        "plant_lag": plant_lag(c["t_PO"], t0, tp),
    }
    # counts, windowed like observe_result: controller empty reads during the plant's run
    counts_a = a.timeline.counts
    stale = np.asarray(rep.stale)[okr][o]
    ref_bo = np.asarray(a.clock.to_ref(bo), dtype=np.int64) - t0 if bo.size else bo
    win = (ref_bo >= tc) & (ref_bo <= (n - 1) * tp)
    counts = {
        "fwd_lost": int(counts_a.get("wire_loss_fwd") or 0),
        # the replies counted in wire_loss_rev, windowed like observe_result
        "rev_lost": (int((np.asarray(rep.lost)[okr][o] & win).sum()) if np.asarray(rep.lost).size == seq.size
                     else int(counts_a.get("wire_loss_rev") or 0)),
        "ctrl_dropped": int(counts_a.get("controller_buffer_drops") or 0),
        "plant_dropped": int(counts_a.get("plant_buffer_drops") or 0),
        "ctrl_empty": int((stale & win).sum()),
        "plant_empty": int(counts_a.get("plant_empty_reads") or 0),
        "fwd_reordered": _inversions(pd_),
        "rev_reordered": _inversions(rbd),
    }
    obs = Observables(values, samples, counts, unknown_counts(lay))
    return Measurement(
        analysis=a, t0_ns=t0, plant_period_ns=tp, controller_period_ns=tc, has_scope=has_scope, obs=obs,
        ctrl_seq=rseq, ctrl_tick_local=tick - t0, ctrl_send_local=bo - t0, ctrl_exec=exec_r,
        rev_arrival=np.where(rbd >= 0, rbd - t0, -1), source=source, exec_fill_ns=fill,
    )


def load_measurement(directory: str | Path, progress: Any = None) -> Measurement:
    """Analyse a capture directory and prepare it for fitting.

    Examples
    --------
    >>> m = load_measurement("captures/sim-slow")   # doctest: +SKIP
    """

    f = find_capture_dir(directory)
    if f["plant"] is None or f["controller"] is None:
        raise AnalysisError(f"{directory}: fitting needs both captures (plant and controller)")
    assert f["rig"] is not None
    a = analyze(f["plant"], f["controller"], f["rig"], f["scope"], progress=progress)
    return measurement_from_analysis(a, source=str(directory))


def observe_result(result: Any, has_scope: bool = True) -> Observables:
    """The :class:`Observables` of a model run, defined as :func:`measurement_from_analysis` measures them.

    Parameters
    ----------
    result : hiltime.model.ModelResult
    has_scope : bool
        Whether the measurement had execution times; without, ``D_q1`` includes ``T_e``
        as the analyzer's does.
    """
    r = result.rounds
    c = result.controller_ticks
    cfg_tc = int(np.median(np.diff(c["t_BI"]))) if len(c["t_BI"]) > 1 else 0
    tc = int(result.config.controller_period_ns) if result.config is not None else cfg_tc
    n = len(r["round"])
    po = r["t_PO"]
    app = r["apply_tick"]
    tr = _f(r["T_r"], app >= 0)  # the model's T_r is the analyzer's (hiltime.schema)
    dtp = _f(r["t_BD"] - po, r["t_BD"] >= 0)
    popped = r["ctrl_tick"] >= 0
    dq1 = r["D_q1"] + (0 if has_scope else r["T_e"])
    dq1 = _f(dq1, popped & (r["t_BD"] >= 0))
    values = {
        "T_r": tr,
        "D_q1": dq1,
        "D_q2": _f(r["D_q2"], r["D_q2"] >= 0),
        "dt_P": dtp,
        "d_fwd": _f(r["d_fwd"], r["d_fwd"] >= 0),
        "d_rev": _f(r["d_rev"], r["d_rev"] >= 0),
        "offset": _f(r["t_PD"] - po, r["t_PD"] >= 0),
    }
    tp = int(result.config.plant_period_ns) if result.config is not None else int(np.median(np.diff(r["t_PI"])))
    tick_first = np.where(popped, r["t_BO"] - np.where(r["T_e"] >= 0, r["T_e"], 0), -1)
    ex = np.asarray(c["t_BO_true"] - c["t_BI_true"], dtype=np.float64)
    samples = {
        "T_e": ex if has_scope else np.empty(0),
        "tick_interval": _tick_intervals(tick_first, r["ctrl_tick"], tc),
        "plant_lag": plant_lag(po, 0, tp),
    }
    win = (c["t_BI_true"] >= tc) & (c["t_BI_true"] <= (n - 1) * tp)
    last_app = int(app.max()) if (app >= 0).any() else -1
    # the analyzer can only call a reply "dropped" when a later one was applied
    before = (c["applied_tick"] < 0) & (c["arrival_true"] >= 0) & (c["arrival_true"] < (last_app * tp if last_app > 0 else 0))
    counts = {
        "fwd_lost": int(r["fwd_lost"].sum()),
        "rev_lost": int((c["rev_lost"] & win).sum()),
        "ctrl_dropped": int(r["ctrl_dropped"].sum()),
        "plant_dropped": int((c["plant_dropped"] & before).sum()),
        "ctrl_empty": int((c["empty"] & win).sum()),
        "plant_empty": int(r["plant_empty"].sum()),
        "fwd_reordered": _inversions(np.where(r["fwd_lost"], -1, r["t_PD"])),
        "rev_reordered": _inversions(c["arrival_true"]),
    }
    return Observables(values, samples, counts)

