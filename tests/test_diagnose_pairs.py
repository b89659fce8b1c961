"""Two effects hidden at once are both named; weak effects are named with a fivefold shrink.

Pairs of catalog effects that can co-occur (these eight plus the three of
``test_diagnose_hidden.py``: eleven), and the weak cases of issue 10 §2: delivery spikes
on 0.4 % of the packets, 0.3 % wire loss, a 0.3 ms clock step.  The clean-capture sweep
over 50 seeds is ``bench/bench_false_names.py``; two clean seeds are in
``test_diagnose_hidden.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hiltime.fitting import diagnose, load_measurement
from hiltime.model.effects import BufferDepth, DeliveryTail, ExecOverrun, Stall, TickJitter
from test_diagnose_hidden import MISMATCH, make_capture, true_model

SPIKES = "uniform:low=500us,high=2.5ms"
STALLS = "uniform:low=8ms,high=20ms"

PAIRS: dict[str, tuple[Any, set[str]]] = {
    "stall+delivery-tail": (
        lambda: true_model(effects=(Stall(prob=0.003, length=STALLS, host="plant"),
                                    DeliveryTail(prob=0.005, extra=SPIKES))), {"stall", "delivery-tail"}),
    "stall+wire-loss": (
        lambda: true_model(loss=0.02, effects=(Stall(prob=0.003, length=STALLS, host="controller", policy="skip"),)),
        {"stall", "wire-loss"}),
    "stall+clock-step": (
        lambda: true_model(steps=((12_000_000_000, 1_500_000),),
                           effects=(Stall(prob=0.003, length=STALLS, host="plant", policy="skip"),)),
        {"stall", "clock-step"}),
    "clock-step+delivery-tail": (
        lambda: true_model(steps=((9_000_000_000, -800_000),), effects=(DeliveryTail(prob=0.005, extra=SPIKES),)),
        {"clock-step", "delivery-tail"}),
    "tick-jitter+wire-loss": (
        lambda: true_model(loss=0.02, effects=(TickJitter(jitter="uniform:low=0,high=600us"),)),
        {"tick-jitter", "wire-loss"}),
    "exec-overrun+wire-loss": (
        lambda: true_model(loss=0.02, effects=(ExecOverrun(prob=0.02, extra="uniform:low=300us,high=1ms"),)),
        {"exec-overrun", "wire-loss"}),
    "buffer-depth+clock-step": (
        lambda: true_model(plant_period=MISMATCH, steps=((12_000_000_000, 2_000_000),),
                           effects=(BufferDepth(controller=3),)), {"buffer-depth", "clock-step"}),
    "drift-change+delivery-tail": (
        lambda: true_model(drift=30.0, drift_changes=((12_000_000_000, 80.0),),
                           effects=(DeliveryTail(prob=0.005, extra=SPIKES),)), {"drift-change", "delivery-tail"}),
}


@pytest.mark.parametrize("pair", list(PAIRS))
def test_names_both_effects_of_a_pair(tmp_path: Path, pair: str) -> None:
    make, expect = PAIRS[pair]
    led = diagnose(load_measurement(make_capture(tmp_path, make(), seed=22)))
    assert set(led.named) == expect, led.text()
    assert led.gap_initial >= 5 * led.gap_final, led.text()
    assert not led.unexplained, led.text()


WEAK: dict[str, tuple[Any, str]] = {
    "spikes-0.4%": (lambda: true_model(effects=(DeliveryTail(prob=0.004, extra="uniform:low=300us,high=2.8ms"),)),
                    "delivery-tail"),
    "wire-loss-0.3%": (lambda: true_model(loss=0.003), "wire-loss"),
    "clock-step-0.3ms": (lambda: true_model(steps=((12_000_000_000, 300_000),)), "clock-step"),
}


@pytest.mark.parametrize("seed", [5, 6])
@pytest.mark.parametrize("case", list(WEAK))
def test_names_a_weak_effect(tmp_path: Path, case: str, seed: int) -> None:
    make, effect = WEAK[case]
    led = diagnose(load_measurement(make_capture(tmp_path, make(), seed=seed)))
    assert led.named == [effect], led.text()
    assert led.gap_initial >= 5 * led.gap_final, led.text()
    assert not led.unexplained, led.text()
