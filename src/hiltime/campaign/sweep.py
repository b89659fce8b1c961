"""``hiltime sweep``: the latency model on every grid point x replication, as Dask tasks.

A grid is ``'controller_buffer=1,2,4; plant_sample_time=4.9ms,5ms; drift_ppm=-200,0,200'``:
axes (:data:`AXES`) separated by ``;``, values by ``,``.  Every point of the product is
simulated ``replications`` times for ``rounds`` rounds.  Replication ``r`` uses seed
``seed + r`` at every point (common random numbers: the difference between two points is
the parameters', not the draws'), and each row records its seed, so any point can be
re-run alone (:func:`simulate_point`).

Examples
--------
>>> g = parse_grid("controller_buffer=1,2; drift_ppm=-200,0")
>>> [a.name for a in g], g[0].values
(['controller_buffer', 'drift_ppm'], (1, 2))
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from .. import __version__
from ..errors import HiltimeError, ParameterError
from ..model import ModelConfig
from ..rig import load_rig
from ..simoptions import ModelOptions
from ..units import parse_duration_ns
from .cluster import check_workers, dask_client, default_workers

if TYPE_CHECKING:
    from distributed import Client

#: Most tasks one sweep may ask for (points x replications).
MAX_TASKS = 100_000
#: Rounds per simulation: at least (statistics need some) and at most (a worker's memory).
MIN_ROUNDS, MAX_ROUNDS = 10, 5_000_000
MAX_REPLICATIONS = 10_000
#: Controller ticks one simulation may need (a controller much faster than the plant ticks many times a round).
MAX_TICKS = 20_000_000

#: Metrics of a row (seconds, or per 1,000 rounds).
METRICS = ("T_r_median_s", "T_r_p99_s", "D_q1_mean_s", "D_q2_mean_s", "ctrl_dropped_per_1000",
           "plant_dropped_per_1000", "ctrl_empty_per_1000", "plant_empty_per_1000")


@dataclass(frozen=True)
class AxisKind:
    """How an axis's values are read, stored and applied."""

    kind: str  # "int" (>= 1), "duration" (> 0 ns), "ppm", "probability", "time" (>= 0 ns)
    help: str


AXES: dict[str, AxisKind] = {
    "controller_buffer": AxisKind("int", "controller receive-buffer capacity (packets)"),
    "plant_buffer": AxisKind("int", "plant receive-buffer capacity (packets)"),
    "sample_time": AxisKind("duration", "sample time of both hosts"),
    "plant_sample_time": AxisKind("duration", "plant sample time"),
    "controller_sample_time": AxisKind("duration", "controller sample time"),
    "drift_ppm": AxisKind("ppm", "controller clock drift (ppm)"),
    "loss": AxisKind("probability", "wire-loss probability, both directions"),
    "loss_fwd": AxisKind("probability", "wire-loss probability plant -> controller"),
    "loss_rev": AxisKind("probability", "wire-loss probability controller -> plant"),
    "phase": AxisKind("time", "true time of the controller's first tick after the plant's"),
}


@dataclass(frozen=True)
class Axis:
    """One axis of the grid: its name and values (int ns for durations)."""

    name: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]

    @property
    def column(self) -> str:
        """Its column in ``sweep.parquet`` (durations in seconds: ``<name>_s``)."""
        return f"{self.name}_s" if AXES[self.name].kind in ("duration", "time") else self.name

    def stored(self, v: Any) -> Any:
        return v / 1e9 if AXES[self.name].kind in ("duration", "time") else v


def _value(axis: str, text: str) -> Any:
    kind = AXES[axis].kind
    where = f"--grid: {axis}: {text!r}"
    if kind == "int":
        try:
            v = int(text)
        except ValueError:
            raise ParameterError(f"{where}: not an integer") from None
        if v < 1:
            raise ParameterError(f"{where}: buffer capacity must be >= 1")
        return v
    if kind in ("duration", "time"):
        try:
            ns = parse_duration_ns(text)
        except ValueError:
            raise ParameterError(f"{where}: not a duration (e.g. 4.9ms, 5000us, 0.005)") from None
        if ns <= 0 and kind == "duration":
            raise ParameterError(f"{where}: sample time must be > 0")
        if ns < 0:
            raise ParameterError(f"{where}: must be >= 0")
        return ns
    try:
        f = float(text)
    except ValueError:
        raise ParameterError(f"{where}: not a number") from None
    if not math.isfinite(f):
        raise ParameterError(f"{where}: must be finite")
    if kind == "probability" and not 0.0 <= f < 1.0:
        raise ParameterError(f"{where}: loss probability must be in [0, 1)")
    if kind == "ppm" and f <= -1e6:
        raise ParameterError(f"{where}: drift <= -1e6 ppm stops the controller clock")
    return f


