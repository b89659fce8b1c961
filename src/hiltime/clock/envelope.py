"""Fitting the offset curve to both directions' apparent delays.

Model (x = reference time in s since ``t0``, everything else in µs after
subtracting a rough trend)::

    forward:  y_f = c_f + g(x) + e_f,     e_f >= 0
    reverse:  y_r = c_r - g(x) + e_r,     e_r >= 0
    g(x) = b x + sum_k db_k max(0, x - h_k) + sum_j s_j [x >= T_j]

``g`` is the offset change (drift ``b`` in ppm = µs/s, drift changes ``db_k``
at hinges ``h_k``, steps ``s_j`` at ``T_j``); ``c_f`` and ``c_r`` hold the
initial offset plus each direction's minimum delay.  Two estimators:

* :func:`envelope_lp` - the lower-envelope linear programme of Moon, Skelly
  and Towsley (1999) for both directions at once with a shared ``g``: it
  minimises the total gap between the points and their envelopes.  Only the
  lower-hull vertices of each piece can bind, so the LP is built on those.
  For one line (no hinge, no step) the optimum is found on the hulls
  directly (:func:`_line_optimum`, no solver); scipy's HiGHS solves the
  rest, and the ties where the optimum is not one vertex.
* :func:`window_minima_fit` - the refinement the benchmark chose: the
  lowest few envelope residuals of every short window (Paxson 1998 works
  with such window minima) regressed on the same basis by iteratively
  re-weighted least squares with Huber weights.  They sit close to the
  floor whatever the tail does, and averaging thousands of them beats the
  few hull vertices the LP rests on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import AnalysisError
from .hull import lower_hull

F64 = npt.NDArray[np.float64]


#: HiGHS' infinity: a bound at or past it is no bound (the LP is then unbounded)
_HIGHS_INF = 1e20


@dataclass(frozen=True)
class Basis:
    """Breakpoints of ``g``: drift-change hinges and steps (seconds since t0)."""

    hinges: tuple[float, ...] = ()
    steps: tuple[float, ...] = ()

    @property
    def n(self) -> int:
        return 1 + len(self.hinges) + len(self.steps)

    def matrix(self, x: F64) -> F64:
        """Columns of ``g``'s basis evaluated at ``x`` (shape ``len(x) x n``)."""
        cols = [x]
        cols += [np.maximum(x - h, 0.0) for h in self.hinges]
        cols += [(x >= t).astype(np.float64) for t in self.steps]
        return np.column_stack(cols)

    def pieces(self, x: F64) -> list[tuple[int, int]]:
        """Index ranges of sorted ``x`` between consecutive breakpoints."""
        cuts = sorted(set(self.hinges) | set(self.steps))
        # A hinge is continuous, but the envelope is linear only within a piece.
        edges = np.searchsorted(x, np.asarray(cuts, dtype=np.float64), side="left")
        bounds = [0, *[int(e) for e in edges], len(x)]
        return [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


@dataclass
class Direction:
    """One direction's points: sorted x (s), y (µs, detrended), and the sign of g."""

    x: F64
    y: F64
    sign: float


def envelope_lp(dirs: list[Direction], basis: Basis) -> tuple[F64, F64]:
    """Solve the two-sided lower-envelope LP.

    Returns
    -------
    intercepts : array
        ``c`` per direction (µs).
    theta : array
        Coefficients of ``basis`` (drift in ppm, drift changes, steps in µs).
    """
    nd = len(dirs)
    if basis.n == 1:
        line = _line_optimum(dirs)
        if line is not None:
            return line
    nv = nd + basis.n
    rows: list[F64] = []
    rhs: list[F64] = []
    cost = np.zeros(nv)
    for d_i, d in enumerate(dirs):
        full = basis.matrix(d.x)
        cost[d_i] -= len(d.x)
        cost[nd:] -= d.sign * full.sum(axis=0)
        for a, b in basis.pieces(d.x):
            h = lower_hull(d.x[a:b], d.y[a:b]) + a
            a_rows = np.zeros((len(h), nv))
            a_rows[:, d_i] = 1.0
            a_rows[:, nd:] = d.sign * full[h]
            rows.append(a_rows)
            rhs.append(d.y[h])
    # Scale by the point count so that the objective is a mean gap (better conditioned).
    n_total = sum(len(d.x) for d in dirs)
    from scipy.optimize import linprog  # ~0.45 s to import: only for the LPs that need a solver

    res = linprog(cost / n_total, A_ub=np.vstack(rows), b_ub=np.concatenate(rhs),
                  bounds=[(None, None)] * nv, method="highs")
    if res.status != 0:
        raise AnalysisError("clock fit: the packets leave the offset line undetermined "
                            f"(envelope LP: {res.message})")
    sol = np.asarray(res.x, dtype=np.float64)
    return sol[:nd], sol[nd:]


def _line_optimum(dirs: list[Direction]) -> tuple[F64, F64] | None:
    """The LP's optimum for one line ``g(x) = b x``, from the lower hulls; None where it is not one vertex.

    For a given ``b`` each intercept is as high as its hull lets it be,
    ``c_d(b) = min(y - sign_d b x)`` over the hull vertices, so the objective
    ``F(b) = sum_d n_d c_d(b) + b sum_d sign_d sum(x_d)`` is concave and piecewise
    linear in ``b``, with its breakpoints at the slopes of the hull edges (negated
    for the reverse direction); its slope between two breakpoints is
    ``sum_d sign_d (sum(x_d) - n_d x*_d)``, ``x*_d`` the hull vertex the line rests
    on there.  The optimum is the breakpoint where that slope turns negative (the
    estimator of Moon, Skelly and Towsley 1999 on a hull built in O(n)).  Where the
    slope is zero or too close to it to tell (an edge of optima, or the LP
    unbounded), the solver decides, as before.
    """
    hulls, slopes, breaks = [], [], []
    span = 0.0
    for d in dirs:
        h = lower_hull(d.x, d.y)
        hx, hy = d.x[h], d.y[h]
        dx = hx[1:] - hx[:-1]
        if not np.all(dx > 0.0):  # a vertical edge (points at one time): no slope to order by
            return None
        if not np.all(np.abs(hy) < _HIGHS_INF):  # bounds HiGHS reads as none: its answer, as before
            return None
        s = (hy[1:] - hy[:-1]) / dx
        hulls.append((hx, hy))
        slopes.append(s)
        breaks.append(d.sign * s)
        if len(d.x):
            span += len(d.x) * float(d.x[-1] - d.x[0])
    bs = np.unique(np.concatenate(breaks))
    if bs.size == 0 or not np.all(np.isfinite(bs)) or span <= 0.0:
        return None
    # the objective's slope on each interval between breakpoints: (-inf, bs[0]), ..., (bs[-1], inf)
    grad = np.zeros(bs.size + 1)
    for d, (hx, _), s in zip(dirs, hulls, slopes, strict=True):
        if d.sign > 0:  # the line b x rests on the vertex after every edge less steep than b
            k = np.concatenate(([0], np.searchsorted(s, bs, side="right")))
        else:  # the line -b x: on the vertex after every edge less steep than -b
            k = np.concatenate((np.searchsorted(s, -bs, side="right"), [0]))
        grad += d.sign * (float(np.sum(d.x)) - len(d.x) * hx[k])
    neg = np.flatnonzero(grad < 0.0)
    if neg.size == 0 or neg[0] == 0:
        return None
    j = int(neg[0])
    if min(-grad[j], grad[j - 1]) <= 1e-9 * span:
        return None
    b = float(bs[j - 1])
    c = np.array([float(np.min(hy - d.sign * b * hx)) for d, (hx, hy) in zip(dirs, hulls, strict=True)])
    return c, np.array([b])


def residuals(dirs: list[Direction], basis: Basis, c: F64, theta: F64) -> list[F64]:
    """Envelope residuals ``y - c - sign * g(x)`` per direction (µs, >= ~0)."""
    return [d.y - c[i] - d.sign * (basis.matrix(d.x) @ theta) for i, d in enumerate(dirs)]


def _window_lowest(x: F64, e: F64, window_s: float, k: int) -> tuple[F64, F64]:
    """(x, e) of the ``k`` smallest residuals in each window of ``window_s`` seconds.

    ``x`` is sorted, so windows are contiguous runs; windows with fewer than
    half the typical number of points are dropped (their floor sits high).
    """
    if len(x) == 0:
        return x, e
    w = np.floor((x - x[0]) / window_s)
    # One float sort orders by (window, residual): the residual is squeezed into [0, 0.5).
    lo, hi = float(e.min()), float(e.max())
    key = w + 0.5 * (e - lo) / (hi - lo + 1e-9)
    order = np.argsort(key, kind="stable")
    wi = w[order].astype(np.int64)
    starts = np.flatnonzero(np.concatenate([[True], wi[1:] != wi[:-1]]))
    counts = np.diff(np.concatenate([starts, [len(wi)]]))
    rank = np.arange(len(wi)) - np.repeat(starts, counts)
    good = np.repeat(counts >= 0.5 * np.median(counts), counts)
    pick = np.sort(order[(rank < k) & good])
    return x[pick], e[pick]


def window_minima_fit(dirs: list[Direction], basis: Basis, c: F64, theta: F64,
                      window_s: float, lowest: int = 5,
                      iterations: int = 6) -> tuple[F64, F64, float]:
    """Refine an envelope fit by a robust regression of per-window residual floors.

    The ``lowest`` smallest residuals of every window (a local low quantile:
    5 of 50 by default, which the benchmark found about 1.5 times more
    accurate than the single minimum) are regressed on the basis, each at
    its own time, by Huber-weighted least squares.

    Returns
    -------
    intercepts, theta : arrays
        As :func:`envelope_lp`, but the intercepts are those of the window
        minima (each direction's minimum-of-a-window delay above ``c``).
    scale : float
        Robust scale (µs) of the window minima about the fit.
    """
    nd = len(dirs)
    res = residuals(dirs, basis, c, theta)
    xs, es, blocks = [], [], []
    for i, (d, e) in enumerate(zip(dirs, res, strict=True)):
        xm, em = _window_lowest(d.x, e, window_s, lowest)
        m = np.zeros((len(xm), nd + basis.n))
        m[:, i] = 1.0
        m[:, nd:] = d.sign * basis.matrix(xm)
        xs.append(xm)
        es.append(em)
        blocks.append(m)
    a = np.vstack(blocks)
    y = np.concatenate(es)
    if len(y) <= a.shape[1]:
        return c, theta, float("nan")
    w = np.ones(len(y))
    sol: npt.NDArray[Any] = np.zeros(a.shape[1])
    scale = float("nan")
    for _ in range(iterations):
        aw = a * w[:, None]
        try:  # normal equations: a handful of columns, well scaled (s and µs)
            sol = np.linalg.solve(aw.T @ a, aw.T @ y)
        except np.linalg.LinAlgError:
            sol, *_ = np.linalg.lstsq(a * np.sqrt(w)[:, None], y * np.sqrt(w), rcond=None)
        r = y - a @ sol
        scale = 1.4826 * float(np.median(np.abs(r - np.median(r)))) or 1e-3
        k = 1.5 * scale
        ar = np.abs(r)
        w = np.where(ar <= k, 1.0, k / np.maximum(ar, 1e-12))
    return c + sol[:nd], theta + sol[nd:], scale
