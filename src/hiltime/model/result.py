"""The result of a model run: one table per plant round, one per controller tick.

``rounds`` (one entry per plant round k = 0..Np-1; int64 ns, -1 where unknown
or it did not happen; bool flags):

=============  ==============================================================
round          k
t_PI           plant tick (true = plant clock)
t_PO           plant send of P_k (plant clock)
t_PD           arrival of P_k at the controller host (CONTROLLER clock; -1 lost)
t_BI           controller tick that popped P_k (controller clock)
t_BO           send of the first reply carrying round k (controller clock)
t_BD           arrival of that reply at the plant host (plant clock; -1 lost)
t_apply        plant send of the round whose tick first applies a reply carrying k
               (as the captures see it; :mod:`hiltime.schema`)
t_apply_tick   plant tick that first applies a reply carrying round k
ctrl_tick      j, the controller tick that popped P_k (= seq of the first reply)
apply_tick     k', the plant tick that applied it
reply_seq      seq of the reply that was applied (= ctrl_tick unless the first
               reply was lost/dropped and a stale one carrying k got through)
T_r            t_apply - t_PO (the analyzer's T_r)
T_r_tick       t_apply_tick - t_PO (to the applying tick: eq. 3.3, 3.4)
D_q1           t_BI - t_PD in true time (wait in the controller buffer)
D_q2           t_apply - t_BD (the analyzer's D_q2 = T_r - dt_P; -1 if the first reply was lost)
D_q2_tick      t_apply_tick - arrival of the applied reply (wait in the plant buffer)
T_e            controller execution time of tick j
T_d            forward delivery + delivery of the applied reply (true)
d_fwd          forward delivery time (true; -1 lost)
d_rev          delivery time of the first reply (true; -1 lost / none)
fwd_lost       P_k lost on the wire
ctrl_dropped   P_k dropped at the full controller buffer (or discarded by the
               newest-packet read policy)
rev_lost       the first reply was lost on the wire
plant_dropped  the first reply was dropped at the plant buffer
applied        some reply carrying round k was applied
plant_empty    plant tick k found its buffer empty
consumed       seq of the reply in use at tick k (popped, or reused after an
               empty read), -1 if none yet
n1 n2 n_f      eq. 3.4 terms (see :mod:`hiltime.model.eq34`)
n_e n_d
=============  ==============================================================

When ``reply_seq == ctrl_tick``, ``T_r = (t_PD - t_PO) + D_q1 + T_e + d_rev + D_q2``
and ``T_r_tick = ... + D_q2_tick`` exactly (eq. 3.2 with D_q = D_q1 + D_q2), all in true time.
The columns and their definitions are those of :mod:`hiltime.schema` (``MODEL_COLUMNS``).

``controller_ticks`` (one entry per controller tick j): seq, t_BI_true, t_BI
(controller clock), t_BO_true, t_BO (controller clock), round_used (-1 none yet),
popped_round (-1 if empty), empty, rev_lost, plant_dropped, arrival_true (of
reply j at the plant host, -1 if lost), applied_tick (plant tick that popped
reply j, -1 if none).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ..schema import MODEL_COLUMNS

if TYPE_CHECKING:
    from .config import ModelConfig
    from .effects import CoreParams
    from .trace import Trace

#: The model's per-round columns (:data:`hiltime.schema.MODEL_COLUMNS`).
ROUND_COLUMNS = MODEL_COLUMNS
CTRL_COLUMNS = (
    "seq", "t_BI_true", "t_BI", "t_BO_true", "t_BO", "round_used", "popped_round", "empty",
    "rev_lost", "plant_dropped", "arrival_true", "applied_tick",
)


@dataclass
class ModelResult:
    """Per-round and per-controller-tick tables of one model run (see module docstring)."""

    rounds: dict[str, np.ndarray]
    controller_ticks: dict[str, np.ndarray]
    config: ModelConfig | None
    trace: Trace
    params: CoreParams | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_rounds(self) -> int:
        return len(self.rounds["round"])

    def to_pandas(self) -> pd.DataFrame:
        """The rounds table, one row per plant round."""
        return pd.DataFrame({c: self.rounds[c] for c in ROUND_COLUMNS})

    def controller_ticks_frame(self) -> pd.DataFrame:
        """The controller-ticks table, one row per controller tick."""
        return pd.DataFrame({c: self.controller_ticks[c] for c in CTRL_COLUMNS})

    def fates(self) -> np.ndarray:
        """Per round, exactly one of ``applied``, ``fwd_lost``, ``ctrl_dropped``,
        ``reply_lost`` (every reply carrying it lost or dropped) or ``pending``
        (still queued or in flight when the run ends)."""
        r = self.rounds
        c = self.controller_ticks
        out = np.full(self.n_rounds, "pending", dtype="<U12")
        j = r["ctrl_tick"]
        nc = len(c["seq"])
        # the replies carrying round k: tick j and the empty-read ticks right after it,
        # up to the next tick that popped a packet (next_pop)
        idx = np.where(c["popped_round"] >= 0, np.arange(nc), nc)
        next_pop = np.append(np.minimum.accumulate(idx[::-1])[::-1], nc)
        ok = ~(c["rev_lost"] | c["plant_dropped"])
        cum_ok = np.concatenate([[0], np.cumsum(ok)])
        popped = j >= 0
        jk = np.where(popped, j, 0)
        stop = next_pop[np.minimum(jk + 1, nc)]
        # a closed chain (a later tick popped a newer packet) whose replies all vanished
        vanished = popped & (stop < nc) & (cum_ok[stop] - cum_ok[jk] == 0)
        out[vanished] = "reply_lost"
        out[r["fwd_lost"]] = "fwd_lost"
        out[r["ctrl_dropped"]] = "ctrl_dropped"
        out[r["applied"]] = "applied"
        return out

    def summary(self) -> dict[str, Any]:
        """Counts and statistics (ns) of the run."""
        r = self.rounds
        c = self.controller_ticks
        applied = r["applied"]
        tr = r["T_r"][applied]

        def stats(x: np.ndarray) -> dict[str, float]:
            if len(x) == 0:
                return {"n": 0}
            return {
                "n": int(len(x)), "mean": float(np.mean(x)), "min": int(np.min(x)),
                "p50": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": int(np.max(x)),
            }

        fates = self.fates()
        return {
            "rounds": self.n_rounds,
            "controller_ticks": len(c["seq"]),
            "applied": int(applied.sum()),
            "fwd_lost": int(r["fwd_lost"].sum()),
            "ctrl_dropped": int(r["ctrl_dropped"].sum()),
            "rev_lost": int(c["rev_lost"].sum()),
            "plant_dropped": int(c["plant_dropped"].sum()),
            "plant_empty_reads": int(r["plant_empty"].sum()),
            "ctrl_empty_reads": int(c["empty"].sum()),
            "fates": {f: int((fates == f).sum()) for f in ("applied", "fwd_lost", "ctrl_dropped", "reply_lost", "pending")},
            "T_r": stats(tr),
            "D_q1": stats(r["D_q1"][r["D_q1"] >= 0]),
            "D_q2": stats(r["D_q2"][r["D_q2"] >= 0]),
        }
