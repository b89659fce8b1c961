"""Validation: replay of measured times through the queue core, stochastic comparison, figures."""

from __future__ import annotations

from pathlib import Path

import pytest

from hiltime.fitting import base_model, fit_model, load_measurement
from hiltime.fitting.observe import Measurement
from hiltime.fitting.validate import replay, validate
from hiltime.model.effects import BufferDepth, DeliveryTail
from hiltime.report.fitfigures import validation_figures
from test_diagnose_hidden import MISMATCH, make_capture, true_model


@pytest.fixture(scope="module")
def mismatched(tmp_path_factory: pytest.TempPathFactory) -> Measurement:
    """Plant faster than the controller, effective controller buffer 2 (declared 1), spikes."""
    cfg = true_model(plant_period=MISMATCH, effects=(BufferDepth(controller=2),
                                                     DeliveryTail(prob=0.004, extra="uniform:low=500us,high=2ms")))
    return load_measurement(make_capture(tmp_path_factory.mktemp("val"), cfg, seed=3, rounds=4000))


def test_replay_with_true_core_agrees_round_by_round(mismatched: Measurement) -> None:
    cfg = base_model(mismatched).replace(effects=(BufferDepth(controller=2),))
    r = replay(mismatched, cfg)
    for name in ("used", "T_r", "D_q1", "D_q2"):
        assert r.agreement[name] > 0.995, (name, r.to_dict())
        assert r.compared[name] > 3500
    meas, rep = r.counts["controller_buffer_drops"]
    # the replay of the true core on the measured times reproduces the drops one for one
    assert meas > 50 and meas == rep
    assert r.counts["plant_buffer_drops"] == (0, 0) and r.counts["plant_empty_reads"][0] == r.counts["plant_empty_reads"][1]


def test_replay_with_declared_buffer_disagrees_and_says_where(mismatched: Measurement) -> None:
    r = replay(mismatched, base_model(mismatched))  # declared controller buffer 1
    assert r.agreement["D_q1"] < 0.8
    assert r.differ["D_q1"] and all(a <= b for a, b in r.differ["D_q1"])
    assert r.to_pandas().shape[0] == 4


def test_stochastic_validation_of_fitted_and_base_models(mismatched: Measurement) -> None:
    good = validate(mismatched, fit_model(mismatched).config)
    bad = validate(mismatched, base_model(mismatched))
    assert good.gap.value < 0.01
    assert bad.gap.value > 10 * max(good.gap.value, 0.005)
    assert good.distances["D_q1"]["ks"] < 0.1 < bad.distances["D_q1"]["ks"]
    assert good.distances["D_q1"]["wasserstein_ns"] < bad.distances["D_q1"]["wasserstein_ns"]
    assert set(good.series) == {"dt_P", "T_r"}
    assert good.series["dt_P"] <= bad.series["dt_P"]
    assert good.to_pandas().shape[0] == 6
    figs = validation_figures(good)
    assert len(figs) == 2 and all(len(f.axes) >= 2 for f in figs)


def test_clean_replay_on_bundled_capture() -> None:
    d = Path(__file__).resolve().parents[1] / "captures" / "sim-slow"
    if not d.exists():
        pytest.skip("bundled capture missing")
    m = load_measurement(d)
    r = replay(m, base_model(m))
    assert min(r.agreement.values()) > 0.995
