"""Stage 2, fast: the deterministic queue core, compiled with numba.

Because every arrival time is known in advance (the trace), the two hosts are
independent merges of a sorted arrival stream with a sorted tick stream:

- the controller host merges plant-packet arrivals with controller ticks;
- the plant host merges reply arrivals with plant ticks.

Events are ordered by (time, priority, seq): at equal times an arrival is
enqueued before a tick reads.  An arrival at a full buffer is dropped; a tick
pops the oldest packet (``fifo``) or takes the newest and discards the rest
(``newest``); a tick that finds the buffer empty reuses the last value.  A
host's run ends at its last tick: a packet arriving later is neither popped nor
dropped (it is "pending").  Everything runs in a few compiled passes
(:func:`_core`, then :func:`hiltime.model.eq34.eq34_terms`), each over :data:`CHUNK`
ticks at a time, so that Ctrl-C stops a run of millions of rounds within milliseconds.

Examples
--------
>>> from hiltime.model import ModelConfig, generate_trace
>>> cfg = ModelConfig(5_000_000, 5_000_000)
>>> res = run_engine(generate_trace(cfg, 1000, seed=0), cfg)
>>> int(res.rounds["applied"].sum()) > 990
True
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

from ..interrupts import interruptible
from .clock import ClockModel
from .config import ModelConfig
from .effects import CoreParams
from .eq34 import TERMS, eq34_terms
from .result import ROUND_COLUMNS, ModelResult
from .trace import Trace

I64 = npt.NDArray[np.int64]


#: Ticks (or rounds) per call of a compiled loop: a few ms each, so that Ctrl-C (handled between
#: calls, in Python) stops a model run of any length at once, as in :mod:`hiltime.model.eq34`.
CHUNK = 1 << 18


def _chunks(n: int, chunk: int | None) -> list[tuple[int, int]]:
    step = max(int(CHUNK if chunk is None else chunk), 1)
    return [(lo, min(n, lo + step)) for lo in range(0, n, step)]


@njit(cache=True, nogil=True)
def _host_queue(lo, hi, st, natural, order, arr_time, lost, tick_time, cap, newest,
                popped, popped_by, dropped, acc):  # type: ignore[no-untyped-def]
    """Merge arrivals with ticks ``lo <= j < hi`` at one host.

    Items arrive in index order skipping lost ones (``natural``, an in-order wire)
    or in the given ``order`` (sorted by (time, seq)).  Fills ``popped[tick]``
    (item or -1), ``popped_by[item]`` (tick or -1) and ``dropped[item]`` (full
    buffer, or discarded by the newest-packet policy), which the caller set to
    -1 / -1 / False; ``acc`` is the buffer and ``st`` = (head, tail, next arrival)
    carries its state from one call to the next.
    """
    n_items = arr_time.shape[0]
    head = st[0]
    tail = st[1]
    i = st[2]
    n_order = n_items if natural else order.shape[0]
    for j in range(lo, hi):
        t = tick_time[j]
        while i < n_order:
            item = i if natural else order[i]
            # a lost item never arrives: its time, which may be later than the next items' on a
            # wire that reorders (a spike on a packet then lost), must not hold them back
            if natural and lost[item]:
                i += 1
                continue
            if arr_time[item] > t:
                break
            i += 1
            if tail - head < cap:
                acc[tail] = item
                tail += 1
            else:
                dropped[item] = True
        if tail > head:
            if newest:
                for q in range(head, tail - 1):
                    dropped[acc[q]] = True
                item = acc[tail - 1]
                head = tail
            else:
                item = acc[head]
                head += 1
            popped[j] = item
            popped_by[item] = j
    st[0] = head
    st[1] = tail
    st[2] = i


@njit(cache=True, nogil=True)
def _to_local(lo, hi, st, t, out, offset, b, d, acc, st_, sc):  # type: ignore[no-untyped-def]
    """Numba twin of :meth:`ClockModel.to_local` (same float expression, same result) for
    ``lo <= i < hi``; ``st`` = (segment, steps passed) carried between calls."""
    nb = b.shape[0]
    ns = st_.shape[0]
    seg = st[0]
    cnt = st[1]
    for i in range(lo, hi):
        x = t[i]
        while seg + 1 < nb and b[seg + 1] <= x:
            seg += 1
        while seg > 0 and b[seg] > x:
            seg -= 1
        while cnt < ns and st_[cnt] <= x:
            cnt += 1
        while cnt > 0 and st_[cnt - 1] > x:
            cnt -= 1
        term = np.floor(acc[seg] + (x - b[seg]) * d[seg] / 1e6)
        out[i] = x + offset + np.int64(term) + sc[cnt]
    st[0] = seg
    st[1] = cnt


def to_local_fast(clock: ClockModel, true_ns: I64, chunk: int | None = None) -> I64:
    """:meth:`ClockModel.to_local` in compiled passes (``chunk`` values each)."""
    if clock.is_identity:
        return true_ns
    t = np.ascontiguousarray(true_ns, dtype=np.int64)
    out = np.empty(t.shape[0], np.int64)
    st = np.zeros(2, np.int64)
    params = clock.kernel_params()
    for lo, hi in _chunks(t.shape[0], chunk):  # Python between chunks: a pending SIGINT is raised here
        _to_local(lo, hi, st, t, out, *params)
    return out


@njit(cache=True, nogil=True)
def _ctrl_sends(lo, hi, ctrl_tick, ctrl_exec, rev_delay, csend, rev_arr, seq):  # type: ignore[no-untyped-def]
    for j in range(lo, hi):
        csend[j] = ctrl_tick[j] + ctrl_exec[j]
        rev_arr[j] = csend[j] + rev_delay[j]
        seq[j] = j


@njit(cache=True, nogil=True)
def _ctrl_used(lo, hi, st, c_popped, rev_lost, rev_arr, round_used, c_empty, arrival_true):  # type: ignore[no-untyped-def]
    """The round each controller tick used (the last popped; ``st[0]`` carries it)."""
    last = st[0]
    for j in range(lo, hi):
        if c_popped[j] >= 0:
            last = c_popped[j]
        round_used[j] = last
        c_empty[j] = c_popped[j] < 0
        arrival_true[j] = -1 if rev_lost[j] else rev_arr[j]
    st[0] = last


@njit(cache=True, nogil=True)
def _plant_applies(lo, hi, st, p_popped, round_used, apply_tick, reply_seq, plant_empty,
                   consumed):  # type: ignore[no-untyped-def]
    """What each plant tick applied (``apply_tick`` / ``reply_seq`` set to -1 by the caller;
    ``st[0]`` carries the last reply popped)."""
    last = st[0]
    for k in range(lo, hi):
        j = p_popped[k]
        plant_empty[k] = j < 0
        if j >= 0:
            last = j
            r = round_used[j]
            if r >= 0 and apply_tick[r] < 0:
                apply_tick[r] = k
                reply_seq[r] = j
        consumed[k] = last
    st[0] = last


@njit(cache=True, nogil=True)
def _rounds_table(lo, hi, plant_tick, plant_exec, fwd_arr, fwd_lost, ctrl_tick, ctrl_exec, rev_delay, rev_lost,
                  fwd_local, ctick_local, csend_local, rev_arr, r_dropped, ri, rb):  # type: ignore[no-untyped-def]
    """Rows ``lo <= k < hi`` of the rounds table (``_RI`` / ``_RB``)."""
    (t_po, t_pd, t_bi, t_bo, t_bd, t_apply, f_popped_by, apply_tick, reply_seq, t_r, d_q1, d_q2, t_e,
     t_d, d_fwd, d_rev, rnd) = (ri[0], ri[1], ri[2], ri[3], ri[4], ri[5], ri[6], ri[7], ri[8], ri[9], ri[10],
                                ri[11], ri[12], ri[13], ri[14], ri[15], ri[18])
    rl, pd, applied = rb[1], rb[2], rb[3]
    for k in range(lo, hi):
        rnd[k] = k
        j = f_popped_by[k]
        a = apply_tick[k]
        ja = reply_seq[k]
        po = plant_tick[k] + plant_exec[k]
        t_po[k] = po
        arrived = not fwd_lost[k]
        df = fwd_arr[k] - po if arrived else -1
        d_fwd[k] = df
        t_pd[k] = fwd_local[k] if arrived else -1
        if j >= 0:
            first_ok = not rev_lost[j]
            t_bi[k] = ctick_local[j]
            t_bo[k] = csend_local[j]
            t_bd[k] = rev_arr[j] if first_ok else -1
            d_rev[k] = rev_delay[j] if first_ok else -1
            d_q1[k] = ctrl_tick[j] - fwd_arr[k]
            t_e[k] = ctrl_exec[j]
            rl[k] = rev_lost[j]
            pd[k] = r_dropped[j]
        else:
            t_bi[k] = -1
            t_bo[k] = -1
            t_bd[k] = -1
            d_rev[k] = -1
            d_q1[k] = -1
            t_e[k] = -1
            rl[k] = False
            pd[k] = False
        if a >= 0:
            ta = plant_tick[a]
            t_apply[k] = ta
            t_r[k] = ta - po
            d_q2[k] = ta - rev_arr[ja]
            t_d[k] = df + rev_delay[ja]
            applied[k] = True
        else:
            t_apply[k] = -1
            t_r[k] = -1
            d_q2[k] = -1
            t_d[k] = -1
            applied[k] = False


def _core(tr: Trace, fwd_local: I64, ctick_local: I64, csend_local: I64, fwd: tuple[bool, I64],
          rev: tuple[bool, I64], p: CoreParams, ri: np.ndarray, rb: np.ndarray, ci: np.ndarray, cb: np.ndarray,
          chunk: int | None = None) -> None:
    """Both hosts and the tables, in compiled passes of ``chunk`` ticks (default :data:`CHUNK`).

    Outputs are rows of the preallocated ``ri`` / ``rb`` (rounds, int64 / bool) and ``ci`` /
    ``cb`` (controller ticks); see ``_RI`` etc.  The result does not depend on ``chunk``.
    """
    n, nc = tr.n_rounds, tr.n_ctrl
    f_popped_by, apply_tick, reply_seq, consumed, p_popped = ri[6], ri[7], ri[8], ri[16], ri[17]
    f_dropped, plant_empty = rb[0], rb[4]
    csend, rev_arr, round_used, c_popped, r_popped_by, arrival_true, seq = ci
    c_empty, r_dropped = cb
    for lo, hi in _chunks(nc, chunk):  # Python between chunks: a pending SIGINT is raised here
        _ctrl_sends(lo, hi, tr.ctrl_tick_ns, tr.ctrl_exec_ns, tr.rev_delay_ns, csend, rev_arr, seq)
    # controller host: plant packets + controller ticks
    for a in (c_popped, f_popped_by):
        a.fill(-1)
    f_dropped.fill(False)
    st = np.zeros(3, np.int64)
    buf = np.empty(max(n, 1), np.int64)
    for lo, hi in _chunks(nc, chunk):
        _host_queue(lo, hi, st, fwd[0], fwd[1], tr.fwd_arrival_ns, tr.fwd_lost, tr.ctrl_tick_ns,
                    p.controller_buffer, p.controller_policy == "newest", c_popped, f_popped_by, f_dropped, buf)
    st = np.full(1, -1, np.int64)
    for lo, hi in _chunks(nc, chunk):
        _ctrl_used(lo, hi, st, c_popped, tr.rev_lost, rev_arr, round_used, c_empty, arrival_true)
    # plant host: replies + plant ticks
    for a in (p_popped, r_popped_by, apply_tick, reply_seq):
        a.fill(-1)
    r_dropped.fill(False)
    st = np.zeros(3, np.int64)
    buf = np.empty(max(nc, 1), np.int64)
    for lo, hi in _chunks(n, chunk):
        _host_queue(lo, hi, st, rev[0], rev[1], rev_arr, tr.rev_lost, tr.plant_tick_ns,
                    p.plant_buffer, p.plant_policy == "newest", p_popped, r_popped_by, r_dropped, buf)
    st = np.full(1, -1, np.int64)
    for lo, hi in _chunks(n, chunk):
        _plant_applies(lo, hi, st, p_popped, round_used, apply_tick, reply_seq, plant_empty, consumed)
    # rounds table
    for lo, hi in _chunks(n, chunk):
        _rounds_table(lo, hi, tr.plant_tick_ns, tr.plant_exec_ns, tr.fwd_arrival_ns, tr.fwd_lost, tr.ctrl_tick_ns,
                      tr.ctrl_exec_ns, tr.rev_delay_ns, tr.rev_lost, fwd_local, ctick_local, csend_local, rev_arr,
                      r_dropped, ri, rb)


# Row layout of the output blocks of _core.
_RI = ("t_PO", "t_PD", "t_BI", "t_BO", "t_BD", "t_apply_tick", "ctrl_tick", "apply_tick", "reply_seq", "T_r_tick",
       "D_q1", "D_q2_tick", "T_e", "T_d", "d_fwd", "d_rev", "consumed", "_p_popped", "round")
_RB = ("ctrl_dropped", "rev_lost", "plant_dropped", "applied", "plant_empty")
_CI = ("t_BO_true", "_rev_arr", "round_used", "popped_round", "applied_tick", "arrival_true", "seq")
_CB = ("empty", "plant_dropped")


def _block(rows: int, n: int, dtype: type) -> np.ndarray:
    # Allocated by numpy, which advises huge pages for large arrays: half the
    # page-fault cost of allocating inside numba.  Each column is a contiguous row.
    return np.empty((rows, n), dtype=dtype)


def _arrival_order(arrival: I64, lost: npt.NDArray[np.bool_]) -> tuple[bool, I64]:
    """(natural, order): natural if the non-lost items arrive in index order."""
    if len(arrival) < 2 or bool(np.all(arrival[1:] >= arrival[:-1])):
        return True, np.empty(0, np.int64)
    order = np.flatnonzero(~lost).astype(np.int64)
    a = arrival[order]
    if bool(np.all(a[1:] >= a[:-1])):
        return True, np.empty(0, np.int64)
    return False, order[np.argsort(a, kind="stable")]


def _as_measured(t_po: I64, apply_tick: I64, t_bd: I64) -> dict[str, I64]:
    """``t_apply``, ``T_r``, ``D_q2`` as the captures measure them (:mod:`hiltime.schema`): ending
    at the plant's send of the applying round, not at its tick."""
    app = apply_tick >= 0
    t_apply = np.where(app, t_po[np.maximum(apply_tick, 0)], -1)
    return {"t_apply": t_apply, "T_r": np.where(app, t_apply - t_po, -1),
            "D_q2": np.where(app & (t_bd >= 0), t_apply - t_bd, -1)}


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


