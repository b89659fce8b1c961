"""No text of the PDF report overlaps other text, on any page (read back with pdfplumber).

A text box is a run of consecutive characters on one baseline (or one column, for rotated
axis labels): one text object as drawn.  Two boxes that intersect by more than a hair are
an overlap.  A planted overlap proves the check sees one.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from hiltime.cli import main
from hiltime.report import build_figures, render_pdf
from hiltime.report.example import example_report_data

pdfplumber = pytest.importorskip("pdfplumber", reason="pdfplumber is in the test extras (pyproject.toml)")

CAPTURES = Path(__file__).resolve().parents[1] / "captures"
#: Boxes may touch: kerning and ascenders reach this far (points) into a neighbour.
PAD_PT = 0.6


def text_boxes(page: Any) -> list[dict[str, Any]]:
    """The page's text objects as boxes: consecutive characters on one line (or one column)."""
    boxes: list[dict[str, Any]] = []
    prev: dict[str, Any] | None = None
    for c in page.chars:
        if prev is not None and boxes:
            same_line = (c["upright"] and prev["upright"] and abs(c["top"] - prev["top"]) < 0.05
                         and c["x0"] >= prev["x0"] - 0.05)
            same_col = not c["upright"] and not prev["upright"] and abs(c["x0"] - prev["x0"]) < 0.05
            if same_line or same_col:
                b = boxes[-1]
                b.update(x0=min(b["x0"], c["x0"]), x1=max(b["x1"], c["x1"]),
                         top=min(b["top"], c["top"]), bottom=max(b["bottom"], c["bottom"]), text=b["text"] + c["text"])
                prev = c
                continue
        boxes.append({k: c[k] for k in ("x0", "x1", "top", "bottom", "text")})
        prev = c
    return [b for b in boxes if b["text"].strip()]


def overlaps(path: Path) -> list[tuple[int, str, str]]:
    """(page, text, text) for every two text boxes that intersect."""
    found = []
    with pdfplumber.open(path) as pdf:
        for number, page in enumerate(pdf.pages, start=1):
            boxes = text_boxes(page)
            for i, a in enumerate(boxes):
                for b in boxes[i + 1:]:
                    if (a["x0"] + PAD_PT < b["x1"] - PAD_PT and b["x0"] + PAD_PT < a["x1"] - PAD_PT
                            and a["top"] + PAD_PT < b["bottom"] - PAD_PT and b["top"] + PAD_PT < a["bottom"] - PAD_PT):
                        found.append((number, a["text"][:50], b["text"][:50]))
    return found


def test_check_sees_a_planted_overlap_and_passes_a_clean_page(tmp_path: Path) -> None:
    path = tmp_path / "planted.pdf"
    with PdfPages(path) as pdf:
        fig = Figure(figsize=(8, 6))
        fig.text(0.1, 0.9, "A heading that is long", fontsize=14)
        fig.text(0.3, 0.905, "a title drawn over it", fontsize=10)   # the validation page's fault
        fig.text(0.1, 0.5, "two lines one", fontsize=9)
        fig.text(0.1, 0.47, "under the other", fontsize=9)          # 0.03 * 6 in = 13 pt: apart
        ax = fig.add_axes((0.6, 0.2, 0.3, 0.3))
        ax.set_ylabel("a rotated label")
        pdf.savefig(fig)
    found = overlaps(path)
    assert [(p, a, b) for p, a, b in found] == [(1, "A heading that is long", "a title drawn over it")]


@pytest.mark.slow  # ~11 s: every figure drawn, 13 pages read back
def test_synthetic_report_has_no_overlapping_text(tmp_path: Path) -> None:
    data = example_report_data(3_000, drift_ppm=-250.0, seed=4, step_at=1500)
    pdf = render_pdf(data, tmp_path / "report.pdf", figures=build_figures(data))
    assert overlaps(pdf) == []


