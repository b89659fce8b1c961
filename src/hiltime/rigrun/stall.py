"""Process stalls injected into a rig endpoint: ``hiltime rig run --stall HOST:PROB:LENGTH``.

At each tick, with probability ``PROB`` (drawn in advance from the run's seed, so a seed
gives the same stall ticks every time), the endpoint stops for ``LENGTH`` right after it
wakes, before it drains its socket or does the tick's work -- as a process preempted at its
deadline is.  It blocks on an absolute ``CLOCK_MONOTONIC`` end time and neither reads nor
sends meanwhile; datagrams wait in the kernel's socket buffer.  Its deadlines are absolute,
so afterwards it runs the ticks it missed back to back (the *catch-up* policy of a loop on
absolute deadlines).  Every stall's true start and length, as measured by the endpoint
itself, go to the manifest's ``stalls`` list.

Examples
--------
>>> parse_stall("plant:0.2%:20ms")
StallSpec(host='plant', probability=0.002, length_ns=20000000)
>>> stall_ticks(StallSpec("plant", 0.01, 10**6), n_ticks=1000, seed=3).size
14
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from ..units import parse_duration_ns

HOSTS = ("plant", "controller")
#: Longest stall accepted: longer than this is a dead process, not a stall.
MAX_STALL_NS = 10 * 10**9
POLICY = "catch-up"


@dataclass(frozen=True)
class StallSpec:
    """Stalls of one host: probability per tick and length (ns)."""

    host: str
    probability: float
    length_ns: int

    def to_dict(self) -> dict[str, object]:
        return {"host": self.host, "probability": self.probability, "length_ns": int(self.length_ns),
                "policy": POLICY}


def parse_stall(text: str) -> StallSpec:
    """Parse ``HOST:PROB:LENGTH`` (``plant:0.002:20ms``, ``controller:0.5%:8ms``)."""
    parts = text.split(":")
    where = f"--stall {text!r}"
    if len(parts) != 3:
        raise ParameterError(f"{where}: expected HOST:PROB:LENGTH, e.g. plant:0.002:20ms")
    host, prob_text, length_text = (p.strip() for p in parts)
    if host not in HOSTS:
        raise ParameterError(f"{where}: HOST must be plant or controller")
    try:
        prob = float(prob_text[:-1]) / 100 if prob_text.endswith("%") else float(prob_text)
    except ValueError:
        raise ParameterError(f"{where}: PROB must be a number (0.002) or a percentage (0.2%)") from None
    if not 0.0 < prob < 1.0:
        raise ParameterError(f"{where}: PROB must be within 0 and 1 (exclusive), got {prob_text}")
    try:
        length = parse_duration_ns(length_text)
    except (ValueError, OverflowError) as exc:
        raise ParameterError(f"{where}: LENGTH: {exc}") from None
    if not 0 < length <= MAX_STALL_NS:
        raise ParameterError(f"{where}: LENGTH must be within 0 and {MAX_STALL_NS // 10**9} s")
    return StallSpec(host, prob, length)


def stall_ticks(spec: StallSpec, n_ticks: int, seed: int) -> npt.NDArray[np.int64]:
    """The ticks (indices) at which ``spec``'s host stalls, drawn from ``seed``."""
    rng = np.random.default_rng([seed, HOSTS.index(spec.host), 0x57A11])
    return np.flatnonzero(rng.random(n_ticks) < spec.probability).astype(np.int64)
