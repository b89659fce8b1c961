"""The clock fit's parts against independent implementations (scipy) and the generator's truth."""

from __future__ import annotations

import doctest
import importlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from hiltime.clock.envelope import (
    Basis,
    Direction,
    _line_optimum,
    _window_lowest,
    envelope_lp,
    window_minima_fit,
)
from hiltime.clock.hull import lower_hull, monotone_chain
from hiltime.clock.synth import make_pair
from hiltime.errors import AnalysisError


def scipy_lower_hull(x: np.ndarray, y: np.ndarray) -> set[int]:
    """Lower-hull vertices from qhull: those on a facet whose outward normal points down."""
    h = ConvexHull(np.column_stack([x, y]))
    out: set[int] = set()
    for simplex, eq in zip(h.simplices, h.equations, strict=True):
        if eq[1] < 0:
            out.update(int(i) for i in simplex)
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(3, 400))
def test_lower_hull_matches_qhull(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0, 60, n))
    x += np.arange(n) * 1e-6  # distinct x, as qhull needs a general position
    y = rng.lognormal(0, 1, n) + 3e-3 * x
    ours = set(lower_hull(x, y).tolist())
    # The qhull lower facets include the leftmost and rightmost points; so do we.
    assert ours == scipy_lower_hull(x, y)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(0, 3000), grid=st.booleans())
def test_pruned_hull_equals_the_chain(seed: int, n: int, grid: bool) -> None:
    """Pruning + chain = the chain alone, with collinear points (integer grid) and with ties in x."""
    rng = np.random.default_rng(seed)
    if grid:  # small integers: collinear triples and (every other case) ties in x, exact arithmetic
        x = (np.sort(rng.integers(0, 40, n)) if seed % 2 else np.arange(n) * 3).astype(np.float64)
        y = rng.integers(0, 8, n).astype(np.float64)
    else:  # a delay series: slow trend, lognormal noise, ns-sized numbers
        x = np.sort(rng.uniform(0, 3600, n))
        y = 1e-3 + 3.5e-5 * x + rng.lognormal(-9, 1, n)
    assert lower_hull(x, y).tolist() == monotone_chain(x, y).tolist()


def test_lower_hull_small_cases() -> None:
    assert lower_hull(np.array([]), np.array([])).tolist() == []
    assert lower_hull(np.array([1.0]), np.array([2.0])).tolist() == [0]
    # Collinear middle point dropped; a point above the chord dropped.
    assert lower_hull(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 2.0])).tolist() == [0, 2]
    assert lower_hull(np.array([0.0, 1.0, 2.0]), np.array([0.0, 5.0, 0.0])).tolist() == [0, 2]


def brute_lp(dirs: list[Direction], basis: Basis) -> np.ndarray:
    """The same LP with a constraint for every point (no hull reduction)."""
    nd, nv = len(dirs), len(dirs) + basis.n
    rows, rhs, cost = [], [], np.zeros(nv)
    for i, d in enumerate(dirs):
        m = basis.matrix(d.x)
        r = np.zeros((len(d.x), nv))
        r[:, i] = 1.0
        r[:, nd:] = d.sign * m
        rows.append(r)
        rhs.append(d.y)
        cost -= r.sum(axis=0)
    res = linprog(cost, A_ub=np.vstack(rows), b_ub=np.concatenate(rhs),
                  bounds=[(None, None)] * nv, method="highs")
    assert res.status == 0
    return np.asarray(res.x)


@pytest.mark.parametrize("basis", [Basis(), Basis(steps=(20.0,)),
                                   Basis(hinges=(30.0,), steps=(12.0,))])
def test_envelope_lp_on_hulls_equals_lp_on_every_point(basis: Basis) -> None:
    rng = np.random.default_rng(7)
    x = np.sort(rng.uniform(0, 60, 3000))
    g = basis.matrix(x) @ np.array([3.0, 1.5, -7.0][: basis.n])
    dirs = [Direction(x, 10 + g + rng.gamma(2, 20, len(x)), 1.0),
            Direction(x, -4 - g + rng.gamma(2, 20, len(x)), -1.0)]
    c, theta = envelope_lp(dirs, basis)
    full = brute_lp(dirs, basis)
    np.testing.assert_allclose(np.concatenate([c, theta]), full, atol=1e-6)


