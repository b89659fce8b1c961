"""Align scope pulses to the controller capture's reply times (a pure function).

The scope has its own time zero and its own timebase; the controller capture
has the controller's clock.  Each control step ends, then the reply is sent a
few µs later, so ``reply ≈ pulse_end * (1 + rate) + offset`` for the steps that
both records hold.  Not every step has a reply in the capture, the scope may
cover only part of the capture, and the timebases differ by some ppm.

Method: (1) in a short seed window of pulses, histogram every candidate
difference ``reply - pulse_end`` (coarse bins of ``max_lag_ns / 2`` and fine
ones of ``max_lag_ns / 32``, adjacent bins summed) and take the strongest
peaks of each as offset candidates; (2) track each
candidate outwards, doubling the window each time, matching every pulse to the
nearest reply within ``max_lag_ns`` of its prediction and refitting offset and
rate by least squares; (3) among the candidates matching at least 90 % as many
pulses as the best, keep the one with the tightest residuals (a periodic
controller makes every shift by whole periods match as often; only the true
offset leaves nothing but the lag's spread), refine its offset by the median
residual, and match once more -- (4) one-to-one in order: pulses whose reply windows
overlap (a burst of late steps run back to back, pulses closer than the lag's spread)
get the assignment with the most matches, then the smallest residuals
(:func:`_match_exact`), not each its nearest reply.  The seed window is
short enough that the rate cannot move a match by more than ``max_lag_ns``
within it (``max_lag_ns / max_rate_ppm``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ...errors import AnalysisError, HiltimeWarning, ParameterError
from .pulses import Pulses

I64 = npt.NDArray[np.int64]


@dataclass
class Alignment:
    """Scope time -> controller-clock time, and which pulse belongs to which reply.

    Attributes
    ----------
    offset_ns : int
        Controller-clock time of scope time zero, with the typical pulse-end ->
        reply lag folded in (the median residual is zero).
    rate_ppm : float
        Timebase rate difference: ``ctrl = scope * (1 + rate_ppm * 1e-6) + offset_ns``.
    matched_pulse, matched_reply : int64 arrays
        Index into the pulses and into ``reply_ts_ns`` (as given) of each match,
        in pulse order.
    residual_ns : int64 array
        Per match, reply time minus predicted time.
    residual_median_ns, residual_max_ns : int
        Median and maximum of ``|residual_ns|``.
    matched_fraction : float
        Matched pulses / all pulses.
    n_pulses, n_replies : int
        Sizes of the inputs.
    ambiguity : float
        Matches of the best other offset whose residuals are about as tight
        (within 2x + 100 ns) / matches of the chosen one; 0 when none is (near
        1: a strictly periodic pattern that the data cannot pin down).
    width_ns : int64 array
        T_e of each matched pulse (``end - start``).
    """

    offset_ns: int
    rate_ppm: float
    matched_pulse: I64
    matched_reply: I64
    residual_median_ns: int
    residual_max_ns: int
    matched_fraction: float
    residual_ns: I64
    n_pulses: int
    n_replies: int
    ambiguity: float
    width_ns: I64

    def to_controller(self, t_scope_ns: npt.ArrayLike) -> I64:
        """Map scope times (int64 ns) to controller-clock times."""
        t = np.asarray(t_scope_ns, dtype=np.int64)
        return (t + self.offset_ns + np.rint(t.astype(np.float64) * self.rate_ppm * 1e-6).astype(np.int64)).astype(np.int64)

    def to_pandas(self) -> Any:
        """One row per matched pulse: ``pulse, reply, residual_ns, width_ns``."""
        import pandas as pd

        return pd.DataFrame(
            {"pulse": self.matched_pulse, "reply": self.matched_reply, "residual_ns": self.residual_ns, "width_ns": self.width_ns}
        )


@dataclass
class _Track:
    off0: int  # offset at scope time tc
    b: float  # rate (fraction, not ppm)
    tc: int
    mp: I64
    mr: I64
    res: I64


def _predict(e: I64, off0: int, b: float, tc: int) -> I64:
    return (e + off0 + np.rint((e - tc).astype(np.float64) * b).astype(np.int64)).astype(np.int64)


def _match(e: I64, r: I64, idx: I64, off0: int, b: float, tc: int, tol: int) -> tuple[I64, I64, I64]:
    """Nearest reply within ``tol`` of each selected pulse's prediction, one-to-one."""
    if idx.size == 0 or r.size == 0:
        z = np.zeros(0, np.int64)
        return z, z.copy(), z.copy()
    pred = _predict(e[idx], off0, b, tc)
    k = np.searchsorted(r, pred)
    k0 = np.clip(k - 1, 0, r.size - 1)
    k1 = np.clip(k, 0, r.size - 1)
    d0 = np.abs(r[k0] - pred)
    d1 = np.abs(r[k1] - pred)
    kk = np.where(d1 < d0, k1, k0)
    ok = np.minimum(d0, d1) <= tol
    idx, kk, pred = idx[ok], kk[ok], pred[ok]
    res = r[kk] - pred
    if kk.size > 1:
        keep = _one_per_reply(kk, res)
        if keep is not None:
            idx, kk, res = idx[keep], kk[keep], res[keep]
    return idx.astype(np.int64), kk.astype(np.int64), res.astype(np.int64)


