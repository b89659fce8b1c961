"""The report says what the analyzer measured: every number of the HTML and PDF report equals the
JSON summary in its stated unit, every figure plots the rounds-table column it names (issue 14 §1).

One simulated pair with asymmetric truths (a slow controller clock at −900 ppm and a negative clock
step, more loss controller → plant than plant → controller, a one-packet controller buffer against a
three-packet plant buffer), analysed once by ``hiltime analyze`` (JSON, HTML, PDF, Parquet).  Each
table row is mapped to its JSON value by what its label names (``D_q1`` → ``queue_s.controller``,
"plant → controller" → ``wire_loss_fwd`` ...), here, not by the report's code: a swapped label, a
flipped sign or a wrong column shows as a value that differs from the JSON beyond the printed rounding.
The figures are the ones the report draws (:func:`hiltime.report.build_figures` over the same chain
the CLI runs), read back through their matplotlib artists and held to the Parquet rounds table.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from hiltime.cli import main

pdfplumber = pytest.importorskip("pdfplumber", reason="pdfplumber is in the test extras (pyproject.toml)")

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("report-content")]  # one analyze, ~15 s CPU

ROOT = Path(__file__).resolve().parents[1]
#: Truths chosen so that every swap is visible: fwd ≠ rev loss, D_q1 ≠ D_q2, a negative drift and step.
CASE = ["rigs/loopback.toml", "--rounds", "3000", "--seed", "7", "--drift-ppm=-900", "--clock-step=8:-1.5ms",
        "--loss-fwd", "0.01", "--loss-rev", "0.03", "--controller-buffer", "1", "--plant-buffer", "3",
        "--offset=-0.42"]
#: Display units -> factor from the JSON's seconds.
SCALE = {"s": 1.0, "ms": 1e3, "µs": 1e6, "us": 1e6, "ns": 1e9}
UNKNOWN = ("—", "unknown")
NUMBER = r"[−+-]?\d+(?:\.\d+)?(?:e[+-]?\d+)?"


@dataclass
class Run:
    dir: Path
    summary: dict[str, Any]
    rounds: pd.DataFrame
    html: str
    pdf: Path


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    d = tmp_path_factory.mktemp("pair")
    assert main(["simulate", str(ROOT / CASE[0]), *CASE[1:], "--out", str(d), "--force", "--quiet"]) == 0
    out = tmp_path_factory.mktemp("out")
    assert main(["analyze", str(d), "--json", str(out / "s.json"), "--html", str(out / "r.html"),
                 "--pdf", str(out / "r.pdf"), "--rounds-out", str(out / "r.parquet"), "--quiet"]) == 0
    return Run(d, json.loads((out / "s.json").read_text()), pd.read_parquet(out / "r.parquet"),
               (out / "r.html").read_text(encoding="utf-8"), out / "r.pdf")


@pytest.fixture(scope="module")
def figures(run: Run) -> dict[str, Figure]:
    """The figures the report draws, by section key: the library's own chain (``hiltime analyze``
    runs the same: analysis with its validation -> report data -> figures drawn once)."""
    import hiltime
    from hiltime.report import build_figures
    from hiltime.report.assemble import report_data

    a = hiltime.analyze(run.dir)
    assert json.loads(json.dumps(a.summary)) == run.summary  # the very analysis the CLI wrote
    data = report_data(a)
    figs = {rf.section.key: rf.figure for rf in build_figures(data)}
    assert all(f is not None for f in figs.values()), [k for k, f in figs.items() if f is None]
    return figs  # type: ignore[return-value]


# ------------------------------------------------------------------ numbers as printed


def _float(text: str) -> float:
    return float(text.replace("−", "-").replace("+", "") if "e" not in text else text.replace("−", "-"))


def agrees(printed: str, value: Any, scale: float = 1.0) -> bool:
    """``printed`` is ``value * scale`` to the precision it is printed with (unknown: a dash)."""
    printed = printed.strip()
    if value is None:
        return printed in UNKNOWN
    if printed in UNKNOWN:
        return False
    mantissa, _, exp = printed.replace("−", "-").partition("e")
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    tol = 0.5 * 10.0 ** ((int(exp) if exp else 0) - decimals)
    return abs(_float(printed) - float(value) * scale) <= tol * (1 + 1e-9) + 1e-12


def _value_unit(cell: str) -> tuple[str, float]:
    """'-1.501 ms' -> ('-1.501', 1e3); '4000' -> ('4000', 1)."""
    m = re.fullmatch(rf"({NUMBER}) ?(s|ms|µs|us|ns|ppm)?", cell.strip())
    assert m is not None, cell
    return m.group(1), SCALE.get(m.group(2) or "", 1.0)


def _group(s: Mapping[str, Any], label: str) -> tuple[str, Mapping[str, Any] | None]:
    """The statistics group a latency row names, by its symbol; the label must name the right buffer."""
    if "D_q1" in label:
        assert "controller" in label and "plant" not in label, label
        return "queue_s.controller", (s["queue_s"] or {}).get("controller")
    if "D_q2" in label:
        assert "plant" in label and "controller" not in label, label
        return "queue_s.plant", (s["queue_s"] or {}).get("plant")
    for sym, key in (("T_r", "roundtrip_s"), ("T_d", "delivery_s"), ("T_e", "exec_s")):
        if re.search(rf"\b{sym}\b", label):
            return key, s[key]
    raise AssertionError(f"a latency row naming no quantity: {label!r}")


def _count_key(label: str) -> str:
    """The count a row names, from its words (both tables word them differently)."""
    low = label.lower()
    if "lost" in low:
        return {True: "wire_loss_fwd", False: "wire_loss_rev"}[low.index("plant") < low.index("controller")]
    if "dropped" in low:
        return "controller_buffer_drops" if "controller buffer" in low else "plant_buffer_drops"
    if "empty" in low:
        assert ("controller" in low) != ("plant" in low), label
        return "controller_empty_reads" if "controller" in low else "plant_empty_reads"
    raise AssertionError(f"not a count row: {label!r}")


def _path(s: Mapping[str, Any], dotted: str) -> Any:
    value: Any = s
    for part in dotted.split("."):
        value = value[part]
    return value


def check_row(caption: str, row: list[str], header: list[str], s: Mapping[str, Any], rig: str) -> None:
    """One table row against the JSON summary ``s`` (raises AssertionError naming the row)."""
    caption = caption.removesuffix(" (continued)")
    label, cells = row[0].strip(), [c.strip() for c in row[1:]]
    where = f"{caption}: {label}: {cells}"
    clock = s["clock"]
    if caption == "Key figures":
        value, unit = cells[0], (cells[1] if len(cells) > 1 else "")
        if label == "plant rounds":
            assert value == str(s["rounds"]), where
        elif label.startswith("sample time"):
            assert unit == "ms" and agrees(value, s["sample_time_s"], 1e3), where
        elif label == "clock drift":
            assert unit == "ppm" and agrees(value, clock["drift_ppm"]), where
        elif label == "clock steps":
            assert value == str(len(clock["steps"])), where
        elif label == "warnings":
            assert value == str(len(s["warnings"])), where
        elif label.startswith("model validation gap"):
            assert agrees(value, s["validation"]["gap"]), where
        elif label == "control: rise time, mean abs error":
            assert unit == "ms" and agrees(value, s["control"]["mae_rise_time_s"], 1e3), where
        elif label == "control: overshoot, mean abs error":
            assert unit == "%" and agrees(value, s["control"]["mae_overshoot_pct"]), where
        elif unit == "rounds":
            assert value == str(s["counts"][_count_key(label)]), where
        else:
            _, stats = _group(s, label)
            pairs = [p.split(" ") for p in value.split(" · ")]
            assert pairs and all(len(p) == 2 for p in pairs), where
            for stat, printed in pairs:
                assert agrees(printed, (stats or {}).get(stat), SCALE[unit]), (where, stat)
    elif caption == "Run":
        if label == "rig":
            assert cells == [rig], where
        elif label == "plant rounds":
            assert cells == [str(s["rounds"])], where
        else:
            assert label.startswith("sample time"), where
            assert agrees(*(_value_unit(cells[0])[0], s["sample_time_s"], _value_unit(cells[0])[1])), where
    elif caption.startswith("Clock"):
        if label == "drift":
            assert cells[0].endswith(" ppm") and agrees(cells[0][:-4], clock["drift_ppm"]), where
        elif label == "offset":
            printed, scale = _value_unit(cells[0])
            assert agrees(printed, clock["offset_s"], scale), where
        elif label == "clock steps":
            assert cells == [str(len(clock["steps"]))], where
        else:
            m = re.fullmatch(r"step at round (\d+)", label)
            assert m is not None, where
            (step,) = [st for st in clock["steps"] if st["round"] == int(m.group(1))]
            printed, scale = _value_unit(cells[0])
            assert agrees(printed, step["size_s"], scale), where
    elif caption == "Latency statistics":
        _, stats = _group(s, label)
        unit = cells[header.index("unit") - 1]
        for stat, printed in zip(header[1:header.index("unit")], cells, strict=False):
            assert agrees(printed, (stats or {}).get(stat), SCALE[unit]), (where, stat)
    elif caption == "Counts":
        assert cells == [str(s["counts"][_count_key(label)])], where
    elif caption == "Other summary values":
        value = _path(s, label)
        shown = cells[0] if cells else ""
        if isinstance(value, list):
            assert shown == (", ".join(str(v) for v in value) if value else "none"), where
        elif isinstance(value, bool) or isinstance(value, str):
            assert shown == str(value), where
        elif any(part.endswith("_s") for part in label.split(".")):
            printed, scale = _value_unit(shown)
            assert agrees(printed, value, scale), where
        else:
            assert agrees(shown, value), where
    elif caption == "Report":
        if label.startswith("source: "):
            path = s["sources"][label.removeprefix("source: ")]
            shown = cells[0].replace(" ", "")  # the PDF breaks a long path over lines
            assert shown == path or (shown.startswith("…") and path.endswith(shown[1:])), where
        elif label == "rig":
            assert cells == [rig], where
        else:
            assert label in ("generated", "hiltime"), where
    else:
        raise AssertionError(f"a table this test does not know: {caption!r}")


# ------------------------------------------------------------------ the HTML, parsed


class _Tables(HTMLParser):
    """Every <table> as (caption, rows of cell texts), and the findings' <li data-topic>."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[tuple[str, list[list[str]]]] = []
        self.findings: dict[str, str] = {}
        self._text: str | None = None
        self._topic: str | None = None
        self._where = ""
        self.explorer = ""

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "table":
            self.tables.append(("", []))
        elif tag == "tr":
            self.tables[-1][1].append([])
        elif tag in ("td", "th", "caption"):
            self._text, self._where = "", tag
        elif tag == "li" and a.get("data-topic"):
            self._topic, self._text, self._where = a["data-topic"], "", "li"
        elif tag == "script" and a.get("id") == "explorer-data":
            self._text, self._where = "", "explorer"

    def handle_endtag(self, tag: str) -> None:
        if self._text is None or tag != {"explorer": "script"}.get(self._where, self._where):
            return
        if tag == "caption":
            self.tables[-1] = (self._text, self.tables[-1][1])
        elif tag in ("td", "th"):
            self.tables[-1][1][-1].append(self._text)
        elif tag == "li":
            assert self._topic is not None
            self.findings[self._topic] = self._text
        else:
            self.explorer = self._text
        self._text = None

    def handle_data(self, data: str) -> None:
        if self._text is not None:
            self._text += data