@settings(max_examples=120, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 2000), m=st.integers(0, 2000), grid=st.booleans())
def test_line_optimum_from_the_hulls_is_the_lp_optimum(seed: int, n: int, m: int, grid: bool) -> None:
    """One line: the optimum found on the hulls is HiGHS's on every point (the same vertex, to
    rounding); where it declines (an edge of optima, too close to tell, unbounded) the solver
    decides, so ``envelope_lp`` stays the LP's answer either way."""
    rng = np.random.default_rng(seed)
    b = rng.normal(0, 40)
    if grid:  # small integers: collinear points, exact ties of slopes, edges of optima
        xf = np.sort(rng.choice(60, min(n, 60), replace=False)).astype(np.float64)
        xr = np.sort(rng.choice(60, min(m, 60), replace=False)).astype(np.float64)
        yf, yr = rng.integers(0, 6, xf.size) + np.round(b) * xf, rng.integers(0, 6, xr.size) - np.round(b) * xr
    else:
        xf, xr = np.sort(rng.uniform(0, 3600, n)), np.sort(rng.uniform(0, 3600, m))
        yf, yr = 50 + b * xf + rng.lognormal(2, 1, n), -20 - b * xr + rng.lognormal(2, 1, m)
    dirs = [Direction(xf, yf.astype(np.float64), 1.0)]
    if m:
        dirs.append(Direction(xr, yr.astype(np.float64), -1.0))
    got = _line_optimum(dirs)
    if got is None:
        return
    full = brute_lp(dirs, Basis())
    np.testing.assert_allclose(np.concatenate(got), full, rtol=1e-9, atol=1e-7)


def test_line_optimum_declines_an_edge_of_optima() -> None:
    """Two points each way, mirrored: every drift between the two edges' is optimal."""
    x = np.array([0.0, 1.0])
    dirs = [Direction(x, np.array([0.0, 1.0]), 1.0), Direction(x, np.array([0.0, 1.0]), -1.0)]
    assert _line_optimum(dirs) is None
    c, theta = envelope_lp(dirs, Basis())  # the solver's vertex, as before
    assert theta.shape == (1,) and -1.0 <= theta[0] <= 1.0


def test_window_floor_fit_recovers_a_line_exactly_without_noise_tail() -> None:
    # Residual floors that lie exactly on a line: the refinement must land on that line.
    x = np.linspace(0, 60, 12_000)
    y = 5.0 + 2.0 * x
    dirs = [Direction(x, y, 1.0)]
    c, theta, scale = window_minima_fit(dirs, Basis(), np.array([0.0]), np.array([0.0]), 0.25)
    assert theta[0] == pytest.approx(2.0, abs=1e-9) and c[0] == pytest.approx(5.0, abs=1e-7)
    assert 0 < scale <= 1e-3  # the true scale is 0: at most the 1 ns floor


def test_window_minima_fit_from_an_exact_start_has_the_1_ns_scale_floor() -> None:
    """Points exactly on the start's line (integers, exact in floating point): every residual is 0,
    the fit stays where it is, and the scale, 0, is reported as the 1 ns floor (1e-3 µs)."""
    x = np.arange(0.0, 30.0, 0.01)
    x = np.round(x * 64) / 64  # exact binary fractions: 3 + 2 x is exact
    dirs = [Direction(x, 3.0 + 2.0 * x, 1.0)]
    c, theta, scale = window_minima_fit(dirs, Basis(), np.array([3.0]), np.array([2.0]), 0.5)
    assert c.tolist() == [3.0] and theta.tolist() == [2.0] and scale == 1e-3


def test_basis_pieces_are_the_ranges_between_breakpoints() -> None:
    """Index ranges of the points between consecutive breakpoints, from the first point to the last;
    a breakpoint before every point, after every point or on another one makes no empty range."""
    x = np.arange(10.0)
    assert Basis().pieces(x) == [(0, 10)]
    assert Basis(hinges=(2.5,), steps=(6.0,)).pieces(x) == [(0, 3), (3, 6), (6, 10)]
    assert Basis(hinges=(-1.0, 6.0), steps=(6.0, 40.0)).pieces(x) == [(0, 6), (6, 10)]
    assert Basis(steps=(0.0,)).pieces(x) == [(0, 10)]  # a step at the first point: x >= 0 from there


def test_envelope_lp_that_has_no_bound_is_refused_in_one_line() -> None:
    """A direction whose delays are past HiGHS' infinity (1e20) constrains nothing: the LP is
    unbounded, and that is an AnalysisError naming the undetermined offset line, not a fit."""
    x = np.arange(5.0)
    dirs = [Direction(x, np.ones(5), 1.0), Direction(x, np.full(5, 1e25), -1.0)]
    with pytest.raises(AnalysisError, match=r"^clock fit: the packets leave the offset line undetermined "
                                            r"\(envelope LP: The problem is unbounded\."):
        envelope_lp(dirs, Basis())


