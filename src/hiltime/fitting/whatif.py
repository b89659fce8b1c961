"""What-if: predict the latency under another buffer size or sample time (thesis ch. 5),
or with shorter process stalls or another policy after a stall.

The table shows, for each quantity, the measured value (when captures are given), the
fitted model's (current) and the predicted one; a fitted model that leaves a gap above
:data:`GAP_WARN` is warned about (its predictions carry what it misses).

Examples
--------
>>> from hiltime.model import ModelConfig
>>> w = whatif(ModelConfig(5_000_000, 5_000_000), 2000, seed=1, plant_period_ns=4_900_000)
>>> w.predicted["ctrl_dropped"] > w.current["ctrl_dropped"]
True
"""

from __future__ import annotations

import dataclasses
import html
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import AnalysisError, HiltimeWarning, InputFileError, ParameterError
from ..model import Distribution, ModelConfig
from ..model.effects import STALL_POLICIES, BufferDepth, Stall
from .observe import Observables
from .pieces import simulate_observables

STATS = ("T_r_median_ns", "T_r_p99_ns", "D_q1_mean_ns", "D_q2_mean_ns", "ctrl_dropped", "plant_dropped",
         "ctrl_empty", "plant_empty")
#: the rows in the rig's terms: (label, unit)
LABELS = {
    "T_r_median_ns": ("round-trip time T_r, median", "ms"),
    "T_r_p99_ns": ("round-trip time T_r, 99th percentile", "ms"),
    "D_q1_mean_ns": ("wait in the controller's receive buffer D_q1, mean", "ms"),
    "D_q2_mean_ns": ("wait in the plant's receive buffer D_q2, mean", "ms"),
    "ctrl_dropped": ("plant packets dropped at the controller's full buffer", "packets"),
    "plant_dropped": ("replies dropped at the plant's full buffer", "packets"),
    "ctrl_empty": ("controller ticks that found no new packet", "ticks"),
    "plant_empty": ("plant ticks that found no new reply", "ticks"),
}
#: a fitted model with a gap above this misses something: its predictions are doubtful
GAP_WARN = 0.02
STALL_HOSTS = ("plant", "controller", "both")


def describe_changes(changes: dict[str, Any], cfg: ModelConfig | None = None) -> list[str]:
    """The changes in the rig's terms, with units (and the current value when ``cfg`` is given)."""
    core = cfg.core_params() if cfg is not None else None
    out = []
    for k, v in changes.items():
        if v is None:
            continue
        if k == "plant_period_ns":
            was = f"{cfg.plant_period_ns / 1e6:.3f} ms -> " if cfg is not None else ""
            out.append(f"plant sample time {was}{v / 1e6:.3f} ms")
        elif k == "controller_period_ns":
            was = f"{cfg.controller_period_ns / 1e6:.3f} ms -> " if cfg is not None else ""
            out.append(f"controller sample time {was}{v / 1e6:.3f} ms")
        elif k == "plant_buffer":
            was = f"{core.plant_buffer} -> " if core is not None else ""
            out.append(f"plant receive buffer {was}{v} packets")
        elif k == "controller_buffer":
            was = f"{core.controller_buffer} -> " if core is not None else ""
            out.append(f"controller receive buffer {was}{v} packets")
        elif k == "stall_max_ns":
            out.append(f"process stalls ({changes.get('stall_host') or 'both'}) last at most {v / 1e6:.3f} ms")
        elif k == "stall_policy":
            what = "run back to back" if v == "catch-up" else "are dropped"
            out.append(f"after a stall ({changes.get('stall_host') or 'both'}) the missed ticks {what} ({v})")
    return out


def _change_stalls(effects: tuple[Any, ...], stall_max_ns: int | None, stall_policy: str | None,
                   stall_host: str | None) -> tuple[Any, ...]:
    if stall_max_ns is None and stall_policy is None:
        return effects
    host = stall_host or "both"
    if host not in STALL_HOSTS:
        raise ParameterError(f"--stall-host: must be one of {', '.join(STALL_HOSTS)}, got {host!r}")
    if stall_policy is not None and stall_policy not in STALL_POLICIES:
        raise ParameterError(f"--stall-policy: must be one of {', '.join(STALL_POLICIES)}, got {stall_policy!r}")
    if stall_max_ns is not None and stall_max_ns < 0:
        raise ParameterError(f"--stall-max: must be >= 0, got {stall_max_ns} ns")
    out = []
    hit = False
    for e in effects:
        if isinstance(e, Stall) and (host == "both" or e.host in (host, "both")):
            hit = True
            new = e
            if stall_policy is not None:
                new = dataclasses.replace(new, policy=stall_policy)
            if stall_max_ns is not None:
                cap = int(stall_max_ns)
                length = new.length
                if new.prob > 0:  # cap the drawn lengths: the distribution's body, clipped
                    draws = new.length.sample(np.random.default_rng(0), 4000)
                    length = Distribution.empirical(np.minimum(draws, cap))
                new = dataclasses.replace(new, length=length, events=tuple((i, min(n, cap)) for i, n in new.events))
            out.append(new)
        else:
            out.append(e)
    if not hit:
        raise ParameterError(f"--stall-max / --stall-policy: the model has no process stall on {host} "
                             "(diagnose names one when the captures show it)")
    return tuple(out)


