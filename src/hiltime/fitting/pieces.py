"""The measured pieces every fitting stage builds on: delivery and execution bodies, the
controller's tick grid, the plant's lateness, and one model run observed as the analyzer would.

These depend on the measurement and the model only, so that :mod:`.basics`, :mod:`.stalls`,
:mod:`.catalog`, :mod:`.validate` and :mod:`.diagnose` can all build on them without a circle.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from ..model import Distribution, ModelConfig, generate_trace, run_engine
from .gap import robust_sigma, tail_threshold
from .observe import Measurement, Observables, observe_result

F64 = npt.NDArray[np.float64]


def bunched(arrival: npt.ArrayLike, tol_ns: int = 1_000) -> npt.NDArray[np.bool_]:
    """Arrivals within ``tol_ns`` of an earlier arrival's time (held up behind it on a FIFO wire)."""
    a = np.asarray(arrival, dtype=np.int64)
    out = np.zeros(a.size, bool)
    ok = np.flatnonzero(a >= 0)
    if ok.size < 2:
        return out
    x = a[ok]
    prev = np.maximum.accumulate(x)[:-1]
    out[ok[1:]] = x[1:] <= prev + tol_ns
    return out


def delivery_body(d: F64, rng: np.random.Generator | None = None, n_boot: int = 30) -> tuple[Distribution, dict[str, float]]:
    """A shifted gamma fitted by moments to the delivery times below the tail threshold,
    and the bootstrap standard errors of its parameters (ns)."""
    v = d[np.isfinite(d)]
    if v.size < 10:
        raise ParameterError("fit: fewer than 10 delivery times measured in one direction")
    thr = tail_threshold(v)
    body = v[v <= thr] if thr is not None else v

    def fit(x: F64) -> tuple[float, float, float]:
        lo = max(float(x.min()) - 1_000.0, 1.0)
        mean = float(x.mean())
        var = float(x.var())
        shape = (mean - lo) ** 2 / var if var > 0 else math.inf
        return lo, mean, shape

    lo, mean, shape = fit(body)
    if not math.isfinite(shape) or mean - lo < 1.0:
        return Distribution.constant(int(round(mean))), {"value": 0.0}
    dist = Distribution("shifted-gamma", (("min", round(lo)), ("mean", round(mean)), ("shape", round(shape, 4))))
    r = rng if rng is not None else np.random.default_rng(0)
    boots = np.array([fit(r.choice(body, body.size)) for _ in range(n_boot)])
    se = boots.std(axis=0)
    return dist, {"min": float(se[0]), "mean": float(se[1]), "shape": float(se[2])}


def exec_body(te: F64) -> tuple[Distribution, dict[str, float]]:
    """Normal(median, MAD sigma) of the execution times (the body without overruns)."""
    v = te[np.isfinite(te)]
    if v.size == 0:
        return Distribution.constant(0), {}
    med = float(np.median(v))
    s = robust_sigma(v)
    if s <= 0:
        return Distribution.constant(int(round(med))), {"value": float(v.std() / math.sqrt(v.size))}
    return Distribution("normal", (("mean", round(med)), ("std", round(s)))), {"mean": 1.2533 * s / math.sqrt(v.size)}


def step_free_local(m: Measurement, local_model_ns: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Controller-clock readings (model time) with the fitted clock's steps taken out."""
    x = np.asarray(local_model_ns, dtype=np.int64)
    fit = m.clock
    if not fit.steps or x.size == 0:
        return x
    ref = np.asarray(fit.to_ref(x + m.t0_ns), dtype=np.int64)
    out = x.copy()
    for st in fit.steps:
        out -= np.where(ref >= int(st.ref_time_ns), np.int64(int(st.size_ns)), np.int64(0))
    return out


def tick_residuals(m: Measurement) -> tuple[int, F64]:
    """(osc0, residuals): controller tick readings without steps minus the grid
    ``osc0 + j Tc``; ``osc0`` is the 1st percentile so that residuals (tick jitter) are >= 0."""
    osc = step_free_local(m, m.ctrl_tick_local)
    raw = osc - m.ctrl_seq * np.int64(m.controller_period_ns)
    if raw.size == 0:
        raise ParameterError("fit: no controller reply in the controller capture")
    osc0 = int(np.percentile(raw, 1))
    return osc0, (raw - osc0).astype(np.float64)


def plant_lateness(m: Measurement, cap: bool = True, grid_shift: npt.ArrayLike | None = None) -> npt.NDArray[np.int64]:
    """Per round, how late the plant's tick was, read from its send: the excess of
    ``t_PO - (t0 + k Tp)`` over its median where it exceeds the median by more than
    5 sigma (MAD, >= 5 us), else 0; with ``cap`` below half a period (what the model's
    tick jitter can represent; a stalled process catching up is later).  Unknown sends: 0.
    ``grid_shift``: per round, plant ticks skipped before it (a stalled plant that skips)."""
    po = m.cols["t_PO"]
    k = np.arange(po.size, dtype=np.int64)
    if grid_shift is not None:
        k = k + np.asarray(grid_shift, dtype=np.int64)
    ok = po >= 0
    out = np.zeros(po.size, np.int64)
    if not ok.any():
        return out
    r = (po[ok] - m.t0_ns - k[ok] * m.plant_period_ns).astype(np.float64)
    med = float(np.median(r))
    thr = med + 5.0 * max(robust_sigma(r), 5_000.0)
    late = np.where(r > thr, r - med, 0.0)
    if cap:
        late = np.minimum(late, m.plant_period_ns // 2 - 1)
    out[ok] = np.rint(late).astype(np.int64)
    return out


def with_phase(cfg: ModelConfig, osc0: int) -> ModelConfig:
    """Place controller tick 0 where the model's clock reads ``osc0`` (its first tick)."""
    phase = int(cfg.clock.oscillator_to_true(np.array([osc0], dtype=np.int64))[0])
    return cfg.replace(controller_phase_ns=phase)


def simulate_observables(cfg: ModelConfig, n_rounds: int, seed: int, has_scope: bool = True) -> Observables:
    """Run the model (fast engine) and observe it as the analyzer would."""
    res = run_engine(generate_trace(cfg, n_rounds, seed), cfg)
    return observe_result(res, has_scope=has_scope)


__all__ = ["bunched", "delivery_body", "exec_body", "plant_lateness", "simulate_observables", "step_free_local",
           "tick_residuals", "with_phase"]
