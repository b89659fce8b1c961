"""Property tests: the numba engine and the SimPy oracle agree; eq. 3.4 holds; packets are conserved.

Random configurations (periods, buffers 1..8, drift -500..500 ppm, steps, drift
changes, delivery times up to beyond a sample time, losses, exec times, effects),
small N so that the oracle stays fast.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hiltime.model import (
    ClockModel,
    Distribution,
    ModelConfig,
    Trace,
    generate_trace,
    run_engine,
    run_oracle,
)
from hiltime.model.effects import (
    DeliveryTail,
    ExecOverrun,
    ReadPolicy,
    Reordering,
    Stall,
    TickJitter,
)
from hiltime.model.result import CTRL_COLUMNS, ROUND_COLUMNS

MS = 1_000_000


@st.composite
def distributions(draw: st.DrawFn, scale: int) -> Distribution:
    kind = draw(st.sampled_from(["constant", "uniform", "gamma", "normal", "empirical"]))
    if kind == "constant":
        return Distribution.constant(draw(st.integers(0, 2 * scale)))
    if kind == "uniform":
        lo = draw(st.integers(0, scale))
        return Distribution("uniform", (("low", lo), ("high", lo + draw(st.integers(0, 2 * scale)))))
    if kind == "gamma":
        lo = draw(st.integers(0, scale))
        mean = lo + draw(st.integers(1, 2 * scale))
        return Distribution("gamma", (("min", lo), ("mean", mean), ("shape", draw(st.floats(0.3, 5.0)))))
    if kind == "normal":
        return Distribution("normal", (("mean", draw(st.integers(0, 2 * scale))), ("std", draw(st.integers(0, scale)))))
    vals = draw(st.lists(st.integers(0, 3 * scale), min_size=1, max_size=6))
    return Distribution.empirical(vals)


@st.composite
def configs(draw: st.DrawFn, fifo: bool = True) -> tuple[ModelConfig, int, int]:
    tp = draw(st.integers(1, 10)) * MS // 2
    tc = draw(st.sampled_from([tp, tp, tp * 4 // 5, tp * 5 // 4, draw(st.integers(MS // 2, 5 * MS))]))
    n = draw(st.integers(5, 400))
    span = n * tp
    steps = tuple(
        (draw(st.integers(0, span)), draw(st.integers(-3 * tp, 3 * tp)))
        for _ in range(draw(st.integers(0, 2)))
    )
    changes = tuple(
        (draw(st.integers(1, span)), draw(st.floats(-500, 500)))
        for _ in range(draw(st.integers(0, 2)))
    )
    clock = ClockModel(
        offset_ns=draw(st.integers(-10**12, 10**12)),
        drift_ppm=draw(st.floats(-500, 500)),
        steps=steps,
        drift_changes=tuple(dict(changes).items()),
    )
    scale = draw(st.sampled_from([10_000, 200_000, tp // 2, tp]))  # some delivery > T_s
    effects: list = []
    if draw(st.booleans()):
        effects.append(DeliveryTail(prob=draw(st.floats(0, 0.2)), extra=draw(distributions(tp)),
                                    direction=draw(st.sampled_from(["fwd", "rev", "both"])),
                                    # spikes where they were measured, random ones after span
                                    events=tuple((draw(st.integers(0, n)), draw(st.integers(0, 3 * tp)))
                                                 for _ in range(draw(st.integers(0, 3)))),
                                    span=draw(st.integers(0, n))))
    if draw(st.booleans()):
        effects.append(ExecOverrun(prob=draw(st.floats(0, 0.2)), extra=draw(distributions(tp)),
                                   host=draw(st.sampled_from(["plant", "controller", "both"]))))
    if draw(st.booleans()):
        effects.append(TickJitter(jitter=draw(distributions(tp // 10)),
                                  host=draw(st.sampled_from(["plant", "controller", "both"]))))
    if draw(st.booleans()):  # process stalls, random and/or at given ticks, either policy
        events = tuple((draw(st.integers(0, n)), draw(st.integers(0, 6 * tp))) for _ in range(draw(st.integers(0, 3))))
        effects.append(Stall(prob=draw(st.sampled_from([0.0, 0.01, 0.1])), length=draw(distributions(2 * tp)),
                             host=draw(st.sampled_from(["plant", "controller", "both"])),
                             policy=draw(st.sampled_from(["catch-up", "skip"])),
                             spacing=draw(distributions(tp // 20)), events=events))
    if not fifo:
        if draw(st.booleans()):
            effects.append(Reordering(direction=draw(st.sampled_from(["fwd", "rev", "both"]))))
        if draw(st.booleans()):
            effects.append(ReadPolicy("newest", host=draw(st.sampled_from(["plant", "controller", "both"]))))
    cfg = ModelConfig(
        plant_period_ns=tp,
        controller_period_ns=tc,
        plant_buffer=draw(st.integers(1, 8)),
        controller_buffer=draw(st.integers(1, 8)),
        clock=clock,
        controller_phase_ns=draw(st.integers(-2 * tc, 2 * tc)),
        delivery_fwd=draw(distributions(scale)),
        delivery_rev=draw(distributions(scale)),
        loss_fwd=draw(st.sampled_from([0.0, 0.0, 0.05, 0.3])),
        loss_rev=draw(st.sampled_from([0.0, 0.0, 0.05, 0.3])),
        exec_plant=draw(distributions(tp // 4)),
        exec_controller=draw(distributions(tp // 4)),
        effects=tuple(effects),
    )
    return cfg, n, draw(st.integers(0, 2**32 - 1))


def assert_same(a: dict, b: dict, columns: tuple[str, ...], what: str) -> None:
    for c in columns:
        x, y = np.asarray(a[c]), np.asarray(b[c])
        assert x.dtype == y.dtype, f"{what}.{c}: dtype {x.dtype} != {y.dtype}"
        if not np.array_equal(x, y):
            i = int(np.flatnonzero(x != y)[0])
            raise AssertionError(f"{what}.{c} differs first at {i}: engine {x[i]} oracle {y[i]}")


def eq34_violations(rounds: dict) -> np.ndarray:
    app = rounds["applied"]
    lhs = rounds["apply_tick"] - rounds["round"]
    rhs = 1 + rounds["n1"] + rounds["n2"] + rounds["n_f"] + rounds["n_e"] - rounds["n_d"]
    return np.flatnonzero(app & (lhs != rhs))


SETTINGS = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(configs(fifo=True))
def test_engine_equals_oracle_and_eq34_fifo(case: tuple[ModelConfig, int, int]) -> None:
    cfg, n, seed = case
    tr = generate_trace(cfg, n, seed)
    eng = run_engine(tr, cfg)
    orc = run_oracle(tr, cfg)
    assert_same(eng.rounds, orc.rounds, ROUND_COLUMNS, "rounds")
    assert_same(eng.controller_ticks, orc.controller_ticks, CTRL_COLUMNS, "controller_ticks")
    bad = eq34_violations(eng.rounds)
    assert len(bad) == 0, f"eq. 3.4 fails for rounds {bad[:5].tolist()}"
    check_conservation(eng)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configs(fifo=False))
def test_engine_equals_oracle_with_reordering_and_newest(case: tuple[ModelConfig, int, int]) -> None:
    cfg, n, seed = case
    tr = generate_trace(cfg, n, seed)
    eng = run_engine(tr, cfg)
    orc = run_oracle(tr, cfg)
    assert_same(eng.rounds, orc.rounds, ROUND_COLUMNS, "rounds")
    assert_same(eng.controller_ticks, orc.controller_ticks, CTRL_COLUMNS, "controller_ticks")
    check_conservation(eng)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configs(fifo=True), st.floats(0.0, 1.0))
def test_engine_equals_oracle_when_the_controller_stops_early(case: tuple[ModelConfig, int, int], frac: float) -> None:
    # Replayed captures need not cover each other: cut the controller's ticks short.
    cfg, n, seed = case
    tr = generate_trace(cfg, n, seed)
    m = int(frac * tr.n_ctrl)
    cut = Trace(tr.plant_tick_ns, tr.plant_exec_ns, tr.fwd_arrival_ns, tr.fwd_lost, tr.ctrl_tick_ns[:m],
                tr.ctrl_exec_ns[:m], tr.rev_delay_ns[:m], tr.rev_lost[:m], tr.clock)
    eng, orc = run_engine(cut, cfg), run_oracle(cut, cfg)
    assert_same(eng.rounds, orc.rounds, ROUND_COLUMNS, "rounds")
    assert_same(eng.controller_ticks, orc.controller_ticks, CTRL_COLUMNS, "controller_ticks")
    assert len(eq34_violations(eng.rounds)) == 0
    check_conservation(eng)


def check_conservation(res) -> None:  # type: ignore[no-untyped-def]
    """Every plant packet is exactly one of applied / fwd_lost / ctrl_dropped /
    reply lost-or-dropped / still in flight or queued at the end — checked from the
    tables, not from the engine's own bookkeeping."""
    r, c, tr = res.rounds, res.controller_ticks, res.trace
    p = res.params
    n, nc = res.n_rounds, len(c["seq"])
    last_plant = tr.plant_tick_ns[-1]
    last_ctrl = tr.ctrl_tick_ns[-1] if nc else np.iinfo(np.int64).min
    popped = r["ctrl_tick"] >= 0
    # mutually exclusive primary fates
    prim = r["applied"].astype(int) + r["fwd_lost"] + r["ctrl_dropped"] + (popped & ~r["applied"])
    unpopped_alive = ~r["fwd_lost"] & ~r["ctrl_dropped"] & ~popped
    assert np.all(prim + unpopped_alive == 1)
    assert np.all(r["ctrl_tick"][r["applied"]] >= 0)
    # the two tables agree on who popped what
    pr = c["popped_round"]
    assert np.array_equal(np.sort(pr[pr >= 0]), np.flatnonzero(popped))
    assert np.all(r["ctrl_tick"][pr[pr >= 0]] == np.flatnonzero(pr >= 0))
    # unpopped, arrived, not dropped: arrives after the controller's last tick, or
    # is one of the few packets left in the controller's buffer
    left = unpopped_alive & (tr.fwd_arrival_ns <= last_ctrl)
    assert left.sum() <= p.controller_buffer
    # popped but not applied: the replies carrying it all vanished, or some are
    # still on the way / queued at the end
    next_pop = np.full(nc + 1, nc, dtype=np.int64)
    for j in range(nc - 1, -1, -1):
        next_pop[j] = j if pr[j] >= 0 else next_pop[j + 1]
    pending_replies = ~c["rev_lost"] & ~c["plant_dropped"] & (c["applied_tick"] < 0)
    queued_at_end = pending_replies & (c["arrival_true"] <= last_plant)
    assert queued_at_end.sum() <= p.plant_buffer
    for k in np.flatnonzero(popped & ~r["applied"]):
        j = r["ctrl_tick"][k]
        chain = np.arange(j, next_pop[j + 1])
        assert np.all(c["round_used"][chain] == k)
        assert np.all(c["applied_tick"][chain] < 0)
        vanished = c["rev_lost"][chain] | c["plant_dropped"][chain]
        if not vanished.all():
            assert pending_replies[chain[~vanished]].all()
    fates = res.fates()
    counts = {f: int((fates == f).sum()) for f in ("applied", "fwd_lost", "ctrl_dropped", "reply_lost", "pending")}
    assert sum(counts.values()) == n
    assert counts["applied"] == int(r["applied"].sum())