@pytest.fixture(scope="module")
def html(run: Run) -> _Tables:
    doc = _Tables()
    doc.feed(run.html)
    return doc


def _rig_name(run: Run) -> str:
    return str(tomllib.loads((run.dir / "rig.toml").read_text())["name"])


def test_the_case_tells_every_swap_apart(run: Run) -> None:
    """The asymmetric truths show in the summary: each pair a swap would confuse differs beyond
    the printed rounding, and the signs are the simulation's."""
    s = run.summary
    assert s["clock"]["drift_ppm"] == pytest.approx(-900.0, abs=0.5)
    (step,) = s["clock"]["steps"]
    assert step["size_s"] == pytest.approx(-1.5e-3, abs=5e-6)
    c = s["counts"]
    assert 0 < c["wire_loss_fwd"] < c["wire_loss_rev"] / 2
    assert c["controller_empty_reads"] != c["plant_empty_reads"]
    assert c["controller_buffer_drops"] != c["plant_buffer_drops"]
    q1, q2 = s["queue_s"]["controller"], s["queue_s"]["plant"]
    assert abs(q1["mean"] - q2["mean"]) > 2e-5 and abs(q1["max"] - q2["max"]) > 2e-5
    assert abs(s["delivery_s"]["median"] - q1["mean"]) > 1e-3
    assert s["warnings"] == []


