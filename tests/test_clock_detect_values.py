"""The clock step and drift-change detectors' parts, each against a second implementation
(plain loops, ``np.polyfit``, ``np.linalg.lstsq``, SciPy's MAD) or a series whose answer is
known by construction (a step or a hinge placed at a given time, noise-free or seeded)."""

from __future__ import annotations

import warnings

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import median_abs_deviation

from hiltime.clock.detect import (
    _best_hinge,
    _fine_place,
    _joint_hinges,
    _jump_not_kink,
    _line_rss,
    _neg_log_density,
    _refine_hinges,
    _robust_sigma,
    _side_fits,
    find_hinges,
    find_step_candidates,
    locate_step,
    window_series,
)
from hiltime.clock.envelope import Basis, Direction, envelope_lp
from hiltime.errors import AnalysisError

F64 = npt.NDArray[np.float64]

# --- window_series: per-window minima, against a loop over the packets ------------------------


def _loop_window_series(dirs: list[Direction], res: list[F64], window_s: float,
                        steps: tuple[float, ...]) -> tuple[F64, F64]:
    """The documented rule, one packet at a time: per direction and window the first packet
    at the window's minimum; windows with fewer than half the median count, or holding a known
    step, dropped; both directions paired where at least half the denser one's windows pair."""
    x0 = min(float(d.x[0]) for d in dirs if len(d.x))
    skip = {int(np.floor((s - x0) / window_s)) for s in steps}
    kept = []
    for d, e in zip(dirs, res, strict=True):
        low: dict[int, tuple[float, float]] = {}
        count: dict[int, int] = {}
        for xv, ev in zip(d.x, e, strict=True):
            k = int(np.floor((xv - x0) / window_s))
            count[k] = count.get(k, 0) + 1
            if k not in low or ev < low[k][0]:
                low[k] = (float(ev), float(xv))
        med = float(np.median(list(count.values()))) if count else 0.0
        kept.append({k: (d.sign * v, at) for k, (v, at) in low.items() if count[k] >= 0.5 * med and k not in skip})
    if len(dirs) == 2:
        both = sorted(set(kept[0]) & set(kept[1]))
        if len(both) >= 0.5 * max(len(k) for k in kept):
            return (np.array([(kept[0][k][1] + kept[1][k][1]) / 2.0 for k in both]),
                    np.array([(kept[0][k][0] + kept[1][k][0]) / 2.0 for k in both]))
    i = int(np.argmax([len(k) for k in kept]))
    keys = sorted(kept[i])
    return np.array([kept[i][k][1] for k in keys]), np.array([kept[i][k][0] for k in keys])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**20), n_dirs=st.sampled_from([1, 2]), window_s=st.sampled_from([0.01, 0.05, 0.013]),
       n_steps=st.integers(0, 3), sparse=st.booleans())
def test_window_series_is_the_loop_over_packets(seed: int, n_dirs: int, window_s: float, n_steps: int,
                                                sparse: bool) -> None:
    rng = np.random.default_rng(seed)
    dirs, res = [], []
    for i, sign in enumerate((1.0, -1.0)[:n_dirs]):
        # ms-grid times and integer residuals: ties in time and at a window's minimum happen
        n = int(rng.integers(30, 80 if sparse and i == 1 else 400))
        x = np.sort(rng.integers(0, 1500, n)) * 0.001
        if sparse and i == 1:
            x = x[x < 0.5]  # the second direction in a third of the run: too few pairs
        dirs.append(Direction(x, np.zeros_like(x), sign))
        res.append(rng.integers(0, 12, x.size).astype(np.float64))
    steps = tuple(float(s) for s in rng.uniform(0, 1.5, n_steps))
    t, z = window_series(dirs, res, window_s, steps)
    tr, zr = _loop_window_series(dirs, res, window_s, steps)
    np.testing.assert_array_equal(t, tr)
    np.testing.assert_array_equal(z, zr)


def test_window_series_pairs_the_signed_minima_at_their_packets() -> None:
    fwd = Direction(np.array([0.0, 0.4, 0.6, 1.2, 1.5]), np.zeros(5), 1.0)
    rev = Direction(np.array([0.2, 0.3, 1.1, 1.9]), np.zeros(4), -1.0)
    t, z = window_series([fwd, rev], [np.array([5.0, 3.0, 7.0, 2.0, 4.0]), np.array([1.0, 1.0, 6.0, 8.0])], 1.0)
    # window 0: fwd min 3 at 0.4, rev min 1 first at 0.2; window 1: fwd 2 at 1.2, rev 6 at 1.1
    np.testing.assert_allclose(t, [0.3, 1.15], rtol=1e-15)
    np.testing.assert_array_equal(z, [1.0, -2.0])


