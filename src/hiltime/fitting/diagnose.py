"""Diagnose what a model misses: greedy search over the catalog, with a ledger.

Start from a base model; simulate it and measure the gap
(:mod:`hiltime.fitting.gap`); let every catalog effect not yet in the model look for
evidence and propose fitted versions of itself; simulate each proposal; keep the one
with the smallest gap, re-judged on a fresh simulation (another seed: the choice
cannot profit from one seed's noise); accept it only if it lowers the gap by more
than the complexity penalty (``max(0.004, 15 % of the gap)``); refit (the searched
parameters of earlier steps — buffer capacities, read policy — are searched again in
the model with the new effect; the rest are measured directly and do not depend on the
other effects; the controller's phase is re-placed whenever the clock changes); repeat
until no candidate passes.  A remaining gap above :data:`UNEXPLAINED_GAP` is reported as an
unknown effect, with the terms and rounds where it shows.

Examples
--------
>>> from hiltime.fitting import load_measurement, diagnose   # doctest: +SKIP
>>> led = diagnose(load_measurement("captures/sim-slow"))      # doctest: +SKIP
>>> [s.effect for s in led.steps]                              # doctest: +SKIP
['delivery-tail']
"""

from __future__ import annotations

import html
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..model import ModelConfig
from ..outdir import atomic_write_text
from ..units import format_params
from .basics import Basics, base_model, estimate_basics, evaluate
from .catalog import CATALOG, Candidate, Context, Proposal
from .explain import describe_unknown, explain_step, unknown_sentence
from .gap import Gap, lowpass, where_series_differ
from .observe import Measurement, Observables
from .pieces import simulate_observables, with_phase

PENALTY_ABS = 0.004
PENALTY_REL = 0.15
UNEXPLAINED_GAP = 0.02
MAX_STEPS = 6


@dataclass
class LedgerStep:
    """One accepted effect: its fitted params, the evidence, the gap before and after."""

    effect: str
    params: dict[str, Any]
    evidence: str
    gap_before: float
    gap_after: float
    terms_before: dict[str, float]
    terms_after: dict[str, float]
    tried: list[dict[str, Any]] = field(default_factory=list)
    consistent: list[dict[str, Any]] = field(default_factory=list)
    refit: list[dict[str, Any]] = field(default_factory=list)
    #: named on decisive evidence although the gap does not resolve it (too few events)
    on_evidence: bool = False
    #: the finding in words (effect, evidence with numbers and units) and what to do about it
    explanation: str = ""
    remedy: str = ""
    #: every other proposal of this step, with the gap it would have given
    rejected: list[dict[str, Any]] = field(default_factory=list)
    detail_before: dict[str, Any] = field(default_factory=dict, repr=False)
    detail_after: dict[str, Any] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "effect": self.effect,
            "params": self.params,
            "explanation": self.explanation,
            "remedy": self.remedy,
            "evidence": self.evidence,
            "gap_before": round(self.gap_before, 6),
            "gap_after": round(self.gap_after, 6),
            "worst_terms_before": _top(self.terms_before),
            "worst_terms_after": _top(self.terms_after),
            "tried": self.tried,
            "refit": self.refit,
            "named_on_evidence": self.on_evidence,
            "rejected": self.rejected,
        }


def _host(r: dict[str, Any]) -> str:
    p = r.get("params") or {}
    bits = [str(p[k]) for k in ("host", "direction") if isinstance(p.get(k), str)]
    for k in ("controller", "plant"):
        if isinstance(p.get(k), int) and r.get("effect") == "buffer-depth":
            bits.append(f"{k} {p[k]}")
    return f" [{', '.join(bits)}]" if bits else ""


def _top(terms: dict[str, float], k: int = 4) -> dict[str, float]:
    items = sorted(terms.items(), key=lambda t: -t[1])[:k]
    return {n: round(v, 4) for n, v in items if v > 0}


