"""The gap between a measurement and a simulation: one number in [0, 1].

Definition (also in the README, "The gap")
------------------------------------------------------
The gap is the plain mean, over the compared *terms* that both sides can compute,
of a bounded distance in [0, 1] *above the noise floor* of that term, so that two
independent runs of the same model score about 0 and runs that share nothing
score about 1:

- **distribution terms** (``T_r``, ``D_q1``, ``D_q2``, ``dt_P``, ``d_fwd``, ``d_rev``
  per round; ``T_e``, ``tick_interval`` per controller step; ``plant_lag``, the plant's
  send times minus its nominal tick grid): the two-sample
  Kolmogorov–Smirnov statistic ``D`` minus its 1 % critical value
  ``c = 1.63 sqrt((n+m)/(n m))``, as ``max(0, D - c) / (1 - c)``; for the per-round
  values n and m are effective sizes ``n (1 - rho) / (1 + rho)`` (lag-1 autocorrelation
  rho), since a queuing delay persists over many rounds; tick intervals are compared
  in 5 us bins (the scope's resolution);
- **tail terms** (``d_fwd``, ``d_rev``, ``T_e``, ``tick_interval``, ``plant_lag``): the counts of
  values beyond ``median + 8 sigma`` of the measurement (sigma from the MAD, at least
  20 us), compared as a count term — the KS statistic cannot see a 0.2 % tail;
- **series terms** (thesis Fig. 4.10): ``offset`` (``t_PD - t_PO``, median-filtered
  over 101 rounds) and ``dt_P`` (median-filtered over 201 rounds, about 1 s at 5 ms:
  the drift-driven sawtooth, not the rare spikes, which the tail and count terms judge;
  validation shows the 1 s moving averages of dt_P and T_r); the RMS difference of the filtered series minus three times its noise
  floor, divided by a scale (100 us for the offset, one sample time for the
  others), clipped to [0, 1];
- **count terms** (wire loss each way, drops at each buffer, empty reads at each
  host, reordered arrivals each way): ``max(0, |a - b| - 3 sqrt(a + b + 1)) / (a + b + 1)``.

The weights are equal; a term one side cannot compute (e.g. ``T_e`` without a scope,
or the plant's drops and empty reads when its packets carry no ``consumed`` field:
``Observables.unknown``) is left out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from numba import njit
from scipy.ndimage import median_filter

from .observe import Observables

F64 = npt.NDArray[np.float64]

DIST_TERMS = ("T_r", "D_q1", "D_q2", "dt_P", "d_fwd", "d_rev")
SAMPLE_TERMS = ("T_e", "tick_interval", "plant_lag")
TAIL_TERMS = ("d_fwd", "d_rev", "T_e", "tick_interval", "plant_lag")
SERIES_TERMS = {"offset": ("median", 101, 100_000.0), "dt_P": ("median", 201, None)}
#: compared in validation only: a queue backlog that a random spike starts persists, so the
#: filtered T_r of two runs of the same model may differ by a sample time for many rounds
VALIDATION_SERIES = {"T_r": ("mean", 200, None)}
COUNT_TERMS = ("fwd_lost", "rev_lost", "ctrl_dropped", "plant_dropped", "ctrl_empty", "plant_empty",
               "fwd_reordered", "rev_reordered")


def ks_statistic(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Two-sample Kolmogorov–Smirnov statistic (NaN ignored; 0 if either side is empty).

    Examples
    --------
    >>> ks_statistic([1, 2, 3], [1, 2, 3]), ks_statistic([1, 2], [5, 6])
    (0.0, 1.0)
    """
    return ks_sorted(_sorted_finite(np.asarray(a, dtype=np.float64)), _sorted_finite(np.asarray(b, dtype=np.float64)))


def _sorted_finite(v: F64) -> F64:
    return np.sort(v[np.isfinite(v)])


def ks_sorted(x: F64, y: F64) -> float:
    """:func:`ks_statistic` of two sorted arrays of finite values (one linear merge, compiled)."""
    if x.size == 0 or y.size == 0:
        return 0.0
    return float(_ks_merge(np.ascontiguousarray(x, dtype=np.float64), np.ascontiguousarray(y, dtype=np.float64)))


@njit(cache=True, nogil=True)
def _ks_merge(x, y):  # type: ignore[no-untyped-def]
    # walk both sorted arrays; after each run of equal values, compare the two empirical CDFs
    nx, ny = x.shape[0], y.shape[0]
    i = 0
    j = 0
    d = 0.0
    while i < nx or j < ny:
        if j >= ny or (i < nx and x[i] <= y[j]):
            v = x[i]
        else:
            v = y[j]
        while i < nx and x[i] == v:
            i += 1
        while j < ny and y[j] == v:
            j += 1
        diff = abs(i / nx - j / ny)
        if diff > d:
            d = diff
    return d


