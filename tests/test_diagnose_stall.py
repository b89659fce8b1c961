"""Process stalls: read from the captures, named by diagnosis with host and policy.

Simulated captures with a stall hidden on either host, both policies (catch-up, skip),
two magnitudes: ``diagnose`` names ``stall`` with the true host and policy and shrinks the
gap at least fivefold.  The bundled quadcopter rig run (the plant stalls 23.7 ms and
11.7 ms, then catches up 0.07-0.16 ms apart) names ``stall`` on the plant.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hiltime.fitting import diagnose, load_measurement
from hiltime.fitting.stalls import find_stalls, plant_stalls
from hiltime.model import generate_trace
from hiltime.model.effects import Stall
from test_diagnose_hidden import make_capture, true_model

REPO = Path(__file__).resolve().parents[1]
MAGNITUDES = ((0.002, "uniform:low=8ms,high=25ms"), (0.01, "uniform:low=3ms,high=12ms"))


@pytest.mark.parametrize("magnitude", [0, 1])
@pytest.mark.parametrize("policy", ["catch-up", "skip"])
@pytest.mark.parametrize("host", ["plant", "controller"])
def test_names_a_hidden_stall(tmp_path: Path, host: str, policy: str, magnitude: int) -> None:
    prob, length = MAGNITUDES[magnitude]
    cfg = true_model(effects=(Stall(prob=prob, length=length, host=host, policy=policy,
                                    spacing="uniform:low=70us,high=160us"),))
    led = diagnose(load_measurement(make_capture(tmp_path, cfg, seed=11)))
    assert led.named == ["stall"], led.text()
    p = led.steps[0].params
    assert (p["host"], p["policy"]) == (host, policy), led.text()
    assert led.gap_initial >= 5 * led.gap_final, led.text()
    assert not led.unexplained, led.text()
    # the stalls counted are the simulated ones: ~prob * 5000 ticks (overlapping stalls merge)
    assert 0.5 * prob * 5000 <= p["stalls"] <= 1.5 * prob * 5000 + 3, p


def test_find_stalls_recovers_the_simulated_stalls() -> None:
    """Stall events read back from a simulated plant's ticks are the simulated ones."""
    for policy in ("catch-up", "skip"):
        st = Stall(host="plant", policy=policy, events=((500, 23_700_000), (1500, 11_700_000), (2500, 2_600_000)))
        tr = generate_trace(true_model(effects=(st,)), 3000, seed=3)
        k = np.arange(tr.n_rounds)
        found = find_stalls(k, tr.plant_send_ns, 5_000_000)
        assert found.policy == policy
        assert [i for i, _ in found.events] == [500, 1500, 2500]
        # lengths to within the plant's execution-time spread (normal 50 us, 5 us)
        assert np.allclose([n for _, n in found.events], [23_700_000, 11_700_000, 2_600_000], atol=30_000)
        assert found.missed == 4 + 2


def test_whatif_stall_changes_and_refusals() -> None:
    from hiltime.errors import ParameterError
    from hiltime.fitting.whatif import change_config, whatif

    st = Stall(prob=0.01, length="uniform:low=8ms,high=25ms", host="plant", events=((100, 20_000_000),))
    cfg = true_model(effects=(st,))
    new = change_config(cfg, stall_max_ns=3_000_000, stall_policy="skip")
    e = new.effects[0]
    assert e.policy == "skip" and e.events == ((100, 3_000_000),)
    assert max(e.length.values) == 3_000_000  # random stalls capped too
    with pytest.raises(ParameterError, match="no process stall on controller"):
        change_config(cfg, stall_max_ns=1, stall_host="controller")
    with pytest.raises(ParameterError, match="no process stall"):
        change_config(true_model(), stall_policy="skip")
    # no stalls at all = the model without the effect, draw for draw (same seed)
    w = whatif(cfg, 4000, seed=3, stall_max_ns=0)
    plain = whatif(true_model(), 4000, seed=3)
    assert w.predicted == plain.current
    assert w.current["T_r_p99_ns"] > w.predicted["T_r_p99_ns"] + 5_000_000


@pytest.mark.slow
def test_quadcopter_rig_names_the_plant_stall_and_whatif(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The bundled rig run: the plant's 23.7 ms and 11.7 ms stalls and its catch-up are named;
    the controller's stalls leave a reply standing in the plant's 8-slot buffer, so the measured
    median T_r is two sample times (9.98 ms) and so is the fitted model's (without the stalls it
    was one: 5.0 ms).  whatif without the controller's stalls predicts one sample time again, beside
    the measured value, and warns when the fitted model's gap is above the threshold."""
    import json

    from hiltime.cli import main
    from hiltime.fitting.pieces import simulate_observables

    m = load_measurement(REPO / "captures" / "rig-quadcopter")
    st, _, _ = plant_stalls(m)
    assert st.policy == "catch-up"
    lens = sorted(n for _, n in st.events)
    assert lens[-1] > 18_000_000 and lens[-2] > 6_000_000  # the send gaps of 23.7 and 11.7 ms
    assert 0.06e6 < float(np.median(st.spacing_ns)) < 0.17e6  # caught up 0.07-0.16 ms apart
    led = diagnose(m)
    stalls = [s.params for s in led.steps if s.effect == "stall"]
    hosts = {p["host"] for p in stalls} | {h for p in stalls if p["host"] == "both" for h in ("plant", "controller")}
    assert "plant" in hosts, led.text()
    assert all(p["policy"] in ("catch-up", "mixed") for p in stalls)
    sim = simulate_observables(led.config, m.n_rounds, 7, m.has_scope)
    meas_tr = float(np.nanmedian(m.obs.values["T_r"]))
    assert abs(meas_tr - 9_980_000) < 50_000
    assert abs(float(np.nanmedian(sim.values["T_r"])) - meas_tr) < 500_000
    # whatif with this model, without the controller's stalls
    model = tmp_path / "model.json"
    model.write_text(json.dumps({"model": led.config.to_dict()}))
    out = tmp_path / "w"
    rc = main(["whatif", str(REPO / "captures" / "rig-quadcopter"), "--model", str(model), "--stall-max", "0",
               "--stall-host", "controller", "--out", str(out)])
    assert rc == 0
    cap = capsys.readouterr()
    assert "round-trip time T_r, median (ms)" in cap.out and "measured" in cap.out
    assert "process stalls (controller) last at most 0.000 ms" in cap.out
    doc = json.loads((out / "whatif.json").read_text())
    row = {r["quantity"]: r for r in doc["rows"]}["T_r_median_ns"]
    assert row["unit"] == "ms" and abs(row["measured"] - 9.98) < 0.05
    assert abs(row["model"] - row["measured"]) < 0.5
    assert abs(row["predicted"] - 5.0) < 0.2
    assert doc["model_gap"] is not None
    if doc["model_gap"] > doc["gap_threshold"]:
        assert "hiltime: warning: the fitted model leaves a gap" in cap.err