def test_window_minima_fit_with_a_step_after_every_point() -> None:
    """A step after the last point is a column of zeros (the normal equations are singular): the
    least-squares fallback leaves that step where it started and fits the rest as without it."""
    rng = np.random.default_rng(2)
    x = np.sort(rng.random(3_000) * 30.0)
    dirs = [Direction(x, 7.0 + 1.5 * x + rng.standard_exponential(x.size), 1.0)]
    c1, th1, s1 = window_minima_fit(dirs, Basis(), np.array([6.0]), np.array([1.0]), 0.5)
    c2, th2, s2 = window_minima_fit(dirs, Basis(steps=(100.0,)), np.array([6.0]), np.array([1.0, 4.0]), 0.5)
    np.testing.assert_allclose([*c2, th2[0], s2], [*c1, th1[0], s1], rtol=1e-9)
    assert th2[1] == 4.0


def _window_lowest_by_window(x: np.ndarray, e: np.ndarray, window_s: float, k: int) -> list[int]:
    """The docstring's rule window by window: the ``k`` smallest residuals of each window of
    ``window_s`` seconds from the first point, windows with fewer than half the median count dropped."""
    win = np.floor((x - x[0]) / window_s).astype(int)
    members = {w: [i for i in range(len(x)) if win[i] == w] for w in sorted(set(win.tolist()))}
    typical = float(np.median([len(m) for m in members.values()]))
    out: list[int] = []
    for m in members.values():
        if len(m) >= 0.5 * typical:
            out += sorted(m, key=lambda i: (e[i], i))[:k]
    return sorted(out)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32), st.integers(1, 300), st.sampled_from([0.05, 0.25, 1.0]), st.integers(1, 6),
       st.floats(-50.0, 50.0), st.floats(-1e3, 1e3))
def test_window_lowest_picks_the_k_lowest_of_each_window(seed: int, n: int, window_s: float, k: int,
                                                         x0: float, e0: float) -> None:
    rng = np.random.default_rng(seed)
    x = np.sort(x0 + rng.random(n) * rng.uniform(0.01, 20.0))
    e = e0 + rng.standard_exponential(n) * rng.uniform(0.1, 100.0)  # residuals of any sign and spread
    xm, em = _window_lowest(x, e, window_s, k)
    want = _window_lowest_by_window(x, e, window_s, k)
    assert xm.tolist() == x[want].tolist() and em.tolist() == e[want].tolist()


def test_window_lowest_of_nothing_is_nothing() -> None:
    xm, em = _window_lowest(np.empty(0), np.empty(0), 0.25, 5)
    assert xm.size == em.size == 0


def _irls_by_the_docstring(dirs: list[Direction], basis: Basis, c: np.ndarray, theta: np.ndarray,
                           window_s: float) -> tuple[np.ndarray, np.ndarray, float]:
    """window_minima_fit as documented, written apart: the 5 lowest residuals of each window regressed on
    the basis by 6 rounds of Huber-weighted least squares (k = 1.5 robust sigmas, sigma = 1.4826 MAD),
    solved by lstsq on sqrt-weighted rows instead of the normal equations."""
    nd = len(dirs)
    rows, ys = [], []
    for i, d in enumerate(dirs):
        e = d.y - c[i] - d.sign * (basis.matrix(d.x) @ theta)
        xm, em = _window_lowest(d.x, e, window_s, 5)
        a = np.zeros((len(xm), nd + basis.n))
        a[:, i] = 1.0
        a[:, nd:] = d.sign * basis.matrix(xm)
        rows.append(a)
        ys.append(em)
    a, y = np.vstack(rows), np.concatenate(ys)
    w = np.ones(len(y))
    for _ in range(6):
        sol = np.linalg.lstsq(a * np.sqrt(w)[:, None], y * np.sqrt(w), rcond=None)[0]
        r = y - a @ sol
        sigma = 1.4826 * float(np.median(np.abs(r - np.median(r)))) or 1e-3
        w = np.minimum(1.0, 1.5 * sigma / np.maximum(np.abs(r), 1e-12))
    return c + sol[:nd], theta + sol[nd:], sigma


