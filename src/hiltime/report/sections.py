"""The report's sections: one small function per thesis figure, listed in :data:`SECTIONS`.

A section draws one quantity the analyzer measured onto a matplotlib figure, or
raises :class:`NotMeasurable` with the reason when that quantity is unknown for
every round.  Adding a section = writing a ``draw(data, fig)`` function and
appending a :class:`Section` to :data:`SECTIONS` (or passing your own list to
:func:`hiltime.report.build_figures`).  Sections only draw: the statistics come
from :class:`~hiltime.report.data.ReportData`; all they compute is what drawing
needs (units, pixel decimation, histogram bins).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.transforms import blended_transform_factory

from . import fitfigures
from .data import NsColumn, ReportData
from .decimate import m4_indices, occupancy_indices, padded_range
from .style import BOTTOM, COLOURS, TOP, time_unit

FloatArray = npt.NDArray[np.float64]

#: Drawn artists with more points than this are rasterized in the PDF (text and axes stay vector).
RASTER_ABOVE = 3000
#: Clock steps labelled in the figure (all are drawn).
MAX_STEP_LABELS = 12
#: Histograms never get more bins than this.
MAX_BINS = 120


class NotMeasurable(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised by a section's ``draw`` when its quantity is unknown; ``str()`` is the reason."""


@dataclass(frozen=True)
class Section:
    """One part of the report.

    Attributes
    ----------
    key : str
        Stable identifier (HTML anchor, file names).
    title : str
        Heading.
    figure_ref : str
        The thesis figure it reproduces (``"Fig. 4.4a"``).
    caption : str
        What the figure shows and how to read it.
    draw : callable
        ``draw(data, fig)``: draws onto the empty ``fig`` or raises :class:`NotMeasurable`.
    """

    key: str
    title: str
    figure_ref: str
    caption: str
    draw: Callable[[ReportData, Figure], None]
    #: Optional: the section is in the report only when this says so (e.g. a quadcopter run).
    applies: Callable[[ReportData], bool] | None = None


# ---------------------------------------------------------------------------- helpers


def _known(data: ReportData, column: NsColumn, why: str) -> FloatArray:
    """The column in ns (NaN unknown), or NotMeasurable with the analyzer's or our reason."""
    values = data.ns(column)
    if not np.isfinite(values).any():
        raise NotMeasurable(data.reasons.get(column, why))
    return values


def _layout(fig: Figure, nrows: int = 1, ncols: int = 1, **gridspec: list[float]) -> list[Axes]:
    """Axes on a fixed grid (fixed margins keep the pixel grid known before drawing)."""
    fig.subplots_adjust(left=0.075, right=0.975, top=TOP, bottom=BOTTOM, hspace=0.4, wspace=0.22)
    axes = fig.subplots(nrows, ncols, squeeze=False, gridspec_kw=gridspec or None)
    return [ax for row in axes for ax in row]


def _grid(ax: Axes) -> tuple[int, int]:
    """The axes' size in pixels at the figure's dpi: the decimation grid."""
    return max(int(ax.bbox.width), 1), max(int(ax.bbox.height), 1)


def dots(
    ax: Axes,
    x: FloatArray,
    y: FloatArray,
    colour: str,
    label: str | None = None,
    ylim: tuple[float, float] | None = None,
    size: float = 1.6,
) -> int:
    """Draw ``y`` over ``x`` as dots, one per occupied pixel; returns the points drawn.

    Sets the axes limits first (the pixel grid depends on them).  Unknown (NaN)
    points are skipped.
    """
    ax.set_xlim(*padded_range(x, 0.01))
    ax.set_ylim(*(ylim if ylim is not None else padded_range(y)))
    ncol, nrow = _grid(ax)
    keep = occupancy_indices(x, y, ncol, nrow, ax.get_xlim(), ax.get_ylim())
    ax.plot(
        x[keep], y[keep], linestyle="none", marker="o", markersize=size, markeredgewidth=0,
        color=colour, label=label, rasterized=keep.size > RASTER_ABOVE,
    )
    return int(keep.size)