def test_every_html_table_row_equals_the_json(run: Run, html: _Tables) -> None:
    rig = _rig_name(run)
    captions = [cap for cap, _ in html.tables]
    assert captions[:2] == ["Key figures", "Report"]
    assert {"Run", "Clock (controller against plant)", "Latency statistics", "Counts", "Other summary values"} <= set(captions)
    checked = 0
    for caption, rows in html.tables:
        header, body = (rows[0], rows[1:]) if caption not in ("Report",) else ([], rows)
        for row in body:
            check_row(caption, row, header, run.summary, rig)
            checked += 1
    # every count, every statistic, every step and every other summary value had its row
    other = dict(r[:2] for r in dict(html.tables)["Other summary values"][1:])
    assert "validation.gap" in other and "one_way_s.controller_to_plant.min" in other
    assert checked > 100


# ------------------------------------------------------------------ the PDF, read back


@dataclass
class _Box:
    x0: float
    top: float
    text: str
    bold: bool
    size: float


def _boxes(page: Any) -> list[_Box]:
    """Each text the PDF draws as one piece: characters on one baseline without a gap between them
    (spaces are characters too; table cells are at least 10 pt apart)."""
    chars = sorted((c for c in page.chars if c["upright"]), key=lambda c: (round(c["top"], 1), c["x0"]))
    out: list[_Box] = []
    prev: Any = None
    for c in chars:
        if prev is not None and abs(c["top"] - prev["top"]) < 0.5 and -3.0 <= c["x0"] - prev["x1"] < 4.0:  # kerning pulls a glyph back
            gap = " " if c["x0"] - prev["x1"] > 1.2 else ""
            out[-1].text += gap + c["text"]
        else:
            out.append(_Box(c["x0"], c["top"], c["text"], "Bold" in c["fontname"], round(c["size"], 1)))
        prev = c
    for b in out:
        b.text = " ".join(b.text.split())
    return [b for b in out if b.text]


