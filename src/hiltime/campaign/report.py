"""The campaign's and the sweep's reports: one self-contained HTML (figures as PNG data URIs,
a sortable table with a few lines of inline script, no remote request) and a PDF.

Drawing never computes: every number comes from the rows and the quantiles the workers
sent back.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from .. import __version__
from ._files import write_atomic
from .columns import COUNTS

if TYPE_CHECKING:
    from types import ModuleType

    from matplotlib.figure import Figure

    from .batch import Campaign
    from .runs import RunResult
    from .sweep import Sweep

#: Box plots and labels per figure: past this many runs, the table still has them all.
MAX_RUNS_DRAWN = 60

_CSS = """
body { font-family: "DejaVu Sans", "Liberation Sans", Arial, sans-serif; color: #1a1a1a; max-width: 1200px;
       margin: 2em auto; padding: 0 1.5em; line-height: 1.45; font-size: 14px; }
h1 { font-size: 1.6em; border-bottom: 2px solid #1f77b4; padding-bottom: 0.2em; }
h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; }
th { background: #f0f4f8; }
table.sortable th { cursor: pointer; user-select: none; }
table.sortable th.asc::after { content: " \\25B2"; } table.sortable th.desc::after { content: " \\25BC"; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
div.wide { overflow-x: auto; }
tr.error td { background: #fdecea; }
figure { margin: 0.5em 0 1em; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
p.na { background: #fff8e1; border-left: 4px solid #f0b400; padding: 0.5em 0.8em; }
footer { margin-top: 3em; color: #777; font-size: 0.85em; border-top: 1px solid #ccc; }
"""

# Click a header to sort by it (numbers by value, unknown last); click again to reverse.
_SORT_JS = """
document.querySelectorAll('table.sortable').forEach(function (table) {
  var heads = table.querySelectorAll('thead th');
  heads.forEach(function (th, col) {
    th.addEventListener('click', function () {
      var asc = !th.classList.contains('asc');
      heads.forEach(function (h) { h.classList.remove('asc', 'desc'); });
      th.classList.add(asc ? 'asc' : 'desc');
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col].getAttribute('data-v'), y = b.cells[col].getAttribute('data-v');
        if (x === '' && y === '') return 0;
        if (x === '') return 1;
        if (y === '') return -1;
        var nx = parseFloat(x), ny = parseFloat(y), r;
        r = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
        return asc ? r : -r;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _cell(v: Any, digits: int = 4) -> tuple[str, str]:
    """(shown text, sort key) of a table cell; unknown = '' and shown as 'unknown'."""
    if v is None or v is pd.NA or (isinstance(v, float) and not math.isfinite(v)):
        return "unknown", ""
    if isinstance(v, bool | np.bool_):
        return ("yes" if v else "no"), str(int(bool(v)))
    if isinstance(v, int | np.integer):
        return str(int(v)), str(int(v))
    if isinstance(v, float | np.floating):
        return f"{float(v):.{digits}g}", repr(float(v))
    if isinstance(v, list | tuple | np.ndarray):
        s = "; ".join(str(x) for x in v)
        return s, s
    return str(v), str(v)


def _sortable(df: pd.DataFrame, columns: Sequence[tuple[str, str]], row_class: Callable[[pd.Series], str] | None = None) -> str:
    """A table that sorts on a click; a column labelled ``(ms)`` shows its seconds in ms."""
    head = "".join(f"<th>{escape(label)}</th>" for _, label in columns)
    body = []
    for _, r in df.iterrows():
        cls = row_class(r) if row_class else ""
        cells = []
        for c, label in columns:
            v = r[c]
            if label.endswith("(ms)") and v is not None and v is not pd.NA:
                v = float(v) * 1e3
            text, key = _cell(v)
            num = ' class="num"' if key and key.lstrip("-").replace(".", "", 1).replace("e-", "").replace("e+", "").isdigit() else ""
            cells.append(f'<td{num} data-v="{escape(key)}">{escape(text)}</td>')
        body.append(f'<tr{f" class={chr(34)}{cls}{chr(34)}" if cls else ""}>' + "".join(cells) + "</tr>")
    return (f'<div class="wide"><table class="sortable"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table></div>')


def _document(title: str, intro: str, sections: list[tuple[str, str]]) -> str:
    generated = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             f"<title>{escape(title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{escape(title)}</h1>{intro}"]
    parts += [f"<section><h2>{escape(h)}</h2>{body}</section>" for h, body in sections]
    parts.append(f"<footer>generated {generated} · hiltime {escape(__version__)}</footer>")
    parts.append(f"<script>{_SORT_JS}</script></body></html>")
    return "\n".join(parts)


def _fig_html(fig: Figure | None, caption: str, missing: str) -> str:
    if fig is None:
        return f'<p class="na">{escape(missing)}</p>'
    return f'<figure><img src="{_png(fig)}" alt="{escape(caption)}"><figcaption>{escape(caption)}</figcaption></figure>'


def _write_pdf(path: Path, title: str, lines: list[str], figures: list[Figure], force: bool) -> Path:
    plt = _plt()
    from matplotlib.backends.backend_pdf import PdfPages

    def write(tmp: Path) -> None:
        with PdfPages(tmp, metadata={"Title": title, "Creator": f"hiltime {__version__}"}) as pdf:
            per_page = 48
            for start in range(0, max(len(lines), 1), per_page):
                fig = plt.figure(figsize=(11.69, 8.27))
                fig.text(0.04, 0.95, title if start == 0 else f"{title} (continued)", fontsize=14, weight="bold", va="top")
                fig.text(0.04, 0.90, "\n".join(lines[start:start + per_page]), fontsize=7.5, va="top", family="monospace")
                pdf.savefig(fig)
                plt.close(fig)
            for f in figures:
                pdf.savefig(f)

    return write_atomic(path, write, force)


# ------------------------------------------------------------------------------ campaign figures
def _labels(names: Sequence[str]) -> list[str]:
    return [n if len(n) <= 22 else n[:10] + "…" + n[-10:] for n in names]


def _drawn(camp: Campaign) -> list[RunResult]:
    return [r for r in camp.results if r.status == "ok"][:MAX_RUNS_DRAWN]


def fig_drift(camp: Campaign) -> Figure | None:
    runs = [r for r in _drawn(camp) if r.row.get("drift_ppm") is not None]
    if not runs:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(11, 3.8))
    x = np.arange(len(runs))
    ax.bar(x, [r.row["drift_ppm"] for r in runs], color="#1f77b4")
    ax.axhline(0, color="#444", lw=0.8)
    ax.set_xticks(x, _labels([r.name for r in runs]), rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("controller clock drift (ppm)")
    ax.set_title("Clock drift per run")
    fig.tight_layout()
    return fig


def fig_boxes(camp: Campaign) -> Figure | None:
    quantities = [("T_r", "round-trip time T_r"), ("T_d", "delivery time T_d"), ("D_q1", "queue controller D_q1"),
                  ("D_q2", "queue plant D_q2"), ("T_e", "execution time T_e")]
    runs = _drawn(camp)
    have = [(q, t) for q, t in quantities if any(r.quantiles.get(q) for r in runs)]
    if not have:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(have), 1, figsize=(11, 2.6 * len(have) + 0.8), squeeze=False, sharex=True)
    for ax, (q, title) in zip(axes[:, 0], have, strict=True):
        stats, pos = [], []
        for i, r in enumerate(runs):
            v = r.quantiles.get(q)
            if not v:
                continue
            lo, p1, q1, med, q3, p99, hi = (x * 1e3 for x in v)
            stats.append({"whislo": p1, "q1": q1, "med": med, "q3": q3, "whishi": p99, "fliers": [hi], "label": ""})
            pos.append(i)
        ax.bxp(stats, positions=pos, showfliers=True, widths=0.6,
               flierprops={"marker": ".", "markersize": 4, "markerfacecolor": "#d62728", "markeredgecolor": "#d62728"})
        ax.set_ylabel(f"{title}\n(ms)", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[-1, 0].set_xticks(np.arange(len(runs)), _labels([r.name for r in runs]), rotation=60, ha="right", fontsize=7)
    axes[0, 0].set_title("Latency per run: box = quartiles, whiskers = 1st and 99th percentile, dot = maximum")
    fig.tight_layout()
    return fig


def fig_counts(camp: Campaign) -> Figure | None:
    runs = _drawn(camp)
    if not runs:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(11, 4.2))
    x = np.arange(len(runs))
    w = 0.8 / len(COUNTS)
    for k, name in enumerate(COUNTS):
        vals = [r.row.get(name) for r in runs]
        known = [i for i, v in enumerate(vals) if v is not None]
        ax.bar(x[known] - 0.4 + (k + 0.5) * w, [vals[i] for i in known], w, label=name.replace("_", " "))
    ax.set_yscale("symlog", linthresh=1)
    ax.set_xticks(x, _labels([r.name for r in runs]), rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("count")
    ax.set_title("Losses, drops and empty reads per run (missing bar = not measurable)")
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    return fig


def effect_counts(camp: Campaign) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in camp.results:
        for e in filter(None, (x.strip() for x in str(r.row.get("effects") or "").split(","))):
            out[e] = out.get(e, 0) + 1
    return dict(sorted(out.items(), key=lambda t: (-t[1], t[0])))


def fig_effects(camp: Campaign) -> Figure | None:
    counts = effect_counts(camp)
    if not counts:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(counts) + 1.5))
    names = list(counts)
    ax.barh(np.arange(len(names)), [counts[n] for n in names], color="#2ca02c")
    ax.set_yticks(np.arange(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlabel("runs in which diagnose named the effect")
    ax.set_title("Effects named across runs")
    fig.tight_layout()
    return fig


_RUN_COLUMNS = [("run", "run"), ("status", "status"), ("rounds", "rounds"), ("drift_ppm", "drift (ppm)"),
                ("offset_s", "offset (s)"), ("delivery_median_s", "T_d median (ms)"), ("delivery_p99_s", "T_d p99 (ms)"),
                ("roundtrip_median_s", "T_r median (ms)"), ("roundtrip_p99_s", "T_r p99 (ms)"),
                ("queue_controller_median_s", "D_q1 median (ms)"), ("queue_plant_median_s", "D_q2 median (ms)"),
                ("exec_median_s", "T_e median (ms)"), ("wire_loss_fwd", "lost fwd"), ("wire_loss_rev", "lost rev"),
                ("controller_buffer_drops", "ctrl drops"), ("plant_buffer_drops", "plant drops"),
                ("controller_empty_reads", "ctrl empty"), ("plant_empty_reads", "plant empty")]


def write_campaign_reports(camp: Campaign, html: Path, pdf: Path, force: bool = True) -> list[Path]:
    """Write ``campaign.html`` and ``campaign.pdf``."""
    plt = _plt()
    df = camp.to_pandas()
    cols = list(_RUN_COLUMNS)
    if camp.diagnose:
        cols += [("gap_initial", "gap initial"), ("gap_final", "gap final"), ("effects", "effects")]
    df["n_warnings"] = [len(r.warnings) for r in camp.results]
    cols.append(("n_warnings", "warnings"))
    failed = camp.failed
    n_ok = len(camp.results) - len(failed)
    figs = [("Clock drift per run", fig_drift(camp), "no run with a clock estimate"),
            ("Latency distributions per run", fig_boxes(camp), "no latency measured in any run"),
            ("Counts per run", fig_counts(camp), "no run analyzed"),
            ("Effects named across runs", fig_effects(camp),
             "diagnose named no effect" if camp.diagnose else "the campaign ran without --diagnose")]
    more = f" (figures show the first {MAX_RUNS_DRAWN} runs; the table has all)" if n_ok > MAX_RUNS_DRAWN else ""
    intro = (f"<p>{len(camp.results)} runs: {n_ok} analyzed, {len(failed)} failed"
             f"{', diagnosed' if camp.diagnose else ''}. Directory {escape(str(camp.out))}{escape(more)}.</p>")
    sections = [("Runs (click a column to sort)",
                 _sortable(df, cols, row_class=lambda r: "error" if r["status"] != "ok" else ""))]
    for title, fig, missing in figs:
        sections.append((title, _fig_html(fig, title, missing)))
    if failed:
        fail = pd.DataFrame({"run": [r.name for r in failed], "path": [r.path for r in failed],
                             "error": [r.error for r in failed]})
        sections.append((f"Failed runs ({len(failed)})", _sortable(fail, [("run", "run"), ("path", "path"), ("error", "why")])))
    else:
        sections.append(("Failed runs", "<p>none</p>"))
    warned = [(r.name, w) for r in camp.results for w in r.warnings]
    if warned:
        wdf = pd.DataFrame({"run": [n for n, _ in warned], "warning": [w for _, w in warned]})
        sections.append((f"Warnings ({len(warned)})", _sortable(wdf, [("run", "run"), ("warning", "warning")])))
    out = [write_atomic(html, lambda t: t.write_text(_document("hiltime campaign", intro, sections), encoding="utf-8"), force)]
    lines = [f"{len(camp.results)} runs: {n_ok} analyzed, {len(failed)} failed.  {camp.out}", ""]
    lines.append(f"{'run':24s} {'status':6s} {'drift ppm':>10s} {'T_r med ms':>10s} {'T_r p99 ms':>10s} {'drops':>6s} {'empty':>6s}")
    for r in camp.results:
        def f(v: Any, s: float = 1.0) -> str:
            return "unknown" if v is None else f"{v * s:.3f}"
        row = r.row
        lines.append(f"{r.name[:24]:24s} {r.status:6s} {f(row.get('drift_ppm')):>10s} {f(row.get('roundtrip_median_s'), 1e3):>10s} "
                     f"{f(row.get('roundtrip_p99_s'), 1e3):>10s} {str(row.get('controller_buffer_drops')):>6s} "
                     f"{str(row.get('controller_empty_reads')):>6s}" + (f"  effects: {row.get('effects')}" if camp.diagnose else ""))
    if failed:
        lines += ["", "failed runs:"] + [f"  {r.name}: {r.error}"[:160] for r in failed]
    drawn = [fig for _, fig, _ in figs if fig is not None]
    out.append(_write_pdf(pdf, "hiltime campaign", lines, drawn, force))
    for fig in drawn:
        plt.close(fig)
    return out


# ------------------------------------------------------------------------------ sweep figures
HEAT_METRICS = (("T_r_median_s", "T_r median (ms)", 1e3), ("T_r_p99_s", "T_r p99 (ms)", 1e3),
                ("D_q1_mean_s", "D_q1 mean (ms)", 1e3),
                ("ctrl_dropped_per_1000", "controller drops / 1000 rounds", 1.0),
                ("ctrl_empty_per_1000", "controller empty reads / 1000 rounds", 1.0))
MAX_FACETS = 12


def _axis_labels(sw: Sweep, name: str) -> tuple[str, list[Any], list[str]]:
    ax = next(a for a in sw.axes if a.name == name)
    return ax.column, [ax.stored(v) for v in ax.values], list(ax.texts)


def fig_heatmaps(sw: Sweep, df: pd.DataFrame, fixed: dict[str, Any], title: str) -> Figure:
    plt = _plt()
    names = list(sw.heat_axes)
    ycol, yvals, ytexts = _axis_labels(sw, names[0])
    if len(names) > 1:
        xcol, xvals, xtexts = _axis_labels(sw, names[1])
    else:
        xcol, xvals, xtexts = "", [None], [""]
    sub = df[df["status"] == "ok"]
    for col, v in fixed.items():
        sub = sub[sub[col] == v]
    panels = [*HEAT_METRICS, ("spread", "T_r median: spread across replications (ms, max - min)", 1e3)]
    fig, axes = plt.subplots(2, 3, figsize=(11.69, 8.0), squeeze=False)
    for ax, (metric, label, scale) in zip(axes.ravel(), panels, strict=True):
        grid = np.full((len(yvals), len(xvals)), np.nan)
        for i, yv in enumerate(yvals):
            for j, xv in enumerate(xvals):
                cell = sub[sub[ycol] == yv]
                if xcol:
                    cell = cell[cell[xcol] == xv]
                if metric == "spread":
                    v = cell["T_r_median_s"].dropna().astype(float)
                    grid[i, j] = (v.max() - v.min()) * scale if len(v) else np.nan
                else:
                    v = cell[metric].dropna().astype(float)
                    grid[i, j] = v.mean() * scale if len(v) else np.nan
        im = ax.imshow(grid, aspect="auto", cmap="viridis", origin="lower")
        finite = grid[np.isfinite(grid)]
        mid = (float(finite.min()) + float(finite.max())) / 2 if finite.size else 0.0
        for i in range(len(yvals)):
            for j in range(len(xvals)):
                if np.isfinite(grid[i, j]):  # dark text on the light (high) end of viridis
                    ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center", fontsize=7,
                            color="k" if grid[i, j] > mid else "w")
        ax.set_yticks(np.arange(len(yvals)), ytexts, fontsize=7)
        ax.set_xticks(np.arange(len(xvals)), xtexts, fontsize=7)
        ax.set_ylabel(names[0], fontsize=8)
        if xcol:
            ax.set_xlabel(names[1], fontsize=8)
        ax.set_title(label, fontsize=8)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def fig_spread(sw: Sweep, df: pd.DataFrame) -> Figure | None:
    ok = df[df["status"] == "ok"].dropna(subset=["T_r_median_s"])
    if ok.empty:
        return None
    plt = _plt()
    points = sorted(ok["point"].unique())[:MAX_RUNS_DRAWN]
    data = [ok[ok["point"] == p]["T_r_median_s"].astype(float).to_numpy() * 1e3 for p in points]
    data99 = [ok[ok["point"] == p]["T_r_p99_s"].dropna().astype(float).to_numpy() * 1e3 for p in points]
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    axes[0].boxplot(data, positions=np.arange(len(points)), widths=0.6)
    axes[0].set_ylabel("T_r median (ms)")
    axes[1].boxplot(data99, positions=np.arange(len(points)), widths=0.6)
    axes[1].set_ylabel("T_r p99 (ms)")
    axes[1].set_xticks(np.arange(len(points)), [str(p) for p in points], fontsize=7)
    axes[1].set_xlabel("grid point (see the table)")
    axes[0].set_title(f"Spread across {sw.replications} replications per grid point")
    fig.tight_layout()
    return fig


def _facets(sw: Sweep) -> list[dict[str, Any]]:
    import itertools

    others = [a for a in sw.axes if a.name not in sw.heat_axes]
    combos = list(itertools.product(*([a.stored(v) for v in a.values] for a in others)))
    return [dict(zip([a.column for a in others], c, strict=True)) for c in combos]


def write_sweep_reports(sw: Sweep, html: Path, pdf: Path, force: bool = False) -> list[Path]:
    """Write ``sweep.html`` and ``sweep.pdf``: heatmaps over the two chosen axes and the spread."""
    plt = _plt()
    df = sw.to_pandas()
    facets = _facets(sw)
    shown = facets[:MAX_FACETS]
    figs: list[tuple[str, Figure]] = []
    for fx in shown:
        desc = ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in fx.items())
        title = f"Heatmaps over {' x '.join(sw.heat_axes)}" + (f" at {desc}" if desc else "") + \
                f" (mean of {sw.replications} replications, {sw.rounds} rounds each)"
        figs.append((title, fig_heatmaps(sw, df, fx, title)))
    spread = fig_spread(sw, df)
    if spread is not None:
        figs.append(("Spread across replications", spread))
    n_fail = int((df["status"] != "ok").sum())
    grid = "; ".join(f"{a.name}={','.join(a.texts)}" for a in sw.axes)
    intro = (f"<p>Grid <code>{escape(grid)}</code>: {len(df)} simulations ({sw.replications} replications per point, "
             f"{sw.rounds} rounds each; replication r uses seed {sw.seed} + r), {n_fail} failed."
             + (f" Heatmaps for the first {MAX_FACETS} of {len(facets)} combinations of the other axes." if len(facets) > MAX_FACETS else "")
             + "</p>")
    cols = [("point", "point"), ("replication", "replication"), ("seed", "seed"),
            *((a.column, a.column) for a in sw.axes),
            ("T_r_median_s", "T_r median (ms)"), ("T_r_p99_s", "T_r p99 (ms)"), ("D_q1_mean_s", "D_q1 mean (ms)"),
            ("D_q2_mean_s", "D_q2 mean (ms)"), ("ctrl_dropped_per_1000", "ctrl drops/1000"),
            ("plant_dropped_per_1000", "plant drops/1000"), ("ctrl_empty_per_1000", "ctrl empty/1000"),
            ("plant_empty_per_1000", "plant empty/1000"), ("status", "status"), ("error", "error")]
    sections = [(t, _fig_html(f, t, "")) for t, f in figs]
    sections.append(("Every simulation (click a column to sort)",
                     _sortable(df, cols, row_class=lambda r: "error" if r["status"] != "ok" else "")))
    out = [write_atomic(html, lambda t: t.write_text(_document("hiltime sweep", intro, sections), encoding="utf-8"), force)]
    lines = [f"grid {grid}", f"{len(df)} simulations, {sw.replications} replications per point, {sw.rounds} rounds, "
             f"seed {sw.seed} + replication; {n_fail} failed", ""]
    agg = df[df["status"] == "ok"].groupby("point")
    lines.append(f"{'point':>5s}  {'parameters':40s} {'T_r med ms':>10s} {'T_r p99 ms':>10s} {'drops/1000':>10s}")
    for p, g in agg:
        first = g.iloc[0]
        params = ", ".join(f"{a.column}={first[a.column]}" for a in sw.axes)
        lines.append(f"{str(p):>5s}  {params[:40]:40s} {g['T_r_median_s'].astype(float).mean() * 1e3:10.3f} "
                     f"{g['T_r_p99_s'].astype(float).mean() * 1e3:10.3f} {g['ctrl_dropped_per_1000'].astype(float).mean():10.2f}")
    out.append(_write_pdf(pdf, "hiltime sweep", lines, [f for _, f in figs], force))
    for _, f in figs:
        plt.close(f)
    return out