def parse_grid(text: str) -> list[Axis]:
    """``'a=1,2; b=4.9ms,5ms'`` -> axes, in the order given (raises :class:`ParameterError`).

    Examples
    --------
    >>> [a.values for a in parse_grid("plant_sample_time=4.9ms,5ms")]
    [(4900000, 5000000)]
    """
    axes: list[Axis] = []
    for part in text.split(";"):
        part = part.strip()
        if not part:
            continue
        name, eq, rest = part.partition("=")
        name = name.strip().replace("-", "_")
        if not eq:
            raise ParameterError(f"--grid: expected NAME=V1,V2,... in {part!r}")
        if name not in AXES:
            raise ParameterError(f"--grid: unknown parameter {name!r} (known: {', '.join(AXES)})")
        if any(a.name == name for a in axes):
            raise ParameterError(f"--grid: {name} given twice")
        texts = tuple(t.strip() for t in rest.split(",") if t.strip())
        if not texts:
            raise ParameterError(f"--grid: {name}: no values")
        values = tuple(_value(name, t) for t in texts)
        if len(set(values)) != len(values):
            raise ParameterError(f"--grid: {name}: a value is given twice")
        axes.append(Axis(name, values, texts))
    if not axes:
        raise ParameterError("--grid: no parameter given (e.g. --grid 'controller_buffer=1,2,4')")
    names = {a.name for a in axes}
    if "sample_time" in names and names & {"plant_sample_time", "controller_sample_time"}:
        raise ParameterError("--grid: sample_time sets both hosts' sample times; do not combine it with plant_/controller_sample_time")
    if "loss" in names and names & {"loss_fwd", "loss_rev"}:
        raise ParameterError("--grid: loss sets both directions; do not combine it with loss_fwd/loss_rev")
    return axes


def base_model(rig: str | Path | None = None, model: str | Path | ModelConfig | None = None) -> ModelConfig:
    """A sweep's base model: a model file (or config), or the one ``hiltime simulate RIG`` runs by default."""
    from ..fitting.fit import load_model
    from ..simulation import build_config

    if (rig is None) == (model is None):
        raise ParameterError("give either RIG.toml or --model FILE")
    if isinstance(model, ModelConfig):
        return model
    if model is not None:
        return load_model(model)
    assert rig is not None
    return build_config(ModelOptions(), load_rig(rig))[1]  # simulate's defaults


def apply_point(cfg: ModelConfig, point: dict[str, Any]) -> ModelConfig:
    """``cfg`` with a grid point's values (buffer and sample-time changes as ``hiltime whatif`` makes them).

    Examples
    --------
    >>> apply_point(ModelConfig(5_000_000, 5_000_000), {"drift_ppm": 100.0}).clock.drift_ppm
    100.0
    """
    from ..fitting.whatif import change_config

    change: dict[str, Any] = {}
    for k, arg in (("controller_buffer", "controller_buffer"), ("plant_buffer", "plant_buffer"),
                   ("plant_sample_time", "plant_period_ns"), ("controller_sample_time", "controller_period_ns")):
        if k in point:
            change[arg] = point[k]
    if "sample_time" in point:
        change["plant_period_ns"] = change["controller_period_ns"] = point["sample_time"]
    if change:
        cfg = change_config(cfg, **change)
    other: dict[str, Any] = {}
    if "drift_ppm" in point:
        other["clock"] = dataclasses.replace(cfg.clock, drift_ppm=float(point["drift_ppm"]))
    if "loss" in point:
        other["loss_fwd"] = other["loss_rev"] = float(point["loss"])
    for k in ("loss_fwd", "loss_rev"):
        if k in point:
            other[k] = float(point[k])
    if "phase" in point:
        other["controller_phase_ns"] = int(point["phase"])
    return cfg.replace(**other) if other else cfg