def pdf_tables(path: Path, labels: Mapping[str, set[str]]) -> list[tuple[str, list[list[str]]]]:
    """The tables of the PDF as (caption, header + rows of cells), read from where the text sits.

    A table starts at its caption (bold, 10 pt); a row at a text in its first column; a line
    without one continues the row above (a wrapped cell), as does a first-column line that
    completes a label the row above started (``labels``: caption -> the labels of that table).
    """
    tables: list[tuple[str, list[list[str]]]] = []
    with pdfplumber.open(path) as pdf:
        for page in pdf.pages:
            boxes = _boxes(page)
            caps = [b for b in boxes if b.bold and b.size == 10.0]  # every table's caption ends the one above
            columns = sorted({round(c.x0, 1) for c in caps})
            for col in columns:
                here = sorted((c for c in caps if round(c.x0, 1) == col), key=lambda c: c.top)
                nxt = [x for x in columns if x > col]
                right = nxt[0] if nxt else page.width
                for i, cap in enumerate(here):
                    if cap.text.removesuffix(" (continued)") not in labels:
                        continue
                    bottom = here[i + 1].top if i + 1 < len(here) else page.height
                    inside = [b for b in boxes if col - 1 <= b.x0 < right - 1 and cap.top < b.top < bottom - 0.5
                              and b.size == 8.5]
                    rows: list[list[str]] = []
                    xs: list[list[float]] = []
                    known = labels[cap.text.removesuffix(" (continued)")]
                    for top in sorted({round(b.top, 1) for b in inside}):
                        line = sorted((b for b in inside if round(b.top, 1) == top), key=lambda b: b.x0)
                        first = line[0].x0 < col + 12
                        if (first and rows and len(line) == 1 and rows[-1][0] not in known
                                and any(k.startswith(f"{rows[-1][0]} {line[0].text}") for k in known)):
                            rows[-1][0] += " " + line[0].text  # the first cell wrapped
                        elif first:
                            rows.append([b.text for b in line])
                            xs.append([b.x0 for b in line])
                        else:  # a wrapped cell: goes on under the cell it continues
                            for b in line:
                                k = max((j for j, x in enumerate(xs[-1]) if x <= b.x0 + 1), default=0)
                                rows[-1][k] += " " + b.text
                    tables.append((cap.text, rows))
    return tables


def test_every_pdf_table_row_equals_the_json(run: Run, html: _Tables) -> None:
    rig = _rig_name(run)
    labels = {cap: {r[0].strip() for r in rows} for cap, rows in html.tables}
    tables = pdf_tables(run.pdf, labels)
    seen: dict[str, list[str]] = {}
    for caption, rows in tables:
        base = caption.removesuffix(" (continued)")
        has_header = len(dict(html.tables)[base][0]) > 2  # the PDF draws a heading row only then
        header = rows[0] if has_header else dict(html.tables)[base][0]
        for row in rows[1:] if has_header else rows:
            if row[0].startswith("…"):  # "… N more rows in the HTML report"
                continue
            check_row(caption, row, header, run.summary, rig)
            seen.setdefault(base, []).append(row[0].strip())
    # every row of every table of the HTML is in the PDF too (the "Sections" list is the PDF's own)
    for caption, rows in html.tables:
        body = [r[0].strip() for r in (rows if caption == "Report" else rows[1:])]
        assert seen.get(caption) == body, (caption, seen.get(caption), body)


# ------------------------------------------------------------------ findings and explorer


