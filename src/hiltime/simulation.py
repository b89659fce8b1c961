"""A synthetic capture pair with known truth: :func:`simulate`, what ``hiltime simulate`` writes.

The model options (:class:`~hiltime.simoptions.ModelOptions`: clock, network, hosts, in the
command's words) become a :class:`~hiltime.model.ModelConfig` (:func:`build_config`), or
change a model file's (:func:`apply_to_model`); :func:`hiltime.synth.simulate_to_dir`
runs the model and writes the captures, the scope CSV and the truth.

Examples
--------
>>> import hiltime
>>> sim = hiltime.simulate("rigs/loopback.toml", rounds=2000, seed=1, drift_ppm=-40)  # doctest: +SKIP
>>> round(hiltime.analyze(sim.out_dir).summary["clock"]["drift_ppm"])                  # doctest: +SKIP
-40
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

from .argtypes import SEED_MAX
from .errors import ParameterError
from .fitting.fit import load_model
from .keywords import check_keywords
from .model import ClockModel, Distribution, Effect, ModelConfig
from .model.effects import DeliveryTail
from .rig import RigProfile, load_rig
from .simoptions import (
    DEFAULT_START,
    MAX_BUFFER,
    MAX_ROUNDS,
    ModelOptions,
    OptionValue,
    parse_start_ns,
)
from .synth import SimulationOutput, SynthOptions, simulate_to_dir
from .units import parse_duration_ns

__all__ = ["apply_to_model", "build_config", "simulate"]

PathLike = str | os.PathLike[str]


def _duration(text: str, option: str) -> int:
    try:
        return parse_duration_ns(text)
    except ValueError as exc:
        raise ParameterError(f"{option}: {exc}") from None


def _dist(text: str, option: str) -> Distribution:
    try:
        return Distribution.parse(text)
    except ParameterError as exc:
        raise ParameterError(f"{option}: {exc}") from None


def _pairs_ns(items: tuple[str, ...], option: str) -> list[tuple[int, int]]:
    """``T:SIZE`` items (both durations) -> (t_ns, size_ns)."""
    return [(t, _duration(v, option)) for t, v in _split(items, option, "SIZE")]


def _pairs_ppm(items: tuple[str, ...], option: str) -> list[tuple[int, float]]:
    """``T:PPM`` items -> (t_ns, ppm)."""
    out: list[tuple[int, float]] = []
    for t, v in _split(items, option, "PPM"):
        try:
            out.append((t, float(v)))
        except ValueError:
            raise ParameterError(f"{option}: not a ppm value: {v!r}") from None
    return out


def _split(items: tuple[str, ...], option: str, second: str) -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    for item in items:
        t, sep, v = item.partition(":")
        if not sep:
            raise ParameterError(f"{option}: expected T:{second}, got {item!r}")
        t_ns = _duration(t, option)
        if t_ns < 0:
            raise ParameterError(f"{option}: time must be >= 0, got {item!r}")
        out.append((t_ns, v))
    return out


def _check_buffer(name: str, value: int | None) -> None:
    if value is not None and not 1 <= value <= MAX_BUFFER:
        raise ParameterError(f"--{name.replace('_', '-')}: buffer capacity must be within 1..{MAX_BUFFER:,}, got {value}")


def apply_to_model(cfg: ModelConfig, o: ModelOptions, model: str) -> ModelConfig:
    """A model file with model options: apply each given option to the model, or refuse it."""
    given = o.given
    refused = [k for k in ModelOptions.names() if k in given and k in ("sample_time", "spikes")]
    if refused:
        opt = "--" + refused[0].replace("_", "-")
        raise ParameterError(f"{opt}: cannot be applied to the model file {model} (its sample times and effects are the "
                             f"fitted ones): edit the model file, or drop --model")
    clock: dict[str, object] = {}
    if "drift_ppm" in given:
        clock["drift_ppm"] = o.drift_ppm
        if "drift_change" not in given and cfg.clock.drift_changes:
            raise ParameterError(f"--drift-ppm: the model file {model} has drift changes; give them with --drift-change "
                                 f"too, or edit the model file")
    if "offset" in given:
        clock["offset_ns"] = _duration(o.offset, "--offset")
    if "clock_step" in given:
        clock["steps"] = tuple(_pairs_ns(o.clock_step, "--clock-step"))
    if "drift_change" in given:
        clock["drift_changes"] = tuple(_pairs_ppm(o.drift_change, "--drift-change"))
    change: dict[str, object] = {}
    if clock:
        change["clock"] = dataclasses.replace(cfg.clock, **clock)  # type: ignore[arg-type]
    if "phase" in given:
        change["controller_phase_ns"] = _duration(o.phase, "--phase")
    if "delivery" in given:
        change["delivery_fwd"] = change["delivery_rev"] = _dist(o.delivery, "--delivery")
    if "delivery_fwd" in given and o.delivery_fwd is not None:
        change["delivery_fwd"] = _dist(o.delivery_fwd, "--delivery-fwd")
    if "delivery_rev" in given and o.delivery_rev is not None:
        change["delivery_rev"] = _dist(o.delivery_rev, "--delivery-rev")
    if "loss" in given:
        change["loss_fwd"] = change["loss_rev"] = o.loss
    if "loss_fwd" in given:
        change["loss_fwd"] = o.loss_fwd
    if "loss_rev" in given:
        change["loss_rev"] = o.loss_rev
    if "exec" in given:
        change["exec_controller"] = _dist(o.exec, "--exec")
    if "plant_exec" in given:
        change["exec_plant"] = _dist(o.plant_exec, "--plant-exec")
    for k in ("plant_buffer", "controller_buffer"):
        if k in given:
            _check_buffer(k, getattr(o, k))
            change[k] = getattr(o, k)
    return dataclasses.replace(cfg, **change) if change else cfg  # type: ignore[arg-type]


def build_config(o: ModelOptions, rig: RigProfile) -> tuple[RigProfile, ModelConfig]:
    """The rig (with the hosts' options applied) and the :class:`~hiltime.model.ModelConfig` the options describe."""
    if o.sample_time is not None:
        ts = _duration(o.sample_time, "--sample-time")
        if ts <= 0:
            raise ParameterError(f"--sample-time: sample time must be > 0, got {o.sample_time!r}")
        rig = dataclasses.replace(
            rig,
            sample_time_ns=ts,
            plant=dataclasses.replace(rig.plant, sample_time_ns=ts),
            controller=dataclasses.replace(rig.controller, sample_time_ns=ts),
        )
    _check_buffer("plant_buffer", o.plant_buffer)
    _check_buffer("controller_buffer", o.controller_buffer)
    if o.plant_buffer is not None or o.controller_buffer is not None:
        rig = dataclasses.replace(
            rig,
            plant=dataclasses.replace(rig.plant, receive_buffer=o.plant_buffer or rig.plant.receive_buffer),
            controller=dataclasses.replace(rig.controller, receive_buffer=o.controller_buffer or rig.controller.receive_buffer),
        )
    clock = ClockModel(
        offset_ns=_duration(o.offset, "--offset"),
        drift_ppm=o.drift_ppm,
        steps=tuple(_pairs_ns(o.clock_step, "--clock-step")),
        drift_changes=tuple(_pairs_ppm(o.drift_change, "--drift-change")),
    )
    effects: list[Effect] = []
    if o.spikes.strip().lower() not in ("none", "off", "0"):
        rate, sep, size = o.spikes.partition(":")
        try:
            prob = float(rate)
        except ValueError:
            raise ParameterError(f"--spikes: expected RATE:DIST, got {o.spikes!r}") from None
        if not sep or not 0.0 <= prob < 1.0:
            raise ParameterError(f"--spikes: expected RATE:DIST with RATE in [0, 1), got {o.spikes!r}")
        effects.append(DeliveryTail(prob=prob, extra=_dist(size, "--spikes")))
    loss_fwd = o.loss if o.loss_fwd is None else o.loss_fwd
    loss_rev = o.loss if o.loss_rev is None else o.loss_rev
    cfg = ModelConfig.from_rig(
        rig,
        clock=clock,
        controller_phase_ns=_duration(o.phase, "--phase"),
        delivery_fwd=_dist(o.delivery_fwd or o.delivery, "--delivery-fwd" if o.delivery_fwd else "--delivery"),
        delivery_rev=_dist(o.delivery_rev or o.delivery, "--delivery-rev" if o.delivery_rev else "--delivery"),
        loss_fwd=loss_fwd,
        loss_rev=loss_rev,
        exec_plant=_dist(o.plant_exec, "--plant-exec"),
        exec_controller=_dist(o.exec, "--exec"),
        effects=tuple(effects),
    )
    return rig, cfg


def check_run(rounds: int, seed: int) -> None:
    """Refuse a round count or a seed out of range (one line naming the allowed range)."""
    if isinstance(rounds, bool) or not isinstance(rounds, int) or not 1 <= rounds <= MAX_ROUNDS:
        raise ParameterError(f"--rounds: must be within 1..{MAX_ROUNDS:,}, got {rounds}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ParameterError(f"--seed: must be within 0..{SEED_MAX}, got {seed}")


@check_keywords(*ModelOptions.names())
def simulate(
    rig: PathLike | RigProfile,
    rounds: int = 12_000,
    seed: int = 0,
    *,
    out: PathLike | None = None,
    model: PathLike | ModelConfig | None = None,
    force: bool = False,
    format: str = "pcap",
    precision: str = "ns",
    start: str = DEFAULT_START,
    background: bool = True,
    scope: bool = True,
    lockstep: bool = True,
    command: str | None = None,
    **effects: OptionValue,
) -> SimulationOutput:
    """Simulate a rig and write a synthetic capture pair with known truth (``hiltime simulate``).

    Parameters
    ----------
    rig : path or RigProfile
    rounds, seed : int
        Plant rounds (1..10^7) and the random seed (same seed and options: identical files).
    out : path, optional
        Output directory (default: a new temporary directory; ``.out_dir`` names it).
    model : path or ModelConfig, optional
        Run this model (e.g. a ``hiltime fit`` model file); the options given change it.
    force : bool
        Overwrite existing files in ``out``.
    format, precision, start, background, scope
        As ``--format``, ``--precision``, ``--start``, ``--no-background``, ``--no-scope``.
    lockstep : bool
        MAVLink profiles: replies carry the triggering HIL_SENSOR's time_usec (PX4 SITL);
        False (``--no-lockstep``): the board's own clock.
    **effects
        The model options, named as the command's (``drift_ppm=-40``, ``offset="2ms"``,
        ``clock_step=["30:1ms"]``, ``delivery="gamma:min=75us,mean=100us,shape=2"``,
        ``loss=0.01``, ``exec="normal:mean=27us,std=1us"``, ``plant_buffer=8`` ...;
        see :class:`~hiltime.simoptions.ModelOptions`).

    Returns
    -------
    SimulationOutput
        ``.out_dir`` (analyse it with :func:`hiltime.analyze`), ``.files``, ``.summary``
        (the truth's counts), ``.to_pandas()`` (the per-round truth).
    """
    check_run(rounds, seed)
    o = ModelOptions.of(**effects)
    profile = rig if isinstance(rig, RigProfile) else load_rig(Path(rig))
    profile, cfg = build_config(o, profile)
    if model is not None:
        base = model if isinstance(model, ModelConfig) else load_model(Path(model))
        cfg = apply_to_model(base, o, str(model) if not isinstance(model, ModelConfig) else "(a ModelConfig)")
    if profile.messages is not None and profile.messages.transport == "tcp" and (cfg.loss_fwd > 0 or cfg.loss_rev > 0):
        raise ParameterError(f"--loss: {profile.source} sends over TCP, which loses no message (a lost segment is "
                             "retransmitted, later): give no wire loss, or a UDP profile")
    options = SynthOptions(start_ns=parse_start_ns(start), background=background, scope=scope,
                           precision=precision, fmt=format, lockstep=lockstep)
    out_dir = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="hiltime-sim-"))
    if command is None:
        given = ", ".join(f"{k}={v!r}" for k, v in effects.items())
        named = profile.source if isinstance(rig, RigProfile) else os.fspath(rig)
        command = f"hiltime.simulate({named!r}, rounds={rounds}, seed={seed}{', ' + given if given else ''})"
    return simulate_to_dir(profile, cfg, rounds, seed, out_dir, options, force=force, command=command)
