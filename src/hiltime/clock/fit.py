""":func:`fit_clock`: controller-clock offset, drift and steps from a capture pair.

The pipeline, chosen by ``bench/bench_clock.py``:

1. Apparent one-way delays of both directions (forward ``recv_local -
   send_ref`` = offset + d, reverse ``recv_ref - send_local`` = -offset + d),
   made small by subtracting an integer base and a rough trend so that no
   float ever holds an epoch.
2. A two-direction lower-envelope LP (Moon et al. 1999) on the lower convex
   hulls (Zhang et al. 2002) gives a first line.
3. Steps: jumps of the per-window residual minima (the delay floors of the
   two directions cancel in them), each tested against a drift change and
   placed between packets by the envelopes and delay distribution on either
   side (Paxson 1998 style); then drift changes by binary segmentation of
   the minima; if there are drift changes, the steps once more against the
   bent line.
4. The LP again with those breakpoints; a drift change the LP puts below
   ``MIN_DRIFT_CHANGE_PPM`` is dropped (window minima that moved with a
   machine's load, not the clock: the shipped TCP rig run had one of 0.06 ppm,
   which the refinement below bent to +-0.5 ppm, a 0.076 ppm drift error), and
   the LP is solved once more without it; then, where the delay floor is sparse, it is
   refined by a Huber regression of the lowest 10 % of every 50-packet window
   (``"lp+wmin"``): on synthetic pairs the benchmark shows it 2-8 times more
   accurate than the hull LP and an order of magnitude better than least
   squares.  Where the floor is dense (real rigs: many packets delivered in the
   minimum time) the LP is pinned to it and kept.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..errors import AnalysisError, ParameterError
from .detect import find_hinges, find_step_candidates, locate_step, window_series
from .envelope import Basis, Direction, envelope_lp, residuals, window_minima_fit
from .result import ClockFit, ClockSegment, ClockStep

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]

#: Detection windows, in packets of the densest direction.
DETECT_WINDOW_PACKETS = 20
#: Windows on each side of a boundary for the step test.
STEP_SIDE_WINDOWS = 20
#: A step must exceed this many robust sigmas of the jump statistic...
STEP_N_SIGMA = 7.0
#: ... and this size (µs).
MIN_STEP_US = 3.0
#: Windows of the drift-change test and of the window-minima refinement, in packets.
WMIN_WINDOW_PACKETS = 50
#: The window-minima refinement is kept only if its line leaves the round-trip floor at least
#: this far above the LP's (or above 0, if the LP's is negative): a line that puts packets'
#: arrivals before their sends is not the clock.  Under ~100 ms stalls, windows whose lowest
#: tenth the machine held back bent it 2.4 ppm off (floor -6.6 us; the LP's 150.04 ppm for a
#: declared 150 left +1.4 us).  The slack covers microsecond timestamps.
WMIN_FLOOR_SLACK_US = 2.0
#: The refinement is not tried (``method="auto"``) where a direction's floor is dense: at least
#: this share of its packets within this height (µs) of the envelope (see :func:`_dense_floor`).
DENSE_FLOOR_SHARE = 0.01
NEAR_FLOOR_US = 1.0
#: Shortest segment of a drift change, in windows.
HINGE_MIN_WINDOWS = 20
#: A drift change must exceed this many standard errors and this size (ppm).
HINGE_N_SIGMA = 8.0
MIN_DRIFT_CHANGE_PPM = 0.5
#: Fewest packets (both directions together) to fit a drift.
MIN_POINTS = 3


def _as_ns(a: npt.ArrayLike, name: str) -> I64:
    arr = np.asarray(a)
    if arr.ndim != 1:
        raise AnalysisError(f"clock fit: {name}: expected a 1-d array, got shape {arr.shape}")
    if arr.dtype.kind in "iu":
        return arr.astype(np.int64)
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr)
        if bad.any():
            raise AnalysisError(f"clock fit: {name}: position {int(np.argmax(bad))}: "
                                "not a finite time")
        return np.round(arr).astype(np.int64)
    if arr.size == 0:
        return arr.astype(np.int64)
    raise AnalysisError(f"clock fit: {name}: expected integer nanoseconds, got {arr.dtype}")


def _pair(a: npt.ArrayLike, b: npt.ArrayLike, na: str, nb: str) -> tuple[I64, I64]:
    x, y = _as_ns(a, na), _as_ns(b, nb)
    if len(x) != len(y):
        raise AnalysisError(f"clock fit: {na} has {len(x)} values but {nb} has {len(y)}")
    return x, y


def fit_clock(
    fwd_send_ref: npt.ArrayLike,
    fwd_recv_local: npt.ArrayLike,
    rev_send_local: npt.ArrayLike,
    rev_recv_ref: npt.ArrayLike,
    *,
    steps: Literal["auto", "none"] = "auto",
    segments: Literal["auto", "none"] = "auto",
    method: Literal["auto", "lp", "lp+wmin"] = "auto",
    round_index: npt.ArrayLike | None = None,
    min_delay_ns: int = 0,
) -> ClockFit:
    """Fit the controller clock against the plant (reference) clock.

    Parameters
    ----------
    fwd_send_ref, fwd_recv_local : array of int64 ns
        Forward packets (plant -> controller): plant-clock send time and
        controller-clock receive time, one pair per matched packet.
    rev_send_local, rev_recv_ref : array of int64 ns
        Reverse packets (controller -> plant): controller-clock send time and
        plant-clock receive time.  Either direction may be empty.
    steps : {"auto", "none"}
        Detect clock steps, or assume there are none.
    segments : {"auto", "none"}
        Detect drift changes (new segments), or assume one drift.
    method : {"auto", "lp", "lp+wmin"}
        ``"lp"``: the two-direction lower-envelope LP alone; ``"lp+wmin"``:
        refined by a robust regression of window minima; ``"auto"``: the
        refinement when there are enough windows (>= 10 per direction) and
        the floor is sparse (under 1 % of each direction's packets within
        1 µs of the envelope: a dense floor pins the LP, and the window
        minima would only add the machine's load to it).
    round_index : array of int, optional
        Round number of each forward packet; step indices are given in it.
    min_delay_ns : int
        Only with a single direction: its assumed minimum delay, which the
        offset cannot be separated from (default 0: offset is then a bound).

    Returns
    -------
    ClockFit

    Raises
    ------
    AnalysisError
        Fewer than 3 packets in all, no time span, mismatched arrays, or
        data that leave the drift undetermined.
    ParameterError
        An unknown option value.

    Examples
    --------
    >>> from hiltime.clock.synth import make_pair
    >>> p = make_pair(12_000, drift_ppm=40.0, seed=1, steps=((6000, 2_000_000),))
    >>> f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref,
    ...               round_index=p.round_index)
    >>> round(f.drift_ppm, 1), [(s.index, round(s.size_ns / 1e6, 2)) for s in f.steps]
    (40.0, [(6001, 2.0)])
    """
    if steps not in ("auto", "none"):
        raise ParameterError(f"clock fit: steps must be 'auto' or 'none', not {steps!r}")
    if segments not in ("auto", "none"):
        raise ParameterError(f"clock fit: segments must be 'auto' or 'none', not {segments!r}")
    if method not in ("auto", "lp", "lp+wmin"):
        raise ParameterError(f"clock fit: method must be 'auto', 'lp' or 'lp+wmin', not {method!r}")
    fs, fr = _pair(fwd_send_ref, fwd_recv_local, "fwd_send_ref", "fwd_recv_local")
    rs, rr = _pair(rev_send_local, rev_recv_ref, "rev_send_local", "rev_recv_ref")
    ri: I64 | None = None
    if round_index is not None:
        ri = _as_ns(round_index, "round_index")
        if len(ri) != len(fs):
            raise AnalysisError(f"clock fit: round_index has {len(ri)} values but the forward "
                                f"direction has {len(fs)}")

    # Any packet helps (a single reverse one still pins the reverse floor); the slope
    # needs at least MIN_POINTS in all.
    use_f, use_r = len(fs) > 0, len(rs) > 0
    if len(fs) + len(rs) < MIN_POINTS:
        raise AnalysisError(f"clock fit: too few matched packets (forward {len(fs)}, reverse "
                            f"{len(rs)}); need at least {MIN_POINTS}")
    directions = "both" if use_f and use_r else ("fwd" if use_f else "rev")

    # Sorted x (reference times) and apparent delays, per direction.
    of = np.argsort(fs, kind="stable")
    orr = np.argsort(rr, kind="stable")
    xf_ns, yf_ns = fs[of], fr[of] - fs[of]
    xr_ns, yr_ns = rr[orr], rr[orr] - rs[orr]
    firsts = [a[0] for a, u in ((xf_ns, use_f), (xr_ns, use_r)) if u]
    lasts = [a[-1] for a, u in ((xf_ns, use_f), (xr_ns, use_r)) if u]
    t0 = int(min(firsts))
    t_end = int(max(lasts))
    if t_end <= t0:
        raise AnalysisError("clock fit: all packets have the same reference time; no span to fit")
    if not any(u and a[-1] > a[0] for a, u in ((xf_ns, use_f), (xr_ns, use_r))):
        # one time per direction: every slope fits them equally well (the LP would return its start)
        raise AnalysisError("clock fit: the forward packets are all at one reference time and so are the "
                            "reverse ones; the drift is undetermined")

    # Integer base and rough trend: the floats below only ever hold µs-sized residuals.
    y0, b0 = _rough_trend(xf_ns, yf_ns, xr_ns, yr_ns, use_f, use_r, t0)
    dirs: list[Direction] = []
    if use_f:
        gf = np.round(b0 * (xf_ns - t0).astype(np.float64)).astype(np.int64)
        dirs.append(Direction((xf_ns - t0) / 1e9, (yf_ns - y0 - gf) / 1e3, 1.0))
    if use_r:
        gr = np.round(b0 * (xr_ns - t0).astype(np.float64)).astype(np.int64)
        dirs.append(Direction((xr_ns - t0) / 1e9, (yr_ns + y0 + gr) / 1e3, -1.0))

    spacing = _spacing(dirs)
    basis = Basis()
    c, theta = envelope_lp(dirs, basis)

    step_times, hinge_times = _detect(dirs, c, theta, spacing, steps == "auto",
                                      segments == "auto")
    basis = Basis(hinges=tuple(hinge_times), steps=tuple(step_times))
    if basis.n > 1:
        c, theta = envelope_lp(dirs, basis)
    # a drift change the envelope itself puts below the detector's own minimum is none: the
    # window minima it was found in moved with the load (the shipped TCP rig run: 0.06 ppm)
    small = [h for j, h in enumerate(basis.hinges) if abs(float(theta[1 + j])) < MIN_DRIFT_CHANGE_PPM]
    if small:
        basis = Basis(hinges=tuple(h for h in basis.hinges if h not in small), steps=basis.steps)
        c, theta = envelope_lp(dirs, basis)

    # Refinement by window minima.
    wmin_window = WMIN_WINDOW_PACKETS * spacing
    span = (t_end - t0) / 1e9
    enough = span / wmin_window >= 10
    used = "lp"
    scale_us = 0.0
    if method == "lp+wmin" or (method == "auto" and enough and not _dense_floor(dirs, basis, c, theta)):
        c_w, theta_w, scale = window_minima_fit(dirs, basis, c, theta, wmin_window)
        if (np.all(np.isfinite(theta_w)) and np.isfinite(scale)
                and _floor_us(dirs, basis, theta_w) >= min(_floor_us(dirs, basis, theta), 0.0) - WMIN_FLOOR_SLACK_US):
            c, theta, scale_us, used = c_w, theta_w, scale, "lp+wmin"

    env = [float(np.min(r)) for r in residuals(dirs, basis, np.zeros(len(dirs)), theta)]
    if directions == "both":
        k_us = (c[0] - c[1]) / 2.0
    elif directions == "fwd":
        k_us = env[0] - min_delay_ns / 1e3
    else:
        k_us = -env[0] + min_delay_ns / 1e3

    def offset_ns(x_s: float) -> int:
        g = float((basis.matrix(np.asarray([x_s])) @ theta)[0])
        return y0 + int(round(b0 * x_s * 1e9 + 1e3 * (k_us + g)))

    # Segments: split at every step and drift change.
    n_h = len(basis.hinges)
    breaks = sorted(set(basis.hinges) | set(basis.steps))
    starts_s = [0.0] + [b for b in breaks if 0.0 < b < span]
    starts_ns = [t0] + [t0 + int(round(b * 1e9)) for b in starts_s[1:]]
    rates = []
    for s in starts_s:
        extra = sum(float(theta[1 + j]) for j, h in enumerate(basis.hinges) if h <= s)
        rates.append(b0 + (float(theta[0]) + extra) * 1e-6)
    # e.g. two reverse packets sent at one local time and one forward packet: a clock standing still
    # (-1e6 ppm, which the conversions divide by), or, after float conditioning, a hair above it
    # (-999 999.99999 ppm).  Steps fitted without the step model give -554 701 ppm: a number, as before
    if min(rates) <= -0.999:
        raise AnalysisError(f"clock fit: the packets put the controller clock's drift at {min(rates) * 1e6:.0f} ppm "
                            "(a clock that stands still or runs backwards): too few packets, or not one clock")
    offs = [offset_ns(s) for s in starts_s]
    ends = starts_ns[1:] + [t_end]
    segs = [ClockSegment(a, e, o, r * 1e6) for a, e, o, r in zip(starts_ns, ends, offs, rates,
                                                                   strict=True)]
    mean_rate = sum(r * (e - a) for a, e, r in zip(starts_ns, ends, rates, strict=True)) / (t_end - t0)

    step_list = []
    for j, tj in enumerate(basis.steps):
        ref_ns = t0 + int(round(tj * 1e9))
        size = int(round(float(theta[1 + n_h + j]) * 1e3))
        if len(fs):
            pos = int(np.searchsorted(xf_ns, ref_ns))
            orig = int(of[pos]) if pos < len(of) else len(of)
            idx = int(ri[orig]) if ri is not None and orig < len(ri) else orig
        else:
            pos = int(np.searchsorted(xr_ns, ref_ns))
            idx = int(orr[pos]) if pos < len(orr) else len(orr)
        step_list.append(ClockStep(ref_ns, size, idx))

    empty = np.zeros(0, np.int64)
    fit = ClockFit(
        offset_ns=offs[0], t0_ref_ns=t0, drift_ppm=mean_rate * 1e6, steps=step_list,
        segments=segs, fwd_delay_ns=empty, rev_delay_ns=empty, residual_ns={},
        method=f"{used} ({_DIR_TEXT[directions]})",
        drift_ppm_ols=b0 * 1e6 + _ols_slope(dirs), directions=directions,
        _starts=np.asarray(starts_ns, dtype=np.int64), _offsets=np.asarray(offs, dtype=np.int64),
        _rates=np.asarray(rates, dtype=np.float64),
    )
    # One-way delays (the clock conversion of the fit itself) and their heights above
    # each direction's floor, back in input order.
    fwd_delay = fit.to_ref(fr) - fs
    rev_delay = rr - fit.to_ref(rs)
    res_ns: dict[str, Any] = {"window_scale": scale_us * 1e3}
    for name, delay in (("fwd", fwd_delay), ("rev", rev_delay)):
        res_ns[name] = delay - delay.min() if len(delay) else empty
    return replace(fit, fwd_delay_ns=fwd_delay, rev_delay_ns=rev_delay, residual_ns=res_ns)


_DIR_TEXT = {"both": "both directions", "fwd": "forward only", "rev": "reverse only"}


def _rough_trend(xf: I64, yf: I64, xr: I64, yr: I64, use_f: bool, use_r: bool,
                 t0: int) -> tuple[int, float]:
    """Integer base (ns) and rough slope (ns/ns) of the offset, for conditioning only."""
    # Offset proxies: forward y = offset + d, reverse -y = offset - d.
    x, p = (xf, yf) if use_f and len(xf) >= len(xr) else (xr, -yr)
    n = len(x)
    q = max(1, min(n // 10, 2000))
    y0 = int(np.median(p[:q]))
    dt = float(np.median(x[-q:] - t0)) - float(np.median(x[:q] - t0))
    if n < 2 * q or dt <= 0:
        return y0, 0.0
    dy = float(np.median(p[-q:] - y0)) - float(np.median(p[:q] - y0))
    return y0, dy / dt


def _dense_floor(dirs: list[Direction], basis: Basis, c: F64, theta: F64) -> bool:
    """Whether a direction has ``DENSE_FLOOR_SHARE`` of its packets within ``NEAR_FLOOR_US`` of
    its envelope: a floor the LP is pinned to, which the window minima can only bend.

    Where the floor is sparse (a few hull vertices, as under lognormal or gamma delays) the
    window minima average its noise down: on synthetic pairs the refinement is 1.4-3 times
    closer, and under 0.3 % of the packets of a 60 s pair lie within 1 us of the envelope.  On
    rig runs 0.4-20 % do (3-15 % typically), and there the window minima add what the machine's
    load did to them: on 54 saved runs of 4-8 s the LP's drift was within 0.17 ppm of the
    declared one (rms 0.055), the refinement's within 0.96 (rms 0.29; a busy core: 149.04 ppm
    for 150, the LP 149.97); on two 60 s runs, idle and with a core busy, the LP's within
    0.002 ppm, the refinement's 0.006 and 0.029.
    """
    for r in residuals(dirs, basis, c, theta):
        if len(r) and np.mean(r - r.min() <= NEAR_FLOOR_US) >= DENSE_FLOOR_SHARE:
            return True
    return False


def _floor_us(dirs: list[Direction], basis: Basis, theta: F64) -> float:
    """The round-trip delay floor a line implies (µs): the two directions' smallest envelope
    residuals added, which the true clock keeps >= 0 (no packet arrives before it was sent);
    +inf with one direction, which has no such bound."""
    if len(dirs) < 2:
        return float("inf")
    return float(sum(np.min(r) for r in residuals(dirs, basis, np.zeros(len(dirs)), theta)))


def _spacing(dirs: list[Direction]) -> float:
    """Typical packet spacing (s) of the densest direction: the smallest median of the gaps
    between a direction's first 20 001 packets at different times (:func:`fit_clock` has refused
    pairs where no direction has two); where that median is under half the direction's time per
    packet over ``DETECT_WINDOW_PACKETS`` packets (the median of those spans), the packets come in
    bursts (a controller sending two datagrams a few µs apart each round) and that time is the
    spacing: windows of 20 bursts' gaps would hold one burst each."""
    best = np.inf
    for d in dirs:
        if len(d.x) > 1:
            x = d.x[:20_001]  # the start is as typical as the whole
            dx = np.diff(x)
            dx = dx[dx > 0]
            if len(dx):
                k = min(DETECT_WINDOW_PACKETS, len(x) - 1)
                gap, per_packet = float(np.median(dx)), float(np.median(x[k:] - x[:-k])) / k
                best = min(best, gap if gap >= per_packet / 2 else per_packet)
    return best


