"""Setting aside the packets whose counter or timestamp cannot belong to the run.

A bit flip in a round counter, a stray packet from another rig, a record whose
timestamp is years off, a counter that jumps: one such packet must not define
the size of the per-round arrays (sized by the span of the rounds) or of the
clock fit's time windows (sized by the span of the times).  Memory and time
must grow with the packets, never with the values inside them.

In time order, a direction's round counter advances with its timestamps: by
one per plant tick, less where packets are missing or the sender stalled.  A
*break* between two consecutive packets is a step the clock cannot explain:

- the counter outruns the time by more than :data:`JUMP_S` worth of rounds
  (``Δr - Δt / T_s > tol``), or goes back by more than that (``Δr < -tol``);
- the time advances by more than :data:`STALL_MAX_S` while the counter does
  not follow (a record years off sorts to one end of the capture).

Breaks cut the direction into runs.  The run with the most packets is the
reference; walking outwards from it, a run is kept when it continues the last
kept one without a break (a single bad packet between two good runs is set
aside, the two runs are kept), and set aside otherwise.  Packets with no
round ("none yet") are kept when they lie in the kept time span.  When fewer than
:data:`MIN_KEPT` of the packets follow one another, the field is no counter at all
(a wrong payload layout): that is an error, not outliers.  Every packet
set aside is counted and named in a :class:`~hiltime.errors.HiltimeWarning`.

The counters beside the round, the controller's ``seq`` on the replies and what
the plant ``consumed`` on its packets, are checked the same way at their own
rate (measured from the data): a datagram whose ``seq`` or ``consumed`` jumps
is set aside (a stray value would otherwise size the reply table, or make every
reply look "before the last applied" and count as a plant drop), with its own
warning.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from ..errors import AnalysisError, HiltimeWarning
from .select import Direction

I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

#: The counter may run ahead of (or back against) the time by this much (s) between two packets.
JUMP_S = 10.0
#: ... but never by fewer than this many rounds, nor need more than this many.
JUMP_MIN_ROUNDS = 100
JUMP_MAX_ROUNDS = 10_000
#: The longest pause (s) of a sender within one run.
STALL_MAX_S = 3600.0
#: Fewer packets than this fraction following one another: not a counter (wrong layout).
MIN_KEPT = 0.25


def jump_tolerance(sample_time_ns: int) -> int:
    """Rounds by which a counter may step against the time between two packets.

    Examples
    --------
    >>> jump_tolerance(5_000_000), jump_tolerance(1_000), jump_tolerance(10**9)
    (2000, 10000, 100)
    """
    st = max(int(sample_time_ns), 1)
    return int(min(max(round(JUMP_S * 1e9 / st), JUMP_MIN_ROUNDS), JUMP_MAX_ROUNDS))


def _breaks(r: I64, t: I64, sample_time_ns: int, tol: int) -> B:
    """``out[i]``: no continuity between valid packets ``i`` and ``i + 1``."""
    dr = np.diff(r).astype(np.float64)
    dt = np.diff(t).astype(np.float64)
    ahead = dr - dt / float(max(sample_time_ns, 1))
    return (ahead > tol) | (dr < -tol) | ((dt > STALL_MAX_S * 1e9) & (dr < dt / max(sample_time_ns, 1) / 2))


def _continues(r_a: int, t_a: int, r_b: int, t_b: int, sample_time_ns: int, tol: int) -> bool:
    """Does the packet ``(r_b, t_b)`` continue the packet ``(r_a, t_a)`` (``t_b >= t_a``)?"""
    return not bool(_breaks(np.array([r_a, r_b], np.int64), np.array([t_a, t_b], np.int64), sample_time_ns, tol)[0])


def consistent_mask(r: I64, t: I64, sample_time_ns: int, prefer: tuple[int, int] | None = None) -> B:
    """Which of the packets (round ``r``, time ``t``, sorted by time, all with a round) to keep.

    ``prefer``: a round range already kept in another direction (the plant's packets, when
    these are the replies or the controller's view): the reference run is then the one with
    the most rounds in it, so that all directions keep the same part of a jumping counter.

    Examples
    --------
    >>> import numpy as np
    >>> r = np.array([10, 11, 10**8, 12, 13]); t = np.array([0, 5, 7, 10, 15]) * 10**6
    >>> consistent_mask(r, t, 5_000_000).tolist()
    [True, True, False, True, True]
    """
    n = r.size
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    tol = jump_tolerance(sample_time_ns)
    br = _breaks(r, t, sample_time_ns, tol)
    if not br.any():
        return keep
    starts = np.concatenate([[0], np.flatnonzero(br) + 1])
    ends = np.concatenate([starts[1:], [n]])
    score = (ends - starts).astype(np.float64)
    if prefer is not None:
        inside = ((r >= prefer[0] - tol) & (r <= prefer[1] + tol)).astype(np.int64)
        c = np.concatenate([[0], np.cumsum(inside)])
        hits = c[ends] - c[starts]
        if hits.max() > 0:
            score = hits + score / (n + 1.0)  # most rounds inside, then the longest
    main = int(np.argmax(score))
    keep[:] = False
    keep[starts[main]:ends[main]] = True
    # outwards from the main run: forwards, each run against the last kept packet before it
    last = int(ends[main]) - 1
    for k in range(main + 1, starts.size):
        a = int(starts[k])
        if _continues(int(r[last]), int(t[last]), int(r[a]), int(t[a]), sample_time_ns, tol):
            keep[a:ends[k]] = True
            last = int(ends[k]) - 1
    first = int(starts[main])
    for k in range(main - 1, -1, -1):
        b = int(ends[k]) - 1
        if _continues(int(r[b]), int(t[b]), int(r[first]), int(t[first]), sample_time_ns, tol):
            keep[starts[k]:ends[k]] = True
            first = int(starts[k])
    return keep


def counter_rate(c: I64, t: I64) -> float | None:
    """Counts per ns of a counter read at times ``t`` (sorted), robust to a few strays: the
    median slope over a lag of a twentieth of the packets, doubled (up to a quarter of them)
    while the counter moves by fewer than 4 counts over it (a counter slower than its readings:
    over one reading its median slope would be 0).  None when it cannot be told.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(30) * 5_000_000; c = np.arange(30) // 2  # one count per two readings
    >>> counter_rate(c, t) * 10_000_000
    1.0
    """
    n = c.size
    if n < 8:
        return None
    lag = max(1, n // 20)
    while True:
        dc = (c[lag:] - c[:-lag]).astype(np.float64)
        dt = (t[lag:] - t[:-lag]).astype(np.float64)
        ok = dt > 0
        if 2 * lag > n // 4 or (ok.any() and np.median(dc[ok]) >= 4):
            break
        lag *= 2
    if not ok.any():
        return None
    rate = float(np.median(dc[ok] / dt[ok]))
    return rate if rate > 0 else None


def counter_mask(c: I64, t: I64) -> B:
    """Which readings of a counter beside the round (``seq``, ``consumed``; all >= 0, sorted by
    time ``t``) follow the others: :func:`consistent_mask` at the counter's own rate (a
    controller may tick at another rate than the plant), measured from the data.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(12) * 4_000_000; c = np.arange(12) * 2  # 2 counts per 4 ms
    >>> c[5] = 2**40  # a bit flip
    >>> counter_mask(c, t).tolist()
    [True, True, True, True, True, False, True, True, True, True, True, True]
    """
    rate = counter_rate(c, t)
    if rate is None:
        return np.ones(c.size, dtype=bool)
    return consistent_mask(c, t, max(int(round(1.0 / rate)), 1))


def round_range(d: Direction) -> tuple[int, int] | None:
    """The (min, max) of the rounds of ``d`` (None when it carries none)."""
    r = d.round[d.round >= 0]
    return (int(r.min()), int(r.max())) if r.size else None


def set_aside_outliers(d: Direction, sample_time_ns: int, source: str,
                       prefer: tuple[int, int] | None = None) -> Direction:
    """``d`` without the packets whose round or time cannot belong to the run (see module doc).

    Warns (:class:`~hiltime.errors.HiltimeWarning`) naming how many were set aside and the
    most extreme of them; returns ``d`` itself when every packet fits.  ``prefer``: see
    :func:`consistent_mask`.

    Examples
    --------
    >>> import numpy as np
    >>> d = Direction("plant out", np.arange(6) * 5_000_000, np.array([0, 1, 2, 10**12, 4, 5]))
    >>> import warnings
    >>> with warnings.catch_warnings(record=True) as w:
    ...     warnings.simplefilter("always")
    ...     kept = set_aside_outliers(d, 5_000_000, "plant.pcap")
    >>> kept.round.tolist()
    [0, 1, 2, 4, 5]
    """
    n = len(d)
    if n < 2:
        return d
    valid = d.round >= 0
    keep = np.ones(n, dtype=bool)
    iv = np.flatnonzero(valid)
    if iv.size >= 2:
        keep[iv] = consistent_mask(d.round[iv], d.ts_ns[iv], sample_time_ns, prefer)
    kv = iv[keep[iv]]
    if iv.size >= 8 and kv.size < MIN_KEPT * iv.size:
        raise AnalysisError(
            f"{source}: {d.name}: the round counter makes no sense: only {kv.size} of {iv.size} datagrams "
            f"have rounds that follow one another with time; check the rig profile's payload layout"
        )
    if kv.size and (~valid).any():
        lo = int(d.ts_ns[kv[0]]) - int(STALL_MAX_S * 1e9)
        hi = int(d.ts_ns[kv[-1]]) + int(STALL_MAX_S * 1e9)
        inv = ~valid
        keep[inv] = (d.ts_ns[inv] >= lo) & (d.ts_ns[inv] <= hi)
    n_round = int((~keep).sum())
    if n_round:
        out_r = d.round[~keep & valid]
        out_t = d.ts_ns[~keep]
        kept_r = d.round[keep & valid]
        what = []
        if out_r.size and kept_r.size:
            lo_r, hi_r = int(kept_r.min()), int(kept_r.max())
            far = out_r[np.argmax(np.maximum(out_r - hi_r, lo_r - out_r))]
            what.append(f"rounds {lo_r}..{hi_r} kept, e.g. round {int(far)} set aside")
        kt = d.ts_ns[keep]
        if kt.size:
            lo_t, hi_t = int(kt.min()), int(kt.max())
            off = np.maximum(out_t - hi_t, lo_t - out_t)
            if off.size and int(off.max()) > int(STALL_MAX_S * 1e9):
                what.append(f"the farthest timestamped {int(off.max()) / 1e9 / 86400:.4g} days outside the run")
        msg = (f"{source}: {d.name}: {n_round} of {n} datagram(s) set aside: their round counter or timestamp "
               f"does not follow the others (a bit flip, a stray packet or a counter that jumps)"
               + (f"; {'; '.join(what)}" if what else ""))
        warnings.warn(msg, HiltimeWarning, stacklevel=2)
    # the counters beside the round: the controller's seq (replies), what the plant consumed
    for fname in ("seq", "consumed"):
        vals = getattr(d, fname)
        if vals is None:
            continue
        idx = np.flatnonzero(keep & (vals >= 0))
        ok = counter_mask(vals[idx], d.ts_ns[idx])
        if ok.all():
            continue
        bad, good = idx[~ok], vals[idx[ok]]
        keep[bad] = False
        lo_c, hi_c = int(good.min()), int(good.max())
        far = vals[bad][np.argmax(np.maximum(vals[bad] - hi_c, lo_c - vals[bad]))]
        warnings.warn(
            f"{source}: {d.name}: {bad.size} of {n} datagram(s) set aside: their {fname} counter does not follow "
            f"the others (a bit flip, a stray packet or a counter that jumps); {fname} {lo_c}..{hi_c} kept, "
            f"e.g. {fname} {int(far)} set aside (a count that needs them may be off by as many)",
            HiltimeWarning, stacklevel=2)
    if keep.all():
        return d
    return replace(
        d,
        ts_ns=d.ts_ns[keep],
        round=d.round[keep],
        seq=d.seq[keep] if d.seq is not None else None,
        consumed=d.consumed[keep] if d.consumed is not None else None,
        stamp_ns=d.stamp_ns[keep] if d.stamp_ns is not None else None,
        notes=[*d.notes],
    )


__all__ = ["JUMP_S", "STALL_MAX_S", "consistent_mask", "counter_mask", "counter_rate", "jump_tolerance",
           "round_range", "set_aside_outliers"]