def change_config(cfg: ModelConfig, *, controller_buffer: int | None = None, plant_buffer: int | None = None,
                  plant_period_ns: int | None = None, controller_period_ns: int | None = None,
                  stall_max_ns: int | None = None, stall_policy: str | None = None,
                  stall_host: str | None = None) -> ModelConfig:
    """``cfg`` with other buffer capacities or sample times, shorter stalls or another policy
    after a stall (``stall_host``: ``plant``, ``controller`` or ``both``, the default); an
    effective-capacity (``buffer-depth``) effect of the fitted model is replaced, not stacked.

    Examples
    --------
    >>> from hiltime.model import ModelConfig
    >>> cfg = ModelConfig(5_000_000, 5_000_000, effects=(Stall(host="plant", events=((10, 20_000_000),)),))
    >>> change_config(cfg, stall_max_ns=4_000_000, stall_policy="skip").effects[0].events
    ((10, 4000000),)
    """
    core = cfg.core_params()
    for name, v in (("--controller-buffer", controller_buffer), ("--plant-buffer", plant_buffer)):
        if v is not None and v < 1:
            raise ParameterError(f"{name}: buffer capacity must be >= 1, got {v}")
    for name, v in (("--plant-sample-time", plant_period_ns), ("--controller-sample-time", controller_period_ns)):
        if v is not None and v <= 0:
            raise ParameterError(f"{name}: sample time must be > 0, got {v} ns")
    effects = _change_stalls(tuple(e for e in cfg.effects if e.name != "buffer-depth"), stall_max_ns,
                             stall_policy, stall_host)
    pb = plant_buffer if plant_buffer is not None else core.plant_buffer
    cb = controller_buffer if controller_buffer is not None else core.controller_buffer
    return cfg.replace(
        plant_period_ns=plant_period_ns or cfg.plant_period_ns,
        controller_period_ns=controller_period_ns or cfg.controller_period_ns,
        plant_buffer=pb, controller_buffer=cb, effects=effects + (BufferDepth(plant=pb, controller=cb),),
    )


def latency_stats(obs: Observables) -> dict[str, float]:
    """T_r median/p99, D_q1/D_q2 means (ns), drops and empty reads of a simulated run."""
    def q(name: str, f: Any) -> float:
        v = obs.values[name]
        v = v[np.isfinite(v)]
        return float(f(v)) if v.size else float("nan")

    return {
        "T_r_median_ns": q("T_r", np.median),
        "T_r_p99_ns": q("T_r", lambda v: np.percentile(v, 99)),
        "D_q1_mean_ns": q("D_q1", np.mean),
        "D_q2_mean_ns": q("D_q2", np.mean),
        **{k: float("nan") if k in obs.unknown else float(obs.counts[k])  # the layout does not tell
           for k in ("ctrl_dropped", "plant_dropped", "ctrl_empty", "plant_empty")},
    }


