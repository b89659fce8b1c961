"""From an :class:`~hiltime.analysis.Analysis` to the report's input, :class:`ReportData`.

The only place where the report meets the analyzer: the per-round table, the clock's
offset series, the summary (with the control prediction and the validation when the
analysis has them) and what the payload layout cannot determine.

Examples
--------
>>> from hiltime.report.assemble import report_data     # doctest: +SKIP
>>> data = report_data(hiltime.analyze("captures/sim-slow"))  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..units import ns_to_s
from .data import ReportData
from .figures import build_figures
from .html import render_html
from .pdf import render_pdf

if TYPE_CHECKING:  # the analyzer does not need the report; only its types are used here
    from ..analysis import Analysis


def clock_series(a: Analysis) -> dict[str, Any]:
    """The clock section's data (see :attr:`ReportData.clock`); empty when the clock is unknown."""
    if a.clock is None:
        return {}
    c = a.timeline.cols
    ok = (c["t_PO"] >= 0) & (c["t_PD"] >= 0)
    t_ref = c["t_PO"][ok]
    apparent = c["t_PD"][ok] - t_ref
    d_fwd = c["d_fwd"][ok]
    dmin = int(d_fwd[d_fwd >= 0].min()) if (d_fwd >= 0).any() else 0
    return {
        "t_ref_ns": t_ref.astype(np.int64),
        "offset_ns": (apparent - dmin).astype(np.int64),
        "fit_offset_ns": np.asarray(a.clock.offset_at(t_ref), dtype=np.int64),
        "drift_ppm": float(a.clock.drift_ppm),
        "offset_s": a.clock_summary()["offset_s"],
        "steps": [
            {"round": a.round_at(int(s.ref_time_ns)), "ref_time_ns": int(s.ref_time_ns), "size_s": ns_to_s(int(s.size_ns))}
            for s in a.clock.steps
        ],
    }


def report_data(a: Analysis, title: str | None = None) -> ReportData:
    """Turn an :class:`~hiltime.analysis.Analysis` into the report's input.

    Parameters
    ----------
    a : Analysis
        With its later stages (``a.control``, ``a.validation``) when they were run:
        their sections are in the report then.
    title : str, optional
        The report's title (default: "Timing report: <rig name>").
    """
    return ReportData(
        title=title or f"Timing report: {a.rig.name}",
        rig_name=a.rig.name,
        sources=dict(a.sources),
        summary=a.summary,
        rounds=a.rounds,
        clock=clock_series(a),
        exec_ns=a.exec_ns,
        notes=[f"warning: {w}" for w in a.warnings] + list(a.notes) + list(a.timeline.notes),
        # what the payload layout cannot determine, and why (the sections say so instead of a plot)
        reasons={q: f"{q} is not measurable with payload layout '{a.timeline.layout.name}': {why}"
                 for q, why in a.timeline.layout.unknown().items()},
        control=a.control.to_pandas() if a.control is not None else None,
        validation=a.validation,
    )


def render(a: Analysis, html: str | Path | None = None, pdf: str | Path | None = None, *, title: str | None = None,
           progress: Callable[[str], object] | None = None) -> None:
    """Write the report of ``a`` as HTML and/or PDF to these paths (the figures drawn once for both).

    The paths are written as given: a caller that needs atomic, refused-unless-forced outputs
    stages them (:class:`hiltime.outdir.Outputs`, as :meth:`Analysis.write_report` does)."""
    if html is None and pdf is None:
        return
    data = report_data(a, title)
    figures = build_figures(data)
    if html is not None:
        if progress is not None:
            progress("writing the HTML report")
        render_html(data, html, figures=figures)
    if pdf is not None:
        if progress is not None:
            progress("writing the PDF report")
        render_pdf(data, pdf, figures=figures)
