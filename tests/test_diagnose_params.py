"""Diagnosis parameters against the hidden truth, within the uncertainty the ledger states.

``test_diagnose_hidden`` checks that each catalog effect is *named* and closes the gap; a
catalog that fitted twice the true delivery-tail probability passed it.  Here each effect
is hidden with known values in a capture pair (``hiltime simulate`` on a model file, as
there), diagnosed, and every fitted parameter is compared with the truth:

* probabilities within ``Z`` binomial standard errors (the ledger's ``*_se`` keys,
  :func:`hiltime.fitting.uncertainty.binomial_se`);
* typical sizes (medians) within ``Z`` order-statistic standard errors (``*_se_ns``);
* capacities, hosts, policies, directions exactly;
* clock drift and step sizes, for which the clock fit states no error, within ``T99``
  standard errors of the mean over replications (seeds), a step's time within half a
  sample time (the clock fit places it in the middle of the packet interval around it).

``Z = 3`` (two-sided 99.7 %); the seeds are fixed, so a pass or a failure repeats.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from hiltime.fitting import diagnose, load_measurement
from hiltime.fitting.diagnose import Ledger
from hiltime.fitting.stalls import find_stalls
from hiltime.fitting.uncertainty import binomial_se, median_se, quantile_se
from hiltime.model import generate_trace
from hiltime.model.effects import (
    BufferDepth,
    DeliveryTail,
    ExecOverrun,
    ReadPolicy,
    Reordering,
    Stall,
    TickJitter,
)
from test_diagnose_hidden import MISMATCH, make_capture, true_model

Z = 3.0
TS = 5_000_000
ROUNDS = 4000


def run(tmp: Path, cfg: Any, seed: int = 11, *, rounds: int = ROUNDS, base: str = "thesis",
        controller_buffer: int = 1) -> Ledger:
    cap = make_capture(tmp, cfg, seed, rounds=rounds, controller_buffer=controller_buffer)
    return diagnose(load_measurement(cap), base=base)


def params(led: Ledger, effect: str) -> dict[str, Any]:
    steps = [s for s in led.steps if s.effect == effect]
    assert len(steps) == 1, led.text()
    return steps[0].params


def within(fitted: float, truth: float, se: float | None, what: str, z: float = Z) -> None:
    assert se is not None and se > 0, f"{what}: the ledger states no uncertainty"
    assert abs(fitted - truth) <= z * se, f"{what}: fitted {fitted:.6g}, truth {truth:.6g}, SE {se:.3g}"


# ----------------------------------------------------------------- the standard errors themselves
def test_standard_errors_match_their_formulas() -> None:
    assert binomial_se(20, 1000) == pytest.approx(np.sqrt(0.02 * 0.98 / 1000))
    assert binomial_se(0, 500) == pytest.approx(3 / 500)  # rule of three, not a confident zero
    assert binomial_se(0, 0) is None and median_se([1.0]) is None
    u = np.random.default_rng(0).uniform(0.0, 1.0, (50, 4000))
    # the median of k uniforms has SE 1 / (2 sqrt(k)); the q quantile sqrt(q (1 - q) / k)
    assert np.mean([median_se(x) for x in u]) == pytest.approx(0.5 / np.sqrt(4000), rel=0.05)
    assert np.mean([quantile_se(x, 0.99) for x in u]) == pytest.approx(np.sqrt(0.99 * 0.01 / 4000), rel=0.1)


@pytest.mark.parametrize("q", [0.5, 0.99])
def test_standard_errors_cover_the_truth_at_their_stated_rate(q: float) -> None:
    """Over many simulated samples, the estimate is within 2 SE of the truth about 95 % of the time."""
    rng = np.random.default_rng(1)
    p, n = 0.02, 4000
    k = rng.binomial(n, p, 2000)
    se = np.array([binomial_se(int(x), n) for x in k])
    assert 0.93 <= float(np.mean(np.abs(k / n - p) <= 2 * se)) <= 0.97
    u = rng.uniform(0.0, 1.0, (1000, 1000))
    qs = np.array([quantile_se(x, q) for x in u])
    assert 0.92 <= float(np.mean(np.abs(np.quantile(u, q, axis=1) - q) <= 2 * qs)) <= 0.98


# ----------------------------------------------------------------- probabilities and sizes
def test_delivery_tail_probability_and_size(tmp_path: Path) -> None:
    # different in each direction: a swap of the directions fails too
    truth = {"fwd": (0.02, 1_000_000, 3_000_000), "rev": (0.035, 600_000, 1_400_000)}
    led = run(tmp_path, true_model(effects=tuple(
        DeliveryTail(prob=prob, extra=f"uniform:low={low}ns,high={high}ns", direction=d)
        for d, (prob, low, high) in truth.items())))
    p = params(led, "delivery-tail")
    for direction, (prob, low, high) in truth.items():
        q = p[direction]
        within(q["prob"], prob, q["prob_se"], f"{direction} prob")
        within(q["extra_median_ns"], (low + high) / 2, q["extra_median_se_ns"], f"{direction} extra median")
        # the largest spike: the extra's upper end, give or take the gap between k uniforms
        # and the body's own spread (gamma, 50 us above its 150 us minimum: < 300 us)
        assert high - 5 * (high - low) / q["spikes"] <= q["extra_max_ns"] <= high + 300_000, q


def test_delivery_tail_in_one_direction_only(tmp_path: Path) -> None:
    prob = 0.015
    cfg = true_model(effects=(DeliveryTail(prob=prob, extra="uniform:low=1ms,high=2ms", direction="rev"),))
    p = params(run(tmp_path, cfg, seed=12), "delivery-tail")
    within(p["rev"]["prob"], prob, p["rev"]["prob_se"], "rev prob")
    within(p["rev"]["extra_median_ns"], 1_500_000, p["rev"]["extra_median_se_ns"], "rev extra median")
    if "fwd" in p:  # a few body-tail delays may pass the threshold: the truth there is 0
        within(p["fwd"]["prob"], 0.0, p["fwd"]["prob_se"], "fwd prob")


def test_wire_loss_probabilities(tmp_path: Path) -> None:
    fwd, rev = 0.015, 0.04  # different: a swap of the directions fails too
    p = params(run(tmp_path, true_model().replace(loss_fwd=fwd, loss_rev=rev)), "wire-loss")
    within(p["fwd"], fwd, p["fwd_se"], "fwd loss")
    within(p["rev"], rev, p["rev_se"], "rev loss")


def test_exec_overrun_probability_and_size(tmp_path: Path) -> None:
    prob, low, high = 0.03, 500_000, 2_000_000
    p = params(run(tmp_path, true_model(effects=(ExecOverrun(prob=prob, extra=f"uniform:low={low}ns,high={high}ns"),))),
               "exec-overrun")
    within(p["prob"], prob, p["prob_se"], "overrun prob")
    within(p["extra_median_ns"], (low + high) / 2, p["extra_median_se_ns"], "overrun extra median")


def test_controller_tick_jitter_size(tmp_path: Path) -> None:
    """Uniform 0-600 us.  The grid is placed at the jitter's 1st percentile (its constant part
    is the controller's phase, which no capture can tell from it), so the truth the
    residuals estimate is the jitter's quantile minus its 1st percentile."""
    high = 600_000
    p = params(run(tmp_path, true_model(effects=(TickJitter(jitter=f"uniform:low=0,high={high}ns"),)), rounds=3000),
               "tick-jitter")
    assert p["host"] == "controller"
    within(p["median_ns"], 0.50 * high - 0.01 * high, p["median_se_ns"], "jitter median")
    within(p["p99_ns"], 0.99 * high - 0.01 * high, p["p99_se_ns"], "jitter p99")


