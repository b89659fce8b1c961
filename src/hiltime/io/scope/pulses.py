"""Edges and pulses of the controller's GPIO pin (thesis §3.5.1, Fig. 4.3a).

Analog channels become edges through a Schmitt trigger (threshold with
hysteresis; the edge time is where the signal crosses the threshold itself,
interpolated between samples); digital channels already are edges.  Unless
given, an analog channel's threshold is the midpoint of its own two levels,
the hysteresis comes from its noise and glitches are stretches shorter than
2.5 sample intervals (:mod:`.levels`); a channel without two clear levels is
refused.  Glitches (a high or low stretch shorter than ``min_glitch_ns``) are
removed, then edges become pulses under one of two conventions:

* ``"level"``: the pin is high during the control step: a pulse runs from a
  rising edge to the next falling edge; T_e is its width.
* ``"start-end"``: a short pulse marks the step's start and another its end
  (thesis Fig. 4.3a); T_e is the interval between the two rising edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ...errors import AnalysisError, ParameterError
from ._trace import ScopeTrace, uniform_interval
from .levels import GLITCH_SAMPLES, Levels, measure_levels

I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]

SEMANTICS = ("level", "start-end")


@dataclass
class Edges:
    """Transitions of one channel: ``t_ns`` and the level after each (1 = rising)."""

    channel: str
    t_ns: I64
    level: U8
    initial: int  # level before the first edge
    threshold: float | None = None  # volts, analog channels only
    hysteresis: float | None = None
    levels: Levels | None = None  # the channel's two levels (analog)
    min_glitch_ns: int = 0  # stretches shorter than this were removed
    glitches: int = 0  # how many

    @property
    def rising_ns(self) -> I64:
        return self.t_ns[self.level == 1]

    @property
    def falling_ns(self) -> I64:
        return self.t_ns[self.level == 0]

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass
class Pulses:
    """Pulses found on one channel; times in scope ns; ``width_ns = end_ns - start_ns`` is T_e."""

    start_ns: I64
    end_ns: I64
    channel: str = ""
    semantics: str = "level"
    threshold: float | None = None
    hysteresis: float | None = None
    min_glitch_ns: int = 0
    glitches: int = 0  # high or low stretches removed as glitches
    levels: Levels | None = None  # the channel's two levels (analog)

    def describe(self) -> str | None:
        """How an analog channel was read, in words (None for a digital one)."""
        if self.threshold is None:
            return None
        lv = f"levels {self.levels.low:.3f} / {self.levels.high:.3f} V, " if self.levels is not None else ""
        return (f"channel {self.channel!r}: {lv}threshold {self.threshold:.3f} V, hysteresis {self.hysteresis or 0:.3f} V, "
                f"{self.glitches} glitch(es) shorter than {self.min_glitch_ns / 1e3:g} us removed")

    @property
    def width_ns(self) -> I64:
        return (self.end_ns - self.start_ns).astype(np.int64)

    def __len__(self) -> int:
        return int(self.start_ns.size)

    def to_pandas(self) -> Any:
        import pandas as pd

        return pd.DataFrame({"start_ns": self.start_ns, "end_ns": self.end_ns, "width_ns": self.width_ns})


def _pick_channel(tr: ScopeTrace, channel: str | None) -> str:
    if channel is None:
        if not tr.channels:
            raise ParameterError(f"{tr.path}: the file has no channels")
        return tr.channels[0]
    if channel not in tr.digital and channel not in tr.analog:
        raise ParameterError(f"{tr.path}: no channel {channel!r} (channels: {', '.join(tr.channels)})")
    return channel


def schmitt_edges(t: I64, v: F64, threshold: float, hysteresis: float) -> tuple[I64, U8, int]:
    """Edges of a sampled signal through a Schmitt trigger.

    The state goes high when ``v >= threshold + hysteresis/2`` and low when
    ``v <= threshold - hysteresis/2``; each edge is timed where the signal
    last crossed ``threshold`` before the switch, interpolated linearly.

    Examples
    --------
    >>> t = np.arange(6, dtype=np.int64) * 10
    >>> schmitt_edges(t, np.array([0., 0., 1., 1., 0., 0.]), 0.5, 0.1)
    (array([15, 35]), array([1, 0], dtype=uint8), 0)
    """
    ok = ~np.isnan(v)  # gaps are dropped; ±inf (overrange) is clipped to the rails below
    if not ok.all():  # copies only when there is something to drop
        t, v = t[ok], v[ok]
    del ok
    if v.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.uint8), 0
    inf = np.isinf(v)
    if inf.any():
        fin = v[~inf]
        lo_v, hi_v = (float(fin.min()), float(fin.max())) if fin.size else (threshold, threshold)
        v = np.clip(v, min(lo_v, threshold), max(hi_v, threshold))  # overrange (±inf) -> rail
    del inf
    upper, lower = threshold + hysteresis / 2, threshold - hysteresis / 2
    n = v.size
    initial = int(v[0] >= threshold)
    # The state follows the last sample outside the band: find where that changes, using only
    # the indices of such samples (no per-sample state arrays: memory stays near the input's).
    hi = v >= upper
    dec = np.flatnonzero(hi | (v <= lower))
    ds = hi[dec]
    del hi
    if dec.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.uint8), initial
    state0 = bool(ds[0]) if dec[0] == 0 else bool(initial)
    chg = np.empty(ds.size, bool)
    chg[0] = ds[0] != state0
    chg[1:] = ds[1:] != ds[:-1]
    k = dec[chg]
    rising = ds[chg]
    del dec, ds, chg
    if k.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.uint8), int(state0)
    # Each edge is timed at the last crossing of the threshold itself before the switch: walk
    # back from the sample before the switch (a few steps: only across the hysteresis band).
    j = k - 1
    todo = np.flatnonzero(np.where(rising, v[j] >= threshold, v[j] <= threshold) & (j >= 0))
    while todo.size:
        j[todo] -= 1
        jj = j[todo]
        still = jj >= 0
        jj = np.maximum(jj, 0)
        todo = todo[still & np.where(rising[todo], v[jj] >= threshold, v[jj] <= threshold)]
    j = np.clip(j, 0, n - 2)
    v0, v1 = v[j], v[j + 1]
    dv = v1 - v0
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(dv != 0, (threshold - v0) / dv, 0.5)
    frac = np.clip(frac, 0.0, 1.0)
    te = t[j] + np.rint(frac * (t[j + 1] - t[j]).astype(np.float64)).astype(np.int64)
    return te.astype(np.int64), rising.astype(np.uint8), int(state0)


def remove_glitches(t: I64, level: U8, min_glitch_ns: int) -> tuple[I64, U8]:
    """Drop every high or low stretch shorter than ``min_glitch_ns`` (both its edges).

    Examples
    --------
    >>> remove_glitches(np.array([0, 100, 103, 500]), np.array([1, 0, 1, 0], np.uint8), 10)
    (array([  0, 500]), array([1, 0], dtype=uint8))
    """
    if min_glitch_ns <= 0 or t.size < 2:
        return t, level
    tl, ll = t.tolist(), level.tolist()
    st: list[int] = []
    for i in range(len(tl)):
        if st and tl[i] - tl[st[-1]] < min_glitch_ns and ll[i] != ll[st[-1]]:
            st.pop()  # the stretch since the previous edge is a glitch: drop both edges
            continue
        if st and ll[i] == ll[st[-1]]:
            continue  # a repeat after a removed glitch: no transition
        st.append(i)
    keep = np.asarray(st, dtype=np.int64)
    return t[keep], level[keep]


def _interval(tr: ScopeTrace, t: I64) -> int | None:
    if tr.sample_interval_ns:
        return int(tr.sample_interval_ns)
    u = uniform_interval(t)
    if u is None and t.size > 1:
        d = np.diff(t)
        d = d[d > 0]
        u = int(np.median(d)) if d.size else None
    return u


def _analog_settings(
    tr: ScopeTrace, name: str, t: I64, v: F64, threshold: float | None, hysteresis: float | None, min_glitch_ns: int | None,
) -> tuple[float, float, int, Levels | None]:
    """Threshold, hysteresis and glitch length of an analog channel: given, or from its levels."""
    for what, x in (("threshold", threshold), ("hysteresis", hysteresis)):
        if x is not None and not np.isfinite(x):
            raise ParameterError(f"{what} must be a finite number of volts, got {x}")
    if hysteresis is not None and hysteresis < 0:
        raise ParameterError(f"hysteresis must be >= 0, got {hysteresis}")
    lv = measure_levels(v)
    clear = lv is not None and lv.problem() is None
    if threshold is None:
        if not clear:
            why = "fewer than 4 samples" if lv is None else lv.problem()
            raise AnalysisError(f"{tr.path}: channel {name!r}: no two clear signal levels ({why}): give the threshold (--threshold VOLTS)")
        assert lv is not None
        thr = lv.threshold
    else:
        thr = float(threshold)
    if hysteresis is not None:
        hys = float(hysteresis)
    elif clear:
        assert lv is not None
        hys = lv.hysteresis
    else:
        fin = v[np.isfinite(v)]
        p5, p95 = (float(x) for x in np.percentile(fin, [5, 95]))
        hys = 0.1 * (p95 - p5)
    if min_glitch_ns is None:
        si = _interval(tr, t)
        min_glitch_ns = int(round(GLITCH_SAMPLES * si)) if si else 0
    return thr, hys, min_glitch_ns, lv


def find_edges(
    tr: ScopeTrace,
    channel: str | None = None,
    threshold: float | None = None,
    hysteresis: float | None = None,
    min_glitch_ns: int | None = None,
) -> Edges:
    """Edges of one channel (the first when ``channel`` is None).

    For an analog channel the default threshold is the midpoint of the
    channel's two levels, the default hysteresis six times its noise (within
    10-50 % of the swing) and the default ``min_glitch_ns`` 2.5 sample
    intervals (see :mod:`hiltime.io.scope.levels`); without a threshold, a
    channel with no two clear levels raises :class:`~hiltime.errors.AnalysisError`.
    Digital channels keep every edge unless ``min_glitch_ns`` is given.

    Examples
    --------
    >>> tr = ScopeTrace("x", "saleae2-digital", ["D"], digital={"D": (np.array([0, 5, 9]), np.array([0, 1, 0], np.uint8))})
    >>> e = find_edges(tr)
    >>> e.rising_ns.tolist(), e.falling_ns.tolist()
    ([5], [9])
    """
    name = _pick_channel(tr, channel)
    if min_glitch_ns is not None and min_glitch_ns < 0:
        raise ParameterError(f"min_glitch_ns must be >= 0, got {min_glitch_ns}")
    lv: Levels | None = None
    if name in tr.digital:
        t, lvl = tr.digital[name]
        t = np.asarray(t, np.int64)
        lvl = np.asarray(lvl, np.uint8)
        if lvl.size == 0:
            return Edges(name, np.zeros(0, np.int64), np.zeros(0, np.uint8), 0)
        change = np.flatnonzero(lvl[1:] != lvl[:-1]) + 1
        et, el, initial = t[change], lvl[change], int(lvl[0])
        thr = hys = None
        glitch = int(min_glitch_ns or 0)
    else:
        t, v = tr.analog[name]
        t, v = np.asarray(t, np.int64), np.asarray(v, np.float64)
        if not np.isfinite(v).any():
            return Edges(name, np.zeros(0, np.int64), np.zeros(0, np.uint8), 0, threshold, hysteresis)
        thr, hys, glitch, lv = _analog_settings(tr, name, t, v, threshold, hysteresis, min_glitch_ns)
        et, el, initial = schmitt_edges(t, v, thr, hys)
    n_before = int(et.size)
    if glitch > 0 and et.size:
        # Include the initial level so that a glitch right after the start is caught too.
        t0 = int(et[0]) - glitch - 1
        tt, ll = remove_glitches(np.concatenate(([t0], et)), np.concatenate(([initial], el)).astype(np.uint8), glitch)
        et, el = tt[1:], ll[1:]  # the virtual first edge at t0 is never a glitch
    return Edges(name, et.astype(np.int64), el.astype(np.uint8), initial, thr, hys, lv, glitch, (n_before - int(et.size)) // 2)


def extract_pulses(
    tr: ScopeTrace,
    channel: str | None = None,
    semantics: str = "level",
    threshold: float | None = None,
    hysteresis: float | None = None,
    min_glitch_ns: int | None = None,
) -> Pulses:
    """Pulses (control steps) on one channel of a scope trace.

    Parameters
    ----------
    tr
        From :func:`read_scope`.
    channel
        Channel name; the first channel when None.
    semantics
        ``"level"`` (high during the step) or ``"start-end"`` (one pulse at the
        start, one at the end; the step runs between their rising edges).
    threshold, hysteresis
        Volts, analog channels only (defaults: from the channel's two levels,
        see :func:`find_edges`).
    min_glitch_ns
        High or low stretches shorter than this are removed first (default:
        2.5 sample intervals on analog channels, none on digital ones).

    Returns
    -------
    Pulses
        ``start_ns``, ``end_ns`` (scope time) of each complete step; a step cut
        by the start or end of the record is left out.

    Examples
    --------
    >>> d = {"D": (np.array([0, 100, 127, 5100, 5127]), np.array([0, 1, 0, 1, 0], np.uint8))}
    >>> extract_pulses(ScopeTrace("x", "saleae2-digital", ["D"], digital=d)).width_ns.tolist()
    [27, 27]
    >>> extract_pulses(ScopeTrace("x", "saleae2-digital", ["D"], digital=d), semantics="start-end").width_ns.tolist()
    [5000]
    """
    if semantics not in SEMANTICS:
        raise ParameterError(f"pulse semantics must be one of {', '.join(SEMANTICS)}, got {semantics!r}")
    e = find_edges(tr, channel, threshold, hysteresis, min_glitch_ns)
    if semantics == "level":
        s, en = _level_pulses(e.t_ns, e.level)
    else:
        s, en = _start_end_pulses(e.rising_ns)
    return Pulses(s, en, e.channel, semantics, e.threshold, e.hysteresis, e.min_glitch_ns, e.glitches, e.levels)


def _level_pulses(t: I64, level: U8) -> tuple[I64, I64]:
    r = np.flatnonzero(level[:-1] == 1)
    r = r[level[r + 1] == 0]
    return t[r].astype(np.int64), t[r + 1].astype(np.int64)


def _start_end_pulses(r: I64) -> tuple[I64, I64]:
    """Pair rising edges (start, end): a pair's gap is shorter than the gap after it.

    An edge whose next gap is longer than the one after that has lost its
    partner (or is the end of a step cut by the record's start) and is skipped.
    """
    rl = r.tolist()
    n = len(rl)
    s: list[int] = []
    e: list[int] = []
    i = 0
    while i + 1 < n:
        d0 = rl[i + 1] - rl[i]
        if i + 2 < n and rl[i + 2] - rl[i + 1] < d0:
            i += 1
            continue
        s.append(rl[i])
        e.append(rl[i + 1])
        i += 2
    return np.asarray(s, dtype=np.int64), np.asarray(e, dtype=np.int64)
