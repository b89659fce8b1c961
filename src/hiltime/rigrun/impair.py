"""Network impairment: what ``--impair`` asks for, and how each engine gets it.

``--impair delay=1ms,jitter=0.3ms,loss=0.1%,spikes=0.5%@3ms`` applies, in each
direction independently: a constant delay, plus Gaussian jitter of the given
standard deviation (the total never below zero), loss with the given
probability, and "spikes": with the given probability a frame is held the
extra time after ``@``.  ``seed=N`` seeds the userspace bridge's RNG.

Examples
--------
>>> imp = parse_impairment("delay=1ms,jitter=0.3ms,loss=0.1%,spikes=0.5%@3ms")
>>> imp.delay_ns, imp.jitter_ns, imp.loss, imp.spike_prob, imp.spike_ns
(1000000, 300000, 0.001, 0.005, 3000000)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..errors import ParameterError
from ..units import parse_duration_ns

#: Longest delay, jitter or spike ``--impair`` takes: the rig waits this long for held frames.
MAX_IMPAIR_NS = 60 * 10**9


@dataclass(frozen=True)
class Impairment:
    """Per-direction impairment parameters (int64 ns, probabilities in 0..1)."""

    delay_ns: int = 0
    jitter_ns: int = 0
    loss: float = 0.0
    spike_prob: float = 0.0
    spike_ns: int = 0
    seed: int = 0

    @property
    def is_none(self) -> bool:
        return self.delay_ns == 0 and self.jitter_ns == 0 and self.loss == 0 and self.spike_prob == 0

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)

    def sample(self, rng: np.random.Generator) -> int | None:
        """The hold time of one frame in ns, or None if the frame is lost."""
        if self.loss > 0 and rng.random() < self.loss:
            return None
        hold = self.delay_ns
        if self.jitter_ns:
            hold += int(round(rng.normal(0.0, self.jitter_ns)))
        if self.spike_prob > 0 and rng.random() < self.spike_prob:
            hold += self.spike_ns
        return max(hold, 0)

    def netem_args(self) -> list[str]:
        """``tc qdisc ... netem`` arguments (netem has no spikes; see :attr:`netem_can`)."""
        args = ["netem", "limit", "100000"]
        if self.delay_ns or self.jitter_ns:
            args += ["delay", f"{self.delay_ns / 1000:.3f}us"]
            if self.jitter_ns:
                args += [f"{self.jitter_ns / 1000:.3f}us", "distribution", "normal"]
        if self.loss:
            args += ["loss", f"{self.loss * 100:.6f}%"]
        return args

    @property
    def netem_can(self) -> bool:
        """Whether netem expresses this impairment (it has no spike model)."""
        return self.spike_prob == 0


def _percent_or_fraction(text: str, key: str) -> float:
    t = text.strip()
    try:
        value = float(t[:-1]) / 100 if t.endswith("%") else float(t)
    except ValueError:
        raise ParameterError(f"--impair {key}={text}: not a probability (use 0.1% or 0.001)") from None
    if not 0 <= value <= 1:
        raise ParameterError(f"--impair {key}={text}: probability must be within 0..100%")
    return value


def _duration(text: str, key: str) -> int:
    try:
        ns = parse_duration_ns(text)
    except ValueError as exc:
        raise ParameterError(f"--impair {key}={text}: {exc}") from None
    if not 0 <= ns <= MAX_IMPAIR_NS:
        raise ParameterError(f"--impair {key}={text}: must be within 0..{MAX_IMPAIR_NS // 10**9} s")
    return ns


def parse_impairment(text: str | None) -> Impairment:
    """Parse the ``--impair`` value (empty or None: no impairment)."""
    if not text:
        return Impairment()
    values: dict[str, float | int] = {}
    for item in text.split(","):
        if not item.strip():
            continue
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep:
            raise ParameterError(f"--impair {item!r}: expected key=value")
        if key in ("delay", "jitter"):
            values[f"{key}_ns"] = _duration(val, key)
        elif key == "loss":
            values["loss"] = _percent_or_fraction(val, key)
        elif key == "spikes":
            prob, at, size = val.partition("@")
            if not at:
                raise ParameterError(f"--impair spikes={val}: expected PROB@EXTRA, e.g. 0.5%@3ms")
            values["spike_prob"] = _percent_or_fraction(prob, key)
            values["spike_ns"] = _duration(size, key)
        elif key == "seed":
            try:
                values["seed"] = int(val)
            except ValueError:
                raise ParameterError(f"--impair seed={val}: not an integer") from None
            if not 0 <= values["seed"] <= 2**32 - 1:
                raise ParameterError(f"--impair seed={val}: must be within 0..{2**32 - 1}")
        else:
            raise ParameterError(f"--impair {key}: unknown key (known: delay, jitter, loss, spikes, seed)")
    return Impairment(**values)  # type: ignore[arg-type]
