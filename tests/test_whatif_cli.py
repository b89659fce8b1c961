"""What-if predictions: the two remedies of thesis ch. 5 and the command."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import hiltime
from hiltime.cli import main
from hiltime.errors import ParameterError
from hiltime.fitting.whatif import change_config, whatif
from hiltime.model.effects import BufferDepth
from test_diagnose_hidden import make_capture, true_model

N = 5000


def test_faster_plant_drops_the_surplus_at_the_controller() -> None:
    cfg = true_model()
    w = whatif(cfg, N, seed=2, plant_period_ns=4_900_000)
    assert w.current["ctrl_dropped"] < 10
    expected = N * (1 - 4.9 / 5.0)  # one packet in 50 has no controller tick to read it
    assert abs(w.predicted["ctrl_dropped"] - expected) < 0.15 * expected
    assert w.predicted["D_q1_mean_ns"] < 5_000_000


def test_larger_buffer_turns_drops_into_queuing_delay() -> None:
    cfg = true_model(plant_period=4_900_000)
    w = whatif(cfg, N, seed=3, controller_buffer=3)
    assert w.current["D_q1_mean_ns"] < 5_000_000
    assert w.predicted["D_q1_mean_ns"] > 1.5 * 5_000_000  # the buffer stays nearly full
    assert w.predicted["T_r_median_ns"] > w.current["T_r_median_ns"] + 5_000_000
    assert w.to_pandas().shape == (8, 6)  # quantity, label, unit, measured, model (current), predicted


def test_change_config_replaces_a_fitted_buffer_depth() -> None:
    cfg = true_model(effects=(BufferDepth(controller=2),))
    new = change_config(cfg, controller_buffer=5)
    assert new.core_params().controller_buffer == 5
    assert sum(e.name == "buffer-depth" for e in new.effects) == 1
    with pytest.raises(ParameterError):
        change_config(cfg, controller_buffer=0)


def test_whatif_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cap = make_capture(tmp_path / "c", true_model(drift=-60.0), seed=4, rounds=3000)
    out = tmp_path / "w"
    assert main(["whatif", str(cap), "--plant-sample-time", "0.0049", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "round-trip time T_r, median (ms)" in text and "predicted" in text
    doc = json.loads((out / "whatif.json").read_text())
    assert doc["changes"] == {"plant_period_ns": 4_900_000}
    assert doc["predicted"]["ctrl_dropped"] > 30 > doc["current"]["ctrl_dropped"]
    assert (out / "whatif.png").stat().st_size > 1000
    assert main(["whatif", str(cap), "--plant-sample-time", "0.0049", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["whatif", str(cap)]) == 2
    assert "nothing to change" in capsys.readouterr().err
    assert main(["whatif", str(cap), "--plant-sample-time", "-1ms"]) == 2


def test_whatif_with_a_quadcopter_run_predicts_control(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A longer latency (a 3-packet buffer behind a faster plant) means more overshoot (Fig. 4.2)."""
    import numpy as np
    import pandas as pd

    cap = make_capture(tmp_path / "c", true_model(plant_period=4_900_000), seed=6, rounds=2000)
    t = np.arange(0, 6_000_000_000, 5_000_000, dtype=np.int64)
    ref = np.where((t >= 2_000_000_000) & (t < 3_000_000_000), 0.1, 0.0)
    pd.DataFrame({"t_ns": t, "ref_roll": ref}).to_parquet(cap / "trajectory.parquet")
    out = tmp_path / "w"
    assert main(["whatif", str(cap), "--controller-buffer", "3", "--out", str(out)]) == 0
    assert "overshoot" in capsys.readouterr().out
    ctl = json.loads((out / "whatif.json").read_text())["control"]
    assert ctl["predicted"]["latency_samples"] > ctl["current"]["latency_samples"] + 1.5
    assert ctl["predicted"]["overshoot_pct"] > ctl["current"]["overshoot_pct"]
    assert abs(ctl["amplitude_rad"] - 0.1) < 1e-12
    w = hiltime.whatif(cap, controller_buffer=3)  # the API: the same document, the same control section
    assert json.loads(json.dumps(w.to_dict())) == json.loads((out / "whatif.json").read_text())
    assert w.control == ctl and f"{ctl['predicted']['overshoot_pct']:.3f} %" in w._repr_html_()