def event_rug(ax: Axes, x_events: FloatArray, colour: str, label: str, level: float, marker: str) -> int:
    """Mark rounds where an event happened as small markers at height ``level`` (axes fraction).

    One marker per pixel column; returns the number drawn.
    """
    if x_events.size == 0:
        return 0
    ncol, _ = _grid(ax)
    keep = occupancy_indices(x_events, np.zeros_like(x_events), ncol, 1, ax.get_xlim(), (0.0, 1.0))
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    ax.plot(
        x_events[keep], np.full(keep.size, level), linestyle="none", marker=marker, markersize=4,
        markeredgewidth=0.9 if marker in ("|", "x", "+") else 0.0, color=colour, alpha=0.8, transform=trans, clip_on=False,
        label=f"{label} ({x_events.size})", rasterized=keep.size > RASTER_ABOVE,
    )
    return int(keep.size)


def bin_count(v: FloatArray) -> int:
    """Freedman–Diaconis bin count, 1..MAX_BINS (capped before any edges exist: one far
    outlier must not ask for a billion bins)."""
    if v.size < 2:
        return 1
    q25, q75 = np.percentile(v, [25, 75])
    width = 2.0 * (q75 - q25) / np.cbrt(v.size)
    span = float(v.max() - v.min())
    if width <= 0 or span <= 0:
        return int(min(MAX_BINS, max(1, np.sqrt(v.size)))) if span > 0 else 1
    return int(min(MAX_BINS, max(1, np.ceil(span / width))))


def histogram(ax: Axes, values: FloatArray, colour: str, log: bool = False) -> None:
    """Histogram of the finite ``values`` (already in display units)."""
    v = values[np.isfinite(values)]
    counts, edges = np.histogram(v, bins=bin_count(v))
    ax.stairs(counts, edges, fill=True, color=colour, alpha=0.85)
    ax.set_ylabel("count")
    if log:
        ax.set_yscale("log")
        ax.set_ylim(0.7, max(float(counts.max()) * 2.0, 2.0))


def sample_time_guides(ax: Axes, data: ReportData, unit_ns: float) -> None:
    """Horizontal guides at multiples of the sample time within the current y limits."""
    ts = data.sample_time_ns
    if not ts:
        return
    lo, hi = ax.get_ylim()
    step = ts / unit_ns
    first, last = int(np.ceil(lo / step)), int(np.floor(hi / step))
    if 0 <= last - first <= 40:
        for k in range(first, last + 1):
            ax.axhline(k * step, color="#555555", linewidth=0.8, linestyle=(0, (4, 3)), zorder=0.5)


def _per_round(ax: Axes, data: ReportData, values_ns: FloatArray, colour: str, name: str) -> str:
    """Dots of a per-round time over the round number; returns the unit used."""
    unit, div = time_unit(values_ns)
    dots(ax, data.round_numbers(), values_ns / div, colour)
    ax.set_xlabel("round")
    ax.set_ylabel(f"{name} [{unit}]")
    return unit


# ---------------------------------------------------------------------------- sections


def draw_exec(data: ReportData, fig: Figure) -> None:
    """Fig. 4.3b: histogram of the controller's measured execution times."""
    if data.exec_ns is not None and len(data.exec_ns):
        values = np.asarray(data.exec_ns, dtype=np.float64)
    else:
        values = data.ns("T_e")
    if not np.isfinite(values).any():
        raise NotMeasurable(data.reasons.get(
            "T_e", "no execution times; T_e needs a scope/logic-analyser capture of the controller's GPIO pulses"))
    (ax,) = _layout(fig)
    unit, div = time_unit(values)
    histogram(ax, values / div, COLOURS["exec"])
    ax.set_xlabel(f"execution time T_e [{unit}]")
    ax.set_title(f"Count of measured execution times ({int(np.isfinite(values).sum())} samples)")


def draw_dt_b(data: ReportData, fig: Figure) -> None:
    """Fig. 4.4a: Δt_B per round, from the controller-side capture."""
    values = _known(data, "dt_B", "Δt_B = t_BO − t_PD needs the controller-side capture; no round has both")
    (ax,) = _layout(fig)
    _per_round(ax, data, values, COLOURS["controller"], "Δt_B")
    ax.set_title("Δt_B computed from packets captured at the controller (controller clock)")


def draw_dt_p(data: ReportData, fig: Figure) -> None:
    """Fig. 4.4b: Δt_P per round, from the plant-side capture."""
    values = _known(data, "dt_P", "Δt_P = t_BD − t_PO needs both directions captured at the plant; no round has both")
    (ax,) = _layout(fig)
    _per_round(ax, data, values, COLOURS["plant"], "Δt_P")
    ax.set_title("Δt_P computed from packets captured at the plant (plant clock)")


