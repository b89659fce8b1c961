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

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Unpack

from .analysis import Analysis, ScopeOptions, analyze
from .errors import AnalysisError, InputFileError, ParameterError
from .inputs import VALIDATE_AUTO_MAX_ROUNDS, Inputs
from .units import parse_duration_ns
from .warnlog import collect_warnings

if TYPE_CHECKING:
    # the later stages (model fit, validation, control prediction) load scipy, SimPy and the
    # quadcopter model (~2 s): each stage imports its modules when it runs, so that
    # `analyze --json` of a long capture (no validation) does without them
    from .fitting import FittedModel, Ledger
    from .fitting.observe import Measurement
    from .fitting.validate import Validation
    from .fitting.whatif import WhatIf
    from .model import ModelConfig
    from .quad.predict import ControlPrediction

__all__ = ["VALIDATE_AUTO_MAX_ROUNDS", "check_validate", "control_prediction", "diagnose", "fit", "measure", "predict",
           "run", "trajectory_of", "validation", "wants_validation", "whatif", "whatif_changes"]

Progress = Callable[[str], object]
#: A duration as ``hiltime``'s options take it: text with a unit (``"4.9ms"``) or a number of seconds.
Duration = str | float | int
#: The model a what-if starts from: a model file, a config, or None (fitted to the captures).
ModelSource = str | Path | None


def _say(progress: Progress | None, what: str) -> None:
    if progress is not None:
        progress(what)


def check_validate(inputs: Inputs, validate: bool | None, diagnose: bool = False) -> None:
    """Refuse ``validate=True`` or ``diagnose=True`` without both captures (before any work)."""
    if validate and (inputs.plant is None or inputs.controller is None):
        raise ParameterError("--validate: fitting and validating the model needs both captures (plant and controller)")
    if diagnose and (inputs.plant is None or inputs.controller is None):
        raise ParameterError("--diagnose: naming the effects the model misses needs both captures (plant and controller)")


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
    control: bool | None = None,
    diagnose: bool = False,
    base: str | Path | ModelConfig = "thesis",
    seed: int = 1,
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
    control : bool, optional
        Predict the control performance from the latency (None: when the directory has a
        quadcopter trajectory; True: it must have one).
    diagnose : bool
        Also name the effects the ``base`` model misses (``Analysis.diagnosis``; the summary's
        ``diagnosis`` and page 1 of the report quote their words).
    base, seed
        The diagnosis's base model (as :func:`diagnose`'s) and the seed of its simulations.
    backend : {"native", "scapy", "pyshark"}
        The capture reader.
    progress : callable, optional
        Called with a line per stage.
    **scope
        :func:`hiltime.analysis.analyze`'s ``scope_*`` options.

    Returns
    -------
    Analysis
        With ``control``, ``validation`` and ``diagnosis`` set where those stages ran; their
        warnings in ``warnings``.
    """
    check_validate(inputs, validate, diagnose)
    if not diagnose and not (isinstance(base, str) and base == "thesis"):
        raise ParameterError("--base: give --diagnose too (the base model is the diagnosis's)")
    if control and inputs.directory is None:
        raise ParameterError("control prediction: give the quadcopter run's directory (its trajectory.parquet)")
    traj = trajectory_of(inputs, required=bool(control)) if control is not False else None
    cfg, name = _base(base) if diagnose else ("thesis", "thesis")
    a = analyze(inputs.plant, inputs.controller, inputs.rig, inputs.scope, backend=backend,
                progress=progress, **scope)
    with collect_warnings(a.warnings):  # doubts of the later stages go into the same summary
        if traj is not None:
            _say(progress, "predicting control performance from the latency")
            a.control = predict(a, inputs)
        if wants_validation(a, inputs, validate):
            _say(progress, "fitting the latency model and validating it")
            a.validation = validation(a, source=inputs.source)
        if diagnose:
            _say(progress, f"naming the effects the {name} model misses")
            a.diagnosis = _diagnose(a, inputs, cfg, name, seed)
    return a


def _base(base: str | Path | ModelConfig) -> tuple[str | ModelConfig, str]:
    """The diagnosis's base model and its name (a model file is read here: refused before the work)."""
    from .fitting import load_model
    from .fitting.basics import BASES
    from .model import ModelConfig

    if isinstance(base, ModelConfig):
        return base, "(a ModelConfig)"
    if str(base) in BASES:
        return str(base), str(base)
    return load_model(base), str(base)