def effective_n(x: F64) -> float:
    """Sample size corrected for autocorrelation, ``n (1 - rho) / (1 + rho)`` (AR(1), lag-1 rho of the
    finite values in order; rho clipped to [0, 0.99])."""
    v = x[np.isfinite(x)]
    n = v.size
    if n < 3 or float(v.std()) == 0.0:
        return float(n)
    rho = float(np.corrcoef(v[:-1], v[1:])[0, 1])
    rho = min(max(rho if np.isfinite(rho) else 0.0, 0.0), 0.99)
    return n * (1 - rho) / (1 + rho)


def ks_term(a: F64, b: F64, serial: bool = False) -> float | None:
    """``max(0, D - c) / (1 - c)`` with the 1 % critical value ``c``; None if a side has < 10 values.

    With ``serial`` the sizes are corrected for autocorrelation (:func:`effective_n`):
    per-round values such as queuing delays persist over many rounds."""
    n = float(np.isfinite(a).sum())
    m = float(np.isfinite(b).sum())
    if n < 10 or m < 10:
        return None
    if serial:
        n, m = max(effective_n(a), 2.0), max(effective_n(b), 2.0)
    c = min(1.63 * np.sqrt((n + m) / (n * m)), 0.99)
    return float(max(0.0, ks_statistic(a, b) - c) / (1 - c))


def count_term(a: int, b: int) -> float:
    """Bounded difference of two event counts beyond Poisson noise.

    Examples
    --------
    >>> count_term(10, 10), count_term(0, 0), round(count_term(100, 0), 2)
    (0.0, 0.0, 0.69)
    """
    s = a + b + 1.0
    return float(max(0.0, abs(a - b) - 3.0 * np.sqrt(s)) / s)


def robust_sigma(x: F64) -> float:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def tail_threshold(x: F64) -> float | None:
    """``median + 8 sigma`` (sigma from the MAD, >= 20 us) of the finite values, or None."""
    v = x[np.isfinite(x)]
    if v.size < 10:
        return None
    return float(np.median(v) + 8.0 * max(robust_sigma(v), 20_000.0))


def lowpass(x: F64, how: str, window: int) -> F64:
    """NaN-aware low-pass filter of a per-round series (moving mean or median)."""
    v = np.asarray(x, dtype=np.float64)
    ok = np.isfinite(v)
    if ok.sum() < 2:
        return np.full(v.shape, np.nan)
    idx = np.arange(v.size)
    filled = np.interp(idx, idx[ok], v[ok])
    if how == "median":
        out = median_filter(filled, size=window, mode="nearest")
    else:
        k = np.ones(window) / window
        pad = window // 2
        ext = np.concatenate([np.full(pad, filled[0]), filled, np.full(window - 1 - pad, filled[-1])])
        out = np.convolve(ext, k, mode="valid")
    return np.asarray(out, dtype=np.float64)


def series_term(a: F64, b: F64, how: str, window: int, scale: float) -> float | None:
    """Bounded RMS difference of the low-pass filtered series, above its noise floor."""
    n = min(a.size, b.size)
    a, b = a[:n], b[:n]
    if np.isfinite(a).sum() < 2 * window or np.isfinite(b).sum() < 2 * window:
        return None
    fa, fb = lowpass(a, how, window), lowpass(b, how, window)
    rms = float(np.sqrt(np.mean((fa - fb) ** 2)))
    noise = robust_sigma(a - fa) + robust_sigma(b - fb)
    floor = 3.0 * noise * (1.25 if how == "median" else 1.0) / np.sqrt(window)
    return float(min(1.0, max(0.0, rms - floor) / scale))


@dataclass
class Gap:
    """The gap and its terms.

    Attributes
    ----------
    value : float
        Mean of the terms, in [0, 1] (0 = indistinguishable).
    terms : dict of str -> float
        ``"ks:T_r"``, ``"tail:d_fwd"``, ``"series:offset"``, ``"count:ctrl_dropped"`` ...
    detail : dict of str -> dict
        What each term compared (counts of both sides, thresholds).
    """

    value: float
    terms: dict[str, float]
    detail: dict[str, dict[str, Any]]

    def worst(self, k: int = 3) -> list[tuple[str, float]]:
        """The ``k`` largest terms, largest first (only those > 0)."""
        items = sorted(self.terms.items(), key=lambda t: -t[1])
        return [(n, v) for n, v in items[:k] if v > 0]

    def to_pandas(self) -> pd.DataFrame:
        return pd.DataFrame({"term": list(self.terms), "distance": list(self.terms.values())})