def _nan_none(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def simulate_point(cfg: ModelConfig, n_rounds: int, seed: int) -> dict[str, Any]:
    """One simulation: the metrics of a ``sweep.parquet`` row (:data:`METRICS`) and ``status``/``error``.

    Examples
    --------
    >>> m = simulate_point(ModelConfig(5_000_000, 5_000_000), 500, seed=3)
    >>> m["status"], m["T_r_median_s"] > 0
    ('ok', True)
    """
    from ..fitting.pieces import simulate_observables
    from ..fitting.whatif import latency_stats

    out: dict[str, Any] = dict.fromkeys(METRICS)
    try:
        st = latency_stats(simulate_observables(cfg, n_rounds, seed))
    except HiltimeError as exc:
        out.update(status="error", error=" ".join(str(exc).split()))
        return out
    per = 1000.0 / n_rounds
    out.update(
        T_r_median_s=_nan_none(st["T_r_median_ns"] / 1e9), T_r_p99_s=_nan_none(st["T_r_p99_ns"] / 1e9),
        D_q1_mean_s=_nan_none(st["D_q1_mean_ns"] / 1e9), D_q2_mean_s=_nan_none(st["D_q2_mean_ns"] / 1e9),
        ctrl_dropped_per_1000=st["ctrl_dropped"] * per, plant_dropped_per_1000=st["plant_dropped"] * per,
        ctrl_empty_per_1000=st["ctrl_empty"] * per, plant_empty_per_1000=st["plant_empty"] * per,
        status="ok", error="",
    )
    return out


@dataclass
class Sweep:
    """The result of :func:`run_sweep`: one row per point and replication."""

    axes: list[Axis]
    rows: list[dict[str, Any]]
    rounds: int
    replications: int
    seed: int
    base: ModelConfig
    heat_axes: tuple[str, ...] = ()
    interrupted: bool = False
    total: int = 0
    meta: dict[str, Any] = field(default_factory=dict)
    #: the files :func:`hiltime.sweep` wrote (with ``out``)
    written: list[Path] = field(default_factory=list)

    def to_pandas(self) -> pd.DataFrame:
        cols = ["point", "replication", "seed", *(a.column for a in self.axes), *METRICS, "status", "error"]
        df = pd.DataFrame([{c: r.get(c) for c in cols} for r in self.rows], columns=cols)
        for c in cols:
            if c in ("point", "replication", "seed") or (c in AXES and AXES[c].kind == "int"):
                df[c] = df[c].astype("Int64")
            elif c in ("status", "error"):
                df[c] = df[c].astype("string")
            else:
                df[c] = df[c].astype("Float64")
        return df


def grid_points(axes: Sequence[Axis]) -> list[dict[str, Any]]:
    """Every point of the grid (the last axis varies fastest)."""
    return [dict(zip([a.name for a in axes], combo, strict=True)) for combo in itertools.product(*(a.values for a in axes))]


def choose_heat_axes(axes: Sequence[Axis], wanted: Sequence[str] | None) -> tuple[str, ...]:
    """The two axes of the heatmaps: ``wanted``, or the first two with more than one value."""
    names = [a.name for a in axes]
    if wanted:
        w = [x.strip().replace("-", "_") for x in wanted if x.strip()]
        if len(w) != 2 or w[0] == w[1]:
            raise ParameterError(f"--axes: give two different grid parameters, e.g. --axes {','.join(names[:2]) or 'A,B'}")
        for x in w:
            if x not in names:
                raise ParameterError(f"--axes: {x!r} is not a parameter of --grid (it has: {', '.join(names)})")
        return (w[0], w[1])
    multi = [a.name for a in axes if len(a.values) > 1] or names[:1]
    return tuple(multi[:2])


def check_sweep(axes: Sequence[Axis], replications: int, rounds: int) -> None:
    if not 1 <= replications <= MAX_REPLICATIONS:
        raise ParameterError(f"--replications: must be in 1..{MAX_REPLICATIONS}, got {replications}")
    if not MIN_ROUNDS <= rounds <= MAX_ROUNDS:
        raise ParameterError(f"--rounds: must be in {MIN_ROUNDS}..{MAX_ROUNDS:,}, got {rounds}")
    n = math.prod(len(a.values) for a in axes) * replications
    if n > MAX_TASKS:
        raise ParameterError(f"--grid x --replications: {n:,} simulations, more than {MAX_TASKS:,}; split the sweep")


Progress = Callable[[int, int, int], Any]


def _describe(axes: Sequence[Axis], point: dict[str, Any]) -> str:
    return ", ".join(f"{a.name}={a.texts[a.values.index(point[a.name])]}" for a in axes)


def grid_configs(base: ModelConfig, axes: Sequence[Axis], rounds: int) -> tuple[list[dict[str, Any]], list[ModelConfig]]:
    """Every grid point and its model, each checked (raises :class:`ParameterError` naming the point)."""
    points = grid_points(axes)
    configs = []
    for i, pt in enumerate(points):
        try:
            cfg = apply_point(base, pt)
        except ParameterError as exc:
            raise ParameterError(f"--grid: point {i} ({_describe(axes, pt)}): {exc}") from None
        # a worker's memory follows the ticks simulated, not only the rounds
        ticks = rounds * cfg.plant_period_ns / cfg.controller_period_ns * (1 + max(cfg.clock.drift_ppm, 0.0) / 1e6)
        if ticks > MAX_TICKS:
            raise ParameterError(f"--grid: point {i} ({_describe(axes, pt)}): the controller would tick {ticks:,.0f} times "
                                 f"in {rounds:,} plant rounds, more than {MAX_TICKS:,}; use fewer --rounds or closer sample times")
        configs.append(cfg)
    return points, configs


def run_sweep(
    base: ModelConfig,
    axes: Sequence[Axis],
    *,
    replications: int,
    rounds: int,
    seed: int = 1,
    heat_axes: Sequence[str] | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
    client: Client | None = None,
) -> Sweep:
    """Simulate every grid point ``replications`` times as Dask tasks.

    Parameters
    ----------
    base
        The model every point starts from.
    axes
        From :func:`parse_grid`.
    replications, rounds, seed
        Replication ``r`` of every point runs ``rounds`` rounds with seed ``seed + r``.
    heat_axes
        Two axis names for the heatmaps (default: :func:`choose_heat_axes`).
    scheduler, workers, client
        As for :func:`hiltime.campaign.run_batch`.
    progress
        Called as ``progress(done, total, failed)``.

    Returns
    -------
    Sweep
    """

    check_workers(workers)
    check_sweep(axes, replications, rounds)
    heat = choose_heat_axes(axes, heat_axes)
    points, configs = grid_configs(base, axes, rounds)
    tasks = [(i, r) for i in range(len(points)) for r in range(replications)]
    rows: dict[tuple[int, int], dict[str, Any]] = {}
    interrupted = False

    def go(cl: Client) -> None:
        _run(cl, tasks, points, configs, axes, rounds, seed, rows, progress)

    if progress is not None:
        progress(0, len(tasks), 0)  # the sweep starts (the cluster may take a few seconds)
    try:
        if client is not None:
            go(client)
        else:
            n = workers if scheduler else min(workers or default_workers(), len(tasks))
            with dask_client(scheduler, n) as cl:
                go(cl)
    except KeyboardInterrupt:
        interrupted = True
    ordered = [rows[k] for k in sorted(rows)]
    meta = {"hiltime": __version__, "grid": {a.name: list(a.texts) for a in axes}, "replications": replications,
            "rounds": rounds, "seed": seed, "seeds": "replication r of every point: seed + r",
            "heat_axes": list(heat), "base_model": base.to_dict()}
    return Sweep(axes=list(axes), rows=ordered, rounds=rounds, replications=replications, seed=seed, base=base,
                 heat_axes=heat, interrupted=interrupted, total=len(tasks), meta=meta)


def _run(client: Client, tasks: list[tuple[int, int]], points: list[dict[str, Any]], configs: list[ModelConfig],
         axes: Sequence[Axis], rounds: int, seed: int, rows: dict[tuple[int, int], dict[str, Any]],
         progress: Progress | None) -> None:
    from distributed import as_completed

    tag = uuid.uuid4().hex[:8]
    futures = {}
    for i, r in tasks:
        fut = client.submit(simulate_point, configs[i], rounds, seed + r, key=f"hiltime-sweep-{i}-{r}-{tag}",
                            pure=False, retries=2)
        futures[fut] = (i, r)
    failed = 0
    try:
        for fut in as_completed(list(futures)):
            i, r = futures[fut]
            try:
                m = fut.result()
            except Exception as exc:  # noqa: BLE001 - lost on every try
                m = dict.fromkeys(METRICS)
                m.update(status="error", error=f"task failed on the cluster: {type(exc).__name__}: " + " ".join(str(exc).split()))
            fut.release()
            row: dict[str, Any] = {"point": i, "replication": r, "seed": seed + r}
            row.update({a.column: a.stored(points[i][a.name]) for a in axes})
            row.update(m)
            rows[(i, r)] = row
            failed += row["status"] != "ok"
            if progress is not None:
                progress(len(rows), len(tasks), failed)
    except BaseException:
        client.cancel(list(futures), force=True)
        raise


def write_sweep(sw: Sweep, out: Path, reports: bool = True, force: bool = False) -> list[Path]:
    """Write ``sweep.parquet``, ``sweep.json`` (and ``sweep.html``, ``sweep.pdf``) into ``out``, atomically."""
    from ._files import write_atomic, write_text_atomic

    df = sw.to_pandas()
    written = [write_atomic(out / "sweep.parquet", lambda t: df.to_parquet(t, index=False), force),
               write_text_atomic(out / "sweep.json", json.dumps({**sw.meta, "interrupted": sw.interrupted,
                                                                  "done": len(sw.rows), "total": sw.total}, indent=2) + "\n", force)]
    if reports and not sw.interrupted:
        from .report import write_sweep_reports

        written += write_sweep_reports(sw, out / "sweep.html", out / "sweep.pdf", force)
    return written
