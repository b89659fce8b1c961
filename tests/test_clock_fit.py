"""fit_clock against simulated pairs with known truth (hiltime.clock.synth)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.clock import ClockFit, ClockSegment, ClockStep, fit_clock
from hiltime.clock.synth import TruePair, make_pair
from hiltime.errors import AnalysisError, ParameterError

TARGET_PPM = 0.05


def fit(p: TruePair, **kw: object) -> ClockFit:
    return fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref,
                     round_index=p.round_index, **kw)  # type: ignore[arg-type]


def offset_error_ns(f: ClockFit, p: TruePair) -> np.ndarray:
    """Fitted minus true offset at every packet time, except within a round of a true step
    (a step is only placed between packets)."""
    t = np.concatenate([p.fwd_send_ref, p.rev_recv_ref])
    for t_step, *_ in p.steps:
        t = t[np.abs(t - t_step) > 5_000_000]
    return np.asarray(f.offset_at(t)) - p.offset_at(t)


# -- drift and offset -------------------------------------------------------------------------

@pytest.mark.parametrize("drift", [-200.0, -20.0, 0.0, 20.0, 200.0, 600.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_drift_and_offset_recovered(drift: float, seed: int) -> None:
    p = make_pair(12_000, drift_ppm=drift, seed=seed)
    f = fit(p)
    assert abs(f.drift_ppm - drift) <= TARGET_PPM
    # The offset follows the truth over the whole capture to a couple of µs.
    assert np.abs(offset_error_ns(f, p)).max() < 3_000
    assert f.steps == [] and len(f.segments) == 1
    assert f.method == "lp+wmin (both directions)" and f.directions == "both"
    assert f.t0_ref_ns == min(int(p.fwd_send_ref.min()), int(p.rev_recv_ref.min()))


@settings(max_examples=12, deadline=None, derandomize=True)
@given(drift=st.floats(-800.0, 800.0), seed=st.integers(0, 10_000),
       offset=st.integers(-10**12, 10**12))
def test_drift_property(drift: float, seed: int, offset: int) -> None:
    p = make_pair(12_000, drift_ppm=drift, seed=seed, offset_ns=offset)
    f = fit(p)
    assert abs(f.drift_ppm - drift) <= TARGET_PPM
    assert abs(f.offset_ns - p.offset_at(f.t0_ref_ns)) < 3_000


def test_controller_clock_near_zero_epoch() -> None:
    # A controller that never set its clock (counts from boot): offsets of -1.8e18 ns.
    p = make_pair(12_000, drift_ppm=-80.0, seed=2, offset_ns=-1_796_000_000_000_000_000 + 12_345)
    f = fit(p)
    assert abs(f.drift_ppm + 80.0) <= TARGET_PPM
    assert abs(f.offset_ns - p.offset_at(f.t0_ref_ns)) < 3_000


def test_one_way_delays_match_truth() -> None:
    p = make_pair(12_000, drift_ppm=300.0, seed=3)
    f = fit(p)
    # Truncation to µs (both ends) plus the offset error: a few µs at most.
    assert np.abs(f.fwd_delay_ns - p.fwd_delay_ns).max() < 3_000
    assert np.abs(f.rev_delay_ns - p.rev_delay_ns).max() < 3_000
    assert np.abs(np.median(f.fwd_delay_ns) - np.median(p.fwd_delay_ns)) < 1_500
    assert f.residual_ns["fwd"].min() == 0 and f.residual_ns["rev"].min() == 0


def test_unsorted_input_is_the_same_fit() -> None:
    p = make_pair(12_000, drift_ppm=33.0, seed=7)
    perm = np.random.default_rng(0).permutation(len(p.fwd_send_ref))
    f = fit_clock(p.fwd_send_ref[perm], p.fwd_recv_local[perm], p.rev_send_local, p.rev_recv_ref)
    g = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
    assert f.drift_ppm == pytest.approx(g.drift_ppm, abs=1e-9)
    np.testing.assert_array_equal(f.fwd_delay_ns, g.fwd_delay_ns[perm])


def test_ols_is_worse_with_a_delivery_tail() -> None:
    errs, ols = [], []
    for seed in range(6):
        p = make_pair(12_000, drift_ppm=20.0, seed=seed, spike_prob=0.05)
        f = fit(p)
        errs.append(f.drift_ppm - p.mean_drift_ppm)
        ols.append(f.drift_ppm_ols - p.mean_drift_ppm)
    rms, rms_ols = np.sqrt(np.mean(np.square(errs))), np.sqrt(np.mean(np.square(ols)))
    assert max(abs(e) for e in errs) <= TARGET_PPM
    assert rms_ols > 5 * rms


def test_refinement_beats_the_plain_lp() -> None:
    # The reason "lp+wmin" is the default: over seeds it is clearly closer than the hull LP.
    e_lp, e_w = [], []
    for seed in range(6):
        p = make_pair(12_000, drift_ppm=-20.0, seed=seed)
        e_lp.append(fit(p, method="lp").drift_ppm + 20.0)
        e_w.append(fit(p).drift_ppm + 20.0)
    assert np.sqrt(np.mean(np.square(e_w))) < 0.6 * np.sqrt(np.mean(np.square(e_lp)))


@pytest.mark.parametrize("noise", [
    {"delay_kind": "gamma", "delay_shape": 2.0},
    {"delay_kind": "gamma", "delay_shape": 4.0},
    {"delay_kind": "lognormal", "delay_shape": 1.0},
    {"loss_prob": 0.2, "gap_rounds": 1000},
])
def test_other_delay_distributions_no_false_steps(noise: dict[str, object]) -> None:
    for seed in range(3):
        p = make_pair(12_000, drift_ppm=-150.0, seed=seed, **noise)  # type: ignore[arg-type]
        f = fit(p)
        assert abs(f.drift_ppm + 150.0) <= TARGET_PPM
        assert f.steps == [] and len(f.segments) == 1


# -- steps ------------------------------------------------------------------------------------

@pytest.mark.parametrize("steps", [
    ((4000, 1_000_000),),
    ((3000, -250_000), (9000, 80_000)),
    ((2000, 1_000_000_000), (8000, -2_500_000_000)),
    ((300, 200_000),),
    ((11_800, -200_000),),
])
@pytest.mark.parametrize("seed", [0, 1])
def test_steps_found_at_the_right_round(steps: tuple[tuple[int, int], ...], seed: int) -> None:
    p = make_pair(12_000, drift_ppm=-40.0, seed=seed, steps=steps)
    f = fit(p)
    assert len(f.steps) == len(p.steps)
    for got, (t_ref, size, _, rnd) in zip(f.steps, p.steps, strict=True):
        assert isinstance(got, ClockStep)
        assert abs(got.index - rnd) <= 1
        assert abs(got.size_ns - size) <= max(3_000, abs(size) // 1000)
        assert abs(got.ref_time_ns - t_ref) < 5_000_000
    assert abs(f.drift_ppm + 40.0) <= TARGET_PPM
    assert np.abs(offset_error_ns(f, p)).max() < 5_000
    # Without the step model the same data give a wrong drift.
    assert abs(fit(p, steps="none").drift_ppm + 40.0) > TARGET_PPM


@settings(max_examples=10, deadline=None, derandomize=True)
# Steps well above the delay spread (~40 µs here) are placed within a round; around 100 µs a
# packet of the delivery tail can make a neighbouring round equally likely (see the report).
@given(rnd=st.integers(600, 11_400), size_us=st.integers(250, 100_000),
       negative=st.booleans(), seed=st.integers(0, 10_000), drift=st.floats(-300.0, 300.0))
def test_step_property(rnd: int, size_us: int, negative: bool, seed: int, drift: float) -> None:
    size = -size_us * 1000 if negative else size_us * 1000
    p = make_pair(12_000, drift_ppm=drift, seed=seed, steps=((rnd, size),))
    f = fit(p)
    assert len(f.steps) == 1
    assert abs(f.steps[0].index - p.steps[0][3]) <= 1
    assert abs(f.steps[0].size_ns - size) <= max(3_000, abs(size) // 1000)
    assert abs(f.drift_ppm - drift) <= TARGET_PPM


def test_step_index_without_round_index_is_array_position() -> None:
    p = make_pair(12_000, drift_ppm=10.0, seed=4, steps=((5000, 500_000),))
    f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
    assert abs(f.steps[0].index - p.steps[0][2]) <= 1


# -- drift changes ----------------------------------------------------------------------------

def test_drift_change_is_a_new_segment() -> None:
    p = make_pair(12_000, drift_ppm=20.0, seed=0, drift_changes=((6000, -10.0),))
    f = fit(p)
    assert f.steps == []
    assert len(f.segments) == 2
    a, b = f.segments
    assert isinstance(a, ClockSegment)
    assert a.drift_ppm == pytest.approx(20.0, abs=0.1)
    assert b.drift_ppm == pytest.approx(-10.0, abs=0.1)
    assert abs(b.ref_start_ns - p.drift_ppm[1][0]) < 1_000_000_000
    assert a.ref_end_ns == b.ref_start_ns and a.ref_start_ns == f.t0_ref_ns
    assert abs(f.drift_ppm - p.mean_drift_ppm) <= TARGET_PPM
    assert np.abs(offset_error_ns(f, p)).max() < 5_000
    assert len(fit(p, segments="none").segments) == 1


def test_two_drift_changes_and_a_step() -> None:
    p = make_pair(24_000, drift_ppm=-5.0, seed=4, steps=((4000, 700_000),),
                  drift_changes=((8000, 5.0), (16_000, -3.0)))
    f = fit(p)
    assert [abs(s.index - p.steps[0][3]) <= 1 for s in f.steps] == [True]
    drifts = [s.drift_ppm for s in f.segments]
    # Split at the step (same drift on both sides) and at the two changes.
    assert len(drifts) == 4
    np.testing.assert_allclose(drifts, [-5.0, -5.0, 5.0, -3.0], atol=0.15)


# -- one direction ----------------------------------------------------------------------------

@pytest.mark.parametrize("direction", ["fwd", "rev"])
def test_one_direction_only(direction: str) -> None:
    p = make_pair(12_000, drift_ppm=50.0, seed=1, directions=direction,  # type: ignore[arg-type]
                  steps=((5000, 300_000),))
    kw = {"round_index": p.round_index} if direction == "fwd" else {}
    f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref, **kw)
    assert f.directions == direction
    assert f.method.endswith("(forward only)" if direction == "fwd" else "(reverse only)")
    assert abs(f.drift_ppm - 50.0) <= 0.1
    assert len(f.steps) == 1 and abs(f.steps[0].size_ns - 300_000) < 5_000
    # With one direction the offset is off by that direction's minimum delay (150 µs)...
    err = f.offset_ns - p.offset_at(f.t0_ref_ns)
    assert abs(abs(err) - 150_000) < 10_000
    assert (err > 0) == (direction == "fwd")
    # ... unless it is given.
    g = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref,
                  min_delay_ns=150_000, **kw)
    assert abs(g.offset_ns - p.offset_at(g.t0_ref_ns)) < 10_000


def test_a_couple_of_reverse_packets_still_count() -> None:
    p = make_pair(4000, drift_ppm=5.0, seed=2)
    f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local[:2], p.rev_recv_ref[:2])
    assert f.directions == "both" and len(f.rev_delay_ns) == 2
    # Two reverse packets pin the reverse floor: the offset is no longer off by the 150 µs.
    assert abs(f.offset_ns - p.offset_at(f.t0_ref_ns)) < 30_000
    assert abs(f.drift_ppm - 5.0) < 0.5


# -- conversions ------------------------------------------------------------------------------

def test_clock_conversions_and_interval_correction() -> None:
    p = make_pair(12_000, drift_ppm=600.0, seed=5, steps=((6000, 2_000_000),))
    f = fit(p)
    ref = np.concatenate([p.fwd_send_ref, p.rev_recv_ref])
    loc = np.asarray(f.to_local(ref))
    assert np.abs(np.asarray(f.to_ref(loc)) - ref).max() <= 1
    assert isinstance(f.to_local(int(ref[0])), int)
    # Controller-clock intervals (Δt_B-like, 5 ms) back in reference time.
    a = p.fwd_send_ref[100:-100:50]
    b = a + 5_000_000
    # (never add an epoch to a float: float64 holds 1.8e18 ns only to 256 ns)
    la = a + np.round(p.offset_at(a)).astype(np.int64)
    lb = b + np.round(p.offset_at(b)).astype(np.int64)
    dt = np.asarray(f.correct_interval(la, lb))
    across = (a < p.steps[0][0]) & (b >= p.steps[0][0])
    assert np.abs(dt[~across] - 5_000_000).max() <= 2
    # At +600 ppm the raw local interval is 3 µs too long; the drift-only scaling agrees.
    assert np.abs(np.asarray(f.duration_to_ref(lb - la)) - 5_000_000)[~across].max() <= 2
    assert np.abs((lb - la)[~across] - 5_003_000).max() <= 2
    # A long interval across the step: the step is removed, not counted as time.
    i = int(np.searchsorted(p.fwd_send_ref, p.steps[0][0]))
    ta, tb = int(p.fwd_send_ref[i - 1000]), int(p.fwd_send_ref[i + 1000])
    l_a = ta + round(float(p.offset_at(ta)))
    l_b = tb + round(float(p.offset_at(tb)))
    assert abs(f.correct_interval(l_a, l_b) - (tb - ta)) < 3_000


_P600 = make_pair(12_000, drift_ppm=600.0, seed=8, steps=((4000, -3_000_000),),
                  drift_changes=((8000, 550.0),))
_F600 = fit(_P600)


@settings(max_examples=200, deadline=None)
@given(t=st.integers(_P600.epoch_ns - 10**12, _P600.epoch_ns + 10**12))
def test_to_local_to_ref_round_trip(t: int) -> None:
    assert len(_F600.segments) == 3
    loc = _F600.to_local(t)
    back = _F600.to_ref(loc)
    # A local time inside the backward step (3 ms) occurs twice: to_ref picks the later one.
    step_t = _F600.steps[0].ref_time_ns
    if 0 <= t - step_t + 3_000_000 < 3_000_000 * 1.01:
        assert back - t in range(2_990_000, 3_010_000) or abs(back - t) <= 1
    else:
        assert abs(back - t) <= 1


def test_to_ref_inside_a_backward_step_takes_the_later_time() -> None:
    step = _F600.steps[0]
    assert abs(step.size_ns + 3_000_000) < 3_000
    t = step.ref_time_ns - 1_000_000  # its local reading recurs ~3 ms later, after the step
    back = _F600.to_ref(_F600.to_local(t))
    assert abs(back - (t - step.size_ns)) < 5_000
    # Segment edges: contiguous, starting at t0, drift 600 then 550.
    segs = _F600.segments
    assert segs[0].ref_start_ns == _F600.t0_ref_ns
    assert all(a.ref_end_ns == b.ref_start_ns for a, b in zip(segs[:-1], segs[1:], strict=True))
    np.testing.assert_allclose([x.drift_ppm for x in segs], [600.0, 600.0, 550.0], atol=0.1)


def test_result_edges() -> None:
    p = make_pair(12_000, drift_ppm=-20.0, seed=6, steps=((5000, 400_000),))
    f = fit(p)
    s = f.summary()
    json.dumps(s)
    assert s["drift_ppm"] == f.drift_ppm and s["n_fwd"] == len(p.fwd_send_ref)
    assert s["steps"][0]["size_s"] == pytest.approx(4e-4, abs=5e-6)
    assert 1.4e-4 < s["fwd_delay"]["min_s"] < 1.6e-4
    df = f.to_pandas()
    assert len(df) == len(p.fwd_send_ref) + len(p.rev_send_local)
    assert set(df["direction"]) == {"fwd", "rev"} and str(df["delay_ns"].dtype) == "int64"
    seg = f.segments_frame()
    assert list(seg.columns) == ["ref_start_ns", "ref_end_ns", "offset_start_ns", "drift_ppm"]
    assert len(seg) == 2 and seg["ref_end_ns"].iloc[-1] == max(p.fwd_send_ref.max(),
                                                               p.rev_recv_ref.max())


def test_one_hour_is_fast() -> None:
    import time
    p = make_pair(720_000, drift_ppm=37.0, seed=1, steps=((300_000, 500_000),))
    fit_clock(*[np.arange(10) * 5_000_000] * 2, [], [])  # JIT warm-up
    t = time.process_time()
    f = fit(p)
    cpu = time.process_time() - t
    assert abs(f.drift_ppm - 37.0) < 0.01
    assert [abs(s.index - 300_001) <= 1 for s in f.steps] == [True]
    assert cpu < 4.0  # well under 2 s on an idle core; generous for a shared CI machine


# -- bad input --------------------------------------------------------------------------------

def test_too_few_points() -> None:
    with pytest.raises(AnalysisError, match=r"too few matched packets \(forward 1, reverse 1\)"):
        fit_clock([1], [5], [3], [4])
    with pytest.raises(AnalysisError, match="too few"):
        fit_clock([10, 20], [15, 26], [], [])
    with pytest.raises(AnalysisError, match="too few"):
        fit_clock([], [], [], [])
    # Three packets at one time cannot give a drift.
    with pytest.raises(AnalysisError):
        fit_clock([10, 10], [15, 16], [12], [10])


def test_bad_arrays() -> None:
    t = np.arange(100, dtype=np.int64) * 5_000_000
    with pytest.raises(AnalysisError, match="fwd_send_ref has 100 values but fwd_recv_local has 99"):
        fit_clock(t, t[:-1], [], [])
    with pytest.raises(AnalysisError, match="position 3: not a finite time"):
        bad = t.astype(float)
        bad[3] = np.nan
        fit_clock(bad, t, [], [])
    with pytest.raises(AnalysisError, match="1-d array"):
        fit_clock(t.reshape(10, 10), t.reshape(10, 10), [], [])
    with pytest.raises(AnalysisError, match="same reference time"):
        fit_clock(np.zeros(10, np.int64), t[:10], [], [])
    with pytest.raises(AnalysisError, match="round_index has 3 values"):
        fit_clock(t, t, [], [], round_index=[1, 2, 3])
    with pytest.raises(AnalysisError, match="integer nanoseconds"):
        fit_clock(np.array(["a", "b", "c"]), t[:3], [], [])


def test_bad_options() -> None:
    t = np.arange(100, dtype=np.int64) * 5_000_000
    with pytest.raises(ParameterError, match="method"):
        fit_clock(t, t, [], [], method="hull")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="steps"):
        fit_clock(t, t, [], [], steps="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError):  # every hiltime error is also the builtin it means
        fit_clock(t, t, [], [], segments="maybe")  # type: ignore[arg-type]


def test_minimal_fit_three_points() -> None:
    t = np.array([0, 5_000_000, 10_000_000], dtype=np.int64) + 10**18
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = fit_clock(t, t + 1000 + np.array([0, 50, 100]), [], [])
    assert f.drift_ppm == pytest.approx(10.0, abs=1e-6)
    assert f.method == "lp (forward only)"


@pytest.mark.parametrize("directions", ["rev", "fwd", "both"])
def test_the_fit_does_not_depend_on_the_local_clocks_epoch(directions: str) -> None:
    """The same pair with the controller's clock read from another epoch (1.7e18 ns earlier: a
    boot-time clock against a Unix-time plant): the offset moves by exactly that, the drift is the
    same (no float ever holds an epoch; the rough trend takes each direction's proxy with its sign)."""
    k = -1_700_000_000_000_000_000
    p = make_pair(2000, drift_ppm=30.0, seed=3, directions=directions)  # type: ignore[arg-type]
    a = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
    b = fit_clock(p.fwd_send_ref, p.fwd_recv_local + k, p.rev_send_local + k, p.rev_recv_ref)
    assert b.offset_ns - k == a.offset_ns and b.drift_ppm == pytest.approx(a.drift_ppm, rel=1e-12, abs=0)


_T = np.arange(100, dtype=np.int64) * 5_000_000
_NAN = _T.astype(float)
_NAN[3] = np.nan


@pytest.mark.parametrize(("args", "kw", "error", "message"), [
    ((_T, _T[:-1], [], []), {}, AnalysisError, "fwd_send_ref has 100 values but fwd_recv_local has 99"),
    ((_T, _T, _T, _T[:-1]), {}, AnalysisError, "rev_send_local has 100 values but rev_recv_ref has 99"),
    ((_NAN, _T, [], []), {}, AnalysisError, "fwd_send_ref: position 3: not a finite time"),
    ((_T, _NAN, [], []), {}, AnalysisError, "fwd_recv_local: position 3: not a finite time"),
    ((_T, _T, _T, _NAN), {}, AnalysisError, "rev_recv_ref: position 3: not a finite time"),
    ((_T, _T, [], []), {"round_index": _NAN}, AnalysisError, "round_index: position 3: not a finite time"),
    ((_T, _T, np.array([[1]]), []), {}, AnalysisError, "rev_send_local: expected a 1-d array, got shape (1, 1)"),
    ((np.array(["a", "b", "c"]), _T[:3], [], []), {}, AnalysisError,
     "fwd_send_ref: expected integer nanoseconds, got <U1"),
    ((np.zeros(10, np.int64), _T[:10], [], []), {}, AnalysisError,
     "all packets have the same reference time; no span to fit"),
    ((_T, _T, [], []), {"round_index": [1, 2, 3]}, AnalysisError,
     "round_index has 3 values but the forward direction has 100"),
    (([1], [2], [3], [4]), {}, AnalysisError, "too few matched packets (forward 1, reverse 1); need at least 3"),
    # each direction at one plant time (a span between them, but no slope): every drift fits alike
    (([10**9] * 2, [10**9 + 5_000, 10**9 + 6_000], [10**9 + 1_000], [10**9 + 2 * 10**8]), {}, AnalysisError,
     "the forward packets are all at one reference time and so are the reverse ones; the drift is undetermined"),
    # two replies sent at one controller time, 100 us apart at the plant: a clock that stood still
    (([1_000_000], [1_500_000], [2_000_000] * 2, [3_100_000, 3_200_000]), {}, AnalysisError,
     "the packets put the controller clock's drift at -1000000 ppm (a clock that stands still or runs "
     "backwards): too few packets, or not one clock"),
    ((_T, _T, [], []), {"method": "hull"}, ParameterError, "method must be 'auto', 'lp' or 'lp+wmin', not 'hull'"),
    ((_T, _T, [], []), {"steps": "yes"}, ParameterError, "steps must be 'auto' or 'none', not 'yes'"),
    ((_T, _T, [], []), {"segments": "maybe"}, ParameterError, "segments must be 'auto' or 'none', not 'maybe'"),
])
def test_bad_input_is_named_exactly(args: tuple, kw: dict, error: type, message: str) -> None:
    """Each refusal names the array (or option), the position and what is wrong, in one line."""
    with pytest.raises(error) as exc:
        fit_clock(*args, **kw)
    assert str(exc.value) == "clock fit: " + message


def test_times_as_floats_or_empty_objects_are_read_as_ns() -> None:
    """Float nanoseconds are rounded to the nearest ns (1.6 -> 2), not cut; an empty direction of any
    dtype is no packets."""
    p = make_pair(600, drift_ppm=25.0, seed=2)
    x, y = p.fwd_send_ref - p.fwd_send_ref[0], p.fwd_recv_local - p.fwd_send_ref[0]  # exact as floats
    a = fit_clock(x, y + 1, [], [])
    b = fit_clock(x.astype(float), y.astype(float) + 0.6, np.array([], dtype=object), np.array([], dtype=object))
    assert b.offset_ns == a.offset_ns and b.drift_ppm == pytest.approx(a.drift_ppm, rel=1e-12, abs=0)
    assert b.fwd_delay_ns.tolist() == a.fwd_delay_ns.tolist()
    assert (b.fwd_delay_ns.dtype, b.rev_delay_ns.dtype) == (np.int64, np.int64)  # int64 ns inside, whatever came in



def test_window_minima_that_the_machine_held_back_do_not_bend_the_line() -> None:
    """A real rig run under ~100 ms stalls (MAVLink over UDP, 4 s, the controller clock emulated
    at +150 ppm exactly): stretches of packets the machine held back raised some 50-packet
    windows' lowest tenth, and the window-minima refinement bent the line to 147.61 ppm, where
    some packets would have arrived before they were sent (round-trip floor -6.6 us); the
    envelope LP alone has 150.04.  The refinement is kept only where its line leaves the floor."""
    data = np.load(Path(__file__).parent / "data" / "clock-pair-under-stalls.npz")
    fit = fit_clock(data["fwd_send_ref"], data["fwd_recv_local"], data["rev_send_local"], data["rev_recv_ref"])
    assert abs(fit.drift_ppm - 150.0) < 0.1, (fit.drift_ppm, fit.method)
    assert fit.method == "lp (both directions)"
    # asked for, the refinement is tried and still refused by the floor it would leave
    forced = fit_clock(data["fwd_send_ref"], data["fwd_recv_local"], data["rev_send_local"], data["rev_recv_ref"],
                       method="lp+wmin")
    assert forced.method == "lp (both directions)" and forced.drift_ppm == fit.drift_ppm


def test_rig_pair_on_a_busy_core_keeps_the_envelope() -> None:
    """The packets of a 4 s MAVLink rig run (1000 each way, declared drift 150 ppm; the true
    delays' floors lean -0.00 and -0.18 ppm) made with one core busy: their floors are dense
    (7 and 9 % of the packets within 1 us of the envelope), the LP has 149.97, and the window minima,
    moved by the load, bent the line to 149.04 with a round-trip floor still above -2 us.  The
    default keeps the LP; the refinement stays available when asked for."""
    data = np.load(Path(__file__).parent / "data" / "clock-pair-busy-core.npz")
    args = (data["fwd_send_ref"], data["fwd_recv_local"], data["rev_send_local"], data["rev_recv_ref"])
    fit = fit_clock(*args)
    assert fit.method == "lp (both directions)" and abs(fit.drift_ppm - 150.0) < 0.1, (fit.drift_ppm, fit.method)
    forced = fit_clock(*args, method="lp+wmin")
    assert forced.method == "lp+wmin (both directions)" and abs(forced.drift_ppm - 150.0) > 0.5


@pytest.mark.parametrize("seed", range(3))
def test_dense_floor_is_fitted_by_the_envelope(seed: int) -> None:
    """5 % of each direction's packets delivered in exactly the minimum time (a floor like a rig's,
    the rest lognormal), then a load that holds back the others more and more over the second
    half (up to 30 us): the default is the LP, as close as the µs stamps allow; the window
    minima's is several times further off (a hand check: 0.005-0.05 ppm against under 0.002)."""
    p = make_pair(12_000, drift_ppm=150.0, seed=seed)
    rng = np.random.default_rng(seed)
    at_f, at_r = rng.random(len(p.fwd_send_ref)) < 0.05, rng.random(len(p.rev_send_local)) < 0.05
    fr = p.fwd_recv_local - np.where(at_f, p.fwd_delay_ns - 150_000, 0)
    rr = p.rev_recv_ref - np.where(at_r, p.rev_delay_ns - 150_000, 0)
    for t, recv, at in ((p.fwd_send_ref, fr, at_f), (p.rev_recv_ref, rr, at_r)):
        late = np.clip((t - t[0]) / (t[-1] - t[0]) - 0.5, 0.0, None) * 60_000
        recv += np.where(at, 0, late).astype(np.int64)
    args = (p.fwd_send_ref, fr, p.rev_send_local, rr)
    fit = fit_clock(*args)
    err = abs(fit.drift_ppm - p.mean_drift_ppm)
    assert fit.method == "lp (both directions)" and err <= 0.002, (fit.drift_ppm, fit.method)
    assert abs(fit_clock(*args, method="lp+wmin").drift_ppm - p.mean_drift_ppm) > 2 * err


def test_datagrams_in_same_time_threes_fit_as_single_ones() -> None:
    """Every forward datagram followed by two more stamped in the same plant tick (20 and 40 us later
    at the controller): the zero gaps are not the packet spacing (a spacing of 0 would make every
    window empty); the drift and offset are those of the truth, as without the copies."""
    p = make_pair(12_000, drift_ppm=-40.0, seed=1)
    n = len(p.fwd_send_ref)
    f = fit_clock(np.repeat(p.fwd_send_ref, 3), np.repeat(p.fwd_recv_local, 3) + np.tile([0, 20_000, 40_000], n),
                  p.rev_send_local, p.rev_recv_ref)
    assert abs(f.drift_ppm + 40.0) <= TARGET_PPM and f.method == "lp+wmin (both directions)"
    assert abs(f.offset_ns - p.offset_at(f.t0_ref_ns)) < 3_000 and f.steps == [] and len(f.segments) == 1


def test_spacing_is_the_smallest_median_gap_of_a_directions_start() -> None:
    """``_spacing`` by its docstring, computed by hand: a direction of two packets counts; gaps of 0
    (packets at one time) do not; only the first 20 001 packets (20 000 gaps) are looked at."""
    from hiltime.clock.envelope import Direction
    from hiltime.clock.fit import _spacing

    def d(x: list[float] | np.ndarray) -> Direction:
        x = np.asarray(x, dtype=np.float64)
        return Direction(x, np.zeros_like(x), 1.0)

    assert _spacing([d([0.0, 0.001]), d(np.arange(100) * 0.01)]) == 0.001  # two packets
    assert _spacing([d([0.0, 0.0, 0.003, 0.003, 0.006, 0.006, 0.009])]) == pytest.approx(0.003)  # zero gaps out
    # 20 000 gaps of 1 and 3 ms, then a gap of 3 ms: the median of the first 20 000 is 2 ms, of 20 001: 3 ms
    gaps = np.concatenate([np.tile([0.001, 0.003], 10_000), [0.003] * 10])
    assert _spacing([d(np.concatenate([[0.0], np.cumsum(gaps)]))]) == pytest.approx(0.002)
    # bursts of two 20 us apart every 5 ms: the median gap (20 us) is not the spacing; 2.5 ms per packet is
    burst = (np.arange(400) // 2) * 0.005 + (np.arange(400) % 2) * 20e-6
    assert _spacing([d(burst)]) == pytest.approx(0.0025)
    # threes 1.5 ms apart every 10 ms: the median gap 1.5 ms is under half the time per packet (~10/3 ms;
    # 3.425 ms over 20 packets, which are not whole threes)
    threes = (np.arange(300) // 3) * 0.010 + (np.arange(300) % 3) * 0.0015
    assert _spacing([d(threes)]) == pytest.approx(0.003425)
    # gaps of 2, 2 and 5 ms: the median gap (2 ms) is 0.66 of the time per packet (3.05 ms): no burst, 2 ms
    twos = np.concatenate([[0.0], np.cumsum(np.tile([0.002, 0.002, 0.005], 100))])
    assert _spacing([d(twos)]) == pytest.approx(0.002)


def test_replies_in_bursts_fit_as_single_ones() -> None:
    """A controller that sends two datagrams 20 us apart in every round (2000 rounds, 10 s): the same
    clock as the pair without the second ones, one segment.  The median gap (20 us) taken as the
    spacing made windows of one burst each: 9 drift changes, 29.98 ppm, and 40 s of CPU for a fit
    that takes 0.05 s."""
    p = make_pair(2000, drift_ppm=30.0, seed=3)
    n = len(p.rev_send_local)
    second = np.tile([0, 20_000], n)
    f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, np.repeat(p.rev_send_local, 2) + second,
                  np.repeat(p.rev_recv_ref, 2) + second)
    plain = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
    assert len(f.segments) == 1 and f.steps == [] and abs(f.drift_ppm - plain.drift_ppm) < 0.01
    assert abs(f.drift_ppm - 30.0) < 0.25  # 10 s of packets: the plain fit is 0.07 ppm off


def test_two_packets_at_the_first_time_fit_without_a_numpy_warning() -> None:
    """Two forward datagrams stamped at the capture's first plant time (the later-listed one lower):
    the lower hull has a vertical edge there, which the hull shortcut leaves to the LP solver, with
    no division by zero (a NumPy RuntimeWarning would reach the user's terminal) and the true drift."""
    p = make_pair(2000, drift_ppm=-60.0, seed=4)
    fs = np.concatenate([p.fwd_send_ref[:1], p.fwd_send_ref])
    fr = np.concatenate([p.fwd_recv_local[:1] + 20_000, p.fwd_recv_local])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = fit_clock(fs, fr, p.rev_send_local, p.rev_recv_ref)
    plain = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
    assert abs(f.drift_ppm - plain.drift_ppm) < 0.01 and abs(f.drift_ppm + 60.0) < 0.25


@pytest.mark.parametrize("directions", ["both", "fwd", "rev"])
def test_ols_drift_is_numpys_least_squares(directions: str) -> None:
    """``drift_ppm_ols`` (in the JSON summary) is the least-squares slope shared by the apparent
    delays of both directions, each with its own intercept (forward ``recv - send = offset + d``,
    reverse ``recv - send = -offset + d``): here solved by ``numpy.linalg.lstsq`` on the design
    matrix; on three packets exactly on a 10 ppm line (10 ms), exactly 10."""
    p = make_pair(3000, drift_ppm=70.0, seed=5, spike_prob=0.05, directions=directions)  # type: ignore[arg-type]
    f = fit_clock(p.fwd_send_ref, p.fwd_recv_local, p.rev_send_local, p.rev_recv_ref)
    t0 = f.t0_ref_ns
    xs = [(p.fwd_send_ref - t0) / 1e9, (p.rev_recv_ref - t0) / 1e9]
    ys = [(p.fwd_recv_local - p.fwd_send_ref) / 1e3, -(p.rev_recv_ref - p.rev_send_local) / 1e3]  # us; reverse: -y
    rows = [np.column_stack([x, np.full(len(x), k == 0), np.full(len(x), k == 1)]) for k, x in enumerate(xs)]
    a = np.vstack(rows).astype(np.float64)
    keep = a[:, 1:].any(axis=0)  # an absent direction has no intercept
    sol = np.linalg.lstsq(np.column_stack([a[:, 0], a[:, 1:][:, keep]]), np.concatenate(ys), rcond=None)[0]
    # the fit subtracts its rough trend in whole ns first: rounding of 0.5 ns over 15 s, ~3e-5 ppm
    assert f.drift_ppm_ols == pytest.approx(sol[0], abs=1e-3)
    assert abs(f.drift_ppm_ols - 70.0) > 0.05  # the delivery tail: OLS is off, so the check is not the LP's drift
    t = np.array([0, 5_000_000, 10_000_000], dtype=np.int64) + 10**18
    assert fit_clock(t, t + 1000 + np.array([0, 50, 100]), [], []).drift_ppm_ols == pytest.approx(10.0, rel=1e-9)
