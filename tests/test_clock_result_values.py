"""ClockFit's conversions and tables on a clock whose every value is known in closed form.

A two-segment clock: from ref 1 s the controller is 5 ms ahead and runs +100 ppm fast; at
ref 3 s it steps +2 ms and runs -50 ppm from there.  Each expected value below is worked out
from that description (offset = offset at the segment start + rate * time since it), not
from the code under test.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hiltime.clock.result import ClockFit, ClockSegment, ClockStep

S = 1_000_000_000
S0, S1 = 1 * S, 3 * S
OFF0 = 5_000_000
R0, R1 = 100e-6, -50e-6
STEP = 2_000_000
OFF1 = OFF0 + round(R0 * (S1 - S0)) + STEP  # 7_200_000


def _offset(ref: int) -> float:
    """The clock's offset at ``ref`` from its description (the first segment extrapolated back)."""
    return OFF0 + R0 * (ref - S0) if ref < S1 else OFF1 + R1 * (ref - S1)


@pytest.fixture(scope="module")
def fit() -> ClockFit:
    return ClockFit(
        offset_ns=OFF0, t0_ref_ns=S0, drift_ppm=40.0,
        steps=[ClockStep(ref_time_ns=S1, size_ns=STEP, index=400)],
        segments=[ClockSegment(S0, S1, OFF0, 100.0), ClockSegment(S1, 5 * S, OFF1, -50.0)],
        fwd_delay_ns=np.array([100_000, 120_000, 90_000], np.int64),
        rev_delay_ns=np.array([110_000, 130_000], np.int64),
        residual_ns={"fwd": np.array([10, 30, 0]), "rev": np.array([0, 20]), "window_scale": 1500.0},
        method="lp+wmin (both directions)", drift_ppm_ols=41.5, directions="both",
        _starts=np.array([S0, S1], np.int64), _offsets=np.array([OFF0, OFF1], np.int64),
        _rates=np.array([R0, R1]),
    )


REFS = [0, S0, 2 * S, S1 - 1, S1, S1 + 1, 4 * S, 7 * S]


def test_offset_at_follows_the_segments_and_extrapolates(fit: ClockFit) -> None:
    assert OFF1 == 7_200_000
    for ref in REFS:
        got = fit.offset_at(ref)
        assert isinstance(got, int)
        assert got == round(_offset(ref)), ref
    arr = fit.offset_at(np.array(REFS, np.int64))
    assert isinstance(arr, np.ndarray) and arr.dtype == np.int64
    assert arr.tolist() == [round(_offset(r)) for r in REFS]
    assert fit.offset_at(2 * S) == 5_100_000 and fit.offset_at(4 * S) == 7_150_000


def test_to_local_and_back(fit: ClockFit) -> None:
    for ref in REFS:
        local = fit.to_local(ref)
        assert isinstance(local, int)
        assert local == ref + round(_offset(ref))
        back = fit.to_ref(local)
        assert isinstance(back, int)
        assert abs(back - ref) <= 1, ref
    locals_ = fit.to_local(np.array(REFS, np.int64))
    assert isinstance(locals_, np.ndarray)
    assert np.abs(fit.to_ref(locals_) - np.array(REFS)).max() <= 1


def test_a_reading_inside_a_forward_step_is_extrapolated_from_the_earlier_segment(fit: ClockFit) -> None:
    local = S1 + OFF0 + round(R0 * (S1 - S0)) + STEP // 2  # the clock jumped over this reading
    expected = S0 + (local - S0 - OFF0) / (1 + R0)
    assert abs(fit.to_ref(local) - expected) <= 1
    assert fit.to_ref(local) > S1  # later than the step itself


def test_correct_interval_removes_drift_and_a_step_inside(fit: ClockFit) -> None:
    a, b = fit.to_local(2_500_000_000), fit.to_local(3_500_000_000)
    assert b - a == S + round(_offset(3_500_000_000)) - round(_offset(2_500_000_000))  # 1 s + 2 ms + drift
    got = fit.correct_interval(a, b)
    assert isinstance(got, int) and abs(got - S) <= 2
    one_s = fit.correct_interval(fit.to_local(2 * S), fit.to_local(2 * S) + S)
    assert abs(one_s - S / (1 + R0)) <= 1  # a controller second at +100 ppm
    arr = fit.correct_interval(np.array([a, a]), np.array([b, a]))
    assert isinstance(arr, np.ndarray) and np.abs(arr - [S, 0]).max() <= 2


def test_duration_to_ref_scales_by_the_mean_or_the_segment_drift(fit: ClockFit) -> None:
    mean = fit.duration_to_ref(S)
    assert isinstance(mean, int) and abs(mean - S / (1 + 40e-6)) <= 1
    assert abs(fit.duration_to_ref(S, at_ref_ns=4 * S) - S / (1 + R1)) <= 1
    assert abs(fit.duration_to_ref(S, at_ref_ns=2 * S) - S / (1 + R0)) <= 1
    both = fit.duration_to_ref(np.array([S, 2 * S]), at_ref_ns=np.array([2 * S, 4 * S]))
    assert isinstance(both, np.ndarray)
    assert np.abs(both - [S / (1 + R0), 2 * S / (1 + R1)]).max() <= 1


