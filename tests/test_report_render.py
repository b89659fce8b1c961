"""The timing report: sections, optional parts, self-contained HTML, PDF pages, decimation."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
from datetime import UTC, datetime
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from hiltime.errors import OutputError, ParameterError
from hiltime.report import (
    NOT_MEASURABLE,
    REQUIRED_COLUMNS,
    SECTIONS,
    NotMeasurable,
    ReportData,
    Section,
    build_figures,
    render_html,
    render_pdf,
    summary_tables,
)
from hiltime.report.example import example_report_data

WHEN = datetime(2026, 12, 12, 1, 2, 3, tzinfo=UTC)

#: the sections every report has (optional ones, e.g. control, need extras)
CORE_SECTIONS = [s for s in SECTIONS if s.applies is None]


@pytest.fixture(scope="module")
def full() -> ReportData:
    return example_report_data(12_000, drift_ppm=600.0, step_at=5210, seed=1)


@pytest.fixture(scope="module")
def partial() -> ReportData:
    return example_report_data(4_000, drift_ppm=-300.0, seed=2, missing=("controller", "scope"))


@pytest.fixture(scope="module")
def full_figs(full: ReportData) -> list:
    return build_figures(full)


@pytest.fixture(scope="module")
def full_html(full: ReportData, full_figs: list, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render_html(full, tmp_path_factory.mktemp("html") / "report.html", figures=full_figs, generated=WHEN)


class _Doc(HTMLParser):
    """Collects every tag with its attributes, and the text."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(path: Path) -> _Doc:
    doc = _Doc()
    doc.feed(path.read_text(encoding="utf-8"))
    return doc


def test_full_data_draws_every_section_in_thesis_order(full_figs: list) -> None:
    assert [f.section.key for f in full_figs] == [s.key for s in CORE_SECTIONS]
    assert [s.figure_ref for s in CORE_SECTIONS] == [
        "Fig. 4.3b", "Fig. 4.4a", "Fig. 4.4b", "Fig. 4.4c/d", "Fig. 4.5", "Fig. 4.6", "Fig. 4.7", "Fig. 4.8"]
    assert all(f.measurable and f.note is None for f in full_figs)


def test_missing_parts_become_notes_with_the_reason(partial: ReportData) -> None:
    figs = {f.section.key: f for f in build_figures(partial)}
    gone = {k for k, f in figs.items() if not f.measurable}
    assert gone == {"exec", "dt_B", "delivery", "clock"}
    assert figs["exec"].note == f"{NOT_MEASURABLE}: no scope capture of the controller's GPIO pulses among the sources"
    assert figs["dt_B"].note == f"{NOT_MEASURABLE}: no controller-side capture among the sources"
    # D_q2 = T_r - dt_P is still known from the plant side: the queuing figure stays, panel (a) says why not
    q = figs["queuing"].figure
    texts = [t.get_text() for ax in q.axes for t in ax.texts]
    assert any(t.startswith(NOT_MEASURABLE) for t in texts)


def test_generic_reason_names_what_is_needed(full: ReportData) -> None:
    rounds = full.rounds.copy()
    rounds["dt_B"] = pd.array([pd.NA] * len(rounds), dtype="Int64")
    rounds["T_r"] = pd.array([pd.NA] * len(rounds), dtype="Int64")
    data = ReportData(full.title, full.rig_name, full.sources, full.summary, rounds, full.clock, None, [])
    figs = {f.section.key: f for f in build_figures(data)}
    assert not figs["dt_B"].measurable and "controller-side capture" in (figs["dt_B"].note or "")
    assert not figs["roundtrip"].measurable
    assert figs["exec"].measurable  # falls back to the per-round T_e column


def test_everything_unknown_still_renders(tmp_path: Path) -> None:
    n = 50
    cols: dict[str, object] = {c: pd.array([pd.NA] * n, dtype="Int64") for c in REQUIRED_COLUMNS}
    cols["round"] = pd.array(range(n), dtype="Int64")
    cols["fate"] = ["unknown"] * n
    for flag in ("controller_empty", "plant_empty", "stale"):
        cols[flag] = [False] * n
    data = ReportData("empty", "rig", {}, {"rounds": n, "sample_time_s": None}, pd.DataFrame(cols), {}, None, [])
    figs = build_figures(data)
    assert not any(f.measurable for f in figs)
    html = render_html(data, tmp_path / "r.html", figures=figs, generated=WHEN)
    text = html.read_text(encoding="utf-8")
    assert text.count(f"{NOT_MEASURABLE}:") == len(CORE_SECTIONS)
    assert "<img" not in text
    pdf = render_pdf(data, tmp_path / "r.pdf", figures=figs, generated=WHEN)
    assert pdf.read_bytes().startswith(b"%PDF")