def _one_per_reply(kk: I64, res: I64) -> I64 | None:
    """Positions that keep, of the pulses that took the same reply ``kk``, the one nearest to it
    (the first on a tie); None if no reply was taken twice.

    Predictions in time order take replies in order: then only the runs of a repeated reply
    are sorted, not every pulse.
    """
    if bool(np.all(kk[1:] >= kk[:-1])):
        dup = kk[1:] == kk[:-1]
        if not dup.any():
            return None
        shared = np.zeros(kk.size, bool)
        shared[1:] |= dup
        shared[:-1] |= dup
        some, alone = np.flatnonzero(shared), np.flatnonzero(~shared)
    else:
        some, alone = np.arange(kk.size, dtype=np.int64), np.zeros(0, np.int64)
    o = some[np.lexsort((np.abs(res[some]), kk[some]))]
    first = np.ones(o.size, bool)
    first[1:] = kk[o][1:] != kk[o][:-1]
    return np.sort(np.concatenate((alone, o[first])))


#: The exact assignment works on chunks of at most this many (pulse, reply) cells.
ASSIGN_CELLS = 2_000_000


def _assign_group(pred: I64, r: I64, lo: I64, hi: I64, tol: int) -> tuple[I64, I64]:
    """Order-preserving one-to-one assignment of a run of pulses whose reply windows overlap.

    Pulse ``i`` may take a reply ``j`` in ``[lo[i], hi[i])`` (within ``tol`` of ``pred[i]``).
    Dynamic programming over (pulse, reply): the most matches, then the smallest sum of
    ``|residual|``; replies keep the pulses' order (one controller step after another).
    Returns local pulse positions and reply indices.
    """
    n = pred.size
    j0, j1 = int(lo[0]), int(hi[-1])
    m = j1 - j0
    big = np.int64(n * (tol + 1) + 1)  # one more match beats any residual sum
    f = np.zeros((n + 1, m + 1), dtype=np.int64)
    neg = np.int64(-(2**62))
    for i in range(n):
        prev = f[i]
        cand = prev.copy()
        a, z = int(lo[i]) - j0, int(hi[i]) - j0
        if z > a:
            gain = big - np.abs(r[j0 + a: j0 + z] - pred[i])
            take = np.full(m + 1, neg, dtype=np.int64)
            take[a + 1: z + 1] = prev[a:z] + gain
            cand = np.maximum(cand, take)
        f[i + 1] = np.maximum.accumulate(cand)
    ps: list[int] = []
    rs: list[int] = []
    i, j = n, m
    while i > 0 and j > 0:
        if f[i, j] == f[i, j - 1]:
            j -= 1
        elif f[i, j] == f[i - 1, j]:
            i -= 1
        else:  # pulse i-1 took reply j-1
            ps.append(i - 1)
            rs.append(j0 + j - 1)
            i -= 1
            j -= 1
    return np.array(ps[::-1], dtype=np.int64), np.array(rs[::-1], dtype=np.int64)


