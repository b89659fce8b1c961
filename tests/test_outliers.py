"""Outliers set aside (issue 9 §1): a round far from its neighbours, a timestamp far outside
the run, a counter that jumps.  Hostile copies of a bundled capture are made by editing its
records (:mod:`hiltime.synth.hostile`); the analysis of the clean capture is the truth."""

from __future__ import annotations

import statistics
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.analysis import analyze
from hiltime.clock.detect import window_series
from hiltime.clock.envelope import Direction as ClockDirection
from hiltime.errors import HiltimeWarning
from hiltime.synth.hostile import counter_jump, extra_round, stray_field, timestamp_off
from hiltime.timeline.outliers import (
    STALL_MAX_S,
    consistent_mask,
    counter_mask,
    counter_rate,
    jump_tolerance,
    set_aside_outliers,
)
from hiltime.timeline.select import Direction

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "captures/sim-slow"
TS = 5_000_000


def _analyze(d: Path) -> tuple[object, list[str]]:
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")
    return a, [str(x.message) for x in w if issubclass(x.category, HiltimeWarning)]


@pytest.fixture(scope="module")
def clean() -> object:
    return _analyze(SRC)[0]


# --- the rule, on counters whose truth is known --------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(50, 400),
    lost=st.lists(st.integers(0, 399), max_size=30),
    stall=st.integers(0, 3000),  # a sender pausing (ticks): the counter does not jump
    bad=st.lists(st.tuples(st.integers(0, 399), st.sampled_from([-1, 1]), st.integers(3, 15)), max_size=5),
    seed=st.integers(0, 2**16),
)
def test_consistent_mask_sets_aside_exactly_the_strays(n: int, lost: list[int], stall: int,
                                                       bad: list[tuple[int, int, int]], seed: int) -> None:
    rng = np.random.default_rng(seed)
    r = np.array([k for k in range(n) if k not in set(lost)], dtype=np.int64)
    t = r * TS + rng.integers(0, TS // 10, r.size)
    t[r.size // 2:] += stall * TS  # time goes on, rounds wait
    r += 10**15  # room below for strays that read less
    truth = np.ones(r.size, dtype=bool)
    tol = jump_tolerance(TS)
    rr, tt = list(r), list(t)
    for pos, sign, exp in bad:  # a stray packet: its round far from every neighbour's
        p = min(pos, len(rr))
        g = min(int(truth[:p].sum()), r.size - 1)  # the good packet at or after the spot
        rr.insert(p, int(r[g]) + sign * (4 * tol + 10**exp))
        tt.insert(p, int(tt[max(p - 1, 0)]))
        truth = np.insert(truth, p, False)
    ra, ta = np.array(rr, np.int64), np.array(tt, np.int64)
    np.testing.assert_array_equal(consistent_mask(ra, ta, TS), truth)


def test_consistent_mask_keeps_the_larger_side_of_a_jump() -> None:
    r = np.concatenate([np.arange(300), np.arange(300, 1000) + 10**9])
    t = np.arange(1000, dtype=np.int64) * TS
    m = consistent_mask(r, t, TS)
    assert m[:300].sum() == 0 and m[300:].all()
    # a preferred range (kept in another direction) wins over the length
    m = consistent_mask(r, t, TS, prefer=(0, 299))
    assert m[:300].all() and m[300:].sum() == 0


def test_consistent_mask_record_years_off_sorts_to_an_end() -> None:
    r = np.arange(1000, dtype=np.int64)
    t = r * TS
    t[-1] += 3 * 365 * 86400 * 10**9  # the last round, 3 years late
    assert np.flatnonzero(~consistent_mask(r, t, TS)).tolist() == [999]
    t = r * TS + 10**18
    t[0] = 0  # the first one at the epoch (a cleared high bit)
    assert np.flatnonzero(~consistent_mask(r, t, TS)).tolist() == [0]


# --- the clock windows: only occupied windows exist -----------------------------------------


def _window_series_dense(dirs: list[ClockDirection], res: list[np.ndarray], window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The windows over the whole time span, as before: the reference for small spans."""
    x0 = min(float(d.x[0]) for d in dirs)
    x1 = max(float(d.x[-1]) for d in dirs)
    nw = int(np.floor((x1 - x0) / window_s)) + 1
    mins, where = [], []
    for d, e in zip(dirs, res, strict=True):
        m = np.full(nw, np.inf)
        at = np.full(nw, np.nan)
        w = np.floor((d.x - x0) / window_s).astype(np.int64)
        for k in np.unique(w):
            idx = np.flatnonzero(w == k)
            j = idx[np.argmin(e[idx])]
            m[k], at[k] = e[j], d.x[j]
        cnt = np.bincount(w, minlength=nw)
        m[cnt < 0.5 * np.median(cnt[cnt > 0])] = np.inf
        mins.append(d.sign * m)
        where.append(at)
    have = [np.isfinite(m) for m in mins]
    both = have[0] & have[1]
    if both.sum() >= 0.5 * max(h.sum() for h in have):
        with np.errstate(invalid="ignore"):
            return ((where[0] + where[1]) / 2.0)[both], ((mins[0] + mins[1]) / 2.0)[both]
    i = int(np.argmax([h.sum() for h in have]))
    return where[i][have[i]], mins[i][have[i]]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**20), gap=st.floats(0.0, 50.0))
def test_window_series_agrees_with_the_dense_windows(seed: int, gap: float) -> None:
    rng = np.random.default_rng(seed)
    dirs, res = [], []
    for sign in (1, -1):
        x = np.sort(rng.uniform(0, 10, rng.integers(200, 600)))
        x[x > 5] += gap  # a pause with no packets
        dirs.append(ClockDirection(x, np.zeros_like(x), sign))
        res.append(rng.exponential(10.0, x.size))
    t, z = window_series(dirs, res, 0.1)
    td, zd = _window_series_dense(dirs, res, 0.1)
    np.testing.assert_allclose(t, td)
    np.testing.assert_allclose(z, zd)


def test_window_series_record_years_off_costs_nothing() -> None:
    x = np.arange(2000) * 0.005
    x = np.append(x, 3 * 365 * 86400.0)  # 1.9e10 windows of 5 ms if the span sized them
    d = ClockDirection(x, np.zeros_like(x), 1)
    t, z = window_series([d], [np.ones_like(x)], 0.005)
    assert t.size <= x.size


# --- the analyzer on hostile copies of a bundled capture ------------------------------------


@pytest.mark.parametrize("value", [2_000_000, 10**12])
def test_extra_round_is_set_aside_and_changes_nothing(tmp_path: Path, clean: object, value: int) -> None:
    a, warns = _analyze(extra_round(SRC, tmp_path / "h", value))
    assert any("plant out: 1 of" in w and f"round {value} set aside" in w for w in warns), warns
    assert a.timeline.n_rounds == clean.timeline.n_rounds  # type: ignore[attr-defined]
    assert a.summary["delivery_s"] == clean.summary["delivery_s"]  # type: ignore[attr-defined]
    assert a.summary["counts"] == clean.summary["counts"]  # type: ignore[attr-defined]


def test_timestamp_years_off_is_set_aside(tmp_path: Path, clean: object) -> None:
    a, warns = _analyze(timestamp_off(SRC, tmp_path / "h", years=3.0))
    assert any("plant out: 1 of" in w and "days outside the run" in w for w in warns), warns
    df, cf = a.to_pandas(), clean.to_pandas()  # type: ignore[attr-defined]
    assert len(df) == len(cf)
    # exactly one round lost its plant send time; the clock and the rest are as in the clean
    assert int(df.t_PO.isna().sum()) == int(cf.t_PO.isna().sum()) + 1
    assert abs(a.clock.drift_ppm - clean.clock.drift_ppm) < 0.01  # type: ignore[attr-defined]
    both = df.T_d.notna() & cf.T_d.notna()
    assert both.sum() == cf.T_d.notna().sum() - 1
    assert (df.T_d[both] - cf.T_d[both]).abs().max() < 2_000  # ns


def test_counter_jump_keeps_one_side_in_every_direction(tmp_path: Path, clean: object) -> None:
    a, warns = _analyze(counter_jump(SRC, tmp_path / "h", 10**9))
    assert sum("set aside" in w for w in warns) == 4  # each direction of each capture
    df, cf = a.to_pandas(), clean.to_pandas()  # type: ignore[attr-defined]
    half = cf[cf["round"] < df["round"].max() + 1]
    assert df["round"].min() == cf["round"].min() and len(df) == len(half)
    # the kept half measures what the clean capture measured there
    assert abs(float(df.T_d.median()) - float(half.T_d.median())) < 2_000
    # fate by fate, exactly, but for the kept half's last round: its reply comes after the
    # jump, with the set-aside half, so it is in flight at the edge where the clean one is applied
    kept = df.set_index("round").fate.astype(str)
    same = half.set_index("round").fate.astype(str).reindex(kept.index)
    differ = kept.index[(kept != same).to_numpy()]
    assert list(differ) == [kept.index.max()] and kept[differ[0]] == "in_flight" and same[differ[0]] == "applied"


# --- the counters beside the round: seq and consumed ------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(60, 400),
    period=st.sampled_from([2_500_000, 4_000_000, 5_000_000, 6_000_000]),
    step=st.integers(1, 2),  # counts per reading (a plant reading a faster controller's newest)
    held=st.lists(st.integers(0, 399), max_size=60),  # readings that repeat the last value (empty reads)
    gap=st.integers(0, 4000),  # readings missing (a capture gap, a stall): time and counter go on
    bad=st.lists(st.tuples(st.integers(0, 399), st.sampled_from([-1, 1]), st.integers(4, 14)), max_size=5,
                 unique_by=lambda b: b[0]),  # two shifts of one reading could cancel out
    seed=st.integers(0, 2**16),
)
def test_counter_mask_sets_aside_exactly_the_strays(n: int, period: int, step: int, held: list[int], gap: int,
                                                    bad: list[tuple[int, int, int]], seed: int) -> None:
    """A seq / consumed counter at its own rate (not the plant's), with plateaus and a gap: only the
    planted strays (a value far from its neighbours' in either direction) are set aside."""
    rng = np.random.default_rng(seed)
    c = np.arange(n, dtype=np.int64) * step
    for h in held:  # a reading that repeats the one before it in time (captured or not)
        if 0 < h < n:
            c[h] = c[h - 1]
    c = np.maximum.accumulate(c) + 10**14  # room below for strays that read less
    k = np.arange(n, dtype=np.int64)
    k[n // 2:] += gap
    c[n // 2:] += gap * step  # the missing readings' counts
    t = k * period + rng.integers(0, period // 10, n)
    truth = np.ones(n, dtype=bool)
    for pos, sign, exp in bad:
        if pos < n:
            c[pos] = c[pos] + sign * (10**exp + 10**4)
            truth[pos] = False
    assert counter_mask(c, t).tolist() == truth.tolist()


@pytest.mark.parametrize(("fname", "capture", "off_by_one"), [
    ("seq", "controller.pcap", None),            # the controller's copy: joined from the plant's
    ("seq", "plant.pcap", "wire_loss_rev"),      # the plant's copy: that reply's arrival is unknown
    ("consumed", "plant.pcap", "plant_buffer_drops"),  # the tick's reading is unknown
    ("consumed", "controller.pcap", None),
])
@pytest.mark.parametrize("value", [3_000_000, 2**40])
def test_stray_seq_or_consumed_is_set_aside(tmp_path: Path, clean: object, fname: str, capture: str,
                                            off_by_one: str | None, value: int) -> None:
    """A bit flip in a reply's seq or a plant packet's consumed: before, nothing said so and the
    consumed one counted 6 plant drops that never happened (every reply 'before the last applied');
    now the datagram is set aside, named in a warning, and the counts are the clean capture's, but
    for the one count that needed that datagram (off by exactly one, as the warning says)."""
    a, warns = _analyze(stray_field(SRC, tmp_path / "h", fname, value, capture=capture))
    named = [w for w in warns if f"their {fname} counter does not follow" in w]
    assert len(named) == 1 and ": 1 of " in named[0] and f"{fname} {value} set aside" in named[0], warns
    assert len(warns) == 1, warns
    assert a.timeline.n_rounds == clean.timeline.n_rounds  # type: ignore[attr-defined]
    want = dict(clean.summary["counts"])  # type: ignore[attr-defined]
    if off_by_one is not None:
        want[off_by_one] += 1
    assert a.summary["counts"] == want  # type: ignore[attr-defined]
    # one datagram fewer moves a median by a few ns at most (the clock fit sees one point less)
    for k, v in clean.summary["delivery_s"].items():  # type: ignore[attr-defined]
        assert abs(a.summary["delivery_s"][k] - v) < 2e-6, k  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", ["rig-quadcopter", "rig-echo-impaired"])
def test_real_runs_with_stalls_and_impairments_lose_nothing(name: str) -> None:
    """Stalled hosts, loss, reordering and delay spikes of real rig runs are not outliers."""
    d = ROOT / "captures" / name
    _, warns = _analyze(d)
    assert not [w for w in warns if "set aside" in w]


def _dir(**kw: object) -> Direction:
    n = 40
    base: dict[str, object] = {"name": "plant out", "ts_ns": np.arange(n, dtype=np.int64) * TS,
                               "round": np.arange(n, dtype=np.int64) + 1000}
    return Direction(**{**base, **kw})  # type: ignore[arg-type]


def _set_aside(d: Direction) -> tuple[Direction, list[str]]:
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        kept = set_aside_outliers(d, TS, "p.pcap")
    return kept, [str(x.message) for x in w if issubclass(x.category, HiltimeWarning)]


def test_consumed_checked_after_a_clean_seq_and_the_farthest_stray_named() -> None:
    """A direction with both counters: seq all fine, consumed with two strays (one above by 10**6, one
    below by 10**14 (a reading of 0), the farther, listed second): exactly the strays go, the warning names the one below; a packet set aside for its round is not
    checked again (its consumed would be a third stray)."""
    n = 40
    consumed = np.arange(n, dtype=np.int64) * 2 + 10**14
    consumed[[5, 30]] = [consumed[5] + 10**6 + 10**4, 0]
    rounds = np.arange(n, dtype=np.int64) + 1000
    rounds[20], consumed[20] = 10**12, 2**45  # a round bit flip: set aside for the round
    d = _dir(round=rounds, seq=np.arange(n, dtype=np.int64), consumed=consumed)
    kept, warns = _set_aside(d)
    assert kept.ts_ns.tolist() == [t for i, t in enumerate(d.ts_ns.tolist()) if i not in (5, 20, 30)]
    assert kept.seq is not None and kept.seq.tolist() == [i for i in range(n) if i not in (5, 20, 30)]
    assert len(warns) == 2, warns
    assert warns[1] == (f"p.pcap: plant out: 2 of {n} datagram(s) set aside: their consumed counter does not follow "
                        f"the others (a bit flip, a stray packet or a counter that jumps); consumed "
                        f"{10**14}..{10**14 + 78} kept, e.g. consumed 0 set aside (a count that needs them may be "
                        f"off by as many)")
    d = _dir(seq=np.arange(n, dtype=np.int64))  # every counter follows: d itself, no warning
    kept, warns = _set_aside(d)
    assert kept is d and not warns


def test_set_aside_without_a_round_named_without_an_example() -> None:
    """Only packets with no round set aside (beyond the kept span by more than STALL_MAX_S, but within it
    of a kept packet with no round): the warning has no 'e.g.' part, and nothing is appended."""
    n = 40
    ts = np.arange(n, dtype=np.int64) * TS
    rounds = np.arange(n, dtype=np.int64)
    stall = int(STALL_MAX_S * 1e9)
    ts[-2:] = ts[-3] + np.array([stall * 9 // 10, stall * 11 // 10])
    rounds[-2:] = -1
    kept, warns = _set_aside(_dir(ts_ns=ts, round=rounds))
    assert kept.ts_ns.tolist() == ts[:-1].tolist()
    assert warns == [f"p.pcap: plant out: 1 of {n} datagram(s) set aside: their round counter or timestamp "
                     f"does not follow the others (a bit flip, a stray packet or a counter that jumps)"]


@pytest.mark.parametrize("n", [7, 8])
def test_counter_mask_needs_eight_readings(n: int) -> None:
    """From 8 readings a counter's rate is measured and a bit flip set aside; below, nothing is told."""
    t = np.arange(n, dtype=np.int64) * 4_000_000
    c = np.arange(n, dtype=np.int64) * 2
    c[3] = 2**40
    m = counter_mask(c, t)
    assert m.dtype == np.bool_ and m.tolist() == [n < 8 or i != 3 for i in range(n)]


@pytest.mark.parametrize("rate", [1.0, 0.5, 1e-3, 1e-6])  # counts per ns
def test_a_clean_counter_is_kept_whole_at_any_rate(rate: float) -> None:
    """Readings 100 us apart of a counter at up to one count per ns (a nanosecond clock read as a
    counter): every one follows the others."""
    t = np.arange(50, dtype=np.int64) * 100_000
    c = np.round(t * rate).astype(np.int64) + 7
    m = counter_mask(c, t)
    assert m.dtype == np.bool_ and m.all()


def test_counter_rate_from_readings_that_share_a_timestamp() -> None:
    """Datagrams in pairs within one microsecond (a us capture stamps both alike), the pair's two
    readings alike: the rate comes from the readings apart in time, and a bit flip is set aside."""
    k = np.arange(30, dtype=np.int64) // 2  # 30 readings: the slopes are over a lag of one
    t, c = k * 5_000_000, k * 3
    c[17] = 2**40
    assert counter_mask(c, t).tolist() == [i != 17 for i in range(30)]


def test_a_counter_at_half_the_reading_rate_from_forty_readings() -> None:
    """40 readings of a counter that moves on every other one (a plant reading a controller at half
    its rate): over a lag of two readings its rate is measured, and a bit flip is set aside."""
    t = np.arange(40, dtype=np.int64) * 5_000_000
    c = np.arange(40, dtype=np.int64) // 2
    c[25] = 2**40
    assert counter_mask(c, t).tolist() == [i != 25 for i in range(40)]


@pytest.mark.parametrize(("every", "n"), [(2, 8), (2, 30), (3, 16), (3, 30), (3, 39), (4, 16), (5, 30), (5, 39)])
def test_a_counter_slower_than_its_readings_has_a_rate(every: int, n: int) -> None:
    """Under 40 readings of a counter that moves on every 2nd to 5th one (a plant reading a slower
    controller): over one reading its median slope is 0, so before it had no rate and a bit flip was
    kept.  The lag now grows until the counter moves by 4 counts (or a quarter of the readings): the
    rate is within a quarter of the truth (one count in four) and the bit flip is set aside."""
    t = np.arange(n, dtype=np.int64) * 5_000_000
    c = np.arange(n, dtype=np.int64) // every
    truth = 1.0 / (every * 5_000_000)
    rate = counter_rate(c, t)
    assert rate is not None and 0.75 * truth - 1e-18 <= rate <= 1.25 * truth + 1e-18
    if every == 2:  # a lag of an even number of readings: exact
        assert rate == truth
    c[n // 2] = 2**40
    assert counter_mask(c, t).tolist() == [i != n // 2 for i in range(n)]


def test_a_counter_that_moves_on_one_reading_in_four_of_twelve_has_no_rate() -> None:
    """12 readings, one count per four: a quarter of them (a lag of 2) never sees 4 counts and the
    median slope over it is 0: nothing can be told, every reading is kept."""
    t = np.arange(12, dtype=np.int64) * 5_000_000
    c = np.arange(12, dtype=np.int64) // 4
    assert counter_rate(c, t) is None
    c[6] = 2**40
    assert counter_mask(c, t).all()


def test_a_run_after_the_main_one_is_checked_against_the_last_kept_packet() -> None:
    """Rounds 0..999, then 1000..1010 (a run of its own: cut off by a stray), then the counter back by
    2005 rounds (more than the tolerance) for 101 packets: those are set aside, though they would
    continue the main run's last packet (999: back by 1994)."""
    tol = jump_tolerance(TS)
    r = np.concatenate([np.arange(1000), [10**9], np.arange(1000, 1011),
                        np.arange(1010 - tol - 5, 1010 - tol - 5 + 101)]).astype(np.int64)
    t = np.arange(r.size, dtype=np.int64) * TS
    assert consistent_mask(r, t, TS).tolist() == [True] * 1000 + [False] + [True] * 11 + [False] * 101


def test_a_run_of_one_packet_between_strays_is_continued_from_its_own_packet() -> None:
    """Good rounds 0..149, a stray, round 151, a stray, rounds 153..200: the runs after the main one are
    checked against the last kept packet (151), never against a stray."""
    r = np.concatenate([np.arange(150), [10**9, 151, 10**9 + 7], np.arange(153, 201)]).astype(np.int64)
    t = np.arange(r.size, dtype=np.int64) * TS
    assert consistent_mask(r, t, TS).tolist() == [x < 10**9 for x in r.tolist()]


def test_readings_stamped_alike_in_threes_give_the_rate_from_the_readings_apart() -> None:
    """Three datagrams of one burst stamped alike (a us capture), the counter beside the round alike
    in a burst and 4 counts on per burst: the slopes over no time are left out, also at the lag the
    rate is measured over (not a 0/0 that would leave no rate), and a bit flip is set aside."""
    t = (np.arange(12, dtype=np.int64) // 3) * 5_000_000
    c = (np.arange(12, dtype=np.int64) // 3) * 4
    assert counter_rate(c, t) == 4 / 5_000_000
    c[7] = 2**40
    assert counter_mask(c, t).tolist() == [i != 7 for i in range(12)]


def test_three_bad_readings_of_eight_are_set_aside() -> None:
    """Eight readings of a counter 4 counts on per reading, three with bit 40 set (the 2nd, and the
    5th and 6th: one flip that lasted two readings): over a lag of one reading the two clean pairs
    and the pair within the flip give the median, 4 counts; over two readings the bad pairs are the
    most and there would be no rate.  Exactly the three are set aside."""
    t = np.arange(8, dtype=np.int64) * 1_000_000
    c = np.arange(8, dtype=np.int64) * 4 + 100
    c[[1, 4, 5]] ^= 1 << 40
    assert counter_rate(c, t) == 4e-6
    assert counter_mask(c, t).tolist() == [i not in (1, 4, 5) for i in range(8)]


def _rate_by_the_docstring(c: list[int], t: list[int]) -> float | None:
    """counter_rate as its docstring says, in plain Python: the median slope over a lag of a
    twentieth of the readings, doubled (up to a quarter of them) while the median count over it
    is under 4; readings no time apart left out."""
    n = len(c)
    if n < 8:
        return None
    lag = max(1, n // 20)
    while True:
        pairs = [(c[i + lag] - c[i], t[i + lag] - t[i]) for i in range(n - lag)]
        counts = [dc for dc, dt in pairs if dt > 0]
        if 2 * lag > n // 4 or (counts and statistics.median(counts) >= 4):
            break
        lag *= 2
    slopes = [dc / dt for dc, dt in pairs if dt > 0]
    if not slopes:
        return None
    rate = statistics.median(slopes)
    return rate if rate > 0 else None


@pytest.mark.parametrize(("n", "every"), [(8, 0.25), (30, 0.2), (39, 0.25), (40, 0.25), (41, 1), (60, 0.25),
                                          (80, 2), (83, 0.5), (200, 3)])
def test_counter_rate_is_the_median_slope_of_its_docstring(n: int, every: float) -> None:
    """Jittered readings (up to 40 % of the 5 ms between them) of counters moving 1/``every`` counts
    per reading: the rate is the docstring's median slope, its lag and where it stops doubling
    included (80 readings of a counter on every other one: 4 counts exactly over 8 readings)."""
    rng = np.random.default_rng(n)
    t = np.sort(np.arange(n) * 5_000_000 + rng.integers(-2_000_000, 2_000_000, n)).astype(np.int64)
    c = np.floor(np.arange(n) / every).astype(np.int64)
    want = _rate_by_the_docstring(c.tolist(), t.tolist())
    assert want is not None and counter_rate(c, t) == pytest.approx(want, rel=1e-12)