@dataclass
class WhatIf:
    """Current against predicted latency.

    Attributes
    ----------
    changes : dict
        The options changed (ns, packets).
    current, predicted : dict of str -> float
        :data:`STATS`: ``T_r_median_ns``, ``T_r_p99_ns``, ``D_q1_mean_ns``,
        ``D_q2_mean_ns``, ``ctrl_dropped``, ``plant_dropped``, ``ctrl_empty``, ``plant_empty``
        (the same seed for both runs, so the difference is the change's).
    current_T_r, predicted_T_r : float64 arrays
        Per-round T_r (ns) for the figure.
    control : dict or None
        Only with a quadcopter run (:func:`predict_control_change`): the median latency in
        sample times, rise time and overshoot of the roll pulses, current and predicted.
    """

    changes: dict[str, Any]
    current: dict[str, float]
    predicted: dict[str, float]
    current_T_r: np.ndarray
    predicted_T_r: np.ndarray
    n_rounds: int
    control: dict[str, Any] | None = None
    #: the captures' own values of :data:`STATS` (None without captures)
    measured: dict[str, float] | None = None
    #: the gap of the fitted model against the captures (None when unknown)
    model_gap: float | None = None
    #: the changes in the rig's terms (``describe_changes``)
    described: list[str] | None = None
    #: HiltimeWarnings raised while analysing, fitting and predicting (``hiltime whatif`` fills it)
    warnings: list[str] = field(default_factory=list)

    def to_pandas(self) -> pd.DataFrame:
        return pd.DataFrame({"quantity": list(STATS), "label": [LABELS[k][0] for k in STATS],
                             "unit": [LABELS[k][1] for k in STATS],
                             "measured": [(self.measured or {}).get(k, np.nan) for k in STATS],
                             "current": [self.current[k] for k in STATS],
                             "predicted": [self.predicted[k] for k in STATS]})

    def to_dict(self) -> dict[str, Any]:
        rows = [{"quantity": k, "label": LABELS[k][0], "unit": LABELS[k][1],
                 "measured": _scaled(k, (self.measured or {}).get(k)), "model": _scaled(k, self.current[k]),
                 "predicted": _scaled(k, self.predicted[k])} for k in STATS]
        return {"changes": self.changes, "changes_described": self.described or describe_changes(self.changes),
                "rounds": self.n_rounds, "measured": _nulls(self.measured), "current": _nulls(self.current),
                "predicted": _nulls(self.predicted), "rows": rows, "model_gap": self.model_gap,
                "gap_threshold": GAP_WARN, "control": self.control, "warnings": list(self.warnings)}

    def warning(self) -> str | None:
        """The warning about a fitted model that leaves a gap above :data:`GAP_WARN`, or None."""
        if self.model_gap is None or self.model_gap <= GAP_WARN:
            return None
        return (f"the fitted model leaves a gap of {self.model_gap:.3f} against the captures (above {GAP_WARN}): "
                "it misses something they show (see `hiltime diagnose`), so the predictions are doubtful")

    def text(self) -> str:
        desc = self.described or describe_changes(self.changes)
        lines = ["what-if: " + "; ".join(desc)]
        if self.model_gap is not None:
            lines.append(f"model: gap {self.model_gap:.3f} against the captures "
                         f"({'above' if self.model_gap > GAP_WARN else 'within'} the {GAP_WARN} threshold)")
        w = max(len(f"{lab} ({u})") for lab, u in LABELS.values()) + 2
        lines.append(f"{'':{w}s}{'measured':>13s}{'model':>13s}{'predicted':>13s}")
        for k in STATS:
            label, unit = LABELS[k]
            vals = [(self.measured or {}).get(k), self.current[k], self.predicted[k]]
            if unit == "ms":
                cells = [f"{'n/a':>13s}" if v is None or not np.isfinite(v) else f"{v / 1e6:10.3f} ms" for v in vals]
            else:
                cells = [f"{'n/a':>13s}" if v is None or not np.isfinite(v) else f"{v:13.0f}" for v in vals]
            lines.append(f"{label + ' (' + unit + ')':{w}s}" + "".join(cells))
        if self.control is not None:
            c, p = self.control["current"], self.control["predicted"]

            def f(v: float | None, unit: str) -> str:
                return f"{'n/a':>13s}" if v is None else f"{v:10.3f} {unit:2s}"

            lines.append(f"{'control performance (SIL curve, roll pulses)':{w + 13}s}{'model':>13s}{'predicted':>13s}")
            lines.append(f"{'  median latency (sample times)':{w + 13}s}{c['latency_samples']:10.2f} Ts{p['latency_samples']:10.2f} Ts")
            lines.append(f"{'  rise time (s)':{w + 13}s}{f(c['rise_time_s'], 's')}{f(p['rise_time_s'], 's')}")
            lines.append(f"{'  overshoot (%)':{w + 13}s}{f(c['overshoot_pct'], '%')}{f(p['overshoot_pct'], '%')}")
            for label, d in (("model", c), ("predicted", p)):
                lines += [f"note: control ({label}): {n}" for n in d.get("notes", [])]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """A notebook's view: the changes, the model's gap, and the table of :meth:`text`."""
        rows = []
        for r in self.to_dict()["rows"]:
            cells = "".join(f"<td>{'n/a' if r[k] is None else (f'{r[k]:.3f}' if r['unit'] == 'ms' else f'{r[k]:.0f}')}</td>"
                            for k in ("measured", "model", "predicted"))
            rows.append(f"<tr><td>{html.escape(r['label'])} ({r['unit']})</td>{cells}</tr>")
        desc = "; ".join(self.described or describe_changes(self.changes))
        gap = "" if self.model_gap is None else f"<p>model: gap {self.model_gap:.3f} against the captures</p>"
        if self.control is not None:
            c, p = self.control["current"], self.control["predicted"]

            def v(x: float | None, unit: str) -> str:
                return "n/a" if x is None else f"{x:.3f} {unit}"

            for label, key, unit in (("median latency (sample times)", "latency_samples", "Ts"),
                                     ("roll pulse rise time", "rise_time_s", "s"),
                                     ("roll pulse overshoot", "overshoot_pct", "%")):
                rows.append(f"<tr><td>{label}</td><td></td><td>{v(c[key], unit)}</td><td>{v(p[key], unit)}</td></tr>")
        warned = "".join(f"<p>warning: {html.escape(x)}</p>" for x in self.warnings)
        return (f"<p>what-if: {html.escape(desc)}</p>{gap}<table><tr><th></th><th>measured</th><th>model</th>"
                f"<th>predicted</th></tr>{''.join(rows)}</table>{warned}")