@pytest.mark.parametrize("noise", [20.0, 0.05])  # µs: at 0.05 many residuals lie between k and 1 µs
@pytest.mark.parametrize("basis", [Basis(), Basis(hinges=(25.0,), steps=(40.0,))])
def test_window_minima_fit_is_the_documented_huber_regression(basis: Basis, noise: float) -> None:
    """Two directions, a heavy delay tail and a rough start (c, theta off the truth): the refinement
    equals the regression written from its docstring, with delays of tens of µs or of tens of ns."""
    rng = np.random.default_rng(5)
    dirs = []
    for sign, base in ((1.0, 40.0), (-1.0, 55.0)):
        x = np.sort(rng.random(6_000) * 60.0)
        g = basis.matrix(x) @ np.array([3.0, -1.5, 8.0][:basis.n])
        y = base + sign * g + rng.standard_exponential(x.size) * noise * (1 + (rng.random(x.size) < 0.2) * 9)
        dirs.append(Direction(x, y, sign))
    c0, th0 = np.array([30.0, 50.0]), np.zeros(basis.n) + 0.5
    c, theta, scale = window_minima_fit(dirs, basis, c0, th0, 0.5)
    rc, rtheta, rscale = _irls_by_the_docstring(dirs, basis, c0, th0, 0.5)
    np.testing.assert_allclose(np.concatenate([c, theta, [scale]]), np.concatenate([rc, rtheta, [rscale]]),
                               rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("n", [1, 2])
def test_window_minima_fit_without_more_minima_than_unknowns_keeps_the_start(n: int) -> None:
    """One direction, a drift: two unknowns.  With one or two window minima nothing can be refined:
    the start (the LP's fit) comes back as it is, with no scale."""
    x = np.arange(n, dtype=np.float64) * 10.0
    dirs = [Direction(x, 3.0 + 2.0 * x + 1.0, 1.0)]
    c, theta, scale = window_minima_fit(dirs, Basis(), np.array([3.0]), np.array([2.0]), 1.0)
    assert c.tolist() == [3.0] and theta.tolist() == [2.0] and np.isnan(scale)


def test_generator_truth_is_consistent() -> None:
    p = make_pair(5000, drift_ppm=250.0, seed=3, steps=((2500, 400_000),))
    # Forward: apparent delay - true delay = offset at the receive time, up to the 1 µs truncations.
    recv_ref = p.fwd_send_ref + p.fwd_delay_ns
    lhs = (p.fwd_recv_local - p.fwd_send_ref) - p.fwd_delay_ns
    err = lhs - p.offset_at(recv_ref)
    assert np.abs(err).max() <= 2_001
    # Reverse: apparent delay - true delay = -offset at the send time.
    send_ref = p.rev_recv_ref - p.rev_delay_ns
    err_r = (p.rev_recv_ref - p.rev_send_local) - p.rev_delay_ns + p.offset_at(send_ref)
    assert np.abs(err_r).max() <= 2_001
    # Delays: minimum 150 µs, mean about 200 µs, some spikes.
    d = np.concatenate([p.fwd_delay_ns, p.rev_delay_ns])
    assert d.min() >= 150_000 and 180_000 < np.median(d) < 200_000 and d.max() > 900_000
    # Losses, a burst gap and trimmed capture ends: fewer packets than rounds.
    assert 0.9 * 5000 < len(p.fwd_send_ref) < 0.99 * 5000
    assert p.steps[0][3] in (2500, 2501) and p.mean_drift_ppm == pytest.approx(250.0)
    # Timestamps are whole microseconds (pcap) relative to a µs-aligned epoch.
    assert np.all(p.fwd_send_ref % 1000 == 0) and np.all(p.fwd_recv_local % 1000 == 0)


def test_generator_drift_changes_and_mean() -> None:
    p = make_pair(10_000, drift_ppm=10.0, seed=1, drift_changes=((5000, -30.0),), gap_rounds=0,
                  loss_prob=0.0)
    assert p.drift_ppm[0][1] == 10.0 and p.drift_ppm[1][1] == pytest.approx(-30.0)
    assert p.mean_drift_ppm == pytest.approx(-10.0, abs=0.2)
    t = p.fwd_send_ref
    slope = np.diff(p.offset_at(t[[0, 2000, -2000, -1]]))[[0, 2]] / np.diff(t[[0, 2000, -2000, -1]])[[0, 2]]
    np.testing.assert_allclose(slope * 1e6, [10.0, -30.0], atol=1e-6)


@pytest.mark.parametrize("module", ["fit", "result", "hull", "synth"])
def test_docstring_examples_run(module: str) -> None:
    mod = importlib.import_module(f"hiltime.clock.{module}")
    failed, tried = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
    assert tried > 0 and failed == 0
