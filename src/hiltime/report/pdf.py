"""PDF report via matplotlib's PdfPages: a title page with the tables, then one page per figure.

Text and axes stay vector; dot clouds with many points are rasterized (see
:data:`hiltime.report.sections.RASTER_ABOVE`) so the file stays light.
"""

from __future__ import annotations

import textwrap
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from datetime import datetime
from pathlib import Path

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure
from matplotlib.text import Text

from .. import __version__
from ..outdir import atomic_path
from .data import ReportData
from .figures import ReportFigure, build_figures
from .findings import findings, key_figures
from .meta import front_matter
from .style import FIG_SIZE, RC, mpl_text
from .summary import Table, summary_tables

#: Dots per inch of the rasterized parts of the PDF.
RASTER_DPI = 150
#: Notes listed in the PDF (the HTML lists more).
MAX_PDF_NOTES = 30
#: Characters per line of a finding on page 1 (8.5 pt DejaVu Sans over 0.9 of the page).
FINDING_CHARS = 150
#: Page width of one character of 8.5 pt DejaVu Sans (a wide average: digits, capitals).
CHAR_W = 0.0062
#: A table's last column is never narrower than this many characters.
MIN_CHARS = 12
#: Lowest text line of a page (the footer is below).
BOTTOM_MARGIN = 0.05


class _Column:
    """Writes lines of text down a column of a page, in figure coordinates."""

    def __init__(self, fig: Figure, x: float, y: float, width: float, line: float = 0.021) -> None:
        self.fig, self.x, self.y, self.width, self.line = fig, x, y, width, line

    def text(self, s: str, size: float = 9.0, weight: str = "normal", indent: float = 0.0,
             colour: str = "#1a1a1a", family: str = "DejaVu Sans") -> None:
        self.fig.text(self.x + indent, self.y, mpl_text(s), fontsize=size, fontweight=weight,
                      color=colour, family=family, va="top")
        self.y -= self.line * size / 9.0

    def _cells(self, t: Table) -> tuple[list[float], list[list[list[str]]]]:
        """Column positions and each row's cells wrapped to their column (a row may take lines)."""
        rows = ([t.header] if len(t.header) > 2 else []) + list(t.rows)
        ncol = max((len(r) for r in rows), default=1)
        # each column as wide as its longest cell (8.5 pt DejaVu Sans: ~CHAR_W page widths a
        # character), the last one what the column leaves, at least MIN_CHARS
        chars = [max((len(r[i]) for r in rows if i < len(r)), default=0) for i in range(ncol)]
        widths = [n * CHAR_W + 0.012 for n in chars]
        last = max(self.width - sum(widths[:-1]), MIN_CHARS * CHAR_W)
        widths[-1] = min(widths[-1], last)
        limits = [max(int((w - 0.012) / CHAR_W), MIN_CHARS) for w in widths]
        xs = [self.x + sum(widths[:i]) for i in range(ncol)]
        wrapped = [[textwrap.wrap(cell, limits[i], break_on_hyphens=False) or [""] for i, cell in enumerate(row)]
                   for row in rows]
        return xs, wrapped

    def rows_that_fit(self, t: Table) -> int:
        """How many of ``t``'s rows fit below the current position (caption and heading included)."""
        step = self.line * 8.5 / 9.0
        room = self.y - self.line * 10 / 9.0 - BOTTOM_MARGIN
        _, wrapped = self._cells(t)
        if len(t.header) > 2:
            room -= step
            wrapped = wrapped[1:]
        n = 0
        for row in wrapped:
            room -= step * max(len(c) for c in row)
            if room < 0:
                break
            n += 1
        return n

    def table(self, t: Table) -> None:
        """Caption, rule, (heading row when more than two columns), rows; columns as wide as their text."""
        self.text(t.caption, size=10, weight="bold")
        self.fig.add_artist(matplotlib.lines.Line2D(
            [self.x, self.x + self.width], [self.y + 0.004] * 2, color="#1f77b4", linewidth=0.8))
        xs, rows = self._cells(t)
        step = self.line * 8.5 / 9.0
        for r, row in enumerate(rows):
            if self.y < BOTTOM_MARGIN:  # page full (callers split tables with rows_that_fit)
                self.text(f"… {len(rows) - r} more rows in the HTML report", size=8, colour="#9a6700")
                break
            head = len(t.header) > 2 and r == 0
            for x, lines in zip(xs, row, strict=False):
                for k, line in enumerate(lines):
                    self.fig.text(x, self.y - k * step, mpl_text(line), fontsize=8.5, va="top", family="DejaVu Sans",
                                  fontweight="bold" if head else "normal", color="#444444" if head else "#1a1a1a")
            self.y -= step * max(len(c) for c in row)
        self.y -= self.line * 0.6


