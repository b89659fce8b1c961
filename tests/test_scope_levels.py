"""Analog scope exports with no threshold given: levels, hysteresis and glitch length from the signal itself.

Every trace here is built from a known pulse train (hiltime.synth.scope_analog:
offset levels, Gaussian noise, finite rise time, ringing, one- and two-sample
glitches, ADC quantisation) and written in the layout of each supported analog
format, so the true execution times are known to the nanosecond.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.cli import main
from hiltime.errors import AnalysisError
from hiltime.io.scope import ScopeTrace, extract_pulses, find_edges, parse_scope
from hiltime.io.scope.levels import find_levels, measure_levels
from hiltime.synth.scope_analog import (
    ANALOG_FORMATS,
    analog_export,
    analog_gpio,
    default_channel,
    pulse_train,
)

ROOT = Path(__file__).resolve().parents[1]
PERIOD = 5_000_000  # a control step every 5 ms
RATES = (250_000, 1_000_000, 2_000_000)  # samples per second
DUTIES = (0.005, 0.05, 0.5)


def gpio(interval: int, width: int, count: int = 12, seed: int = 0, **kw: object) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    s, e = pulse_train(PERIOD, width, count, first_ns=1_300_000, jitter_ns=width // 20, seed=seed)
    n = (count * PERIOD + 2_000_000) // interval
    opts: dict[str, object] = {"low": 0.2, "high": 3.45, "noise_v": 0.04, "ring": 0.25, "glitches": 8, "quantum_v": 0.013, "seed": seed}
    opts.update(kw)
    t, v = analog_gpio(s, e, interval_ns=interval, n=n, t0_ns=-500_000, **opts)  # type: ignore[arg-type]
    return s, e, t, v


CASES = [(fmt, duty, RATES[(i + j) % len(RATES)]) for i, fmt in enumerate(ANALOG_FORMATS) for j, duty in enumerate(DUTIES)]


@pytest.mark.parametrize(("fmt", "duty", "rate"), CASES)
def test_execution_time_within_two_samples_with_no_threshold(fmt: str, duty: float, rate: int) -> None:
    interval = 10**9 // rate
    s, e, t, v = gpio(interval, int(PERIOD * duty), seed=len(fmt))
    tr = parse_scope(analog_export(fmt, t, v), f"{fmt}.csv")
    p = extract_pulses(tr, channel=default_channel(fmt))
    truth = e - s
    assert len(p) == truth.size  # no glitch, ringing or noise became a pulse; none was lost
    assert abs(float(np.median(p.width_ns)) - float(np.median(truth))) <= 2 * interval
    assert np.abs(p.width_ns - truth).max() <= 2 * interval
    # the pulses are where they were (formats differ only in their time zero)
    d = p.start_ns - s
    assert np.abs(d - np.median(d)).max() <= 2 * interval


def test_the_papers_case_27us_every_5ms_at_one_msps() -> None:
    """The issue's trace: before, the threshold landed on the low level (thousands of "pulses", T_e ~2 µs)."""
    s, e, t, v = gpio(1000, 27_000, count=40, seed=5)
    tr = ScopeTrace("gpio.csv", "rigol", ["CH1"], analog={"CH1": (t, v)}, sample_interval_ns=1000)
    p = extract_pulses(tr)
    assert len(p) == 40 and abs(np.median(p.width_ns) - np.median(e - s)) <= 200
    edges = find_edges(tr)
    assert edges.levels is not None and abs(edges.levels.low - 0.2) < 0.03 and abs(edges.levels.high - 3.45) < 0.03
    assert abs(edges.threshold - 1.825) < 0.03 and edges.min_glitch_ns == 2500 and edges.glitches == 8  # type: ignore[operator]
    # the percentile rule this replaces put the threshold on the low level:
    p5, p95 = np.percentile(v, [5, 95])
    assert (p5 + p95) / 2 < 0.5


def _trace(v: np.ndarray) -> ScopeTrace:
    t = np.arange(v.size, dtype=np.int64) * 1000
    return ScopeTrace("odd.csv", "rigol", ["CH1"], analog={"CH1": (t, v)}, sample_interval_ns=1000)


rng = np.random.default_rng(3)
NO_LEVELS = {
    "sine": 1.65 + 1.65 * np.sin(np.arange(20_000) * 2 * np.pi / 1000),
    "triangle": 3.3 * np.abs(((np.arange(20_000) / 500.0) % 2) - 1),
    "noise": rng.normal(1.0, 0.3, 20_000),
    "flat": np.full(20_000, 3.3) + rng.normal(0, 0.01, 20_000),
}