def draw_delivery(data: ReportData, fig: Figure) -> None:
    """Fig. 4.4c/d: delivery time per round and its histogram."""
    values = _known(data, "T_d", "T_d = Δt_P − Δt_B needs captures at both ends; no round has both")
    left, right = _layout(fig, 1, 2, width_ratios=[1.6, 1.0])
    unit = _per_round(left, data, values, COLOURS["delivery"], "T_d")
    left.set_title("(c) Delivery time T_d = Δt_P − Δt_B")
    histogram(right, values / time_unit(values)[1], COLOURS["delivery"], log=True)
    right.set_xlabel(f"T_d [{unit}]")
    right.set_title("(d) Count of delivery times (log scale)")


def draw_clock(data: ReportData, fig: Figure) -> None:
    """Fig. 4.5: apparent clock offset with the fitted drift line and the detected steps."""
    clock = data.clock
    t_ref = np.asarray(clock.get("t_ref_ns", ()), dtype=np.int64)
    if t_ref.size == 0:
        raise NotMeasurable(data.reasons.get(
            "clock", "the clock offset needs forward packets captured at both ends; none matched"))
    offset = np.asarray(clock["offset_ns"], dtype=np.int64)
    fit = np.asarray(clock["fit_offset_ns"], dtype=np.int64)
    offset_s = clock.get("offset_s")
    base = int(round(float(offset_s) * 1e9)) if offset_s is not None and np.isfinite(offset_s) else int(offset[0])
    t0 = int(t_ref[0])
    x = (t_ref - t0).astype(np.float64) / 1e9  # int64 subtraction first: no float rounding of epochs
    y = (offset - base).astype(np.float64)
    yfit = (fit - base).astype(np.float64)
    resid = (offset - fit).astype(np.float64)
    top, bottom = _layout(fig, 2, 1, height_ratios=[1.6, 1.0])
    unit, div = time_unit(np.r_[y, yfit])
    dots(top, x, y / div, COLOURS["clock"], label="offset samples", ylim=padded_range(np.r_[y, yfit] / div))
    drift = clock.get("drift_ppm")
    drift_txt = f"fit: drift {drift:+.3f} ppm" if drift is not None and np.isfinite(drift) else "fit"
    line = m4_indices(x, yfit, _grid(top)[0], top.get_xlim())  # pixel-exact polyline
    top.plot(x[line], yfit[line] / div, color=COLOURS["fit"], linewidth=1.0, label=drift_txt)
    top.set_ylabel(f"offset − {base / 1e9:.6f} s [{unit}]")
    top.set_title("(a) Apparent offset of the controller clock against the plant clock")
    runit, rdiv = time_unit(resid)
    dots(bottom, x, resid / rdiv, COLOURS["clock"])
    bottom.set_xlim(top.get_xlim())
    bottom.set_ylabel(f"offset − fit [{runit}]")
    bottom.set_xlabel("time since first sample [s]")
    bottom.set_title("(b) Residual: delay above the minimum, and clock steps")
    for i, step in enumerate(clock.get("steps", ())):
        xs = (int(step["ref_time_ns"]) - t0) / 1e9
        for ax in (top, bottom):
            ax.axvline(xs, color=COLOURS["controller"], linewidth=0.8, linestyle="--",
                       label=("clock step" if i == 0 and ax is top else None))
        if i >= MAX_STEP_LABELS:  # the line stays; the table lists them
            continue
        top.annotate(f"round {step.get('round')}: {float(step['size_s']) * 1e3:+.3f} ms", (xs, 0.96 - 0.05 * (i % 3)),
                     xycoords=top.get_xaxis_transform(), fontsize=7, ha="left", va="top",
                     xytext=(3, 0), textcoords="offset points", color=COLOURS["controller"])
    top.legend(loc="lower right", markerscale=4)


def draw_dt_p_drift(data: ReportData, fig: Figure) -> None:
    """Fig. 4.6: Δt_P under drift, with the controller-buffer events that make its jumps."""
    values = _known(data, "dt_P", "Δt_P = t_BD − t_PO needs both directions captured at the plant; no round has both")
    (ax,) = _layout(fig)
    unit = _per_round(ax, data, values, COLOURS["plant"], "Δt_P")
    unit_ns = time_unit(values)[1]
    sample_time_guides(ax, data, unit_ns)
    rounds = data.round_numbers()
    event_rug(ax, rounds[data.flag("controller_empty")], COLOURS["delivery"],
              "controller read an empty buffer: Δt_P + T_s", 1.012, "^")
    event_rug(ax, rounds[data.fate_is("dropped_controller")], COLOURS["controller"],
              "sensor packet dropped at the full controller buffer: Δt_P − T_s", 1.035, "v")
    drift = data.clock.get("drift_ppm")
    if drift is not None and np.isfinite(drift):
        pace = "faster" if drift > 0 else "slower" if drift < 0 else "as fast as"
        ax.set_title(f"Δt_P under clock drift {drift:+.2f} ppm (controller clock runs {pace} than the plant's)",
                     pad=24)
    else:
        ax.set_title("Δt_P under clock drift (drift unknown)", pad=24)
    ax.set_ylabel(f"Δt_P [{unit}]")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.09), ncols=2, markerscale=1.5)


