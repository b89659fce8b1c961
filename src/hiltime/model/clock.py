"""The controller's clock relative to the reference (plant) clock: drift, its changes, steps.

All times are int64 nanoseconds.  The plant runs on the reference ("true") clock; the
controller's reading of a true time is :meth:`ClockModel.to_local` (and back,
:meth:`ClockModel.to_true`).

Examples
--------
>>> ClockModel(offset_ns=1_000, drift_ppm=100.0).to_local([0, 1_000_000_000]).tolist()
[1000, 1000101000]
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError

I64 = npt.NDArray[np.int64]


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