# --- robust sigma and the side fits ------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**20), n=st.integers(0, 60), bad=st.integers(0, 3))
def test_robust_sigma_is_the_normal_scaled_mad(seed: int, n: int, bad: int) -> None:
    rng = np.random.default_rng(seed)
    v = np.concatenate([rng.standard_t(3, n) * 7.0, [np.nan, np.inf, -np.inf][:bad]])
    finite = v[np.isfinite(v)]
    want = 1.4826 * float(median_abs_deviation(finite, scale=1.0)) if finite.size >= 2 else 0.0
    assert _robust_sigma(v) == pytest.approx(want, rel=1e-12, abs=0.0)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**20), n=st.integers(2, 60), k=st.integers(1, 12))
def test_side_fits_are_line_fits_of_k_windows_each_side(seed: int, n: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.05, 0.15, n)) + 3.0
    z = rng.normal(0.0, 5.0, n) + 2.0 * t
    bt, jump, ok = _side_fits(t, z, k)
    assert bt.shape == jump.shape == ok.shape == (n - 1,)
    for i in range(n - 1):
        b = (t[i] + t[i + 1]) / 2.0
        assert bt[i] == b
        left, right = np.arange(max(i + 1 - k, 0), i + 1), np.arange(i + 1, min(i + 1 + k, n))
        assert ok[i] == (left.size >= 4 and right.size >= 4)
        if ok[i]:
            want = np.polyval(np.polyfit(t[right], z[right], 1), b) - np.polyval(np.polyfit(t[left], z[left], 1), b)
            assert jump[i] == pytest.approx(want, rel=1e-7, abs=1e-7)


# --- step candidates and the jump-or-kink test -------------------------------------------------

W = 0.1  # window length (s) of the synthetic window series
CENTRES = (np.arange(200) + 0.5) * W


def _noisy(seed: int, sigma: float = 1.0) -> F64:
    return np.random.default_rng(seed).normal(0.0, sigma, CENTRES.size)


def test_a_step_is_found_between_its_two_windows() -> None:
    z = _noisy(1) + 50.0 * (np.arange(200) >= 120)
    got = find_step_candidates(CENTRES, z, 10, 5.0, 5.0, W)
    assert got == [(float(CENTRES[119]) - W, float(CENTRES[120]) + W)]


def test_two_steps_are_found_in_time_order() -> None:
    z = _noisy(2) + 50.0 * (np.arange(200) >= 60) - 80.0 * (np.arange(200) >= 150)
    got = find_step_candidates(CENTRES, z, 10, 5.0, 5.0, W)
    assert got == [(float(CENTRES[59]) - W, float(CENTRES[60]) + W),
                   (float(CENTRES[149]) - W, float(CENTRES[150]) + W)]


def test_steps_below_the_smallest_size_or_the_noise_are_not_steps() -> None:
    quiet = _noisy(3, sigma=0.01) + 3.0 * (np.arange(200) >= 120)
    assert find_step_candidates(CENTRES, quiet, 10, 5.0, 5.0, W) == []  # under min_step_us
    assert find_step_candidates(CENTRES, quiet, 10, 1.0, 5.0, W) == [(float(CENTRES[119]) - W,
                                                                     float(CENTRES[120]) + W)]
    loud = _noisy(4, sigma=3.0) + 6.0 * (np.arange(200) >= 120)
    assert find_step_candidates(CENTRES, loud, 10, 1.0, 5.0, W) == []  # under 5 sigma of the noise
    assert find_step_candidates(CENTRES, _noisy(5), 10, 1.0, 5.0, W) == []
    assert find_step_candidates(CENTRES[:9], 50.0 * (np.arange(9) >= 5), 2, 1.0, 5.0, W) == []  # under 10 windows


def test_a_drift_change_is_not_a_step() -> None:
    """A kink bends the side fits near it into jumps well over the threshold; the kink test
    (the best hinge fits as well as two lines with a jump) turns them down."""
    z = _noisy(6, sigma=0.05) + 40.0 * np.maximum(CENTRES - 10.0, 0.0)
    _, jump, ok = _side_fits(CENTRES, z, 10)
    assert np.abs(jump[ok]).max() > 5.0
    assert find_step_candidates(CENTRES, z, 10, 1.0, 5.0, W) == []