def draw_roundtrip(data: ReportData, fig: Figure) -> None:
    """Fig. 4.7: round-trip time per round, with lost rounds marked."""
    values = _known(data, "T_r", "T_r needs the plant-side capture of both directions and the round each command was applied")
    (ax,) = _layout(fig)
    unit = _per_round(ax, data, values, COLOURS["roundtrip"], "T_r")
    sample_time_guides(ax, data, time_unit(values)[1])
    rounds = data.round_numbers()
    event_rug(ax, rounds[data.fate_is("lost_fwd", "lost_rev")], COLOURS["event"], "lost on the wire", 1.012, "|")
    event_rug(ax, rounds[data.fate_is("dropped_controller", "dropped_plant")], COLOURS["controller"],
              "dropped at a full buffer", 1.035, "v")
    event_rug(ax, rounds[data.fate_is("unknown")], COLOURS["fit"], "no command back, cause unknown", 1.058, "x")
    ax.set_title("Round-trip time T_r: plant send to the send of the round applying its command", pad=30)
    ax.set_ylabel(f"T_r [{unit}]")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.09), ncols=2, markerscale=1.5)


def draw_queuing(data: ReportData, fig: Figure) -> None:
    """Fig. 4.8: queuing delay in the controller's (D_q1) and the plant's (D_q2) input buffer."""
    q1, q2 = data.ns("D_q1"), data.ns("D_q2")
    if not (np.isfinite(q1).any() or np.isfinite(q2).any()):
        raise NotMeasurable(data.reasons.get(
            "D_q", "D_q1 = Δt_P − T_d and D_q2 = T_r − Δt_P need captures at both ends and T_r"))
    top, bottom = _layout(fig, 2, 1)
    unit, div = time_unit(np.r_[q1, q2])
    panels = ((top, q1, "D_q1", "controller", "(a) Queuing delay in the controller's input buffer"),
              (bottom, q2, "D_q2", "plant", "(b) Queuing delay in the plant's input buffer"))
    for ax, q, name, who, title in panels:
        ax.set_title(title)
        if np.isfinite(q).any():
            dots(ax, data.round_numbers(), q / div, COLOURS[who])
            sample_time_guides(ax, data, div)
            ax.set_ylabel(f"{name} [{unit}]")
        else:
            ax.set_axis_off()
            ax.text(0.5, 0.5, "not measurable from these captures: " + data.reasons.get(name, f"{name} unknown for every round"),
                    transform=ax.transAxes, ha="center", va="center", color="#9a6700")
    bottom.set_xlabel("round")


#: The report's sections, in thesis order.  Append to add one.
def draw_validation_cdfs(data: ReportData, fig: Figure) -> None:
    """The fitted model against the measurement: distributions (:mod:`.fitfigures`)."""
    assert data.validation is not None  # the section applies only then
    fitfigures.draw_validation_cdfs(data.validation, fig)
    _fit_to_page(fig, hspace=0.55)


def _fit_to_page(fig: Figure, hspace: float = 0.4) -> None:
    """Keep a figure drawn elsewhere inside the part of the page the report leaves it: its
    title below the section heading, its x labels above the caption (the PDF writes both)."""
    fig.subplots_adjust(left=0.075, right=0.975, top=TOP - 0.02, bottom=BOTTOM + 0.03, hspace=hspace)
    title = getattr(fig, "_suptitle", None)  # matplotlib keeps the suptitle here; None without one
    if title is not None:
        title.set_y(TOP + 0.045)
        title.set_verticalalignment("top")


def draw_validation_series(data: ReportData, fig: Figure) -> None:
    """The fitted model against the measurement: the drift-driven sawtooth (Fig. 4.10)."""
    assert data.validation is not None  # the section applies only then
    fitfigures.draw_validation_series(data.validation, fig)
    _fit_to_page(fig)


