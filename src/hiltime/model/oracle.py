"""Stage 2, slow and obvious: the queue core as a SimPy discrete-event simulation.

This is the test oracle for :mod:`hiltime.model.engine`.  It shares nothing with
the engine but the :class:`~hiltime.model.trace.Trace` and the clock conversion:
each host is a SimPy process ticking at the trace's tick times, every packet is
its own process that travels until its arrival time, buffers are deques, and the
result tables — including the eq. 3.4 terms, counted directly from snapshots of
the buffers and of the messages in flight at each plant tick — are built record
by record.

Ordering at equal true times (arrivals before controller ticks before plant
ticks; among arrivals by seq) is enforced by simulating at ``4 * t + phase``:
phase 0 arrivals, 1 controller ticks, 2 plant ticks.  Equal-time arrivals keep
their seq order because SimPy processes same-time events in scheduling order.

Examples
--------
>>> from hiltime.model import ModelConfig, generate_trace, run_engine
>>> cfg = ModelConfig(5_000_000, 5_000_000)
>>> tr = generate_trace(cfg, 200, seed=0)
>>> bool((run_oracle(tr, cfg).to_pandas() == run_engine(tr, cfg).to_pandas()).all().all())
True
"""

from __future__ import annotations

from collections import deque
from collections.abc import Generator
from typing import Any

import numpy as np
import simpy

from ..schema import MODEL_COLUMNS
from .config import ModelConfig
from .effects import CoreParams
from .result import ModelResult
from .trace import Trace

_ARRIVAL, _CTRL_TICK, _PLANT_TICK = 0, 1, 2


