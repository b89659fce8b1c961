"""Result objects of the clock fit: :class:`ClockFit`, :class:`ClockStep`, :class:`ClockSegment`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, overload

import numpy as np
import numpy.typing as npt

from ..units import ns_to_s

if TYPE_CHECKING:  # pandas loads in ~0.3 s and ~100 MB: only for the tables
    import pandas as pd

I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class ClockStep:
    """A step of the controller clock.

    Attributes
    ----------
    ref_time_ns : int
        Reference (plant) time of the step: the middle of the interval in
        which the packets place it.
    size_ns : int
        Offset after minus offset before (positive: the controller clock jumped ahead).
    index : int
        First forward packet received after the step: its position in the
        forward arrays, or its ``round_index`` value when one was given
        (reverse arrays when there is no forward direction).
    """

    ref_time_ns: int
    size_ns: int
    index: int


@dataclass(frozen=True)
class ClockSegment:
    """A stretch over which the offset is linear in reference time.

    Attributes
    ----------
    ref_start_ns, ref_end_ns : int
        Reference times the segment covers (the first starts at ``t0_ref_ns``,
        the last ends at the last matched packet).
    offset_start_ns : int
        Controller clock minus plant clock at ``ref_start_ns``.
    drift_ppm : float
        ``(d local / d ref - 1) * 1e6`` within the segment.
    """

    ref_start_ns: int
    ref_end_ns: int
    offset_start_ns: int
    drift_ppm: float


@dataclass(frozen=True)
class ClockFit:
    """The controller clock relative to the plant clock, fitted from both captures.

    Attributes
    ----------
    offset_ns : int
        Controller clock minus plant clock at ``t0_ref_ns``.  With both
        directions this assumes equal minimum delays each way (an asymmetry
        ``a`` biases it by ``a / 2``, never the drift); with one direction
        it assumes that direction's minimum delay is ``min_delay_ns``.
    t0_ref_ns : int
        Reference time of the first matched packet (either direction).
    drift_ppm : float
        Mean rate error of the controller clock over the capture,
        ``(d local / d ref - 1) * 1e6``; steps excluded, drift changes averaged
        by time (see :attr:`segments` for the pieces).
    steps : list of ClockStep
        Detected steps, in time order.
    segments : list of ClockSegment
        Pieces of the offset curve (split at steps and at drift changes).
    fwd_delay_ns, rev_delay_ns : int64 arrays
        One-way delays per packet after correcting the controller timestamps,
        in the order of the inputs.
    residual_ns : dict
        ``"fwd"`` / ``"rev"``: each packet's height above its direction's
        fitted lower envelope (ns, input order; >= 0 up to rounding);
        ``"window_scale"``: robust scale of the window minima about the fit
        (ns, 0 when not used).
    method : str
        Estimator and the directions used, e.g. ``"lp+wmin (both directions)"``.
    drift_ppm_ols : float
        Drift from an ordinary least-squares line through the same apparent
        delays (shared slope, no steps): what a naive fit, like Wireshark's
        RTP clock-drift figure, would report.
    directions : str
        ``"both"``, ``"fwd"`` or ``"rev"``.
    """

    offset_ns: int
    t0_ref_ns: int
    drift_ppm: float
    steps: list[ClockStep]
    segments: list[ClockSegment]
    fwd_delay_ns: I64
    rev_delay_ns: I64
    residual_ns: dict[str, Any]
    method: str
    drift_ppm_ols: float
    directions: str
    _starts: I64 = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    _offsets: I64 = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    _rates: npt.NDArray[np.float64] = field(repr=False,
                                            default_factory=lambda: np.zeros(0, np.float64))

    # -- clock conversion -------------------------------------------------------------
    def _seg_of_ref(self, ref: I64) -> npt.NDArray[np.intp]:
        idx = np.searchsorted(self._starts, ref, side="right") - 1
        return np.clip(idx, 0, len(self._starts) - 1)

    @overload
    def offset_at(self, ref_ns: int | np.integer) -> int: ...
    @overload
    def offset_at(self, ref_ns: npt.NDArray[Any]) -> I64: ...
    @overload
    def offset_at(self, ref_ns: npt.ArrayLike) -> I64 | int: ...

    def offset_at(self, ref_ns: npt.ArrayLike) -> I64 | int:
        """Controller minus plant clock at reference time(s) ``ref_ns`` (int64 ns).

        Outside the fitted span the first/last segment is extrapolated.

        Examples
        --------
        >>> from hiltime.clock import fit_clock
        >>> from hiltime.clock.synth import make_pair
        >>> p = make_pair(2000, drift_ppm=100.0, seed=3)
        >>> f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
        >>> abs(f.offset_at(f.t0_ref_ns) - f.offset_ns) < 1
        True
        """
        ref = np.asarray(ref_ns, dtype=np.int64)
        k = self._seg_of_ref(ref)
        rel = ref - self._starts[k]
        out = self._offsets[k] + np.round(self._rates[k] * rel.astype(np.float64)).astype(np.int64)
        return int(out) if out.ndim == 0 else out

    @overload
    def to_local(self, ref_ns: int | np.integer) -> int: ...
    @overload
    def to_local(self, ref_ns: npt.NDArray[Any]) -> I64: ...
    @overload
    def to_local(self, ref_ns: npt.ArrayLike) -> I64 | int: ...

    def to_local(self, ref_ns: npt.ArrayLike) -> I64 | int:
        """Controller-clock reading at reference time(s) ``ref_ns``.

        Examples
        --------
        >>> from hiltime.clock import fit_clock
        >>> from hiltime.clock.synth import make_pair
        >>> p = make_pair(2000, drift_ppm=-30.0, seed=4)
        >>> f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
        >>> t = int(p.fwd_send_ref[100])
        >>> abs(f.to_ref(f.to_local(t)) - t) <= 1
        True
        """
        ref = np.asarray(ref_ns, dtype=np.int64)
        out = ref + np.asarray(self.offset_at(ref), dtype=np.int64)
        return int(out) if out.ndim == 0 else out

    @overload
    def to_ref(self, local_ns: int | np.integer) -> int: ...
    @overload
    def to_ref(self, local_ns: npt.NDArray[Any]) -> I64: ...
    @overload
    def to_ref(self, local_ns: npt.ArrayLike) -> I64 | int: ...

    def to_ref(self, local_ns: npt.ArrayLike) -> I64 | int:
        """Reference time at which the controller clock read ``local_ns``.

        A local reading inside a backward step occurs twice; it is mapped
        to the later segment.  One inside a forward step never occurred; it
        is extrapolated from the earlier segment.
        """
        loc = np.asarray(local_ns, dtype=np.int64)
        local_starts = self._starts + self._offsets
        k = np.zeros(loc.shape, dtype=np.intp)
        for j in range(1, len(local_starts)):
            k = np.where(loc >= local_starts[j], j, k)
        u = loc - self._starts[k] - self._offsets[k]
        r = self._rates[k]
        out = self._starts[k] + u - np.round(u.astype(np.float64) * (r / (1.0 + r))).astype(np.int64)
        return int(out) if out.ndim == 0 else out

    def correct_interval(self, local_start_ns: npt.ArrayLike,
                         local_end_ns: npt.ArrayLike) -> I64 | int:
        """Reference-clock length of controller-clock intervals (e.g. Δt_B).

        Removes the drift, and a step that falls inside an interval.

        Examples
        --------
        >>> from hiltime.clock import fit_clock
        >>> from hiltime.clock.synth import make_pair
        >>> p = make_pair(2000, drift_ppm=500.0, seed=5)
        >>> f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
        >>> s = int(p.fwd_recv_local[10])
        >>> # one controller second at +500 ppm lasts 1/(1 + 500e-6) s of reference time
        >>> abs(f.correct_interval(s, s + 1_000_000_000) - 999_500_250) < 200
        True
        """
        a = np.asarray(self.to_ref(local_start_ns), dtype=np.int64)
        b = np.asarray(self.to_ref(local_end_ns), dtype=np.int64)
        out = b - a
        return int(out) if out.ndim == 0 else out

    def duration_to_ref(self, local_duration_ns: npt.ArrayLike,
                        at_ref_ns: npt.ArrayLike | None = None) -> I64 | int:
        """Scale controller-clock durations to the reference clock by the drift.

        Uses the segment drift at ``at_ref_ns`` (default: the mean drift).
        Unlike :meth:`correct_interval` it knows nothing about steps.
        """
        d = np.asarray(local_duration_ns, dtype=np.int64)
        r: npt.NDArray[np.float64]
        if at_ref_ns is None:
            r = np.asarray(self.drift_ppm * 1e-6, dtype=np.float64)
        else:
            r = self._rates[self._seg_of_ref(np.asarray(at_ref_ns, dtype=np.int64))]
        out = d - np.round(d.astype(np.float64) * (r / (1.0 + r))).astype(np.int64)
        return int(out) if out.ndim == 0 else out

    # -- edges ------------------------------------------------------------------------
    def to_pandas(self) -> pd.DataFrame:
        """One row per packet: ``direction`` ("fwd"/"rev"), ``delay_ns``, ``residual_ns``."""
        import pandas as pd

        parts = []
        for name, delay in (("fwd", self.fwd_delay_ns), ("rev", self.rev_delay_ns)):
            parts.append(pd.DataFrame({
                "direction": name,
                "delay_ns": np.asarray(delay, dtype=np.int64),
                "residual_ns": np.asarray(self.residual_ns[name], dtype=np.int64),
            }))
        return pd.concat(parts, ignore_index=True)

    def segments_frame(self) -> pd.DataFrame:
        """The segments as a table (int64 ns, drift in ppm)."""
        import pandas as pd

        return pd.DataFrame(
            [(s.ref_start_ns, s.ref_end_ns, s.offset_start_ns, s.drift_ppm) for s in self.segments],
            columns=["ref_start_ns", "ref_end_ns", "offset_start_ns", "drift_ppm"],
        )

    def summary(self) -> dict[str, Any]:
        """Plain-JSON summary in seconds and ppm."""

        def stats(d: I64) -> dict[str, float | None]:
            if len(d) == 0:
                return {"min_s": None, "median_s": None, "mean_s": None, "max_s": None}
            return {"min_s": ns_to_s(int(d.min())), "median_s": ns_to_s(float(np.median(d))),
                    "mean_s": ns_to_s(float(d.mean())), "max_s": ns_to_s(int(d.max()))}

        return {
            "method": self.method,
            "directions": self.directions,
            "t0_ref_s": ns_to_s(self.t0_ref_ns),
            "offset_s": ns_to_s(self.offset_ns),
            "drift_ppm": self.drift_ppm,
            "drift_ppm_ols": self.drift_ppm_ols,
            "steps": [{"ref_time_s": ns_to_s(s.ref_time_ns), "size_s": ns_to_s(s.size_ns),
                       "index": s.index} for s in self.steps],
            "segments": [{"ref_start_s": ns_to_s(s.ref_start_ns), "ref_end_s": ns_to_s(s.ref_end_ns),
                          "offset_start_s": ns_to_s(s.offset_start_ns), "drift_ppm": s.drift_ppm}
                         for s in self.segments],
            "n_fwd": int(len(self.fwd_delay_ns)),
            "n_rev": int(len(self.rev_delay_ns)),
            "fwd_delay": stats(self.fwd_delay_ns),
            "rev_delay": stats(self.rev_delay_ns),
            "window_scale_s": ns_to_s(float(self.residual_ns.get("window_scale", 0.0))),
        }