@pytest.mark.parametrize("kind", NO_LEVELS)
def test_trace_without_two_clear_levels_is_refused(kind: str) -> None:
    tr = _trace(NO_LEVELS[kind])
    with pytest.raises(AnalysisError, match=r"odd.csv: channel 'CH1': no two clear signal levels .*--threshold"):
        extract_pulses(tr)
    extract_pulses(tr, threshold=1.65)  # a threshold given is used as it is


def test_refusal_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "sine.csv"
    f.write_bytes(analog_export("saleae2-analog", np.arange(20_000, dtype=np.int64) * 1000, NO_LEVELS["sine"]))
    assert main(["scopeinfo", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hiltime: error: ") and err.count("\n") == 1 and "no two clear signal levels" in err
    assert main(["scopeinfo", str(f), "--threshold", "1.65", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pulses"]["count"] == 19
    for bad, what in ((["--threshold", "nan"], "--threshold"), (["--hysteresis", "-1"], "--hysteresis"),
                      (["--min-glitch", "inf"], "--min-glitch"), (["--min-glitch", "5s"], "--min-glitch")):
        assert main(["scopeinfo", str(f), *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"hiltime: error: {what}") and err.count("\n") == 1


def test_digital_channels_keep_every_edge() -> None:
    # A 100 ns pulse on a logic analyzer is real data: no automatic glitch removal on digital channels.
    tr = ScopeTrace("d.csv", "saleae2-digital", ["D"], digital={"D": (np.array([0, 1000, 1100, 9000, 9027]), np.array([0, 1, 0, 1, 0], np.uint8))})
    assert extract_pulses(tr).width_ns.tolist() == [100, 27]


def test_scopeinfo_reports_levels_and_glitches(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    s, e, t, v = gpio(1000, 27_000, seed=2)
    f = tmp_path / "tek.csv"
    f.write_bytes(analog_export("tektronix", t, v))
    assert main(["scopeinfo", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    c = d["channels"][0]
    assert c["levels_v"] == pytest.approx([0.2, 3.45], abs=0.03) and c["glitches_removed"] == 8
    assert d["pulses"]["count"] == 12 and d["pulses"]["width"]["median_s"] == pytest.approx(np.median(e - s) / 1e9, abs=2e-6)
    assert main(["scopeinfo", str(f)]) == 0
    out = capsys.readouterr().out
    assert "levels 0.195 / 3.445 V" in out and "threshold 1.820 V" in out and "8 glitch(es) under 2.500 us removed" in out


@settings(max_examples=40, deadline=None)
@given(low=st.floats(-1.0, 1.0), swing=st.floats(0.5, 12.0), noise=st.floats(0.0, 0.05), duty=st.floats(0.003, 0.6), seed=st.integers(0, 99))
def test_levels_of_any_two_level_signal(low: float, swing: float, noise: float, duty: float, seed: int) -> None:
    """Whatever the offset, swing, noise and duty cycle, the levels are found within a few noise deviations."""
    g = np.random.default_rng(seed)
    n = 20_000
    high = (np.arange(n) % 2000) < max(int(2000 * duty), 2)
    v = np.where(high, low + swing, low) + g.normal(0, noise * swing, n)
    lv = find_levels(v)
    assert lv is not None
    tol = 5 * noise * swing + 1e-9
    assert abs(lv.low - low) <= tol and abs(lv.high - (low + swing)) <= tol
    assert lv.noise <= 2 * noise * swing + 1e-9 and 0.1 * lv.swing <= lv.hysteresis <= 0.5 * lv.swing


def test_measure_levels_says_why() -> None:
    lv = measure_levels(NO_LEVELS["sine"])
    assert lv is not None and lv.problem() is not None and "sine" not in (lv.problem() or "")
    assert "noise deviations" in (lv.problem() or "") or "between the levels" in (lv.problem() or "")
    assert measure_levels([1.0, 2.0]) is None


@pytest.fixture(scope="module")
def analog_pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, int]:
    """A simulated capture pair whose scope.csv is replaced by a 1.2 s analog window at 500 kS/s."""
    d = tmp_path_factory.mktemp("analogpair")
    assert main(["simulate", str(ROOT / "rigs/loopback.toml"), "--rounds", "600", "--seed", "4", "--out", str(d), "--force", "--quiet"]) == 0
    from hiltime.io.scope import read_scope

    dig = extract_pulses(read_scope(d / "scope.csv"))
    w0, w1 = 800_000_000, 2_000_000_000  # the window, in scope time
    keep = (dig.start_ns > w0 + 50_000) & (dig.end_ns < w1 - 50_000)
    interval = 2000
    t, v = analog_gpio(dig.start_ns[keep], dig.end_ns[keep], interval_ns=interval, n=(w1 - w0) // interval, t0_ns=w0,
                       low=0.05, high=3.3, noise_v=0.03, ring=0.2, glitches=20, quantum_v=0.013, seed=9)
    (d / "scope.csv").write_bytes(analog_export("rigol", t, v))
    return d, float(np.median(dig.width_ns[keep])), interval


def test_analyze_measures_execution_time_on_an_analog_export(analog_pair: tuple[Path, float, int], tmp_path: Path) -> None:
    d, truth, interval = analog_pair
    js = tmp_path / "s.json"
    assert main(["analyze", str(d), "--json", str(js), "--no-validate", "--quiet"]) == 0
    s = json.loads(js.read_text())
    assert abs(s["exec_s"]["median"] * 1e9 - truth) <= 2 * interval
    assert s["warnings"] == []  # glitches, ringing and noise are what a scope shows: nothing doubtful
    assert any(n.startswith("scope.csv: channel 'CH1': levels 0.0") and "glitch(es) shorter than 5 us removed" in n
               for n in s["notes"])  # how the analog channel was read is in the notes
    # the options scopeinfo has are accepted by analyze too (old names kept), and checked
    js2 = tmp_path / "s2.json"
    assert main(["analyze", str(d), "--json", str(js2), "--no-validate", "--quiet", "--channel", "CH1", "--scope-format", "rigol",
                 "--threshold", "1.7", "--hysteresis", "0.4", "--min-glitch", "5us", "--scope-semantics", "level"]) == 0
    assert abs(json.loads(js2.read_text())["exec_s"]["median"] * 1e9 - truth) <= 2 * interval


@pytest.mark.parametrize("cmd", ["analyze", "fit", "diagnose"])
def test_scope_options_checked_at_the_edge(cmd: str, analog_pair: tuple[Path, float, int], capsys: pytest.CaptureFixture[str]) -> None:
    d = analog_pair[0]
    for bad, what in ((["--threshold", "inf"], "--threshold"), (["--min-glitch", "soon"], "--min-glitch")):
        assert main([cmd, str(d), *bad, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"hiltime: error: {what}" in err and "Traceback" not in err
    # a wrong channel is named by the scope reader, through the same options
    assert main([cmd, str(d), "--channel", "CH9", "--quiet"]) == 2
    assert "no channel 'CH9'" in capsys.readouterr().err


def test_docstring_examples_hold() -> None:
    import doctest

    from hiltime.io.scope import levels
    from hiltime.synth import scope_analog

    for mod in (levels, scope_analog):
        res = doctest.testmod(mod)
        assert res.failed == 0 and res.attempted > 0, mod.__name__


def test_scope_rows_out_of_time_order_are_named_in_the_summary(analog_pair: tuple[Path, float, int], tmp_path: Path) -> None:
    import shutil

    d, truth, interval = analog_pair
    e = tmp_path / "run"
    shutil.copytree(d, e)
    lines = (d / "scope.csv").read_bytes().split(b"\n")
    head, body = lines[:2], [x for x in lines[2:] if x]  # rigol: names and units rows
    k = len(body) // 2
    (e / "scope.csv").write_bytes(b"\n".join([*head, *body[k:], *body[:k]]) + b"\n")
    js = tmp_path / "s.json"
    assert main(["analyze", str(e), "--json", str(js), "--no-validate", "--quiet"]) == 0
    s = json.loads(js.read_text())
    assert any("rows out of time order" in w and "sorted by time" in w for w in s["warnings"])
    assert abs(s["exec_s"]["median"] * 1e9 - truth) <= 2 * interval


@settings(max_examples=30, deadline=None)
@given(low=st.floats(-0.5, 0.5), swing=st.floats(1.0, 5.0), noise=st.floats(0.0, 0.03), duty=st.floats(0.005, 0.5),
       interval=st.sampled_from([500, 1000, 2000, 4000]), ring=st.floats(0.0, 0.3), glitches=st.integers(0, 6),
       seed=st.integers(0, 10**6))
def test_any_pulse_train_with_no_threshold(low: float, swing: float, noise: float, duty: float, interval: int, ring: float,
                                           glitches: int, seed: int) -> None:
    """End to end, whatever the offset, swing, noise, duty cycle, rate, ringing and glitches: every pulse, within 2 samples."""
    width = int(PERIOD * duty)
    s, e, t, v = gpio(interval, width, count=8, seed=seed, low=low, high=low + swing, noise_v=noise * swing, ring=ring,
                      glitches=glitches, quantum_v=swing / 200)
    p = extract_pulses(ScopeTrace("h.csv", "rigol", ["CH1"], analog={"CH1": (t, v)}, sample_interval_ns=interval))
    assert len(p) == s.size
    assert np.abs(p.width_ns - (e - s)).max() <= 2 * interval