def test_plant_tick_jitter_count_and_size(tmp_path: Path) -> None:
    """2 % of the plant's ticks 1.5 ms late (the rest on time)."""
    cfg = true_model(effects=(TickJitter(jitter="empirical:" + ",".join(["0us"] * 49 + ["1500us"]), host="plant"),))
    p = params(run(tmp_path, cfg), "tick-jitter")
    assert p["host"] == "plant"
    within(p["late_ticks"], 0.02 * ROUNDS, p["late_ticks_se"], "late plant ticks")
    # the latest: 1.5 ms, give or take the plant's execution time (normal, 5 us std) twice
    assert abs(p["max_ns"] - 1_500_000) <= 2 * 6 * 5_000, p


@pytest.mark.parametrize(("host", "policy"), [("plant", "skip"), ("controller", "catch-up"), ("plant", "catch-up"),
                                              ("controller", "skip")])
def test_stall_host_policy_count_and_length(tmp_path: Path, host: str, policy: str) -> None:
    prob, low, high = 0.002, 8_000_000, 20_000_000
    cfg = true_model(effects=(Stall(prob=prob, length=f"uniform:low={low}ns,high={high}ns", host=host, policy=policy,
                                    spacing="uniform:low=70us,high=160us"),))
    p = params(run(tmp_path, cfg, rounds=5000), "stall")
    assert (p["host"], p["policy"]) == (host, policy), p
    # a Poisson count of ~prob * ticks stalls (ticks inside a stall cannot start another: a
    # few % fewer, well inside the SE)
    within(p["stalls"], prob * 5000, p["stalls_se"], "stall count")
    within(p["length_median_ns"], (low + high) / 2, p["length_median_se_ns"], "stall length median")
    assert p["length_max_ns"] <= high + 1_000_000, p  # + the late tick's own jitter
    if policy == "catch-up":
        assert 70_000 <= p["catch_up_spacing_median_ns"] <= 160_000, p
    else:
        assert p["catch_up_spacing_median_ns"] is None


