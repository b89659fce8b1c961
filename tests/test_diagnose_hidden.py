"""Diagnosis on captures in which an effect is hidden.

Each case writes a model file with the effect, turns it into a capture pair with
``hiltime simulate RIG --model FILE`` (the rig profile declares what the thesis
assumes: declared buffers, FIFO), and runs ``diagnose`` from a base model that lacks
the effect: it must name the effect and shrink the gap at least fivefold.  Two
magnitudes and two seeds per effect (the whole file takes about 40 s on 2 cores).
Clean captures must name nothing.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hiltime.cli import main
from hiltime.fitting import diagnose, load_measurement
from hiltime.model import ClockModel, ModelConfig
from hiltime.model.effects import (
    BufferDepth,
    DeliveryTail,
    Effect,
    ExecOverrun,
    ReadPolicy,
    Reordering,
    TickJitter,
)

ROUNDS = 5000  # 25 s at 5 ms

RIG = """\
name = "{name}"
sample_time = 0.005
[plant]
address = "10.0.0.1"
port = 25000
receive_buffer = {plant_buffer}
{plant_ts}
[controller]
address = "10.0.0.2"
port = 25001
receive_buffer = {controller_buffer}
[payload.plant_to_controller]
round = {{ offset = 0, type = "u32", endian = "little" }}
consumed = {{ offset = 4, type = "u32", endian = "little" }}
[payload.controller_to_plant]
round = {{ offset = 0, type = "u32", endian = "little" }}
seq = {{ offset = 4, type = "u32", endian = "little" }}
"""


def true_model(*, drift: float = -40.0, plant_period: int = 5_000_000, plant_buffer: int = 64,
               controller_buffer: int = 1, effects: tuple[Effect, ...] = (), **clock: Any) -> ModelConfig:
    """The rig as it really is: thesis-like, plus the hidden effects."""
    loss = clock.pop("loss", 0.0)
    return ModelConfig(
        plant_period_ns=plant_period,
        controller_period_ns=5_000_000,
        plant_buffer=plant_buffer,
        controller_buffer=controller_buffer,
        clock=ClockModel(offset_ns=1_500_000_000, drift_ppm=drift, **clock),
        controller_phase_ns=2_500_000,
        delivery_fwd="gamma:min=150us,mean=200us,shape=2",
        delivery_rev="gamma:min=150us,mean=200us,shape=2",
        loss_fwd=loss,
        loss_rev=loss,
        exec_plant="normal:mean=50us,std=5us",
        exec_controller="normal:mean=27us,std=1us",
        effects=effects,
    )


def make_capture(tmp: Path, cfg: ModelConfig, seed: int, *, plant_buffer: int = 64, controller_buffer: int = 1,
                 rounds: int = ROUNDS, scope: bool = True) -> Path:
    """Write the model file, a rig profile with the *declared* buffers, and simulate the captures."""
    tmp.mkdir(parents=True, exist_ok=True)
    model = tmp / "true-model.json"
    model.write_text(json.dumps({"model": cfg.to_dict()}))
    plant_ts = "" if cfg.plant_period_ns == 5_000_000 else f"sample_time = {cfg.plant_period_ns / 1e9}"
    rig = tmp / "declared.toml"
    rig.write_text(RIG.format(name="hidden", plant_buffer=plant_buffer, controller_buffer=controller_buffer,
                              plant_ts=plant_ts))
    out = tmp / "cap"
    rc = main(["simulate", str(rig), "--model", str(model), "--rounds", str(rounds), "--seed", str(seed),
               "--out", str(out), "--no-background", "--quiet", *([] if scope else ["--no-scope"])])
    assert rc == 0
    return out


MISMATCH = 4_900_000  # plant faster than the controller: packets pile up at the controller (thesis ch. 5)

# effect name -> list of (true model, declared rig buffers, base, expected named set)
CASES: dict[str, list[dict[str, Any]]] = {
    "clock-drift": [
        {"cfg": lambda: true_model(drift=60.0), "base": "no-drift"},
        {"cfg": lambda: true_model(drift=-150.0), "base": "no-drift"},
    ],
    "clock-step": [
        {"cfg": lambda: true_model(steps=((12_000_000_000, 2_000_000),))},
        {"cfg": lambda: true_model(steps=((9_000_000_000, -500_000),))},
    ],
    "drift-change": [
        {"cfg": lambda: true_model(drift=30.0, drift_changes=((10_000_000_000, 80.0),))},
        {"cfg": lambda: true_model(drift=30.0, drift_changes=((14_000_000_000, -20.0),))},
    ],
    "buffer-depth": [
        {"cfg": lambda: true_model(plant_period=MISMATCH, effects=(BufferDepth(controller=3),))},
        {"cfg": lambda: true_model(plant_period=MISMATCH, effects=(BufferDepth(controller=2),))},
    ],
    "delivery-tail": [
        {"cfg": lambda: true_model(effects=(DeliveryTail(prob=0.003, extra="uniform:low=500us,high=2.5ms"),))},
        {"cfg": lambda: true_model(effects=(DeliveryTail(prob=0.01, extra="uniform:low=300us,high=1ms"),))},
    ],
    "wire-loss": [
        {"cfg": lambda: true_model(loss=0.01)},
        {"cfg": lambda: true_model(loss=0.03)},
    ],
    "exec-overrun": [
        {"cfg": lambda: true_model(effects=(ExecOverrun(prob=0.01, extra="uniform:low=500us,high=2ms"),))},
        {"cfg": lambda: true_model(effects=(ExecOverrun(prob=0.03, extra="uniform:low=200us,high=800us"),))},
    ],
    "tick-jitter": [
        {"cfg": lambda: true_model(effects=(TickJitter(jitter="uniform:low=0,high=600us"),))},
        {"cfg": lambda: true_model(effects=(TickJitter(jitter="uniform:low=0,high=150us"),))},
    ],
    "read-policy": [
        {"cfg": lambda: true_model(plant_period=MISMATCH, controller_buffer=4, effects=(ReadPolicy(policy="newest"),)),
         "controller_buffer": 4},
        {"cfg": lambda: true_model(plant_period=MISMATCH, controller_buffer=3, effects=(ReadPolicy(policy="newest"),)),
         "controller_buffer": 3},
    ],
    "reordering": [
        {"cfg": lambda: true_model(effects=(DeliveryTail(prob=0.005, extra="uniform:low=6ms,high=12ms"), Reordering())),
         "expect": {"delivery-tail", "reordering"}},
        {"cfg": lambda: true_model(effects=(DeliveryTail(prob=0.01, extra="uniform:low=5.5ms,high=9ms", direction="fwd"),
                                            Reordering(direction="fwd"))),
         "expect": {"delivery-tail", "reordering"}},
    ],
}
SEEDS = (11, 12)


def run_case(tmp: Path, effect: str, index: int, seed: int) -> Any:
    case = CASES[effect][index]
    cap = make_capture(tmp, case["cfg"](), seed, controller_buffer=case.get("controller_buffer", 1))
    return diagnose(load_measurement(cap), base=case.get("base", "thesis"))


def _params() -> list[Any]:
    out = []
    for effect in CASES:
        for index in range(2):
            for seed in SEEDS:
                out.append(pytest.param(effect, index, seed, id=f"{effect}-m{index}-s{seed}"))
    return out


@pytest.mark.parametrize(("effect", "index", "seed"), _params())
def test_names_hidden_effect(tmp_path: Path, effect: str, index: int, seed: int) -> None:
    led = run_case(tmp_path, effect, index, seed)
    expect = CASES[effect][index].get("expect", {effect})
    named = set(led.named)
    assert expect <= named, led.text()
    assert named <= expect | {"delivery-tail"} if effect == "reordering" else named == expect, led.text()
    assert led.gap_initial >= 5 * led.gap_final, led.text()
    assert led.gap_initial > 0.01
    assert not led.unexplained, led.text()


PAIRS = {
    "buffer-depth+delivery-tail": (
        lambda: true_model(plant_period=MISMATCH, effects=(BufferDepth(controller=3),
                                                           DeliveryTail(prob=0.005, extra="uniform:low=500us,high=2ms"))),
        {"buffer-depth", "delivery-tail"}),
    "clock-step+wire-loss": (
        lambda: true_model(loss=0.02, steps=((10_000_000_000, 1_000_000),)), {"clock-step", "wire-loss"}),
    "exec-overrun+drift-change": (
        lambda: true_model(drift=20.0, drift_changes=((12_000_000_000, 70.0),),
                           effects=(ExecOverrun(prob=0.02, extra="uniform:low=300us,high=1ms"),)),
        {"exec-overrun", "drift-change"}),
}


@pytest.mark.parametrize("pair", list(PAIRS))
def test_names_both_effects_of_a_pair(tmp_path: Path, pair: str) -> None:
    make, expect = PAIRS[pair]
    led = diagnose(load_measurement(make_capture(tmp_path, make(), seed=21)))
    assert set(led.named) == expect, led.text()
    assert led.gap_initial >= 5 * led.gap_final, led.text()


@pytest.mark.parametrize("seed", [31, 32])
def test_clean_capture_names_nothing(tmp_path: Path, seed: int) -> None:
    led = diagnose(load_measurement(make_capture(tmp_path, true_model(drift=-120.0), seed=seed)))
    assert led.named == [], led.text()
    assert not led.unexplained
    assert led.gap_final < 0.01
    assert "nothing is missing" in led.text()


def test_unknown_effect_is_reported_with_where(tmp_path: Path) -> None:
    """Without the buffer entries in the catalog, a hidden buffer depth stays unexplained."""
    from hiltime.fitting.catalog import CATALOG

    cap = make_capture(tmp_path, true_model(plant_period=MISMATCH, effects=(BufferDepth(controller=3),)), seed=41)
    catalog = tuple(c for c in CATALOG if c.name not in ("buffer-depth", "read-policy"))
    led = diagnose(load_measurement(cap), catalog=catalog)
    assert led.unexplained, led.text()
    assert "buffer-depth" not in led.named
    assert led.where["terms"], led.where
    assert any(led.where["series"].values()), led.where
    assert "unknown effect remains" in led.text()


@pytest.mark.parametrize(("effect", "expect"), [("clean", set()), ("buffer-depth", {"buffer-depth"}),
                                                ("delivery-tail", {"delivery-tail"})])
def test_without_scope(tmp_path: Path, effect: str, expect: set[str]) -> None:
    """No scope: execution times unknown (D_q1 includes T_e on both sides; the captures
    bracket the execution time, or it is taken as 0 behind a queue that never empties, and
    the replay leaves out arrivals within 30 us of a tick); still diagnosable."""
    cfg = true_model(drift=-120.0) if effect == "clean" else CASES[effect][0]["cfg"]()
    m = load_measurement(make_capture(tmp_path, cfg, seed=51, scope=False))
    assert not m.has_scope
    led = diagnose(m)
    assert set(led.named) == expect, led.text()
    assert not led.unexplained, led.text()
    assert led.gap_initial >= 5 * led.gap_final if expect else led.gap_final < 0.01


def test_cli_prints_and_writes_the_ledger(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hiltime.report.fitfigures import ledger_figure

    cap = make_capture(tmp_path, CASES["wire-loss"][1]["cfg"](), seed=61)
    out = tmp_path / "ledger.json"
    assert main(["diagnose", str(cap), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "step 1: wire-loss" in text and "evidence:" in text
    doc = json.loads(out.read_text())
    assert doc["base"] == "thesis" and doc["unexplained"] is False
    assert [s["effect"] for s in doc["steps"]] == ["wire-loss"]
    st = doc["steps"][0]
    assert 0.02 < st["params"]["fwd"] < 0.04 and 0.02 < st["params"]["rev"] < 0.04
    assert 0.0 <= doc["gap_final"] * 5 <= doc["gap_initial"] <= 1.0
    assert st["gap_before"] == doc["gap_initial"] and st["gap_after"] == doc["gap_final"]
    assert main(["diagnose", str(cap), "--json", str(out)]) == 2  # no overwrite without --force
    assert "already exists" in capsys.readouterr().err
    # a fitted model as base: nothing left to name
    model = tmp_path / "m.json"
    assert main(["fit", str(cap), "--out", str(model), "--quiet"]) == 0
    assert main(["diagnose", str(cap), "--base", str(model), "--json", str(out), "--force"]) == 0
    assert json.loads(out.read_text())["steps"] == []
    led = diagnose(load_measurement(cap))
    assert len(ledger_figure(led).axes) == 1


def test_refit_researches_an_earlier_buffer_depth(tmp_path: Path) -> None:
    """After a later step, an earlier searched effect whose parameters no longer fit is searched again."""
    from hiltime.fitting import base_model, estimate_basics, evaluate
    from hiltime.fitting.catalog import CATALOG, Context
    from hiltime.fitting.diagnose import LedgerStep, _refit

    m = load_measurement(make_capture(tmp_path, CASES["buffer-depth"][0]["cfg"](), seed=71))  # truly 3
    b = estimate_basics(m)
    wrong = base_model(m, b).replace(effects=(BufferDepth(controller=6),))
    g = evaluate(wrong, m, 1001)
    steps = [LedgerStep("buffer-depth", {"controller": 6, "plant": 64}, "", 0.3, g.value, {}, {}),
             LedgerStep("wire-loss", {}, "", g.value, g.value, {}, {})]
    cfg, g2 = _refit(Context(m=m, basics=b), wrong, g, steps, CATALOG, seed=1)
    assert cfg.core_params().controller_buffer == 3
    assert steps[0].params["controller"] == 3
    assert steps[1].refit == [{"effect": "buffer-depth", "from": {"controller": 6, "plant": 64},
                               "to": steps[0].params}]
    assert g2.value < g.value


@pytest.mark.parametrize("seed", [81, 82])
def test_names_rare_plant_tick_lateness(tmp_path: Path, seed: int) -> None:
    """2 % of the plant's ticks 0.8-2 ms late (a process woken late): seen in its sends."""
    from hiltime.model import Distribution

    late = Distribution.empirical([0] * 98 + [800_000, 2_000_000])
    cfg = true_model(drift=-90.0, effects=(TickJitter(jitter=late, host="plant"),))
    led = diagnose(load_measurement(make_capture(tmp_path, cfg, seed=seed)))
    assert led.named == ["tick-jitter"], led.text()
    assert led.steps[0].params["host"] == "plant"
    assert 50 < led.steps[0].params["late_ticks"] < 150  # 2 % of 5000
    assert led.gap_initial >= 5 * led.gap_final and not led.unexplained, led.text()