def _nulls(d: dict[str, float] | None) -> dict[str, float | None] | None:
    """Unknown (NaN) as None: JSON has no NaN."""
    if d is None:
        return None
    return {k: (float(v) if v is not None and np.isfinite(v) else None) for k, v in d.items()}


def _scaled(k: str, v: float | None) -> float | None:
    """A row's value in its unit (ms or a count); None if unknown."""
    if v is None or not np.isfinite(v):
        return None
    return float(v) / 1e6 if LABELS[k][1] == "ms" else float(v)


def predict_control_change(w: WhatIf, trajectory: str | Path, plant_period_ns: int,
                           new_plant_period_ns: int | None = None) -> dict[str, Any]:
    """Rise time and overshoot of the roll pulses (thesis Fig. 4.2 / 4.11) at the current and
    the predicted latency: the median T_r in sample times read off the SIL curve
    (:func:`hiltime.quad.sil.sil_curve`, pulse amplitude from the trajectory's ``ref_roll``)."""
    from ..quad.params import QuadParams
    from ..quad.predict import onto_grid
    from ..quad.reference import PulseReference
    from ..quad.sil import sil_curve

    p = Path(trajectory)
    try:
        traj = pd.read_parquet(p, columns=["ref_roll"])
    except FileNotFoundError:
        raise InputFileError(f"{p}: no such file") from None
    except (KeyError, ValueError, OSError) as exc:
        raise AnalysisError(f"{p}: cannot read the roll reference: {exc}") from None
    ref = traj["ref_roll"].to_numpy(np.float64)
    amp = float(np.nanmax(np.abs(ref - ref[0]))) if ref.size else 0.0
    reference = PulseReference.roll(amplitude=amp if amp > 0 else 0.1)
    out: dict[str, Any] = {"amplitude_rad": amp}
    for label, tr, ts in (("current", w.current["T_r_median_ns"], plant_period_ns),
                          ("predicted", w.predicted["T_r_median_ns"], new_plant_period_ns or plant_period_ns)):
        lat = float(tr) / ts
        curve = sil_curve(QuadParams(sample_time_ns=int(ts)), latencies=tuple(range(1, 9)), reference=reference)
        at, notes = onto_grid(np.array([lat]), curve, what="the median latency")  # 0.9997 samples is latency 1: read there, with a note
        rise, over = curve.predict(at)
        out[label] = {"latency_samples": lat, "rise_time_s": _num(rise[0]), "overshoot_pct": _num(over[0])}
        if notes:
            out[label]["notes"] = notes
    return out


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def whatif(cfg: ModelConfig, n_rounds: int, seed: int = 1, *, measured: Observables | None = None,
           model_gap: float | None = None, **changes: Any) -> WhatIf:
    """Simulate ``cfg`` and the changed config (:func:`change_config`) with the same seed.

    ``measured``: the captures' observables (shown beside the model's); ``model_gap``: the
    fitted model's gap against them — above :data:`GAP_WARN` a :class:`HiltimeWarning` is raised.

    Examples
    --------
    >>> from hiltime.model import ModelConfig
    >>> w = whatif(ModelConfig(5_000_000, 5_000_000), 1000, controller_buffer=2)
    >>> sorted(w.current) == sorted(w.predicted)
    True
    """

    new = change_config(cfg, **changes)
    a = simulate_observables(cfg, n_rounds, seed)
    b = simulate_observables(new, n_rounds, seed)
    w = WhatIf(changes={k: v for k, v in changes.items() if v is not None}, current=latency_stats(a),
               predicted=latency_stats(b), current_T_r=a.values["T_r"], predicted_T_r=b.values["T_r"],
               n_rounds=n_rounds, measured=latency_stats(measured) if measured is not None else None,
               model_gap=model_gap, described=describe_changes(changes, cfg))
    msg = w.warning()
    if msg is not None:
        warnings.warn(msg, HiltimeWarning, stacklevel=2)
    return w