def test_findings_carry_the_summary_numbers(run: Run, html: _Tables) -> None:
    s, f = run.summary, html.findings
    assert list(f) == ["clock", "latency", "events", "model", "warnings"]
    drift = s["clock"]["drift_ppm"]
    clock = f["clock"]
    m = re.search(rf"runs ({NUMBER}) ppm (slower|faster) than the plant's \(drift ({NUMBER}) ppm\)", clock)
    assert m is not None, clock
    assert agrees(m.group(1), abs(drift)) and agrees(m.group(3), drift) and m.group(2) == "slower"
    m = re.search(rf"T_s = ({NUMBER}) ms every T_s/\|drift\| = ({NUMBER}) s \((\d+) rounds\)", clock)
    assert m is not None, clock
    ts = s["sample_time_s"]
    assert agrees(m.group(1), ts, 1e3) and agrees(m.group(2), ts / abs(drift * 1e-6))
    assert agrees(m.group(3), 1 / abs(drift * 1e-6))
    steps = re.findall(rf"round (\d+): ({NUMBER}) ms", clock)
    assert len(steps) == len(s["clock"]["steps"]) == 1
    for (rnd, size), st in zip(steps, s["clock"]["steps"], strict=True):
        assert int(rnd) == st["round"] and agrees(size, st["size_s"], 1e3), (rnd, size, st)

    lat = f["latency"]
    rt = s["roundtrip_s"]
    m = re.search(rf"is ({NUMBER}) ms \(median = ({NUMBER}) T_s; p99 ({NUMBER}) ms\)", lat)
    assert m is not None, lat
    assert agrees(m.group(1), rt["median"], 1e3) and agrees(m.group(2), rt["median"] / ts)
    assert agrees(m.group(3), rt["p99"], 1e3)
    # each part's share and mean from the rounds table, over the rounds where every part is known
    r = run.rounds
    ok = r[["T_r", "T_e", "T_d", "D_q1", "D_q2"]].notna().all(axis=1)
    assert f"over the {int(ok.sum())} rounds" in lat
    means = {c: float(r.loc[ok, c].astype(float).mean()) for c in ("T_e", "T_d", "D_q1", "D_q2")}
    total = sum(means.values())
    for col in means:
        m = re.search(rf"\({col}\) ({NUMBER}) % \(({NUMBER}) ms\)", lat)
        assert m is not None, (col, lat)
        assert abs(_float(m.group(1)) - 100 * means[col] / total) <= 0.1 + 1e-9, col
        assert agrees(m.group(2), means[col] / 1e9, 1e3), col
    top = max(means, key=lambda c: means[c])
    assert f"waits in the {'controller' if top == 'D_q1' else 'plant'}'s buffer" in lat

    ev = f["events"]
    printed = dict((w, int(n)) for n, w in re.findall(
        r"(\d+) ((?:lost on the wire|dropped at the full|empty reads by the) [^,.]+)", ev))
    assert len(printed) == 6
    for words, n in printed.items():
        assert n == s["counts"][_count_key(words)], (words, n)
    c = s["counts"]
    assert f"{c['wire_loss_fwd'] + c['wire_loss_rev']} packet(s) never arrived" in ev
    assert f"Of {s['rounds']} plant rounds" in ev

    model = f["model"]
    v = s["validation"]
    m = re.search(rf"validation gap ({NUMBER})", model)
    assert m is not None and agrees(m.group(1), v["gap"])
    assert ("explains the measurement" in model) == (v["gap"] <= 0.02)
    m = re.search(rf"measured T_r in ({NUMBER}) % of rounds", model)
    assert m is not None and agrees(m.group(1), v["replay"]["agreement"]["T_r"], 100)
    assert f["warnings"].startswith("No warnings")


def test_pdf_first_page_says_the_same_findings(run: Run, html: _Tables) -> None:
    with pdfplumber.open(run.pdf) as pdf:
        first = " ".join((pdf.pages[0].extract_text() or "").split())
    for topic, text in html.findings.items():
        assert "• " + " ".join(text.split()) in first, topic


def test_explorer_embeds_the_rounds_table(run: Run, html: _Tables) -> None:
    payload = json.loads(html.explorer)
    r = run.rounds
    assert payload["total"] == len(r) and payload["rounds"] == r["round"].tolist()  # short run: every round
    assert payload["fate"] == r["fate"].astype(str).tolist()
    keys = [sr["key"] for sr in payload["series"]]
    assert keys == ["T_r", "dt_P", "dt_B", "T_d", "D_q1", "D_q2", "T_e"]
    for sr in payload["series"]:
        col = r[sr["key"]].astype("float64").to_numpy()
        assert re.search(rf"\b{sr['key'].replace('dt_', 'Δt_')}\b", sr["label"]), sr["label"]
        scale = SCALE[sr["unit"]] / 1e9
        shown = np.array([np.nan if x is None else x for x in sr["values"]], dtype=np.float64)
        assert np.array_equal(np.isnan(shown), np.isnan(col)), sr["key"]
        ok = ~np.isnan(col)
        assert np.max(np.abs(shown[ok] - col[ok] * scale)) <= 0.5 * 10.0 ** -sr["digits"] + 1e-9, sr["key"]


# ------------------------------------------------------------------ figures


def _points(ax: Any) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    for line in ax.get_lines():
        x, y = (np.asarray(v, dtype=np.float64) for v in line.get_data())
        yield str(line.get_label()), x, y


def _unit(label: str) -> float:
    """Divisor ns -> the unit in an axis label '... [µs]'."""
    m = re.search(r"\[(ns|µs|ms|s)\]", label)
    assert m is not None, label
    return 1e9 / SCALE[m.group(1)]


def _assert_plots(ax: Any, rounds: pd.DataFrame, column: str) -> int:
    """The dots of ``ax`` are (round, column) points of the rounds table, in the axis' unit; the
    y label names the column."""
    label = ax.get_ylabel()
    assert label.split(" [")[0] == column.replace("dt_", "Δt_"), (label, column)
    div = _unit(label)
    dots = [(x, y) for lab, x, y in _points(ax) if not lab.startswith("_") or x.size > 50]
    dots = [(x, y) for x, y in dots if x.size and np.all(x == np.round(x))]
    assert dots, column
    x, y = dots[0]
    want = rounds.set_index("round")[column].astype("float64")
    got = want.reindex(x.astype(np.int64)).to_numpy() / div
    assert np.isfinite(got).all(), column
    assert np.allclose(y, got, rtol=1e-12, atol=1e-9), (column, np.max(np.abs(y - got)))
    return x.size


