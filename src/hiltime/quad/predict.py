"""Predicting control performance from measured latency (thesis §4.4, Fig. 4.11 and 4.12).

The thesis's claim: in a network-based HIL simulation, latency is what changes
the control performance; so once the latency of each pulse response is
measured, its rise time and overshoot follow from the SIL curve (Fig. 4.2).
:func:`predict_control` measures the round-trip latency during each roll
pulse of a quadcopter rig run (with the analyzer), reads the SIL curve at it,
and compares with the rise time and overshoot of the measured trajectory.

The latency of a pulse is the median of T_r / T_s over the rounds of the
pulse's first :data:`RISE_WINDOW_NS` (the part of the response that sets rise
time and overshoot): SIL latency n means the command computed from the
sensors of tick j is applied at tick j + n, and T_r is exactly that, in time.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..analysis import Analysis, analyze
from ..errors import AnalysisError, InputFileError
from ..inputs import find_capture_dir
from .metrics import pulse_metrics, pulse_segments
from .params import QuadParams
from .reference import PulseReference
from .sil import SilCurve, sil_curve

RISE_WINDOW_NS = 300_000_000
#: A pulse's latency this close outside the SIL grid (in samples) is read at the grid's end:
#: the SIL latencies are whole samples, and T_r / T_s = 0.9997 is latency 1 with timing noise.
CLAMP_SAMPLES = 0.5


@dataclass(frozen=True)
class ControlPrediction:
    """Per roll pulse: the measured latency, the SIL prediction, and the measured response.

    ``pulses`` columns: ``start_ns`` (plant clock), ``latency_samples`` (median T_r / T_s over
    the rise window), ``predicted_rise_time_s``, ``predicted_overshoot_pct``,
    ``measured_rise_time_s``, ``measured_overshoot_pct``.
    """

    pulses: pd.DataFrame
    curve: SilCurve
    sample_time_ns: int
    trajectory: pd.DataFrame
    #: What the prediction had to assume (latencies read at the grid's end, ...).
    notes: tuple[str, ...] = ()
    #: HiltimeWarnings raised while analysing and predicting (:func:`hiltime.predict_control` fills it).
    warnings: list[str] = field(default_factory=list)

    def to_pandas(self) -> pd.DataFrame:
        return self.pulses.copy()

    def errors(self) -> dict[str, float | None]:
        """Mean absolute prediction errors over the pulses with both values."""
        p = self.pulses
        out: dict[str, float | None] = {}
        for q in ("rise_time_s", "overshoot_pct"):
            e = (p[f"predicted_{q}"] - p[f"measured_{q}"]).abs().dropna()
            out[f"mae_{q}"] = float(e.mean()) if len(e) else None
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "pulses": int(len(self.pulses)),
            "latency_samples": [None if not np.isfinite(v) else float(v) for v in self.pulses["latency_samples"]],
            **self.errors(),
            "notes": list(self.notes),
        }

    def to_dict(self) -> dict[str, Any]:
        """``predict.json`` as ``hiltime control predict`` writes it: :meth:`summary` and the warnings."""
        return {**self.summary(), "warnings": list(self.warnings)}

    def _repr_html_(self) -> str:
        """A notebook's view: the pulse table (latency, predicted and measured response) and the errors."""
        df = self.pulses
        t0 = int(self.trajectory["t_ns"].iloc[0]) if len(self.trajectory) else 0

        def cell(v: float) -> str:
            return "unknown" if not np.isfinite(v) else f"{v:.2f}"

        cols = [(df["start_ns"].to_numpy(np.float64) - t0) / 1e9, df["latency_samples"].to_numpy(np.float64),
                df["predicted_rise_time_s"].to_numpy(np.float64) * 1e3, df["measured_rise_time_s"].to_numpy(np.float64) * 1e3,
                df["predicted_overshoot_pct"].to_numpy(np.float64), df["measured_overshoot_pct"].to_numpy(np.float64)]
        rows = "".join("<tr>" + "".join(f"<td>{cell(float(c[i]))}</td>" for c in cols) + "</tr>" for i in range(len(df)))
        e = self.errors()
        rise, over = e["mae_rise_time_s"], e["mae_overshoot_pct"]
        head = (f"<p>{len(df)} roll pulses, each predicted from the SIL curve at its measured latency; mean abs "
                f"error: rise time {'unknown' if rise is None else f'{rise * 1e3:.2f} ms'}, overshoot "
                f"{'unknown' if over is None else f'{over:.1f} %'}</p>")
        notes = "".join(f"<p>note: {html.escape(n)}</p>" for n in (*self.notes, *self.warnings))
        return (head + "<table><tr><th>start [s]</th><th>latency [samples]</th><th>pred. rise [ms]</th>"
                "<th>meas. rise [ms]</th><th>pred. overshoot [%]</th><th>meas. overshoot [%]</th></tr>"
                + rows + "</table>" + notes)


def pulse_latencies(traj_t_ns: npt.NDArray[np.int64], reference: npt.NDArray[np.float64],
                    round_t_po: npt.NDArray[np.int64], round_T_r: npt.NDArray[np.int64],
                    sample_time_ns: int) -> list[float]:
    """Median T_r / T_s over the rise window of each pulse (nan where no T_r is known)."""
    out = []
    known = (round_T_r >= 0) & (round_t_po >= 0)
    t_po, tr = round_t_po[known], round_T_r[known]
    order = np.argsort(t_po)
    t_po, tr = t_po[order], tr[order]
    for lo, _hi in pulse_segments(reference, float(reference[0])):
        a = int(traj_t_ns[lo])
        i, j = np.searchsorted(t_po, [a, a + RISE_WINDOW_NS])
        out.append(float(np.median(tr[i:j]) / sample_time_ns) if j > i else float("nan"))
    return out