def _params(config: ModelConfig | CoreParams) -> CoreParams:
    if isinstance(config, CoreParams):
        return config
    return config.core_params()


@interruptible
def run_engine(trace: Trace, config: ModelConfig | CoreParams) -> ModelResult:
    """Run the fast queue core on ``trace`` with the core parameters of ``config``.

    Parameters
    ----------
    trace : Trace
        From :func:`~hiltime.model.trace.generate_trace` or
        :func:`~hiltime.model.trace.trace_from_measurements`.
    config : ModelConfig or CoreParams
        Buffer capacities and read policies (after the components' hooks).

    Returns
    -------
    ModelResult
        Per-round and per-controller-tick tables; see :mod:`hiltime.model.result`.

    Examples
    --------
    >>> from hiltime.model import ModelConfig, generate_trace
    >>> cfg = ModelConfig(5_000_000, 5_000_000, plant_buffer=1, controller_buffer=1)
    >>> r = run_engine(generate_trace(cfg, 200, seed=3), cfg).to_pandas()
    >>> sorted(set(r["T_r_tick"][r["applied"]] // 5_000_000))  # eq. 3.3 (in ticks): one or two sample times
    [1]
    """
    p = _params(config)
    tr = trace
    np_ = tr.n_rounds
    clock = tr.clock
    fwd_nat, fwd_order = _arrival_order(tr.fwd_arrival_ns, tr.fwd_lost)
    rev_nat, rev_order = _arrival_order(tr.rev_arrival_ns, tr.rev_lost)
    ctick_local = to_local_fast(clock, tr.ctrl_tick_ns)
    csend_local = to_local_fast(clock, tr.ctrl_send_ns)
    fwd_local = to_local_fast(clock, tr.fwd_arrival_ns)
    nc = tr.n_ctrl
    ri, rb = _block(len(_RI), np_, np.int64), _block(len(_RB), np_, np.bool_)
    ci, cb = _block(len(_CI), nc, np.int64), _block(len(_CB), nc, np.bool_)
    _core(tr, fwd_local, ctick_local, csend_local, (fwd_nat, fwd_order), (rev_nat, rev_order), p, ri, rb, ci, cb)
    R = dict(zip(_RI, ri, strict=True)) | dict(zip(_RB, rb, strict=True))
    C = dict(zip(_CI, ci, strict=True)) | dict(zip(_CB, cb, strict=True))
    # columns taken from the trace are read-only views (they share its memory)
    rounds = {name: R[name] for name in ROUND_COLUMNS if name in R}
    rounds["t_PI"] = _readonly(tr.plant_tick_ns)
    rounds.update(_as_measured(R["t_PO"], R["apply_tick"], R["t_BD"]))
    rounds["fwd_lost"] = _readonly(tr.fwd_lost)
    if p.plant_policy == "fifo" and p.controller_policy == "fifo" and fwd_nat and rev_nat:
        rounds.update(eq34_terms(tr, R["ctrl_tick"], R["ctrl_dropped"], C["popped_round"], R["_p_popped"],
                                 C["applied_tick"], C["plant_dropped"], R["reply_seq"], C["_rev_arr"]))
    else:  # the identity's premises do not hold: the terms are undefined
        rounds.update({name: np.full(np_, -1, dtype=np.int64) for name in TERMS})
    rounds = {name: rounds[name] for name in ROUND_COLUMNS}
    ctrl = {
        "seq": C["seq"],
        "t_BI_true": _readonly(tr.ctrl_tick_ns),
        "t_BI": _readonly(ctick_local),
        "t_BO_true": C["t_BO_true"],
        "t_BO": csend_local,
        "round_used": C["round_used"],
        "popped_round": C["popped_round"],
        "empty": C["empty"],
        "rev_lost": _readonly(tr.rev_lost),
        "plant_dropped": C["plant_dropped"],
        "arrival_true": C["arrival_true"],
        "applied_tick": C["applied_tick"],
    }
    return ModelResult(rounds=rounds, controller_ticks=ctrl, config=config if isinstance(config, ModelConfig) else None,
                       trace=tr, params=p)