@dataclass
class Ledger:
    """The result of :func:`diagnose`.

    Attributes
    ----------
    base : str
        ``"thesis"``, ``"no-drift"`` or the base model file.
    steps : list of LedgerStep
        The effects added, in order.
    gap_initial, gap_final : float
        Gap of the base model and of the final one (see :mod:`hiltime.fitting.gap`).
    unexplained : bool
        The final gap stays above :data:`UNEXPLAINED_GAP` and no candidate lowers it.
    where : dict
        When unexplained: the largest remaining terms and the round ranges where
        the filtered series differ most.
    config : ModelConfig
        The final model.
    """

    base: str
    steps: list[LedgerStep]
    gap_initial: float
    gap_final: float
    unexplained: bool
    where: dict[str, Any]
    config: ModelConfig
    terms_initial: dict[str, float] = field(default_factory=dict)
    terms_final: dict[str, float] = field(default_factory=dict)
    #: HiltimeWarnings raised while analysing and diagnosing (``hiltime diagnose`` fills it).
    warnings: list[str] = field(default_factory=list)
    #: the proposals of the last round, none of which was accepted, with the gap each would give
    rejected: list[dict[str, Any]] = field(default_factory=list)
    #: the measured and the final model's observables (for the figure; not in the JSON)
    observed: Observables | None = field(default=None, repr=False)
    simulated: Observables | None = field(default=None, repr=False)

    @property
    def threshold(self) -> float:
        """The gap above which an effect is called unexplained (:data:`UNEXPLAINED_GAP`)."""
        return UNEXPLAINED_GAP

    @property
    def named(self) -> list[str]:
        return [s.effect for s in self.steps]

    def filtered(self, name: str, window: int = 200) -> dict[str, npt.NDArray[np.float64]]:
        """``{"measured": ..., "final model": ...}``: ``name`` per round, ``window``-round moving
        mean (ns); empty without the observables (a ledger read back from JSON)."""
        if self.observed is None or self.simulated is None:
            return {}
        return {"measured": lowpass(self.observed.values[name], "mean", window),
                "final model": lowpass(self.simulated.values[name], "mean", window)}

    def to_dict(self) -> dict[str, Any]:
        return {
            "base": self.base,
            "steps": [s.to_dict() for s in self.steps],
            "gap_initial": round(self.gap_initial, 6),
            "gap_final": round(self.gap_final, 6),
            "unexplained": self.unexplained,
            "where": self.where,
            "terms_initial": _top(self.terms_initial, 8),
            "terms_final": _top(self.terms_final, 8),
            "model": self.config.to_dict(),
            "rejected": self.rejected,
            "warnings": list(self.warnings),
        }

    def summary(self) -> dict[str, Any]:
        """The diagnosis in a JSON summary (``hiltime analyze --diagnose``): the effects named, each
        with its finding in words and its remedy, the gaps, and where an unknown effect shows."""
        return {
            "base": self.base,
            "effects": self.named,
            "steps": [{"effect": s.effect, "explanation": s.explanation, "remedy": s.remedy,
                       "gap_before": round(s.gap_before, 6), "gap_after": round(s.gap_after, 6),
                       "named_on_evidence": s.on_evidence} for s in self.steps],
            "gap_initial": round(self.gap_initial, 6),
            "gap_final": round(self.gap_final, 6),
            "unexplained": self.unexplained,
            # what remains when unexplained: in words, and the largest terms of the gap
            "where": {"sentence": self.where["sentence"],
                      "terms": {k: round(float(v), 6) for k, v in self.where.get("terms", {}).items()}}
                     if self.where.get("sentence") else {},
        }

    def _repr_html_(self) -> str:
        """A notebook's view: each effect named with the gap it closes, its finding and its remedy."""
        rows = "".join(f"<tr><td>{i}</td><td>{html.escape(s.effect)}</td><td>{s.gap_before:.3f} &rarr; {s.gap_after:.3f}</td>"
                       f"<td>{html.escape(s.explanation)}</td><td>{html.escape(s.remedy)}</td></tr>"
                       for i, s in enumerate(self.steps, 1))
        verdict = (f"an unknown effect remains (gap {self.gap_final:.3f})" if self.unexplained
                   else "nothing is missing: the base model explains the captures" if not self.steps
                   else f"explained: final gap {self.gap_final:.3f}")
        remains = f"<p>{html.escape(str(self.where['sentence']))}</p>" if self.where.get("sentence") else ""
        table = ("<table><tr><th>step</th><th>effect</th><th>gap</th><th>finding</th><th>remedy</th></tr>"
                 + rows + "</table>") if self.steps else ""
        return (f"<p>diagnosis from the {html.escape(self.base)} model (gap {self.gap_initial:.3f}): "
                f"{verdict}</p>{table}{remains}")

    def to_pandas(self) -> pd.DataFrame:
        """One row per ledger step."""
        return pd.DataFrame([{"effect": s.effect, "gap_before": s.gap_before, "gap_after": s.gap_after,
                              "evidence": s.evidence, "params": json.dumps(s.params)} for s in self.steps])

    def write_json(self, path: str | Path) -> Path:
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2, default=str) + "\n")

    def text(self) -> str:
        """The ledger as printed by ``hiltime diagnose``."""
        lines = [f"base model: {self.base}; gap {self.gap_initial:.3f}"]
        if self.terms_initial:
            lines.append("  largest differences: " + ", ".join(f"{k} {v:.2f}" for k, v in _top(self.terms_initial).items()))
        for i, s in enumerate(self.steps, 1):
            how = "  (named on its evidence: too few events to move the gap)" if s.on_evidence else ""
            lines.append(f"step {i}: {s.effect}  gap {s.gap_before:.3f} -> {s.gap_after:.3f}{how}")
            if s.explanation:
                lines.append(f"  finding: {s.explanation}")
            if s.remedy:
                lines.append(f"  remedy: {s.remedy}")
            lines.append(f"  evidence: {s.evidence}")
            lines.append(f"  params: {format_params(s.params)}")
            for r in s.refit:
                lines.append(f"  refit {r['effect']}: {format_params(r['from'])} -> {format_params(r['to'])}")
            if s.rejected:
                lines.append("  rejected: " + "; ".join(f"{r['effect']}{_host(r)} (gap {r['gap']:.3f})"
                                                        for r in s.rejected[:4]))
        if self.rejected:
            lines.append("tried last and rejected (not lowering the gap by the penalty): "
                         + "; ".join(f"{r['effect']}{_host(r)} (gap {r['gap']:.3f})" for r in self.rejected[:5]))
        if not self.steps and not self.unexplained:
            lines.append("nothing is missing: the base model explains the captures (no effect named)")
        if self.unexplained:
            lines.append(f"an unknown effect remains: gap {self.gap_final:.3f} and no catalog effect explains it")
            if self.where.get("sentence"):
                lines.append(f"  {self.where['sentence']}")
            for k, v in self.where.get("terms", {}).items():
                lines.append(f"  {k}: {v:.3f}")
            for name, ranges in self.where.get("series", {}).items():
                for r in ranges:
                    lines.append(f"  {name}: rounds {r['rounds'][0]}-{r['rounds'][1]} differ by {r['difference_ns'] / 1e3:.0f} us")
        else:
            lines.append(f"final gap {self.gap_final:.3f}")
        return "\n".join(lines)


