"""The diagnosis ledger as the user reads it (JSON and text), on a ledger built by hand.

Each expected line is written out from the ledger's values: a gap printed from the wrong
field, a term list cut at the wrong length or in the wrong order, a lost host or capacity in
a rejected proposal shows as a different string.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from hiltime.fitting.diagnose import Ledger, LedgerStep
from hiltime.model import ModelConfig

TERMS = {"T_d.p99": 0.31234, "dt_B.mean": 0.05, "counts.drops": 0.9, "T_r.p50": 0.0, "D_q1.max": 0.12,
         "loss": 0.2}


def _step(**kw: object) -> LedgerStep:
    base: dict[str, object] = dict(
        effect="delivery-tail", params={"fwd": {"prob": 0.002, "extra_median_ns": 2.3e6}},
        evidence="12 deliveries over 2 ms", gap_before=0.4123456, gap_after=0.0812344,
        terms_before=TERMS, terms_after={"loss": 0.01, "T_d.p99": 0.0},
    )
    base.update(kw)
    return LedgerStep(**base)  # type: ignore[arg-type]


def _ledger(steps: list[LedgerStep], **kw: object) -> Ledger:
    base: dict[str, object] = dict(base="thesis", steps=steps, gap_initial=0.4123456, gap_final=0.0812344,
                                   unexplained=False, where={}, config=ModelConfig(5_000_000, 5_000_000),
                                   terms_initial=TERMS, terms_final={"loss": 0.01})
    base.update(kw)
    return Ledger(**base)  # type: ignore[arg-type]


def test_step_json_rounds_gaps_and_keeps_the_worst_four_positive_terms() -> None:
    s = _step(tried=[{"effect": "wire-loss"}], refit=[{"effect": "buffer-depth"}], on_evidence=True,
              explanation="e", remedy="r", rejected=[{"effect": "stall", "gap": 0.5}])
    assert s.to_dict() == {
        "effect": "delivery-tail",
        "params": {"fwd": {"prob": 0.002, "extra_median_ns": 2.3e6}},
        "explanation": "e",
        "remedy": "r",
        "evidence": "12 deliveries over 2 ms",
        "gap_before": 0.412346,
        "gap_after": 0.081234,
        "worst_terms_before": {"counts.drops": 0.9, "T_d.p99": 0.3123, "loss": 0.2, "D_q1.max": 0.12},
        "worst_terms_after": {"loss": 0.01},  # a zero term is no difference
        "tried": [{"effect": "wire-loss"}],
        "refit": [{"effect": "buffer-depth"}],
        "named_on_evidence": True,
        "rejected": [{"effect": "stall", "gap": 0.5}],
    }
    assert list(s.to_dict()["worst_terms_before"]) == ["counts.drops", "T_d.p99", "loss", "D_q1.max"]


def test_ledger_json_and_table() -> None:
    led = _ledger([_step(), _step(effect="wire-loss", params={"direction": "fwd", "prob": 0.01},
                                 gap_before=0.0812344, gap_after=0.02)],
                  rejected=[{"effect": "stall", "gap": 0.07}], warnings=["w1"])
    d = led.to_dict()
    assert d["base"] == "thesis" and d["gap_initial"] == 0.412346 and d["gap_final"] == 0.081234
    assert d["unexplained"] is False and d["where"] == {}
    assert d["terms_initial"] == {"counts.drops": 0.9, "T_d.p99": 0.3123, "loss": 0.2, "D_q1.max": 0.12,
                                  "dt_B.mean": 0.05}  # up to eight: every positive one
    assert d["terms_final"] == {"loss": 0.01}
    assert d["model"] == ModelConfig(5_000_000, 5_000_000).to_dict()
    assert d["rejected"] == [{"effect": "stall", "gap": 0.07}] and d["warnings"] == ["w1"]
    assert [s["effect"] for s in d["steps"]] == ["delivery-tail", "wire-loss"] == led.named
    t = led.to_pandas()
    assert list(t.columns) == ["effect", "gap_before", "gap_after", "evidence", "params"]
    assert t["effect"].tolist() == ["delivery-tail", "wire-loss"]
    assert t["gap_before"].tolist() == [0.4123456, 0.0812344] and t["gap_after"].tolist() == [0.0812344, 0.02]
    assert json.loads(t["params"][1]) == {"direction": "fwd", "prob": 0.01}


def test_ledger_text_line_by_line() -> None:
    steps = [
        _step(explanation="late deliveries", remedy="look at the switch", on_evidence=True,
              refit=[{"effect": "buffer-depth", "from": {"controller": 1}, "to": {"controller": 2}}],
              rejected=[{"effect": "buffer-depth", "params": {"controller": 3, "plant": 64}, "gap": 0.5},
                        {"effect": "stall", "params": {"host": "plant"}, "gap": 0.61},
                        {"effect": "wire-loss", "params": {"direction": "rev", "controller": 1}, "gap": 0.7},
                        {"effect": "tick-jitter", "params": {}, "gap": 0.8},
                        {"effect": "reordering", "gap": 0.9}]),
    ]
    led = _ledger(steps, rejected=[{"effect": f"e{i}", "gap": i / 10} for i in range(7)])
    assert led.text().splitlines() == [
        "base model: thesis; gap 0.412",
        "  largest differences: counts.drops 0.90, T_d.p99 0.31, loss 0.20, D_q1.max 0.12",
        "step 1: delivery-tail  gap 0.412 -> 0.081  (named on its evidence: too few events to move the gap)",
        "  finding: late deliveries",
        "  remedy: look at the switch",
        "  evidence: 12 deliveries over 2 ms",
        "  params: fwd: (prob=0.002, extra_median=2.3 ms)",
        "  refit buffer-depth: controller=1 -> controller=2",
        "  rejected: buffer-depth [controller 3, plant 64] (gap 0.500); stall [plant] (gap 0.610); "
        "wire-loss [rev] (gap 0.700); tick-jitter (gap 0.800)",
        "tried last and rejected (not lowering the gap by the penalty): e0 (gap 0.000); e1 (gap 0.100); "
        "e2 (gap 0.200); e3 (gap 0.300); e4 (gap 0.400)",
        "final gap 0.081",
    ]


def test_ledger_text_of_nothing_missing_and_of_an_unknown_effect() -> None:
    quiet = _ledger([], terms_initial={}, gap_final=0.01)
    assert quiet.text().splitlines() == [
        "base model: thesis; gap 0.412",
        "nothing is missing: the base model explains the captures (no effect named)",
        "final gap 0.010",
    ]
    where = {"sentence": "the delivery times differ most", "terms": {"T_d.p99": 0.25, "loss": 0.125},
             "series": {"T_d": [{"rounds": [100, 250], "difference_ns": 1_234_567}]}}
    odd = _ledger([], terms_initial={}, unexplained=True, where=where, gap_final=0.3)
    assert odd.text().splitlines() == [
        "base model: thesis; gap 0.412",
        "an unknown effect remains: gap 0.300 and no catalog effect explains it",
        "  the delivery times differ most",
        "  T_d.p99: 0.250",
        "  loss: 0.125",
        "  T_d: rounds 100-250 differ by 1235 us",
    ]
    assert _ledger([], terms_initial={}, unexplained=True, where={}, gap_final=0.3).text().splitlines()[1:] == [
        "an unknown effect remains: gap 0.300 and no catalog effect explains it"]


def test_a_step_named_by_the_gap_has_no_evidence_note() -> None:
    assert _ledger([_step()]).text().splitlines()[2] == "step 1: delivery-tail  gap 0.412 -> 0.081"


def test_json_keeps_eight_terms_of_many_and_writes_what_to_dict_says(tmp_path: Path) -> None:
    many = {f"t{i}": 0.01 * (i + 1) for i in range(12)}
    d = _ledger([], terms_initial=many, terms_final=many).to_dict()
    eight = [f"t{i}" for i in range(11, 3, -1)]
    assert list(d["terms_initial"]) == eight and list(d["terms_final"]) == eight
    led = _ledger([_step()], terms_initial=many)
    out = led.write_json(tmp_path / "ledger.json")
    text = out.read_text()
    assert text.endswith("}\n") and text.startswith('{\n  "base": "thesis",')
    assert json.loads(text) == json.loads(json.dumps(led.to_dict(), default=str))


def test_filtered_is_the_moving_mean_of_the_named_series() -> None:
    observed = SimpleNamespace(values={"T_d": np.array([0, 0, 0, 9, 9, 9.0]), "D_q1": np.zeros(6)})
    simulated = SimpleNamespace(values={"T_d": np.full(6, 1.0), "D_q1": np.full(6, 5.0)})
    led = _ledger([], observed=observed, simulated=simulated)
    f = led.filtered("T_d", window=3)
    assert list(f) == ["measured", "final model"]
    # a centred 3-round mean, the edges extended by their own value
    np.testing.assert_allclose(f["measured"], [0, 0, 3, 6, 9, 9])
    np.testing.assert_allclose(f["final model"], np.ones(6))
    np.testing.assert_allclose(led.filtered("D_q1")["final model"], np.full(6, 5.0))  # 200 rounds: constant
    assert _ledger([], observed=observed).filtered("T_d") == {}
    assert _ledger([], simulated=simulated).filtered("T_d") == {}


def test_filtered_is_a_200_round_mean_by_default() -> None:
    """A step from 0 to 1 ns at round 200, through the default centred 200-round mean (rounds
    i - 100 .. i + 99): (i - 100) / 200 between rounds 100 and 300, the step's middle at round 200."""
    step = (np.arange(400) >= 200).astype(np.float64)
    led = _ledger([], observed=SimpleNamespace(values={"T_d": step}),
                  simulated=SimpleNamespace(values={"T_d": step}))
    want = np.clip((np.arange(400) - 100) / 200, 0.0, 1.0)
    np.testing.assert_allclose(led.filtered("T_d")["measured"], want, atol=1e-12)
