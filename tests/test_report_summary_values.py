"""The report's tables carry the summary's values, each in its stated unit, beside the right label.

Every expected string here is worked out by hand from the summary given (the value scaled to
the unit the table names, 4 significant digits): a swapped label, a wrong unit threshold or a
dropped sign shows as a different string.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import pytest

from hiltime.errors import ParameterError
from hiltime.report.data import REQUIRED_COLUMNS, ReportData
from hiltime.report.summary import MAX_STEPS, UNKNOWN, Table, summary_tables


def _rounds(n: int = 0) -> pd.DataFrame:
    return pd.DataFrame({c: [0] * n for c in REQUIRED_COLUMNS}).assign(round=list(range(n)))


def _data(summary: dict[str, Any], rounds: pd.DataFrame | None = None) -> ReportData:
    return ReportData("t", "echo-rig", {}, summary, _rounds() if rounds is None else rounds, {}, None, [])


def _tables(summary: dict[str, Any], rounds: pd.DataFrame | None = None) -> dict[str, Table]:
    return {t.caption: t for t in summary_tables(_data(summary, rounds))}


SUMMARY: dict[str, Any] = {
    "rounds": 12000,
    "sample_time_s": 0.005,
    "clock": {"drift_ppm": -123.4567891, "offset_s": 0.001234567891,
              "steps": [{"round": 5210, "size_s": 0.0021}, {"round": 7000, "size_s": -0.00035},
                        {"round": 9000, "size_s": 0.0}]},
    "delivery_s": {"median": 0.000812, "mean": 0.0008456, "p99": 0.0012, "max": 0.00150},
    "roundtrip_s": {"median": 0.0112, "mean": 0.01135, "p99": 0.0151, "max": 1.25},
    "queue_s": {"controller": {"median": 0.0, "mean": 0.0021, "p99": 0.0049, "max": 0.00499},
                "plant": {"median": 0.003, "mean": 0.0031, "p99": 0.004, "max": 0.0045}},
    "exec_s": {"median": 0.000312, "mean": 0.000318, "p99": 0.000405, "max": 0.000998},
    "counts": {"wire_loss_fwd": 3, "wire_loss_rev": 5, "controller_buffer_drops": 7,
               "plant_buffer_drops": 11, "controller_empty_reads": 13, "plant_empty_reads": 17},
}


def test_run_and_clock_tables_carry_the_summary_in_their_units() -> None:
    t = _tables(SUMMARY)
    assert t["Run"].header == ("quantity", "value")
    assert list(t["Run"].rows) == [("rig", "echo-rig"), ("plant rounds", "12000"), ("sample time T_s", "5 ms")]
    clock = t["Clock (controller against plant)"]
    assert clock.header == ("quantity", "value")
    assert list(clock.rows) == [
        ("drift", "-123.457 ppm"),  # 6 significant digits
        ("offset", "0.0012345679 s"),  # 8 significant digits
        ("clock steps", "3"),
        ("  step at round 5210", "+2.1 ms"),
        ("  step at round 7000", "-0.35 ms"),
        ("  step at round 9000", "0 ms"),  # no sign on a zero step
    ]


def test_unknown_clock_and_sample_time_read_unknown() -> None:
    t = _tables({"clock": {"drift_ppm": None, "offset_s": float("nan"), "steps": [{"size_s": None}]}})
    assert dict(t["Run"].rows)["sample time T_s"] == UNKNOWN
    assert dict(t["Run"].rows)["plant rounds"] == "0"  # not in the summary: the rounds table's length
    rows = dict(t["Clock (controller against plant)"].rows)
    assert rows["drift"] == UNKNOWN and rows["offset"] == UNKNOWN
    assert rows[f"  step at round {UNKNOWN}"] == UNKNOWN
    assert _tables({}, _rounds(3))["Run"].rows[1] == ("plant rounds", "3")


@pytest.mark.parametrize("n", [MAX_STEPS - 1, MAX_STEPS, MAX_STEPS + 1, MAX_STEPS + 5])
def test_steps_beyond_the_limit_are_counted_not_listed(n: int) -> None:
    steps = [{"round": 10 * i, "size_s": 0.001 * (i + 1)} for i in range(n)]
    rows = _tables({"clock": {"steps": steps}})["Clock (controller against plant)"].rows
    listed = [r for r in rows if r[0].startswith("  step at round")]
    assert len(listed) == min(n, MAX_STEPS)
    assert listed[-1] == (f"  step at round {10 * (len(listed) - 1)}", f"+{len(listed)} ms")
    assert ("clock steps", str(n)) in rows
    more = [r for r in rows if r[0].startswith("  …")]
    assert more == ([(f"  … and {n - MAX_STEPS} more steps", "")] if n > MAX_STEPS else [])


def test_latency_rows_are_in_order_with_their_symbols_units_and_values() -> None:
    lat = _tables(SUMMARY)["Latency statistics"]
    assert lat.header == ("quantity", "median", "mean", "p99", "max", "unit")
    assert list(lat.rows) == [
        ("Delivery time T_d", "0.812", "0.8456", "1.2", "1.5", "ms"),  # the row's largest value picks the unit
        ("Round-trip time T_r", "0.0112", "0.01135", "0.0151", "1.25", "s"),
        ("Queuing, controller buffer D_q1", "0", "2.1", "4.9", "4.99", "ms"),
        ("Queuing, plant buffer D_q2", "3", "3.1", "4", "4.5", "ms"),
        ("Execution time T_e", "312", "318", "405", "998", "µs"),
    ]
    no_scope = _tables(dict(SUMMARY, exec_s=None))["Latency statistics"].rows[-1]
    assert no_scope == ("Execution time T_e", UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN, "")  # no unit, no numbers


def test_the_unit_switches_at_one_millisecond_and_one_second() -> None:
    def row(top: float) -> tuple[str, ...]:
        return _tables({"delivery_s": {"median": top / 2, "max": top}})["Latency statistics"].rows[0]

    assert row(0.000999)[1:] == ("499.5", UNKNOWN, UNKNOWN, "999", "µs")
    assert row(0.001)[1:] == ("0.5", UNKNOWN, UNKNOWN, "1", "ms")
    assert row(0.999)[1:] == ("499.5", UNKNOWN, UNKNOWN, "999", "ms")
    assert row(1.0)[1:] == ("0.5", UNKNOWN, UNKNOWN, "1", "s")
    assert row(-0.002)[1:] == ("-1", UNKNOWN, UNKNOWN, "-2", "ms")  # the size, not the sign, picks it
    only_none = _tables({"delivery_s": {"median": None}})["Latency statistics"].rows[0]
    assert only_none[1:5] == (UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN)


def test_extra_statistics_get_their_own_column_in_the_row_unit() -> None:
    s = dict(SUMMARY, delivery_s={**SUMMARY["delivery_s"], "p50": 0.0008, "p90": 0.0009})
    lat = _tables(s)["Latency statistics"]
    assert lat.header == ("quantity", "median", "mean", "p99", "max", "unit", "other")
    assert lat.rows[0] == ("Delivery time T_d", "0.812", "0.8456", "1.2", "1.5", "ms", "p50 0.8, p90 0.9")
    assert lat.rows[1][-1] == "" and len(lat.rows[1]) == 7


def test_counts_are_under_their_own_labels() -> None:
    counts = _tables(dict(SUMMARY, counts={**SUMMARY["counts"], "reordered": 2, "stale": None}))["Counts"]
    assert counts.header == ("event", "count")
    assert list(counts.rows) == [
        ("Lost on the wire, plant → controller", "3"),
        ("Lost on the wire, controller → plant", "5"),
        ("Dropped at the full controller buffer", "7"),
        ("Dropped at the full plant buffer", "11"),
        ("Controller read an empty buffer", "13"),
        ("Plant read an empty buffer", "17"),
        ("reordered", "2"),
        ("stale", UNKNOWN),
    ]
    unknown = _tables({"counts": {"wire_loss_fwd": 0}})["Counts"]
    assert unknown.rows[0] == ("Lost on the wire, plant → controller", "0")
    assert all(v == UNKNOWN for _, v in unknown.rows[1:])


def test_other_summary_keys_are_listed_with_seconds_in_a_unit() -> None:
    s = dict(SUMMARY, payload_layout="round+seq", layout_unknown=[], warnings=["a", "b"], valid=True,
             edge={"skipped_s": 0.25, "first_round": 3, "gap": {"late_s": 2.5, "ratio": 0.123456}},
             lead_s=0.0000042, near_s=0.00099994999, sources={"plant": "p.pcap"}, notes=["n"], n=None)
    other = _tables(s)["Other summary values"]
    assert other.header == ("key", "value")
    assert list(other.rows) == [
        ("payload_layout", "round+seq"),
        ("layout_unknown", "none"),  # known to be empty
        ("warnings", "a, b"),
        ("valid", "True"),
        ("edge.skipped_s", "250 ms"),
        ("edge.first_round", "3"),
        ("edge.gap.late_s", "2.5 s"),
        ("edge.gap.ratio", "0.1235"),
        ("lead_s", "4.2 µs"),
        ("near_s", "999.9 µs"),  # 999.94999 µs: rounds down only at exactly 1e6 µs per s
        ("n", UNKNOWN),
    ]
    # a group whose own key ends in _s holds seconds all the way down; a flag in it is no time
    nested = _tables({"stall_s": {"longest": 0.04, "seen": True, "n": 3}})["Other summary values"]
    assert list(nested.rows) == [("stall_s.longest", "40 ms"), ("stall_s.seen", "True"), ("stall_s.n", "3 s")]
    assert "Other summary values" not in _tables(SUMMARY)


def test_report_data_refuses_rounds_and_clock_it_cannot_draw() -> None:
    ok = _rounds(2)
    with pytest.raises(ParameterError, match=r"^ReportData\.rounds: missing column\(s\) T_d, stale$"):
        ReportData("t", "r", {}, {}, ok.drop(columns=["T_d", "stale"]), {}, None, [])
    with pytest.raises(ParameterError, match=r"^ReportData\.rounds: column 'round' has unknown values$"):
        ReportData("t", "r", {}, {}, ok.assign(round=pd.array([0, None], dtype="Int64")), {}, None, [])
    t = np.array([0, 1], np.int64)
    with pytest.raises(ParameterError, match="without offset_ns"):
        ReportData("t", "r", {}, {}, ok, {"t_ref_ns": t, "fit_offset_ns": t}, None, [])
    with pytest.raises(ParameterError, match="without fit_offset_ns"):
        ReportData("t", "r", {}, {}, ok, {"t_ref_ns": t, "offset_ns": t}, None, [])
    with pytest.raises(ParameterError, match="fit_offset_ns and t_ref_ns differ"):
        ReportData("t", "r", {}, {}, ok, {"t_ref_ns": t, "offset_ns": t, "fit_offset_ns": t[:1]}, None, [])
    with pytest.raises(ParameterError, match="offset_ns and t_ref_ns differ"):
        ReportData("t", "r", {}, {}, ok, {"offset_ns": t}, None, [])
    ReportData("t", "r", {}, {}, ok, {"t_ref_ns": t, "offset_ns": t, "fit_offset_ns": t}, None, [])


def test_report_data_refuses_ns_columns_that_are_no_int64_ns() -> None:
    ok = _rounds(2)
    with pytest.raises(ParameterError, match=r"^ReportData\.rounds: column 'T_d' holds -1; unknown is pd\.NA"):
        ReportData("t", "r", {}, {}, ok.assign(T_d=[3, -1]), {}, None, [])
    with pytest.raises(ParameterError, match=r"^ReportData\.rounds: column 'D_q1' is float64, not int64 ns$"):
        ReportData("t", "r", {}, {}, ok.assign(D_q1=[0.5, 1.0]), {}, None, [])
    # a column with nothing known may be of any dtype
    ReportData("t", "r", {}, {}, ok.assign(D_q1=[np.nan, np.nan]), {}, None, [])
    with pytest.raises(ParameterError, match=r"^ReportData\.ns: 'fate' is not a nanosecond column \(t_PO, "):
        ReportData("t", "r", {}, {}, ok, {}, None, []).ns("fate")  # type: ignore[arg-type]


def test_report_data_columns_read_back_with_unknowns_as_nan() -> None:
    r = _rounds(4)
    r["T_d"] = pd.array([5, None, None, 7], dtype="Int64")
    r["stale"] = pd.array([True, None, False, True], dtype="boolean")
    r["fate"] = ["applied", "lost_fwd", "applied", "unknown"]
    r["round"] = [10, 11, 12, 13]
    d = ReportData("t", "r", {}, {"sample_time_s": 0.0050000004}, r, {}, None, [])
    assert d.n_rounds == 4
    assert d.sample_time_ns == 5_000_000  # rounded, not truncated from 4_999_999.99...
    assert ReportData("t", "r", {}, {"sample_time_s": 0.0049999996}, r, {}, None, []).sample_time_ns == 5_000_000
    assert _data({}).sample_time_ns is None
    assert d.round_numbers().tolist() == [10.0, 11.0, 12.0, 13.0]
    assert d.round_numbers().dtype == np.float64
    got = d.ns("T_d")
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [5.0, np.nan, np.nan, 7.0])
    plain = ReportData("t", "r", {}, {}, r.assign(T_d=np.array([2, 3, 0, 4], np.int64)), {}, None, []).ns("T_d")
    assert plain.dtype == np.float64 and plain.tolist() == [2.0, 3.0, 0.0, 4.0]
    assert d.flag("stale").tolist() == [True, False, False, True]
    assert d.flag("stale").dtype == np.bool_
    assert d.fate_is("applied").tolist() == [True, False, True, False]
    assert d.fate_is("lost_fwd", "unknown").tolist() == [False, True, False, True]