def test_html_is_self_contained_and_every_image_decodes(full_html: Path) -> None:
    path = full_html
    text = path.read_text(encoding="utf-8")
    doc = _parse(path)
    assert not re.search(r"https?://|url\(|@import|//[a-z0-9.-]+\.[a-z]{2,}/", text, re.IGNORECASE)
    assert not any(tag in ("link", "iframe", "object", "embed") for tag, _ in doc.tags)
    # the round explorer's data block and its own inline script; nothing loaded
    scripts = [a for t, a in doc.tags if t == "script"]
    assert len(scripts) == 2 and all("src" not in a for a in scripts)
    for tag, attrs in doc.tags:
        for name in ("src", "href"):
            value = attrs.get(name)
            if value is not None:
                assert value.startswith(("data:image/png;base64,", "#")), (tag, value[:60])
    images = [a["src"] for t, a in doc.tags if t == "img"]
    assert len(images) == len(CORE_SECTIONS)
    for src in images:
        assert src is not None
        pixels = mpimg.imread(io.BytesIO(base64.b64decode(src.split(",", 1)[1])), format="png")
        assert pixels.shape[0] > 300 and pixels.shape[1] > 800
        assert pixels[..., :3].std() > 0.05  # not a blank image
    assert path.stat().st_size < 3_000_000


def test_html_front_matter_and_tables(full: ReportData, full_html: Path) -> None:
    words = " ".join(_parse(full_html).text)
    for expected in ("2026-12-12 01:02:03 UTC", "synthetic", "captures/controller.pcap", "hiltime", "0.1.0"):
        assert expected in words
    counts = full.summary["counts"]
    counts_table = next(t for t in summary_tables(full) if t.caption == "Counts")
    assert dict(counts_table.rows)["Dropped at the full controller buffer"] == str(counts["controller_buffer_drops"])
    assert dict(counts_table.rows)["Controller read an empty buffer"] == str(counts["controller_empty_reads"])
    latency = next(t for t in summary_tables(full) if t.caption == "Latency statistics")
    delivery = latency.rows[0]
    assert delivery[0] == "Delivery time T_d" and delivery[-1] == "ms"
    assert float(delivery[1]) == pytest.approx(full.summary["delivery_s"]["median"] * 1e3, rel=1e-3)
    assert delivery[2] == "—"  # no mean in the summary: unknown, not invented
    clock = dict(next(t for t in summary_tables(full) if t.caption.startswith("Clock")).rows)
    assert clock["drift"] == f"{full.summary['clock']['drift_ppm']:.6g} ppm"
    assert clock["  step at round 5210"] == "+2.1 ms"
    for section in CORE_SECTIONS:
        assert section.title in words and section.caption in words


def test_user_text_is_escaped(full: ReportData, tmp_path: Path) -> None:
    data = ReportData('<script>alert("x")</script> & $\\alpha$', full.rig_name, {"a&b": "<p>"}, full.summary,
                      full.rounds.head(200), {}, None, ["<b>note</b>"])
    text = render_html(data, tmp_path / "r.html", figures=[]).read_text(encoding="utf-8")
    assert "<script>alert" not in text and "&lt;script&gt;" in text and "&lt;b&gt;note&lt;/b&gt;" in text
    render_pdf(data, tmp_path / "r.pdf", figures=[])  # '$' in the title must not break matplotlib's mathtext


def test_adding_a_section_is_one_list_entry(full: ReportData, tmp_path: Path) -> None:
    def draw_stale(data: ReportData, fig) -> None:  # type: ignore[no-untyped-def]
        stale = data.flag("stale")
        if not stale.any():
            raise NotMeasurable("no stale rounds")
        fig.subplots().plot(data.round_numbers()[stale], np.ones(int(stale.sum())), "|")

    def draw_never(data: ReportData, fig) -> None:  # type: ignore[no-untyped-def]
        raise NotMeasurable("the model is not part of this issue")

    extra = [*CORE_SECTIONS, Section("stale", "Stale commands", "new", "Rounds without a fresh command.", draw_stale),
             Section("model", "Model validation", "Fig. 4.10", "Later.", draw_never)]
    figs = build_figures(full, extra)
    assert [f.measurable for f in figs[-2:]] == [True, False]
    text = render_html(full, tmp_path / "r.html", figures=figs).read_text(encoding="utf-8")
    assert 'id="stale"' in text and f"{NOT_MEASURABLE}: the model is not part of this issue" in text
    assert text.count("<img") == len(CORE_SECTIONS) + 1


