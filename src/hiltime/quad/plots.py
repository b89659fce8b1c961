"""Figures of SIL results (thesis Fig. 4.1 and 4.2); they draw, they do not compute."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..outdir import save_figure  # noqa: E402
from ..units import ns_array_to_s  # noqa: E402
from .metrics import pulse_segments  # noqa: E402
from .params import REFERENCE_FIELDS  # noqa: E402
from .sil import SilCurve, SilRun  # noqa: E402

_AXIS_COLUMN = {"altitude": 2, "roll": 6, "pitch": 7, "yaw": 8}
_AXIS_UNIT = {"altitude": "m", "roll": "rad", "pitch": "rad", "yaw": "rad"}


def plot_responses(curve: SilCurve, all_axes: SilRun | None, path: str | Path) -> Path:
    """Roll pulse responses per latency (first pulse) and, if given, the four axes of one run.

    ``curve`` must carry its runs (``sil_curve(..., keep_runs=True)``).
    """
    n_rows = 3 if all_axes is not None else 1
    fig = plt.figure(figsize=(10, 3.2 * n_rows), constrained_layout=True)
    grid = fig.add_gridspec(n_rows, 2)
    ax = fig.add_subplot(grid[0, :])
    cmap = plt.get_cmap("viridis")
    runs = curve.runs
    drawn_ref = False
    for i, run in enumerate(runs):
        r = run.reference[:, REFERENCE_FIELDS.index("roll")]
        segs = pulse_segments(r, float(r[0]))
        if not segs:
            continue
        lo, hi = segs[0]
        pre = max(0, lo - (hi - lo) // 5)
        t = ns_array_to_s(run.t_ns[pre:hi] - run.t_ns[lo])
        color = cmap(i / max(1, len(runs) - 1))
        label = f"{run.latency_samples} sample{'s' if run.latency_samples != 1 else ''}"
        if not curve.stable[i]:
            label += " (unstable)"
        ax.plot(t, run.state[pre:hi, _AXIS_COLUMN["roll"]], color=color, lw=1.2, label=label)
        if not drawn_ref:
            ax.plot(t, r[pre:hi], color="k", ls="--", lw=1, label="reference")
            drawn_ref = True
    ax.set_xlabel("time since pulse start (s)")
    ax.set_ylabel("roll (rad)")
    ax.set_title("Roll pulse response against latency (SIL)")
    ax.legend(ncol=4, fontsize="small")
    if runs:
        amp = np.nanmax(np.abs(runs[0].reference[:, 1]))
        ax.set_ylim(-1.0 * amp, 2.6 * amp)
    ax.grid(alpha=0.3)
    if all_axes is not None:
        t = ns_array_to_s(all_axes.t_ns)
        for k, name in enumerate(REFERENCE_FIELDS):
            a = fig.add_subplot(grid[1 + k // 2, k % 2])
            a.plot(t, all_axes.state[:, _AXIS_COLUMN[name]], lw=1.2, label=name)
            a.plot(t, all_axes.reference[:, k], "k--", lw=1, label="reference")
            a.set_ylabel(f"{name} ({_AXIS_UNIT[name]})")
            a.set_xlabel("time (s)")
            a.grid(alpha=0.3)
            a.legend(fontsize="small")
            a.set_title(f"{name} pulse, latency {all_axes.latency_samples} sample(s)", fontsize="medium")
    out = Path(path)
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out


def plot_latency(curve: SilCurve, path: str | Path) -> Path:
    """Overshoot and rise time of the roll pulse response against latency (thesis Fig. 4.2)."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    lat = curve.latency_samples
    ok = curve.stable
    for a, values, label in ((a1, curve.overshoot_pct, "overshoot (%)"), (a2, curve.rise_time_s, "rise time 10-90 % (s)")):
        a.plot(lat[ok], values[ok], "o-", color="C0", label="stable")
        if np.any(~ok):
            a.plot(lat[~ok], values[~ok], "x", color="C3", ms=9, label="unstable")
            a.axvspan(lat[~ok].min() - 0.5, lat.max() + 0.5, color="C3", alpha=0.08)
        a.set_xlabel(f"latency (samples of {curve.sample_time_ns / 1e6:g} ms)")
        a.set_ylabel(label)
        a.grid(alpha=0.3)
        a.legend(fontsize="small")
    a1.set_title("Overshoot against latency")
    a2.set_title("Rise time against latency")
    out = Path(path)
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return out


def plot_prediction(pred: Any, responses_path: str | Path, predicted_path: str | Path) -> tuple[Path, Path]:
    """Fig. 4.11 (HIL against SIL pulse responses) and Fig. 4.12 (predicted against measured)."""
    traj = pred.trajectory
    t = traj["t_ns"].to_numpy(np.int64)
    ref = traj["ref_roll"].to_numpy(np.float64)
    phi = traj["phi"].to_numpy(np.float64)
    segs = pulse_segments(ref, float(ref[0]))
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (lo, hi) in enumerate(segs):
        tt = (t[lo:hi] - t[lo]) / 1e9
        ax.plot(tt, phi[lo:hi], color="tab:red", lw=1.2, alpha=0.8, label="HIL (measured)" if i == 0 else None)
    runs = {r.latency_samples: r for r in getattr(pred.curve, "runs", ())}
    lat = pred.pulses["latency_samples"].to_numpy(float)
    if runs and np.isfinite(lat).any():
        n = int(np.clip(np.rint(np.nanmedian(lat)), min(runs), max(runs)))
        run = runs.get(n)
        if run is not None:
            rr = run.reference[:, 1]
            ss = pulse_segments(rr, float(rr[0]))
            if ss:
                lo, hi = ss[0]
                ax.plot((run.t_ns[lo:hi] - run.t_ns[lo]) / 1e9, run.state[lo:hi, 6], color="tab:blue", lw=1.5,
                        label=f"SIL, latency {n} samples")
    if segs:
        lo, hi = segs[0]
        ax.plot((t[lo:hi] - t[lo]) / 1e9, ref[lo:hi], color="k", ls="--", lw=1, label="reference")
    ax.set_xlabel("time since pulse start [s]")
    ax.set_ylabel("roll [rad]")
    ax.set_title("Roll pulse responses: HIL against SIL (Fig. 4.11)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, responses_path, dpi=110)
    plt.close(fig)

    p = pred.pulses
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, q, unit, scale in ((axes[0], "overshoot_pct", "%", 1.0), (axes[1], "rise_time_s", "ms", 1e3)):
        x = np.arange(len(p))
        ax.plot(x, p[f"measured_{q}"] * scale, "o-", color="tab:red", label="measured (HIL)")
        ax.plot(x, p[f"predicted_{q}"] * scale, "s--", color="tab:blue", label="predicted from SIL")
        ax.set_xlabel("pulse")
        ax.set_ylabel(f"{q.split('_')[0]} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_title("Overshoot (Fig. 4.12)")
    axes[1].set_title("Rise time (Fig. 4.12)")
    fig.tight_layout()
    save_figure(fig, predicted_path, dpi=110)
    plt.close(fig)
    return Path(responses_path), Path(predicted_path)
