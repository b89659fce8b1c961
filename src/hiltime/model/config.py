"""Parameters of the latency model: the controller clock, time distributions, the config.

All times are int64 nanoseconds.  The plant runs on the reference ("true") clock;
the controller's clock is described by :class:`ClockModel`.  Distributions of
delivery and execution times are :class:`Distribution` objects that draw int64
ns, never negative.  :class:`ModelConfig` gathers everything; its fields are the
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
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from ..units import parse_duration_ns

if TYPE_CHECKING:
    from ..rig import RigProfile
    from .effects import CoreParams, Effect

I64 = npt.NDArray[np.int64]


# --------------------------------------------------------------------------- clock
@dataclass(frozen=True)
class ClockModel:
    """The controller's clock relative to the reference (plant) clock.

    ``local = true + offset + drift term + sum of steps so far``, where the drift term
    integrates the oscillator's rate error (``drift_ppm``, changed at each
    ``drift_changes`` time).  A step makes the *reading* jump; the oscillator, and
    so the controller's tick timer, is unaffected.  Times before 0 use the initial drift.

    Parameters
    ----------
    offset_ns : int
        Controller reading minus reference at true time 0.
    drift_ppm : float
        Rate error in ppm; positive = the controller clock runs fast.
    steps : tuple of (true_time_ns, jump_ns)
        The reading jumps by ``jump_ns`` at ``true_time_ns`` (rate unchanged).
    drift_changes : tuple of (true_time_ns, new_drift_ppm)
        The oscillator's rate error becomes ``new_drift_ppm`` at ``true_time_ns``.

    Examples
    --------
    >>> c = ClockModel(offset_ns=1000, drift_ppm=100.0)
    >>> c.to_local(np.array([0, 1_000_000_000])).tolist()
    [1000, 1000101000]
    >>> c.to_true(c.to_local(np.array([0, 1_000_000_000]))).tolist()
    [0, 1000000000]
    """

    offset_ns: int = 0
    drift_ppm: float = 0.0
    steps: tuple[tuple[int, int], ...] = ()
    drift_changes: tuple[tuple[int, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset_ns", int(self.offset_ns))
        object.__setattr__(self, "drift_ppm", float(self.drift_ppm))
        object.__setattr__(self, "steps", tuple(sorted((int(t), int(j)) for t, j in self.steps)))
        object.__setattr__(
            self, "drift_changes", tuple(sorted((int(t), float(d)) for t, d in self.drift_changes))
        )
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ParameterError` for a clock that would run backwards or is not finite."""
        for d in (self.drift_ppm, *(d for _, d in self.drift_changes)):
            if not math.isfinite(d):
                raise ParameterError(f"clock: drift_ppm: must be finite, got {d!r}")
            if d <= -1e6:
                raise ParameterError(
                    f"clock: drift_ppm: {d!r} ppm <= -1e6 ppm means the controller clock stops or runs backwards"
                )
        times = [t for t, _ in self.drift_changes]
        if times and times[0] < 0:
            raise ParameterError(f"clock: drift_changes: time {times[0]} ns is before true time 0")
        if len(set(times)) != len(times):
            raise ParameterError("clock: drift_changes: two drift changes at the same time")

    @property
    def is_identity(self) -> bool:
        """True if the controller clock equals the reference clock."""
        return (
            self.offset_ns == 0
            and self.drift_ppm == 0.0
            and not self.steps
            and all(d == 0.0 for _, d in self.drift_changes)
        )

    # Drift segments: breakpoints b_0 = -inf (stored as 0 with the initial drift),
    # b_i = drift change times; A_i = accumulated drift term (ns, float) at b_i.
    def _segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b = [0]
        d = [self.drift_ppm]  # ppm; divided by 1e6 last, so that integer ppm stay exact
        for t, ppm in self.drift_changes:
            if t <= 0:  # a change at or before 0 replaces the initial drift from there on
                if t == 0:
                    d[0] = ppm
                    continue
                raise ParameterError(f"clock: drift_changes: time {t} ns is before true time 0")
            b.append(t)
            d.append(ppm)
        acc = [0.0]
        for i in range(1, len(b)):
            acc.append(acc[-1] + (b[i] - b[i - 1]) * d[i - 1] / 1e6)
        return np.array(b, dtype=np.int64), np.array(d, dtype=np.float64), np.array(acc, dtype=np.float64)

    def kernel_params(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(offset, breakpoints, drift ppm, accumulated term, step times, step sums) for compiled code."""
        b, d, acc = self._segments()
        st = np.array([s for s, _ in self.steps], dtype=np.int64)
        sc = np.concatenate([[0], np.cumsum([j for _, j in self.steps])]).astype(np.int64)
        return self.offset_ns, b, d, acc, st, sc

    def oscillator(self, true_ns: npt.ArrayLike) -> I64:
        """The reading without steps: ``true + offset + floor(drift term)`` (monotone)."""
        t = np.asarray(true_ns, dtype=np.int64)
        b, d, acc = self._segments()
        if len(b) == 1:
            term = np.floor(t * d[0] / 1e6)
        else:
            i = np.searchsorted(b, t, side="right") - 1
            i = np.maximum(i, 0)
            term = np.floor(acc[i] + (t - b[i]) * d[i] / 1e6)
        return t + self.offset_ns + term.astype(np.int64)

    def oscillator_to_true(self, local_ns: npt.ArrayLike) -> I64:
        """Smallest true time whose step-free reading is >= ``local_ns`` (exact)."""
        x = np.asarray(local_ns, dtype=np.int64)
        b, d, acc = self._segments()
        lb = self.oscillator(b) if len(b) > 1 else np.array([self.offset_ns], dtype=np.int64)
        i = np.maximum(np.searchsorted(lb, x, side="right") - 1, 0) if len(b) > 1 else np.zeros(x.shape, np.int64)
        est = b[i] + (x - self.offset_ns - b[i] - acc[i]) / (1.0 + d[i] / 1e6)
        t = np.floor(est).astype(np.int64)
        # Integer correction: the float estimate is within a few ns.
        for _ in range(64):
            low = self.oscillator(t) < x
            if not low.any():
                break
            t = t + low
        for _ in range(64):
            high = self.oscillator(t - 1) >= x
            if not high.any():
                break
            t = t - high
        return t

    def _step_sum(self, t: I64) -> I64:
        if not self.steps:
            return np.zeros(t.shape, dtype=np.int64)
        st = np.array([s for s, _ in self.steps], dtype=np.int64)
        cum = np.concatenate([[0], np.cumsum([j for _, j in self.steps])]).astype(np.int64)
        return cum[np.searchsorted(st, t, side="right")]

    def to_local(self, true_ns: npt.ArrayLike) -> I64:
        """Controller-clock reading at the given true times (int64 ns -> int64 ns)."""
        t = np.asarray(true_ns, dtype=np.int64)
        if self.is_identity:
            return t.copy()
        if not self.steps and not self.drift_changes and self.drift_ppm == 0.0:
            return t + self.offset_ns
        return self.oscillator(t) + self._step_sum(t)

    def to_true(self, local_ns: npt.ArrayLike) -> I64:
        """Earliest true time at which the controller clock reads >= ``local_ns``.

        Exact inverse of :meth:`to_local` on its image when the reading is strictly
        increasing (drift >= 0, forward steps).  Where a backward step makes a reading
        occur twice, the earlier time is returned; a reading skipped by a forward step
        maps to the time of the step.
        """
        x = np.asarray(local_ns, dtype=np.int64)
        if self.is_identity:
            return x.copy()
        if not self.steps:
            return self.oscillator_to_true(x)
        # Monotone pieces between steps: piece p has step sum S_p on [a_p, a_{p+1}).
        starts = [np.iinfo(np.int64).min // 4] + [s for s, _ in self.steps]
        ends = [s for s, _ in self.steps] + [np.iinfo(np.int64).max // 4]
        sums = np.concatenate([[0], np.cumsum([j for _, j in self.steps])])
        best = np.full(x.shape, np.iinfo(np.int64).max, dtype=np.int64)
        for a, e, s in zip(starts, ends, sums, strict=True):
            cand = self.oscillator_to_true(x - int(s))
            cand = np.maximum(cand, a)
            ok = cand < e
            best = np.where(ok & (cand < best), cand, best)
        return best

    def to_dict(self) -> dict[str, Any]:
        return {
            "offset_ns": self.offset_ns,
            "drift_ppm": self.drift_ppm,
            "steps": [list(s) for s in self.steps],
            "drift_changes": [list(c) for c in self.drift_changes],
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> ClockModel:
        return cls(
            offset_ns=int(doc.get("offset_ns", 0)),
            drift_ppm=float(doc.get("drift_ppm", 0.0)),
            steps=tuple((int(t), int(j)) for t, j in doc.get("steps", ())),
            drift_changes=tuple((int(t), float(d)) for t, d in doc.get("drift_changes", ())),
        )


# --------------------------------------------------------------------------- distributions
_KIND_PARAMS: dict[str, tuple[str, ...]] = {
    "constant": ("value",),
    "normal": ("mean", "std"),
    "lognormal": ("median", "sigma", "min"),
    "gamma": ("mean", "shape", "min"),
    "shifted-gamma": ("min", "mean", "shape"),
    "uniform": ("low", "high"),
    "empirical": (),
}
_ALIASES = {"const": "constant", "gauss": "normal", "emp": "empirical", "sgamma": "shifted-gamma"}
# Parameters that are plain numbers, not durations.
_DIMENSIONLESS = {"shape", "sigma"}


@dataclass(frozen=True)
class Distribution:
    """A distribution of non-negative durations (int64 ns).

    Kinds and parameters (durations in ns, ``shape``/``sigma`` dimensionless):

    - ``constant``: ``value``
    - ``normal``: ``mean``, ``std`` (negative draws are clipped to 0)
    - ``lognormal``: ``median``, ``sigma``, optional ``min`` (shift)
    - ``gamma``: ``mean``, ``shape``, optional ``min`` (then ``mean`` includes the shift)
    - ``shifted-gamma``: ``min``, ``mean``, ``shape`` (same as gamma with ``min``)
    - ``uniform``: ``low``, ``high``
    - ``empirical``: ``values`` (resampled with replacement)

    Examples
    --------
    >>> Distribution.parse("const:200us").sample(np.random.default_rng(0), 2).tolist()
    [200000, 200000]
    >>> Distribution.parse("gamma:min=150us,mean=200us,shape=2").mean_ns()
    200000.0
    """

    kind: str = "constant"
    params: tuple[tuple[str, float], ...] = (("value", 0.0),)
    values: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        kind = _ALIASES.get(self.kind, self.kind)
        object.__setattr__(self, "kind", kind)
        if kind not in _KIND_PARAMS:
            raise ParameterError(
                f"distribution: unknown kind {self.kind!r} (known: {', '.join(_KIND_PARAMS)})"
            )
        object.__setattr__(self, "params", tuple((str(k), float(v)) for k, v in self.params))
        object.__setattr__(self, "values", tuple(int(v) for v in self.values))
        self._check()

    @property
    def p(self) -> dict[str, float]:
        return dict(self.params)

    def _check(self) -> None:
        p = self.p
        allowed = set(_KIND_PARAMS[self.kind])
        unknown = set(p) - allowed
        if unknown:
            raise ParameterError(
                f"distribution {self.kind}: unknown parameter {sorted(unknown)[0]!r} "
                f"(known: {', '.join(sorted(allowed)) or 'none'})"
            )
        required = {
            "constant": ("value",),
            "normal": ("mean", "std"),
            "lognormal": ("median", "sigma"),
            "gamma": ("mean", "shape"),
            "shifted-gamma": ("min", "mean", "shape"),
            "uniform": ("low", "high"),
            "empirical": (),
        }[self.kind]
        for name in required:
            if name not in p:
                raise ParameterError(f"distribution {self.kind}: missing parameter {name!r}")
        for name, v in p.items():
            if not math.isfinite(v):
                raise ParameterError(f"distribution {self.kind}: {name} must be finite, got {v!r}")
            if v < 0:
                raise ParameterError(f"distribution {self.kind}: {name} must be >= 0, got {v!r}")
        if self.kind in ("gamma", "shifted-gamma"):
            if p["shape"] <= 0:
                raise ParameterError(f"distribution {self.kind}: shape must be > 0, got {p['shape']!r}")
            if p["mean"] <= p.get("min", 0.0):
                raise ParameterError(
                    f"distribution {self.kind}: mean ({p['mean']:g} ns) must exceed min ({p.get('min', 0.0):g} ns)"
                )
        if self.kind == "uniform" and p["high"] < p["low"]:
            raise ParameterError(f"distribution uniform: high ({p['high']:g}) < low ({p['low']:g})")
        if self.kind == "lognormal" and p["median"] <= 0:
            raise ParameterError("distribution lognormal: median must be > 0")
        if self.kind == "empirical":
            if not self.values:
                raise ParameterError("distribution empirical: needs at least one value")
            if min(self.values) < 0:
                raise ParameterError("distribution empirical: values must be >= 0 ns")

    # constructors
    @classmethod
    def constant(cls, value_ns: int) -> Distribution:
        return cls("constant", (("value", value_ns),))

    @classmethod
    def empirical(cls, values_ns: npt.ArrayLike) -> Distribution:
        return cls("empirical", (), tuple(int(v) for v in np.asarray(values_ns, dtype=np.int64).ravel()))

    @classmethod
    def parse(cls, text: str) -> Distribution:
        """Parse ``"const:200us"``, ``"normal:mean=200us,std=30us"``,
        ``"gamma:min=150us,mean=200us,shape=2"``, ``"uniform:low=0,high=1ms"``,
        ``"lognormal:median=200us,sigma=0.5"``, ``"empirical:100us,200us,350us"``.

        A bare duration (``"200us"``) is a constant.  Bare numbers are seconds.
        """
        s = text.strip()
        kind, sep, rest = s.partition(":")
        if not sep:
            try:
                return cls.constant(parse_duration_ns(s))
            except ValueError:
                raise ParameterError(f"distribution: cannot parse {text!r}") from None
        kind = _ALIASES.get(kind.strip().lower(), kind.strip().lower())
        if kind not in _KIND_PARAMS:
            raise ParameterError(
                f"distribution: unknown kind {kind!r} in {text!r} (known: {', '.join(_KIND_PARAMS)})"
            )
        items = [x.strip() for x in rest.split(",") if x.strip()]
        try:
            if kind == "empirical":
                return cls.empirical([parse_duration_ns(x) for x in items])
            if kind == "constant" and len(items) == 1 and "=" not in items[0]:
                return cls.constant(parse_duration_ns(items[0]))
            params: list[tuple[str, float]] = []
            for item in items:
                name, eq, value = item.partition("=")
                if not eq:
                    raise ParameterError(f"distribution: expected name=value in {text!r}, got {item!r}")
                name = name.strip().lower()
                params.append((name, float(value) if name in _DIMENSIONLESS else parse_duration_ns(value)))
        except ValueError as exc:
            if isinstance(exc, ParameterError) and str(exc).startswith("distribution:"):
                raise
            raise ParameterError(f"distribution: cannot parse {text!r}: {exc}") from None
        return cls(kind, tuple(params))

    def mean_ns(self) -> float:
        """The distribution's mean (before the clip at 0 for ``normal``)."""
        p = self.p
        if self.kind == "constant":
            return p["value"]
        if self.kind in ("normal", "gamma", "shifted-gamma"):
            return p["mean"]
        if self.kind == "uniform":
            return (p["low"] + p["high"]) / 2
        if self.kind == "lognormal":
            return p.get("min", 0.0) + p["median"] * math.exp(p["sigma"] ** 2 / 2)
        return float(np.mean(self.values))

    def max_ns(self) -> float:
        """An upper bound if one exists (inf for unbounded kinds)."""
        p = self.p
        if self.kind == "constant":
            return p["value"]
        if self.kind == "uniform":
            return p["high"]
        if self.kind == "empirical":
            return float(max(self.values))
        return math.inf

    def sample(self, rng: np.random.Generator, n: int) -> I64:
        """Draw ``n`` durations, int64 ns, never negative."""
        p = self.p
        if self.kind == "constant":
            return np.full(n, int(round(p["value"])), dtype=np.int64)
        if self.kind == "normal":
            x = rng.normal(p["mean"], p["std"], n)
        elif self.kind == "lognormal":
            x = p.get("min", 0.0) + p["median"] * np.exp(rng.normal(0.0, p["sigma"], n))
        elif self.kind in ("gamma", "shifted-gamma"):
            lo = p.get("min", 0.0)
            x = lo + rng.gamma(p["shape"], (p["mean"] - lo) / p["shape"], n)
        elif self.kind == "uniform":
            x = rng.uniform(p["low"], p["high"], n)
        else:
            return rng.choice(np.asarray(self.values, dtype=np.int64), size=n, replace=True)
        return np.maximum(np.rint(x), 0).astype(np.int64)

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"kind": self.kind}
        doc.update(dict(self.params))
        if self.values:
            doc["values"] = list(self.values)
        return doc

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> Distribution:
        d = dict(doc)
        kind = d.pop("kind")
        values = d.pop("values", ())
        return cls(kind, tuple(d.items()), tuple(values))

    def __str__(self) -> str:
        if self.kind == "empirical":
            return f"empirical:<{len(self.values)} values>"
        return self.kind + ":" + ",".join(f"{k}={v:g}" for k, v in self.params)


def as_distribution(value: Distribution | str | int) -> Distribution:
    """Accept a Distribution, a spec string, or a constant in ns."""
    if isinstance(value, Distribution):
        return value
    if isinstance(value, str):
        return Distribution.parse(value)
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        return Distribution.constant(int(value))
    raise ParameterError(f"not a distribution: {value!r}")


# --------------------------------------------------------------------------- config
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
        from .effects import Effect

        for e in self.effects:
            if not isinstance(e, Effect):
                raise ParameterError(f"model: effects: not an Effect: {e!r}")
            e.validate(self)

    # -- components
    def components(self) -> tuple[Effect, ...]:
        """The standard components implied by the fields, then ``effects``, in order."""
        from .effects import BufferDepth, ClockDrift, ClockStep, DriftChange, WireLoss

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
        from .effects import CoreParams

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
        from .effects import effect_from_dict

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