def test_long_capture_is_decimated_and_keeps_its_spike() -> None:
    data = example_report_data(200_000, drift_ppm=40.0, seed=5)
    spike_round = 123_456
    rounds = data.rounds.copy()
    rounds.loc[spike_round, "dt_P"] = 40_000_000  # one 40 ms outlier among ~2.5 ms
    data = ReportData(data.title, data.rig_name, data.sources, data.summary, rounds, data.clock, data.exec_ns, [])
    figs = {f.section.key: f for f in build_figures(data, [s for s in CORE_SECTIONS if s.key == "dt_P"])}
    ax = figs["dt_P"].figure.axes[0]
    (line,) = [ln for ln in ax.lines if len(ln.get_xdata()) > 100]
    xs, ys = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    width, height = ax.bbox.width, ax.bbox.height
    assert xs.size <= width * height and xs.size < 0.5 * len(rounds)
    assert spike_round in xs and ys[xs == spike_round][0] == pytest.approx(40.0)  # ms
    assert ax.get_ylim()[1] > 40.0
    assert line.get_rasterized()  # dense clouds are raster in the PDF


def test_bad_input_and_unwritable_output(full: ReportData, tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="missing column"):
        ReportData("t", "r", {}, {}, full.rounds.drop(columns=["T_r"]), {}, None, [])
    minus_one = full.rounds.copy()
    minus_one["T_r"] = -1  # unknown is pd.NA in a DataFrame (hiltime.schema), never -1
    with pytest.raises(ParameterError, match="holds -1"):
        ReportData("t", "r", {}, {}, minus_one, {}, None, [])
    with pytest.raises(ParameterError, match="not a nanosecond column"):
        full.ns("fate")  # type: ignore[arg-type]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="cannot write report"):
        render_html(full, blocker / "r.html", figures=[])
    with pytest.raises(OutputError, match="cannot write report"):
        render_pdf(full, blocker / "r.pdf", figures=[])


@pytest.mark.skipif(shutil.which("pdftoppm") is None or shutil.which("pdfinfo") is None,
                    reason="poppler-utils (pdftoppm, pdfinfo) not installed; .ci/run installs it")
def test_pdf_pages_are_a4_and_not_blank(full: ReportData, full_figs: list, tmp_path: Path) -> None:
    pdf = render_pdf(full, tmp_path / "report.pdf", figures=full_figs, generated=WHEN)
    info = subprocess.run(["pdfinfo", str(pdf)], capture_output=True, text=True, check=True).stdout
    pages = int(re.search(r"Pages:\s+(\d+)", info).group(1))  # type: ignore[union-attr]
    figure_pages = range(2, 2 + len(CORE_SECTIONS))
    # findings, notes, one per figure, then the appendix of all summary values (one page or two)
    assert 1 + 1 + len(CORE_SECTIONS) + 1 <= pages <= 1 + 1 + len(CORE_SECTIONS) + 2
    assert "(A4)" in info and re.search(r"Title:\s+" + re.escape(full.title), info)
    subprocess.run(["pdftoppm", "-png", "-r", "50", str(pdf), str(tmp_path / "page")], check=True)
    images = sorted(tmp_path.glob("page-*.png"))
    assert len(images) == pages
    for i, image in enumerate(images):
        px = mpimg.imread(image)[..., :3]
        ink = float((px.mean(axis=2) < 0.8).mean())
        assert ink > (0.01 if i in figure_pages else 0.002), (image.name, ink)
        if i in figure_pages:  # figure pages have colour (data), not only black text
            assert float((px.max(axis=2) - px.min(axis=2) > 0.15).mean()) > 0.003, image.name
    assert pdf.stat().st_size < 2_000_000


@pytest.mark.slow
def test_hour_long_capture_stays_light(tmp_path: Path) -> None:
    """720,000 rounds (1 h at 5 ms): a few MB of HTML, a light PDF (timing: bench/bench_report.py)."""
    data = example_report_data(720_000, drift_ppm=40.0, step_at=360_000, seed=7)
    figs = build_figures(data)
    html = render_html(data, tmp_path / "r.html", figures=figs)
    pdf = render_pdf(data, tmp_path / "r.pdf", figures=figs)
    assert all(f.measurable for f in figs)
    assert html.stat().st_size < 4_000_000
    assert pdf.stat().st_size < 3_000_000
