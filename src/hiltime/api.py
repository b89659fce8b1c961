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
from pathlib import Path

from . import pipeline
from .analysis import Analysis, Progress
from .argtypes import SEED_MAX
from .errors import ParameterError
from .fitting import FittedModel, Ledger
from .inputs import Inputs, resolve
from .interrupts import interruptible
from .io.capture import read_capture
from .io.scope import read_scope
from .model import ModelConfig

__all__ = ["analyze", "diagnose", "fit", "inputs_of", "read_capture", "read_scope"]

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
def analyze(
    dir_or_plant: PathLike | None,
    controller: PathLike | None = None,
    *,
    rig: PathLike | None = None,
    scope: PathLike | None = None,
    no_scope: bool = False,
    validate: bool | None = None,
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
    inp = inputs_of(dir_or_plant, controller, rig=rig, scope=scope, no_scope=no_scope)
    return pipeline.run(inp, validate=validate, backend=backend, progress=progress, scope_format=scope_format,
                        scope_semantics=scope_semantics, scope_channel=scope_channel, scope_threshold=scope_threshold,
                        scope_hysteresis=scope_hysteresis, scope_min_glitch_ns=scope_min_glitch_ns)


@interruptible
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


def _check_seed(seed: int) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ParameterError(f"seed: must be an integer within 0..{SEED_MAX}, got {seed!r}")
