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
from ..model import ModelConfig
from ..outdir import atomic_write_text
from .basics import estimate_basics
from .diagnose import diagnose
from .observe import Measurement

F64 = npt.NDArray[np.float64]
MODEL_FORMAT = "hiltime-model/1"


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