def predict_control(
    run_dir: str | Path | None,
    analysis: Analysis | None = None,
    *,
    trajectory: str | Path | None = None,
    params: QuadParams | None = None,
    latencies: tuple[int, ...] = tuple(range(1, 13)),
    curve: SilCurve | None = None,
) -> ControlPrediction:
    """Predict each roll pulse's rise time and overshoot from its measured latency.

    Parameters
    ----------
    run_dir
        A quadcopter run of the rig (``hiltime rig run --mode quadcopter``): captures,
        ``rig.toml`` and ``trajectory.parquet``.
        May be None when ``analysis`` and ``trajectory`` are given.
    analysis
        The run's :class:`hiltime.analysis.Analysis`, if already computed.
    trajectory
        The run's trajectory (default: ``run_dir/trajectory.parquet``).
    curve
        The SIL curve to read (default: :func:`sil_curve` at ``latencies``, same gains,
        the rig's sample time).
    """
    if trajectory is None and run_dir is None:
        raise InputFileError("no trajectory: give the run directory or the trajectory file")
    tpath = Path(trajectory) if trajectory is not None else Path(run_dir or ".") / "trajectory.parquet"
    if not tpath.exists():
        raise InputFileError(f"{tpath}: no trajectory (a quadcopter run of `hiltime rig run --mode quadcopter` has one)")
    traj = pd.read_parquet(tpath)
    for col in ("t_ns", "phi", "ref_roll"):
        if col not in traj.columns:
            raise AnalysisError(f"{tpath}: column {col!r} missing")
    if analysis is None:
        if run_dir is None:
            raise AnalysisError(f"{tpath}: no analysis and no run directory to analyse")
        f = find_capture_dir(run_dir)
        rig = f["rig"]
        assert rig is not None  # find_capture_dir raises without one
        analysis = analyze(f["plant"], f["controller"], rig, None)
    ts = int(analysis.rig.sample_time_ns)
    p = params or QuadParams(sample_time_ns=ts)
    cols = analysis.timeline.cols
    t = traj["t_ns"].to_numpy(np.int64)
    ref = traj["ref_roll"].to_numpy(np.float64)
    lat = pulse_latencies(t, ref, cols["t_PO"], cols["T_r"], ts)
    measured = pulse_metrics(t, traj["phi"].to_numpy(np.float64), ref)
    if not measured:
        raise AnalysisError(f"{tpath}: no roll pulse in the reference")
    amp = float(np.nanmax(np.abs(ref - ref[0])))
    if curve is None:
        reference = PulseReference.roll(amplitude=amp if amp > 0 else 0.1)
        curve = sil_curve(p, latencies, reference=reference, keep_runs=True)
    lat_arr = np.asarray(lat, dtype=np.float64)
    read_at, notes = onto_grid(lat_arr, curve)
    rise, over = curve.predict(read_at)
    pulses = pd.DataFrame({
        "start_ns": [m.start_ns for m in measured],
        "latency_samples": lat,
        "predicted_rise_time_s": rise,
        "predicted_overshoot_pct": over,
        "measured_rise_time_s": [m.rise_time_s for m in measured],
        "measured_overshoot_pct": [m.overshoot_pct for m in measured],
    })
    return ControlPrediction(pulses=pulses, curve=curve, sample_time_ns=ts, trajectory=traj, notes=tuple(notes))


def onto_grid(lat: npt.NDArray[np.float64], curve: SilCurve,
              what: str | None = None) -> tuple[npt.NDArray[np.float64], list[str]]:
    """The latencies at which to read the curve: those within :data:`CLAMP_SAMPLES` outside its
    stable grid clamped to its end, with notes saying so (and why others are not predicted).

    Examples
    --------
    >>> at, notes = onto_grid(np.array([0.9997, 2.0, 30.0]), curve)   # doctest: +SKIP
    >>> at.tolist()                                                   # doctest: +SKIP
    [1.0, 2.0, 30.0]
    """
    ok = curve.stable & np.isfinite(curve.rise_time_s)
    if not np.any(ok):
        return lat, ["the SIL curve has no stable latency: no prediction"]
    x = curve.latency_samples[ok].astype(np.float64)
    lo, hi = float(x.min()), float(x.max())
    out = lat.copy()
    notes = []
    below = np.isfinite(lat) & (lat < lo) & (lat >= lo - CLAMP_SAMPLES)
    above = np.isfinite(lat) & (lat > hi) & (lat <= hi + CLAMP_SAMPLES)
    out[below], out[above] = lo, hi
    for mask, end in ((below, lo), (above, hi)):
        if mask.any():
            vals = ", ".join(f"{v:.4f}" for v in lat[mask][:5]) + (", ..." if mask.sum() > 5 else "")
            who = what or f"{int(mask.sum())} pulse(s) with a latency"
            notes.append(f"{who} just outside the SIL grid "
                         f"({lo:g}..{hi:g} samples): {vals} samples, read at {end:g} sample(s)")
    far = np.isfinite(lat) & ((lat < lo - CLAMP_SAMPLES) | (lat > hi + CLAMP_SAMPLES))
    if far.any():
        who = what or f"{int(far.sum())} pulse(s) with a latency"
        notes.append(f"{who} outside the SIL grid ({lo:g}..{hi:g} samples) by more than {CLAMP_SAMPLES:g} sample: "
                     f"not predicted (a SIL sweep over more latencies would cover it)")
    if (~np.isfinite(lat)).any():
        who = what or f"{int((~np.isfinite(lat)).sum())} pulse(s)"
        notes.append(f"{who} without a measured round-trip time: not predicted")
    return out, notes
