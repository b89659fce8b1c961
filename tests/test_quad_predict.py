"""`hiltime control predict` on the bundled quadcopter rig run (real processes, real UDP): the
latency measured during each roll pulse, read off the SIL curve, predicts the pulse's measured
rise time and overshoot (thesis §4.4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hiltime.cli import main
from hiltime.quad.predict import predict_control

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "captures" / "rig-quadcopter"


@pytest.fixture(scope="module")
def prediction():  # type: ignore[no-untyped-def]
    return predict_control(RUN)


def test_latency_per_pulse_is_what_the_captures_say(prediction) -> None:  # type: ignore[no-untyped-def]
    p = prediction.to_pandas()
    assert len(p) >= 10
    lat = p["latency_samples"].to_numpy()
    # the controller clock runs slow (-200 ppm): the latency switches between whole samples
    # (thesis §4.4: "when BBB clock is slower, the latency switches between two values")
    assert np.all((lat > 0.9) & (lat < 4.1))
    assert np.abs(lat - np.rint(lat)).max() < 0.05
    assert len(set(np.rint(lat).astype(int))) >= 2


def test_sil_predicts_the_hil_response(prediction) -> None:  # type: ignore[no-untyped-def]
    p = prediction.to_pandas()
    e = prediction.errors()
    assert e["mae_rise_time_s"] is not None and e["mae_rise_time_s"] < 0.005  # one sample
    assert e["mae_overshoot_pct"] is not None and e["mae_overshoot_pct"] < 5.0
    # and the prediction carries information: the overshoot grows with the latency, measured too
    by_lat = p.assign(n=np.rint(p.latency_samples)).groupby("n")["measured_overshoot_pct"].mean()
    assert by_lat.is_monotonic_increasing


def test_predict_command_and_report_section(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "pred"
    assert main(["control", "predict", str(RUN), "--out", str(out)]) == 0
    df = pd.read_csv(out / "predict.csv")
    assert {"latency_samples", "predicted_rise_time_s", "measured_overshoot_pct"} <= set(df.columns)
    assert json.loads((out / "predict.json").read_text())["pulses"] == len(df)
    for png in ("predict_responses.png", "predict_vs_measured.png"):
        assert (out / png).stat().st_size > 10_000
    assert main(["control", "predict", str(RUN), "--out", str(out)]) == 2  # no overwrite without --force
    html = tmp_path / "r.html"
    assert main(["analyze", str(RUN), "--html", str(html), "--no-validate", "--quiet"]) == 0
    assert "Control performance predicted from the measured latency" in html.read_text()
    assert main(["control", "predict", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "trajectory" in capsys.readouterr().err


def test_latencies_just_below_the_grid_are_read_at_its_end(prediction) -> None:  # type: ignore[no-untyped-def]
    """T_r / T_s = 0.9997 is latency 1 with timing noise: predicted at 1 sample, with a note."""
    p = prediction.to_pandas()
    lat = p["latency_samples"].to_numpy()
    below = lat < 1.0
    assert below.sum() >= 3  # the bundled run has several (issue 8 §6: 7 of 20 were NaN)
    assert p["predicted_rise_time_s"].notna().all() and p["predicted_overshoot_pct"].notna().all()
    at1 = prediction.curve.predict(np.array([1.0]))
    assert np.allclose(p["predicted_rise_time_s"][below], at1[0][0])
    assert np.allclose(p["predicted_overshoot_pct"][below], at1[1][0])
    assert any(f"{int(below.sum())} pulse(s) with a latency just outside the SIL grid" in n for n in prediction.notes)
    assert prediction.summary()["notes"] == list(prediction.notes)


def test_whatif_reads_a_median_latency_just_below_the_grid_at_its_end(tmp_path: Path) -> None:
    """`whatif`'s control section: a median T_r of 0.9997 samples reads the curve at 1, with a note."""
    from types import SimpleNamespace

    from hiltime.fitting.whatif import predict_control_change

    t = np.arange(0, 6_000_000_000, 5_000_000)
    pd.DataFrame({"t_ns": t, "ref_roll": np.where((t >= 2e9) & (t < 3e9), 0.1, 0.0)}).to_parquet(tmp_path / "t.parquet")
    w = SimpleNamespace(current={"T_r_median_ns": 4_998_500}, predicted={"T_r_median_ns": 10_000_000})
    out = predict_control_change(w, tmp_path / "t.parquet", 5_000_000)  # type: ignore[arg-type]
    cur, pred = out["current"], out["predicted"]
    assert cur["latency_samples"] == pytest.approx(0.9997)
    assert cur["rise_time_s"] is not None and cur["overshoot_pct"] is not None
    assert "the median latency just outside the SIL grid" in cur["notes"][0] and "read at 1 sample" in cur["notes"][0]
    assert "notes" not in pred and pred["overshoot_pct"] > cur["overshoot_pct"]  # latency 2 overshoots more