def test_stall_policy_when_two_skip_stalls_come_close(tmp_path: Path) -> None:
    """Skip-policy plant stalls at 0.5 % per tick: with seed 11 two of 22 fall 2 ticks apart
    (rounds 1078 and 1080); the policy is still skip (it was read as catch-up)."""
    cfg = true_model(effects=(Stall(prob=0.005, length="uniform:low=8ms,high=20ms", host="plant", policy="skip",
                                    spacing="uniform:low=70us,high=160us"),))
    p = params(run(tmp_path, cfg), "stall")
    assert (p["host"], p["policy"]) == ("plant", "skip"), p


def test_stall_policy_over_seeds() -> None:
    """The policy read back from the true tick times of 15 runs per host and policy (0.5 % of
    4000 ticks stall 8-20 ms: some stalls come a few ticks apart, some at the run's end)."""
    wrong = []
    for host in ("plant", "controller"):
        for policy in ("skip", "catch-up"):
            cfg = true_model(effects=(Stall(prob=0.005, length="uniform:low=8ms,high=20ms", host=host,
                                            policy=policy, spacing="uniform:low=70us,high=160us"),))
            for seed in range(1, 16):
                tr = generate_trace(cfg, 4000, seed=seed)
                ticks = tr.plant_send_ns if host == "plant" else tr.ctrl_tick_ns
                if find_stalls(np.arange(ticks.size), ticks, TS).policy != policy:
                    wrong.append((host, policy, seed))
    # left: controller seed 4, stalls at ticks 1764 and 1766 whose ticks run into each other
    # (read as a 2.7 ms stall and a catch-up)
    assert wrong == [("controller", "skip", 4)]


def test_a_stall_at_the_end_of_the_run_has_no_policy() -> None:
    """Nothing after the last stall tells catch-up from skip: the policy is not guessed."""
    k = np.arange(200)
    t = k * TS + 60_000
    t[-1] += 12_000_000
    st = find_stalls(k, t, TS)
    assert st.policy == "either" and st.events == [(199, 12_000_000)] and st.missed == 0


# ----------------------------------------------------------------- exact parameters
def test_buffer_capacity_is_the_true_one(tmp_path: Path) -> None:
    p = params(run(tmp_path, true_model(plant_period=MISMATCH, effects=(BufferDepth(controller=3),)), rounds=3000),
               "buffer-depth")
    assert (p["controller"], p["plant"], p["declared_controller"]) == (3, 64, 1), p


def test_read_policy_host_and_policy(tmp_path: Path) -> None:
    cfg = true_model(plant_period=MISMATCH, controller_buffer=4, effects=(ReadPolicy(policy="newest"),))
    p = params(run(tmp_path, cfg, rounds=3000, controller_buffer=4), "read-policy")
    assert p == {"host": "controller", "policy": "newest"}


def test_reordering_direction(tmp_path: Path) -> None:
    cfg = true_model(effects=(DeliveryTail(prob=0.01, extra="uniform:low=5.5ms,high=9ms", direction="fwd"),
                              Reordering(direction="fwd")))
    led = run(tmp_path, cfg, rounds=3000)
    p = params(led, "reordering")
    assert (p["direction"], p["rev_reordered"]) == ("fwd", 0), p
    # every fwd spike longer than a sample time lets the next packet overtake it
    tail = params(led, "delivery-tail")["fwd"]
    assert p["fwd_reordered"] == tail["spikes"], (p, tail)


# ----------------------------------------------------------------- clock: over replications
#: two-sided 99 % Student t for 2 degrees of freedom (3 replications)
T99 = 9.925
CLOCK_SEEDS = (41, 42, 43)


@pytest.mark.slow
def test_clock_drift_and_step_over_replications(tmp_path: Path) -> None:
    drift, at, size = 60.0, 6_000_000_000, 2_000_000
    got: list[tuple[float, float, int]] = []
    for seed in CLOCK_SEEDS:
        led = run(tmp_path / str(seed), true_model(drift=drift, steps=((at, size),)), seed, rounds=2000,
                  base="no-drift")
        assert led.named == ["clock-drift", "clock-step"], led.text()
        (st,) = params(led, "clock-step")["steps"]
        got.append((params(led, "clock-drift")["drift_ppm"], st["time_s"], st["size_ns"]))
        assert abs(st["time_s"] * 1e9 - at) <= TS / 2, st
    d, _, s = (np.array(c, dtype=np.float64) for c in zip(*got, strict=True))
    # the mean's standard error (sizes are integers: at least a nanosecond's spread)
    n = len(got)
    within(float(d.mean()), drift, max(float(d.std(ddof=1)), 1e-3) / np.sqrt(n), "drift", z=T99)
    within(float(s.mean()), size, max(float(s.std(ddof=1)), 1.0) / np.sqrt(n), "step size", z=T99)


