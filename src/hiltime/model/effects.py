"""The model's effects: small, composable components.

Trace generation (:func:`hiltime.model.trace.generate_trace`) runs in stages —
``clock`` -> ``ticks`` -> ``exec`` -> ``delivery`` -> ``loss`` -> ``wire`` — and
after the base draws of a stage calls ``apply_trace(draft, rng, config)`` of every
component of that stage, in order.  Components that change the queue core instead
(buffer capacity, read policy) override ``core_params(params)``.  Each component
gets its own random stream (derived from the seed and its name and position), so
switching one on or off leaves every other draw unchanged.

Adding an effect = one small class here plus one line in :data:`EFFECTS`.

Examples
--------
>>> from hiltime.model import ModelConfig, simulate
>>> cfg = ModelConfig(5_000_000, 5_000_000,
...                   effects=(DeliveryTail(prob=0.01, extra="uniform:low=1ms,high=3ms"),))
>>> sorted(EFFECTS)[:3]
['buffer-depth', 'clock-drift', 'clock-step']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from .clock import ClockModel
from .distribution import Distribution, as_distribution

if TYPE_CHECKING:
    from .config import ModelConfig

STAGES = ("clock", "ticks", "exec", "delivery", "loss", "wire")
HOSTS = ("plant", "controller", "both")
DIRECTIONS = ("fwd", "rev", "both")
POLICIES = ("fifo", "newest")


@dataclass(frozen=True)
class CoreParams:
    """Parameters of the deterministic queue core.

    ``plant_policy`` / ``controller_policy``: ``"fifo"`` pops the oldest packet;
    ``"newest"`` takes the newest and discards the rest (counted as drops).
    """

    plant_buffer: int
    controller_buffer: int
    plant_policy: str = "fifo"
    controller_policy: str = "fifo"

    def __post_init__(self) -> None:
        for name in ("plant_buffer", "controller_buffer"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ParameterError(f"model: {name}: buffer capacity must be an integer >= 1, got {v!r}")
        for name in ("plant_policy", "controller_policy"):
            if getattr(self, name) not in POLICIES:
                raise ParameterError(f"model: {name}: must be one of {', '.join(POLICIES)}, got {getattr(self, name)!r}")


@dataclass
class TraceDraft:
    """The arrays of a trace while it is being generated (true-time int64 ns).

    Stage ``ticks`` fills ``plant_tick_ns`` / ``ctrl_tick_ns``, ``exec`` the exec
    times, ``delivery`` the raw per-packet delivery times ``fwd_delay_ns`` /
    ``rev_delay_ns``, ``loss`` the lost flags; ``wire`` may clear ``fifo_fwd`` /
    ``fifo_rev`` (then packets may overtake; otherwise the wire is FIFO:
    ``arrival_k = max(send_k + d_k, arrival_{k-1})``).
    """

    n_rounds: int
    clock: ClockModel
    plant_tick_ns: npt.NDArray[np.int64] = dataclasses.field(default_factory=lambda: np.empty(0, np.int64))
    ctrl_tick_ns: npt.NDArray[np.int64] = dataclasses.field(default_factory=lambda: np.empty(0, np.int64))
    plant_exec_ns: npt.NDArray[np.int64] = dataclasses.field(default_factory=lambda: np.empty(0, np.int64))
    ctrl_exec_ns: npt.NDArray[np.int64] = dataclasses.field(default_factory=lambda: np.empty(0, np.int64))
    fwd_delay_ns: npt.NDArray[np.int64] = dataclasses.field(default_factory=lambda: np.empty(0, np.int64))
    rev_delay_ns: npt.NDArray[np.int64] = dataclasses.field(default_factory=lambda: np.empty(0, np.int64))
    fwd_lost: npt.NDArray[np.bool_] = dataclasses.field(default_factory=lambda: np.empty(0, np.bool_))
    rev_lost: npt.NDArray[np.bool_] = dataclasses.field(default_factory=lambda: np.empty(0, np.bool_))
    fifo_fwd: bool = True
    fifo_rev: bool = True


class Effect:
    """Base class of a model component.

    Subclasses are frozen dataclasses with a class-level ``name`` and ``stage``
    (one of :data:`STAGES`, or ``None`` for core-only components).
    """

    name: ClassVar[str] = ""
    stage: ClassVar[str | None] = None

    def validate(self, config: ModelConfig) -> None:
        """Raise :class:`ParameterError` if the parameters are impossible."""

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        """Modify the draft in place (only called for the component's stage)."""

    def core_params(self, params: CoreParams) -> CoreParams:
        """Return the queue-core parameters, possibly changed."""
        return params

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"name": self.name}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if isinstance(v, Distribution):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            doc[f.name] = v
        return doc