def _diagnose(a: Analysis, inputs: Inputs, cfg: str | ModelConfig, name: str, seed: int) -> Ledger:
    from .fitting import diagnose as diagnose_measurement
    from .fitting.observe import measurement_from_analysis

    led = diagnose_measurement(measurement_from_analysis(a, source=inputs.source), base=cfg, seed=seed)
    led.base = name
    return led


def trajectory_of(inputs: Inputs, trajectory: str | Path | None = None, *, required: bool = False) -> Path | None:
    """The quadcopter run's trajectory: ``trajectory`` (must exist), else DIR/trajectory.parquet
    when there is one (``required``: a one-line error when there is none)."""
    if trajectory is not None:
        t = Path(trajectory)
        if not t.is_file():
            raise InputFileError(f"{t}: no such file (--trajectory)")
        return t
    if inputs.directory is None:
        if required:
            raise ParameterError("with two captures, give the run's trajectory with --trajectory FILE")
        return None
    t = inputs.directory / "trajectory.parquet"
    if t.is_file():
        return t
    if required:
        raise InputFileError(f"{t}: no such file (a quadcopter run of `hiltime rig run --mode quadcopter` has one)")
    return None


def control_prediction(inputs: Inputs, *, trajectory: str | Path | None = None,
                       latencies: str | Sequence[int] = "1..12", backend: str = "native") -> ControlPrediction:
    """Each roll pulse's rise time and overshoot predicted from its measured latency: ``hiltime
    control predict``'s computation (the SIL curve at ``latencies``, in samples).

    The prediction's ``warnings`` holds every HiltimeWarning of the analysis and the prediction."""
    from .quad.predict import predict_control
    from .quad.sil import parse_latencies

    traj = trajectory_of(inputs, trajectory, required=True)
    assert traj is not None  # required
    if isinstance(latencies, str):
        lats = tuple(parse_latencies(latencies))
    else:
        lats = tuple(parse_latencies(",".join(str(int(n)) for n in latencies)))
    caught: list[str] = []
    with collect_warnings(caught):
        a = analyze(inputs.plant, inputs.controller, inputs.rig, None, backend=backend)
        pred = predict_control(inputs.directory, a, trajectory=traj, latencies=lats)
    pred.warnings[:] = caught
    return pred


def _duration(value: Duration | None, option: str, *, zero: bool) -> int | None:
    if value is None:
        return None
    try:
        v = parse_duration_ns(str(value))
    except ValueError:
        raise ParameterError(f"{option}: not a duration: {value!r} (e.g. 4.9ms, 500us, or seconds)") from None
    if v < 0 or (v == 0 and not zero):
        raise ParameterError(f"{option}: must be {'>= 0' if zero else '> 0'}, got {value!r}")
    return v