@pytest.mark.parametrize("key, axis, column", [
    ("dt_B", 0, "dt_B"), ("dt_P", 0, "dt_P"), ("delivery", 0, "T_d"), ("dt_P_drift", 0, "dt_P"),
    ("roundtrip", 0, "T_r"), ("queuing", 0, "D_q1"), ("queuing", 1, "D_q2"),
])
def test_per_round_figure_plots_its_column(run: Run, figures: dict[str, Figure], key: str, axis: int, column: str) -> None:
    ax = figures[key].axes[axis]
    _assert_plots(ax, run.rounds, column)
    # decimated to one dot per occupied pixel, but every round is there: each known value's
    # pixel (or a neighbour, at a pixel's edge) has a dot
    x, y = (np.asarray(v, dtype=np.float64) for v in ax.get_lines()[0].get_data())
    ok = run.rounds[column].notna()
    kx = run.rounds.loc[ok, "round"].to_numpy(np.float64)
    ky = run.rounds.loc[ok, column].to_numpy(np.float64) / _unit(ax.get_ylabel())
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    w, h = ax.bbox.width, ax.bbox.height

    def cells(px: np.ndarray, py: np.ndarray) -> set[tuple[int, int]]:
        return set(zip(np.floor((px - x0) / (x1 - x0) * w).astype(int).tolist(),
                       np.floor((py - y0) / (y1 - y0) * h).astype(int).tolist(), strict=True))

    drawn = cells(x, y)
    missing = [c for c in cells(kx, ky) if not any((c[0] + i, c[1] + j) in drawn for i in (-1, 0, 1) for j in (-1, 0, 1))]
    assert not missing, (column, missing[:5])
    if key == "queuing":  # the panel's title names the buffer its symbol means
        assert ("controller" if column == "D_q1" else "plant") in ax.get_title()


def test_histograms_count_what_they_say(run: Run, figures: dict[str, Figure]) -> None:
    r, s = run.rounds, run.summary
    hist = figures["delivery"].axes[1]
    (stairs,) = [p for p in hist.patches]
    counts, edges = stairs.get_data().values, stairs.get_data().edges
    td = r["T_d"].dropna().astype("float64").to_numpy()
    div = _unit(hist.get_xlabel())
    assert hist.get_xlabel().startswith("T_d")
    assert int(counts.sum()) == td.size
    assert edges[0] * div == pytest.approx(td.min(), abs=1) and edges[-1] * div == pytest.approx(td.max(), abs=1)
    assert np.array_equal(np.histogram(td / div, bins=edges)[0], counts)
    ex = figures["exec"].axes[0]
    (stairs,) = list(ex.patches)
    counts, edges = stairs.get_data().values, stairs.get_data().edges
    div = _unit(ex.get_xlabel())
    n = int(re.search(r"\((\d+) samples\)", ex.get_title()).group(1))  # type: ignore[union-attr]
    assert int(counts.sum()) == n >= r["T_e"].notna().sum()
    assert agrees(f"{edges[-1] * div / 1e9:.9f}", s["exec_s"]["max"])


def _rug(ax: Any, words: str) -> tuple[np.ndarray, int]:
    (line,) = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith(words)]
    n = int(re.search(r"\((\d+)\)$", str(line.get_label())).group(1))  # type: ignore[union-attr]
    return np.asarray(line.get_xdata(), dtype=np.int64), n


def test_event_markers_are_the_rounds_of_those_fates(run: Run, figures: dict[str, Figure]) -> None:
    r = run.rounds.set_index("round")
    fate = r["fate"].astype(str)
    fates = run.summary["fates"]
    ax = figures["roundtrip"].axes[0]
    x, n = _rug(ax, "lost on the wire")
    assert n == fates.get("lost_fwd", 0) + fates.get("lost_rev", 0)
    assert set(fate[x]) <= {"lost_fwd", "lost_rev"}
    x, n = _rug(ax, "dropped at a full buffer")
    assert n == fates.get("dropped_controller", 0) + fates.get("dropped_plant", 0)
    assert set(fate[x]) <= {"dropped_controller", "dropped_plant"}
    ax = figures["dt_P_drift"].axes[0]
    x, n = _rug(ax, "sensor packet dropped at the full controller buffer")
    assert n == fates["dropped_controller"] and set(fate[x]) == {"dropped_controller"}
    x, n = _rug(ax, "controller read an empty buffer")
    assert n == int(r["controller_empty"].sum()) and bool(r.loc[x, "controller_empty"].all())
    drift = run.summary["clock"]["drift_ppm"]
    m = re.search(rf"clock drift ({NUMBER}) ppm \(controller clock runs (slower|faster)", ax.get_title())
    assert m is not None and agrees(m.group(1), drift) and m.group(2) == ("slower" if drift < 0 else "faster")