def _detect(dirs: list[Direction], c: F64, theta: F64, spacing: float, want_steps: bool,
            want_hinges: bool) -> tuple[list[float], list[float]]:
    """Step and drift-change times (s since t0).

    Steps are found against one line, then drift changes given the steps.  If
    there are drift changes, steps are sought once more against the bent line
    (a large drift change can hide a small step) and drift changes given
    those; of the two models, the one with the smaller mean envelope gap wins.
    """
    steps1 = _detect_steps(dirs, Basis(), c, theta, DETECT_WINDOW_PACKETS * spacing) \
        if want_steps else []
    hinges1 = _detect_hinges(dirs, steps1, spacing, None if steps1 else (c, theta)) if want_hinges else []
    if not (want_steps and hinges1):
        return steps1, hinges1
    b_h = Basis(hinges=tuple(hinges1))
    c_h, th_h = envelope_lp(dirs, b_h)
    steps2 = _detect_steps(dirs, b_h, c_h, th_h, DETECT_WINDOW_PACKETS * spacing)
    if steps2 == steps1:
        return steps1, hinges1
    hinges2 = _detect_hinges(dirs, steps2, spacing)
    gaps = []
    for st, hi in ((steps1, hinges1), (steps2, hinges2)):
        b = Basis(hinges=tuple(hi), steps=tuple(st))
        cc, tt = envelope_lp(dirs, b)
        gaps.append(float(np.mean(np.concatenate(residuals(dirs, b, cc, tt)))))
    return (steps1, hinges1) if gaps[0] <= gaps[1] else (steps2, hinges2)