def run_oracle(trace: Trace, config: ModelConfig | CoreParams) -> ModelResult:
    """Run the SimPy queue core; same inputs and outputs as :func:`~hiltime.model.engine.run_engine`.

    Examples
    --------
    >>> from hiltime.model import ModelConfig, generate_trace
    >>> cfg = ModelConfig(5_000_000, 5_000_000)
    >>> run_oracle(generate_trace(cfg, 50, seed=0), cfg).n_rounds
    50
    """
    p = config if isinstance(config, CoreParams) else config.core_params()
    tr = trace
    np_, nc = tr.n_rounds, tr.n_ctrl
    plant_tick = tr.plant_tick_ns.tolist()
    plant_send = tr.plant_send_ns.tolist()
    fwd_arr = tr.fwd_arrival_ns.tolist()
    fwd_lost = tr.fwd_lost.tolist()
    ctrl_tick = tr.ctrl_tick_ns.tolist()
    ctrl_exec = tr.ctrl_exec_ns.tolist()
    rev_arr = tr.rev_arrival_ns.tolist()
    rev_lost = tr.rev_lost.tolist()
    base = min(plant_tick[0] if np_ else 0, ctrl_tick[0] if nc else 0)

    ctrl_end = ctrl_tick[-1] if nc else base - 1
    plant_end = plant_tick[-1] if np_ else base - 1

    def at(t: int, phase: int) -> int:
        return 4 * (t - base) + phase

    env = simpy.Environment()
    ctrl_buf: deque[int] = deque()
    plant_buf: deque[int] = deque()
    fwd_pending: set[int] = set()
    rev_pending: set[int] = set()
    # fates
    f_popped_by = [-1] * np_
    f_dropped = [False] * np_
    r_popped_by = [-1] * nc
    r_dropped = [False] * nc
    c_popped = [-1] * nc
    reply_round = [-1] * nc
    p_popped = [-1] * np_
    consumed = [-1] * np_
    apply_tick = [-1] * np_
    reply_seq = [-1] * np_
    snaps: list[tuple[list[int], list[int], list[int], list[int]]] = []

    def wait_until(t: int) -> simpy.Timeout:
        return env.timeout(t - env.now)

    def fwd_packet(k: int) -> Generator[Any, Any, None]:
        yield wait_until(at(fwd_arr[k], _ARRIVAL))
        fwd_pending.discard(k)
        if fwd_lost[k] or fwd_arr[k] > ctrl_end:  # lost, or arrives after the run
            return
        if len(ctrl_buf) >= p.controller_buffer:
            f_dropped[k] = True
        else:
            ctrl_buf.append(k)

    def reply(j: int) -> Generator[Any, Any, None]:
        yield wait_until(at(rev_arr[j], _ARRIVAL))
        rev_pending.discard(j)
        if rev_lost[j] or rev_arr[j] > plant_end:
            return
        if len(plant_buf) >= p.plant_buffer:
            r_dropped[j] = True
        else:
            plant_buf.append(j)

    def controller() -> Generator[Any, Any, None]:
        last_round = -1
        for j in range(nc):
            yield wait_until(at(ctrl_tick[j], _CTRL_TICK))
            if ctrl_buf:
                if p.controller_policy == "newest":
                    k = ctrl_buf.pop()
                    while ctrl_buf:
                        f_dropped[ctrl_buf.popleft()] = True
                else:
                    k = ctrl_buf.popleft()
                c_popped[j] = k
                f_popped_by[k] = j
                last_round = k
            reply_round[j] = last_round
            rev_pending.add(j)
            env.process(reply(j))

    def plant() -> Generator[Any, Any, None]:
        last = -1
        for k in range(np_):
            yield wait_until(at(plant_tick[k], _PLANT_TICK))
            if plant_buf:
                if p.plant_policy == "newest":
                    j = plant_buf.pop()
                    while plant_buf:
                        r_dropped[plant_buf.popleft()] = True
                else:
                    j = plant_buf.popleft()
                p_popped[k] = j
                r_popped_by[j] = k
                last = j
                r = reply_round[j]
                if r >= 0 and apply_tick[r] < 0:
                    apply_tick[r] = k
                    reply_seq[r] = j
            consumed[k] = last
            # eq. 3.4 snapshot after the pop: plant buffer, controller buffer,
            # plant packets and replies in flight
            snaps.append((list(plant_buf), list(ctrl_buf), sorted(fwd_pending), sorted(rev_pending)))
            fwd_pending.add(k)
            env.process(fwd_packet(k))

    env.process(controller())
    env.process(plant())
    env.run()
    # Packets whose arrival lies after the last tick of their receiver still
    # have to arrive (they are then pending, not dropped): env.run() drains them.

    def reply_consumes(j: int) -> bool:
        return r_popped_by[j] >= 0

    def fwd_consumes(i: int) -> bool:
        return f_popped_by[i] >= 0 and reply_consumes(f_popped_by[i])

    fwd_seen = [fwd_arr[i] for i in range(np_) if not fwd_lost[i]]
    rev_seen = [rev_arr[j] for j in range(nc) if not rev_lost[j]]
    defined = (p.plant_policy == "fifo" and p.controller_policy == "fifo"
               and all(a <= b for a, b in zip(fwd_seen, fwd_seen[1:], strict=False))
               and all(a <= b for a, b in zip(rev_seen, rev_seen[1:], strict=False)))
    n1 = [0] * np_
    n2 = [0] * np_
    nf = [0] * np_
    ne = [-1] * np_
    nd = [0] * np_
    for r in range(np_ if defined else 0):
        in_plant, in_ctrl, fwd_fly, rev_fly = snaps[r]
        n1[r] = len(in_plant)
        n2[r] = len(in_ctrl)
        nf[r] = len(fwd_fly) + len(rev_fly)
        nd[r] = sum(not fwd_consumes(i) for i in in_ctrl + fwd_fly) + sum(not reply_consumes(j) for j in rev_fly)
        if apply_tick[r] >= 0:
            ahead = set(in_plant) | set(rev_fly) | {f_popped_by[i] for i in in_ctrl + fwd_fly if f_popped_by[i] >= 0}
            ne[r] = sum(1 for q in range(r + 1, apply_tick[r]) if p_popped[q] < 0 or p_popped[q] not in ahead)

    # ---- tables, record by record
    clock = tr.clock
    fwd_local = clock.to_local(tr.fwd_arrival_ns).tolist()
    ctick_local = clock.to_local(tr.ctrl_tick_ns).tolist()
    csend_local = clock.to_local(tr.ctrl_send_ns).tolist()
    rows: dict[str, list[Any]] = {c: [] for c in (
        "round", "t_PI", "t_PO", "t_PD", "t_BI", "t_BO", "t_BD", "t_apply", "t_apply_tick", "ctrl_tick",
        "apply_tick", "reply_seq", "T_r", "T_r_tick", "D_q1", "D_q2", "D_q2_tick", "T_e", "T_d", "d_fwd", "d_rev",
        "fwd_lost", "ctrl_dropped", "rev_lost", "plant_dropped", "applied", "plant_empty", "consumed")}
    for k in range(np_):
        j = f_popped_by[k]
        a = apply_tick[k]
        ja = reply_seq[k]
        arrived = not fwd_lost[k]
        first_ok = j >= 0 and not rev_lost[j]
        t_tick = plant_tick[a] if a >= 0 else -1
        t_apply = plant_send[a] if a >= 0 else -1  # as the captures see it: the applying round's send
        t_bd = rev_arr[j] if first_ok else -1
        d_fwd = fwd_arr[k] - plant_send[k] if arrived else -1
        row = {
            "round": k, "t_PI": plant_tick[k], "t_PO": plant_send[k],
            "t_PD": fwd_local[k] if arrived else -1,
            "t_BI": ctick_local[j] if j >= 0 else -1,
            "t_BO": csend_local[j] if j >= 0 else -1,
            "t_BD": t_bd,
            "t_apply": t_apply, "t_apply_tick": t_tick, "ctrl_tick": j, "apply_tick": a, "reply_seq": ja,
            "T_r": t_apply - plant_send[k] if a >= 0 else -1,
            "T_r_tick": t_tick - plant_send[k] if a >= 0 else -1,
            "D_q1": ctrl_tick[j] - fwd_arr[k] if j >= 0 else -1,
            "D_q2": t_apply - t_bd if a >= 0 and t_bd >= 0 else -1,
            "D_q2_tick": t_tick - rev_arr[ja] if a >= 0 else -1,
            "T_e": ctrl_exec[j] if j >= 0 else -1,
            "T_d": d_fwd + (rev_arr[ja] - ctrl_tick[ja] - ctrl_exec[ja]) if a >= 0 else -1,
            "d_fwd": d_fwd,
            "d_rev": rev_arr[j] - ctrl_tick[j] - ctrl_exec[j] if first_ok else -1,
            "fwd_lost": fwd_lost[k], "ctrl_dropped": f_dropped[k],
            "rev_lost": rev_lost[j] if j >= 0 else False,
            "plant_dropped": r_dropped[j] if j >= 0 else False,
            "applied": a >= 0, "plant_empty": p_popped[k] < 0, "consumed": consumed[k],
        }
        for c, v in row.items():
            rows[c].append(v)
    rounds = {c: np.array(v, dtype=np.bool_ if isinstance(v[0] if v else 0, bool) else np.int64)
              for c, v in rows.items()}
    for c in ("fwd_lost", "ctrl_dropped", "rev_lost", "plant_dropped", "applied", "plant_empty"):
        rounds[c] = np.asarray(rows[c], dtype=np.bool_)
    for c, v in (("n1", n1), ("n2", n2), ("n_f", nf), ("n_e", ne), ("n_d", nd)):
        rounds[c] = np.asarray(v, dtype=np.int64) if defined else np.full(np_, -1, dtype=np.int64)
    rounds = {c: rounds[c] for c in MODEL_COLUMNS}
    ctrl = {
        "seq": np.arange(nc, dtype=np.int64),
        "t_BI_true": np.asarray(ctrl_tick, dtype=np.int64),
        "t_BI": np.asarray(ctick_local, dtype=np.int64),
        "t_BO_true": np.asarray([ctrl_tick[j] + ctrl_exec[j] for j in range(nc)], dtype=np.int64),
        "t_BO": np.asarray(csend_local, dtype=np.int64),
        "round_used": np.asarray(reply_round, dtype=np.int64),
        "popped_round": np.asarray(c_popped, dtype=np.int64),
        "empty": np.asarray([x < 0 for x in c_popped], dtype=np.bool_),
        "rev_lost": np.asarray(rev_lost, dtype=np.bool_),
        "plant_dropped": np.asarray(r_dropped, dtype=np.bool_),
        "arrival_true": np.asarray([-1 if rev_lost[j] else rev_arr[j] for j in range(nc)], dtype=np.int64),
        "applied_tick": np.asarray(r_popped_by, dtype=np.int64),
    }
    return ModelResult(rounds=rounds, controller_ticks=ctrl, config=config if isinstance(config, ModelConfig) else None,
                       trace=tr, params=p, meta={"implementation": "simpy-oracle"})
