"""The two levels of an analog GPIO trace, and the threshold, hysteresis and glitch length they imply.

A scope export of a GPIO pin is a two-level signal seen through noise, a finite
rise time and ringing.  Its amplitude histogram has two modes, one per level,
whatever the duty cycle (a 27 µs step every 5 ms is high for 0.5 % of the
samples, so percentiles of the whole trace both land on the low level).  The
levels are found by splitting the samples in two (from several starting
splits on the histogram, Otsu's among them, the split is moved to the midpoint
of the two classes' medians until it stays put; the one that separates the
levels by the most noise deviations wins) and are accepted only when they are *clear*: each class
holds samples, the levels are apart by many times the noise (estimated from
the median absolute deviation from each sample's level), few samples sit in between and few
lie beyond them by more than half the swing.  A sine, a triangle, noise alone or a flat line
has no two clear levels and is refused rather than turned into pulses -- also a flat line that
flickers over a few ADC steps: a real Tektronix MDO4104C export of an idle I2C bus reads
4.88 ... 5.28 V in steps of 0.08 V, the median absolute deviation is 0 (most samples sit on
5.04 or 5.12 V exactly), and 5.04 / 5.12 V passed for two clear levels, giving 3 pulses of
~100 ns; 32 % of its samples lie a step or more beyond those "levels".

Examples
--------
>>> import numpy as np
>>> v = np.r_[np.zeros(990), np.full(10, 3.3)] + 0.01 * np.sin(np.arange(1000))
>>> lv = find_levels(v)
>>> round(lv.low, 2), round(lv.high, 2), round(lv.threshold, 2)
(0.0, 3.3, 1.65)
>>> find_levels(np.sin(np.arange(1000) / 10)) is None
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]

#: The levels must be apart by at least this many noise standard deviations.
MIN_SEPARATION_SIGMA = 8.0
#: At most this fraction of the samples may sit in the middle half between the levels.
MAX_MIDDLE_FRACTION = 0.2
#: At most this fraction of the samples may lie beyond the levels by more than half the swing.
MAX_OUTER_FRACTION = 0.1
#: Hysteresis band: this many noise standard deviations, within [10 %, 50 %] of the swing.
HYSTERESIS_SIGMA = 6.0
#: Default glitch length in sample intervals: high or low stretches shorter than this are removed.
GLITCH_SAMPLES = 2.5

_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class Levels:
    """The two levels of a trace (volts), their noise, and why they are (not) clear.

    Attributes
    ----------
    low, high : float
        Median of the samples below and above the split.
    noise : float
        Standard deviation of the samples about their level (robust: 1.4826 x the median absolute
        deviation, pooled over both levels).
    middle_fraction : float
        Fraction of samples in the middle half between the levels (edges, ringing).
    counts : tuple of int
        Samples in the low and the high class.
    outer_fraction : float
        Fraction of samples below ``low`` or above ``high`` by more than half the swing (a flat
        line's noise split in two has many; a GPIO's overshoot and ringing few).
    """

    low: float
    high: float
    noise: float
    middle_fraction: float
    counts: tuple[int, int]
    outer_fraction: float = 0.0

    @property
    def swing(self) -> float:
        return self.high - self.low

    @property
    def threshold(self) -> float:
        """The 50 % level, where edges are timed."""
        return (self.low + self.high) / 2

    @property
    def hysteresis(self) -> float:
        """A band well above the noise, never more than half the swing."""
        return float(np.clip(HYSTERESIS_SIGMA * self.noise, 0.1 * self.swing, 0.5 * self.swing))

    def problem(self) -> str | None:
        """Why these are not two clear levels, or None when they are."""
        if min(self.counts) < 2 or self.swing <= 0:
            return "the samples sit at one level only"
        if self.swing < MIN_SEPARATION_SIGMA * self.noise:
            return (f"levels {self.low:.3g} V and {self.high:.3g} V are only {self.swing / self.noise:.1f} noise "
                    f"deviations ({self.noise:.3g} V) apart (need {MIN_SEPARATION_SIGMA:g})")
        if self.middle_fraction > MAX_MIDDLE_FRACTION:
            return f"{100 * self.middle_fraction:.0f} % of the samples lie between the levels {self.low:.3g} V and {self.high:.3g} V"
        if self.outer_fraction > MAX_OUTER_FRACTION:
            return (f"{100 * self.outer_fraction:.0f} % of the samples lie beyond the levels {self.low:.3g} V and "
                    f"{self.high:.3g} V by more than half their distance: noise on one level, not two levels")
        return None


_BINS = 4096


def _wmedian(c: F64, h: F64) -> float:
    """Median of a histogram (bin centres ``c``, counts ``h``)."""
    cum = np.cumsum(h)
    return float(c[min(int(np.searchsorted(cum, cum[-1] / 2)), c.size - 1)])


def _settle(c: F64, h: F64, split: float) -> tuple[float, float]:
    """From ``split``, move to the midpoint of the two classes' medians until it stays; (split, score).

    The score is the levels' distance in noise deviations (pooled), the figure a clear pair maximises.
    """
    for _ in range(30):
        low = c < split
        if not (h[low].any() and h[~low].any()):
            return split, 0.0
        new = (_wmedian(c[low], h[low]) + _wmedian(c[~low], h[~low])) / 2
        if new == split:
            break
        split = new
    low = c < split
    if not (h[low].any() and h[~low].any()):
        return split, 0.0
    lo, hi = _wmedian(c[low], h[low]), _wmedian(c[~low], h[~low])
    dev = np.where(low, np.abs(c - lo), np.abs(c - hi))
    order = np.argsort(dev)
    noise = _MAD_TO_SIGMA * _wmedian(dev[order], h[order])
    bin_w = float(c[1] - c[0]) if c.size > 1 else 0.0
    return split, (hi - lo) / max(noise, bin_w / 2, 1e-300)


def _best_split(x: F64) -> float:
    """A split between the two levels, found on the amplitude histogram from several starts.

    Otsu's split alone fails when one level holds a small share of the samples under noise (a
    27 µs step every 5 ms: 0.5 %); the midpoints between the median and the far quantiles on
    either side start right for such a trace.  The start whose settled split separates the
    levels by the most noise deviations wins.
    """
    lo, hi = float(x.min()), float(x.max())
    if not hi > lo:
        return lo
    h, edges = np.histogram(x, bins=_BINS, range=(lo, hi))
    h = h.astype(np.float64)
    c = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(h)
    s0 = np.cumsum(h * c)
    n, tot = w0[-1], s0[-1]
    w1 = n - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = w0 * w1 * (s0 / w0 - (tot - s0) / w1) ** 2
    between[~np.isfinite(between)] = -1.0
    starts = [float(edges[int(np.argmax(between)) + 1])]  # Otsu
    med = _wmedian(c, h)
    for q in (1e-5, 1e-4, 1e-3, 1e-2, 0.1, 0.9, 0.99, 0.999, 0.9999, 0.99999):
        k = min(int(np.searchsorted(w0, q * n)), c.size - 1)
        starts.append((med + float(c[k])) / 2)
    best = max((_settle(c, h, st) for st in starts), key=lambda r: r[1])
    return best[0]


def _sigma(x: F64, m: float) -> float:
    return float(_MAD_TO_SIGMA * np.median(np.abs(x - m))) if x.size else 0.0


def measure_levels(v: npt.ArrayLike) -> Levels | None:
    """The two levels of the finite samples of ``v`` (clear or not); None for fewer than 4 samples."""
    x = np.asarray(v, dtype=np.float64)
    fin = np.isfinite(x)
    if not fin.all():  # a copy only when there are gaps or overrange samples
        x = x[fin]
    del fin
    if x.size < 4:
        return None
    split = _best_split(x)
    for _ in range(5):  # the same settling on the samples themselves (the histogram's bins are coarse)
        low = x < split
        if low.all() or not low.any():
            break
        new = (_median_of_copy(x[low]) + _median_of_copy(x[~low])) / 2
        if new == split:
            break
        split = new
    low = x < split
    na = int(np.count_nonzero(low))
    nb = int(x.size) - na
    if na == 0 or nb == 0:
        m = float(np.median(x))
        return Levels(m, m, _sigma(x, m), 0.0, (na, nb))
    lo, hi = _median_of_copy(x[low]), _median_of_copy(x[~low])
    # Pooled over both classes: a short level's few samples (ringing after each edge) must not
    # pass for noise, and a long one's many samples give the noise of the line itself.
    dev = x - np.where(low, lo, hi)
    np.abs(dev, out=dev)
    noise = float(_MAD_TO_SIGMA * _median_of_copy(dev))
    del dev
    q = (hi - lo) / 4
    middle = float(np.count_nonzero((x > lo + q) & (x < hi - q))) / x.size
    outer = float(np.count_nonzero((x < lo - 2 * q) | (x > hi + 2 * q))) / x.size
    return Levels(lo, hi, noise, middle, (na, nb), outer)


def _median_of_copy(a: F64) -> float:
    """Median of an array the caller will not use again (sorted in place: no second copy)."""
    return float(np.median(a, overwrite_input=True))


def find_levels(v: npt.ArrayLike) -> Levels | None:
    """The two clear levels of a trace, or None when it has none (see :meth:`Levels.problem`)."""
    lv = measure_levels(v)
    return lv if lv is not None and lv.problem() is None else None