def test_jump_or_kink() -> None:
    idx = np.arange(200)
    jump = _noisy(7, 0.1) + 20.0 * (idx >= 100)
    kink = _noisy(8, 0.1) + 30.0 * np.maximum(CENTRES - CENTRES[100], 0.0)
    assert _jump_not_kink(CENTRES, jump, 99, 20, 0.1, 5.0)
    assert not _jump_not_kink(CENTRES, kink, 99, 20, 0.1, 5.0)
    # the jump must beat the kink by n_sigma noise variances: a jump of 20 us does so for a noise
    # of 0.1 us, not when the noise is said to be 20 us
    assert not _jump_not_kink(CENTRES, jump, 99, 20, 20.0, 5.0)
    assert _jump_not_kink(CENTRES, kink, 99, 3, 0.1, 5.0)  # under 8 windows: nothing to compare


# --- placing a step between packets -----------------------------------------------------------


def _loop_neg_log_density(ctx: F64, e: F64) -> F64:
    h = max(1.0, 0.2 * float(np.median(ctx)))
    out = []
    for ev in e:
        cnt = sum(1 for c in ctx if ev - h <= c <= ev + h)
        out.append(-np.log((cnt + 0.1) / (len(ctx) * 2.0 * h)) + max(-ev - h, 0.0) / h)
    return np.array(out)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**20), scale=st.sampled_from([0.5, 4.0, 30.0]))
