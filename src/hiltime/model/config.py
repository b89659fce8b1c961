"""The latency model's configuration: :class:`ModelConfig` gathers everything.

All times are int64 nanoseconds.  The controller's clock is a
:class:`~hiltime.model.clock.ClockModel`, delivery and execution times are
:class:`~hiltime.model.distribution.Distribution` objects.  The fields of
:class:`ModelConfig` are the
parameters of the standard components (clock drift, clock steps, drift changes,
wire loss, buffer depth); extra components go in ``effects``
(see :mod:`hiltime.model.effects`).

Examples
--------
>>> cfg = ModelConfig(plant_period_ns=5_000_000, controller_period_ns=5_000_000,
...                   plant_buffer=8, controller_buffer=1,
...                   clock=ClockModel(drift_ppm=-40.0),
...                   delivery_fwd=Distribution.parse("gamma:min=150us,mean=200us,shape=2"))
>>> cfg.validate()
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ParameterError
from .clock import ClockModel
from .distribution import Distribution, as_distribution
from .effects import (
    BufferDepth,
    ClockDrift,
    ClockStep,
    CoreParams,
    DriftChange,
    Effect,
    WireLoss,
    effect_from_dict,
)

if TYPE_CHECKING:
    from ..rig import RigProfile

__all__ = ["ClockModel", "Distribution", "ModelConfig", "as_distribution"]  # (the first two: from here too)


_DEFAULT_DELIVERY = Distribution("shifted-gamma", (("min", 150_000), ("mean", 200_000), ("shape", 2.0)))
_DEFAULT_EXEC_CTRL = Distribution.constant(27_000)  # thesis §4.2.1: about 27 us
_DEFAULT_EXEC_PLANT = Distribution.constant(50_000)


@dataclass(frozen=True)
class ModelConfig:
    """Everything the latency model needs.

    Parameters
    ----------
    plant_period_ns, controller_period_ns : int
        Nominal sample times, each in its own host's clock.
    plant_buffer, controller_buffer : int
        Receive-buffer capacities L1 (plant) and L2 (controller), >= 1.
    clock : ClockModel
        The controller's clock (offset, drift, steps, drift changes).
    controller_phase_ns : int
        True time of controller tick 0; plant tick 0 is at true time 0.
    delivery_fwd, delivery_rev : Distribution
        Delivery time plant -> controller and controller -> plant.
    loss_fwd, loss_rev : float
        Probability that a packet is lost on the wire, in [0, 1).
    exec_plant, exec_controller : Distribution
        Time from a tick to the send of that tick's packet.
    effects : tuple of Effect
        Extra components (:data:`hiltime.model.effects.EFFECTS`).
    """

    plant_period_ns: int
    controller_period_ns: int
    plant_buffer: int = 64
    controller_buffer: int = 1
    clock: ClockModel = field(default_factory=ClockModel)
    controller_phase_ns: int = 0
    delivery_fwd: Distribution = _DEFAULT_DELIVERY
    delivery_rev: Distribution = _DEFAULT_DELIVERY
    loss_fwd: float = 0.0
    loss_rev: float = 0.0
    exec_plant: Distribution = _DEFAULT_EXEC_PLANT
    exec_controller: Distribution = _DEFAULT_EXEC_CTRL
    effects: tuple[Effect, ...] = ()

    def __post_init__(self) -> None:
        for name in ("delivery_fwd", "delivery_rev", "exec_plant", "exec_controller"):
            object.__setattr__(self, name, as_distribution(getattr(self, name)))
        object.__setattr__(self, "effects", tuple(self.effects))
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ParameterError` naming the first impossible parameter."""
        for name in ("plant_period_ns", "controller_period_ns"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise ParameterError(f"model: {name}: must be an integer number of ns, got {v!r}")
            if v <= 0:
                raise ParameterError(f"model: {name}: sample time must be > 0 ns, got {v}")
        for name in ("plant_buffer", "controller_buffer"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ParameterError(f"model: {name}: buffer capacity must be an integer >= 1, got {v!r}")
        for name in ("loss_fwd", "loss_rev"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not 0.0 <= float(v) < 1.0:
                raise ParameterError(f"model: {name}: loss probability must be in [0, 1), got {v!r}")
        if not isinstance(self.clock, ClockModel):
            raise ParameterError(f"model: clock: must be a ClockModel, got {type(self.clock).__name__}")
        self.clock.validate()
        if not isinstance(self.controller_phase_ns, int | np.integer):
            raise ParameterError(f"model: controller_phase_ns: must be an integer, got {self.controller_phase_ns!r}")

        for e in self.effects:
            if not isinstance(e, Effect):
                raise ParameterError(f"model: effects: not an Effect: {e!r}")
            e.validate(self)

    # -- components
    def components(self) -> tuple[Effect, ...]:
        """The standard components implied by the fields, then ``effects``, in order."""
        base: list[Effect] = []
        if self.clock.drift_ppm != 0.0:
            base.append(ClockDrift(self.clock.drift_ppm))
        if self.clock.steps:
            base.append(ClockStep(self.clock.steps))
        if self.clock.drift_changes:
            base.append(DriftChange(self.clock.drift_changes))
        if self.loss_fwd or self.loss_rev:
            base.append(WireLoss(float(self.loss_fwd), float(self.loss_rev)))
        base.append(BufferDepth(int(self.plant_buffer), int(self.controller_buffer)))
        return (*base, *self.effects)

    def core_params(self) -> CoreParams:
        """Queue-core parameters after every component's ``core_params`` hook."""
        params = CoreParams(int(self.plant_buffer), int(self.controller_buffer))
        for e in self.components():
            params = e.core_params(params)
        return params

    def replace(self, **changes: Any) -> ModelConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_rig(cls, rig: RigProfile, **overrides: Any) -> ModelConfig:
        """Periods and buffer capacities from a rig profile; anything else from ``overrides``.

        Examples
        --------
        >>> from hiltime.rig import load_rig
        >>> cfg = ModelConfig.from_rig(load_rig("rigs/thesis-bbb.toml"), loss_fwd=0.01)  # doctest: +SKIP
        """
        kw: dict[str, Any] = {
            "plant_period_ns": rig.plant.sample_time_ns,
            "controller_period_ns": rig.controller.sample_time_ns,
            "plant_buffer": rig.plant.receive_buffer,
            "controller_buffer": rig.controller.receive_buffer,
        }
        unknown = set(overrides) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ParameterError(f"model: unknown parameter {sorted(unknown)[0]!r}")
        kw.update(overrides)
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (ints in ns); :meth:`from_dict` restores an equal config."""
        return {
            "plant_period_ns": int(self.plant_period_ns),
            "controller_period_ns": int(self.controller_period_ns),
            "plant_buffer": int(self.plant_buffer),
            "controller_buffer": int(self.controller_buffer),
            "clock": self.clock.to_dict(),
            "controller_phase_ns": int(self.controller_phase_ns),
            "delivery_fwd": self.delivery_fwd.to_dict(),
            "delivery_rev": self.delivery_rev.to_dict(),
            "loss_fwd": float(self.loss_fwd),
            "loss_rev": float(self.loss_rev),
            "exec_plant": self.exec_plant.to_dict(),
            "exec_controller": self.exec_controller.to_dict(),
            "effects": [e.to_dict() for e in self.effects],
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> ModelConfig:
        d = dict(doc)
        try:
            return cls(
                plant_period_ns=int(d["plant_period_ns"]),
                controller_period_ns=int(d["controller_period_ns"]),
                plant_buffer=int(d.get("plant_buffer", 64)),
                controller_buffer=int(d.get("controller_buffer", 1)),
                clock=ClockModel.from_dict(d.get("clock", {})),
                controller_phase_ns=int(d.get("controller_phase_ns", 0)),
                delivery_fwd=Distribution.from_dict(d["delivery_fwd"]) if "delivery_fwd" in d else _DEFAULT_DELIVERY,
                delivery_rev=Distribution.from_dict(d["delivery_rev"]) if "delivery_rev" in d else _DEFAULT_DELIVERY,
                loss_fwd=float(d.get("loss_fwd", 0.0)),
                loss_rev=float(d.get("loss_rev", 0.0)),
                exec_plant=Distribution.from_dict(d["exec_plant"]) if "exec_plant" in d else _DEFAULT_EXEC_PLANT,
                exec_controller=(
                    Distribution.from_dict(d["exec_controller"]) if "exec_controller" in d else _DEFAULT_EXEC_CTRL
                ),
                effects=tuple(effect_from_dict(e) for e in d.get("effects", ())),
            )
        except KeyError as exc:
            raise ParameterError(f"model: missing parameter {exc.args[0]!r}") from None
