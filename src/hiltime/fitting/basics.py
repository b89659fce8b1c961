"""What every model of a measurement shares, the thesis's base model, and how a model is judged.

:func:`estimate_basics` reads periods, declared buffers, the clock, the phase and the delivery
and execution bodies from a :class:`~hiltime.fitting.observe.Measurement`; :func:`base_model`
builds the thesis's model from them; :func:`evaluate` is the gap of a model's runs against the
measurement, with the replay terms of :mod:`.validate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ParameterError
from ..model import ClockModel, Distribution, ModelConfig
from .gap import Gap, count_term, replicated_gap, robust_sigma
from .observe import Measurement, Observables
from .pieces import delivery_body, exec_body, simulate_observables, tick_residuals, with_phase
from .stalls import plant_stalls
from .validate import replay


@dataclass
class Basics:
    """What every model of this measurement shares (see :func:`estimate_basics`)."""

    plant_period_ns: int
    controller_period_ns: int
    plant_buffer: int
    controller_buffer: int
    offset_ns: int
    drift_ppm: float
    osc0_ns: int
    delivery_fwd: Distribution
    delivery_rev: Distribution
    exec_plant: Distribution
    exec_controller: Distribution
    uncertainty: dict[str, Any] = field(default_factory=dict)


def estimate_basics(m: Measurement) -> Basics:
    """Periods, declared buffers, clock offset and mean drift, phase, delivery and execution bodies."""
    a = m.analysis
    fit = m.clock
    c = m.cols
    unc: dict[str, Any] = {}
    offset = int(fit.offset_at(np.int64(m.t0_ns)))
    # analytic OLS errors of the clock line from the spread of the forward delays
    po = c["t_PO"]
    ok = (po >= 0) & (c["d_fwd"] >= 0)
    sig = robust_sigma(c["d_fwd"][ok].astype(np.float64))
    t = po[ok].astype(np.float64)
    if t.size > 2 and t.std() > 0:
        unc["drift_ppm"] = float(sig / (math.sqrt(t.size) * t.std()) * 1e6)
        unc["offset_ns"] = float(sig / math.sqrt(t.size))
    rng = np.random.default_rng(12345)
    dfwd, se_f = delivery_body(m.obs.values["d_fwd"], rng)
    drev, se_r = delivery_body(m.obs.values["d_rev"], rng)
    unc["delivery_fwd"] = se_f
    unc["delivery_rev"] = se_r
    # plant execution: tick (t0 + k Tp, k past any ticks a stalled plant skipped) to send
    k = np.arange(len(po), dtype=np.int64) + plant_stalls(m)[2]
    pe = (po[po >= 0] - m.t0_ns - k[po >= 0] * m.plant_period_ns).astype(np.float64)
    pe = pe[pe >= 0]
    ep, _ = exec_body(pe)  # the body: late ticks are the plant's tick jitter
    if m.has_scope:
        ec, unc_ec = exec_body(m.ctrl_exec[m.ctrl_exec >= 0].astype(np.float64))
    else:  # bracketed by the captures (see observe._exec_without_scope)
        ec, unc_ec = Distribution.constant(m.exec_fill_ns), {}
    unc["exec_controller"] = unc_ec
    osc0, res = tick_residuals(m)
    unc["controller_phase_ns"] = float(robust_sigma(res) / math.sqrt(max(res.size, 1)))
    return Basics(
        plant_period_ns=m.plant_period_ns,
        controller_period_ns=m.controller_period_ns,
        plant_buffer=int(a.rig.plant.receive_buffer),
        controller_buffer=int(a.rig.controller.receive_buffer),
        offset_ns=offset,
        drift_ppm=float(fit.drift_ppm),
        osc0_ns=osc0,
        delivery_fwd=dfwd,
        delivery_rev=drev,
        exec_plant=ep,
        exec_controller=ec,
        uncertainty=unc,
    )


BASES = ("thesis", "no-drift")


def base_model(m: Measurement, basics: Basics | None = None, kind: str = "thesis") -> ModelConfig:
    """The thesis's assumptions: constant drift (``"no-drift"``: none), delivery times from a
    light-tailed (shifted-gamma) body, declared buffer sizes, FIFO reads, no loss.

    Examples
    --------
    >>> cfg = base_model(load_measurement("captures/sim-slow"))   # doctest: +SKIP
    """
    if kind not in BASES:
        raise ParameterError(f"--base: unknown base {kind!r} (known: {', '.join(BASES)}, or a model file)")
    b = basics if basics is not None else estimate_basics(m)
    cfg = ModelConfig(
        plant_period_ns=b.plant_period_ns,
        controller_period_ns=b.controller_period_ns,
        plant_buffer=b.plant_buffer,
        controller_buffer=b.controller_buffer,
        clock=ClockModel(offset_ns=b.offset_ns, drift_ppm=b.drift_ppm if kind == "thesis" else 0.0),
        delivery_fwd=b.delivery_fwd,
        delivery_rev=b.delivery_rev,
        exec_plant=b.exec_plant,
        exec_controller=b.exec_controller,
    )
    return with_phase(cfg, b.osc0_ns)


#: runs of the model the measurement is judged against (seeds ``seed + 500 i``)
REPLICATIONS = 2


def evaluate(cfg: ModelConfig, m: Measurement, seed: int = 1, reps: int = REPLICATIONS) -> Gap:
    """The gap between the measurement and ``reps`` or more simulations of ``cfg`` (seeds ``seed``,
    ``seed + 500`` ...), judged against their spread (:func:`hiltime.fitting.gap.replicated_gap`:
    a history-dependent state that one run has and another lacks is not a missing effect; more
    runs are drawn while the runs disagree on such a term),
    with the replay terms (:func:`hiltime.fitting.validate.replay`) added."""
    reps = max(int(reps), 1)
    sims = [simulate_observables(cfg, m.n_rounds, seed + 500 * i, m.has_scope) for i in range(reps)]
    drawn = [reps]

    def more() -> Observables:
        drawn[0] += 1
        return simulate_observables(cfg, m.n_rounds, seed + 500 * (drawn[0] - 1), m.has_scope)

    gap = replicated_gap(m.obs, sims, m.plant_period_ns, more=more if reps > 1 else None)
    rep = replay(m, cfg)
    for name, k in rep.mismatch.items():
        gap.terms[f"replay:{name}"] = count_term(k, 0)
        gap.detail[f"replay:{name}"] = {"mismatched": k, "compared": rep.compared[name]}
    gap.value = float(np.mean(list(gap.terms.values())))
    return gap


__all__ = ["BASES", "REPLICATIONS", "Basics", "base_model", "estimate_basics", "evaluate"]
