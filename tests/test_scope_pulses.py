"""Edges and pulses: hysteresis on noisy analog signals, glitches, level / start-end semantics."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.errors import ParameterError
from hiltime.io.scope import ScopeTrace, extract_pulses, find_edges, read_scope

DT = 100  # ns per analog sample


def noisy_square(seed: int, n_pulses: int = 40, sigma: float = 0.15) -> tuple[ScopeTrace, np.ndarray, np.ndarray]:
    """0 / 3.3 V pulses with 1 µs linear ramps and Gaussian noise; returns true mid-ramp edge times."""
    rng = np.random.default_rng(seed)
    n = n_pulses * 2000 + 2000
    t = np.arange(n, dtype=np.int64) * DT
    starts = 1000 + np.arange(n_pulses) * 2000 + rng.integers(0, 500, n_pulses)  # sample index of ramp start
    widths = 270 + rng.integers(-20, 20, n_pulses)  # ~27 µs
    v = np.zeros(n)
    ramp = np.linspace(0, 3.3, 11)  # 10 samples from 0 to 3.3 V: crosses 1.65 at its 5th sample
    for s, w in zip(starts, widths, strict=True):
        v[s : s + 11] = ramp
        v[s + 11 : s + w] = 3.3
        v[s + w : s + w + 11] = ramp[::-1]
    v += rng.normal(0, sigma, n)
    rise = (starts + 5) * DT
    fall = (starts + widths + 5) * DT
    return ScopeTrace("synthetic", "rigol", ["CH1"], analog={"CH1": (t, v)}, sample_interval_ns=DT), rise, fall


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hysteresis_recovers_known_edges_on_noisy_square_wave(seed: int) -> None:
    tr, rise, fall = noisy_square(seed, sigma=0.05)
    e = find_edges(tr)
    assert e.threshold is not None and 1.55 < e.threshold < 1.75  # midway between the 5th and 95th percentile
    assert e.rising_ns.size == rise.size and e.falling_ns.size == fall.size
    assert np.abs(e.rising_ns - rise).max() < DT  # within one sample interval
    assert np.abs(e.falling_ns - fall).max() < DT
    p = extract_pulses(tr)
    assert np.abs(p.width_ns - (fall - rise)).max() < 2 * DT


def test_without_hysteresis_noise_chatters() -> None:
    tr, rise, _ = noisy_square(0, sigma=0.3)
    e = find_edges(tr, hysteresis=1.2)
    assert e.rising_ns.size == rise.size and np.abs(e.rising_ns - rise).max() < 5 * DT
    assert find_edges(tr, hysteresis=0.0, min_glitch_ns=0).rising_ns.size > rise.size


def test_explicit_threshold_and_hysteresis() -> None:
    t = np.arange(8, dtype=np.int64) * 10
    v = np.array([0.0, 0.9, 1.1, 0.9, 1.1, 2.0, 2.0, 0.0])
    tr = ScopeTrace("x", "rigol", ["A"], analog={"A": (t, v)})
    e = find_edges(tr, threshold=1.0, hysteresis=0.5)  # switches at 1.25 / 0.75
    # rising: last crossing of 1.0 before reaching 1.25 is between samples 3 and 4 (0.9 -> 1.1)
    assert e.t_ns.tolist() == [35, 65] and e.level.tolist() == [1, 0]
    assert find_edges(tr, threshold=1.0, hysteresis=0.0, min_glitch_ns=0).t_ns.tolist() == [15, 25, 35, 65]
    with pytest.raises(ParameterError):
        find_edges(tr, hysteresis=-1.0)


def _digital(t: list[int], lv: list[int]) -> ScopeTrace:
    return ScopeTrace("x", "saleae2-digital", ["D"], digital={"D": (np.array(t, np.int64), np.array(lv, np.uint8))})


def test_glitches_removed() -> None:
    # 27 µs pulses every 5 ms, a 200 ns high glitch between them and a 300 ns low glitch inside one
    t = [0, 1_000_000, 1_027_000, 3_000_000, 3_000_200, 6_000_000, 6_010_000, 6_010_300, 6_027_000]
    lv = [0, 1, 0, 1, 0, 1, 0, 1, 0]
    tr = _digital(t, lv)
    raw = extract_pulses(tr)
    assert raw.width_ns.tolist() == [27_000, 200, 10_000, 16_700]
    clean = extract_pulses(tr, min_glitch_ns=1_000)
    assert clean.start_ns.tolist() == [1_000_000, 6_000_000] and clean.width_ns.tolist() == [27_000, 27_000]
    # a glitch right after the record's start (initial low, 100 ns spike) is removed too
    tr2 = _digital([0, 50, 150, 1_000_000, 1_027_000], [0, 1, 0, 1, 0])
    assert extract_pulses(tr2, min_glitch_ns=500).start_ns.tolist() == [1_000_000]
    with pytest.raises(ParameterError):
        extract_pulses(tr, min_glitch_ns=-1)


def test_analog_glitch_removed() -> None:
    tr, rise, fall = noisy_square(3, n_pulses=5, sigma=0.05)
    t, v = tr.analog["CH1"]
    v = v.copy()
    v[300:303] = 3.3  # a 300 ns spike long before the first pulse
    tr.analog["CH1"] = (t, v)
    assert len(extract_pulses(tr)) == 6
    p = extract_pulses(tr, min_glitch_ns=1_000)
    assert len(p) == 5 and np.abs(p.start_ns - rise).max() < DT


def test_level_semantics_drops_cut_pulses() -> None:
    # the record starts high (inside a step) and ends high
    tr = _digital([0, 20_000, 5_000_000, 5_027_000, 10_000_000], [1, 0, 1, 0, 1])
    p = extract_pulses(tr)
    assert p.start_ns.tolist() == [5_000_000] and p.end_ns.tolist() == [5_027_000]
    assert p.semantics == "level" and p.channel == "D"
    assert list(p.to_pandas().columns) == ["start_ns", "end_ns", "width_ns"]


def test_start_end_semantics_thesis_fig_4_3a() -> None:
    # Steps every 5 ms; a 1 µs pulse at each step's start and end, T_e = 27 µs + k ns.
    # The record starts between a start and an end pulse, and one end pulse is missing.
    t: list[int] = [0]
    lv: list[int] = [0]
    te = []
    for k in range(10):
        s = 1_000_000 + k * 5_000_000
        e = s + 27_000 + k
        if k == 0:
            pulses = [e]  # the start pulse of step 0 came before the record
        elif k == 6:
            pulses = [s]  # the end pulse of step 6 is missing
        else:
            pulses = [s, e]
            te.append((s, e))
        for x in pulses:
            t += [x, x + 1_000]
            lv += [1, 0]
    p = extract_pulses(_digital(t, lv), semantics="start-end")
    assert list(zip(p.start_ns.tolist(), p.end_ns.tolist(), strict=True)) == te
    assert p.width_ns.tolist() == [27_000 + k for k in (1, 2, 3, 4, 5, 7, 8, 9)]
    with pytest.raises(ParameterError):
        extract_pulses(_digital(t, lv), semantics="middle")


def test_channel_choice() -> None:
    tr = read_scope(Path(__file__).parent / "data" / "scope" / "tektronix_mdo3014.csv")
    assert extract_pulses(tr).channel == "CH1"
    assert extract_pulses(tr, channel="D0").width_ns.tolist() == [26_000, 26_000]
    with pytest.raises(ParameterError, match="D7"):
        extract_pulses(tr, channel="D7")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 10**7), st.integers(1, 10**6)), min_size=1, max_size=40))
def test_level_pulses_roundtrip_through_saleae_csv(gaps_widths: list[tuple[int, int]]) -> None:
    from hiltime.io.scope import parse_scope
    from hiltime.synth.scope import pulse_transitions, write_saleae_digital

    starts, ends = [], []
    t = 10**9
    for gap, w in gaps_widths:
        t += gap
        starts.append(t)
        ends.append(t + w)
        t += w
    tt, lv = pulse_transitions(np.array(starts), np.array(ends), zero_ns=10**9 - 5)
    import io

    f = io.StringIO()
    write_saleae_digital(f, tt, lv)
    p = extract_pulses(parse_scope(f.getvalue().encode()))
    assert p.start_ns.tolist() == (np.array(starts) - (10**9 - 5)).tolist()
    assert p.width_ns.tolist() == [w for _, w in gaps_widths]


def test_synth_scope_csv_24k_rows_reads_fast(tmp_path: Path) -> None:
    from hiltime.synth.scope import pulse_transitions, write_saleae_digital

    rng = np.random.default_rng(7)
    s = 10**12 + np.cumsum(np.full(12_000, 5_000_000)) + rng.integers(0, 200_000, 12_000)
    e = s + 27_000 + rng.integers(-800, 800, 12_000)
    t, lv = pulse_transitions(s, e, zero_ns=10**12)
    path = tmp_path / "scope.csv"
    write_saleae_digital(path, t, lv)
    t0 = time.perf_counter()
    tr = read_scope(path)
    p = extract_pulses(tr)
    took = time.perf_counter() - t0
    assert tr.format == "saleae2-digital"
    assert np.array_equal(tr.digital["Channel 0"][0], t)
    assert np.array_equal(p.start_ns, s - 10**12) and np.array_equal(p.width_ns, e - s)
    assert took < 1.0


@pytest.mark.slow
def test_million_sample_analog_export_reads_in_seconds(tmp_path: Path) -> None:
    n = 1_000_000
    k = np.arange(n)
    level = ((k // 500) % 2) * 3.3
    path = tmp_path / "analog.csv"
    tt = -10_000_000 + k * 100  # ns
    whole, frac = np.divmod(np.abs(tt), 10**9)
    sign = np.where(tt < 0, "-", "")
    times = np.char.add(np.char.add(sign, np.char.mod("%d.", whole)), np.char.zfill(np.char.mod("%d", frac), 9))
    rows = np.char.add(np.char.add(times, ","), np.char.mod("%.6f", level + 0.01 * np.sin(k)))
    path.write_text("Time [s],Channel 0\n" + "\n".join(rows.tolist()) + "\n")
    t0 = time.perf_counter()
    tr = read_scope(path)
    p = extract_pulses(tr)
    took = time.perf_counter() - t0
    assert tr.format == "saleae2-analog" and tr.sample_interval_ns == 100
    assert np.array_equal(tr.analog["Channel 0"][0], tt)
    assert len(p) == 999 and np.all(np.abs(p.width_ns - 50_000) <= 100)
    assert took < 5.0


def _schmitt_reference(t: np.ndarray, v: np.ndarray, thr: float, hys: float) -> tuple[list[int], list[int], int]:
    """The Schmitt trigger sample by sample, as its docstring states it (a plain loop)."""
    keep = ~np.isnan(v)
    t, v = t[keep], v[keep]
    if v.size == 0:
        return [], [], 0
    fin = v[np.isfinite(v)]
    lo_v, hi_v = (float(fin.min()), float(fin.max())) if fin.size else (thr, thr)
    v = np.clip(v, min(lo_v, thr), max(hi_v, thr))
    up, down = thr + hys / 2, thr - hys / 2
    state = int(v[0] >= up) if (v[0] >= up or v[0] <= down) else int(v[0] >= thr)
    first, out_t, out_l = state, [], []
    for i in range(1, v.size):
        new = 1 if v[i] >= up else 0 if v[i] <= down else state
        if new == state:
            continue
        state = new
        j = i - 1  # the last sample on the old side of the threshold itself
        while j >= 0 and (v[j] >= thr if new else v[j] <= thr):
            j -= 1
        j = min(max(j, 0), v.size - 2)
        dv = v[j + 1] - v[j]
        frac = min(max((thr - v[j]) / dv if dv != 0 else 0.5, 0.0), 1.0)
        out_t.append(int(t[j] + np.rint(frac * float(t[j + 1] - t[j]))))
        out_l.append(new)
    return out_t, out_l, first


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.2, 0.45, 0.5, 0.52, 0.55, 0.8, 1.0, float("nan"), float("inf"), float("-inf")]), min_size=1, max_size=40),
       st.lists(st.integers(1, 9), min_size=40, max_size=40), st.sampled_from([0.45, 0.5, 0.52]), st.sampled_from([0.0, 0.1, 0.3]))
def test_schmitt_edges_agree_with_a_sample_by_sample_loop(vals: list[float], steps: list[int], thr: float, hys: float) -> None:
    from hiltime.io.scope.pulses import schmitt_edges

    v = np.array(vals)
    t = np.cumsum(steps[: v.size]).astype(np.int64)
    et, el, initial = schmitt_edges(t, v, thr, hys)
    rt, rl, rinit = _schmitt_reference(t, v, thr, hys)
    assert et.tolist() == rt and el.tolist() == rl and initial == rinit
