"""`hiltime analyze` on simulated capture pairs, checked against the simulation's own truth.

Each pair is written by `hiltime simulate` (real pcap files, real scope CSV) with known
parameters; the analyzer sees only the files and must recover the per-round timeline, the
fate of every packet (conservation), the counts, the clock and the delays.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hiltime.analysis import analyze
from hiltime.cli import main

pytestmark = pytest.mark.xdist_group("analyze-truth")

ROOT = Path(__file__).resolve().parents[1]
END_MARGIN = 12  # rounds at the very end may still be in flight when the captures stop

CASES = {
    # controller clock fast, lossy wire, a clock step, a small plant buffer that overflows
    "fast-step-loss": ["rigs/loopback.toml", "--rounds", "3000", "--drift-ppm", "120", "--seed", "11",
                       "--loss", "0.01", "--clock-step", "6:1.5ms", "--plant-buffer", "3", "--offset", "0.37"],
    # the thesis rig (f64 counters), controller clock slow -> controller-buffer drops
    "thesis-slow": ["rigs/thesis-bbb.toml", "--rounds", "3000", "--drift-ppm=-900", "--seed", "5",
                    "--offset=-1.25"],
}


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    for name, args in CASES.items():
        d = tmp_path_factory.mktemp(name)
        argv = ["simulate", str(ROOT / args[0]), *args[1:], "--out", str(d), "--force", "--quiet"]
        assert main(argv) == 0
        out[name] = d
    return out


def _truth(d: Path) -> tuple[pd.DataFrame, dict]:
    return pd.read_parquet(d / "truth.parquet"), json.loads((d / "truth.json").read_text())


def _analyze(d: Path, **kw: object) -> pd.DataFrame:
    a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml", d / "scope.csv", **kw)  # type: ignore[arg-type]
    return a


def _expected_fate(t: pd.DataFrame) -> np.ndarray:
    fate = np.full(len(t), "in_flight", dtype=object)
    fate[t.plant_dropped.to_numpy() & ~t.applied.to_numpy()] = "dropped_plant"
    fate[t.rev_lost.to_numpy() & ~t.applied.to_numpy()] = "lost_rev"
    fate[t.ctrl_dropped.to_numpy()] = "dropped_controller"
    fate[t.fwd_lost.to_numpy()] = "lost_fwd"
    fate[t.applied.to_numpy()] = "applied"
    return fate


@pytest.mark.parametrize("case", list(CASES))
def test_every_packet_is_accounted_for(pairs: dict[str, Path], case: str) -> None:
    t, _ = _truth(pairs[case])
    a = _analyze(pairs[case])
    df = a.to_pandas()
    assert df["round"].tolist() == t["round"].tolist()
    got = df["fate"].astype(str).to_numpy()
    want = _expected_fate(t)
    body = slice(0, len(t) - END_MARGIN)
    mismatch = np.flatnonzero(got[body] != want[body])
    assert mismatch.size == 0, f"rounds {mismatch[:10].tolist()}: got {got[mismatch[:10]]}, want {want[mismatch[:10]]}"
    # conservation: every round sent has exactly one known fate
    assert not (got == "unknown").any()
    counts = df["fate"].value_counts()
    assert int(counts.sum()) == len(t)
    # nothing applied that was lost or dropped
    assert set(got[t.fwd_lost.to_numpy()]) <= {"lost_fwd"}
    # at the end: a drop the analyzer left in flight is covered by the note saying the count may be low
    note = " ".join(n for n in a.summary["notes"] if n.startswith("at the end of the captures"))
    for host, dropped in (("controller", "dropped_controller"), ("plant", "dropped_plant")):
        missed = int(((got == "in_flight") & (want == dropped)).sum())
        said = re.search(rf"(\d+) round\(s\) reached the {host} before", note)
        assert missed <= (int(said.group(1)) if said else 0), (host, missed, note)
        if said:
            assert int(said.group(1)) <= int((got == "in_flight").sum())


@pytest.mark.parametrize("case", list(CASES))
def test_counts_match_the_truth(pairs: dict[str, Path], case: str) -> None:
    """Each count exactly, its README definition (capture windows, "before the last ...")
    applied to the truth's per-packet tables."""
    from test_layouts import Truth

    s = _analyze(pairs[case]).summary
    assert s["counts"] == Truth(pairs[case]).counts()