def _new_page() -> Figure:
    fig = Figure(figsize=FIG_SIZE)
    FigureCanvasAgg(fig)
    return fig


def _title_page(data: ReportData, figures: list[ReportFigure], generated: datetime | None) -> list[Figure]:
    """Page 1: the findings in sentences, then the key figures (the full tables are in the appendix)."""
    fig = _new_page()
    fig.text(0.05, 0.94, mpl_text(data.title), fontsize=20, fontweight="bold", va="top")
    fig.text(0.05, 0.89, "Timing report of a network-based hardware-in-the-loop simulation",
             fontsize=11, color="#444444", va="top")
    fig.add_artist(matplotlib.lines.Line2D([0.05, 0.95], [0.87, 0.87], color="#1f77b4", linewidth=1.5))
    top = _Column(fig, 0.05, 0.855, 0.9, line=0.0205)
    top.text("Findings", size=11, weight="bold")
    for f in findings(data):
        wrapped = textwrap.wrap(f.text, FINDING_CHARS) or [""]
        for i, line in enumerate(wrapped):
            top.text(("• " if i == 0 else "   ") + line, size=8.5)
        top.y -= 0.004
    top.y -= 0.008
    left = _Column(fig, 0.05, top.y, 0.55)
    right = _Column(fig, 0.66, top.y, 0.29)
    key = key_figures(data)
    fit = left.rows_that_fit(key)
    left.table(Table(key.caption, key.header, key.rows[:fit]))
    # a path's end says which file it is (the appendix and the HTML have it whole)
    facts = Table("Report", ("", ""), [(k, v if len(v) <= 40 else "…" + v[-39:])
                                       for k, v in front_matter(data, generated)])
    right.table(facts)
    right.text("The figures follow; all summary values are in the appendix.", size=8, colour="#444444")
    pages = [fig]
    if fit < len(key.rows):  # long findings: the rest of the key table on a page of its own
        more = _new_page()
        _Column(more, 0.05, 0.94, 0.6).table(Table(f"{key.caption} (continued)", key.header, key.rows[fit:]))
        pages.append(more)
    return pages


def _appendix_pages(data: ReportData, figures: list[ReportFigure]) -> list[Figure]:
    """The full tables of the summary and the list of sections, on as many pages as they need."""
    pages: list[Figure] = []

    def page() -> tuple[_Column, _Column]:
        fig = _new_page()
        pages.append(fig)
        fig.text(0.05, 0.965, "Appendix: all summary values" + (" (continued)" if len(pages) > 1 else ""),
                 fontsize=14, fontweight="bold", va="top")
        return _Column(fig, 0.05, 0.91, 0.42), _Column(fig, 0.53, 0.91, 0.42)

    cols = list(page())
    contents: list[tuple[str, ...]] = []
    for i, rf in enumerate(figures, start=1):
        contents.append((f"{i}. {rf.section.title} ({rf.section.figure_ref})",))
        contents += [("      " + line,) for line in textwrap.wrap("" if rf.measurable else (rf.note or ""), 80)]
    blocks: list[Table] = [*summary_tables(data), Table("Sections", ("", ""), contents)]
    for t in blocks:
        rows, caption = list(t.rows), t.caption
        while rows:
            col = min(cols, key=lambda c: -c.y)  # the emptier column
            fit = col.rows_that_fit(t)
            if fit < 1 and col.y < 0.9:
                cols = list(page())
                continue
            fit = max(fit, 1)  # a row taller than a page: on a page of its own (table() cuts it short)
            col.table(Table(t.caption, t.header, rows[:fit]))
            rows = rows[fit:]
            if rows:
                t = Table(f"{caption} (continued)", t.header, rows)  # once, however many pages it takes
    return pages