@pytest.mark.parametrize("seed", [1, 2])
def test_oracle_agrees_on_a_long_thesis_like_run(seed: int) -> None:
    # Enough rounds for drift to walk the controller through a whole period.
    cfg = ModelConfig(5 * MS, 5 * MS, plant_buffer=8, controller_buffer=1,
                      clock=ClockModel(drift_ppm=-400.0, offset_ns=12345),
                      delivery_fwd="gamma:min=150us,mean=200us,shape=2",
                      delivery_rev="gamma:min=150us,mean=200us,shape=2",
                      effects=(DeliveryTail(prob=0.01, extra="uniform:low=1ms,high=3ms"),))
    tr = generate_trace(cfg, 3000, seed)
    eng, orc = run_engine(tr, cfg), run_oracle(tr, cfg)
    assert_same(eng.rounds, orc.rounds, ROUND_COLUMNS, "rounds")
    assert_same(eng.controller_ticks, orc.controller_ticks, CTRL_COLUMNS, "controller_ticks")
    assert len(eq34_violations(eng.rounds)) == 0
    assert eng.rounds["ctrl_dropped"].sum() > 0 and eng.controller_ticks["empty"].sum() > 0


def test_a_lost_packets_late_arrival_does_not_hold_back_the_next() -> None:
    """Found by the reordering property (busy-core run 3 on 315baca): round 0 is lost and a spike
    gave it an arrival after round 1's.  Round 1 arrives at 0.500001 ms and must be read at the
    controller's 1 ms tick; the engine's in-order path waited for the lost packet's time and read
    it at 1.5 ms (the oracle: 1 ms)."""
    zero = Distribution(kind="constant", params=(("value", 0.0),), values=())
    cfg = ModelConfig(plant_period_ns=500_000, controller_period_ns=500_000, plant_buffer=1, controller_buffer=1,
                      clock=ClockModel(offset_ns=0, drift_ppm=0.0, steps=(), drift_changes=()),
                      controller_phase_ns=0, delivery_fwd=zero, delivery_rev=zero, loss_fwd=0.3, loss_rev=0.0,
                      exec_plant=zero, exec_controller=zero,
                      effects=(DeliveryTail(prob=0.0, extra=zero, direction="fwd", events=((0, 1_000_001),), span=0),
                               Reordering(direction="fwd")))
    tr = generate_trace(cfg, 5, 0)
    assert tr.fwd_lost[0] and not tr.fwd_lost[1] and tr.fwd_arrival_ns[0] > tr.fwd_arrival_ns[1]  # the case
    eng, orc = run_engine(tr, cfg), run_oracle(tr, cfg)
    assert_same(eng.rounds, orc.rounds, ROUND_COLUMNS, "rounds")
    assert int(eng.rounds["t_BI"][1]) == 1_000_000