def test_long_findings_move_the_rest_of_the_key_table_to_the_next_page(tmp_path: Path) -> None:
    data = example_report_data(2_000, drift_ppm=-250.0, seed=4, step_at=1000)
    data.summary["clock"]["steps"] = data.summary["clock"]["steps"] * 7
    data.summary["warnings"] = [f"plant.pcap: record {i}: a warning long enough to take most of a line of the "
                                "first page, saying what is doubtful and what to do about it" for i in range(9)]
    data.summary["validation"] = {"gap": 0.2, "replay": {"agreement": {"T_r": 0.9}}, "gap_terms": {"a": 0.1}}
    data.summary["diagnosis"] = {"steps": [{"explanation": "an explanation with numbers and units. " * 6}]}
    data.summary["control"] = {"pulses": 7, "latency_samples": [1.0], "mae_rise_time_s": 1e-3, "mae_overshoot_pct": 2.0}
    pdf = render_pdf(data, tmp_path / "r.pdf", figures=[])
    with pdfplumber.open(pdf) as doc:
        text = " ".join(" ".join((p.extract_text() or "").split()) for p in doc.pages[:2])
    assert "Key figures (continued)" in text and "more rows in the HTML report" not in text
    for label in ("plant rounds", "model validation gap", "control: overshoot, mean abs error", "warnings"):
        assert label in text
    assert "… and 6 more (all are in the notes)" in text
    assert overlaps(pdf) == []


@pytest.mark.slow
@pytest.mark.parametrize("capture", ["rig-quadcopter", "sim-slow"])
def test_report_of_a_real_capture_has_no_overlapping_text(capture: str, tmp_path: Path) -> None:
    # the whole chain as a user runs it: control prediction (quadcopter) and validation pages included
    pdf, js, rounds = tmp_path / "report.pdf", tmp_path / "summary.json", tmp_path / "rounds.csv"
    assert main(["analyze", str(CAPTURES / capture), "--pdf", str(pdf), "--json", str(js),
                 "--rounds-out", str(rounds), "--quiet"]) == 0
    summary = json.loads(js.read_text())
    with pdfplumber.open(pdf) as doc:
        first = " ".join((doc.pages[0].extract_text() or "").split())
        later = [p.extract_text() or "" for p in doc.pages[1:]]
    assert "Findings" in first and "Key figures" in first
    assert any("Model validation" in t for t in later) and "Appendix: all summary values" in later[-1]
    # page 1's sentences carry the summary's numbers, to the printed precision
    drift = summary["clock"]["drift_ppm"]
    assert f"(drift {drift:+.3f} ppm)".replace("-", "−") in first
    ts = summary["sample_time_s"]
    assert f"every T_s/|drift| = {ts / abs(drift * 1e-6):.4g} s" in first
    assert f"{summary['roundtrip_s']['median'] * 1e3:.3f} ms (median" in first
    counts = summary["counts"]
    assert f"{counts['controller_buffer_drops']} dropped at the full controller buffer" in first
    assert f"{counts['controller_empty_reads']} empty reads by the controller" in first
    assert f"validation gap {summary['validation']['gap']:.3f}" in first
    if capture == "rig-quadcopter":
        assert f"{summary['control']['pulses']} roll pulses" in first
    # the shares of T_r add up to 100 % and are the parts' means over the --rounds-out rounds
    # where all are known (Eq. 3.2 holds round by round: T_r = T_e + T_d + D_q1 + D_q2)
    shares = [float(x) for x in re.findall(r"\) (\d+\.\d) % \(", first)]
    assert len(shares) == 4 and sum(shares) == pytest.approx(100.0)
    df = pd.read_csv(rounds)
    known = df[["T_r", "T_e", "T_d", "D_q1", "D_q2"]].notna().all(axis=1) & (df[["T_r", "T_d", "D_q1", "D_q2"]] != -1).all(axis=1)
    k = df[known]
    assert (k["T_e"] + k["T_d"] + k["D_q1"] + k["D_q2"] - k["T_r"]).abs().max() <= 1_000  # ns: rounding of the parts
    means = {c: k[c].mean() for c in ("D_q2", "D_q1", "T_e", "T_d")}
    want = sorted((100 * m / sum(means.values()) for m in means.values()), reverse=True)
    assert shares == pytest.approx(want, abs=0.1)  # rounded so that they add up: within one printed digit
    assert overlaps(pdf) == []