def whatif_changes(*, controller_buffer: int | None = None, plant_buffer: int | None = None,
                   plant_sample_time: Duration | None = None, controller_sample_time: Duration | None = None,
                   stall_max: Duration | None = None, stall_policy: str | None = None,
                   stall_host: str | None = None) -> dict[str, int | str | None]:
    """The changes of a what-if in the model's terms (ns, packets), each checked (one line naming
    the option); at least one must be given.

    Examples
    --------
    >>> whatif_changes(plant_sample_time="4.9ms")["plant_period_ns"]
    4900000
    """
    for option, v in (("--controller-buffer", controller_buffer), ("--plant-buffer", plant_buffer)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise ParameterError(f"{option}: buffer capacity must be an integer >= 1, got {v!r}")
    changes: dict[str, int | str | None] = {
        "controller_buffer": controller_buffer,
        "plant_buffer": plant_buffer,
        "plant_period_ns": _duration(plant_sample_time, "--plant-sample-time", zero=False),
        "controller_period_ns": _duration(controller_sample_time, "--controller-sample-time", zero=False),
        "stall_max_ns": _duration(stall_max, "--stall-max", zero=True),
        "stall_policy": stall_policy,
    }
    if all(v is None for v in changes.values()):
        raise ParameterError("nothing to change: give --controller-buffer, --plant-buffer, --plant-sample-time, "
                             "--controller-sample-time, --stall-max or --stall-policy")
    from .fitting.whatif import STALL_HOSTS
    from .model.effects import STALL_POLICIES

    if stall_policy is not None and stall_policy not in STALL_POLICIES:  # refused before the fit, not after
        raise ParameterError(f"--stall-policy: must be one of {', '.join(STALL_POLICIES)}, got {stall_policy!r}")
    if stall_host is not None:
        if stall_host not in STALL_HOSTS:
            raise ParameterError(f"--stall-host: must be one of {', '.join(STALL_HOSTS)}, got {stall_host!r}")
        if stall_max is None and stall_policy is None:
            raise ParameterError("--stall-host: give --stall-max or --stall-policy too")
        changes["stall_host"] = stall_host
    return changes


def whatif(inputs: Inputs, changes: dict[str, int | str | None], *, model: ModelSource | ModelConfig = None,
           rounds: int | None = None, seed: int = 1, trajectory: str | Path | None = None,
           backend: str = "native", **scope: Unpack[ScopeOptions]) -> WhatIf:
    """The latency predicted under ``changes`` (:func:`whatif_changes`): ``hiltime whatif``'s computation.

    Parameters
    ----------
    inputs : Inputs
    changes : dict
        From :func:`whatif_changes`.
    model : path or ModelConfig, optional
        The model to change (default: the model fitted to the captures).
    rounds : int, optional
        Rounds to simulate (default: as many as the captures have; then the measured values
        are shown beside the model's).
    seed : int
        Seed of the fit and of both simulations (the same for the current and the changed model).
    trajectory : path, optional
        A quadcopter run's trajectory (default: DIR/trajectory.parquet when there is one): the
        roll pulses' rise time and overshoot at the current and the predicted latency.

    Returns
    -------
    WhatIf
        Its ``warnings`` hold every HiltimeWarning of the analysis, the fit and the prediction.
    """
    from .fitting import evaluate, fit_model, load_model
    from .fitting.whatif import predict_control_change
    from .fitting.whatif import whatif as whatif_model
    from .model import ModelConfig

    if rounds is not None and (isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 10):
        raise ParameterError(f"--rounds: need an integer of at least 10, got {rounds!r}")
    traj = trajectory_of(inputs, trajectory)
    caught: list[str] = []
    with collect_warnings(caught):  # every doubt of the analysis, the fit and the prediction: into whatif.json
        m = measure(inputs, "what-if", backend, **scope)
        if model is not None:
            cfg = model if isinstance(model, ModelConfig) else load_model(model)
            gap: float | None = evaluate(cfg, m, seed + 1000).value
        else:
            fm = fit_model(m, seed=seed)
            cfg, gap = fm.config, fm.gap
        n = rounds or m.n_rounds
        w = whatif_model(cfg, n, seed, measured=m.obs if n == m.n_rounds else None, model_gap=gap, **changes)
        if traj is not None:
            period = changes.get("plant_period_ns")
            w.control = predict_control_change(w, traj, cfg.plant_period_ns, period if isinstance(period, int) else None)
    w.warnings = caught
    return w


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

    cfg, name = _base(base)
    caught: list[str] = []
    with collect_warnings(caught):
        led = diagnose_measurement(measure(inputs, "diagnosis", backend, **scope), base=cfg, seed=seed)
    led.warnings = caught
    led.base = name
    return led