def _match_exact(e: I64, r: I64, idx: I64, off0: int, b: float, tc: int, tol: int) -> tuple[I64, I64, I64]:
    """Like :func:`_match`, but every pulse with a reply within ``tol`` is matched where a
    one-to-one pairing allows it.

    Nearest-reply matching loses a pulse whenever two pulses' nearest reply is the same one:
    after a stall the controller runs its late steps back to back, pulses and replies some
    µs apart, and a pulse's nearest reply is often its neighbour's.  Pulses whose reply
    windows (``prediction ± tol``) overlap no other are matched to their nearest reply;
    each run of overlapping windows is assigned by :func:`_assign_group` (in chunks of at
    most :data:`ASSIGN_CELLS` cells, each taking only replies after the previous chunk's).
    """
    if idx.size == 0 or r.size == 0:
        z = np.zeros(0, np.int64)
        return z, z.copy(), z.copy()
    pred = _predict(e[idx], off0, b, tc)
    lo = np.searchsorted(r, pred - tol, side="left").astype(np.int64)
    hi = np.searchsorted(r, pred + tol, side="right").astype(np.int64)
    # a run: consecutive pulses whose candidate ranges share a reply
    link = lo[1:] < hi[:-1]
    starts = np.flatnonzero(np.concatenate(([True], ~link)))
    ends = np.append(starts[1:], idx.size)
    single = (ends - starts) == 1
    out_p: list[I64] = []
    out_r: list[I64] = []
    s1 = starts[single]
    s1 = s1[hi[s1] > lo[s1]]
    if s1.size:
        k0 = np.clip(np.searchsorted(r, pred[s1]) - 1, 0, r.size - 1)
        k1 = np.clip(k0 + 1, 0, r.size - 1)
        kk = np.where(np.abs(r[k1] - pred[s1]) < np.abs(r[k0] - pred[s1]), k1, k0)
        out_p.append(s1)
        out_r.append(kk.astype(np.int64))
    for a, z in zip(starts[~single].tolist(), ends[~single].tolist(), strict=True):
        floor = 0  # replies before this are taken by the previous chunk
        while a < z:
            c = a + 1
            while c < z and (c + 1 - a) * (int(hi[c]) - max(int(lo[a]), floor) + 1) <= ASSIGN_CELLS:
                c += 1
            lo_c = np.maximum(lo[a:c], floor)
            hi_c = np.maximum(hi[a:c], lo_c)
            if int(hi_c[-1]) > int(lo_c[0]):
                gp, gr = _assign_group(pred[a:c], r, lo_c, hi_c, tol)
                out_p.append(gp + a)
                out_r.append(gr)
                if gr.size:
                    floor = int(gr[-1]) + 1
            a = c
    if not out_p:
        z = np.zeros(0, np.int64)
        return z, z.copy(), z.copy()
    pos = np.concatenate(out_p)
    kk = np.concatenate(out_r)
    o = np.argsort(pos, kind="stable")
    pos, kk = pos[o], kk[o]
    return idx[pos].astype(np.int64), kk, (r[kk] - pred[pos]).astype(np.int64)


def _fit(e: I64, r: I64, mp: I64, mr: I64, off0: int, b: float, tc: int, min_span: int) -> tuple[int, float]:
    """Least-squares offset and rate from the matches (offset only if they span too little time)."""
    x = (e[mp] - tc).astype(np.float64)
    y = (r[mr] - e[mp] - off0).astype(np.float64)
    if mp.size >= 3 and float(x.max() - x.min()) >= min_span:
        slope, icpt = np.polyfit(x, y, 1)
        return off0 + int(round(float(icpt))), float(slope)
    return off0 + int(round(float(np.median(y - b * x)))), b