def test_neg_log_density_is_the_box_kernel_count(seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    ctx = np.rint(rng.exponential(scale, int(rng.integers(1, 80))))  # integers: values on the box's edges
    e = np.concatenate([np.rint(rng.normal(scale, 3 * scale, 30)), [-3 * scale - 10.0, 0.0]])
    np.testing.assert_allclose(_neg_log_density(ctx, e), _loop_neg_log_density(ctx, e), rtol=1e-12)


STEP_AT, STEP_US = 10.0004, 500.0


def _stepped_pair(seed: int) -> list[Direction]:
    """Two directions on an envelope with a 500 us step at 10.0004 s (between the packets at
    10.0 and 10.001 s): ``y = c + sign (b x + S [x >= T]) + excess``."""
    rng = np.random.default_rng(seed)
    out = []
    for sign, c, shift in ((1.0, 80.0, 0.0), (-1.0, 120.0, 0.0005)):
        x = np.round(np.arange(6.0, 14.0, 0.002) + shift, 6)
        excess = rng.exponential(20.0, x.size)
        excess[::25] = 0.0  # the floor is touched now and then
        out.append(Direction(x, c + sign * (3.0 * x + STEP_US * (x >= STEP_AT)) + excess, sign))
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_step_is_placed_between_the_two_packets_around_it(seed: int) -> None:
    dirs = _stepped_pair(seed)
    got = locate_step(dirs, 9.8, 10.3, 2.0)
    assert got is not None
    at, size = got
    # the last packet before the step (fwd at 10.0 s) and the first after it (rev at 10.0005 s)
    assert at == pytest.approx((10.0 + 10.0005) / 2.0, abs=1e-9), got
    assert size == pytest.approx(STEP_US, abs=2.0)


def test_a_step_with_no_packet_in_its_stretch_is_at_the_stretch_centre() -> None:
    dirs = [Direction(d.x[(d.x < 9.9) | (d.x > 10.1)], d.y[(d.x < 9.9) | (d.x > 10.1)], d.sign)
            for d in _stepped_pair(1)]
    got = locate_step(dirs, 9.9, 10.1, 2.0)
    assert got is not None
    assert got[0] == pytest.approx(10.0) and got[1] == pytest.approx(STEP_US, abs=2.0)


def test_a_step_without_three_packets_on_each_side_is_not_placed() -> None:
    dirs = _stepped_pair(1)
    assert locate_step(dirs, 9.8, 10.3, 0.003) is None  # 0.003 s of context: 1-2 packets a side
    one = [Direction(d.x[d.x < 10.5], d.y[d.x < 10.5], d.sign) for d in dirs]
    assert locate_step(one, 9.8, 10.6, 2.0) is None  # nothing after the stretch


# --- drift changes -------------------------------------------------------------------------------

T300 = (np.arange(300) + 0.5) * W  # 30 s of window centres


def _hinged(seed: int, hinges: tuple[tuple[float, float], ...], sigma: float) -> F64:
    z = np.random.default_rng(seed).normal(0.0, sigma, T300.size) + 0.7 * T300
    for at, ppm in hinges:
        z += ppm * np.maximum(T300 - at, 0.0)
    return z


def test_one_drift_change_is_found_where_it_is() -> None:
    got = find_hinges(T300, _hinged(1, ((12.34, 30.0),), 0.5), 10, 0.5, 5.0)
    assert len(got) == 1 and abs(got[0] - 12.34) < 0.05, got


def test_two_drift_changes_are_found_in_time_order() -> None:
    got = find_hinges(T300, _hinged(2, ((8.0, 20.0), (21.0, -35.0)), 0.5), 10, 0.5, 5.0)
    assert len(got) == 2 and abs(got[0] - 8.0) < 0.1 and abs(got[1] - 21.0) < 0.1, got


def test_a_line_or_a_change_under_the_smallest_has_no_drift_change() -> None:
    assert find_hinges(T300, _hinged(3, (), 0.5), 10, 0.5, 5.0) == []
    small = _hinged(4, ((15.0, 0.3),), 0.001)  # clear in the noise, under min_change_ppm
    assert find_hinges(T300, small, 10, 0.5, 5.0) == []
    assert len(find_hinges(T300, small, 10, 0.1, 5.0)) == 1
    assert len(find_hinges(T300, small, 10, 0.2, 5.0)) == 1  # 1.5x the smallest: kept
    # noise-free: the minima's noise is taken as 1 ns, so a 0.6 ppm change is thousands of sigma
    assert len(find_hinges(T300, 0.6 * np.maximum(T300 - 15.0, 0.0), 10, 0.5, 50.0)) == 1
    loud = _hinged(5, ((15.0, 2.0),), 40.0)
    best = _best_hinge(T300, loud, 10, _robust_sigma(np.diff(loud)) / np.sqrt(2.0))
    assert best is not None and 0.5 < abs(best[1]) < 5.0 * best[2]  # over the smallest, under 5 sigma
    assert find_hinges(T300, loud, 10, 0.5, 5.0) == []


def test_a_known_step_is_not_taken_for_drift_changes() -> None:
    z = _hinged(6, ((9.0, 25.0),), 0.3) + 60.0 * (T300 >= 20.0)
    got = find_hinges(T300, z, 10, 0.5, 5.0, steps=(20.0,))
    assert len(got) == 1 and abs(got[0] - 9.0) < 0.1, got


def test_max_hinges_bounds_the_segmentation() -> None:
    z = _hinged(7, ((5.0, 20.0), (12.0, -30.0), (19.0, 25.0), (25.0, -20.0)), 0.2)
    assert len(find_hinges(T300, z, 10, 0.5, 5.0)) == 4
    assert len(find_hinges(T300, z, 10, 0.5, 5.0, max_hinges=2)) <= 2


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**20), n=st.integers(21, 90), min_len=st.integers(3, 10))
def test_best_hinge_is_the_least_squares_hinge(seed: int, n: int, min_len: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 20, n))
    z = rng.normal(0, 1, n) + 4.0 * np.maximum(t - rng.uniform(5, 15), 0.0)
    got = _best_hinge(t, z, min_len, 0.7)
    if n < 2 * min_len + 1:
        assert got is None
        return
    assert got is not None
    best = None
    for c in range(min_len, n - min_len):
        a = np.column_stack([np.ones(n), t, np.maximum(t - t[c], 0.0)])
        sol, *_ = np.linalg.lstsq(a, z, rcond=None)
        rss = float(np.sum((z - a @ sol) ** 2))
        if best is None or rss < best[0] - 1e-9:
            best = (rss, c, float(sol[2]), 0.7 * float(np.sqrt(np.linalg.inv(a.T @ a)[2, 2])))
    assert best is not None
    assert got[0] == best[1]
    assert got[1] == pytest.approx(best[2], rel=1e-6, abs=1e-9)
    assert got[2] == pytest.approx(best[3], rel=1e-6)


def test_best_hinge_uses_a_grid_of_400_for_long_series() -> None:
    t = np.arange(1000) * 0.1
    got = _best_hinge(t, 5.0 * np.maximum(t - t[137], 0.0), 10, 1.0)
    assert got is not None
    grid = np.unique(np.linspace(10, 1000 - 10 - 1, 400).astype(np.int64))
    assert got[0] in grid and abs(got[0] - 137) <= 3
    # the shortest series with a place for a hinge: min_len on each side of one point
    assert _best_hinge(t[:21], 5.0 * np.maximum(t[:21] - t[10], 0.0), 10, 1.0) is not None
    assert _best_hinge(t[:20], 5.0 * np.maximum(t[:20] - t[10], 0.0), 10, 1.0) is None


