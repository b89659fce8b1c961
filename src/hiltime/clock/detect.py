"""Finding clock steps and drift changes (Paxson 1998 style, on window minima).

Both detectors work on the per-window minima of the envelope residuals: a
window's minimum sits within a few µs of the delay floor whatever the tail
does, so a step of the offset shows as a jump of the minima (forward up,
reverse down) and a drift change as a kink.

* Steps: at every window boundary, a line is fitted to the ``K`` windows on
  each side; the jump between the two lines at the boundary, against its
  robust noise level, marks candidates, which must also fit better than
  any single drift change nearby.  Each is then placed between packets: the
  envelopes just before and after it (an LP on the data outside the
  ambiguous stretch) and the empirical distribution of the excess over them
  score every split of the stretch by likelihood.
* Drift changes: binary segmentation with a hinge (continuous piecewise
  linear) fit; then all hinges jointly re-placed and pruned while one is
  not needed (``n_sigma``) or smaller than ``min_change_ppm``; finally each
  is placed between window times.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..errors import AnalysisError
from .envelope import Basis, Direction, envelope_lp

F64 = npt.NDArray[np.float64]


def window_series(dirs: list[Direction], res: list[F64], window_s: float,
                  steps: tuple[float, ...] = ()) -> tuple[F64, F64]:
    """Per-window offset deviation ``z`` (µs) at the times ``t`` (s) of the minima.

    With both directions, ``z = (min_fwd - min_rev) / 2`` over windows that
    have both (the delay floors cancel, the offset error stays), at the mean
    time of the two minima; with one (or when the other is too sparse),
    ``sign * min`` of the denser one.  Each minimum keeps its own packet's
    time: under a residual slope it sits at a window edge, and the edge
    changes sides where the drift changes.  Windows holding one of the known
    ``steps`` are dropped: their two minima may come from either side.
    """
    x0 = min(float(d.x[0]) for d in dirs if len(d.x))
    # Only the windows that hold packets exist: a record years off must not ask for an
    # array of every window in between (memory grows with the packets, not the time span).
    wins = [np.floor((d.x - x0) / window_s).astype(np.int64) for d in dirs]
    occupied = np.unique(np.concatenate(wins)) if wins else np.empty(0, np.int64)
    nw = int(occupied.size)
    mins, where = [], []
    for d, e, wabs in zip(dirs, res, wins, strict=True):
        m = np.full(nw, np.inf)
        at = np.full(nw, np.nan)
        if len(d.x):
            w = np.searchsorted(occupied, wabs)
            # x is sorted, so each window is a run; the first point at its run's minimum.
            starts = np.flatnonzero(np.concatenate([[True], w[1:] != w[:-1]]))
            run_min = np.minimum.reduceat(e, starts)
            run = np.repeat(np.arange(len(starts)), np.diff(np.concatenate([starts, [len(w)]])))
            hit = np.flatnonzero(e == run_min[run])
            first = hit[np.concatenate([[True], run[hit][1:] != run[hit][:-1]])]
            m[w[first]] = e[first]
            at[w[first]] = d.x[first]
            # A window with few packets has a minimum far above the floor: drop it.
            cnt = np.bincount(w, minlength=nw)
            m[cnt < 0.5 * np.median(cnt[cnt > 0])] = np.inf
        mins.append(d.sign * m)
        where.append(at)
    for st in steps:
        k = int(np.floor((st - x0) / window_s))
        j = int(np.searchsorted(occupied, k))
        if j < nw and occupied[j] == k:
            for m in mins:
                m[j] = np.inf
    have = [np.isfinite(m) for m in mins]
    both = have[0] & have[1] if len(dirs) == 2 else have[0]
    if len(dirs) == 2 and both.sum() >= 0.5 * max(h.sum() for h in have):
        ok = both
        with np.errstate(invalid="ignore"):
            z = (mins[0] + mins[1]) / 2.0  # already signed: (min_fwd - min_rev) / 2
            t = (where[0] + where[1]) / 2.0
    else:  # one direction, or one too sparse to pair with: the denser alone
        i = int(np.argmax([h.sum() for h in have]))
        ok, z, t = have[i], mins[i], where[i]
    return np.asarray(t[ok], dtype=np.float64), np.asarray(z[ok], dtype=np.float64)


def _robust_sigma(v: F64) -> float:
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return 0.0
    return 1.4826 * float(np.median(np.abs(v - np.median(v))))


def _side_fits(t: F64, z: F64, k: int) -> tuple[F64, F64, npt.NDArray[np.bool_]]:
    """Jump between K-window line fits left and right of each boundary.

    Returns ``(boundary_time, jump, ok)`` for boundaries between windows i and i+1.
    """
    n = len(t)
    c = [np.concatenate([[0.0], np.cumsum(v)]) for v in (np.ones(n), t, t * t, z, t * z)]

    def fit(lo: npt.NDArray[np.int64], hi: npt.NDArray[np.int64], at: F64) -> tuple[F64, F64]:
        s0, s1, s2, sz, stz = (cc[hi] - cc[lo] for cc in c)
        det = s0 * s2 - s1 * s1
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            slope = (s0 * stz - s1 * sz) / det
            icpt = (sz - slope * s1) / s0
            return icpt + slope * at, s0

    i = np.arange(n - 1)
    bt = (t[i] + t[i + 1]) / 2.0
    left, nl = fit(np.maximum(i + 1 - k, 0), i + 1, bt)
    right, nr = fit(i + 1, np.minimum(i + 1 + k, n), bt)
    ok = (nl >= 4) & (nr >= 4)
    return bt, right - left, ok


def find_step_candidates(t: F64, z: F64, k: int, min_step_us: float, n_sigma: float,
                         window_s: float) -> list[tuple[float, float]]:
    """Stretches ``(lo, hi)`` (s) where the window minima jump.

    A stretch runs from the start of the last window before the jump to the
    end of the first one after it (across any gap in the windows).

    A drift change bends the side fits near it too, so every peak must also
    beat the best continuous kink nearby (:func:`_jump_not_kink`).
    """
    if len(t) < 10:
        return []
    bt, jump, ok = _side_fits(t, z, k)
    if not ok.any():
        return []
    z_sigma = _robust_sigma(np.diff(z)) / np.sqrt(2.0) or 1e-3
    # The jump's own noise.  In a short run most boundaries lie within k windows of a step, so
    # their jumps all carry part of it and their spread is the step's, not the noise's (a 1 ms
    # step in 4 s went unseen): the spread a line fit of k windows on each side gives the window
    # minima's noise (sqrt(8 / k) of it, diff() of z carrying a step in one value only) bounds it.
    sigma = min(_robust_sigma(jump[ok]), z_sigma * float(np.sqrt(8.0 / k)))
    thr = max(min_step_us, n_sigma * sigma)
    a = np.where(ok, np.abs(jump), 0.0)
    out: list[tuple[float, float]] = []
    for j in (int(i) for i in np.flatnonzero(a > thr)):
        lo, hi = max(0, j - k), min(len(a), j + k + 1)
        if a[j] >= a[lo:hi].max():  # the peak of its neighbourhood
            stretch = (float(t[j]) - window_s, float(t[j + 1]) + window_s)
            if (not out or stretch[0] > out[-1][0]) and _jump_not_kink(t, z, j, 2 * k, z_sigma,
                                                                       n_sigma):
                out.append(stretch)
    return out


def _jump_not_kink(t: F64, z: F64, j: int, reach: int, sigma: float, n_sigma: float) -> bool:
    """Is the change of ``z`` after window ``j`` a jump rather than a drift change?

    Compares, over ``reach`` windows each side, two lines with a jump at the
    boundary against the best continuous hinge anywhere in the stretch; the
    jump must lower the squared residuals by ``n_sigma**2`` noise variances.
    """
    lo, hi = max(0, j + 1 - reach), min(len(t), j + 1 + reach)
    tt, zz = t[lo:hi] - t[lo:hi].mean(), z[lo:hi]
    if len(tt) < 8:
        return True
    b = 0.5 * (tt[j - lo] + tt[j + 1 - lo])

    def rss(cols: list[F64]) -> float:
        a = np.column_stack([np.ones_like(tt), tt, *cols])
        sol, *_ = np.linalg.lstsq(a, zz, rcond=None)
        r = zz - a @ sol
        return float(r @ r)

    jump_rss = rss([np.maximum(tt - b, 0.0), (tt > b).astype(np.float64)])
    kink_rss = min(rss([np.maximum(tt - h, 0.0)]) for h in tt[1:-1])
    return kink_rss - jump_rss >= (n_sigma * sigma) ** 2


def _neg_log_density(ctx: F64, e: F64) -> F64:
    """``-log`` of the empirical density of envelope excesses ``ctx`` at ``e``.

    A box kernel whose width follows the spread of the floor; an excess below
    the envelope (``e < 0``) costs more the deeper it goes.
    """
    ctx = np.sort(ctx)
    n = len(ctx)
    h = max(1.0, 0.2 * float(np.median(ctx)))
    cnt = np.searchsorted(ctx, e + h, side="right") - np.searchsorted(ctx, e - h, side="left")
    p = (cnt + 0.1) / (n * 2.0 * h)
    return -np.log(p) + np.maximum(-e - h, 0.0) / h


def locate_step(dirs: list[Direction], lo: float, hi: float,
                context: float) -> tuple[float, float] | None:
    """Place a step inside ``[lo, hi]`` (s) exactly; returns ``(time_s, size_us)`` or None.

    The stretch ``[lo, hi]`` is ambiguous.  Envelopes are fitted
    (LP with a step) on ``context`` seconds on each side of it, which also
    give the empirical distribution of each direction's excess over its
    envelope.  Every split of the stretch is then scored by the likelihood of
    its packets' excesses over the envelope of the side it puts them on: a
    packet far above the pre-step envelope is unlikely to be pre-step, one
    below the post-step envelope impossible to be post-step.
    """
    approx = (lo + hi) / 2.0
    used: list[int] = []
    sub = []
    for i, d in enumerate(dirs):
        pre = (d.x >= lo - context) & (d.x < lo)
        post = (d.x > hi) & (d.x <= hi + context)
        if np.count_nonzero(pre) >= 3 and np.count_nonzero(post) >= 3:
            m = pre | post
            sub.append(Direction(d.x[m], d.y[m], d.sign))
            used.append(i)
    if not sub:
        return None
    basis = Basis(steps=(approx,))
    try:
        c, theta = envelope_lp(sub, basis)
    except AnalysisError:  # an unsolvable local LP means "no step here"
        return None
    b, s = float(theta[0]), float(theta[1])
    xs, cpre_l, cpost_l = [], [], []
    for ci, i in enumerate(used):
        d = dirs[i]
        sd = sub[ci]
        ctx = sd.y - (c[ci] + d.sign * (b * sd.x + s * (sd.x >= approx)))
        m = (d.x >= lo) & (d.x <= hi)
        x, y = d.x[m], d.y[m]
        env_pre = c[ci] + d.sign * b * x
        env_post = env_pre + d.sign * s
        xs.append(x)
        cpre_l.append(_neg_log_density(ctx, y - env_pre))
        cpost_l.append(_neg_log_density(ctx, y - env_post))
    x = np.concatenate(xs)
    if len(x) == 0:
        return approx, s
    order = np.argsort(x, kind="stable")
    x = x[order]
    vp = np.concatenate(cpre_l)[order]
    vq = np.concatenate(cpost_l)[order]
    # cost[j]: split before point j (j = 0..n): points < j are "pre", the rest "post".
    cpre = np.concatenate([[0.0], np.cumsum(vp)])
    cpost = np.concatenate([[0.0], np.cumsum(vq)])
    cost = cpre + (cpost[-1] - cpost)
    j = int(np.argmin(cost))
    # Splits between packets at the same time are the same split.
    left = x[j - 1] if j > 0 else lo
    right = x[j] if j < len(x) else hi
    return (float(left) + float(right)) / 2.0, s


def find_hinges(t: F64, z: F64, min_len: int, min_change_ppm: float, n_sigma: float,
                steps: tuple[float, ...] = (), max_hinges: int = 16) -> list[float]:
    """Drift-change times (s) of the window minima ``z`` (µs) at times ``t`` (s).

    Binary segmentation proposes hinges; then all hinges are fitted jointly
    (continuous piecewise-linear least squares), each is moved to its best
    place with the others fixed, and the weakest is dropped while any fails
    the test (``|change| >= n_sigma * SE`` and ``>= min_change_ppm``).
    Known steps (times ``steps``) get a free jump each, so that a step whose
    size is not yet right cannot pass for a pair of drift changes.
    """
    sigma = _robust_sigma(np.diff(z)) / np.sqrt(2.0) if len(z) > 2 else 0.0
    if sigma <= 0.0:
        sigma = 1e-3
    found: list[int] = []
    cuts = [0, *[int(np.searchsorted(t, st)) for st in sorted(steps)], len(t)]
    stack = [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]
    while stack and len(found) < max_hinges:
        a, b = stack.pop()
        h = _best_hinge(t[a:b], z[a:b], min_len, sigma)
        if h is None:
            continue
        j, change, se = h
        if abs(change) >= min_change_ppm and abs(change) >= n_sigma * se:
            found.append(a + j)
            stack.append((a, a + j))
            stack.append((a + j, b))
    idx = sorted(found)
    jumps = [(t >= st).astype(np.float64) for st in steps]
    while idx:
        idx = _refine_hinges(t, z, idx, min_len, jumps)
        changes, _, rss = _joint_hinges(t, z, [float(t[j]) for j in idx], sigma, jumps)
        # How much worse the fit gets without each hinge (the others re-placed), in sigmas:
        # two hinges straddling one true drift change each look significant alone.
        worse = np.empty(len(idx))
        for k in range(len(idx)):
            rest = _refine_hinges(t, z, idx[:k] + idx[k + 1:], min_len, jumps, passes=1)
            r_k = (_joint_hinges(t, z, [float(t[j]) for j in rest], sigma, jumps)[2] if rest
                   else _line_rss(t, z, jumps))
            worse[k] = np.sqrt(max(r_k - rss, 0.0)) / sigma
        score = np.minimum(worse / n_sigma, np.abs(changes) / min_change_ppm)
        weakest = int(np.argmin(score))
        if score[weakest] >= 1.0:
            break
        del idx[weakest]
    return _fine_place(t, z, idx, jumps)


def _fine_place(t: F64, z: F64, idx: list[int], jumps: list[F64], sub: int = 40) -> list[float]:
    """Place each hinge between window centres: a drift change of 50 ppm misplaced by
    half a window would bend the neighbouring drifts by a tenth of a ppm."""
    times = [float(t[j]) for j in idx]
    for k, j in enumerate(idx):
        lo, hi = float(t[max(j - 1, 0)]), float(t[min(j + 1, len(t) - 1)])
        best, best_rss = times[k], np.inf
        for h in np.linspace(lo, hi, 2 * sub + 1):
            trial = times[:k] + [float(h)] + times[k + 1:]
            rss = _joint_hinges(t, z, trial, 1.0, jumps)[2]
            if rss < best_rss:
                best, best_rss = float(h), rss
        times[k] = best
    return times


def _joint_hinges(t: F64, z: F64, times: list[float], sigma: float,
                  jumps: list[F64]) -> tuple[F64, F64, float]:
    """Slope changes, their standard errors and the RSS of a joint fit with hinges at ``times``."""
    tc = t - t.mean()
    h = len(times)
    a = np.column_stack([np.ones_like(t), tc] + [np.maximum(t - th, 0.0) for th in times] + jumps)
    sol, *_ = np.linalg.lstsq(a, z, rcond=None)
    r = z - a @ sol
    try:
        cov = np.linalg.inv(a.T @ a)
        se = sigma * np.sqrt(np.maximum(np.diag(cov)[2:2 + h], 0.0))
    except np.linalg.LinAlgError:
        se = np.full(h, np.inf)
    return sol[2:2 + h], se, float(r @ r)


def _line_rss(t: F64, z: F64, jumps: list[F64]) -> float:
    a = np.column_stack([np.ones_like(t), t - t.mean()] + jumps)
    sol, *_ = np.linalg.lstsq(a, z, rcond=None)
    r = z - a @ sol
    return float(r @ r)


def _refine_hinges(t: F64, z: F64, idx: list[int], min_len: int, jumps: list[F64],
                   reach: int = 40, passes: int = 2) -> list[int]:
    """Move each hinge (others fixed) to the place of least squares, near where it is."""
    idx = list(idx)
    n = len(t)
    for _ in range(passes):
        for k in range(len(idx)):
            lo = idx[k - 1] + min_len if k > 0 else min_len
            hi = idx[k + 1] - min_len if k + 1 < len(idx) else n - min_len - 1
            best_j, best_rss = idx[k], np.inf
            for j in range(max(lo, idx[k] - reach), min(hi, idx[k] + reach) + 1):
                trial = idx[:k] + [j] + idx[k + 1:]
                rss = _joint_hinges(t, z, [float(t[i]) for i in trial], 1.0, jumps)[2]
                if rss < best_rss:
                    best_j, best_rss = j, rss
            idx[k] = best_j
    return idx


def _best_hinge(t: F64, z: F64, min_len: int, sigma: float) -> tuple[int, float, float] | None:
    """Best single hinge of ``z = a + b t + g max(0, t - h)`` over candidate ``h``."""
    n = len(t)
    if n < 2 * min_len + 1:
        return None
    cand = np.arange(min_len, n - min_len)
    if len(cand) > 400:  # a grid is plenty: the final fit places nothing on it
        cand = np.unique(np.linspace(min_len, n - min_len - 1, 400).astype(np.int64))
    tc = t - t.mean()
    zc = z
    s0 = float(n)
    s1 = float(tc.sum())
    s2 = float((tc * tc).sum())
    sz = float(zc.sum())
    stz = float((tc * zc).sum())
    # suffix sums for u = max(0, t - h), which is nonzero for indices >= candidate
    suf = [np.concatenate([np.cumsum(v[::-1])[::-1], [0.0]]) for v in
           (np.ones(n), tc, tc * tc, zc, tc * zc)]
    h = tc[cand]
    p0, p1, p2, pz, ptz = (sv[cand] for sv in suf)
    su = p1 - h * p0
    suu = p2 - 2 * h * p1 + h * h * p0
    sut = p2 - h * p1
    suz = ptz - h * pz
    m = np.empty((len(cand), 3, 3))
    m[:, 0, 0] = s0
    m[:, 0, 1] = m[:, 1, 0] = s1
    m[:, 1, 1] = s2
    m[:, 0, 2] = m[:, 2, 0] = su
    m[:, 1, 2] = m[:, 2, 1] = sut
    m[:, 2, 2] = suu
    rhs = np.stack([np.full(len(cand), sz), np.full(len(cand), stz), suz], axis=1)
    try:
        inv = np.linalg.inv(m)
    except np.linalg.LinAlgError:
        return None
    coef = np.einsum("kij,kj->ki", inv, rhs)
    # Residual sum of squares reduction is coef . rhs (up to a constant); maximise it.
    gain = np.einsum("ki,ki->k", coef, rhs)
    k = int(np.argmax(gain))
    se = sigma * float(np.sqrt(max(inv[k, 2, 2], 0.0)))
    return int(cand[k]), float(coef[k, 2]), se