@pytest.mark.parametrize("case", list(CASES))
def test_timestamps_and_delays_match_the_truth(pairs: dict[str, Path], case: str) -> None:
    t, truth = _truth(pairs[case])
    epoch = truth["epoch_start_ns"]
    a = _analyze(pairs[case])
    df = a.to_pandas()

    def col(name: str) -> np.ndarray:
        return df[name].astype("float64").to_numpy()

    def tcol(name: str, shift: int = 0) -> np.ndarray:
        v = t[name].to_numpy()
        return np.where(v >= 0, v + shift, np.nan).astype("float64")

    for name in ("t_PO", "t_PD", "t_BO", "t_BD"):
        got, want = col(name), tcol(name, epoch)
        both = ~np.isnan(want[: len(t) - END_MARGIN])
        assert np.array_equal(got[: len(t) - END_MARGIN][both], want[: len(t) - END_MARGIN][both]), name
    # round trip: the plant tick that first applied the round, as the plant capture sees it
    po = t["t_PO"].to_numpy()
    k = t["apply_tick"].to_numpy()
    want_tr = np.where(k >= 0, po[np.clip(k, 0, len(t) - 1)] - po, np.nan)
    got_tr = col("T_r")
    ok = ~np.isnan(want_tr)
    assert np.array_equal(np.isnan(got_tr), ~ok)
    assert np.array_equal(got_tr[ok], want_tr[ok])
    # delivery time and controller queuing delay: within the clock fit's error, round by round
    te = col("T_e") - tcol("T_e")
    assert np.nanmax(np.abs(te)) < 100  # scope edges are exact to the ns in the export
    from test_layouts import drift_bound_ns

    bound = drift_bound_ns(df, a.summary, truth)
    td = col("T_d") - tcol("T_d")
    assert np.nanmax(np.abs(td) - bound) <= 0, np.nanmax(np.abs(td))
    dq1 = col("D_q1") - tcol("D_q1")  # D_q1 = dt_P - T_d - T_e: T_d's error and T_e's
    assert np.nanmax(np.abs(dq1) - bound - 100) <= 0, np.nanmax(np.abs(dq1))
    dq2 = col("D_q2") - np.where(k >= 0, po[np.clip(k, 0, len(t) - 1)] - tcol("t_BD"), np.nan)
    assert np.nanmax(np.abs(dq2)) == 0


def test_clock_fit_and_steps(pairs: dict[str, Path]) -> None:
    t, truth = _truth(pairs["fast-step-loss"])
    s = _analyze(pairs["fast-step-loss"]).summary
    assert abs(s["clock"]["drift_ppm"] - 120.0) < 0.1
    steps = s["clock"]["steps"]
    assert len(steps) == 1
    step_round = int(np.searchsorted(t["t_PI"].to_numpy(), 6_000_000_000))
    assert abs(steps[0]["round"] - step_round) <= 1
    assert abs(steps[0]["size_s"] - 1.5e-3) < 5e-6
    # offset at the first matched round: controller clock minus plant clock
    first = int(np.flatnonzero((t.t_PD >= 0).to_numpy())[0])
    from hiltime.model import ClockModel

    clk = ClockModel(offset_ns=truth["clock"]["offset_ns"], drift_ppm=120.0,
                     steps=tuple((int(a), int(b)) for a, b in truth["clock"]["steps"]))
    po = int(t.t_PO.iloc[first])
    want = int(clk.to_local(np.array([po], dtype=np.int64))[0]) - po
    assert abs(s["clock"]["offset_s"] - want / 1e9) < 2e-6


def test_slow_controller_drops_and_sawtooth(pairs: dict[str, Path]) -> None:
    """Thesis §4.2.3 item 3: a slow controller clock with a one-packet buffer drops packets
    periodically, and each drop pulls Δt_P down by about one sample time."""
    df = _analyze(pairs["thesis-slow"]).to_pandas()
    drops = np.flatnonzero(df["fate"].astype(str).to_numpy() == "dropped_controller")
    # near each crossing, delivery jitter makes drops come in a burst (thesis §4.2.5)
    bursts = np.split(drops, np.flatnonzero(np.diff(drops) > 100) + 1)
    assert len(bursts) >= 2
    dtp = df["dt_P"].astype("float64").to_numpy()
    for b in bursts:
        if b[-1] + 60 > len(dtp):
            continue
        before = np.nanmedian(dtp[max(b[0] - 60, 0): b[0] - 10])
        after = np.nanmedian(dtp[b[-1] + 10: b[-1] + 60])
        assert 4e6 < before - after < 6e6  # one sample time down
        # between bursts Δt_P grows: the slow controller's ticks come later and later
    gap = dtp[bursts[0][-1] + 10: bursts[1][0] - 10]
    gap = gap[~np.isnan(gap)]
    assert np.polyfit(np.arange(gap.size), gap, 1)[0] > 0


def test_partial_data_plant_only(pairs: dict[str, Path]) -> None:
    d = pairs["fast-step-loss"]
    t, _ = _truth(d)
    a = analyze(d / "plant.pcap", None, d / "rig.toml")
    s = a.summary
    df = a.to_pandas()
    # the plant capture alone determines Δt_P, T_r and D_q2 ...
    assert df["dt_P"].notna().sum() > 0.9 * len(t)
    assert s["roundtrip_s"]["median"] is not None
    assert s["counts"]["plant_empty_reads"] is not None
    # ... but nothing that needs the controller's clock or capture
    assert s["clock"]["drift_ppm"] is None
    assert df["T_d"].isna().all() and df["dt_B"].isna().all()
    assert s["delivery_s"]["median"] is None
    assert s["counts"]["wire_loss_fwd"] is None


def test_partial_data_controller_only(pairs: dict[str, Path]) -> None:
    d = pairs["thesis-slow"]
    a = analyze(None, d / "controller.pcap", d / "rig.toml", d / "scope.csv")
    s = a.summary
    df = a.to_pandas()
    assert df["dt_B"].notna().sum() > 2000
    assert s["exec_s"]["median"] is not None and 20e-6 < s["exec_s"]["median"] < 40e-6
    assert s["roundtrip_s"]["median"] is None and df["T_r"].isna().all()
    assert s["counts"]["controller_empty_reads"] is not None