def test_joint_hinges_recovers_the_changes_and_their_errors() -> None:
    t = T300
    z = 2.0 + 0.7 * t + 20.0 * np.maximum(t - 8.0, 0.0) - 35.0 * np.maximum(t - 21.0, 0.0) + 60.0 * (t >= 15.0)
    jumps = [(t >= 15.0).astype(np.float64)]
    changes, se, rss = _joint_hinges(t, z, [8.0, 21.0], 1.0, jumps)
    np.testing.assert_allclose(changes, [20.0, -35.0], atol=1e-9)
    assert rss == pytest.approx(0.0, abs=1e-15 * float(z @ z))
    a = np.column_stack([np.ones_like(t), t, np.maximum(t - 8.0, 0.0), np.maximum(t - 21.0, 0.0), jumps[0]])
    np.testing.assert_allclose(se, np.sqrt(np.diag(np.linalg.pinv(a.T @ a))[2:4]), rtol=1e-6)
    np.testing.assert_allclose(_joint_hinges(t, z, [8.0, 21.0], 3.0, jumps)[1], 3.0 * se, rtol=1e-12)


def test_line_rss_is_the_residual_of_a_line_and_the_jumps() -> None:
    t = T300
    noise = np.random.default_rng(9).normal(0, 1.5, t.size)
    z = 4.0 - 0.3 * t + noise
    want = float(np.polyfit(t, z, 1, full=True)[1][0])
    assert _line_rss(t, z, []) == pytest.approx(want, rel=1e-9)
    jump = (t >= 12.0).astype(np.float64)
    assert _line_rss(t, z + 50.0 * jump, [jump]) <= want
    # a line through a 50 us step half-way leaves 50^2 / 16 per window
    assert _line_rss(t, z + 50.0 * jump, []) > 0.9 * t.size * 50.0**2 / 16


def test_refine_moves_a_hinge_to_its_least_squares_place() -> None:
    z = 25.0 * np.maximum(T300 - T300[100], 0.0)
    assert _refine_hinges(T300, z, [90], 10, []) == [100]
    assert _refine_hinges(T300, z, [50], 10, [], passes=1) == [90]  # one pass reaches 40 windows
    assert _refine_hinges(T300, z, [50], 10, []) == [100]  # two passes
    assert _refine_hinges(T300, z, [50], 10, [], reach=10) == [70]
    # a hinge stays min_len windows from the ends and from its neighbours
    assert _refine_hinges(T300, 25.0 * np.maximum(T300 - T300[295], 0.0), [280], 10, []) == [289]
    assert _refine_hinges(T300, 25.0 * np.maximum(T300 - T300[3], 0.0), [20], 10, []) == [10]
    two = z - 40.0 * np.maximum(T300 - T300[200], 0.0)
    assert _refine_hinges(T300, two, [150, 180], 40, []) == [100, 200]


def test_fine_place_puts_a_hinge_between_window_centres() -> None:
    z = 25.0 * np.maximum(T300 - 12.34, 0.0)
    (got,) = _fine_place(T300, z, [123], [])
    # 81 places from the window before to the one after, 2.5 ms apart: 12.34 s is the 37th
    assert got == pytest.approx(12.34, abs=1e-9), got


def _loop_locate_step(dirs: list[Direction], lo: float, hi: float, context: float) -> tuple[float, float] | None:
    """:func:`locate_step` one packet at a time: the envelope LP on up to ``context`` s each side
    of the stretch (three packets a side at least), each stretch packet's cost on either side
    of the step from the excesses' box-kernel density, the split of least total cost (packets in
    time order, a direction's before the next one's at the same time)."""
    approx = (lo + hi) / 2.0
    used, sub = [], []
    for i, d in enumerate(dirs):
        pre = [j for j in range(len(d.x)) if lo - context <= d.x[j] < lo]
        post = [j for j in range(len(d.x)) if hi < d.x[j] <= hi + context]
        if len(pre) >= 3 and len(post) >= 3:
            keep = sorted(pre + post)
            sub.append(Direction(d.x[keep], d.y[keep], d.sign))
            used.append(i)
    if not sub:
        return None
    try:
        c, theta = envelope_lp(sub, Basis(steps=(approx,)))
    except AnalysisError:
        return None
    b, s = float(theta[0]), float(theta[1])
    pts = []
    for ci, i in enumerate(used):
        d, sd = dirs[i], sub[ci]
        ctx = np.array([sd.y[j] - (c[ci] + d.sign * (b * sd.x[j] + s * (1.0 if sd.x[j] >= approx else 0.0)))
                        for j in range(len(sd.x))])
        for j in range(len(d.x)):
            if lo <= d.x[j] <= hi:
                e_pre = d.y[j] - (c[ci] + d.sign * b * d.x[j])
                e_post = d.y[j] - (c[ci] + d.sign * b * d.x[j] + d.sign * s)
                pts.append((float(d.x[j]), ci, j, float(_loop_neg_log_density(ctx, np.array([e_pre]))[0]),
                            float(_loop_neg_log_density(ctx, np.array([e_post]))[0])))
    if not pts:
        return approx, s
    pts.sort(key=lambda p: (p[0], p[1], p[2]))
    run_pre, run_post = [0.0], [0.0]
    for p in pts:
        run_pre.append(run_pre[-1] + p[3])
        run_post.append(run_post[-1] + p[4])
    cost = [run_pre[k] + (run_post[-1] - run_post[k]) for k in range(len(pts) + 1)]
    j = int(np.argmin(cost))
    left = pts[j - 1][0] if j > 0 else lo
    right = pts[j][0] if j < len(pts) else hi
    return (left + right) / 2.0, s


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**20), step_us=st.sampled_from([0.0, 15.0, 60.0, 400.0]), a=st.integers(20, 60),
       width=st.integers(0, 12), k=st.integers(2, 30))