def test_tables_carry_the_delays_residuals_and_segments(fit: ClockFit) -> None:
    t = fit.to_pandas()
    assert list(t.columns) == ["direction", "delay_ns", "residual_ns"]
    assert t["direction"].tolist() == ["fwd"] * 3 + ["rev"] * 2
    assert t["delay_ns"].tolist() == [100_000, 120_000, 90_000, 110_000, 130_000]
    assert t["residual_ns"].tolist() == [10, 30, 0, 0, 20]
    assert t["delay_ns"].dtype == np.int64 and t["residual_ns"].dtype == np.int64
    assert list(t.index) == [0, 1, 2, 3, 4]
    seg = fit.segments_frame()
    assert list(seg.columns) == ["ref_start_ns", "ref_end_ns", "offset_start_ns", "drift_ppm"]
    assert seg.values.tolist() == [[S0, S1, OFF0, 100.0], [S1, 5 * S, OFF1, -50.0]]


def test_summary_is_in_seconds_and_ppm(fit: ClockFit) -> None:
    assert fit.summary() == {
        "method": "lp+wmin (both directions)",
        "directions": "both",
        "t0_ref_s": 1.0,
        "offset_s": 0.005,
        "drift_ppm": 40.0,
        "drift_ppm_ols": 41.5,
        "steps": [{"ref_time_s": 3.0, "size_s": 0.002, "index": 400}],
        "segments": [{"ref_start_s": 1.0, "ref_end_s": 3.0, "offset_start_s": 0.005, "drift_ppm": 100.0},
                     {"ref_start_s": 3.0, "ref_end_s": 5.0, "offset_start_s": 0.0072, "drift_ppm": -50.0}],
        "n_fwd": 3,
        "n_rev": 2,
        "fwd_delay": {"min_s": 90e-6, "median_s": 100e-6, "mean_s": pytest.approx(310e-6 / 3, rel=1e-12),
                      "max_s": 120e-6},
        "rev_delay": {"min_s": 110e-6, "median_s": 120e-6, "mean_s": 120e-6, "max_s": 130e-6},
        "window_scale_s": 1.5e-6,
    }


def test_summary_of_one_direction_has_unknown_delays_for_the_other(fit: ClockFit) -> None:
    one = replace(fit, rev_delay_ns=np.zeros(0, np.int64), residual_ns={"fwd": fit.residual_ns["fwd"],
                                                                        "rev": np.zeros(0)},
                  directions="fwd")
    s = one.summary()
    assert s["n_rev"] == 0 and s["directions"] == "fwd"
    assert s["rev_delay"] == {"min_s": None, "median_s": None, "mean_s": None, "max_s": None}
    assert s["window_scale_s"] == 0.0  # no window refinement: no scale
    assert one.to_pandas()["direction"].tolist() == ["fwd"] * 3


E = 1_700_000_000 * S  # an epoch-scale time: float64 holds it only to 256 ns


@pytest.fixture(scope="module")
def epoch_fit(fit: ClockFit) -> ClockFit:
    return replace(fit, t0_ref_ns=S0 + E, _starts=fit._starts + E,
                   segments=[ClockSegment(s.ref_start_ns + E, s.ref_end_ns + E, s.offset_start_ns, s.drift_ppm)
                             for s in fit.segments])


def test_epoch_times_of_any_integer_type_convert_exactly(epoch_fit: ClockFit) -> None:
    # capture readers hand over uint64 or Python ints; a float64 detour would cost up to 256 ns
    # and put a time just before a step on its far side
    refs = [E + 2 * S + 12_345, E + S1 - 1, E + S1, E + 4 * S + 7]
    want = [r + round(_offset(r - E)) for r in refs]
    for arr in (np.array(refs, np.uint64), np.array(refs, np.int64), refs):
        got = epoch_fit.to_local(arr)
        assert isinstance(got, np.ndarray) and got.dtype == np.int64
        assert got.tolist() == want
        off = epoch_fit.offset_at(arr)
        assert isinstance(off, np.ndarray) and off.tolist() == [w - r for w, r in zip(want, refs, strict=True)]
    assert epoch_fit.to_local(np.uint64(E + S1 - 1)) == want[1]
    assert epoch_fit.offset_at(np.uint64(E + S1 - 1)) == want[1] - refs[1]  # before the step: 5.2 ms
    for arr in (np.array(want, np.int64), np.array(want, np.uint64)):
        back = epoch_fit.to_ref(arr)
        assert isinstance(back, np.ndarray) and back.dtype == np.int64
        assert np.abs(back - np.array(refs, np.int64)).max() <= 1


def test_durations_come_back_as_int64_and_pick_the_segment_exactly(epoch_fit: ClockFit) -> None:
    got = epoch_fit.duration_to_ref([S, 2 * S])
    assert isinstance(got, np.ndarray) and got.dtype == np.int64
    assert np.abs(got - np.array([S, 2 * S]) / (1 + 40e-6)).max() <= 1
    # 1 ns before the second segment starts: still the first segment's rate
    just_before = epoch_fit.duration_to_ref(np.array([S], np.int64), at_ref_ns=np.array([E + S1 - 1], np.uint64))
    assert just_before.dtype == np.int64
    assert abs(int(just_before[0]) - S / (1 + R0)) <= 1
    at = epoch_fit.duration_to_ref(np.array([S], np.uint64), at_ref_ns=E + S1)
    assert isinstance(at, np.ndarray) and at.dtype == np.int64
    assert abs(int(at[0]) - S / (1 + R1)) <= 1


def test_residuals_given_as_floats_are_tabled_as_int64_ns(fit: ClockFit) -> None:
    f = replace(fit, residual_ns={"fwd": np.array([10.0, 30.0, 0.0]), "rev": [0.0, 20.0]})
    t = f.to_pandas()
    assert t["residual_ns"].dtype == np.int64 and t["residual_ns"].tolist() == [10, 30, 0, 0, 20]
