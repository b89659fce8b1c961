"""The public Python API: what the CLI does, as functions returning result objects.

Every function here is what one ``hiltime`` command computes, without its printing and
file writing: the command is a thin layer over it, so a result here equals the command's
output (``hiltime.analyze(d).summary`` is the JSON ``hiltime analyze d --json`` writes).
Bad input raises a :class:`~hiltime.errors.HiltimeError` subclass (one line); a doubtful
result issues :class:`~hiltime.errors.HiltimeWarning` and lists it in its ``warnings``.

Examples
--------
>>> import hiltime
>>> a = hiltime.analyze("captures/sim-slow")                 # doctest: +SKIP
>>> a.summary["clock"]["drift_ppm"]                          # doctest: +SKIP
-40.0
>>> a.rounds[["round", "T_r"]].head(2)                       # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from . import pipeline
from .analysis import Analysis, Progress
from .argtypes import SEED_MAX
from .campaign import Campaign, Sweep, run_batch, run_sweep
from .campaign.batch import Progress as BatchProgress
from .campaign.sweep import Progress as SweepProgress
from .campaign.sweep import (
    base_model,
    check_sweep,
    choose_heat_axes,
    grid_configs,
    parse_grid,
    write_sweep,
)
from .errors import ParameterError
from .fitting import FittedModel, Ledger
from .inputs import Inputs, resolve
from .interrupts import interruptible
from .io.capture import read_capture as _read_capture
from .io.scope import read_scope as _read_scope
from .keywords import check_keywords
from .model import ModelConfig
from .outdir import prepare_output_dir
from .pipeline import Duration

if TYPE_CHECKING:  # the what-if and the quadcopter load when called
    from .fitting.whatif import WhatIf
    from .quad.predict import ControlPrediction

__all__ = ["analyze", "batch", "diagnose", "fit", "inputs_of", "predict_control", "read_capture", "read_scope", "sweep",
           "whatif"]

#: The files ``hiltime sweep`` writes into its output directory.
SWEEP_FILES = ("sweep.parquet", "sweep.json", "sweep.html", "sweep.pdf")

#: :func:`hiltime.io.capture.read_capture`, its keywords checked (a misspelt one is an OptionError).
read_capture = check_keywords()(_read_capture)
#: :func:`hiltime.io.scope.read_scope`, its keywords checked.
read_scope = check_keywords()(_read_scope)

PathLike = str | os.PathLike[str]


def inputs_of(dir_or_plant: PathLike | None, controller: PathLike | None = None, *, rig: PathLike | None = None,
              scope: PathLike | None = None, no_scope: bool = False) -> Inputs:
    """The files a call names: a capture directory, or the plant's and the controller's capture.

    ``hiltime.analyze("run/")`` reads ``run/plant.pcap``, ``run/controller.pcap``,
    ``run/rig.toml`` (``rig=`` overrides it) and ``run/scope.csv`` when there is one (unless
    ``no_scope``); ``hiltime.analyze(plant, controller, rig=...)`` names the captures (either
    may be None: the other's share is still measured)."""
    if controller is None and dir_or_plant is not None and (rig is None or Path(dir_or_plant).is_dir()):
        return resolve([dir_or_plant], rig=rig, scope=scope, no_scope=no_scope)
    return resolve([dir_or_plant, controller], rig=rig, scope=scope, no_scope=no_scope)


@interruptible
@check_keywords()
def analyze(
    dir_or_plant: PathLike | None,
    controller: PathLike | None = None,
    *,
    rig: PathLike | None = None,
    scope: PathLike | None = None,
    no_scope: bool = False,
    validate: bool | None = None,
    control: bool | None = None,
    diagnose: bool = False,
    base: str | PathLike | ModelConfig = "thesis",
    seed: int = 1,
    backend: str = "native",
    scope_format: str | None = None,
    scope_semantics: str = "level",
    scope_channel: str | None = None,
    scope_threshold: float | None = None,
    scope_hysteresis: float | None = None,
    scope_min_glitch_ns: int | None = None,
    progress: Progress | None = None,
) -> Analysis:
    """Analyse a capture directory or pair: what ``hiltime analyze`` measures and reports.

    Parameters
    ----------
    dir_or_plant : path
        A capture directory (as ``hiltime simulate`` and ``hiltime rig run`` write it), or the
        plant's capture (then give ``controller`` and ``rig``).
    controller : path, optional
        The controller's capture.
    rig : path, optional
        The rig profile (default: DIR/rig.toml).
    scope : path, optional
        A scope CSV of the controller's GPIO (default: DIR/scope.csv when there is one).
    no_scope : bool
        Ignore DIR/scope.csv.
    validate : bool, optional
        Fit the latency model and validate it (default: for up to
        :data:`~hiltime.pipeline.VALIDATE_AUTO_MAX_ROUNDS` rounds with both captures).
    control : bool, optional
        Predict the control performance from the latency (``.control``; default: when the
        directory has a quadcopter run's ``trajectory.parquet``).
    diagnose : bool
        Also name the effects the ``base`` model misses (``.diagnosis``, a
        :class:`~hiltime.fitting.Ledger`; the summary's ``diagnosis`` and the report's first page
        give their words).
    base : {"thesis", "no-drift"}, path or ModelConfig
        The diagnosis's base model, as for :func:`diagnose`.
    seed : int
        Seed of the diagnosis's model simulations.
    backend : {"native", "scapy", "pyshark"}
        The capture reader.
    scope_format, scope_semantics, scope_channel, scope_threshold, scope_hysteresis, scope_min_glitch_ns
        How to read the scope CSV (``--scope-format`` ... of the command).
    progress : callable, optional
        Called with a line per stage.

    Returns
    -------
    Analysis
        ``.rounds`` (the ``--rounds-out`` table), ``.summary`` (the ``--json`` dict),
        ``.warnings``, ``.control`` and ``.validation`` (where those stages ran),
        ``.write_report(html=..., pdf=...)``; a notebook shows the findings.

    Raises
    ------
    HiltimeError
        A subclass naming the file and what is wrong with it.

    Examples
    --------
    >>> a = analyze("captures/sim-slow")              # doctest: +SKIP
    >>> a.summary["rounds"], len(a.rounds)            # doctest: +SKIP
    (12000, 12000)
    """
    _check_seed(seed)
    inp = inputs_of(dir_or_plant, controller, rig=rig, scope=scope, no_scope=no_scope)
    if not isinstance(base, ModelConfig):
        base = os.fspath(base)
    return pipeline.run(inp, validate=validate, control=control, diagnose=diagnose, base=base, seed=seed, backend=backend,
                        progress=progress, scope_format=scope_format,
                        scope_semantics=scope_semantics, scope_channel=scope_channel, scope_threshold=scope_threshold,
                        scope_hysteresis=scope_hysteresis, scope_min_glitch_ns=scope_min_glitch_ns)


@interruptible
@check_keywords()
def fit(dir_or_plant: PathLike | None, controller: PathLike | None = None, *, rig: PathLike | None = None,
        scope: PathLike | None = None, no_scope: bool = False, seed: int = 1) -> FittedModel:
    """Fit the latency model to a capture pair: what ``hiltime fit`` writes (``.save(path)`` writes it).

    Examples
    --------
    >>> fm = fit("captures/sim-slow")                 # doctest: +SKIP
    >>> round(fm.config.clock.drift_ppm)              # doctest: +SKIP
    -40
    """
    _check_seed(seed)
    return pipeline.fit(inputs_of(dir_or_plant, controller, rig=rig, scope=scope, no_scope=no_scope), seed=seed)


@interruptible
@check_keywords()
def diagnose(dir_or_plant: PathLike | None, controller: PathLike | None = None, *, rig: PathLike | None = None,
             scope: PathLike | None = None, no_scope: bool = False, base: str | PathLike | ModelConfig = "thesis",
             seed: int = 1) -> Ledger:
    """Name the effects the base model misses: ``hiltime diagnose``'s ledger.

    ``base`` is ``"thesis"``, ``"no-drift"``, a model file or a :class:`~hiltime.model.ModelConfig`.
    The ledger's ``.steps`` are the effects named in order; ``.to_dict()`` is the ``--json`` ledger.

    Examples
    --------
    >>> led = diagnose("captures/sim-stall")          # doctest: +SKIP
    >>> [s.effect for s in led.steps]                 # doctest: +SKIP
    ['stall']
    """
    _check_seed(seed)
    if not isinstance(base, ModelConfig):
        base = os.fspath(base)
    return pipeline.diagnose(inputs_of(dir_or_plant, controller, rig=rig, scope=scope, no_scope=no_scope),
                             base=base, seed=seed)


@interruptible
@check_keywords()
def whatif(
    dir_or_plant: PathLike | None,
    controller: PathLike | None = None,
    *,
    rig: PathLike | None = None,
    scope: PathLike | None = None,
    no_scope: bool = False,
    model: PathLike | ModelConfig | None = None,
    controller_buffer: int | None = None,
    plant_buffer: int | None = None,
    plant_sample_time: Duration | None = None,
    controller_sample_time: Duration | None = None,
    stall_max: Duration | None = None,
    stall_policy: str | None = None,
    stall_host: str | None = None,
    rounds: int | None = None,
    seed: int = 1,
    trajectory: PathLike | None = None,
) -> WhatIf:
    """Predict the latency under another buffer size or sample time, or other stalls: ``hiltime whatif``.

    The model fitted to the captures (or ``model``) and the model changed as asked are
    simulated with the same seed; the result shows, for T_r (median, p99), the queuing
    delays, drops and empty reads, the measured value, the model's and the predicted one.

    Parameters
    ----------
    dir_or_plant, controller, rig, scope, no_scope
        The captures, as for :func:`analyze`.
    model : path or ModelConfig, optional
        The model to change (default: fitted to the captures).
    controller_buffer, plant_buffer : int, optional
        Receive-buffer capacities (packets).
    plant_sample_time, controller_sample_time : str or float, optional
        Sample times: text with a unit (``"4.9ms"``) or seconds (``0.0049``).
    stall_max : str or float, optional
        Every process stall lasts at most this long (``0``: no stalls).
    stall_policy : {"catch-up", "skip"}, optional
        What a process does with the ticks a stall missed.
    stall_host : {"plant", "controller", "both"}, optional
        Whose stalls ``stall_max`` / ``stall_policy`` change (default both).
    rounds : int, optional
        Rounds to simulate (default: as many as the captures have).
    seed : int
    trajectory : path, optional
        A quadcopter run's trajectory (default: DIR/trajectory.parquet if there is one):
        ``.control`` then holds the roll pulses' response at the current and the predicted latency.

    Returns
    -------
    WhatIf
        ``.to_pandas()`` (one row per quantity), ``.to_dict()`` (``whatif.json``), ``.text()``,
        ``.warnings``; a notebook shows the table.

    Examples
    --------
    >>> w = whatif("captures/sim-slow", plant_sample_time="4.9ms")      # doctest: +SKIP
    >>> w.predicted["ctrl_dropped"] > w.current["ctrl_dropped"]          # doctest: +SKIP
    True
    """
    _check_seed(seed)
    changes = pipeline.whatif_changes(controller_buffer=controller_buffer, plant_buffer=plant_buffer,
                                      plant_sample_time=plant_sample_time, controller_sample_time=controller_sample_time,
                                      stall_max=stall_max, stall_policy=stall_policy, stall_host=stall_host)
    inp = inputs_of(dir_or_plant, controller, rig=rig, scope=scope, no_scope=no_scope)
    base = model if model is None or isinstance(model, ModelConfig) else os.fspath(model)
    traj = None if trajectory is None else Path(trajectory)
    return pipeline.whatif(inp, changes, model=base, rounds=rounds, seed=seed, trajectory=traj)


@interruptible
@check_keywords()
def predict_control(dir_or_plant: PathLike | None, controller: PathLike | None = None, *, rig: PathLike | None = None,
                    trajectory: PathLike | None = None, latencies: str | Sequence[int] = "1..12") -> ControlPrediction:
    """Each roll pulse's rise time and overshoot predicted from its measured latency: ``hiltime control predict``.

    ``latencies`` are the SIL curve's, in samples (``"1..12"``, ``"1,2,5"`` or a list).
    ``.to_pandas()`` is ``predict.csv``, ``.to_dict()`` ``predict.json``.

    Examples
    --------
    >>> p = predict_control("captures/rig-quadcopter")                  # doctest: +SKIP
    >>> p.to_dict()["pulses"]                                           # doctest: +SKIP
    20
    """
    inp = inputs_of(dir_or_plant, controller, rig=rig, no_scope=True)
    traj = None if trajectory is None else Path(trajectory)
    return pipeline.control_prediction(inp, trajectory=traj, latencies=latencies)


@check_keywords()
def batch(dirs: Sequence[PathLike], out: PathLike, *, diagnose: bool = False, seed: int = 1, force: bool = False,
          scheduler: str | None = None, workers: int | None = None, progress: BatchProgress | None = None) -> Campaign:
    """Analyze (and diagnose) many runs, each as a Dask task: ``hiltime batch DIR... --out C``.

    Each run is :func:`analyze` ``(DIR, validate=False, control=False, diagnose=diagnose)`` on a
    worker; the campaign directory ``out`` gets ``runs.parquet``, ``runs/<run>.json``,
    ``campaign.json``, ``campaign.html`` and ``.pdf`` (an earlier campaign there is resumed).
    Without ``scheduler`` a local cluster of ``workers`` processes runs it.

    Examples
    --------
    >>> c = batch(["captures/sim-fast", "captures/sim-slow"], "camp")     # doctest: +SKIP
    >>> c.to_pandas()[["run", "status", "drift_ppm"]]                     # doctest: +SKIP
    """
    _check_seed(seed)
    return run_batch([os.fspath(d) for d in dirs], os.fspath(out), scheduler=scheduler, workers=workers,
                     diagnose=diagnose, seed=seed, force=force, progress=progress)


@check_keywords()
def sweep(rig: PathLike | None = None, *, grid: str, model: PathLike | ModelConfig | None = None, replications: int = 3,
          rounds: int = 2000, seed: int = 1, axes: Sequence[str] | None = None, out: PathLike | None = None,
          force: bool = False, scheduler: str | None = None, workers: int | None = None,
          progress: SweepProgress | None = None) -> Sweep:
    """The latency model over a parameter grid x replications, as Dask tasks: ``hiltime sweep``.

    ``grid`` is ``"controller_buffer=1,2,4; plant_sample_time=4.9ms,5ms"``; the base model is
    ``hiltime simulate RIG``'s default or ``model``; replication ``r`` uses seed ``seed + r``.
    With ``out``, ``sweep.parquet``, ``.json``, ``.html`` and ``.pdf`` are written there
    (heatmaps over ``axes``); ``.to_pandas()`` is ``sweep.parquet``.

    Examples
    --------
    >>> sw = sweep("rigs/loopback.toml", grid="controller_buffer=1,2", rounds=500)   # doctest: +SKIP
    >>> sw.to_pandas().groupby("controller_buffer")["T_r_median_s"].mean()           # doctest: +SKIP
    """
    _check_seed(seed)
    grid_axes = parse_grid(grid)
    check_sweep(grid_axes, replications, rounds)
    choose_heat_axes(grid_axes, axes)  # a wrong axis refused before the work
    cfg = base_model(None if rig is None else os.fspath(rig), model if model is None or isinstance(model, ModelConfig) else os.fspath(model))
    grid_configs(cfg, grid_axes, rounds)  # every point's model checked before anything is written
    out_dir = prepare_output_dir(os.fspath(out), SWEEP_FILES, force) if out is not None else None  # refuses symlinks
    sw = run_sweep(cfg, grid_axes, replications=replications, rounds=rounds, seed=seed, heat_axes=axes,
                   scheduler=scheduler, workers=workers, progress=progress)
    if out_dir is not None:
        sw.written = write_sweep(sw, out_dir, force=True)
    return sw


def _check_seed(seed: int) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ParameterError(f"seed: must be an integer within 0..{SEED_MAX}, got {seed!r}")