def _memo(obs: Observables, key: tuple[Any, ...], fn: Any) -> Any:
    """Per-observables cache of what a side contributes to every comparison (the measurement is
    compared with many simulations, a simulation with the measurement and with another run)."""
    cache = obs.__dict__.setdefault("_gap_memo", {})
    if key not in cache:
        cache[key] = fn()
    return cache[key]


def _side(obs: Observables, kind: str, name: str, v: F64, serial: bool) -> tuple[F64, float, float]:
    """(sorted finite values, size for the critical value, median) of one side's quantity."""
    def make() -> tuple[F64, float, float]:
        x = _sorted_finite(v)
        size = max(effective_n(v), 2.0) if serial and x.size >= 10 else float(x.size)
        return x, size, float(np.median(x)) if x.size else float("nan")
    return _memo(obs, ("side", kind, name, v.size, serial), make)  # type: ignore[no-any-return]


def _ks_obs(meas: Observables, sim: Observables, kind: str, name: str, a: F64, b: F64,
            serial: bool) -> tuple[float | None, dict[str, float]]:
    """:func:`ks_term` with each side's preparation cached on its observables."""
    x, n, med_a = _side(meas, kind, name, a, serial)
    y, m, med_b = _side(sim, kind, name, b, serial)
    if x.size < 10 or y.size < 10:
        return None, {}
    c = min(1.63 * np.sqrt((n + m) / (n * m)), 0.99)
    t = float(max(0.0, ks_sorted(x, y) - c) / (1 - c))
    return t, {"measured_median_ns": med_a, "simulated_median_ns": med_b}


def _series_obs(meas: Observables, sim: Observables, name: str, how: str, window: int, scale: float,
                n: int) -> float | None:
    """:func:`series_term` with each side's filtered series cached on its observables."""
    a, b = meas.values[name][:n], sim.values[name][:n]
    if np.isfinite(a).sum() < 2 * window or np.isfinite(b).sum() < 2 * window:
        return None

    def filt(obs: Observables, v: F64) -> Any:
        def make() -> tuple[F64, float]:
            f = lowpass(v, how, window)
            return f, robust_sigma(v - f)
        return _memo(obs, ("series", name, how, window, n), make)

    fa, na = filt(meas, a)
    fb, nb = filt(sim, b)
    rms = float(np.sqrt(np.mean((fa - fb) ** 2)))
    floor = 3.0 * (na + nb) * (1.25 if how == "median" else 1.0) / np.sqrt(window)
    return float(min(1.0, max(0.0, rms - floor) / scale))


def compute_gap(meas: Observables, sim: Observables, sample_time_ns: int) -> Gap:
    """The gap between measured and simulated observables (see the module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> from hiltime.fitting.observe import Observables
    >>> rng = np.random.default_rng(0)
    >>> def obs(): return Observables({k: rng.normal(1e6, 1e4, 2000) for k in
    ...     ("T_r", "D_q1", "D_q2", "dt_P", "d_fwd", "d_rev", "offset")}, {}, {"fwd_lost": 0})
    >>> compute_gap(obs(), obs(), 5_000_000).value
    0.0
    """
    terms: dict[str, float] = {}
    detail: dict[str, dict[str, Any]] = {}
    n = min(meas.n_rounds, sim.n_rounds)
    unknown = meas.unknown | sim.unknown  # not determinable with the capture's payload layout
    for name in DIST_TERMS:
        if name in unknown:
            continue
        t, det = _ks_obs(meas, sim, "v", name, meas.values[name][:n], sim.values[name][:n], serial=True)
        if t is not None:
            terms[f"ks:{name}"] = t
            detail[f"ks:{name}"] = det
    for name in SAMPLE_TERMS:
        a, b = meas.samples.get(name, np.empty(0)), sim.samples.get(name, np.empty(0))
        t, det = _ks_obs(meas, sim, "s", name, a, b, serial=False)
        if t is not None:
            terms[f"ks:{name}"] = t
            detail[f"ks:{name}"] = det
    for name in TAIL_TERMS:
        a = meas.values[name][:n] if name in meas.values else meas.samples.get(name, np.empty(0))
        b = sim.values[name][:n] if name in sim.values else sim.samples.get(name, np.empty(0))
        if name == "tick_interval":
            a, b = np.abs(a), np.abs(b)
        thr = _memo(meas, ("thr", name, a.size), lambda a=a: tail_threshold(a))
        if thr is None or np.isfinite(b).sum() < 10:
            continue
        ca, cb = int((a > thr).sum()), int((b > thr).sum())
        # scale the simulated count to the measured number of values
        nb, na = max(int(np.isfinite(b).sum()), 1), int(np.isfinite(a).sum())
        cb_s = int(round(cb * na / nb))
        terms[f"tail:{name}"] = count_term(ca, cb_s)
        detail[f"tail:{name}"] = {"threshold_ns": thr, "measured": ca, "simulated": cb_s}
    for name, (how, window, scale) in SERIES_TERMS.items():
        t = _series_obs(meas, sim, name, how, window, scale if scale is not None else float(sample_time_ns), n)
        if t is not None:
            terms[f"series:{name}"] = t
    for name in COUNT_TERMS:
        if name in unknown:
            continue
        ka, kb = int(meas.counts.get(name, 0)), int(sim.counts.get(name, 0))
        terms[f"count:{name}"] = count_term(ka, kb)
        detail[f"count:{name}"] = {"measured": ka, "simulated": kb}
    value = float(np.mean(list(terms.values()))) if terms else 0.0
    return Gap(value=value, terms=terms, detail=detail)