def _host_mask(host: str) -> tuple[bool, bool]:
    if host not in HOSTS:
        raise ParameterError(f"effect: host must be one of {', '.join(HOSTS)}, got {host!r}")
    return host in ("plant", "both"), host in ("controller", "both")


def _dir_mask(direction: str) -> tuple[bool, bool]:
    if direction not in DIRECTIONS:
        raise ParameterError(f"effect: direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    return direction in ("fwd", "both"), direction in ("rev", "both")


def _check_prob(name: str, p: float, upper_open: bool = True) -> None:
    if not isinstance(p, int | float) or not (0.0 <= p < 1.0 if upper_open else 0.0 <= p <= 1.0):
        raise ParameterError(f"effect {name}: probability must be in [0, 1), got {p!r}")


# ----------------------------------------------------------------- clock components
@dataclass(frozen=True)
class ClockDrift(Effect):
    """The controller oscillator runs ``drift_ppm`` fast (added to the clock's drift)."""

    name: ClassVar[str] = "clock-drift"
    stage: ClassVar[str | None] = "clock"
    drift_ppm: float = 0.0

    def validate(self, config: ModelConfig) -> None:
        ClockModel(drift_ppm=self.drift_ppm)

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        draft.clock = dataclasses.replace(draft.clock, drift_ppm=draft.clock.drift_ppm + self.drift_ppm)


@dataclass(frozen=True)
class ClockStep(Effect):
    """The controller clock's reading jumps (``(true_time_ns, jump_ns)``); its rate does not change."""

    name: ClassVar[str] = "clock-step"
    stage: ClassVar[str | None] = "clock"
    steps: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "steps", tuple((int(t), int(j)) for t, j in self.steps))

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        draft.clock = dataclasses.replace(draft.clock, steps=draft.clock.steps + self.steps)