def draw_control(data: ReportData, fig: Figure) -> None:
    """Predicted (from the SIL curve at the measured latency) against measured, per roll pulse."""
    pulses = data.control
    if pulses is None or len(pulses) == 0:
        raise NotMeasurable("no trajectory: not a quadcopter run")
    ax_o, ax_r = _layout(fig, 1, 2)
    x = np.arange(len(pulses))
    for ax, q, unit, scale in ((ax_o, "overshoot_pct", "%", 1.0), (ax_r, "rise_time_s", "ms", 1e3)):
        ax.plot(x, pulses[f"measured_{q}"].to_numpy(float) * scale, "o-", color=COLOURS["plant"], label="measured (HIL)")
        ax.plot(x, pulses[f"predicted_{q}"].to_numpy(float) * scale, "s--", color=COLOURS["controller"],
                label="predicted from SIL at the measured latency")
        ax.set_xlabel("roll pulse")
        ax.set_ylabel(f"{'overshoot' if q.startswith('over') else 'rise time'} [{unit}]")
        ax.legend(loc="best")
    lat = pulses["latency_samples"].to_numpy(float)
    if np.isfinite(lat).any():
        ax_o.set_title(f"latency per pulse: {', '.join(f'{v:.2f}' for v in lat[:8])} samples")


SECTIONS: list[Section] = [
    Section("exec", "Execution time of the controller", "Fig. 4.3b",
            "Histogram of the controller's execution time T_e = t_p2 − t_p1 between its two GPIO "
            "pulses, as measured by the scope.", draw_exec),
    Section("dt_B", "Δt_B per round", "Fig. 4.4a",
            "Δt_B = t_BO − t_PD: from a sensor packet's arrival at the controller to the departure "
            "of its command, on the controller's clock; it includes queuing in the controller's buffer.",
            draw_dt_b),
    Section("dt_P", "Δt_P per round", "Fig. 4.4b",
            "Δt_P = t_BD − t_PO: from a sensor packet's departure at the plant to the arrival of its "
            "command, on the plant's clock; it drifts with the controller clock.", draw_dt_p),
    Section("delivery", "Delivery time", "Fig. 4.4c/d",
            "T_d = Δt_P − Δt_B (Eq. 3.5): the time both packets of a round spend on the wire.",
            draw_delivery),
    Section("clock", "Clock offset, drift and steps", "Fig. 4.5",
            "Apparent offset of the controller clock (offset samples minus the minimum delay), the "
            "fitted drift line and the detected clock steps; below, what remains after the fit.",
            draw_clock),
    Section("dt_P_drift", "Δt_P under clock drift", "Fig. 4.6",
            "Δt_P drifts with the clock until the controller reads an empty buffer (+T_s) or drops a "
            "packet at its full buffer (−T_s); the markers above the plot are those rounds.",
            draw_dt_p_drift),
    Section("roundtrip", "Round-trip time", "Fig. 4.7",
            "T_r = T_e + T_d + D_q (Eq. 3.2), in multiples of the sample time (dashed lines) plus the "
            "phase between the two clocks; markers above the plot: rounds whose command never came back.",
            draw_roundtrip),
    Section("queuing", "Queuing delay in each buffer", "Fig. 4.8",
            "D_q1 = Δt_P − T_d (controller buffer) and D_q2 = T_r − Δt_P (plant buffer), Eq. 4.2; "
            "dashed lines at multiples of the sample time.",
            draw_queuing),
    Section("control", "Control performance predicted from the measured latency", "Fig. 4.12",
            "Per roll pulse: rise time and overshoot measured on the HIL run's trajectory, against "
            "the SIL curve (Fig. 4.2) read at the round-trip latency measured during that pulse.",
            draw_control, applies=lambda d: d.control is not None),
    Section("validation", "Model validation: distributions", "Fig. 4.10",
            "The latency model fitted to these captures (hiltime fit), simulated, against the "
            "measurement: cumulative distributions with their Kolmogorov-Smirnov statistic and "
            "Wasserstein distance; the title gives the gap and the round-by-round replay agreement.",
            draw_validation_cdfs, applies=lambda d: d.validation is not None),
    Section("validation_series", "Model validation: the sawtooth", "Fig. 4.10",
            "Δt_P and T_r low-pass filtered (1 s moving average) as in thesis Fig. 4.10, measured "
            "and simulated with the fitted model.",
            draw_validation_series, applies=lambda d: d.validation is not None),
]