def _refit(ctx: Context, cfg: ModelConfig, gap: Gap, steps: list[LedgerStep], catalog: tuple[Candidate, ...],
           seed: int) -> tuple[ModelConfig, Gap]:
    """Re-search the parameters of earlier searched effects (buffer capacities, read policy)
    in the model with the newest effect; keep a change only if it lowers the gap."""
    by_name = {c.name: c for c in catalog}
    for st in steps[:-1]:
        cand = by_name.get(st.effect)
        if cand is None or not cand.searched:
            continue
        without = cand.remove(cfg)
        best: tuple[Proposal, Gap] | None = None
        for prop in cand.propose(ctx, without):
            g = evaluate(prop.config, ctx.m, seed + 1000)
            if best is None or g.value < best[1].value:
                best = (prop, g)
        if best is not None and best[1].value < gap.value - PENALTY_ABS and best[0].params != st.params:
            steps[-1].refit.append({"effect": st.effect, "from": st.params, "to": best[0].params})
            st.params = best[0].params
            cfg, gap = best[0].config, best[1]
            steps[-1].gap_after = gap.value
    return cfg, gap


def _present(c: Candidate, cfg: ModelConfig, named: list[str]) -> bool:
    return c.present(cfg) or (c.name in named and not c.repeatable)


def diagnose(
    m: Measurement,
    base: str | ModelConfig = "thesis",
    *,
    basics: Basics | None = None,
    seed: int = 1,
    catalog: tuple[Candidate, ...] = CATALOG,
    progress: Callable[[str], Any] | None = None,
) -> Ledger:
    """Find, one by one, the catalog effects that explain the gap (see the module docstring).

    Parameters
    ----------
    m : Measurement
    base : {"thesis", "no-drift"} or ModelConfig
        The starting model; a config (e.g. read with :func:`~hiltime.fitting.fit.load_model`)
        is used as is, with the controller's phase re-placed on the measurement.
    seed : int
        Seed of the selection simulations; the re-judging one uses ``seed + 1000``.

    Returns
    -------
    Ledger
    """
    b = basics if basics is not None else estimate_basics(m)
    if isinstance(base, ModelConfig):
        cfg = with_phase(base, b.osc0_ns)
        base_name = "model"
    else:
        cfg = base_model(m, b, base)
        base_name = base
    ctx = Context(m=m, basics=b)
    gap_judge = evaluate(cfg, m, seed + 1000)
    initial = gap_judge
    steps: list[LedgerStep] = []
    named: list[str] = []
    last_rejected: list[dict[str, Any]] = []
    for _ in range(MAX_STEPS):
        if gap_judge.value <= 1e-9:
            break
        best: tuple[Proposal, Gap] | None = None
        tried: list[dict[str, Any]] = []
        scored: list[tuple[Proposal, Gap]] = []
        for cand in catalog:
            if _present(cand, cfg, named):
                continue
            for prop in cand.propose(ctx, cfg):
                if progress is not None:
                    progress(f"trying {prop.effect} {prop.params}")
                g = evaluate(prop.config, m, seed)
                scored.append((prop, g))
                tried.append({"effect": prop.effect, "params": prop.params, "gap": round(g.value, 6)})
                if best is None or g.value < best[1].value:
                    best = (prop, g)
        if best is None:
            break
        prop, _ = best
        after = evaluate(prop.config, m, seed + 1000)
        on_evidence = False
        rejected = sorted(tried, key=lambda t: t["gap"])
        if gap_judge.value - after.value <= max(PENALTY_ABS, PENALTY_REL * gap_judge.value):
            # no proposal lowers the gap enough; one whose evidence the model cannot produce
            # at all (too few events for the gap to resolve) is named if it does not raise it
            decisive = sorted((s for s in scored if s[0].decisive), key=lambda s: s[1].value)
            last_rejected = rejected
            if not decisive:
                break
            prop = decisive[0][0]
            after = evaluate(prop.config, m, seed + 1000)
            if after.value > gap_judge.value + PENALTY_ABS:
                break
            on_evidence = True
        consistent = [s[0].params for s in scored
                      if s[0].effect == prop.effect and s[1].value <= best[1].value + PENALTY_ABS]
        steps.append(LedgerStep(effect=prop.effect, params=prop.params, evidence=prop.evidence,
                                gap_before=gap_judge.value, gap_after=after.value,
                                terms_before=gap_judge.terms, terms_after=after.terms,
                                tried=sorted(tried, key=lambda t: t["gap"])[:5], consistent=consistent,
                                on_evidence=on_evidence,
                                rejected=[t for t in rejected if t["params"] is not prop.params],
                                detail_before=gap_judge.detail, detail_after=after.detail))
        last_rejected = []
        named.append(prop.effect)
        cfg = prop.config
        gap_judge = after
        cfg, gap_judge = _refit(ctx, cfg, gap_judge, steps, catalog, seed)
    unexplained = gap_judge.value > UNEXPLAINED_GAP
    where: dict[str, Any] = {}
    sim = None
    if unexplained:

        sim = simulate_observables(cfg, m.n_rounds, seed + 1000, m.has_scope)
        sim2 = simulate_observables(cfg, m.n_rounds, seed + 2000, m.has_scope)
        desc = describe_unknown(m.obs, sim, gap_judge.terms, m.plant_period_ns, sim2=sim2)
        where = {
            "terms": dict(gap_judge.worst(5)),
            "series": {name: where_series_differ(m.obs, sim, name) for name in ("T_r", "dt_P", "offset")},
            "description": desc,
            "sentence": unknown_sentence(desc, gap_judge.value),
        }
    _explain(steps, m, b)
    return Ledger(base=base_name if isinstance(base, str) else "model", steps=steps, gap_initial=initial.value,
                  gap_final=gap_judge.value, unexplained=unexplained, where=where, config=cfg,
                  terms_initial=initial.terms, terms_final=gap_judge.terms, rejected=last_rejected,
                  observed=m.obs, simulated=sim)


def _explain(steps: list[LedgerStep], m: Measurement, b: Basics) -> None:
    """Fill each step's ``explanation`` and ``remedy`` (after the refits: final params)."""

    for st in steps:
        st.explanation, st.remedy = explain_step(
            st.effect, st.params, st.detail_before, st.detail_after, source=m.source, n_rounds=m.n_rounds,
            period_ns=m.plant_period_ns, terms_before=st.terms_before, terms_after=st.terms_after,
            declared={"plant": b.plant_buffer, "controller": b.controller_buffer})