def test_clock_figure_has_the_drift_and_step_of_the_summary(run: Run, figures: dict[str, Figure]) -> None:
    s, r = run.summary, run.rounds
    clock = s["clock"]
    top, bottom = figures["clock"].axes[:2]
    lines = {lab: (x, y) for lab, x, y in _points(top)}
    div = _unit(top.get_ylabel())
    # the offset samples are t_PD − t_PO of the matched rounds, less one constant
    xs, ys = lines["offset samples"]
    ok = r["t_PO"].notna() & r["t_PD"].notna()
    po = r.loc[ok, "t_PO"].astype("int64").to_numpy()
    apparent = (r.loc[ok, "t_PD"].astype("int64").to_numpy() - po).astype(np.float64)
    t = (po - po[0]) / 1e9
    idx = np.searchsorted(t, xs)
    assert np.allclose(t[idx], xs, atol=1e-9)
    shift = ys * div - apparent[idx]
    assert np.ptp(shift) < 1.0, np.ptp(shift)  # ns: one constant (the minimum delay and the base)
    # the legend's drift is the summary's, and the fitted line drawn has that slope and sign
    (fit_label,) = [lab for lab in lines if lab.startswith("fit")]
    m = re.fullmatch(rf"fit: drift ({NUMBER}) ppm", fit_label)
    assert m is not None and agrees(m.group(1), clock["drift_ppm"])
    fx, fy = lines[fit_label]
    (step,) = clock["steps"]
    step_x = (float(r.set_index("round").loc[step["round"], "t_PO"]) - po[0]) / 1e9
    before, after = fx < step_x - 0.1, fx > step_x + 0.1
    slope_ppm = np.polyfit(fx[before], fy[before] * div, 1)[0] / 1e3  # ns per s -> ppm
    assert slope_ppm == pytest.approx(clock["drift_ppm"], abs=1.0)
    assert np.polyfit(fx[after], fy[after] * div, 1)[0] / 1e3 == pytest.approx(clock["drift_ppm"], abs=1.0)
    # the fitted line jumps by the step, with its sign, where the step is marked
    b, a = np.flatnonzero(before)[-1], np.flatnonzero(after)[0]
    jump_ns = (fy[a] - fy[b]) * div - clock["drift_ppm"] * 1e3 * (fx[a] - fx[b])
    assert jump_ns == pytest.approx(step["size_s"] * 1e9, abs=20_000)
    marks = [ln.get_xdata()[0] for ln in top.get_lines() if ln.get_label() == "clock step"]
    assert marks == [pytest.approx(step_x, abs=0.02)]
    (note,) = [t.get_text() for t in top.texts if t.get_text().startswith("round ")]
    m = re.fullmatch(rf"round (\d+): ({NUMBER}) ms", note)
    assert m is not None and int(m.group(1)) == step["round"] and agrees(m.group(2), step["size_s"], 1e3)


def test_validation_figures_plot_the_measurement(run: Run, figures: dict[str, Figure]) -> None:
    v = run.summary["validation"]
    fig = figures["validation"]
    r = run.rounds
    title = fig._suptitle.get_text()  # type: ignore[attr-defined]
    m = re.search(rf"gap ({NUMBER}); replay agreement T_r ({NUMBER}) %", title)
    assert m is not None and agrees(m.group(1), v["gap"]) and agrees(m.group(2), v["replay"]["agreement"]["T_r"], 100)
    for ax in fig.axes:
        m = re.fullmatch(rf"(\w+): KS ({NUMBER}), W ({NUMBER}) us", ax.get_title())
        if m is None:
            continue
        name = m.group(1)
        assert agrees(m.group(2), v["distances"][name]["ks"]), name
        assert agrees(m.group(3), v["distances"][name]["wasserstein_ns"], 1e-3), name
        if name in ("T_r", "D_q1", "D_q2", "dt_P"):  # the measured CDF is the column's
            measured, simulated = ax.get_lines()[:2]  # the first panel's legend names them
            x = np.asarray(measured.get_xdata(), dtype=np.float64)
            col = np.sort(r[name].dropna().astype("float64").to_numpy()) / 1e6
            assert np.array_equal(x, col), name  # every measured round, in ms
            assert not np.array_equal(np.asarray(simulated.get_xdata(), dtype=np.float64), col), name
    first = fig.axes[0]
    assert [t.get_text() for t in first.get_legend().get_texts()] == ["measured", "simulated"]
    assert [ln.get_label() for ln in first.get_lines()[:2]] == ["measured", "simulated"]
    series = figures["validation_series"]
    for ax, name in zip(series.axes, ("dt_P", "T_r"), strict=True):
        assert ax.get_ylabel() == f"{name} (ms)"
        m = re.search(rf"series distance ({NUMBER})\)", ax.get_title())
        assert m is not None and agrees(m.group(1), v["series"][name]), name
        (measured,) = [ln for ln in ax.get_lines() if ln.get_label() == "measured"]
        y = np.asarray(measured.get_ydata(), dtype=np.float64)
        assert np.nanmean(y) == pytest.approx(r[name].astype("float64").mean() / 1e6, rel=0.02), name


# ------------------------------------------------------------------ control (a quadcopter run on the real rig)


@pytest.fixture(scope="module")
def quad(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, dict[str, Any], _Tables, dict[str, Figure]]:
    import hiltime
    from hiltime.report import build_figures
    from hiltime.report.assemble import report_data

    a = hiltime.analyze(ROOT / "captures" / "rig-quadcopter")
    html_path = tmp_path_factory.mktemp("quad") / "r.html"
    a.write_report(html=html_path)
    doc = _Tables()
    doc.feed(html_path.read_text(encoding="utf-8"))
    figs = {rf.section.key: rf.figure for rf in build_figures(report_data(a))}
    return a, json.loads(json.dumps(a.summary)), doc, figs  # type: ignore[return-value]


