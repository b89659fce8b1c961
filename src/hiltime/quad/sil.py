"""Software-in-the-loop: plant and controller in one process, with added latency (§3.5.3, §4.1).

Timeline of one run, ticks ``j = 0..N`` at ``t_j = j Ts``:

* at tick ``j`` the plant emits the sensors ``y_j`` of its state ``x_j``;
* the controller turns ``y_j`` and the reference ``r_j`` into command ``u_j``,
  which *arrives* at the plant at tick ``j + n`` (``n`` = latency in samples),
  later by ``ceil(extra_j / Ts)`` ticks when a random extra delivery time
  ``extra_j`` is drawn;
* over ``[t_j, t_j+1]`` the plant applies the newest command that has arrived
  (the hover speed before any has).

So ``n = 1`` is the SIL of thesis §4.1 (round trip one sample time), and the
latency seen at tick ``j`` is ``j - k`` for the command ``u_k`` applied.  The
same compiled plant and controller kernels as :class:`QuadPlant` and
:class:`QuadController` run inside one numba loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..errors import ParameterError
from ..units import NS_PER_S, ns_to_s
from .kernels import DIVERGED_RAD, sil_loop
from .metrics import PulseMetrics, pulse_metrics, pulse_segments
from .params import (
    COMMAND_FIELDS,
    N_SENSORS,
    N_STATE,
    REFERENCE_FIELDS,
    SENSOR_FIELDS,
    STATE_FIELDS,
    ControllerGains,
    QuadParams,
)
from .reference import PulseReference

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SilRun:
    """One SIL flight: per-tick arrays (row ``j`` at ``t_ns[j] = j Ts``).

    Attributes
    ----------
    t_ns : int64 array (N+1,)
    state : (N+1, 12) true plant state, columns :data:`STATE_FIELDS`
    sensors : (N+1, 8) what the controller received, :data:`SENSOR_FIELDS`
    command : (N+1, 4) rotor speeds applied over ``[t_j, t_j+1]`` (rad/s)
    estimate : (N+1, 2) the Kalman filter's roll and pitch (rad)
    reference : (N+1, 4) set points, :data:`REFERENCE_FIELDS`
    applied_latency : int64 (N+1,) age in samples of the command applied at tick j (-1: none yet)
    latency_samples : int, the nominal latency ``n``
    diverged_at_ns : int or None, the time the attitude left +-1.5 rad (rows after it are NaN)
    """

    t_ns: npt.NDArray[np.int64]
    state: FloatArray
    sensors: FloatArray
    command: FloatArray
    estimate: FloatArray
    reference: FloatArray
    applied_latency: npt.NDArray[np.int64]
    latency_samples: int
    diverged_at_ns: int | None

    @property
    def diverged(self) -> bool:
        return self.diverged_at_ns is not None

    def metrics(self, axis: str = "roll") -> list[PulseMetrics]:
        """:func:`pulse_metrics` of the true attitude/altitude on one reference axis."""
        col = {"altitude": 2, "roll": 6, "pitch": 7, "yaw": 8}[axis]
        return pulse_metrics(self.t_ns, self.state[:, col], self.reference[:, REFERENCE_FIELDS.index(axis)])

    def decays(self, axis: str = "roll") -> bool:
        """Whether every pulse response on ``axis`` dies out within its pulse.

        The largest error ``|y - reference|`` in the last quarter of each rising
        segment must be below the largest in its second quarter (after the
        rise): a decaying oscillation passes, a growing one (the loop is
        unstable, even if it has not diverged yet) fails.
        """
        col = {"altitude": 2, "roll": 6, "pitch": 7, "yaw": 8}[axis]
        r = self.reference[:, REFERENCE_FIELDS.index(axis)]
        err = np.abs(self.state[:, col] - r)
        for lo, hi in pulse_segments(r, float(r[0])):
            q = (hi - lo) // 4
            if q < 1:
                continue
            late = err[lo + 3 * q : hi]
            early = err[lo + q : lo + 2 * q]
            if not (np.all(np.isfinite(late)) and late.max() < early.max()):
                return False
        return True

    def to_pandas(self) -> pd.DataFrame:
        """One row per tick: ``t_ns``, state, sensors (``sensor_*``), commands, estimates, references."""
        data: dict[str, npt.NDArray[np.generic]] = {"t_ns": self.t_ns}
        for i, name in enumerate(STATE_FIELDS):
            data[name] = self.state[:, i]
        for i, name in enumerate(SENSOR_FIELDS):
            data[f"sensor_{name}"] = self.sensors[:, i]
        for i, name in enumerate(COMMAND_FIELDS):
            data[name] = self.command[:, i]
        data["phi_est"] = self.estimate[:, 0]
        data["theta_est"] = self.estimate[:, 1]
        for i, name in enumerate(REFERENCE_FIELDS):
            data[f"ref_{name}"] = self.reference[:, i]
        data["applied_latency"] = self.applied_latency
        return pd.DataFrame(data)


def run_sil(
    params: QuadParams | None = None,
    latency: int = 1,
    *,
    gains: ControllerGains | None = None,
    duration_ns: int = 10 * NS_PER_S,
    reference: PulseReference | None = None,
    seed: int = 0,
    jitter_ns: int = 0,
) -> SilRun:
    """Fly plant and controller in one loop with a latency of ``latency`` samples.

    Parameters
    ----------
    params, gains : optional
        Model and controller (defaults: Luukkonen's quadcopter, default gains).
    latency : int
        Fixed round-trip latency in samples (>= 0; 1 is the thesis' SIL).
    duration_ns : int
        Flight time; the run has ``duration_ns // Ts + 1`` ticks.
    reference : PulseReference, optional
        Set points (default :meth:`PulseReference.roll`).
    seed : int
        IMU noise seed (same stream as ``QuadPlant(params, seed)``); the extra
        delivery times use an independent stream derived from it.
    jitter_ns : int
        Mean of an exponentially distributed extra delivery time added to
        each command (0: none).  A late command is skipped once a newer one
        has arrived, as with a receive buffer of one packet.

    Examples
    --------
    >>> run = run_sil(latency=1, duration_ns=3_000_000_000)
    >>> run.diverged, run.t_ns.size
    (False, 601)
    """
    params = params or QuadParams()
    gains = gains or ControllerGains()
    reference = reference or PulseReference.roll()
    if isinstance(latency, bool) or int(latency) != latency or latency < 0:
        raise ParameterError(f"run_sil: latency: must be an integer number of samples >= 0, got {latency!r}")
    if duration_ns <= 0:
        raise ParameterError(f"run_sil: duration_ns: must be > 0, got {duration_ns!r}")
    if jitter_ns < 0:
        raise ParameterError(f"run_sil: jitter_ns: must be >= 0, got {jitter_ns!r}")
    ts = params.sample_time_ns
    n_ticks = int(duration_ns) // ts + 1
    t_ns = np.arange(n_ticks, dtype=np.int64) * ts
    ref = reference.sample(t_ns)
    noise = np.random.default_rng(seed).standard_normal((n_ticks, N_SENSORS))
    avail = np.arange(n_ticks, dtype=np.int64) + int(latency)
    if jitter_ns > 0:
        extra = np.random.default_rng([seed, 1]).exponential(float(jitter_ns), n_ticks)
        avail += np.ceil(extra / ts).astype(np.int64)
    states = np.full((n_ticks, N_STATE), np.nan)
    sensors = np.full((n_ticks, N_SENSORS), np.nan)
    commands = np.full((n_ticks, 4), np.nan)
    estimates = np.full((n_ticks, 2), np.nan)
    applied = np.full(n_ticks, -1, dtype=np.int64)
    done = sil_loop(
        np.zeros(N_STATE), params.to_array(), gains.to_array(params), ts / NS_PER_S, params.substeps,
        ref, noise, avail, params.hover_omega, states, sensors, commands, estimates, applied,
    )
    diverged_at = None
    if done < n_ticks or not (abs(states[done - 1, 6]) < DIVERGED_RAD and abs(states[done - 1, 7]) < DIVERGED_RAD):
        diverged_at = int(t_ns[done - 1])
    return SilRun(t_ns, states, sensors, commands, estimates, ref, applied, int(latency), diverged_at)


@dataclass(frozen=True)
class SilCurve:
    """Rise time and overshoot of the roll pulse response against latency (thesis Fig. 4.2).

    Attributes (one entry per latency, arrays of equal length)
    ----------------------------------------------------------
    latency_samples : int64, the fixed latency n
    latency_s : float, n * Ts
    mean_applied_latency_samples : float, the mean age of the applied commands (> n with jitter)
    rise_time_s : float, mean 10-90 % rise time over the run's pulses (nan if none reached 90 %)
    overshoot_pct : float, mean overshoot in % over the pulses
    n_pulses : int64, pulses measured
    stable : bool, the run did not diverge and every pulse response was finite and decayed
    (:meth:`SilRun.decays`)
    runs : the SilRun of each latency when ``keep_runs`` was set, else empty
    """

    latency_samples: npt.NDArray[np.int64]
    latency_s: FloatArray
    mean_applied_latency_samples: FloatArray
    rise_time_s: FloatArray
    overshoot_pct: FloatArray
    n_pulses: npt.NDArray[np.int64]
    stable: npt.NDArray[np.bool_]
    sample_time_ns: int
    runs: tuple[SilRun, ...] = field(default=(), repr=False)

    def to_pandas(self) -> pd.DataFrame:
        return pd.DataFrame(
            {
                "latency_samples": self.latency_samples,
                "latency_s": self.latency_s,
                "mean_applied_latency_samples": self.mean_applied_latency_samples,
                "rise_time_s": self.rise_time_s,
                "overshoot_pct": self.overshoot_pct,
                "n_pulses": self.n_pulses,
                "stable": self.stable,
            }
        )

    def predict(self, latency_samples: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Rise time and overshoot at (possibly fractional) latencies, by linear interpolation.

        Only the stable part of the curve is used; latencies outside it give nan.
        """
        lat = np.asarray(latency_samples, dtype=np.float64)
        ok = self.stable & np.isfinite(self.rise_time_s)
        if not np.any(ok):
            nan = np.full(lat.shape, np.nan)
            return nan, nan.copy()
        x = self.latency_samples[ok].astype(np.float64)
        inside = (lat >= x.min()) & (lat <= x.max())
        rise = np.where(inside, np.interp(lat, x, self.rise_time_s[ok]), np.nan)
        over = np.where(inside, np.interp(lat, x, self.overshoot_pct[ok]), np.nan)
        return rise, over


def sil_curve(
    params: QuadParams | None = None,
    latencies: Sequence[int] = tuple(range(1, 13)),
    *,
    gains: ControllerGains | None = None,
    duration_ns: int = 10 * NS_PER_S,
    reference: PulseReference | None = None,
    seed: int = 0,
    jitter_ns: int = 0,
    keep_runs: bool = False,
) -> SilCurve:
    """Run :func:`run_sil` at each latency and measure the roll pulses.

    Rise time and overshoot are the means over the run's roll pulses of
    :func:`pulse_metrics` (python-control ``step_info`` on each rising segment
    with the pulse amplitude as final value).  A diverged run has nan metrics
    and ``stable = False``; a run whose oscillation grows without diverging
    yet keeps its (large) metrics, also with ``stable = False``.

    Examples
    --------
    >>> curve = sil_curve(latencies=[1, 6], duration_ns=4_000_000_000)
    >>> df = curve.to_pandas()
    >>> bool(df.overshoot_pct[1] > df.overshoot_pct[0])
    True
    """
    params = params or QuadParams()
    lats = [int(n) for n in latencies]
    if not lats:
        raise ParameterError("sil_curve: latencies: need at least one latency")
    rows = []
    runs = []
    for n in lats:
        run = run_sil(params, n, gains=gains, duration_ns=duration_ns, reference=reference, seed=seed, jitter_ns=jitter_ns)
        ms = run.metrics("roll")
        rise = np.array([m.rise_time_s for m in ms])
        over = np.array([m.overshoot_pct for m in ms])
        finite = bool(ms) and bool(np.all(np.isfinite(over)))
        stable = (not run.diverged) and finite and run.decays("roll")
        used = run.applied_latency[run.applied_latency >= 0]
        rows.append(
            (
                n,
                float(np.nanmean(rise)) if finite and np.any(np.isfinite(rise)) else np.nan,
                float(np.mean(over)) if finite else np.nan,
                len(ms),
                stable,
                float(np.mean(used)) if used.size else np.nan,
            )
        )
        if keep_runs:
            runs.append(run)
    lat_arr = np.array([r[0] for r in rows], dtype=np.int64)
    return SilCurve(
        latency_samples=lat_arr,
        latency_s=(lat_arr * ns_to_s(params.sample_time_ns)).astype(np.float64),
        mean_applied_latency_samples=np.array([r[5] for r in rows]),
        rise_time_s=np.array([r[1] for r in rows]),
        overshoot_pct=np.array([r[2] for r in rows]),
        n_pulses=np.array([r[3] for r in rows], dtype=np.int64),
        stable=np.array([r[4] for r in rows], dtype=bool),
        sample_time_ns=params.sample_time_ns,
        runs=tuple(runs),
    )


#: Largest latency (in sample times) a SIL run takes: far beyond any loop that still flies.
MAX_LATENCY_SAMPLES = 10_000


def parse_latencies(text: str) -> list[int]:
    """Parse a latency list: ``"3"``, ``"1..12"`` (inclusive), ``"1,2,5"``, or a mix ``"1..4,8"``.

    Examples
    --------
    >>> parse_latencies("1..4,8")
    [1, 2, 3, 4, 8]
    """
    out: list[int] = []
    for part in text.replace(" ", "").split(","):
        try:
            if ".." in part:
                lo_s, hi_s = part.split("..", 1)
                lo, hi = int(lo_s), int(hi_s)
            else:
                lo = hi = int(part)
        except ValueError:
            raise ParameterError(
                f"--latency: {text!r}: not a latency list (examples: 3, 1..12, 1,2,5)"
            ) from None
        if hi < lo:
            raise ParameterError(f"--latency: {text!r}: range {part!r} runs backwards")
        if lo < 0:
            raise ParameterError(f"--latency: {text!r}: latencies are sample counts >= 0")
        if hi > MAX_LATENCY_SAMPLES:  # checked before the range is built: its size is the user's number
            raise ParameterError(f"--latency: {text!r}: latencies are sample counts within 0..{MAX_LATENCY_SAMPLES}")
        out.extend(range(lo, hi + 1))
        if len(out) > 1000:
            raise ParameterError(f"--latency: {text!r}: more than 1000 latencies")
    return sorted(set(out))
