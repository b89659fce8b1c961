"""Estimate the latency model's parameters from a capture pair.

:func:`base_model` builds the thesis's model from a :class:`~hiltime.fitting.observe.Measurement`
(constant drift, light-tailed delivery, declared buffers, FIFO reads, no loss);
:func:`fit_model` adds every catalog effect the captures give evidence of and
returns a :class:`FittedModel` (config + uncertainties) that
``hiltime simulate --model FILE`` runs.

Examples
--------
>>> from hiltime.fitting import load_measurement, fit_model   # doctest: +SKIP
>>> fm = fit_model(load_measurement("captures/sim-slow"))     # doctest: +SKIP
>>> fm.config.clock.drift_ppm                                 # doctest: +SKIP
-179.98...
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import InputFileError, ParameterError
from ..model import ClockModel, Distribution, ModelConfig, generate_trace, run_engine
from ..outdir import atomic_write_text
from .gap import Gap, count_term, replicated_gap, robust_sigma, tail_threshold
from .observe import Measurement, Observables, observe_result

F64 = npt.NDArray[np.float64]
MODEL_FORMAT = "hiltime-model/1"


# ----------------------------------------------------------------- pieces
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
    from .stalls import plant_stalls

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


# ----------------------------------------------------------------- evaluation
def simulate_observables(cfg: ModelConfig, n_rounds: int, seed: int, has_scope: bool = True) -> Observables:
    """Run the model (fast engine) and observe it as the analyzer would."""
    res = run_engine(generate_trace(cfg, n_rounds, seed), cfg)
    return observe_result(res, has_scope=has_scope)


#: runs of the model the measurement is judged against (seeds ``seed + 500 i``)
REPLICATIONS = 2


def evaluate(cfg: ModelConfig, m: Measurement, seed: int = 1, reps: int = REPLICATIONS) -> Gap:
    """The gap between the measurement and ``reps`` or more simulations of ``cfg`` (seeds ``seed``,
    ``seed + 500`` ...), judged against their spread (:func:`hiltime.fitting.gap.replicated_gap`:
    a history-dependent state that one run has and another lacks is not a missing effect; more
    runs are drawn while the runs disagree on such a term),
    with the replay terms (:func:`hiltime.fitting.validate.replay`) added."""
    from .validate import replay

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


# ----------------------------------------------------------------- the fitted model
@dataclass
class FittedModel:
    """A model fitted to a capture pair.

    Attributes
    ----------
    config : ModelConfig
        The model (``hiltime simulate --model`` runs it).
    uncertainty : dict
        Standard errors (ns / ppm / probabilities), bootstrap for the delivery
        distributions, analytic for the rest; buffer capacities as the set of
        capacities consistent with the data.
    effects : list of dict
        The catalog effects added to the thesis base: name, params, evidence.
    empirical : dict
        Quantiles (0, 1, ..., 100 %) of the measured delivery times each way (ns).
    gap : float
        The gap (see :mod:`hiltime.fitting.gap`) of one simulation against the measurement.
    source : str
    t0_ns : int
        Epoch of plant tick 0 in the captures (model time = epoch - t0).
    unobserved : dict of str -> str
        What the captures' payload layout does not determine (e.g. ``T_r`` without the
        plant's ``consumed`` field) -> why: the model has it from its assumptions (the
        declared plant buffer, FIFO), no measurement tested it.
    """

    config: ModelConfig
    uncertainty: dict[str, Any]
    effects: list[dict[str, Any]]
    empirical: dict[str, list[float]]
    gap: float
    source: str = ""
    t0_ns: int = 0
    #: HiltimeWarnings raised while analysing and fitting (``hiltime fit`` fills it).
    warnings: list[str] = field(default_factory=list)
    unobserved: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": MODEL_FORMAT,
            "source": self.source,
            "t0_ns": int(self.t0_ns),
            "model": self.config.to_dict(),
            "uncertainty": self.uncertainty,
            "effects": self.effects,
            "empirical": self.empirical,
            "gap": self.gap,
            "warnings": list(self.warnings),
            "unobserved": dict(self.unobserved),
        }

    def save(self, path: str | Path) -> Path:
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2, default=_jsonable) + "\n")


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x).__name__)


def load_model(path: str | Path) -> ModelConfig:
    """Read a model file (as :meth:`FittedModel.save` writes it, or a bare
    :meth:`ModelConfig.to_dict` JSON object).

    Examples
    --------
    >>> load_model("fitted.json").plant_period_ns   # doctest: +SKIP
    5000000
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"{p}: no such model file")
    try:
        doc = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{p}: not a JSON model file: {exc}") from None
    if not isinstance(doc, dict):
        raise InputFileError(f"{p}: not a JSON model file: top level is not an object")
    model = doc.get("model", doc)
    try:
        return ModelConfig.from_dict(model)
    except ParameterError as exc:
        raise ParameterError(f"{p}: {exc}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise ParameterError(f"{p}: bad model: {exc}") from None


def empirical_quantiles(m: Measurement) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for name in ("d_fwd", "d_rev"):
        v = m.obs.values[name]
        v = v[np.isfinite(v)]
        out[name] = [float(x) for x in np.percentile(v, np.arange(101))] if v.size else []
    return out


def fit_model(m: Measurement, seed: int = 1) -> FittedModel:
    """Fit the full model: the thesis base plus every catalog effect with evidence that
    lowers the gap (the same greedy selection as :func:`hiltime.fitting.diagnose.diagnose`).

    Examples
    --------
    >>> fm = fit_model(load_measurement("captures/sim-slow"))   # doctest: +SKIP
    >>> fm.save("fitted.json")                                  # doctest: +SKIP
    """
    from .diagnose import diagnose

    basics = estimate_basics(m)
    led = diagnose(m, base="thesis", basics=basics, seed=seed)
    unc = dict(basics.uncertainty)
    cfg = led.config
    n = max(m.n_rounds, 1)
    if cfg.loss_fwd or cfg.loss_rev:
        unc["loss_fwd"] = math.sqrt(cfg.loss_fwd * (1 - cfg.loss_fwd) / n)
        unc["loss_rev"] = math.sqrt(cfg.loss_rev * (1 - cfg.loss_rev) / max(len(m.ctrl_seq), 1))
    for st in led.steps:
        if st.effect == "buffer-depth":
            unc["buffer_capacities_consistent"] = st.consistent
    for e in cfg.effects:  # binomial errors of the rates of spikes and overruns
        prob = getattr(e, "prob", None)
        if prob is not None:
            key = f"{e.name}:{getattr(e, 'direction', getattr(e, 'host', ''))}:prob"
            unc[key] = math.sqrt(prob * (1 - prob) / n)
    return FittedModel(
        config=cfg,
        uncertainty=unc,
        effects=[{"effect": s.effect, "params": s.params, "evidence": s.evidence} for s in led.steps],
        empirical=empirical_quantiles(m),
        gap=led.gap_final,
        source=m.source,
        t0_ns=m.t0_ns,
        unobserved=dict(m.analysis.timeline.layout.unknown()),
    )