def _detect_hinges(dirs: list[Direction], step_times: list[float], spacing: float,
                   line: tuple[F64, F64] | None = None) -> list[float]:
    """Drift-change times given the steps; ``line``: the envelope fit of ``Basis()`` when there are none."""
    b_s = Basis(steps=tuple(step_times))
    c_s, th_s = line if line is not None and not step_times else envelope_lp(dirs, b_s)
    t, z = window_series(dirs, residuals(dirs, b_s, c_s, th_s), WMIN_WINDOW_PACKETS * spacing,
                         tuple(step_times))
    return find_hinges(t, z, HINGE_MIN_WINDOWS, MIN_DRIFT_CHANGE_PPM, HINGE_N_SIGMA,
                       steps=tuple(step_times))


def _detect_steps(dirs: list[Direction], basis: Basis, c: F64, theta: F64,
                  window_s: float) -> list[float]:
    t, z = window_series(dirs, residuals(dirs, basis, c, theta), window_s)
    cands = find_step_candidates(t, z, STEP_SIDE_WINDOWS, MIN_STEP_US, STEP_N_SIGMA, window_s)
    found: list[float] = []
    for i, (lo, hi) in enumerate(cands):
        # Context for the envelopes on either side, not reaching into a neighbour's stretch.
        room = STEP_SIDE_WINDOWS * window_s
        if i > 0:
            room = min(room, lo - cands[i - 1][1])
        if i + 1 < len(cands):
            room = min(room, cands[i + 1][0] - hi)
        r = locate_step(dirs, lo, hi, max(room, 2 * window_s))
        if r is None or abs(r[1]) < MIN_STEP_US:
            continue
        if found and r[0] <= found[-1]:
            continue
        found.append(r[0])
    return found


def _ols_slope(dirs: list[Direction]) -> float:
    """Shared-slope least squares through all apparent delays (ppm).

    Each direction has its own intercept, so the slope is the pooled
    within-direction regression: ``sum(sign * dx * dy) / sum(dx^2)``.
    """
    num = den = 0.0
    for d in dirs:
        dx = d.x - d.x.mean()
        num += d.sign * float(dx @ (d.y - d.y.mean()))
        den += float(dx @ dx)
    return num / den if den > 0 else float("nan")
