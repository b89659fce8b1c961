"""The report's first page: findings in sentences that carry the summary's numbers, one key table."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hiltime.report import render_html
from hiltime.report.example import example_report_data
from hiltime.report.findings import PARTS, findings, key_figures, latency_shares, rounded_percent

PCT = re.compile(r"(\d+\.\d) %")


def _by_topic(data):  # type: ignore[no-untyped-def]
    return {f.topic: f for f in findings(data)}


@pytest.fixture(scope="module")
def data():  # type: ignore[no-untyped-def]
    return example_report_data(6_000, drift_ppm=-250.0, seed=4)


def test_drift_sentence_carries_the_summary_drift_and_its_slip_period(data) -> None:  # type: ignore[no-untyped-def]
    f = _by_topic(data)["clock"]
    drift = data.summary["clock"]["drift_ppm"]
    printed = re.search(r"drift ([−+-]\d+\.\d{3}) ppm", f.text)
    assert printed is not None
    assert float(printed.group(1).replace("−", "-")) == round(drift, 3)
    assert "slower" in f.text  # negative drift: the controller's clock is the slow one
    # the loops slip one sample period every T_s/|drift| (the thesis' sawtooth period)
    period = re.search(r"every T_s/\|drift\| = ([\d.]+) s \((\d+) rounds\)", f.text)
    assert period is not None
    ts = data.summary["sample_time_s"]
    assert float(period.group(1)) == pytest.approx(ts / abs(drift * 1e-6), rel=1e-3)
    assert int(period.group(2)) == pytest.approx(1e6 / abs(drift), abs=1)


def test_positive_drift_reads_faster_with_empty_reads() -> None:
    d = example_report_data(3_000, drift_ppm=120.0, seed=1)
    f = _by_topic(d)["clock"]
    assert "faster" in f.text and "empty" in f.text
    assert f"{d.summary['clock']['drift_ppm']:+.3f}".replace("-", "−") in f.text


def test_latency_shares_add_up_and_equal_the_round_means(data) -> None:  # type: ignore[no-untyped-def]
    f = _by_topic(data)["latency"]
    printed = [float(x) for x in PCT.findall(f.text)]
    assert len(printed) == len(PARTS)
    assert sum(printed) == pytest.approx(100.0, abs=1e-9)
    # the same shares from the round table by hand (T_r = T_e + T_d + D_q1 + D_q2, Eq. 3.2)
    r = data.rounds
    ok = r[["T_r", "T_e", "T_d", "D_q1", "D_q2"]].notna().all(axis=1)
    means = {c: float(r.loc[ok, c].astype(float).mean()) for c in PARTS}
    total = sum(means.values())
    for c, share in f.numbers["shares_pct"].items():
        assert share == pytest.approx(100 * means[c] / total, abs=0.051)
    median_ms = data.summary["roundtrip_s"]["median"] * 1e3
    assert f"{median_ms:.3f} ms (median" in f.text


def test_without_scope_execution_is_what_the_round_trip_leaves() -> None:
    d = example_report_data(3_000, drift_ppm=-80.0, seed=2, missing=("scope",))
    shares = latency_shares(d)
    assert shares is not None
    means, n, measured = shares
    assert not measured and n > 0
    f = _by_topic(d)["latency"]
    assert "no scope" in f.text
    assert sum(float(x) for x in PCT.findall(f.text)) == pytest.approx(100.0)


def test_event_sentence_carries_every_count(data) -> None:  # type: ignore[no-untyped-def]
    f = _by_topic(data)["events"]
    counts = data.summary["counts"]
    assert f"{counts['controller_buffer_drops']} dropped at the full controller buffer" in f.text
    assert f"{counts['controller_empty_reads']} empty reads by the controller" in f.text
    assert f"{counts['wire_loss_fwd']} lost on the wire plant → controller" in f.text
    assert f.numbers == {k: counts[k] for k in f.numbers}


def test_without_controller_capture_the_unknowns_are_said() -> None:
    d = example_report_data(2_000, drift_ppm=-80.0, seed=3, missing=("controller",))
    by = _by_topic(d)
    assert "drift is unknown" in by["clock"].text
    assert "unknown dropped at the full controller buffer" in by["events"].text
    assert "cannot be told" in by["events"].text


def test_model_and_control_sentences_from_the_summary() -> None:
    d = example_report_data(2_000, drift_ppm=-80.0, seed=3)
    d.summary["validation"] = {"gap": 0.0734, "replay": {"agreement": {"T_r": 0.987}},
                               "gap_terms": {"ks:d_fwd": 0.31, "ks:T_r": 0.02, "tail:T_e": 0.12, "count:x": 0.0}}
    d.summary["diagnosis"] = {"steps": [{"explanation": "a delivery spike of 3.1 ms every 4 s on eth1."}],
                              "where": {"sentence": "Nothing else remains."}}
    d.summary["control"] = {"pulses": 7, "latency_samples": [1.0, 2.5], "mae_rise_time_s": 0.00123,
                            "mae_overshoot_pct": 2.34}
    d.summary["warnings"] = ["plant.pcap: 3 records truncated"]
    by = _by_topic(d)
    m = by["model"].text
    assert "does not fully explain" in m and "gap 0.073" in m and "98.7 %" in m
    assert "ks:d_fwd 0.310, tail:T_e 0.120, ks:T_r 0.020" in m
    assert "Diagnosis: A delivery spike of 3.1 ms every 4 s on eth1." in m and "Nothing else remains." in m
    c = by["control"].text
    assert "7 roll pulses" in c and "1.23 ms" in c and "2.3 %" in c and "1.00 to 2.50 samples" in c
    assert "plant.pcap: 3 records truncated" in by["warnings"].text
    d.summary["validation"]["gap"] = 0.004
    d.summary.pop("diagnosis")
    assert "explains the measurement: validation gap 0.004" in _by_topic(d)["model"].text


def test_key_table_has_fixed_units(data) -> None:  # type: ignore[no-untyped-def]
    t = key_figures(data)
    units = {row[0]: row[2] for row in t.rows}
    assert units["round-trip time T_r"] == "ms" and units["delivery time T_d (both ways)"] == "µs"
    assert units["clock drift"] == "ppm" and units["execution time T_e"] == "µs"
    row = dict((r[0], r[1]) for r in t.rows)
    rt = data.summary["roundtrip_s"]
    assert row["round-trip time T_r"] == (f"median {rt['median'] * 1e3:.3f} · p99 {rt['p99'] * 1e3:.3f} · "
                                          f"max {rt['max'] * 1e3:.3f}")


def test_html_starts_with_the_findings_and_ends_with_the_appendix(tmp_path: Path, data) -> None:  # type: ignore[no-untyped-def]
    text = render_html(data, tmp_path / "r.html").read_text(encoding="utf-8")
    assert text.index("Findings") < text.index("Key figures") < text.index("<figure") < text.index('id="appendix"')
    assert text.index("Latency statistics") > text.index('id="appendix"')


@given(st.lists(st.floats(0.0, 1e9, allow_nan=False), min_size=1, max_size=6))
def test_rounded_percent_adds_to_100(parts: list[float]) -> None:
    pct = rounded_percent(dict(enumerate(parts)))
    if sum(parts) > 0:
        assert round(sum(pct.values()), 6) == 100.0
        total = sum(parts)
        assert all(abs(pct[i] - 100 * p / total) < 0.1 + 1e-9 for i, p in enumerate(parts))
    assert all(np.isfinite(v) for v in pct.values())