@pytest.mark.slow
def test_drift_change_over_replications(tmp_path: Path) -> None:
    first, at, then = 30.0, 6_000_000_000, 80.0
    got = []
    for seed in CLOCK_SEEDS:  # 15 s: the change at 6 s, 9 s after it
        led = run(tmp_path / str(seed), true_model(drift=first, drift_changes=((at, then),)), seed, rounds=3000)
        p = params(led, "drift-change")
        (ch,) = p["changes"]
        got.append((p["initial_ppm"], ch["time_s"] * 1e9, ch["drift_ppm"]))
    a, t, b = (np.array(c) for c in zip(*got, strict=True))
    n = len(got)
    within(float(a.mean()), first, float(a.std(ddof=1)) / np.sqrt(n), "initial drift", z=T99)
    within(float(b.mean()), then, float(b.std(ddof=1)) / np.sqrt(n), "drift after the change", z=T99)
    within(float(t.mean()), at, float(t.std(ddof=1)) / np.sqrt(n), "time of the change", z=T99)


# ----------------------------------------------------------------- the other side of each effect
def test_plant_buffer_capacity_is_the_true_one(tmp_path: Path) -> None:
    """The plant slower than the controller: replies pile up in the plant's buffer, which
    really holds 2 (64 declared)."""
    cfg = true_model(plant_period=5_100_000, effects=(BufferDepth(plant=2),))
    p = params(run(tmp_path, cfg, rounds=3000), "buffer-depth")
    assert (p["plant"], p["controller"], p["declared_plant"]) == (2, 1, 64), p


def test_reordering_of_the_replies(tmp_path: Path) -> None:
    """Replies overtaking each other: the count is the truth's, reply by reply (a reply that
    arrives before an earlier one; a spike whose next reply is also late overtakes nothing)."""
    cfg = true_model(effects=(DeliveryTail(prob=0.01, extra="uniform:low=5.5ms,high=9ms", direction="rev"),
                              Reordering(direction="rev")))
    cap = make_capture(tmp_path, cfg, 11, rounds=3000)
    p = params(diagnose(load_measurement(cap), base="thesis"), "reordering")
    ticks = pd.read_parquet(cap / "truth_ticks.parquet")
    arrival = ticks[~ticks.rev_lost].sort_values("seq").arrival_true.to_numpy()
    overtaking = int((arrival[1:] < np.maximum.accumulate(arrival)[:-1]).sum())
    assert (p["direction"], p["fwd_reordered"], p["rev_reordered"]) == ("rev", 0, overtaking) and overtaking > 20, p


def test_stalls_on_both_hosts(tmp_path: Path) -> None:
    """Plant stalls that skip and controller stalls that catch up, different rates: each host's
    count and length are its own."""
    truth = {"plant": (0.002, "skip", 8_000_000, 14_000_000), "controller": (0.004, "catch-up", 12_000_000, 20_000_000)}
    cfg = true_model(effects=tuple(
        Stall(prob=prob, length=f"uniform:low={low}ns,high={high}ns", host=host, policy=policy,
              spacing="uniform:low=70us,high=160us") for host, (prob, policy, low, high) in truth.items()))
    p = params(run(tmp_path, cfg, rounds=5000), "stall")
    assert p["host"] == "both", p
    for host, (prob, policy, low, high) in truth.items():
        q = p[host]
        assert (q["host"], q["policy"]) == (host, policy), q
        within(q["stalls"], prob * 5000, q["stalls_se"], f"{host} stall count")
        within(q["length_median_ns"], (low + high) / 2, q["length_median_se_ns"], f"{host} stall length median")


def test_read_policy_at_the_plant(tmp_path: Path) -> None:
    """The plant slower than the controller, its 4-packet buffer read newest-first."""
    cfg = true_model(plant_period=5_100_000, plant_buffer=4, effects=(ReadPolicy(policy="newest", host="plant"),))
    cap = make_capture(tmp_path, cfg, 11, rounds=3000, plant_buffer=4)
    p = params(diagnose(load_measurement(cap), base="thesis"), "read-policy")
    assert p == {"host": "plant", "policy": "newest"}