def test_control_summary_is_the_pulse_table(quad: tuple[Any, dict[str, Any], _Tables, dict[str, Figure]]) -> None:
    a, s, _, _ = quad
    pulses = a.control.to_pandas()
    c = s["control"]
    assert c["pulses"] == len(pulses) > 10
    assert c["latency_samples"] == pytest.approx(pulses["latency_samples"].tolist())
    for q, key in (("rise_time_s", "mae_rise_time_s"), ("overshoot_pct", "mae_overshoot_pct")):
        mae = float((pulses[f"predicted_{q}"] - pulses[f"measured_{q}"]).abs().mean())
        assert c[key] == pytest.approx(mae, rel=1e-9), key


def test_control_figure_plots_measured_and_predicted(quad: tuple[Any, dict[str, Any], _Tables, dict[str, Figure]]) -> None:
    a, s, _, figs = quad
    pulses = a.control.to_pandas()
    over, rise = figs["control"].axes[:2]
    for ax, q, scale, ylabel in ((over, "overshoot_pct", 1.0, "overshoot [%]"), (rise, "rise_time_s", 1e3, "rise time [ms]")):
        assert ax.get_ylabel() == ylabel
        lines = {str(ln.get_label()): np.asarray(ln.get_ydata(), dtype=np.float64) for ln in ax.get_lines()}
        assert np.array_equal(lines["measured (HIL)"], pulses[f"measured_{q}"].to_numpy(float) * scale), q
        predicted = [v for k, v in lines.items() if k.startswith("predicted")]
        assert len(predicted) == 1 and np.array_equal(predicted[0], pulses[f"predicted_{q}"].to_numpy(float) * scale), q
    shown = [float(x) for x in re.findall(NUMBER, over.get_title().split(":", 1)[1])]
    assert shown == pytest.approx([round(v, 2) for v in s["control"]["latency_samples"][:8]], abs=1e-9)


def test_control_finding_and_every_table_row(quad: tuple[Any, dict[str, Any], _Tables, dict[str, Figure]]) -> None:
    a, s, doc, _ = quad
    c = s["control"]
    text = doc.findings["control"]
    m = re.search(rf"Control: (\d+) roll pulses on the trajectory, each under a measured latency of ({NUMBER}) to "
                  rf"({NUMBER}) samples\. .* by ({NUMBER}) ms in rise time and ({NUMBER}) % in overshoot", text)
    assert m is not None, text
    assert int(m.group(1)) == c["pulses"]
    assert agrees(m.group(2), min(c["latency_samples"])) and agrees(m.group(3), max(c["latency_samples"]))
    assert agrees(m.group(4), c["mae_rise_time_s"], 1e3) and agrees(m.group(5), c["mae_overshoot_pct"])
    # a real rig's report: every table row against its JSON as well
    rig = a.rig.name
    for caption, rows in doc.tables:
        header, body = (rows[0], rows[1:]) if caption != "Report" else ([], rows)
        for row in body:
            check_row(caption, row, header, s, rig)
    assert any(r[0].startswith("control: rise time") for r in dict(doc.tables)["Key figures"])


# ------------------------------------------------------------------ diagnosis (the ledger figure)


def test_ledger_figure_draws_the_ledger_json(tmp_path: Path) -> None:
    """``hiltime diagnose --json``'s gaps, effects and verdict are what the ledger figure draws."""
    from hiltime.fitting import diagnose, load_measurement
    from hiltime.model.effects import DeliveryTail
    from hiltime.report.fitfigures import ledger_figure
    from test_diagnose_hidden import make_capture, true_model

    cfg = true_model(effects=(DeliveryTail(prob=0.02, extra="uniform:low=1ms,high=3ms", direction="fwd"),),
                     loss=0.02)
    cap = make_capture(tmp_path / "hidden", cfg, 11, rounds=3000)
    out = tmp_path / "ledger.json"
    assert main(["diagnose", str(cap), "--json", str(out), "--figure", str(tmp_path / "l.png"), "--quiet"]) == 0
    led = json.loads(out.read_text())
    ax = ledger_figure(diagnose(load_measurement(cap), base=led["base"], seed=1)).axes[0]
    effects = [st["effect"] for st in led["steps"]]
    assert set(effects) >= {"delivery-tail", "wire-loss"}, effects
    assert [t.get_text() for t in ax.get_xticklabels()] == [f"base ({led['base']})", *effects]
    gaps = [led["gap_initial"], *(st["gap_after"] for st in led["steps"])]
    heights = [p.get_height() for p in ax.patches]
    assert heights == pytest.approx([max(g, 1e-4) for g in gaps], abs=1e-6)
    assert f"gap {led['gap_initial']:.3f} -> {led['gap_final']:.3f}" in ax.get_title()
    assert ("an unknown effect remains" in ax.get_title()) == led["unexplained"]
