"""Scope -> controller-clock alignment recovers known offsets and rates and the right pairs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from hiltime.errors import AnalysisError, HiltimeWarning, ParameterError
from hiltime.io.scope import Alignment, Pulses, align_pulses

EPOCH = 1_765_500_000_000_000_000  # controller clock around Dec 2025 in ns


def scenario(
    seed: int,
    n: int = 12_000,
    rate_ppm: float = 37.0,
    offset_ns: int = EPOCH + 123_456_789,
    lag_ns: tuple[int, int] = (5_000, 5_000),
    scope_dt: int = 1_000,
    keep: slice = slice(2_000, 9_000),
    drop_pulses: float = 0.05,
    drop_replies: float = 0.10,
) -> tuple[Pulses, np.ndarray, dict[int, int], float]:
    """Steps every 5 ms with jitter; the scope (1 µs sampling) sees a slice, the capture most replies.

    Returns pulses, reply times (shuffled), truth {pulse index -> reply index}, fraction of
    pulses that have a reply.
    """
    rng = np.random.default_rng(seed)
    end_true = 2_000_000_000 + np.cumsum(np.full(n, 5_000_000)) + rng.integers(0, 300_000, n)  # scope ns
    te = 27_000 + rng.integers(-1_000, 1_000, n)
    # the controller clock runs at (1 + rate) relative to the scope's timebase
    ctrl_end = offset_ns + end_true + np.rint(end_true * rate_ppm * 1e-6).astype(np.int64)
    reply = ctrl_end + rng.integers(lag_ns[0], lag_ns[1] + 1, n)
    has_reply = rng.random(n) >= drop_replies
    idx = np.arange(n)[keep]
    idx = idx[rng.random(idx.size) >= drop_pulses]
    # the scope samples every scope_dt: edges are quantised
    end_s = (end_true[idx] // scope_dt) * scope_dt
    start_s = ((end_true[idx] - te[idx]) // scope_dt) * scope_dt
    pulses = Pulses(start_s, end_s)
    reply_idx = np.flatnonzero(has_reply)
    perm = rng.permutation(reply_idx.size)
    replies = reply[reply_idx][perm]
    pos_of = {int(step): int(j) for j, step in enumerate(reply_idx[perm])}
    truth = {p: pos_of[int(step)] for p, step in enumerate(idx) if int(step) in pos_of}
    return pulses, replies, truth, len(truth) / idx.size


def check_pairs(al: Alignment, truth: dict[int, int]) -> None:
    got = dict(zip(al.matched_pulse.tolist(), al.matched_reply.tolist(), strict=True))
    assert got == truth


def test_recovers_offset_and_rate_with_residual_below_sample_interval() -> None:
    pulses, replies, truth, frac = scenario(1)
    al = align_pulses(pulses, replies)
    check_pairs(al, truth)
    assert al.matched_fraction == pytest.approx(frac)
    assert abs(al.rate_ppm - 37.0) < 0.05
    # offset includes the (constant) 5 µs lag; the scope's 1 µs quantisation limits it
    assert abs(al.offset_ns - (EPOCH + 123_456_789 + 5_000)) < 1_000
    assert al.residual_max_ns < 1_000 and al.residual_median_ns <= al.residual_max_ns
    assert al.n_pulses == len(pulses) and al.n_replies == replies.size
    assert al.ambiguity < 0.5
    # the mapping predicts every matched reply within the residual
    pred = al.to_controller(pulses.end_ns[al.matched_pulse])
    assert np.abs(replies[al.matched_reply] - pred).max() == al.residual_max_ns
    assert np.array_equal(al.width_ns, pulses.width_ns[al.matched_pulse])
    df = al.to_pandas()
    assert len(df) == len(truth) and list(df.columns) == ["pulse", "reply", "residual_ns", "width_ns"]


def test_variable_lag_large_rate_and_negative_offset() -> None:
    pulses, replies, truth, frac = scenario(2, rate_ppm=-150.0, offset_ns=-3_210_000_000, lag_ns=(2_000, 9_000))
    al = align_pulses(pulses, replies)
    check_pairs(al, truth)
    assert abs(al.rate_ppm + 150.0) < 0.1
    assert abs(al.offset_ns - (-3_210_000_000 + 5_500)) < 1_500
    assert al.residual_max_ns < 5_000  # half the lag spread + quantisation


def test_scope_longer_than_capture() -> None:
    # the capture holds replies only for steps 4000..6000; the scope sees 2000..9000
    pulses, replies, truth, _ = scenario(3, drop_replies=0.0)
    lo, hi = np.sort(replies)[[4_000 - 2_000, 6_000 - 2_000]]
    inside = (replies >= lo) & (replies < hi)
    kept = np.flatnonzero(inside)
    remap = {int(j): k for k, j in enumerate(kept)}
    truth2 = {p: remap[r] for p, r in truth.items() if r in remap}
    al = align_pulses(pulses, replies[inside])
    check_pairs(al, truth2)
    assert al.matched_fraction == pytest.approx(len(truth2) / len(pulses))
    assert abs(al.rate_ppm - 37.0) < 0.5


def test_few_pulses_and_offset_hint() -> None:
    pulses, replies, truth, _ = scenario(4, keep=slice(100, 140), drop_pulses=0.0)
    al = align_pulses(pulses, replies, offset_hint_ns=EPOCH + 123_000_000, search_ns=10_000_000)
    check_pairs(al, truth)


def test_strictly_periodic_pattern_warns_ambiguous() -> None:
    e = np.arange(100, dtype=np.int64) * 5_000_000 + 10**9
    replies = np.arange(-50, 300, dtype=np.int64) * 5_000_000 + 10**9 + 7_777
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        al = align_pulses(Pulses(e - 27_000, e), replies)
    assert any(issubclass(x.category, HiltimeWarning) and "ambiguous" in str(x.message) for x in w)
    assert al.ambiguity > 0.9 and al.matched_fraction == 1.0


def test_errors() -> None:
    e = np.arange(10, dtype=np.int64) * 5_000_000
    p = Pulses(e - 27_000, e)
    with pytest.raises(AnalysisError):
        align_pulses(Pulses(np.zeros(0, np.int64), np.zeros(0, np.int64)), e)
    with pytest.raises(AnalysisError):
        align_pulses(p, np.zeros(0, np.int64))
    with pytest.raises(ParameterError):
        align_pulses(p, e, max_lag_ns=0)
    with pytest.raises(ParameterError):
        align_pulses(p, e, use="middle")
    # replies that no offset can pair with: only 1 of 10 pulses could ever match
    al = align_pulses(p, np.array([10**15], dtype=np.int64))
    assert al.matched_fraction == pytest.approx(0.1)


@pytest.mark.parametrize("cover", [slice(0, 4_000), slice(1_000, 3_000)])
def test_periodic_controller_ticks_resolved_by_execution_time_jitter(cover: slice) -> None:
    # The controller's timer ticks exactly every 5 ms (thesis setup); only T_e varies (~1 µs).
    # Every shift by whole periods matches as many pulses when the scope sees only part of
    # the capture; the true offset is the one whose residuals are just the lag's.
    rng = np.random.default_rng(11)
    n = 4_000
    tick = 1_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000
    end = tick + 27_000 + rng.integers(-1_500, 1_500, n)
    replies = end + 10**18 + 2_000  # sent 2 µs after the step, controller clock = scope timebase
    idx = np.arange(n)[cover]
    with warnings.catch_warnings():
        warnings.simplefilter("error", HiltimeWarning)
        al = align_pulses(Pulses(tick[idx], end[idx]), replies)
    assert al.offset_ns == 10**18 + 2_000 and al.residual_max_ns == 0
    assert np.array_equal(al.matched_reply, idx) and al.matched_fraction == 1.0
    assert al.ambiguity == 0.0


def loaded_rig(seed: int, n: int = 6_000, period: int = 1_000_000) -> tuple[Pulses, np.ndarray, np.ndarray, np.ndarray]:
    """A 1 kHz controller on a loaded machine, as the real rig records it (``captures/rig-mavlink-*``).

    Each reply leaves during its step, 5-15 µs after the start; a step takes 40-60 µs, so the
    typical lag (reply - end) is about -40 µs.  Now and then the OS holds the controller
    (1-30 ms); it then runs the late steps back to back, 8-25 µs each, so a late step's
    reply is ~30 µs later than the typical lag says, nearer the next pulse's prediction than
    its own.  1 % of the other steps are held 60-300 µs after their reply (a wide pulse: not
    matchable), 3 % of the other replies are lost.

    Returns pulses (scope time), replies (controller clock, shuffled), each pulse's reply
    index (-1: none) and each pulse's lag (reply - end, scope ns; 0 without a reply).
    """
    rng = np.random.default_rng(seed)
    grid = 5_000_000 + np.arange(n, dtype=np.int64) * period
    stall = np.zeros(n, np.int64)
    at = rng.choice(n, n // 100, replace=False)
    stall[at] = rng.integers(1_000_000, 30_000_000, at.size)
    start = np.zeros(n, np.int64)
    te = np.zeros(n, np.int64)
    late = np.zeros(n, bool)
    held = np.zeros(n, np.int64)
    free = 0
    for k in range(n):  # a step starts at its tick, or when the late previous one has ended
        tick = int(grid[k]) + int(rng.integers(0, 3_000)) + int(stall[k])
        late[k] = tick < free
        start[k] = max(tick, free + int(rng.integers(500, 3_000)))
        te[k] = rng.integers(8_000, 25_000) if late[k] else rng.integers(40_000, 60_000)
        if not late[k] and rng.random() < 0.01:
            held[k] = rng.integers(60_000, 300_000)
        free = int(start[k] + te[k] + held[k])
    sent_at = start + np.minimum(rng.integers(5_000, 15_000, n), te - 1_000)
    end = start + te + held
    lag = sent_at - end
    # lost replies (3 %) only outside bursts: within one, a lost reply leaves as many
    # pairings as pulses, all equally consistent with the timing (pulses closer than the lag)
    in_burst = late | np.append(late[1:], False)
    sent = in_burst | (rng.random(n) >= 0.03)
    rate, off = 37e-6, EPOCH + 987_654_321
    ctrl = off + sent_at + np.rint(sent_at * rate).astype(np.int64)
    steps = np.flatnonzero(sent)
    perm = rng.permutation(steps.size)
    replies = ctrl[steps][perm]
    reply_of = np.full(n, -1, np.int64)
    reply_of[steps[perm]] = np.arange(steps.size)
    return Pulses(start, end), replies, reply_of, np.where(sent, lag, 0)


@pytest.mark.parametrize("seed", [5, 6])
def test_loaded_rig_every_matchable_pulse_matched_and_none_wrongly(seed: int) -> None:
    # Nearest-reply matching lost ~3-5 % of such pulses (a bunched pulse's nearest reply is
    # often its neighbour's, and one of the two was dropped): the truth is each step's reply.
    pulses, replies, reply_of, lag = loaded_rig(seed)
    bunched = np.diff(pulses.end_ns) < 100_000
    assert bunched.mean() > 0.02  # the scenario does bunch
    al = align_pulses(pulses, replies)
    got = dict(zip(al.matched_pulse.tolist(), al.matched_reply.tolist(), strict=True))
    # none wrongly: every match is the step's own reply
    assert all(int(reply_of[p]) == r for p, r in got.items())
    # every matchable pulse matched: its reply within the tolerance of the typical lag
    typical = int(np.median(lag[reply_of >= 0]))
    matchable = np.flatnonzero((reply_of >= 0) & (np.abs(lag - typical) <= 50_000 - 1_000))
    assert set(matchable.tolist()) <= set(got)
    assert al.matched_fraction >= matchable.size / len(pulses)
    assert abs(al.rate_ppm - 37.0) < 0.5


def test_pulses_closer_than_the_tolerance_over_a_long_run_are_paired_in_order() -> None:
    # pulses every 20-40 µs for 6000 steps: one run of overlapping reply windows, assigned in
    # chunks (6000 x 6000 cells would be 288 MB); each reply 3-6 µs after its step's end
    rng = np.random.default_rng(12)
    n = 6_000
    end = 1_000_000_000 + np.cumsum(rng.integers(20_000, 40_000, n)).astype(np.int64)
    replies = end + 10**15 + rng.integers(3_000, 6_000, n)
    al = align_pulses(Pulses(end - 10_000, end), replies)
    assert np.array_equal(al.matched_pulse, np.arange(n)) and np.array_equal(al.matched_reply, np.arange(n))
    assert al.residual_max_ns <= 2_000  # half the lag spread, and the fitted rate


@pytest.mark.xfail(strict=True, reason="known: on a 20 s record of a 1 kHz controller with tick jitter of "
                   "a few µs, every whole-period shift leaves residuals as tight as the true offset, and "
                   "the seed windows' candidates miss it (the offset found is seconds off); left for a fix "
                   "of the candidate search (issue 9 §6 report)")
def test_long_loaded_record_finds_the_true_offset() -> None:
    pulses, replies, reply_of, _ = loaded_rig(7, n=20_000)
    al = align_pulses(pulses, replies)
    assert al.matched_fraction > 0.9


def _peaks_by_masks(d: np.ndarray, bin_ns: int, count: int) -> list[int]:
    """The histogram peaks written plainly: ``np.unique`` and a mask over all of ``d`` per peak."""
    q = np.floor_divide(d, bin_ns)
    u, cnt = np.unique(q, return_counts=True)
    pair = cnt.copy()
    for i in range(u.size - 1):
        if u[i + 1] == u[i] + 1:
            pair[i] += cnt[i + 1]
    out: list[int] = []
    used: list[int] = []
    for j in np.argsort(-pair, kind="stable"):
        b = int(u[j])
        if any(abs(b - x) <= 1 for x in used):
            continue
        used.append(b)
        out.append(int(np.median(d[(q >= b) & (q <= b + 1)])))
        if len(out) >= count:
            break
    return out


@pytest.mark.parametrize("seed", range(40))
def test_histogram_peaks_of_sorted_offsets_equal_the_plain_ones(seed: int) -> None:
    from hiltime.io.scope.align import _peaks

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 20_000))
    if seed % 2:  # a periodic controller: peaks a period apart, one lag's spread wide
        d = rng.integers(-40, 40, n) * 5_000_000 + rng.integers(0, 30_000, n)
    else:
        d = rng.integers(-10**7, 10**7, n)
    for bin_ns in (7, 1_000, 25_000):
        assert _peaks(np.sort(d), bin_ns, 4) == _peaks_by_masks(d, bin_ns, 4)


@pytest.mark.parametrize("seed", range(300))
def test_one_pulse_per_reply_equals_the_full_sort(seed: int) -> None:
    """Of the pulses that took one reply, the nearest stays (the first on a tie): against a lexsort
    of every pulse, for replies taken in order (the rule) and out of order."""
    from hiltime.io.scope.align import _one_per_reply

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 300))
    kk = rng.integers(0, max(2, n * int(rng.integers(1, 4)) // 2), n)
    if seed % 3:
        kk = np.sort(kk)
    res = rng.integers(-5, 5, n)
    o = np.lexsort((np.abs(res), kk))
    first = np.ones(o.size, bool)
    first[1:] = kk[o][1:] != kk[o][:-1]
    keep = _one_per_reply(kk, res)
    assert (np.arange(n) if keep is None else keep).tolist() == np.sort(o[first]).tolist()