def _track(e: I64, r: I64, off0: int, tc: int, tol: int, span: int, b: float = 0.0,
           max_pulses: int | None = None) -> _Track:
    """Follow one offset candidate outwards from ``tc``, doubling the window and refitting.

    With ``max_pulses`` the tracking stops once the window holds that many pulses (enough to
    tell candidates apart); the winner is then tracked over everything.
    """
    h = span
    lo, hi = int(e[0]), int(e[-1])
    while True:
        a = int(np.searchsorted(e, tc - h, side="left"))
        z = int(np.searchsorted(e, tc + h, side="right"))
        idx = np.arange(int(a), z, dtype=np.int64)
        mp, mr, res = _match(e, r, idx, off0, b, tc, tol)
        if mp.size:
            off0, b = _fit(e, r, mp, mr, off0, b, tc, span // 2)
        if tc - h <= lo and tc + h >= hi:
            break
        if max_pulses is not None and idx.size >= max_pulses:
            mp, mr, res = _match(e, r, idx, off0, b, tc, tol)
            return _Track(off0, b, tc, mp, mr, res)
        h *= 2
    allidx = np.arange(e.size, dtype=np.int64)
    mp, mr, res = _match(e, r, allidx, off0, b, tc, tol)
    if mp.size:
        off0, b = _fit(e, r, mp, mr, off0, b, tc, span // 2)
        mp, mr, res = _match(e, r, allidx, off0, b, tc, tol)
        if mp.size:
            off0 += int(np.median(res))  # refine by median: typical lag folded into the offset
            mp, mr, res = _match(e, r, allidx, off0, b, tc, tol)
    return _Track(off0, b, tc, mp, mr, res)


#: Candidates are compared on windows of at most this many pulses; only the winner is
#: tracked over the whole record (a one-hour record has 720,000 pulses).
COMPARE_PULSES = 20_000


def _peaks(d: I64, bin_ns: int, count: int) -> list[int]:
    """Offsets of the ``count`` highest peaks of a histogram of sorted ``d`` (adjacent bins summed).

    ``d`` sorted, its bins are runs: each peak's median is that of a slice (one sort of
    ``d`` for both histograms, no pass over all of ``d`` per peak).
    """
    q = np.floor_divide(d, bin_ns)
    starts = np.flatnonzero(np.concatenate(([True], q[1:] != q[:-1])))
    u = q[starts]
    cnt = np.diff(np.concatenate((starts, [q.size])))
    nxt = np.searchsorted(u, u + 1)
    has = nxt < u.size
    has[has] = u[nxt[has]] == u[has] + 1
    pair = cnt.copy()
    pair[has] += cnt[nxt[has]]
    out: list[int] = []
    used: list[int] = []
    for j in np.argsort(-pair, kind="stable"):
        b = int(u[j])
        if any(abs(b - x) <= 1 for x in used):
            continue
        used.append(b)
        lo, hi = int(np.searchsorted(q, b, side="left")), int(np.searchsorted(q, b + 1, side="right"))
        out.append(int(np.median(d[lo:hi])))
        if len(out) >= count:
            break
    return out


def _candidates(ew: I64, r: I64, bin_ns: int, fine_ns: int, count: int, max_pairs: int) -> list[int]:
    """Offset candidates (reply - pulse end) from all pairs of a seed window.

    The strongest peaks of a coarse histogram (bins of half the lag bound)
    and of a fine one: with a periodic controller every shift by whole periods
    makes an equally high coarse peak, but only the true offset concentrates
    in a fine bin (its spread is the lag's alone).
    """
    if ew.size * r.size > max_pairs:
        ew = ew[: max(4, max_pairs // max(r.size, 1))]
    d = np.sort((r[None, :] - ew[:, None]).ravel())
    out: list[int] = []
    for off in _peaks(d, fine_ns, count) + _peaks(d, bin_ns, count):
        if all(abs(off - o) > bin_ns for o in out):
            out.append(off)
    return out


def _spread(t: _Track) -> float:
    return float(np.median(np.abs(t.res))) if t.res.size else float("inf")


def align_pulses(
    pulses: Pulses,
    reply_ts_ns: npt.ArrayLike,
    max_lag_ns: int = 50_000,
    max_rate_ppm: float = 200.0,
    offset_hint_ns: int | None = None,
    search_ns: int | None = None,
    use: str = "end",
) -> Alignment:
    """Find the scope -> controller-clock mapping and match pulses to replies.

    Parameters
    ----------
    pulses
        From :func:`extract_pulses` (scope time).
    reply_ts_ns
        Send times of the controller's replies, controller-clock int64 ns
        (any order).
    max_lag_ns
        Largest spread of the pulse-end -> reply lag (and of jitter around it).
    max_rate_ppm
        Largest timebase rate difference expected.
    offset_hint_ns, search_ns
        Optionally restrict the offset search to ``hint ± search``.
    use
        ``"end"`` (the reply follows the step's end) or ``"start"``.

    Returns
    -------
    Alignment

    Examples
    --------
    >>> jitter = np.random.default_rng(0).integers(0, 200_000, 199)
    >>> ends = np.arange(1, 200, dtype=np.int64) * 5_000_000 + jitter
    >>> p = Pulses(ends - 27_000, ends)
    >>> al = align_pulses(p, ends[::2] + 10**15 + 4_000)  # every other reply captured
    >>> al.offset_ns - 10**15, al.matched_fraction > 0.49, al.residual_max_ns
    (4000, True, 0)
    """
    if use not in ("end", "start"):
        raise ParameterError(f"use must be 'end' or 'start', got {use!r}")
    if max_lag_ns <= 0 or max_rate_ppm < 0:
        raise ParameterError("max_lag_ns must be > 0 and max_rate_ppm >= 0")
    e_all = np.asarray(pulses.end_ns if use == "end" else pulses.start_ns, dtype=np.int64)
    r_in = np.asarray(reply_ts_ns, dtype=np.int64).ravel()
    if e_all.size == 0:
        raise AnalysisError("no scope pulses to align")
    if r_in.size == 0:
        raise AnalysisError("no controller replies to align the scope pulses with")
    eo = np.argsort(e_all, kind="stable")
    e = e_all[eo]
    ro = np.argsort(r_in, kind="stable")
    r = r_in[ro]
    tol = int(max_lag_ns)
    span = int(np.clip(tol / max(max_rate_ppm * 1e-6, 1e-9), 20_000_000, 2_000_000_000))
    bin_ns = max(tol // 2, 500)
    fine_ns = max(tol // 32, 200)

    tracks: list[_Track] = []
    lo, hi = int(e[0]), int(e[-1])
    for q in (0.0, 0.5, 0.25, 0.75):
        t0 = lo + int((hi - lo) * q)
        w = np.flatnonzero((e >= t0) & (e <= t0 + span))[:64]
        if w.size == 0:
            continue
        ew = e[w]
        rs = r
        if offset_hint_ns is not None:
            s = int(search_ns if search_ns is not None else max(tol, span))
            a, z = np.searchsorted(r, [int(ew[0]) + offset_hint_ns - s, int(ew[-1]) + offset_hint_ns + s])
            rs = r[a:z]
        if rs.size == 0:
            continue
        tc = int(ew[ew.size // 2])
        for off in _candidates(ew, rs, bin_ns, fine_ns, 4, 4_000_000):
            tracks.append(_track(e, r, off, tc, tol, span, max_pulses=COMPARE_PULSES))
        best_n = max(t.mp.size for t in tracks) if tracks else 0
        if best_n >= 0.5 * min(e.size, COMPARE_PULSES):
            break
    if not tracks or max(t.mp.size for t in tracks) == 0:
        raise AnalysisError(f"no scope pulse lies within {tol} ns of a controller reply at any offset")
    # Among the tracks matching nearly as many pulses as the most, the tightest wins;
    # another offset is indistinguishable when its residuals are about as tight.
    n_max = max(t.mp.size for t in tracks)
    close = [t for t in tracks if t.mp.size >= 0.9 * n_max]
    close.sort(key=lambda t: (_spread(t), -t.mp.size))
    best = close[0]
    at = np.array([best.tc], dtype=np.int64)
    best_at = int(_predict(at, best.off0, best.b, best.tc)[0])
    floor = _spread(best) * 2 + 100
    other = [
        t for t in close[1:]
        if abs(int(_predict(at, t.off0, t.b, t.tc)[0]) - best_at) > tol and _spread(t) <= floor
    ]
    ambiguity = max((t.mp.size / best.mp.size for t in other), default=0.0)
    if ambiguity >= 0.9 and best.mp.size >= 3:
        warnings.warn(
            f"scope alignment is ambiguous: another offset matches {ambiguity:.0%} as many pulses "
            f"(the pulse pattern is too regular to tell them apart)",
            HiltimeWarning,
            stacklevel=2,
        )
    if e.size > COMPARE_PULSES:  # the winner, over the whole record
        best = _track(e, r, best.off0, best.tc, tol, span, b=best.b)
    # the final pairing: every pulse with a reply within tol, one-to-one
    mp_x, mr_x, res_x = _match_exact(e, r, np.arange(e.size, dtype=np.int64), best.off0, best.b, best.tc, tol)
    best = _Track(best.off0, best.b, best.tc, mp_x, mr_x, res_x)
    offset = best.off0 - int(round(best.b * best.tc))
    absres = np.abs(best.res)
    mp = eo[best.mp].astype(np.int64)
    mr = ro[best.mr].astype(np.int64)
    width = (np.asarray(pulses.end_ns, np.int64) - np.asarray(pulses.start_ns, np.int64))[mp]
    return Alignment(
        offset_ns=int(offset),
        rate_ppm=float(best.b * 1e6),
        matched_pulse=mp,
        matched_reply=mr,
        residual_median_ns=int(np.median(absres)) if absres.size else 0,
        residual_max_ns=int(absres.max()) if absres.size else 0,
        matched_fraction=float(best.mp.size / e.size),
        residual_ns=best.res.astype(np.int64),
        n_pulses=int(e.size),
        n_replies=int(r.size),
        ambiguity=float(ambiguity),
        width_ns=width.astype(np.int64),
    )
