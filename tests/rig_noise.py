"""The real rig's own noise, measured in the run a test checks (helpers, not tests).

A real-time test cannot use a bound that the OS's scheduling decides.  These helpers measure,
from a run's captures and manifest, how much the machine disturbed that run, so a test can
assert relative to it, or skip -- with the figure -- where the machine was too loaded.

* :func:`true_delays`: each direction's one-way delivery time in system time.  The captures
  are mapped back through the controller clock the manifest declares; that clock is exact by
  construction (``test_rigrun_run.py::test_explicit_loopback_run`` checks it to the
  nanosecond on loopback, where both captures hold the same kernel timestamps).
* :func:`delivery_shift_ns`: how far the kernel's delivery time moved during the run (the
  range of per-window minima or medians).  On veth it switches between regimes ~1.5 us and
  ~17 us for seconds at a time, more on a loaded machine; no drift estimate from one-way
  delays can tell such a shift from drift better than ``shift / duration``.
* :func:`worst_lateness_ns`: the largest tick lateness of either endpoint (a process stall).
* :func:`tick_lateness_ns`: each tick's lateness, from the tick times a capture or the scope
  gives (how long the OS held the endpoint between its wake-up and the timestamp of the tick).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


def _to_system(manifest: dict[str, Any], local: I64) -> F64:
    """Controller-clock capture times back to system (plant) time; steps undone too."""
    cc = manifest["controller_clock"]
    d, tref, off = cc["drift_ppm"] * 1e-6, cc["t_ref_ns"], cc["offset_ns"]
    t = np.asarray(local, dtype=np.float64) - off
    for st in cc.get("steps", []):
        # a step at system time tref + at shows at local time tref + off + at (1 + d) + step
        t = np.where(t - tref >= st["at_ns"] * (1 + d) + st["step_ns"], t - st["step_ns"], t)
    return (t + d * tref) / (1 + d)


def true_delays(run: Any) -> dict[str, tuple[F64, F64]]:
    """``{"fwd": (t_s, delay_ns), "rev": (t_s, delay_ns)}``: send time (s from the first
    plant send) and one-way delay of every packet seen in both captures."""
    plant_sent = {r: t for t, r, _ in run.p_sent}
    ctrl_sent = {s: t for t, _, s in run.c_sent}
    t0 = run.p_sent[0][0]
    fwd = np.array([(plant_sent[r], t) for t, r, _ in run.c_recv if r in plant_sent], dtype=np.int64)
    rev = np.array([(ctrl_sent[s], t) for t, _, s in run.p_recv if s in ctrl_sent], dtype=np.int64)
    f_d = _to_system(run.manifest, fwd[:, 1]) - fwd[:, 0]
    r_tx = _to_system(run.manifest, rev[:, 0])
    r_d = rev[:, 1] - r_tx
    return {"fwd": ((fwd[:, 0] - t0) / 1e9, f_d), "rev": ((r_tx - t0) / 1e9, r_d)}


def delivery_shift_ns(t_s: F64, d_ns: F64, stat: str = "min", window_s: float = 0.5) -> float:
    """Range over ``window_s`` windows of the per-window minimum (or median) delay."""
    w = np.floor(np.asarray(t_s) / window_s).astype(np.int64)
    vals = [float(np.min(d_ns[w == i]) if stat == "min" else np.median(d_ns[w == i]))
            for i in np.unique(w) if np.count_nonzero(w == i) >= 20]
    return max(vals) - min(vals) if vals else 0.0


def drift_resolution_ppm(run: Any, stat: str = "min") -> tuple[float, dict[str, float]]:
    """``max shift / duration`` (us/s = ppm) over both directions, and each direction's shift (us)."""
    shifts = {k: delivery_shift_ns(t, d, stat) / 1e3 for k, (t, d) in true_delays(run).items()}
    duration_s = run.manifest["duration_ns"] / 1e9
    return max(shifts.values()) / duration_s, shifts


def worst_lateness_ns(manifest: dict[str, Any]) -> int:
    """The largest tick lateness of either endpoint in the run (ns)."""
    return max(int(ep["tick"]["lateness_max_ns"]) for ep in manifest["endpoints"].values())


def tick_lateness_ns(tick_t: Any, period_ns: int, window: int = 200) -> I64:
    """How late each tick's timestamp is against the run's own grid of ``period_ns`` (ns, >= 0).

    The grid is the earliest ``t_k - k * period`` within ``window`` ticks either side (a local
    lower envelope: a skipped tick or a clock step only moves it locally).  A tick the OS held
    up between the endpoint's wake-up (and drain of its FIFO) and the send or scope edge that
    timestamps it is late by that long: an arrival meanwhile may count for either tick.

    Examples
    --------
    >>> tick_lateness_ns([0, 5_000, 10_300, 15_000, 20_000], 5_000).tolist()
    [0, 0, 300, 0, 0]
    """
    t = np.asarray(tick_t, dtype=np.int64)
    if t.size == 0:
        return t
    x = t - np.arange(t.size, dtype=np.int64) * np.int64(period_ns)
    pad = np.concatenate([np.full(window, x.max()), x, np.full(window, x.max())])
    lows = np.lib.stride_tricks.sliding_window_view(pad, 2 * window + 1).min(axis=1)
    return np.maximum(x - lows, 0)


def scope_steps_ns(run: Any) -> tuple[I64, I64]:
    """The controller's step edges from the run's ``scope.csv``, in its local clock (start, end)."""
    lines = (run.out / "scope.csv").read_text().splitlines()[2:]  # header, the zero row
    t = np.array([round(float(line.split(",")[0]) * 1e9) for line in lines], dtype=np.int64)
    t += int(run.manifest["scope"]["zero_local_ns"])
    return t[0::2], t[1::2]


def scope_matchable_fraction(run: Any, tol_ns: int = 50_000, band_ns: int = 0) -> float:
    """The fraction of scope pulses that a pulse -> reply alignment with tolerance ``tol_ns``
    can match: those whose own reply (the one the controller sent during that step, from its
    capture) lies within ``tol_ns`` of the run's typical lag (the median ``reply - end``).

    A step the OS held up between its send and its end has a reply too far from its end (a
    wide pulse); a tick with no reply has none.  This is what the load did to the run.
    With ``band_ns``: the fraction of pulses whose reply lies within ``band_ns`` of the
    tolerance's edge instead (an aligner whose typical lag is a few us from the median may
    count those either side).
    """
    starts, ends = scope_steps_ns(run)
    sent = np.sort(np.array([t for t, _, _ in run.c_sent], dtype=np.int64))
    k = np.searchsorted(starts, sent, side="right") - 1  # the step each reply left in
    inside = (k >= 0) & (sent <= ends[np.clip(k, 0, None)])
    own = np.full(starts.size, -1, dtype=np.int64)
    own[k[inside][::-1]] = np.flatnonzero(inside)[::-1]  # the first reply of each step
    has = own >= 0
    if not has.any():
        return 0.0
    dist = np.abs(sent[own[has]] - ends[has] - np.median(sent[own[has]] - ends[has]))
    if band_ns:
        return float(np.count_nonzero(np.abs(dist - tol_ns) <= band_ns) / starts.size)
    return float(np.count_nonzero(dist <= tol_ns) / starts.size)
