"""A synthetic :class:`~hiltime.report.data.ReportData` for demos, docs, tests and the benchmark.

It is a small, self-consistent toy timeline, not the analyzer: a plant on the
reference clock sends a sensor packet every ``T_s``; a controller on a clock
that drifts (and may step) reads a one-packet input buffer once per its own
period and answers; the plant reads one command per round from a large FIFO.
Random delivery times with a long tail and wire losses make the thesis's
patterns (sawtooth Δt_P, drops, empty reads).  ``missing`` removes what a
capture set would lack: ``"controller"`` (no controller-side capture: no Δt_B,
T_d, D_q1, clock) or ``"scope"`` (no execution times).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd

from .data import ReportData

_NA = pd.NA


def _int64(values: np.ndarray, base: int = 0) -> pd.Series:
    """float ns with NaN (relative to the int ``base``) -> nullable Int64 with NA."""
    rel = pd.Series(np.round(values), dtype="Float64").astype("Int64")
    return rel + base


def example_report_data(
    n_rounds: int = 12_000,
    *,
    drift_ppm: float = 40.0,
    step_at: int | None = None,
    step_s: float = 0.0021,
    seed: int = 0,
    missing: Iterable[str] = (),
    sample_time_ns: int = 5_000_000,
) -> ReportData:
    """Build a synthetic report input.

    Parameters
    ----------
    n_rounds : int
        Plant rounds.
    drift_ppm : float
        Controller clock rate against the plant's (positive: the controller's runs faster).
    step_at : int, optional
        Plant round at which the controller clock steps by ``step_s``.
    seed : int
        Random seed.
    missing : iterable of str
        ``"controller"`` and/or ``"scope"``: parts of the capture set that are absent.
    sample_time_ns : int
        The sample time of both sides (in their own clocks).

    Returns
    -------
    ReportData

    Examples
    --------
    >>> d = example_report_data(2000, seed=1)
    >>> d.n_rounds, abs(d.clock["drift_ppm"] - 40.0) < 2.0
    (2000, True)
    """
    missing = set(missing)
    rng = np.random.default_rng(seed)
    ts = float(sample_time_ns)
    k = np.arange(n_rounds)
    t0 = 1_700_000_000 * 10**9  # plant clock epoch (int ns)
    t_po = k * ts  # plant clock = reference, relative to t0
    d_fwd = 150e3 + rng.exponential(60e3, n_rounds) + (rng.random(n_rounds) < 0.004) * rng.uniform(5e5, 3e6, n_rounds)
    d_rev = 150e3 + rng.exponential(60e3, n_rounds) + (rng.random(n_rounds) < 0.004) * rng.uniform(5e5, 3e6, n_rounds)
    lost_fwd = rng.random(n_rounds) < 0.001
    lost_rev = rng.random(n_rounds) < 0.001
    t_pd = t_po + d_fwd
    rate = 1.0 + drift_ppm * 1e-6
    # controller rounds, period ts on its own clock -> ts / rate on the reference clock
    n_ctrl = int(n_rounds * rate) + 3
    reads = 2.4e6 + np.arange(n_ctrl) * (ts / rate)
    exec_ns = 27e3 + rng.normal(0, 1.5e3, n_ctrl).clip(-5e3, 7e3)

    # controller input buffer, size 1: merge arrivals and reads in time order
    order = np.argsort(t_pd, kind="stable")
    fate = np.full(n_rounds, "in_flight", dtype=object)
    fate[lost_fwd] = "lost_fwd"
    read_of = np.full(n_rounds, -1)
    ctrl_empty = np.zeros(n_rounds, dtype=bool)
    held = -1
    a = 0
    arrivals = [int(i) for i in order if not lost_fwd[i]]
    for j in range(n_ctrl):
        while a < len(arrivals) and t_pd[arrivals[a]] <= reads[j]:
            i = arrivals[a]
            if held >= 0:
                fate[i] = "dropped_controller"
            else:
                held = i
            a += 1
        if held >= 0:
            read_of[held] = j
            held = -1
        else:  # empty read: blame the latest round sent before it
            last = int(np.searchsorted(t_po, reads[j], side="right")) - 1
            if 0 <= last < n_rounds:
                ctrl_empty[last] = True
    served = read_of >= 0
    t_bo = np.full(n_rounds, np.nan)
    t_bo[served] = reads[read_of[served]] + exec_ns[read_of[served]]
    t_e = np.full(n_rounds, np.nan)
    t_e[served] = exec_ns[read_of[served]]
    fate[served & lost_rev] = "lost_rev"
    t_bd = np.where(served & ~lost_rev, t_bo + d_rev, np.nan)

    # plant input FIFO, large: one command per round, read at the round start
    cmd = np.flatnonzero(np.isfinite(t_bd))
    cmd = cmd[np.argsort(t_bd[cmd], kind="stable")]
    t_apply = np.full(n_rounds, np.nan)
    plant_empty = np.zeros(n_rounds, dtype=bool)
    c = 0
    for r in range(n_rounds):
        if c < cmd.size and t_bd[cmd[c]] <= t_po[r]:
            t_apply[cmd[c]] = t_po[r]
            c += 1
        else:
            plant_empty[r] = True
    applied = np.isfinite(t_apply)
    fate[applied] = "applied"

    # the controller's clock: offset, drift, optional step
    offset0 = 3.2718e9
    def ctrl(t: np.ndarray) -> np.ndarray:
        """Reference time -> controller clock reading."""
        step = 0.0 if step_at is None else step_s * 1e9 * (t >= step_at * ts)
        return offset0 + t * rate + step

    t_pd_c, t_bo_c = ctrl(t_pd), ctrl(t_bo)
    dt_p = t_bd - t_po
    dt_b = t_bo_c - t_pd_c
    dt_b[~served] = np.nan
    dt_b_corr = dt_b / rate
    t_d = dt_p - dt_b_corr
    d_q1 = dt_p - t_d
    t_r = t_apply - t_po
    d_q2 = t_r - dt_p
    matched = ~lost_fwd
    t_pd_c[~matched] = np.nan

    one_way_fwd = np.where(matched, d_fwd, np.nan)
    one_way_rev = np.where(np.isfinite(t_bd), d_rev, np.nan)
    clock: dict[str, object] = {}
    if "controller" not in missing:
        off = (t_pd_c - t_po)[matched]
        off = off - np.min(d_fwd[matched])
        t_m = t_po[matched]
        # least squares of offset = a*t + b (+ c after the step): the line the analyzer would fit
        t_s = t_m / 1e9  # seconds: a well-conditioned design matrix
        cols = [t_s, np.ones_like(t_s)] + ([] if step_at is None else [(t_m >= step_at * ts).astype(float)])
        design = np.stack(cols, axis=1)
        coef = np.linalg.lstsq(design, off, rcond=None)[0]
        coef[0] /= 1e9
        clock = {
            "t_ref_ns": (t0 + np.round(t_m).astype(np.int64)).astype(np.int64),
            "offset_ns": np.round(off).astype(np.int64),
            "fit_offset_ns": np.round(coef[0] * t_m + design[:, 1:] @ coef[1:]).astype(np.int64),
            "drift_ppm": float(coef[0] * 1e6),
            "offset_s": float(coef[1] / 1e9),
            "steps": [] if step_at is None else [
                {"round": int(step_at), "ref_time_ns": int(t0 + step_at * ts), "size_s": float(step_s)}],
        }
    else:  # the plant alone cannot tell where a round without reply was lost
        one_way_fwd = one_way_rev = np.full(n_rounds, np.nan)
        t_pd_c = t_bo_c = dt_b = dt_b_corr = t_d = d_q1 = np.full(n_rounds, np.nan)
        fate[np.isin(fate, ["lost_fwd", "dropped_controller", "lost_rev"])] = "unknown"
        ctrl_empty[:] = False
    if "scope" in missing:
        t_e = np.full(n_rounds, np.nan)

    rounds = pd.DataFrame({
        "round": pd.array(k, dtype="Int64"),
        "t_PO": _int64(t_po, t0), "t_PD": _int64(t_pd_c), "t_BO": _int64(t_bo_c),
        "t_BD": _int64(t_bd, t0), "t_apply": _int64(t_apply, t0),
        "dt_P": _int64(dt_p), "dt_B": _int64(dt_b), "dt_B_corr": _int64(dt_b_corr),
        "T_d": _int64(t_d), "D_q1": _int64(d_q1), "D_q2": _int64(d_q2), "T_r": _int64(t_r),
        "d_fwd": _int64(one_way_fwd), "d_rev": _int64(one_way_rev), "T_e": _int64(t_e),
        "fate": fate.astype(str),
        "controller_empty": ctrl_empty, "plant_empty": plant_empty, "stale": ctrl_empty.copy(),
    })

    def stats(v: np.ndarray, **which: float) -> dict[str, float | None] | None:
        v = v[np.isfinite(v)] / 1e9
        if v.size == 0:
            return None
        return {name: float(np.percentile(v, q)) for name, q in which.items()}

    exec_arr = None if "scope" in missing else np.round(exec_ns[:min(n_ctrl, 200)]).astype(np.int64)
    summary = {
        "rounds": n_rounds,
        "sample_time_s": ts / 1e9,
        "clock": None if not clock else {
            "drift_ppm": clock["drift_ppm"], "offset_s": clock["offset_s"],
            "steps": [{"round": s["round"], "size_s": s["size_s"]} for s in clock["steps"]],  # type: ignore[attr-defined]
        },
        "delivery_s": stats(t_d, median=50, p99=99, max=100),
        "roundtrip_s": stats(t_r, median=50, p99=99, max=100),
        "queue_s": {
            "controller": None if not np.isfinite(d_q1).any() else {
                "mean": float(np.nanmean(d_q1)) / 1e9, "max": float(np.nanmax(d_q1)) / 1e9},
            "plant": None if not np.isfinite(d_q2).any() else {
                "mean": float(np.nanmean(d_q2)) / 1e9, "max": float(np.nanmax(d_q2)) / 1e9},
        },
        "exec_s": None if exec_arr is None else stats(exec_arr.astype(float), median=50, max=100),
        "counts": {
            "wire_loss_fwd": int(lost_fwd.sum()), "wire_loss_rev": int((fate == "lost_rev").sum()),
            "controller_buffer_drops": int((fate == "dropped_controller").sum()), "plant_buffer_drops": 0,
            "controller_empty_reads": int(ctrl_empty.sum()), "plant_empty_reads": int(plant_empty.sum()),
        } if clock else {
            "wire_loss_fwd": None, "wire_loss_rev": None, "controller_buffer_drops": None,
            "plant_buffer_drops": 0, "controller_empty_reads": None,
            "plant_empty_reads": int(plant_empty.sum()),
        },
    }
    sources = {"plant_pcap": "captures/plant.pcapng"}
    reasons: dict[str, str] = {}
    if "controller" not in missing:
        sources["controller_pcap"] = "captures/controller.pcap"
    else:
        for q in ("dt_B", "T_d", "clock", "D_q1"):
            reasons[q] = "no controller-side capture among the sources"
    if "scope" not in missing:
        sources["scope"] = "captures/scope.csv"
    else:
        reasons["T_e"] = "no scope capture of the controller's GPIO pulses among the sources"
    return ReportData(
        title=f"Synthetic HIL timing run ({n_rounds} rounds, drift {drift_ppm:+g} ppm)",
        rig_name="synthetic", sources=sources, summary=summary, rounds=rounds, clock=clock,
        exec_ns=exec_arr, notes=[] if not lost_fwd.any() else [f"synthetic: {int(lost_fwd.sum())} forward packets lost on the wire"],
        reasons=reasons,
    )
