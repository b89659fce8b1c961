"""Self-contained HTML report: figures as base64 PNG, inline CSS, the round explorer's inline SVG and
script (:mod:`hiltime.report.explorer`), no external URLs."""

from __future__ import annotations

import base64
import io
from datetime import datetime
from html import escape
from pathlib import Path

from matplotlib.transforms import Bbox

from ..outdir import atomic_write_text
from .data import ReportData
from .explorer import CSS as EXPLORER_CSS
from .explorer import explorer_html
from .figures import ReportFigure, build_figures
from .findings import findings, key_figures
from .meta import front_matter
from .style import CROP_BOTTOM, CROP_TOP
from .summary import Table, summary_tables

#: At most this many notes are listed; the rest are counted.
MAX_NOTES = 200

_CSS = """
:root { color-scheme: light; }
body { font-family: "DejaVu Sans", "Liberation Sans", Arial, sans-serif; color: #1a1a1a;
       max-width: 1120px; margin: 2em auto; padding: 0 1.5em; line-height: 1.45; font-size: 14px; }
h1 { font-size: 1.7em; margin-bottom: 0.2em; border-bottom: 2px solid #1f77b4; padding-bottom: 0.2em; }
h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #ccc; padding-bottom: 0.15em; }
h2 .ref { font-weight: normal; color: #666; font-size: 0.8em; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.95em; }
caption { text-align: left; font-weight: bold; padding-bottom: 0.2em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.7em; text-align: left; vertical-align: top; }
th { background: #f0f4f8; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
table.meta td:first-child { color: #555; white-space: nowrap; }
.tables { display: flex; flex-wrap: wrap; gap: 0 2em; }
figure { margin: 0.5em 0 1em; page-break-inside: avoid; break-inside: avoid; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #333; font-size: 0.92em; margin-top: 0.3em; }
p.na { background: #fff8e1; border-left: 4px solid #f0b400; padding: 0.5em 0.8em; }
ul.findings li { margin-bottom: 0.45em; }
table.key td:nth-child(2) { font-variant-numeric: tabular-nums; }
ul.notes li { font-family: "DejaVu Sans Mono", monospace; font-size: 0.85em; }
nav ol { columns: 2; }
footer { margin-top: 3em; color: #777; font-size: 0.85em; border-top: 1px solid #ccc; padding-top: 0.5em; }
@page { size: A4 landscape; margin: 12mm; }
@media print { body { max-width: none; margin: 0; } h2 { break-before: page; } }
"""


def _table(t: Table, css_class: str = "") -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in t.header)
    body = "".join(
        "<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>" for row in t.rows
    )
    cls = f' class="{css_class}"' if css_class else ""
    return f"<table{cls}><caption>{escape(t.caption)}</caption><tr>{head}</tr>{body}</table>"


def findings_html(data: ReportData) -> str:
    """The findings in sentences and the key-figures table, as an HTML fragment (the report's
    top; also what a notebook shows of an analysis)."""
    return "\n".join(['<ul class="findings">',
                      *(f'<li data-topic="{escape(f.topic)}">{escape(f.text)}</li>' for f in findings(data)),
                      "</ul>", _table(key_figures(data), "key")])


def _png_data_uri(rf: ReportFigure) -> str:
    assert rf.figure is not None
    buf = io.BytesIO()
    w, h = rf.figure.get_size_inches()
    # crop the page margins the PDF fills with header and caption (a fixed box: "tight" costs a draw)
    box = Bbox.from_extents(0.0, CROP_BOTTOM * h, w, CROP_TOP * h)
    rf.figure.savefig(buf, format="png", dpi=rf.figure.dpi, bbox_inches=box, metadata={"Software": None})
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _section(number: int, rf: ReportFigure) -> str:
    s = rf.section
    head = (f'<section id="{escape(s.key)}"><h2>{number}. {escape(s.title)} '
            f'<span class="ref">({escape(s.figure_ref)})</span></h2>')
    if rf.figure is None:
        return head + f'<p class="na">{escape(rf.note or "")}</p></section>'
    return head + (
        f'<figure><img src="{_png_data_uri(rf)}" alt="{escape(s.title)}">'
        f"<figcaption><b>{escape(s.figure_ref)}.</b> {escape(s.caption)}</figcaption></figure></section>"
    )


def html_document(data: ReportData, figures: list[ReportFigure], generated: datetime | None = None) -> str:
    """The whole report as one HTML string (see :func:`render_html`)."""
    front = front_matter(data, generated)
    facts = dict(front)
    meta_rows = "".join(f"<tr><td>{escape(k)}</td><td>{escape(v)}</td></tr>" for k, v in front)
    toc = "".join(
        f'<li><a href="#{escape(rf.section.key)}">{escape(rf.section.title)}</a>'
        f'{"" if rf.measurable else " (not measurable)"}</li>' for rf in figures
    )
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{escape(data.title)}</title><style>{_CSS}{EXPLORER_CSS}</style></head><body>",
        f"<header><h1>{escape(data.title)}</h1><p>Timing report of a network-based "
        f"hardware-in-the-loop simulation</p></header>",
        '<section id="summary"><h2 style="break-before: auto">Findings</h2>',
        findings_html(data),
        explorer_html(data),
    ]
    if data.notes:
        shown = data.notes[:MAX_NOTES]
        more = len(data.notes) - len(shown)
        parts.append(f"<h3>Notes ({len(data.notes)})</h3><ul class=\"notes\">")
        parts += [f"<li>{escape(n)}</li>" for n in shown]
        if more:
            parts.append(f"<li>… and {more} more</li>")
        parts.append("</ul>")
    parts.append(f'<nav><h2 style="break-before: auto">Contents</h2><ol>{toc}'
                 '<li><a href="#appendix">Appendix: all summary values</a></li></ol></nav>')
    parts.append("</section>")
    parts += [_section(i, rf) for i, rf in enumerate(figures, start=1)]
    parts += ['<section id="appendix"><h2>Appendix: all summary values</h2>',
              f'<table class="meta"><caption>Report</caption>{meta_rows}</table><div class="tables">',
              *(_table(t) for t in summary_tables(data)), "</div></section>"]
    parts.append(f"<footer>{escape(data.title)} · generated {escape(facts['generated'])} · "
                 f"hiltime {escape(facts['hiltime'])}</footer></body></html>")
    return "\n".join(parts)


def render_html(
    data: ReportData,
    path: str | Path,
    *,
    figures: list[ReportFigure] | None = None,
    generated: datetime | None = None,
) -> Path:
    """Write the report as one self-contained HTML file (opens offline).

    Parameters
    ----------
    data : ReportData
        What the analyzer measured.
    path : str or Path
        Output file; replaced atomically (callers check with :func:`hiltime.outdir.check_output_path`).
    figures : list of ReportFigure, optional
        Figures from :func:`build_figures`, to share them with :func:`render_pdf`.
    generated : datetime, optional
        Generation time shown (default now).

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> render_html(data, "out/report.html")  # doctest: +SKIP
    PosixPath('out/report.html')
    """
    out = Path(path)
    text = html_document(data, figures if figures is not None else build_figures(data), generated)
    atomic_write_text(out, text, what="report")  # a temporary file beside it, moved into place when complete
    return out