def _notes_page(data: ReportData) -> Figure:
    fig = _new_page()
    col = _Column(fig, 0.05, 0.94, 0.9)
    col.text(f"Notes ({len(data.notes)})", size=14, weight="bold")
    lines = shown = 0
    for note in data.notes:
        wrapped = textwrap.wrap(note, 150) or [""]
        if lines + len(wrapped) > MAX_PDF_NOTES:
            break
        for i, line in enumerate(wrapped):
            col.text(("• " if i == 0 else "  ") + line, size=8, family="DejaVu Sans Mono")
        lines += len(wrapped)
        shown += 1
    if shown < len(data.notes):
        col.text(f"… and {len(data.notes) - shown} more (the HTML report lists up to 200)", size=8)
    return fig


def _decorate(fig: Figure, number: int, rf: ReportFigure, page: int, title: str) -> list[Text]:
    """Page header, caption and footer; returned so they can be removed after saving."""
    s = rf.section
    caption = "\n".join(textwrap.wrap(f"{s.figure_ref}. {s.caption}", 150))
    return [
        fig.text(0.05, 0.965, mpl_text(f"{number}. {s.title}"), fontsize=14, fontweight="bold", va="top"),
        fig.text(0.95, 0.965, mpl_text(s.figure_ref), fontsize=10, color="#666666", va="top", ha="right"),
        fig.text(0.05, 0.07, mpl_text(caption), fontsize=8.5, va="top", color="#333333"),
        fig.text(0.95, 0.012, f"page {page}", fontsize=7.5, color="#777777", ha="right"),
        fig.text(0.05, 0.012, mpl_text(title), fontsize=7.5, color="#777777"),
    ]


@contextmanager
def _pdf_pages(path: Path, meta: dict[str, str]) -> Iterator[PdfPages]:
    """``PdfPages`` that, after an error or Ctrl-C inside a page, closes without a word.

    A page interrupted half-written leaves matplotlib's PDF writer inconsistent, and closing it
    then raises its own error (seen: ``AssertionError: No offset for object 16 (length of content
    stream)`` after a Ctrl-C in ``savefig``), which replaced the KeyboardInterrupt with a
    traceback.  The temporary file is discarded anyway.
    """
    pdf = PdfPages(path, metadata=meta)  # type: ignore[arg-type]
    try:
        yield pdf
    except BaseException:
        with suppress(Exception):
            pdf.close()
        raise
    pdf.close()


def render_pdf(
    data: ReportData,
    path: str | Path,
    *,
    figures: list[ReportFigure] | None = None,
    generated: datetime | None = None,
) -> Path:
    """Write the report as a PDF: title page with the tables, then one A4 page per figure.

    Parameters
    ----------
    data : ReportData
        What the analyzer measured.
    path : str or Path
        Output file; replaced atomically (callers check with :func:`hiltime.outdir.check_output_path`).
    figures : list of ReportFigure, optional
        Figures from :func:`build_figures`, to share them with :func:`render_html`.
    generated : datetime, optional
        Generation time shown (default now).

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> render_pdf(data, "out/report.pdf")  # doctest: +SKIP
    PosixPath('out/report.pdf')
    """
    out = Path(path)
    figs = figures if figures is not None else build_figures(data)
    meta = {"Title": data.title, "Creator": f"hiltime {__version__}", "Subject": f"rig {data.rig_name}"}
    # all pages go to a temporary file beside ``out``: an interrupted run never leaves a short PDF
    with atomic_path(out, what="report") as tmp, matplotlib.rc_context(RC), _pdf_pages(tmp, meta) as pdf:  # type: ignore[arg-type]
        page = 1
        for fig in _title_page(data, figs, generated):
            pdf.savefig(fig)
            page += 1
        if data.notes:
            pdf.savefig(_notes_page(data))
            page += 1
        number = 0
        for rf in figs:
            number += 1
            if rf.figure is None:
                continue
            added = _decorate(rf.figure, number, rf, page, data.title)
            try:
                pdf.savefig(rf.figure, dpi=RASTER_DPI)
            finally:
                for artist in added:
                    artist.remove()
            page += 1
        for fig in _appendix_pages(data, figs):
            fig.text(0.95, 0.012, f"page {page}", fontsize=7.5, color="#777777", ha="right")
            pdf.savefig(fig)
            page += 1
    return out
