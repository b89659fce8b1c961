"""The report's TIMESYNC table says what the analyzer measured (the style of tests/test_report_content.py).

``captures/rig-mavlink-udp`` (a real rig run: the flight stack asks TIMESYNC once a second, the
simulator answers) analysed once by ``hiltime analyze`` (JSON, HTML, PDF).  Each cell of the table
"Clock: the flight stack's TIMESYNC against hiltime" is mapped to its JSON value by what its row
and column name, here, not by the report's code: TIMESYNC's drift and offset, hiltime's, their
difference and TIMESYNC's bounds, each within the printed rounding, in the HTML and in the PDF.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hiltime.cli import main
from test_report_content import UNKNOWN, _Tables, _value_unit, agrees, pdf_tables

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("report-timesync")]  # one analyze of a 30 s run, ~10 s CPU

ROOT = Path(__file__).resolve().parents[1]
CAPTION = "Clock: the flight stack's TIMESYNC against hiltime"
LABELS = {"exchanges (used)", "round trip, median", "drift", "offset"}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str, Path]:
    out = tmp_path_factory.mktemp("out")
    assert main(["analyze", str(ROOT / "captures" / "rig-mavlink-udp"), "--json", str(out / "s.json"),
                 "--html", str(out / "r.html"), "--pdf", str(out / "r.pdf"), "--quiet"]) == 0
    return json.loads((out / "s.json").read_text()), (out / "r.html").read_text(encoding="utf-8"), out / "r.pdf"


def _ppm(cell: str) -> str:
    assert cell.endswith(" ppm"), cell
    return cell[:-4].removeprefix("±")


def check_row(row: list[str], s: dict[str, Any]) -> None:
    """One row of the table against the summary ``s`` (cells: TIMESYNC, hiltime, difference, bound)."""
    sync, clock = s["protocol"]["timesync"], s["clock"]
    label, cells = row[0].strip(), [c.strip() for c in row[1:]]
    where = f"{label}: {cells}"
    if label == "exchanges (used)":
        assert cells[0] == f"{sync['exchanges']} ({sync['used']})", where
    elif label == "round trip, median":
        assert agrees(*_value_unit(cells[0])[:1], sync["round_trip_median_s"], _value_unit(cells[0])[1]), where
    elif label == "drift":
        ts, hil, diff, bound = cells
        assert agrees(_ppm(ts), sync["drift_ppm"]) and agrees(_ppm(hil), clock["drift_ppm"]), where
        assert agrees(_ppm(diff), sync["drift_ppm"] - clock["drift_ppm"]), where
        assert bound.startswith("±") and agrees(_ppm(bound), sync["resolution_ppm"]), where
    elif label == "offset":
        ts, hil, diff, bound = cells
        for printed, value in ((ts, sync["offset_s"]), (hil, clock["offset_s"]), (bound.removeprefix("±"), sync["offset_bound_s"])):
            number, scale = _value_unit(printed)
            assert agrees(number, value, scale), (where, printed)
        assert diff == "other clocks" and diff not in UNKNOWN, where  # the applications' clocks, not the captures'
    else:
        raise AssertionError(f"a row this test does not know: {where}")


def test_the_run_has_timesync_to_compare(run: tuple[dict[str, Any], str, Path]) -> None:
    """The case means something: exchanges were kept, hiltime's drift is the rig's emulated 120 ppm,
    TIMESYNC's is within its bound of it, and its offset is between other clocks than the captures'."""
    s = run[0]
    sync = s["protocol"]["timesync"]
    assert sync["used"] >= 10 and abs(s["clock"]["drift_ppm"] - 120.0) < 0.05
    assert abs(sync["drift_ppm"] - s["clock"]["drift_ppm"]) <= sync["resolution_ppm"]
    assert abs(sync["offset_s"]) > 1.0 > abs(s["clock"]["offset_s"])  # monotonic vs board time, epoch vs epoch
    assert 0 < sync["offset_bound_s"] <= s["sample_time_s"]


def test_html_table_equals_the_json(run: tuple[dict[str, Any], str, Path]) -> None:
    s, html, _ = run
    doc = _Tables()
    doc.feed(html)
    tables = dict(doc.tables)
    rows = tables[CAPTION]
    assert rows[0] == ["quantity", "TIMESYNC", "hiltime", "difference", "TIMESYNC bound"]
    assert {r[0] for r in rows[1:]} == LABELS
    for row in rows[1:]:
        check_row(row, s)
    # shown once: the other summary values no longer list protocol.timesync
    other = {r[0] for r in tables["Other summary values"][1:]}
    assert not any(k.startswith("protocol.timesync") for k in other) and "protocol.lockstep" in other


def test_pdf_table_equals_the_json(run: tuple[dict[str, Any], str, Path]) -> None:
    s, _, pdf = run
    tables = [rows for cap, rows in pdf_tables(pdf, {CAPTION: LABELS}) if cap.removesuffix(" (continued)") == CAPTION]
    assert tables
    rows = [r for t in tables for r in t]
    assert rows[0][:3] == ["quantity", "TIMESYNC", "hiltime"]
    body = [r for r in rows if r[0] in LABELS]
    assert sorted(r[0] for r in body) == sorted(LABELS)
    for row in body:
        check_row(row, s)