@dataclass(frozen=True)
class DriftChange(Effect):
    """The oscillator's rate error changes (``(true_time_ns, new_drift_ppm)``)."""

    name: ClassVar[str] = "drift-change"
    stage: ClassVar[str | None] = "clock"
    changes: tuple[tuple[int, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "changes", tuple((int(t), float(d)) for t, d in self.changes))

    def validate(self, config: ModelConfig) -> None:
        ClockModel(drift_changes=self.changes)

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        merged = dict(draft.clock.drift_changes)
        merged.update(dict(self.changes))
        draft.clock = dataclasses.replace(draft.clock, drift_changes=tuple(merged.items()))


# ----------------------------------------------------------------- tick / exec
@dataclass(frozen=True)
class TickJitter(Effect):
    """Each tick happens late by a random amount (drawn from ``jitter``), capped below
    half a period so that ticks stay in order."""

    name: ClassVar[str] = "tick-jitter"
    stage: ClassVar[str | None] = "ticks"
    jitter: Distribution = Distribution.constant(0)
    host: str = "controller"

    def __post_init__(self) -> None:
        object.__setattr__(self, "jitter", as_distribution(self.jitter))

    def validate(self, config: ModelConfig) -> None:
        _host_mask(self.host)

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        on_p, on_c = _host_mask(self.host)
        if on_p:
            cap = max(config.plant_period_ns // 2 - 1, 0)
            draft.plant_tick_ns = draft.plant_tick_ns + np.minimum(self.jitter.sample(rng, len(draft.plant_tick_ns)), cap)
        if on_c:
            cap = max(config.controller_period_ns // 2 - 1, 0)
            draft.ctrl_tick_ns = draft.ctrl_tick_ns + np.minimum(self.jitter.sample(rng, len(draft.ctrl_tick_ns)), cap)


@dataclass(frozen=True)
class ExecOverrun(Effect):
    """With probability ``prob`` a tick's execution takes ``extra`` longer."""

    name: ClassVar[str] = "exec-overrun"
    stage: ClassVar[str | None] = "exec"
    prob: float = 0.0
    extra: Distribution = Distribution.constant(0)
    host: str = "controller"

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra", as_distribution(self.extra))

    def validate(self, config: ModelConfig) -> None:
        _check_prob(self.name, self.prob)
        _host_mask(self.host)

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        on_p, on_c = _host_mask(self.host)
        for on, attr in ((on_p, "plant_exec_ns"), (on_c, "ctrl_exec_ns")):
            if on:
                x = getattr(draft, attr)
                hit = rng.random(len(x)) < self.prob
                setattr(draft, attr, x + np.where(hit, self.extra.sample(rng, len(x)), 0))


# ----------------------------------------------------------------- wire
@dataclass(frozen=True)
class DeliveryTail(Effect):
    """With probability ``prob`` a packet's delivery takes ``extra`` longer (spikes); and/or
    the spikes given as ``events``: ``(packet index, extra ns)`` (plant packet = round, reply =
    controller tick), in the direction(s) of ``direction`` — spikes where they were measured.
    The random spikes start at packet ``span`` (0: everywhere; a fitted model that has the
    measured spikes of its first ``span`` packets goes on with random ones after them)."""

    name: ClassVar[str] = "delivery-tail"
    stage: ClassVar[str | None] = "delivery"
    prob: float = 0.0
    extra: Distribution = Distribution.constant(0)
    direction: str = "both"
    events: tuple[tuple[int, int], ...] = ()
    span: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra", as_distribution(self.extra))
        object.__setattr__(self, "events", tuple(sorted((int(i), int(x)) for i, x in self.events)))
        object.__setattr__(self, "span", int(self.span))

    def validate(self, config: ModelConfig) -> None:
        _check_prob(self.name, self.prob)
        _dir_mask(self.direction)
        if any(i < 0 or x < 0 for i, x in self.events):
            raise ParameterError("effect delivery-tail: events: packet index and extra time must be >= 0")

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        on_f, on_r = _dir_mask(self.direction)
        for on, attr in ((on_f, "fwd_delay_ns"), (on_r, "rev_delay_ns")):
            if on:
                x = getattr(draft, attr)
                if self.prob > 0 or not self.events:  # the draws of the random spikes, as ever
                    hit = rng.random(len(x)) < self.prob
                    if self.span > 0:
                        hit[: self.span] = False
                    x = x + np.where(hit, self.extra.sample(rng, len(x)), 0)
                if self.events:
                    idx = np.array([i for i, _ in self.events], dtype=np.int64)
                    ext = np.array([e for _, e in self.events], dtype=np.int64)
                    keep = idx < len(x)
                    x = x.copy()
                    np.add.at(x, idx[keep], ext[keep])
                setattr(draft, attr, x)


@dataclass(frozen=True)
class WireLoss(Effect):
    """Each packet is lost on the wire independently (probabilities per direction)."""

    name: ClassVar[str] = "wire-loss"
    stage: ClassVar[str | None] = "loss"
    fwd: float = 0.0
    rev: float = 0.0

    def validate(self, config: ModelConfig) -> None:
        _check_prob(self.name, self.fwd)
        _check_prob(self.name, self.rev)

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        if self.fwd:
            draft.fwd_lost = draft.fwd_lost | (rng.random(len(draft.fwd_lost)) < self.fwd)
        if self.rev:
            draft.rev_lost = draft.rev_lost | (rng.random(len(draft.rev_lost)) < self.rev)


@dataclass(frozen=True)
class Reordering(Effect):
    """Packets may overtake on the wire (arrival = send + delay, no FIFO link queue)."""

    name: ClassVar[str] = "reordering"
    stage: ClassVar[str | None] = "wire"
    direction: str = "both"

    def validate(self, config: ModelConfig) -> None:
        _dir_mask(self.direction)

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        on_f, on_r = _dir_mask(self.direction)
        if on_f:
            draft.fifo_fwd = False
        if on_r:
            draft.fifo_rev = False


# ----------------------------------------------------------------- stalls
STALL_POLICIES = ("catch-up", "skip")


def stall_ticks(ticks: npt.NDArray[np.int64], starts: npt.NDArray[np.int64], lengths: npt.NDArray[np.int64],
                policy: str, spacing: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Tick times of a process that is stopped during ``[starts[e], starts[e] + lengths[e])``.

    A tick due while the process is stopped runs when it resumes.  ``"catch-up"``: every
    missed tick runs, back to back (``spacing[i]`` after the previous tick: the loop's own
    work), until the ticks are back on their deadlines; ``"skip"``: the first missed tick
    runs at the resume, the others are dropped.  Whatever the policy, a tick starts at least
    ``spacing[i]`` after the previous one, so the result is strictly increasing.

    Examples
    --------
    >>> t = np.arange(6, dtype=np.int64) * 5000
    >>> sp = np.full(6, 100, np.int64)
    >>> stall_ticks(t, np.array([5000]), np.array([12000]), "catch-up", sp).tolist()
    [0, 17000, 17100, 17200, 20000, 25000]
    >>> stall_ticks(t, np.array([5000]), np.array([12000]), "skip", sp).tolist()
    [0, 17000, 20000, 25000]
    """
    t = np.asarray(ticks, dtype=np.int64)
    if t.size == 0 or len(starts) == 0:
        return t.copy()
    o = np.argsort(starts, kind="stable")
    s = np.asarray(starts, dtype=np.int64)[o]
    e = s + np.maximum(np.asarray(lengths, dtype=np.int64)[o], 0)
    # merge overlapping stalls: a window ends at the latest end so far
    e = np.maximum.accumulate(e)
    new_win = np.concatenate([[True], s[1:] >= e[:-1]])
    ws = s[new_win]
    we = e[np.concatenate([np.flatnonzero(new_win)[1:] - 1, [len(e) - 1]])]
    idx = np.searchsorted(ws, t, side="right") - 1
    inside = (idx >= 0) & (t < we[np.maximum(idx, 0)])
    moved = np.where(inside, we[np.maximum(idx, 0)], t)
    sp = np.asarray(spacing, dtype=np.int64)
    if policy == "skip":
        first = inside & np.concatenate([[True], (idx[1:] != idx[:-1]) | ~inside[:-1]])
        keep = ~inside | first
        moved, sp = moved[keep], sp[keep]
    # a tick starts no earlier than spacing after the previous one (vectorised running max)
    cs = np.cumsum(np.maximum(sp, 1))
    return np.asarray(np.maximum.accumulate(moved - cs) + cs, dtype=np.int64)


@dataclass(frozen=True)
class Stall(Effect):
    """The process on ``host`` is stopped now and then (preempted, a busy host), so its
    ticks run late; after a stall it catches up (``policy="catch-up"``: the missed ticks
    run back to back, ``spacing`` apart — a loop on absolute deadlines) or skips
    (``"skip"``: the first missed tick runs at the resume, the rest are dropped).

    Stalls are drawn at random — each tick starts one with probability ``prob``, lasting
    ``length`` — and/or given as ``events``: ``(tick_index, length_ns)``, a stall that
    starts at that tick's due time (the host's tick grid, before any skip).  A skipping
    plant still makes ``n_rounds`` rounds: its run gets longer.
    """

    name: ClassVar[str] = "stall"
    stage: ClassVar[str | None] = "ticks"
    prob: float = 0.0
    length: Distribution = Distribution.constant(0)
    host: str = "plant"
    policy: str = "catch-up"
    spacing: Distribution = Distribution.constant(100_000)
    events: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "length", as_distribution(self.length))
        object.__setattr__(self, "spacing", as_distribution(self.spacing))
        object.__setattr__(self, "events", tuple(sorted((int(i), int(n)) for i, n in self.events)))

    def validate(self, config: ModelConfig) -> None:
        _check_prob(self.name, self.prob)
        _host_mask(self.host)
        if self.policy not in STALL_POLICIES:
            raise ParameterError(f"effect stall: policy must be one of {', '.join(STALL_POLICIES)}, got {self.policy!r}")
        for i, n in self.events:
            if i < 0 or n < 0:
                raise ParameterError(f"effect stall: event ({i}, {n}): tick index and length must be >= 0")

    def _apply(self, t: npt.NDArray[np.int64], period: int, want: int, seed: int) -> npt.NDArray[np.int64]:
        """Stalled ticks; with ``want`` > 0 the grid is extended until ``want`` ticks survive."""
        size = len(t)
        while True:
            rng = np.random.default_rng(seed)  # the same draws on every attempt (prefix-stable)
            grid = t if size == len(t) else np.concatenate(
                [t, t[-1] + period * np.arange(1, size - len(t) + 1, dtype=np.int64)])
            hit = np.flatnonzero(rng.random(size) < self.prob) if self.prob > 0 else np.empty(0, np.int64)
            lens = self.length.sample(rng, hit.size) if hit.size else np.empty(0, np.int64)
            ev = [(i, n) for i, n in self.events if i < size]
            idx = np.concatenate([hit, np.array([i for i, _ in ev], dtype=np.int64)]).astype(np.int64)
            lens = np.concatenate([lens, np.array([n for _, n in ev], dtype=np.int64)]).astype(np.int64)
            out = stall_ticks(grid, grid[idx], lens, self.policy, self.spacing.sample(rng, size))
            if want <= 0 or len(out) >= want or period <= 0:
                return out[:want] if want > 0 else out
            size += (want - len(out)) + 16

    def apply_trace(self, draft: TraceDraft, rng: np.random.Generator, config: ModelConfig) -> None:
        on_p, on_c = _host_mask(self.host)
        if on_p:
            draft.plant_tick_ns = self._apply(draft.plant_tick_ns, int(config.plant_period_ns), draft.n_rounds,
                                              int(rng.integers(2**63)))
        if on_c:
            draft.ctrl_tick_ns = self._apply(draft.ctrl_tick_ns, int(config.controller_period_ns), 0,
                                             int(rng.integers(2**63)))


# ----------------------------------------------------------------- core-only
@dataclass(frozen=True)
class BufferDepth(Effect):
    """Receive-buffer capacities (``None`` keeps the current value)."""

    name: ClassVar[str] = "buffer-depth"
    stage: ClassVar[str | None] = None
    plant: int | None = None
    controller: int | None = None

    def validate(self, config: ModelConfig) -> None:
        for label, v in (("plant", self.plant), ("controller", self.controller)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ParameterError(f"effect buffer-depth: {label} capacity must be an integer >= 1, got {v!r}")

    def core_params(self, params: CoreParams) -> CoreParams:
        return dataclasses.replace(
            params,
            plant_buffer=params.plant_buffer if self.plant is None else self.plant,
            controller_buffer=params.controller_buffer if self.controller is None else self.controller,
        )


@dataclass(frozen=True)
class ReadPolicy(Effect):
    """The reader takes the newest packet and discards the rest (``policy="newest"``)."""

    name: ClassVar[str] = "read-policy"
    stage: ClassVar[str | None] = None
    policy: str = "newest"
    host: str = "controller"

    def validate(self, config: ModelConfig) -> None:
        _host_mask(self.host)
        if self.policy not in POLICIES:
            raise ParameterError(f"effect read-policy: policy must be one of {', '.join(POLICIES)}, got {self.policy!r}")

    def core_params(self, params: CoreParams) -> CoreParams:
        on_p, on_c = _host_mask(self.host)
        return dataclasses.replace(
            params,
            plant_policy=self.policy if on_p else params.plant_policy,
            controller_policy=self.policy if on_c else params.controller_policy,
        )


EFFECTS: dict[str, type[Effect]] = {
    cls.name: cls
    for cls in (
        ClockDrift,
        ClockStep,
        DriftChange,
        BufferDepth,
        DeliveryTail,
        WireLoss,
        ExecOverrun,
        TickJitter,
        ReadPolicy,
        Reordering,
        Stall,
    )
}


def effect_from_dict(doc: Mapping[str, Any]) -> Effect:
    """Rebuild an effect from :meth:`Effect.to_dict` output."""
    d = dict(doc)
    name = d.pop("name", None)
    cls = EFFECTS.get(str(name))
    if cls is None:
        raise ParameterError(f"model: unknown effect {name!r} (known: {', '.join(sorted(EFFECTS))})")
    kinds = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kw: dict[str, Any] = {}
    for k, v in d.items():
        if k not in kinds:
            raise ParameterError(f"model: effect {name}: unknown parameter {k!r}")
        if isinstance(v, Mapping) and "kind" in v:
            v = Distribution.from_dict(v)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kw[k] = v
    return cls(**kw)