def test_locate_step_is_the_loop_over_splits(seed: int, step_us: float, a: int, width: int, k: int) -> None:
    """Stretch edges and context ends exactly on packets (both directions on one 2 ms grid: ties
    in time), integer excesses (ties in the density counts), steps from none to far above the
    floor's spread."""
    rng = np.random.default_rng(seed)
    x = np.round(np.arange(100) * 0.002, 6)
    at = float(x[a + width // 2]) + 0.0007
    dirs = []
    for sign in (1.0, -1.0):
        keep = np.sort(rng.choice(100, 80, replace=False))
        xs = x[keep]
        dirs.append(Direction(xs, 50.0 + sign * (4.0 * xs + step_us * (xs >= at)) + np.rint(rng.exponential(8.0, xs.size)),
                              sign))
    lo, hi = float(x[a]), float(x[a + width])
    context = float(x[a] - x[a - min(k, a)])
    got, want = locate_step(dirs, lo, hi, context), _loop_locate_step(dirs, lo, hi, context)
    if want is None:
        assert got is None
    else:
        assert got is not None
        assert got[0] == pytest.approx(want[0], abs=1e-12) and got[1] == pytest.approx(want[1], rel=1e-9, abs=1e-9)


def test_locate_step_needs_three_packets_on_each_side_exactly() -> None:
    x = np.round(np.arange(20) * 0.01, 6)
    y = 10.0 + 300.0 * (x >= 0.1) + np.r_[0.0, 2.0, 1.0].repeat(7)[:20]
    d = Direction(x, y, 1.0)
    # the stretch [0.06, 0.12]: before it 0.03, 0.04, 0.05 are the context's three (0.03 = lo - context)
    assert locate_step([d], 0.06, 0.12, 0.03) is not None
    assert _loop_locate_step([d], 0.06, 0.12, 0.03) is not None
    assert locate_step([d], 0.06, 0.12, 0.029) is None  # two before it
    # before [0.05, 0.16]: 0.03 and 0.04 only, as 0.05 - 0.03 is just over 0.02 in floating point
    assert locate_step([d], 0.05, 0.16, 0.03) is None
    assert locate_step([d], 0.05, 0.16, 0.031) is not None


def test_joint_hinges_with_a_hinge_after_every_point_has_no_error() -> None:
    changes, se, rss = _joint_hinges(T300, 0.7 * T300, [float(T300[-1]) + 1.0], 1.0, [])
    assert se.tolist() == [np.inf]  # its column is all zero: singular, no standard error


def _hinge_rss(t: F64, z: F64, idx: list[int]) -> float:
    a = np.column_stack([np.ones_like(t), t, *[np.maximum(t - t[j], 0.0) for j in idx]])
    sol, *_ = np.linalg.lstsq(a, z, rcond=None)
    return float(np.sum((z - a @ sol) ** 2))


def test_refine_keeps_min_len_from_each_neighbour() -> None:
    """Two drift changes 10 windows apart, refined with min_len 25: each ends at the place of
    least squares among those min_len from its neighbour (and from the ends) and within reach."""
    z = 25.0 * np.maximum(T300 - T300[100], 0.0) - 40.0 * np.maximum(T300 - T300[110], 0.0)
    assert _refine_hinges(T300, z, [60, 110], 5, []) == [100, 110]  # free: where they are
    for start in ([100, 140], [60, 110], [90, 120]):
        got = _refine_hinges(T300, z, start, 25, [])
        assert got[1] - got[0] == 25, got  # held apart
        for k in range(2):
            lo = got[k - 1] + 25 if k else 25
            hi = got[k + 1] - 25 if k == 0 else T300.size - 25 - 1
            places = range(max(lo, got[k] - 40), min(hi, got[k] + 40) + 1)
            rss = [_hinge_rss(T300, z, got[:k] + [j] + got[k + 1:]) for j in places]
            assert list(places)[int(np.argmin(rss))] == got[k], (start, got, k)


def test_refine_takes_the_earliest_of_equal_places() -> None:
    assert _refine_hinges(T300, np.zeros(T300.size), [100], 10, [], passes=1) == [60]


# --- the edges the first mutation run found unguarded ---------------------------------------------


def test_window_series_edge_cases_are_the_loop_and_warn_nothing() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NumPy warning reaches the user's terminal
        # a window of one packet where the other direction fills windows this one lacks: the
        # median count is over this direction's own windows (4), not over all (0)
        a = Direction(np.array([0.01, 0.02, 0.03, 0.04, 0.11, 0.12, 0.13, 0.14, 0.21, 0.22, 0.23, 0.24, 0.31]),
                      np.zeros(13), 1.0)
        b = Direction(np.round(np.arange(0.0, 1.0, 0.05) + 0.001, 6), np.zeros(20), -1.0)
        ra, rb = np.arange(13.0), np.arange(20.0)
        for steps in ((), (5.0,), (0.15,)):  # a known step after every packet, and one inside
            for dirs, res in (([a, b], [ra, rb]), ([b, a], [rb, ra]), ([a], [ra])):
                got, want = window_series(dirs, res, 0.1, steps), _loop_window_series(dirs, res, 0.1, steps)
                np.testing.assert_array_equal(got[0], want[0])
                np.testing.assert_array_equal(got[1], want[1])
        # exactly half the denser direction's windows pair: they are paired
        c = Direction(np.array([0.01, 0.02, 0.11, 0.12, 0.21, 0.22, 0.31, 0.32]), np.zeros(8), 1.0)
        d = Direction(np.array([0.015, 0.025, 0.115, 0.125]), np.zeros(4), -1.0)
        t, z = window_series([c, d], [np.arange(8.0), np.arange(4.0)], 0.1)
        assert t.size == 2 and z.tolist() == [(0.0 - 0.0) / 2.0, (2.0 - 2.0) / 2.0]


def test_side_fits_of_short_runs_warn_nothing() -> None:
    t = np.arange(6) * 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, _, ok = _side_fits(t, np.arange(6.0), 3)  # windows of one point: a zero determinant
    assert not ok.any()


def test_ten_windows_are_enough_and_nine_are_not() -> None:
    t = (np.arange(10) + 0.5) * W
    z = 50.0 * (np.arange(10) >= 5) + np.random.default_rng(11).normal(0, 0.1, 10)
    assert find_step_candidates(t, z, 4, 1.0, 5.0, W) == [(float(t[4]) - W, float(t[5]) + W)]
    assert find_step_candidates(t[1:], z[1:], 4, 1.0, 5.0, W) == []


def test_a_quiet_line_has_no_step_even_at_a_tiny_smallest_size() -> None:
    # boundaries without k windows on a side have no jump (0), not one of 1 us
    assert find_step_candidates(CENTRES, _noisy(12, 0.001) + 0.3 * CENTRES, 10, 0.1, 5.0, W) == []


def _kink_margin(t: F64, z: F64, j: int, reach: int) -> float | None:
    """The RSS a hinge anywhere leaves less the RSS of two lines with a jump after window ``j``
    (``reach`` windows each side), from explicit designs; None under 8 windows."""
    lo, hi = max(0, j + 1 - reach), min(len(t), j + 1 + reach)
    tt, zz = t[lo:hi] - t[lo:hi].mean(), z[lo:hi]
    if len(tt) < 8:
        return None
    b = (tt[j - lo] + tt[j + 1 - lo]) / 2.0

    def rss(*cols: F64) -> float:
        a = np.column_stack([np.ones(len(tt)), tt, *cols])
        return float(np.sum((zz - a @ np.linalg.lstsq(a, zz, rcond=None)[0]) ** 2))

    jump = rss(np.where(tt > b, tt - b, 0.0), np.where(tt > b, 1.0, 0.0))
    return min(rss(np.where(tt > h, tt - h, 0.0)) for h in tt[1:-1]) - jump


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**20), n=st.integers(12, 60), reach=st.integers(4, 30), size=st.floats(0.0, 5.0))
def test_jump_not_kink_is_the_rss_margin_against_n_sigma_noise(seed: int, n: int, reach: int, size: float) -> None:
    """The test is ``margin >= (n_sigma sigma)^2``: just under and just over the noise that makes
    it an equality, the answer flips."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.05, 0.15, n))
    j = int(rng.integers(2, n - 3))
    z = rng.normal(0, 1.0, n) + size * (np.arange(n) > j) + 0.5 * size * np.maximum(t - t[j // 2], 0.0)
    margin = _kink_margin(t, z, j, reach)
    if margin is None:
        assert _jump_not_kink(t, z, j, reach, 1.0, 5.0)
        return
    if margin <= 1e-9:
        assert not _jump_not_kink(t, z, j, reach, 1e-6, 5.0)
        return
    edge = float(np.sqrt(margin)) / 5.0
    assert _jump_not_kink(t, z, j, reach, edge * (1 - 1e-6), 5.0)
    assert not _jump_not_kink(t, z, j, reach, edge * (1 + 1e-6), 5.0)


@pytest.mark.parametrize("noise", [0.3, 3.0])
def test_a_drift_change_is_kept_exactly_when_it_is_n_sigma(noise: float) -> None:
    """One hinge, its significance measured with the window minima's noise as find_hinges
    estimates it (robust sigma of the differences over sqrt 2): kept for n_sigma just under
    that, dropped just over."""
    z = _hinged(13, ((15.0, 1.5),), noise)
    sigma = _robust_sigma(np.diff(z)) / np.sqrt(2.0)
    best = _best_hinge(T300, z, 10, sigma)
    assert best is not None
    ratio = abs(best[1]) / best[2]
    assert len(find_hinges(T300, z, 10, 0.1, ratio * 0.98)) == 1
    assert find_hinges(T300, z, 10, 0.1, ratio * 1.02) == []


def test_the_step_goes_before_or_after_the_stretchs_packets() -> None:
    x = np.round(np.arange(20) * 0.01, 6)
    d = Direction(x, 10.0 + 300.0 * (x >= 0.1) + np.r_[0.0, 2.0, 1.0].repeat(7)[:20], 1.0)
    one = locate_step([d], 0.095, 0.105, 0.03)  # one packet (0.1 s) in the stretch, after the step
    assert one is not None and one == _loop_locate_step([d], 0.095, 0.105, 0.03)
    assert one[0] == pytest.approx((0.095 + 0.1) / 2.0)
    first = locate_step([d], 0.085, 0.115, 0.03)  # 0.09 before the step, 0.10 and 0.11 after it
    assert first is not None and first[0] == pytest.approx((0.09 + 0.1) / 2.0)


def test_window_series_drops_by_each_directions_own_median_count() -> None:
    """``b``: 12 windows of 10 packets and 9 of one (dropped: under half its median of 10);
    ``a``: 9 of b's full windows, 4 packets each but one with 1.  a's median is over its own
    windows (4: its 1-packet window dropped), not over all 21 (0: kept); the pair then has 8
    windows, and the windows both dropped (inf less inf) warn nothing."""
    xb = np.concatenate([np.repeat(np.arange(12) * 0.1, 10) + np.tile(np.arange(10) * 0.005, 12) + 0.001,
                         np.arange(12, 21) * 0.1 + 0.05])
    counts_a = [4, 4, 4, 4, 4, 1, 4, 4, 4]
    xa = np.concatenate([k * 0.1 + 0.002 + np.arange(c) * 0.01 for k, c in enumerate(counts_a)])
    a, b = Direction(np.round(xa, 6), np.zeros(xa.size), 1.0), Direction(np.round(xb, 6), np.zeros(xb.size), -1.0)
    res = [np.arange(xa.size, dtype=np.float64), np.arange(xb.size, dtype=np.float64)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t, z = window_series([a, b], res, 0.1)
    want = _loop_window_series([a, b], res, 0.1, ())
    np.testing.assert_array_equal(t, want[0])
    np.testing.assert_array_equal(z, want[1])
    assert t.size == 8


def test_a_jump_without_k_windows_on_a_side_is_not_a_candidate() -> None:
    # a 50 us jump after the second window: its boundary has 2 windows on the left, under the 4
    # a line fit needs, so it is no candidate (the fit says it cannot place steps that near an end)
    z = _noisy(14, 0.01) + 50.0 * (np.arange(200) >= 2)
    assert find_step_candidates(CENTRES, z, 10, 0.5, 5.0, W) == []
