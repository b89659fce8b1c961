"""The analysis pipeline: analyze -> control prediction -> model fit and validation.

Each stage is a function returning a typed result, and :func:`run` chains them as
``hiltime analyze`` does: the measured timeline (:func:`hiltime.analysis.analyze`),
then, when the capture directory has a quadcopter trajectory, the control performance
predicted from the measured latency (``Analysis.control``), then, for captures of up to
:data:`VALIDATE_AUTO_MAX_ROUNDS` rounds with both sides (or when asked), the latency
model fitted to the captures and validated against them (``Analysis.validation``).
Every HiltimeWarning of the later stages lands in the same ``Analysis.warnings``.

Examples
--------
>>> from hiltime.inputs import resolve
>>> from hiltime import pipeline
>>> a = pipeline.run(resolve(["captures/sim-slow"]))        # doctest: +SKIP
>>> a.validation.gap                                       # doctest: +SKIP
0.05
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Unpack

from .analysis import Analysis, ScopeOptions, analyze
from .errors import AnalysisError, ParameterError
from .inputs import VALIDATE_AUTO_MAX_ROUNDS, Inputs
from .warnlog import collect_warnings

if TYPE_CHECKING:
    # the later stages (model fit, validation, control prediction) load scipy, SimPy and the
    # quadcopter model (~2 s): each stage imports its modules when it runs, so that
    # `analyze --json` of a long capture (no validation) does without them
    from .fitting import FittedModel, Ledger
    from .fitting.observe import Measurement
    from .fitting.validate import Validation
    from .model import ModelConfig
    from .quad.predict import ControlPrediction

__all__ = ["VALIDATE_AUTO_MAX_ROUNDS", "check_validate", "diagnose", "fit", "measure", "predict", "run", "validation",
           "wants_validation"]

Progress = Callable[[str], object]


def _say(progress: Progress | None, what: str) -> None:
    if progress is not None:
        progress(what)


def check_validate(inputs: Inputs, validate: bool | None) -> None:
    """Refuse ``validate=True`` without both captures (before any work)."""
    if validate and (inputs.plant is None or inputs.controller is None):
        raise ParameterError("--validate: fitting and validating the model needs both captures (plant and controller)")


def measure(inputs: Inputs, purpose: str, backend: str = "native", **scope: Unpack[ScopeOptions]) -> Measurement:
    """Analyse both captures and prepare them for fitting (:class:`~hiltime.fitting.observe.Measurement`).

    ``purpose`` names the caller in the error when a capture is missing ("fitting", "diagnosis")."""
    missing = [r for r, f in (("plant", inputs.plant), ("controller", inputs.controller)) if f is None]
    if missing:
        raise AnalysisError(f"{inputs.source}: {purpose} needs both captures (plant and controller); "
                            f"the {' and '.join(missing)} capture is missing")
    from .fitting.observe import measurement_from_analysis

    a = analyze(inputs.plant, inputs.controller, inputs.rig, inputs.scope, backend=backend, **scope)
    return measurement_from_analysis(a, source=inputs.source)


def predict(a: Analysis, inputs: Inputs) -> ControlPrediction | None:
    """The control performance predicted from the latency, when the directory has a trajectory."""
    d = inputs.directory
    if d is None or not (d / "trajectory.parquet").exists():
        return None
    from .quad.predict import predict_control

    return predict_control(d, a)


def wants_validation(a: Analysis, inputs: Inputs, validate: bool | None) -> bool:
    """``validate`` when given; else on for both captures, a clock, and at most
    :data:`VALIDATE_AUTO_MAX_ROUNDS` rounds."""
    if validate is not None:
        return validate
    return (a.timeline.n_rounds <= VALIDATE_AUTO_MAX_ROUNDS and a.clock is not None
            and inputs.plant is not None and inputs.controller is not None)


def validation(a: Analysis, source: str = "") -> Validation:
    """Fit the latency model to the analysed captures and validate it against them."""
    from .fitting import fit_model
    from .fitting.observe import measurement_from_analysis
    from .fitting.validate import validate

    m = measurement_from_analysis(a, source=source)
    return validate(m, fit_model(m).config)


def run(
    inputs: Inputs,
    *,
    validate: bool | None = None,
    backend: str = "native",
    progress: Progress | None = None,
    **scope: Unpack[ScopeOptions],
) -> Analysis:
    """Analyse ``inputs`` and run the later stages: ``hiltime analyze``'s computation.

    Parameters
    ----------
    inputs : Inputs
        From :func:`hiltime.inputs.resolve`.
    validate : bool, optional
        Fit and validate the model (None: see :func:`wants_validation`).
    backend : {"native", "scapy", "pyshark"}
        The capture reader.
    progress : callable, optional
        Called with a line per stage.
    **scope
        :func:`hiltime.analysis.analyze`'s ``scope_*`` options.

    Returns
    -------
    Analysis
        With ``control`` and ``validation`` set where those stages ran; their warnings in
        ``warnings``.
    """
    check_validate(inputs, validate)
    a = analyze(inputs.plant, inputs.controller, inputs.rig, inputs.scope, backend=backend,
                progress=progress, **scope)
    with collect_warnings(a.warnings):  # doubts of the later stages go into the same summary
        if inputs.directory is not None and (inputs.directory / "trajectory.parquet").exists():
            _say(progress, "predicting control performance from the latency")
            a.control = predict(a, inputs)
        if wants_validation(a, inputs, validate):
            _say(progress, "fitting the latency model and validating it")
            a.validation = validation(a, source=inputs.source)
    return a


def fit(inputs: Inputs, *, seed: int = 1, backend: str = "native", **scope: Unpack[ScopeOptions]) -> FittedModel:
    """Fit the latency model to both captures: ``hiltime fit``'s computation.

    The fitted model's ``warnings`` holds every HiltimeWarning of the analysis and the fit."""
    from .fitting import fit_model

    caught: list[str] = []
    with collect_warnings(caught):
        fm = fit_model(measure(inputs, "fitting", backend, **scope), seed=seed)
    fm.warnings = caught
    return fm


def diagnose(inputs: Inputs, *, base: str | Path | ModelConfig = "thesis", seed: int = 1, backend: str = "native",
             **scope: Unpack[ScopeOptions]) -> Ledger:
    """Name the effects the base model misses, one by one: ``hiltime diagnose``'s computation.

    Parameters
    ----------
    inputs : Inputs
    base : {"thesis", "no-drift"}, path or ModelConfig
        The base model: a name of :data:`hiltime.fitting.basics.BASES`, a model file, or a config.
    seed : int
        Seed of the model simulations.
    """
    from .fitting import diagnose as diagnose_measurement
    from .fitting import load_model
    from .fitting.basics import BASES
    from .model import ModelConfig

    cfg: str | ModelConfig
    if isinstance(base, ModelConfig):
        cfg, name = base, "(a ModelConfig)"
    elif str(base) in BASES:
        cfg = name = str(base)
    else:
        cfg, name = load_model(base), str(base)
    caught: list[str] = []
    with collect_warnings(caught):
        led = diagnose_measurement(measure(inputs, "diagnosis", backend, **scope), base=cfg, seed=seed)
    led.warnings = caught
    led.base = name
    return led
