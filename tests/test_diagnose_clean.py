"""A simulated pair is diagnosed with exactly the effects its simulation has (issue 11 §4).

The truth is the simulator's own list (``truth.json``: ``model.effects``; the drift is in
the thesis base).  ``hiltime simulate`` by default adds the thesis's rare delivery spikes
(``--spikes 0.002:...``, §4.2.2): a pair made with its defaults has ``delivery-tail`` in its
truth, and one reply delayed past the plant's tick leaves a reply standing in the plant's
buffer for the rest of the run (the simulation's ``n1`` column).  With ``--spikes none`` the
only effects are the base model's: nothing may be named.  Short pairs (1500 rounds, 7.5 s).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hiltime.cli import main
from hiltime.fitting import diagnose, load_measurement
from hiltime.fitting.basics import base_model, estimate_basics
from hiltime.fitting.catalog import Context, DeliveryTailC, standing_steps
from hiltime.model.effects import Stall
from test_diagnose_hidden import make_capture, true_model

ROOT = Path(__file__).resolve().parents[1]
ROUNDS = 1500


def _pair(tmp: Path, drift: float, seed: int, plant_buffer: int, *opts: str) -> Path:
    rig = tmp / "rig.toml"
    rig.write_text((ROOT / "rigs" / "loopback.toml").read_text().replace(
        "receive_buffer = 8", f"receive_buffer = {plant_buffer}", 1))
    out = tmp / "cap"
    assert main(["simulate", str(rig), "--rounds", str(ROUNDS), "--drift-ppm", str(drift), "--seed", str(seed),
                 "--out", str(out), "--quiet", *opts]) == 0
    return out


def _truth(out: Path) -> set[str]:
    return {e["name"] for e in json.loads((out / "truth.json").read_text())["model"]["effects"]}


@pytest.mark.parametrize(("drift", "seed", "plant_buffer"),
                         [(30.0, 2, 8), (-55.0, 4, 8), (200.0, 5, 2), (30.0, 3, 1), (-300.0, 6, 64)])
def test_a_pair_without_hidden_effects_names_nothing(tmp_path: Path, drift: float, seed: int,
                                                     plant_buffer: int) -> None:
    out = _pair(tmp_path, drift, seed, plant_buffer, "--spikes", "none")
    assert _truth(out) == set()
    led = diagnose(load_measurement(out))
    assert led.named == [] and not led.unexplained, led.text()
    assert "nothing is missing" in led.text()


@pytest.mark.parametrize(("drift", "seed", "plant_buffer"), [(30.0, 4, 8), (-30.0, 8, 4)])
def test_a_default_pair_names_only_its_simulated_effects(tmp_path: Path, drift: float, seed: int,
                                                         plant_buffer: int) -> None:
    out = _pair(tmp_path, drift, seed, plant_buffer)
    assert _truth(out) == {"delivery-tail"}  # the default spikes
    led = diagnose(load_measurement(out))
    assert set(led.named) <= _truth(out) and not led.unexplained, led.text()


def test_a_standing_reply_left_by_a_spike_is_the_spike_s(tmp_path: Path) -> None:
    """The pair of tests/test_api.py (loopback, +30 ppm, seed 2, default spikes): the reply of
    round 14 came 2.6 ms late, after the plant's tick, and a reply stood in the plant's
    8-slot buffer from then on (T_r 10 ms, not 5 ms, on 99 % of the rounds)."""
    out = _pair(tmp_path, 30.0, 2, 8)
    truth = pd.read_parquet(out / "truth.parquet")
    standing = np.asarray(truth["n1"]) > 0
    onset = int(np.argmax(standing))
    # the truth: a reply more than 2 ms late two ticks before (it missed tick onset-1, which read
    # nothing new; the next tick found two replies, took one, and one stood from then on)
    assert standing[onset:].mean() > 0.95 and np.asarray(truth["d_rev"])[onset - 3:onset].max() > 2_000_000
    spike = onset - 3 + int(np.argmax(np.asarray(truth["d_rev"])[onset - 3:onset]))
    led = diagnose(load_measurement(out))
    assert led.named == ["delivery-tail"] and not led.unexplained, led.text()
    assert led.gap_initial > 0.05 and led.gap_final < 0.01, led.text()
    # the finding names that spike and what it did, not just "a handful of spikes"
    (st,) = led.steps
    (standing,) = st.params["rev"]["standing"]
    late = float(np.asarray(truth["d_rev"])[spike] - np.median(np.asarray(truth["d_rev"])))
    assert standing["round"] == spike and abs(standing["late_ns"] - late) < 100_000, standing
    assert abs(standing["T_r_step_ns"] - 5_000_000) < 100_000 and standing["raised_share"] > 0.95, standing
    assert st.params["fwd"]["standing"] == []  # the plant packets' spikes left nothing standing
    assert (f"the reply of round {spike} came" in st.explanation and "plant's 8-slot buffer" in st.explanation
            and f"from round {spike} on T_r is 5 ms (1 sample time) longer" in st.explanation), st.explanation
    assert "--plant-buffer 1` a one-slot plant buffer" in st.remedy, st.remedy


def test_standing_is_a_lasting_step_after_a_spike() -> None:
    """Only a spike after which a tick read nothing new and T_r stays a sample time higher left
    something standing."""
    tr = np.full(400, 5e6)
    tr[100:] += 5e6  # a standing reply from round 100 on
    tr[250] += 3e6  # a single late round: no lasting step
    tr[::37] = np.nan  # unknown rounds are left out
    empty = np.zeros(400, bool)
    empty[[4, 101, 251]] = True  # the tick after each spike found nothing new
    found = standing_steps(tr, np.array([3, 100, 250]), empty, 5_000_000)
    assert [(r, round(step)) for r, step, _ in found] == [(100, 5_000_000)]
    assert found[0][2] == 1.0
    # a step no empty read went with is not the spike's (a stall or a drift slip made it)
    assert standing_steps(tr, np.array([100]), np.zeros(400, bool), 5_000_000) == []


def test_a_stall_s_steps_are_not_credited_to_spikes(tmp_path: Path) -> None:
    """A plant that stalls (and skips the missed ticks) raises T_r in steps with no delivery spike
    to blame; the body's few slow replies beside those steps left nothing standing (the stall
    case of tests/test_diagnose_stall.py, which without the empty-read check credited two)."""
    cfg = true_model(effects=(Stall(prob=0.01, length="uniform:low=3ms,high=12ms", host="plant", policy="skip",
                                    spacing="uniform:low=70us,high=160us"),))
    m = load_measurement(make_capture(tmp_path, cfg, seed=11))
    b = estimate_basics(m)
    props = DeliveryTailC().propose(Context(m=m, basics=b), base_model(m, b))
    assert props, "the body's slowest replies are above the tail threshold"
    assert all(q["standing"] == [] for q in props[0].params.values() if isinstance(q, dict)), props[0].params


def test_a_standing_reply_too_short_to_move_the_gap_is_named_on_its_evidence(tmp_path: Path) -> None:
    """-300 ppm, 5000 rounds, default spikes: the reply of round 4190 was late past a plant tick
    and a reply stood for the next ~600 rounds (the truth's n1), too few for the gap (0.002, under
    the penalty); a model without spikes cannot make that, so it is named on its evidence."""
    rig = tmp_path / "rig.toml"
    rig.write_text((ROOT / "rigs" / "loopback.toml").read_text())
    out = tmp_path / "cap"
    assert main(["simulate", str(rig), "--rounds", "5000", "--drift-ppm", "-300", "--seed", "6",
                 "--out", str(out), "--quiet"]) == 0
    n1 = np.asarray(pd.read_parquet(out / "truth.parquet")["n1"])
    rises = np.flatnonzero(np.diff(n1) > 0) + 1
    led = diagnose(load_measurement(out))
    assert led.named == ["delivery-tail"] and led.steps[0].on_evidence, led.text()
    found = [s["round"] for s in led.steps[0].params["rev"]["standing"]]
    assert found and all(np.any((rises - r >= 1) & (rises - r <= 3)) for r in found), (found, rises[:20])