#: terms a history-dependent state of the queues (a standing reply) moves as a whole
HISTORY_TERMS = ("ks:T_r", "ks:D_q1", "ks:D_q2", "ks:dt_P", "series:dt_P", "series:offset")
MAX_REPLICATIONS = 8


def replicated_gap(meas: Observables, sims: list[Observables], sample_time_ns: int,
                   more: Any = None, max_reps: int = MAX_REPLICATIONS) -> Gap:
    """The gap of a measurement against several runs of one model, judged against their spread.

    Each term is the smallest distance of the measurement to any run, less the largest
    distance between the first run and another (what the model's own randomness and its
    history-dependent states — a standing queue that one run has and another lacks —
    account for), at least 0.  When the measurement still differs in a term of
    :data:`HISTORY_TERMS`, ``more()`` (if given) adds a third run, and further runs while the
    runs disagree among themselves on such a term or nothing else differs, up to ``max_reps``:
    the measurement may be in a state the first runs all missed.
    With one run and no ``more`` this is :func:`compute_gap`.  The details are the closest run's.
    """
    runs = list(sims)
    gaps = [compute_gap(meas, s, sample_time_ns) for s in runs]
    if len(runs) == 1 and more is None:
        return gaps[0]
    spreads: list[Gap] = []

    def combine() -> tuple[dict[str, float], dict[str, float]]:
        spread: dict[str, float] = {}
        for sp in spreads:
            for k, v in sp.terms.items():
                spread[k] = max(spread.get(k, 0.0), v)
        terms = {}
        for name in gaps[0].terms:
            vals = [g.terms[name] for g in gaps if name in g.terms]
            terms[name] = max(0.0, min(vals) - spread.get(name, 0.0))
        return terms, spread

    while True:
        while len(spreads) < len(runs) - 1:
            spreads.append(compute_gap(runs[0], runs[len(spreads) + 1], sample_time_ns))
        terms, spread = combine()
        differs = [k for k in HISTORY_TERMS if terms.get(k, 0.0) > 0]
        unsettled = any(spread.get(k, 0.0) > 0 for k in differs)
        # nothing but such terms differs: the model may well be right, the runs in the wrong state
        only_history = bool(differs) and all(v <= 0 for k, v in terms.items() if k not in HISTORY_TERMS)
        # a third run whenever the measurement differs in such a term (the first two may both have
        # missed its state); more while the runs disagree among themselves or nothing else differs
        if more is None or len(runs) >= max_reps or not differs or (
                len(runs) >= 3 and not unsettled and not only_history):
            break
        runs.append(more())
        gaps.append(compute_gap(meas, runs[-1], sample_time_ns))
    closest = min(gaps, key=lambda g: g.value)
    detail = dict(closest.detail)
    detail["spread"] = {k: round(v, 4) for k, v in spread.items() if v > 0}
    detail["replications"] = {"runs": len(runs)}
    value = float(np.mean(list(terms.values()))) if terms else 0.0
    return Gap(value=value, terms=terms, detail=detail)


def where_series_differ(meas: Observables, sim: Observables, name: str, window: int = 200, k: int = 3) -> list[dict[str, Any]]:
    """Round ranges where the filtered series differ most (for the 'unknown effect' report)."""
    n = min(meas.n_rounds, sim.n_rounds)
    a, b = meas.values[name][:n], sim.values[name][:n]
    if np.isfinite(a).sum() < 2 or np.isfinite(b).sum() < 2:
        return []
    d = np.abs(lowpass(a, "mean", window) - lowpass(b, "mean", window))
    out: list[dict[str, Any]] = []
    taken = np.zeros(n, bool)
    for _ in range(k):
        dd = np.where(taken, -1.0, d)
        i = int(np.argmax(dd))
        if dd[i] <= 0:
            break
        lo, hi = max(0, i - window), min(n, i + window)
        taken[lo:hi] = True
        out.append({"rounds": [lo, hi - 1], "difference_ns": float(d[i])})
    return out
