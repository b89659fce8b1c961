"""Validate a model against a capture pair: replay and stochastic comparison (drawn by :mod:`hiltime.report.fitfigures`).

- **Replay** (:func:`replay`): drive the model's queue core with the *measured* tick,
  send and arrival times (the clock fit maps controller times to plant time) and compare,
  round by round, with what the captures show: whether the controller used the round,
  T_r, D_q1, D_q2, drops and empty reads.  Only the buffer capacities and read policies
  are tested: everything random is taken from the measurement.
- **Stochastic** (:func:`validate`): simulate the model with its fitted distributions and
  compare distributions and the filtered sawtooth of dt_P and T_r (Fig. 4.10), with the
  terms of :mod:`hiltime.fitting.gap` (KS statistics above the noise floor, RMS of the
  filtered series) and the plain KS statistic and 1-Wasserstein distance of each quantity.

Examples
--------
>>> from hiltime.fitting import load_measurement, load_model   # doctest: +SKIP
>>> v = validate(load_measurement("captures/sim-slow"), load_model("fitted.json"))  # doctest: +SKIP
>>> v.replay.agreement["used"] > 0.99                          # doctest: +SKIP
True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.stats import wasserstein_distance

from ..model import ModelConfig, run_engine, trace_from_measurements
from ..model.trace import Trace
from ..schema import SETTLED_FATES
from .gap import VALIDATION_SERIES, Gap, compute_gap, ks_statistic, lowpass, series_term
from .observe import Measurement, Observables
from .pieces import plant_lateness, simulate_observables

I64 = npt.NDArray[np.int64]
TOLERANCE_NS = 20_000
#: an arrival this close to the reading host's tick may go either way (capture timestamps are
#: not the application's reads; the plant's ticks and the clock are estimated)
AMBIGUOUS_NS = 30_000
#: rounds of the moving mean of the series figures (1 s at 5 ms)
SERIES_WINDOW = 200


def replay_trace(m: Measurement) -> Trace:
    """The measured run as a model trace (true = plant time, origin t0); cached on ``m``."""
    if m.replay_cache is not None:
        return m.replay_cache  # type: ignore[no-any-return]
    c = m.cols
    fit = m.clock
    n = m.n_rounds
    tp = m.plant_period_ns

    k = np.arange(n, dtype=np.int64)
    tick = k * tp + plant_lateness(m, cap=False)  # a late send is a late tick (the process woke late)
    po = c["t_PO"]
    known = po >= 0
    exec_med = int(np.median(po[known] - m.t0_ns - tick[known])) if known.any() else 1
    tick = np.maximum.accumulate(tick - k) + k  # strictly increasing
    send = np.where(known, po - m.t0_ns, tick + exec_med)
    send = np.maximum(send, tick)
    pdl = c["t_PD"]
    lost = pdl < 0
    arr = np.where(lost, -1, np.asarray(fit.to_ref(np.where(lost, 0, pdl)), dtype=np.int64) - m.t0_ns)
    arr = np.where(lost, -1, np.maximum(arr, send + 1))
    # controller ticks: every seq from the first to the last, missing ones on the grid
    seq = m.ctrl_seq
    ct_ref = np.asarray(fit.to_ref(m.ctrl_tick_local + m.t0_ns), dtype=np.int64) - m.t0_ns
    cs_ref = np.asarray(fit.to_ref(m.ctrl_send_local + m.t0_ns), dtype=np.int64) - m.t0_ns
    full = np.arange(int(seq.max()) + 1, dtype=np.int64)
    ct = np.interp(full, seq, ct_ref).astype(np.int64)
    cs = np.interp(full, seq, cs_ref).astype(np.int64)
    ct[seq] = ct_ref
    cs[seq] = cs_ref
    steps = np.arange(ct.size, dtype=np.int64)
    ct = np.maximum.accumulate(ct - steps) + steps  # strictly increasing
    cs = np.maximum(cs, ct)
    ra = np.full(full.size, -1, np.int64)
    ra[seq] = m.rev_arrival
    rlost = ra < 0
    ra = np.where(rlost, -1, np.maximum(ra, cs + 1))
    tr = trace_from_measurements(plant_tick_ns=tick, plant_send_ns=send, fwd_arrival_ns=arr, fwd_lost=lost,
                                 ctrl_tick_ns=ct, ctrl_send_ns=cs, rev_arrival_ns=ra, rev_lost=rlost,
                                 controller_times="true")
    m.replay_cache = tr
    return tr


@dataclass
class Replay:
    """Round-by-round comparison of the replayed model with the captures.

    Attributes
    ----------
    agreement : dict of str -> float
        Fraction of comparable rounds that agree: ``used`` (the controller used the
        round, or not), ``T_r``, ``D_q1``, ``D_q2`` (within 20 us).  Not comparable: rounds
        with an unknown fate, and rounds whose timing is ambiguous
        (:func:`ambiguous_rounds`: an arrival within 30 us of the reader's tick).
    compared : dict of str -> int
        Number of comparable rounds per quantity.
    differ : dict of str -> list of [first, last]
        Round ranges (runs of disagreeing rounds, first 10) per quantity.
    counts : dict of str -> (measured, replayed)
        Controller drops, plant drops, controller / plant empty reads (measured None:
        the payload layout does not determine it).

    Quantities the payload layout cannot determine (``T_r`` and ``D_q2`` without the
    plant's ``consumed`` field) are not compared and absent from ``agreement``.
    """

    agreement: dict[str, float]
    compared: dict[str, int]
    differ: dict[str, list[list[int]]]
    counts: dict[str, tuple[int | None, int]]
    mismatch: dict[str, int]
    ambiguous: int = 0

    def to_pandas(self) -> pd.DataFrame:
        return pd.DataFrame({"quantity": list(self.agreement), "agreement": list(self.agreement.values()),
                             "compared": [self.compared[k] for k in self.agreement],
                             "mismatched": [self.mismatch[k] for k in self.agreement]})

    def to_dict(self) -> dict[str, Any]:
        return {"agreement": self.agreement, "compared": self.compared, "differ": self.differ,
                "ambiguous_rounds": self.ambiguous,
                "counts": {k: {"measured": a, "replayed": b} for k, (a, b) in self.counts.items()}}


def _near(arrival: I64, ticks: I64, eps: int) -> npt.NDArray[np.bool_]:
    if ticks.size == 0:
        return np.zeros(arrival.size, bool)
    i = np.clip(np.searchsorted(ticks, arrival), 1, max(ticks.size - 1, 1))
    d = np.minimum(np.abs(arrival - ticks[i - 1]), np.abs(ticks[np.minimum(i, ticks.size - 1)] - arrival))
    return np.asarray(d <= eps)


def ambiguous_rounds(tr: Trace, eps: int = AMBIGUOUS_NS) -> npt.NDArray[np.bool_]:
    """Rounds whose packet, or whose neighbours' packets, reached the controller host within
    ``eps`` of a controller tick, or whose first reply (seq = the round's controller tick
    after its arrival) reached the plant host within ``eps`` of a plant tick."""
    n = tr.n_rounds
    f = _near(tr.fwd_arrival_ns, tr.ctrl_tick_ns, eps) & ~tr.fwd_lost
    r = _near(tr.rev_arrival_ns, tr.plant_tick_ns, eps) & ~tr.rev_lost
    j = np.clip(np.searchsorted(tr.ctrl_tick_ns, tr.fwd_arrival_ns), 0, max(tr.n_ctrl - 1, 0))
    out = f.copy()
    out[1:] |= f[:-1]
    out[:-1] |= f[1:]
    if r.size:
        out |= r[j][:n]
    return out


def _runs(mask: npt.NDArray[np.bool_], limit: int = 10) -> list[list[int]]:
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return [[int(a), int(b)] for a, b in zip(starts[:limit], ends[:limit], strict=True)]


def replay(m: Measurement, cfg: ModelConfig) -> Replay:
    """Replay the measured times through the model's queue core (see the module docstring)."""
    tr = replay_trace(m)
    res = run_engine(tr, cfg)
    r = res.rounds
    c = m.cols
    fate = np.asarray(c["fate"]).astype(str)
    amb = ambiguous_rounds(tr)
    comparable = np.isin(fate, SETTLED_FATES) & ~amb
    meas_used = fate != "dropped_controller"
    sim_used = r["ctrl_tick"] >= 0
    sim_tr = r["T_r"]  # the analyzer's definitions (hiltime.schema)
    sim_dq2 = r["D_q2"]
    sim_dq1 = np.where(sim_used, r["D_q1"] + (0 if m.has_scope else r["T_e"]), -1)
    out_a: dict[str, float] = {}
    out_n: dict[str, int] = {}
    out_d: dict[str, list[list[int]]] = {}
    out_m: dict[str, int] = {}
    bad = comparable & (meas_used != sim_used)
    out_a["used"] = 1.0 - float(bad.sum()) / max(int(comparable.sum()), 1)
    out_n["used"] = int(comparable.sum())
    out_m["used"] = int(bad.sum())
    out_d["used"] = _runs(bad)
    unknown = m.obs.unknown  # what the payload layout cannot determine is not compared
    # rounds whose measured value must exist: applied ones (delivered ones where the plant
    # does not say what it applied)
    anchor = (c["T_r"] != -1) if "T_r" not in unknown else (fate == "delivered")
    for name, sim in (("T_r", sim_tr), ("D_q1", sim_dq1), ("D_q2", sim_dq2)):
        if name in unknown:
            continue
        mv = c[name]
        both = comparable & (mv != -1) & (sim != -1)
        either = comparable & ((mv != -1) | (sim != -1)) & anchor
        dif = (both & (np.abs(mv - sim) > TOLERANCE_NS)) | (either & ~both)
        denom = max(int(either.sum()), 1)
        out_a[name] = 1.0 - float(dif.sum()) / denom
        out_n[name] = int(either.sum())
        out_m[name] = int(dif.sum())
        out_d[name] = _runs(dif)
    cnt = m.analysis.timeline.counts
    ct = res.controller_ticks

    def measured(name: str) -> int | None:
        v = cnt.get(name)
        return None if v is None else int(v)

    counts = {
        "controller_buffer_drops": (measured("controller_buffer_drops"), int(r["ctrl_dropped"].sum())),
        "plant_buffer_drops": (measured("plant_buffer_drops"), int(ct["plant_dropped"].sum())),
        "controller_empty_reads": (int(m.obs.counts["ctrl_empty"]), int(ct["empty"][1:].sum())),
        "plant_empty_reads": (measured("plant_empty_reads"), int(r["plant_empty"].sum())),
    }
    return Replay(agreement=out_a, compared=out_n, differ=out_d, counts=counts, mismatch=out_m,
                  ambiguous=int(amb.sum()))


@dataclass
class Validation:
    """Replay plus stochastic comparison of one model with one measurement.

    Attributes
    ----------
    replay : Replay
    gap : Gap
        The gap of one simulation (see :mod:`hiltime.fitting.gap`).
    distances : dict of quantity -> {"ks": float, "wasserstein_ns": float}
        Plain two-sample KS statistic and 1-Wasserstein distance (ns) per quantity.
    series : dict of name -> float
        Bounded RMS distance of the low-pass filtered dt_P and T_r (Fig. 4.10) series.
    measured, simulated : Observables
        For the figures.
    """

    replay: Replay
    gap: Gap
    distances: dict[str, dict[str, float]]
    series: dict[str, float]
    measured: Observables
    simulated: Observables
    sample_time_ns: int

    def to_pandas(self) -> pd.DataFrame:
        return pd.DataFrame([{"quantity": k, **v} for k, v in self.distances.items()])

    def cdfs(self, name: str) -> dict[str, tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]:
        """``{"measured": (x_ns, p), "simulated": (x_ns, p)}``: the empirical CDF of ``name`` (known values)."""
        out = {}
        for label, obs in (("measured", self.measured), ("simulated", self.simulated)):
            x = np.sort(obs.values[name][np.isfinite(obs.values[name])])
            out[label] = (x, np.arange(1, x.size + 1) / max(x.size, 1))
        return out

    def filtered(self, name: str) -> dict[str, npt.NDArray[np.float64]]:
        """``{"measured": ..., "simulated": ...}``: ``name`` per round, 200-round moving mean (ns)."""
        return {"measured": lowpass(self.measured.values[name], "mean", SERIES_WINDOW),
                "simulated": lowpass(self.simulated.values[name], "mean", SERIES_WINDOW)}

    def to_dict(self) -> dict[str, Any]:
        return {"replay": self.replay.to_dict(), "gap": self.gap.value, "gap_terms": self.gap.terms,
                "distances": self.distances, "series": self.series}


def validate(m: Measurement, cfg: ModelConfig, seed: int = 7) -> Validation:
    """Replay and stochastic validation of ``cfg`` against ``m``."""

    rep = replay(m, cfg)
    sim = simulate_observables(cfg, m.n_rounds, seed, m.has_scope)
    gap = compute_gap(m.obs, sim, m.plant_period_ns)
    dist: dict[str, dict[str, float]] = {}
    for name in ("T_r", "D_q1", "D_q2", "dt_P", "d_fwd", "d_rev"):
        a, b = m.obs.values[name], sim.values[name]
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if a.size and b.size:
            dist[name] = {"ks": ks_statistic(a, b), "wasserstein_ns": float(wasserstein_distance(a, b))}
    series: dict[str, float] = {}
    for sname, (how, window, scale) in {"dt_P": ("mean", 200, None), **VALIDATION_SERIES}.items():
        t = series_term(m.obs.values[sname], sim.values[sname], how, window,
                        scale if scale is not None else float(m.plant_period_ns))
        if t is not None:
            series[sname] = t
    return Validation(replay=rep, gap=gap, distances=dist, series=series, measured=m.obs, simulated=sim,
                      sample_time_ns=m.plant_period_ns)
