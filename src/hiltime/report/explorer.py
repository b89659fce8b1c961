"""The HTML report's interactive round explorer: an inline SVG drawn by a small inline script.

Zoom (mouse wheel, or the buttons), pan (drag), and hover for one round's values: every
per-round time of that round and its fate.  Self-contained and offline: the data are a
JSON block in the page, the script is :data:`SCRIPT` below (no library, no request).
Long captures are decimated to at most :data:`MAX_POINTS` rounds, chosen per pixel
column of a fine grid (first, last, min and max of each series: spikes are kept);
hovering shows the nearest kept round, with its own values.
"""

from __future__ import annotations

import json
from html import escape

import numpy as np
import numpy.typing as npt

from .data import NsColumn, ReportData
from .decimate import m4_indices
from .style import COLOURS, time_unit

#: Rounds embedded at most (all of them below this).
MAX_POINTS = 24_000
#: Series of the explorer: column -> (label, colour key).
SERIES: dict[NsColumn, tuple[str, str]] = {
    "T_r": ("round-trip time T_r", "roundtrip"),
    "dt_P": ("Δt_P (plant clock)", "plant"),
    "dt_B": ("Δt_B (controller clock)", "controller"),
    "T_d": ("delivery time T_d", "delivery"),
    "D_q1": ("waiting, controller buffer D_q1", "controller"),
    "D_q2": ("waiting, plant buffer D_q2", "plant"),
    "T_e": ("execution time T_e", "exec"),
}
#: Fates marked above the plot (a packet of that round lost or dropped, or no command back).
EVENT_FATES = ("lost_fwd", "lost_rev", "dropped_controller", "dropped_plant", "unknown")
#: Decimals shown per unit (0.1 µs resolution in each).
DECIMALS = {"ns": 0, "µs": 1, "ms": 4, "s": 7}


