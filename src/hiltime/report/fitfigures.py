"""Figures of the fitting results: the validation (distributions, the drift-driven sawtooth)
and the diagnosis ledger.  They draw what :class:`~hiltime.fitting.validate.Validation` and
:class:`~hiltime.fitting.diagnose.Ledger` computed; nothing is computed here, and no global
matplotlib state is touched (figures are :class:`matplotlib.figure.Figure`, no pyplot).

Examples
--------
>>> from hiltime.report.fitfigures import validation_figures   # doctest: +SKIP
>>> figs = validation_figures(validate(m, fm.config))           # doctest: +SKIP
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

if TYPE_CHECKING:  # only the types: drawing a report does not load the fitting machinery
    from ..fitting.diagnose import Ledger
    from ..fitting.validate import Validation
    from ..fitting.whatif import WhatIf

#: Quantities whose distributions the validation figure shows, in order.
CDF_QUANTITIES = ("T_r", "D_q1", "D_q2", "d_fwd", "d_rev", "dt_P")


def draw_validation_cdfs(v: Validation, fig: Figure) -> None:
    """Measured against simulated CDFs of T_r, D_q1, D_q2, the one-way delays and dt_P, with
    the KS statistic and Wasserstein distance of each."""
    names = [n for n in CDF_QUANTITIES if n in v.distances]
    axes = fig.subplots(2, 3, squeeze=False)
    for ax, name in zip(axes.ravel(), names, strict=False):
        for label, (x, p) in v.cdfs(name).items():
            ax.step(x / 1e6, p, where="post", label=label)
        d = v.distances[name]
        ax.set_title(f"{name}: KS {d['ks']:.3f}, W {d['wasserstein_ns'] / 1e3:.1f} us", fontsize=9)
        ax.set_xlabel("ms")
    axes.ravel()[0].legend(fontsize=8)
    q = next((k for k in ("T_r", "D_q1", "used") if k in v.replay.agreement), None)
    agree = f"; replay agreement {q} {100 * v.replay.agreement[q]:.1f} %" if q is not None else ""
    fig.suptitle(f"measured vs simulated (gap {v.gap.value:.3f}{agree})")


def draw_validation_series(v: Validation, fig: Figure) -> None:
    """The low-pass filtered dt_P and T_r series (thesis Fig. 4.10), measured and simulated."""
    axes = fig.subplots(2, 1, sharex=True)
    for ax, sname in zip(axes, ("dt_P", "T_r"), strict=True):
        for label, y in v.filtered(sname).items():
            ax.plot(np.arange(y.size) * v.sample_time_ns / 1e9, y / 1e6, label=label, lw=1)
        ax.set_ylabel(f"{sname} (ms)")
        ax.set_title(f"{sname}, 1 s moving average (series distance {v.series.get(sname, float('nan')):.3f})", fontsize=9)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")


def validation_figures(v: Validation) -> list[Figure]:
    """The validation's figures: 1. :func:`draw_validation_cdfs`; 2. :func:`draw_validation_series`."""
    figs = []
    for draw, size in ((draw_validation_cdfs, (11, 6)), (draw_validation_series, (11, 5))):
        fig = Figure(figsize=size)
        draw(v, fig)
        fig.tight_layout()
        figs.append(fig)
    return figs


def ledger_figure(ledger: Ledger) -> Figure:
    """The ledger: the gap after each step (log scale), labelled with the effect named; when an
    unknown effect remains, a second panel with the quantity where it shows (measured against
    the final model, 200-round moving means), the rounds where they differ shaded."""
    labels = [f"base ({ledger.base})"] + [s.effect for s in ledger.steps]
    gaps = [ledger.gap_initial] + [s.gap_after for s in ledger.steps]
    series = [d for d in ledger.where.get("description", []) if "rounds" in d]
    filtered = ledger.filtered(series[0]["quantity"]) if series else {}
    show = bool(filtered)
    fig = Figure(figsize=(7, 6.5 if show else 3.5))
    axes = fig.subplots(2 if show else 1, 1, squeeze=False)
    ax = axes[0][0]
    ax.bar(range(len(gaps)), [max(g, 1e-4) for g in gaps], color=["0.6"] + ["C0"] * len(ledger.steps))
    ax.set_yscale("log")
    ax.set_ylim(1e-4, 1.0)
    ax.axhline(ledger.threshold, color="C3", lw=1, ls="--", label=f"unexplained above {ledger.threshold}")
    ax.set_xticks(range(len(gaps)), labels, rotation=20, fontsize=8)
    ax.set_ylabel("gap (0 = indistinguishable)")
    verdict = ("an unknown effect remains" if ledger.unexplained
               else "nothing is missing" if not ledger.steps else "explained")
    ax.set_title(f"diagnosis: {verdict}; gap {ledger.gap_initial:.3f} -> {ledger.gap_final:.3f}", fontsize=9)
    ax.legend(fontsize=8)
    if show:
        d = series[0]
        bx = axes[1][0]
        for label, y in filtered.items():
            bx.plot(np.arange(y.size), y / 1e6, lw=1, label=label)
        bx.axvspan(d["rounds"][0], d["rounds"][1], color="C3", alpha=0.15,
                   label=f"differs ({d['shape']}, {abs(d['difference_ns']) / 1e6:.3g} ms)")
        bx.set_xlabel("round")
        bx.set_ylabel(f"{d['quantity']} (ms, 200-round mean)")
        bx.set_title(f"where the unknown effect shows: {d['what']}", fontsize=9)
        bx.legend(fontsize=8)
    fig.tight_layout()
    return fig


def whatif_figure(w: WhatIf) -> Figure:
    """``whatif.png``: the CDFs of the round-trip time T_r simulated with the current and the changed model."""
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    for y, label in ((w.current_T_r, "current"), (w.predicted_T_r, "predicted")):
        x = np.sort(y[np.isfinite(y)]) / 1e6
        ax.step(x, np.arange(1, x.size + 1) / max(x.size, 1), where="post", label=label)
    ax.set_xlabel("round-trip time T_r (ms)")
    ax.set_ylabel("fraction of rounds")
    ax.set_title("what-if: " + ", ".join(f"{k}={v}" for k, v in w.changes.items()), fontsize=9)
    ax.legend()
    fig.tight_layout()
    return fig


__all__ = ["draw_validation_cdfs", "draw_validation_series", "ledger_figure", "validation_figures", "whatif_figure"]