def kept_rounds(data: ReportData, max_points: int = MAX_POINTS) -> npt.NDArray[np.intp]:
    """Row indices embedded in the page: all rows, or the M4 points of every series."""
    n = data.n_rounds
    if n <= max_points:
        return np.arange(n, dtype=np.intp)
    x = data.round_numbers()
    cols = [c for c in SERIES if np.isfinite(data.ns(c)).any()]
    columns = max((max_points - min(int(data.fate_is(*EVENT_FATES).sum()), max_points // 4)) // (4 * max(len(cols), 1)), 1)
    # rounds whose packet was lost or dropped are marked in the explorer: keep them (a quarter at most)
    events = np.flatnonzero(data.fate_is(*EVENT_FATES))[: max_points // 4]
    keep = [np.array([0, n - 1], dtype=np.intp), events]
    for c in cols:
        y = data.ns(c)
        ok = np.flatnonzero(np.isfinite(y))
        keep.append(ok[m4_indices(x[ok], y[ok], columns, (float(x[0]), float(x[-1])))])
    return np.unique(np.concatenate(keep))


def explorer_payload(data: ReportData, max_points: int = MAX_POINTS) -> dict[str, object]:
    """The explorer's data: kept rounds, each series in its display unit (``None`` unknown)."""
    rows = kept_rounds(data, max_points)
    series = []
    for col, (label, colour) in SERIES.items():
        v = data.ns(col)
        if not np.isfinite(v).any():
            continue
        unit, div = time_unit(v)
        shown = v[rows]
        digits = DECIMALS[unit]
        values = [None if not np.isfinite(x) else round(float(x) / div, digits) for x in shown]
        series.append({"key": col, "label": label, "unit": unit, "digits": digits,
                       "colour": COLOURS[colour], "values": values})
    fates = data.rounds["fate"].to_numpy(dtype=object)[rows]
    return {
        "rounds": [int(r) for r in data.round_numbers()[rows]],
        "fate": [str(f) for f in fates],
        "series": series,
        "total": data.n_rounds,
        "events": list(EVENT_FATES),
    }


SCRIPT = r"""
(function () {
  "use strict";
  var root = document.getElementById("explorer");
  if (!root) { return; }
  var D = JSON.parse(document.getElementById("explorer-data").textContent);
  var svg = root.querySelector("svg"), tip = document.getElementById("explorer-tip");
  var pick = document.getElementById("explorer-series");
  var NS = svg.namespaceURI;  // the SVG namespace, without writing a URL into the page
  var W = 1000, H = 340, L = 70, R = 12, T = 12, B = 34;
  var X = D.rounds, n = X.length;
  var view = [X[0], X[n - 1] > X[0] ? X[n - 1] : X[0] + 1];
  var full = view.slice();
  var cur = 0, hover = -1;
  function el(name, attrs, parent) {
    var e = document.createElementNS(NS, name);
    for (var k in attrs) { e.setAttribute(k, attrs[k]); }
    (parent || svg).appendChild(e);
    return e;
  }
  function lowerBound(v) { var lo = 0, hi = n; while (lo < hi) { var m = (lo + hi) >> 1; if (X[m] < v) { lo = m + 1; } else { hi = m; } } return lo; }
  function nice(span) { var p = Math.pow(10, Math.floor(Math.log10(span / 5))); var f = span / 5 / p; return p * (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10); }
  function fmt(v, d) { return v === null ? "unknown" : v.toFixed(d); }
  var px, py, ylo, yhi;
  function draw() {
    while (svg.firstChild) { svg.removeChild(svg.firstChild); }
    var s = D.series[cur], i0 = lowerBound(view[0]), i1 = lowerBound(view[1] + 1e-9);
    ylo = Infinity; yhi = -Infinity;
    for (var i = i0; i < i1; i++) { var v = s.values[i]; if (v !== null) { if (v < ylo) { ylo = v; } if (v > yhi) { yhi = v; } } }
    if (!isFinite(ylo)) { ylo = 0; yhi = 1; }
    if (yhi <= ylo) { yhi = ylo + 1; }
    var pad = (yhi - ylo) * 0.05; ylo -= pad; yhi += pad;
    px = function (x) { return L + (x - view[0]) / (view[1] - view[0]) * (W - L - R); };
    py = function (y) { return T + (yhi - y) / (yhi - ylo) * (H - T - B); };
    var g = el("g", {"font-size": "11", "fill": "#333"});
    var st = nice(view[1] - view[0]);
    for (var t = Math.ceil(view[0] / st) * st; t <= view[1]; t += st) {
      el("line", {x1: px(t), x2: px(t), y1: T, y2: H - B, stroke: "#e3e3e3"}, g);
      el("text", {x: px(t), y: H - B + 15, "text-anchor": "middle"}, g).textContent = String(Math.round(t));
    }
    var sy = nice(yhi - ylo);
    for (var u = Math.ceil(ylo / sy) * sy; u <= yhi; u += sy) {
      el("line", {x1: L, x2: W - R, y1: py(u), y2: py(u), stroke: "#e3e3e3"}, g);
      el("text", {x: L - 6, y: py(u) + 4, "text-anchor": "end"}, g).textContent = (+u.toPrecision(6)).toString();
    }
    el("text", {x: (L + W - R) / 2, y: H - 4, "text-anchor": "middle"}, g).textContent = "round";
    el("text", {x: 14, y: (T + H - B) / 2, "text-anchor": "middle", transform: "rotate(-90 14 " + (T + H - B) / 2 + ")"}, g).textContent = s.key + " [" + s.unit + "]";
    var d = [];
    for (var j = i0; j < i1; j++) { var w = s.values[j]; if (w !== null) { d.push("M" + px(X[j]).toFixed(1) + " " + py(w).toFixed(1) + "h0"); } }
    el("path", {d: d.join(""), stroke: s.colour, "stroke-width": i1 - i0 > 3000 ? 2 : 3.5, "stroke-linecap": "round", fill: "none"});
    var ev = [];
    for (var q = i0; q < i1; q++) { if (D.events.indexOf(D.fate[q]) >= 0) { ev.push("M" + px(X[q]).toFixed(1) + " " + (T + 1) + "v7"); } }
    el("path", {d: ev.join(""), stroke: "#d62728", "stroke-width": 1.2, fill: "none", "class": "events"});
    el("rect", {x: L, y: T, width: W - L - R, height: H - T - B, fill: "none", stroke: "#999"});
    if (hover >= 0 && hover >= i0 && hover < i1 && s.values[hover] !== null) {
      el("circle", {cx: px(X[hover]), cy: py(s.values[hover]), r: 5, fill: "none", stroke: "#111", "stroke-width": 1.5});
    }
    root.setAttribute("data-view", view[0].toFixed(3) + " " + view[1].toFixed(3));
  }
  function toX(ev) { var r = svg.getBoundingClientRect(); var sx = (ev.clientX - r.left) / r.width * W; return view[0] + (sx - L) / (W - L - R) * (view[1] - view[0]); }
  function zoom(f, at) {
    var span = Math.max((view[1] - view[0]) * f, 4), fullSpan = full[1] - full[0];
    if (span >= fullSpan) { view = full.slice(); draw(); return; }
    var a = at - (at - view[0]) * span / (view[1] - view[0]);
    a = Math.min(Math.max(a, full[0]), full[1] - span);
    view = [a, a + span]; draw();
  }
  function show(ev) {
    var x = toX(ev), i = lowerBound(x);
    if (i >= n || (i > 0 && x - X[i - 1] < X[i] - x)) { i -= 1; }
    if (i < 0) { return; }
    hover = i;
    var lines = ["round " + X[i] + " (" + D.fate[i] + ")"];
    for (var k = 0; k < D.series.length; k++) { var s = D.series[k]; lines.push(s.key + " " + fmt(s.values[i], s.digits) + " " + s.unit); }
    tip.textContent = lines.join("\n");
    tip.setAttribute("data-round", String(X[i]));
    var r = root.getBoundingClientRect();
    tip.style.left = Math.min(ev.clientX - r.left + 14, r.width - 220) + "px";
    tip.style.top = (ev.clientY - r.top + 14) + "px";
    tip.style.display = "block";
    draw();
  }
  var drag = null;
  svg.addEventListener("wheel", function (ev) { ev.preventDefault(); zoom(ev.deltaY < 0 ? 0.8 : 1.25, toX(ev)); }, {passive: false});
  svg.addEventListener("mousedown", function (ev) { drag = {x: ev.clientX, view: view.slice()}; ev.preventDefault(); });
  window.addEventListener("mouseup", function () { drag = null; });
  svg.addEventListener("mousemove", function (ev) {
    if (drag) {
      var r = svg.getBoundingClientRect(), span = drag.view[1] - drag.view[0];
      var dx = (ev.clientX - drag.x) / r.width * W / (W - L - R) * span;
      var a = Math.min(Math.max(drag.view[0] - dx, full[0]), full[1] - span);
      view = [a, a + span]; draw();
    }
    show(ev);
  });
  svg.addEventListener("mouseleave", function () { tip.style.display = "none"; hover = -1; draw(); });
  svg.addEventListener("dblclick", function () { view = full.slice(); draw(); });
  root.querySelector("[data-act=in]").addEventListener("click", function () { zoom(0.5, (view[0] + view[1]) / 2); });
  root.querySelector("[data-act=out]").addEventListener("click", function () { zoom(2, (view[0] + view[1]) / 2); });
  root.querySelector("[data-act=reset]").addEventListener("click", function () { view = full.slice(); draw(); });
  pick.addEventListener("change", function () { cur = +pick.value; draw(); });
  draw();
})();
"""

CSS = """
#explorer { position: relative; margin: 1em 0 1.5em; }
#explorer svg { width: 100%; height: auto; border: 1px solid #eee; cursor: crosshair; user-select: none; }
#explorer .bar { display: flex; gap: 0.6em; align-items: center; flex-wrap: wrap; margin-bottom: 0.3em; }
#explorer-tip { position: absolute; display: none; pointer-events: none; background: #fffffff0; border: 1px solid #999;
  padding: 0.3em 0.5em; font: 12px "DejaVu Sans Mono", monospace; white-space: pre; z-index: 2; }
"""


def explorer_html(data: ReportData, max_points: int = MAX_POINTS) -> str:
    """The explorer block (markup, data and script), or ``""`` when no per-round time is known."""
    payload = explorer_payload(data, max_points)
    series = payload["series"]
    assert isinstance(series, list)
    if not series or not payload["rounds"]:
        return ""
    options = "".join(f'<option value="{i}">{escape(s["label"])}</option>' for i, s in enumerate(series))
    kept = len(payload["rounds"])  # type: ignore[arg-type]
    note = ("every round" if kept == data.n_rounds else
            f"{kept} of {data.n_rounds} rounds, the first, last, lowest and highest of each series per "
            f"1/{max_points // (4 * len(series))} of the run: spikes are kept")
    # "</" cannot end the script block early: JSON escapes it
    blob = json.dumps(payload, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    return (
        '<div id="explorer"><h3>Round explorer</h3><div class="bar">'
        f'<label>series <select id="explorer-series">{options}</select></label>'
        '<button type="button" data-act="in">zoom in</button><button type="button" data-act="out">zoom out</button>'
        '<button type="button" data-act="reset">all rounds</button>'
        f'<span class="hint">wheel: zoom · drag: pan · double-click: all rounds · hover: a round\'s values · red ticks: rounds lost, dropped or without a command back ({escape(note)})</span></div>'
        '<svg viewBox="0 0 1000 340" role="img" aria-label="per-round times"></svg>'
        '<div id="explorer-tip"></div>'
        f'<script type="application/json" id="explorer-data">{blob}</script>'
        f"<script>{SCRIPT}</script></div>"
    )
