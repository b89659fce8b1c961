"""Known-truth cases of the latency model (thesis §3.2, §4.2.3-4.2.5), replay and effects."""

from __future__ import annotations

import numpy as np
import pytest

from hiltime.errors import ParameterError
from hiltime.model import (
    EFFECTS,
    ClockModel,
    Distribution,
    ModelConfig,
    generate_trace,
    run_engine,
    run_oracle,
    simulate,
    trace_from_measurements,
)
from hiltime.model.effects import (
    BufferDepth,
    DeliveryTail,
    ExecOverrun,
    ReadPolicy,
    Reordering,
    Stall,
    TickJitter,
    WireLoss,
)
from hiltime.model.result import CTRL_COLUMNS, ROUND_COLUMNS

TS = 5_000_000


def cfg(**kw: object) -> ModelConfig:
    base: dict[str, object] = dict(
        plant_period_ns=TS, controller_period_ns=TS, plant_buffer=1, controller_buffer=1,
        delivery_fwd=Distribution.constant(10_000), delivery_rev=Distribution.constant(10_000),
        exec_plant=Distribution.constant(0), exec_controller=Distribution.constant(27_000),
    )
    base.update(kw)
    return ModelConfig(**base)  # type: ignore[arg-type]


# ------------------------------------------------------------------ eq. 3.3
def test_equal_clocks_controller_after_arrival_gives_one_sample_time() -> None:
    # Fig. 3.2a: P_k arrives (10 us), the controller ticks at 1 ms, the reply is
    # back long before the next plant tick -> T_r = 1 T_s for every round.
    r = simulate(cfg(controller_phase_ns=1_000_000), 500, seed=0).to_pandas()
    app = r[r["applied"]]
    assert len(app) == 499  # the last round's reply comes after the last plant tick
    assert set(app["T_r"]) == {TS}
    assert (app["apply_tick"] - app["round"] == 1).all()
    assert (app["D_q1"] == 1_000_000 - 10_000).all()
    assert (app["D_q2"] == TS - 1_000_000 - 27_000 - 10_000).all()
    # eq. 3.2: T_r = T_e + T_d + D_q1 + D_q2
    assert (app["T_r"] == app["T_e"] + app["T_d"] + app["D_q1"] + app["D_q2"]).all()


@pytest.mark.parametrize("phase", [5_000, TS - 4_999_000 - TS])
def test_equal_clocks_controller_before_arrival_gives_two_sample_times(phase: int) -> None:
    # The controller ticks just before P_k arrives: it waits a whole period (eq. 3.3 n = 0, 2 T_s).
    r = simulate(cfg(controller_phase_ns=phase), 500, seed=0).to_pandas()
    app = r[r["applied"]]
    assert set(app["T_r"]) == {2 * TS}
    assert not r["ctrl_dropped"].any() and not r["plant_empty"][2:].any()


def test_equal_clocks_random_delivery_stays_within_eq33() -> None:
    c = cfg(controller_phase_ns=2_500_000, delivery_fwd="uniform:low=1us,high=2ms",
            delivery_rev="uniform:low=1us,high=2ms")
    r = simulate(c, 2000, seed=4).to_pandas()
    app = r[r["applied"]]
    assert set(app["T_r"] // TS) <= {1, 2}
    assert (app["T_r"] % TS == 0).all()


# ------------------------------------------------------------------ §4.2.3 item 3: slower controller
def test_slower_controller_drops_periodically_with_sawtooth() -> None:
    drift = -1000.0  # ppm: the controller loses 5 us per period
    n = 10_000
    res = simulate(cfg(clock=ClockModel(drift_ppm=drift), controller_phase_ns=1_000_000, plant_buffer=8), n, 0)
    r = res.rounds
    drops = np.flatnonzero(r["ctrl_dropped"])
    # drop period = T_s / |drift| in time, i.e. 1 / |drift| = 1000 rounds
    # one drop per 1000 rounds from the first, which falls within the first 1000 rounds (where
    # the start phase puts it): n |drift| 1e-6 = 10 of them, exactly, however it is placed
    assert drops[0] < 1000 and len(drops) == 1 + (n - 1 - drops[0]) // 1000 == round(n * abs(drift) * 1e-6)
    assert set(np.diff(drops)) == {1000}
    # Δt_P = t_BD - t_PO grows by ~δ = T_s |d| / (1 - |d|) per round and falls by ~T_s at each drop
    ok = r["t_BD"] >= 0
    dtp = (r["t_BD"] - r["t_PO"])[ok]
    step = np.diff(dtp)
    delta = TS * 1e-3 / (1 - 1e-3)
    rising = np.abs(step - delta) <= 1
    falling = np.abs(step - (delta - TS)) <= 1
    assert np.all(rising | falling)
    assert falling.sum() == len(drops)
    # Fig. 4.8 item 4: D_q2 shrinks by δ per round until the plant reads an empty
    # buffer, then jumps up by one sample time; as many plant empty reads as drops
    dq2 = r["D_q2"][r["applied"]]
    st = np.diff(dq2)
    assert np.all((np.abs(st + delta) <= 1) | (np.abs(st - (TS - delta)) <= 1))
    # (exactly: each drop's plant empty read comes 10 rounds before it, all inside the run)
    assert int(r["plant_empty"][1:].sum()) == len(drops)
    # the controller never reads an empty buffer once it is running behind
    c = res.controller_ticks
    running = c["t_BI_true"] <= res.trace.plant_tick_ns[-1]
    assert c["empty"][1:][running[1:]].sum() == 0


def test_controller_tick_near_arrival_makes_controller_queuing_jump_between_0_and_ts() -> None:
    # §4.2.5 item 5 / Fig. 4.9: the controller ticks about when packets arrive; the
    # delivery time's spread decides whether a packet waits ~0 or a whole T_s, and each
    # late packet gives an empty read that a drop at the 1-packet buffer pairs up with.
    c = cfg(controller_phase_ns=200_000, delivery_fwd="gamma:min=150us,mean=200us,shape=2", plant_buffer=8)
    res = simulate(c, 4000, seed=0)
    r, ct = res.rounds, res.controller_ticks
    dq1 = r["D_q1"][r["D_q1"] >= 0]
    low, high = (dq1 < 500_000).sum(), (dq1 > 4_500_000).sum()
    assert low + high == len(dq1) and low > 500 and high > 500
    assert r["ctrl_dropped"].sum() > 500
    # exactly, per tick while the plant still sends: the last ticks, after the plant's last
    # round, read an empty buffer with no drop to pair (the run's edge, not an imbalance)
    running = ct["t_BI_true"] <= res.trace.plant_tick_ns[-1]
    assert int(r["ctrl_dropped"].sum()) == int(ct["empty"][running].sum())
    assert int(ct["empty"][~running].sum()) == 3


# ------------------------------------------------------------------ Fig. 4.7a: faster controller
def test_faster_controller_fills_plant_buffer_and_round_trip_grows_to_l1() -> None:
    l1 = 4
    res = simulate(cfg(clock=ClockModel(drift_ppm=1000.0), controller_phase_ns=1_000_000, plant_buffer=l1), 20_000, 0)
    r = res.to_pandas()
    ticks = (r["apply_tick"] - r["round"])[r["applied"]].to_numpy()
    medians = [np.median(ticks[i : i + 1000]) for i in range(0, len(ticks) - 1000, 1000)]
    assert set(ticks[:150]) == {1}  # the controller tick starts 1 ms after the plant's
    assert all(b >= a for a, b in zip(medians, medians[1:], strict=False))  # grows ...
    assert medians[-1] == l1  # ... until the plant buffer (L1) is full
    assert set(ticks[len(ticks) // 2 :]) <= {l1, l1 + 1}
    # excess replies are stale ones from controller empty reads; once full, the plant drops
    c = res.controller_ticks
    assert c["empty"].sum() >= 15 and c["plant_dropped"].sum() >= 10
    assert np.flatnonzero(c["plant_dropped"])[0] > 3 * 1000  # only after the buffer filled
    assert r["n1"].max() == l1 - 1


# ------------------------------------------------------------------ replay
def test_replay_of_generated_trace_reproduces_result() -> None:
    clock = ClockModel(offset_ns=987_654_321, drift_ppm=37.5, steps=((400 * TS, 2_000_000),))
    c = ModelConfig(TS, TS, plant_buffer=4, controller_buffer=2, clock=clock, controller_phase_ns=1_700_000,
                    delivery_fwd="gamma:min=150us,mean=400us,shape=1.5", delivery_rev="uniform:low=100us,high=6ms",
                    loss_fwd=0.05, loss_rev=0.05)
    tr = generate_trace(c, 1500, seed=9)
    res = run_engine(tr, c)
    # what a capture pair would show: controller-side times in the controller clock, -1 = lost
    rep = trace_from_measurements(
        plant_tick_ns=tr.plant_tick_ns,
        plant_send_ns=tr.plant_send_ns,
        fwd_arrival_ns=np.where(tr.fwd_lost, -1, clock.to_local(tr.fwd_arrival_ns)),
        ctrl_tick_ns=clock.to_local(tr.ctrl_tick_ns),
        ctrl_send_ns=clock.to_local(tr.ctrl_send_ns),
        rev_arrival_ns=np.where(tr.rev_lost, -1, tr.rev_arrival_ns),
        clock=clock,
    )
    for name in ("plant_tick_ns", "plant_exec_ns", "ctrl_tick_ns", "ctrl_exec_ns", "fwd_lost", "rev_lost"):
        assert np.array_equal(getattr(rep, name), getattr(tr, name)), name
    ok = ~tr.fwd_lost
    assert np.array_equal(rep.fwd_arrival_ns[ok], tr.fwd_arrival_ns[ok])
    ok = ~tr.rev_lost
    assert np.array_equal(rep.rev_delay_ns[ok], tr.rev_delay_ns[ok])
    again = run_engine(rep, c)
    for col in ROUND_COLUMNS:
        if col in ("n_f", "n_d"):
            continue  # count lost packets up to their would-be arrival, which a capture cannot show
        assert np.array_equal(again.rounds[col], res.rounds[col]), col
    # ... but they enter n_f and n_d alike, so the identity's net term is unchanged
    assert np.array_equal(again.rounds["n_f"] - again.rounds["n_d"], res.rounds["n_f"] - res.rounds["n_d"])
    assert (res.rounds["n_f"] >= 0).all()  # the terms are defined here (FIFO, in order)
    for col in CTRL_COLUMNS:
        assert np.array_equal(again.controller_ticks[col], res.controller_ticks[col]), col


def test_replay_from_delivery_and_exec_times() -> None:
    c = ModelConfig(TS, TS, plant_buffer=2, controller_buffer=1, controller_phase_ns=2_000_000,
                    delivery_fwd="uniform:low=50us,high=7ms", delivery_rev="gamma:mean=300us,shape=2",
                    loss_fwd=0.1, loss_rev=0.1)
    tr = generate_trace(c, 800, seed=11)
    rep = trace_from_measurements(
        plant_tick_ns=tr.plant_tick_ns, plant_exec_ns=tr.plant_exec_ns,
        fwd_delay_ns=tr.fwd_arrival_ns - tr.plant_send_ns, fwd_lost=tr.fwd_lost,
        ctrl_tick_ns=tr.ctrl_tick_ns, ctrl_exec_ns=tr.ctrl_exec_ns,
        rev_delay_ns=tr.rev_delay_ns, rev_lost=tr.rev_lost, controller_times="true",
    )
    a, b = run_engine(tr, c), run_engine(rep, c)
    for col in ROUND_COLUMNS:
        if col not in ("n_f", "n_d"):
            assert np.array_equal(a.rounds[col], b.rounds[col]), col
    with pytest.raises(ParameterError, match="exactly one of plant_send_ns, plant_exec_ns"):
        trace_from_measurements(plant_tick_ns=[0], ctrl_tick_ns=[1], fwd_delay_ns=[5], ctrl_exec_ns=[0],
                                rev_delay_ns=[4])


def test_replay_of_hand_made_trace() -> None:
    # Two plant rounds; the controller ticks 300 ns after each plant tick.
    tr = trace_from_measurements(
        plant_tick_ns=[0, 5000, 10000], plant_send_ns=[10, 5010, 10010],
        fwd_arrival_ns=[200, 5200, -1], ctrl_tick_ns=[300, 5300, 10300], ctrl_send_ns=[320, 5320, 10320],
        rev_arrival_ns=[520, 5520, 10520], controller_times="true",
    )
    res = run_engine(tr, ModelConfig(5000, 5000, plant_buffer=1, controller_buffer=1))
    r = res.rounds
    assert r["apply_tick"].tolist() == [1, 2, -1]
    assert r["T_r_tick"].tolist() == [4990, 4990, -1]  # to the applying tick
    assert r["T_r"].tolist() == [5000, 5000, -1]  # as the captures see it: to that tick's send
    assert r["D_q2"].tolist() == [5010 - 520, 10010 - 5520, -1]
    assert r["fwd_lost"].tolist() == [False, False, True]
    assert res.controller_ticks["round_used"].tolist() == [0, 1, 1]
    assert res.controller_ticks["empty"].tolist() == [False, False, True]


# ------------------------------------------------------------------ effects
def test_registry_has_every_named_effect() -> None:
    assert set(EFFECTS) == {
        "clock-drift", "clock-step", "drift-change", "buffer-depth", "delivery-tail", "wire-loss",
        "exec-overrun", "tick-jitter", "read-policy", "reordering", "stall",
    }


def test_switching_an_effect_on_leaves_other_draws_unchanged() -> None:
    c = cfg(delivery_fwd="gamma:mean=200us,shape=2", loss_fwd=0.1)
    a = generate_trace(c, 500, seed=3)
    b = generate_trace(c.replace(effects=(ExecOverrun(prob=0.5, extra="const:1ms"),)), 500, seed=3)
    assert np.array_equal(a.fwd_lost, b.fwd_lost)
    assert np.array_equal(a.fwd_arrival_ns - a.plant_send_ns, b.fwd_arrival_ns - b.plant_send_ns)
    extra = b.ctrl_exec_ns - a.ctrl_exec_ns
    assert set(np.unique(extra)) == {0, 1_000_000} and 0.4 < np.mean(extra > 0) < 0.6


def test_delivery_tail_on_fifo_wire_delays_packets_behind_a_spike() -> None:
    c = cfg(effects=(DeliveryTail(prob=0.02, extra="const:12ms", direction="fwd"),))
    tr = generate_trace(c, 2000, seed=5)
    d = tr.fwd_arrival_ns - tr.plant_send_ns
    spikes = np.flatnonzero(d == 12_010_000)
    assert len(spikes) > 10
    k = spikes[0]
    # the two packets sent after a 12 ms spike queue behind it on the link
    assert tr.fwd_arrival_ns[k + 1] == tr.fwd_arrival_ns[k] and tr.fwd_arrival_ns[k + 2] == tr.fwd_arrival_ns[k]
    assert np.all(np.diff(tr.fwd_arrival_ns) >= 0)
    # with reordering they overtake instead
    tr2 = generate_trace(c.replace(effects=(*c.effects, Reordering("fwd"))), 2000, seed=5)
    assert np.any(np.diff(tr2.fwd_arrival_ns) < 0)
    assert not tr2.in_order
    res = run_engine(tr2, c)
    assert (res.rounds["n1"] == -1).all()  # eq. 3.4 terms undefined when packets overtake


def test_read_policy_newest_discards_backlog() -> None:
    # A faster plant (4 ms) against a 5 ms controller with a deep buffer: FIFO builds a
    # backlog and a growing round trip; "newest" keeps the round trip bounded.
    base = cfg(plant_period_ns=4_000_000, controller_buffer=8, plant_buffer=8, controller_phase_ns=1_000_000)
    fifo = simulate(base, 400, 0).to_pandas()
    newest = simulate(base.replace(effects=(ReadPolicy("newest", "controller"),)), 400, 0).to_pandas()
    assert fifo["T_r"][fifo["applied"]].max() > 8 * TS
    assert newest["T_r"][newest["applied"]].max() <= 3 * TS
    assert newest["ctrl_dropped"].sum() > 50


def test_buffer_depth_effect_overrides_capacity() -> None:
    c = cfg(clock=ClockModel(drift_ppm=1000.0), controller_phase_ns=1_000_000, plant_buffer=2)
    assert c.replace(effects=(BufferDepth(plant=6),)).core_params().plant_buffer == 6
    deep = simulate(c.replace(effects=(BufferDepth(plant=6),)), 8000, 0).rounds
    assert deep["n1"].max() == 5


def test_tick_jitter_keeps_ticks_ordered_and_engine_matches_oracle() -> None:
    c = cfg(controller_phase_ns=100_000, effects=(TickJitter("uniform:low=0,high=20ms", "both"),), plant_buffer=3)
    tr = generate_trace(c, 300, seed=2)
    assert np.all(np.diff(tr.ctrl_tick_ns) > 0) and np.all(np.diff(tr.plant_tick_ns) > 0)
    e, o = run_engine(tr, c), run_oracle(tr, c)
    for col in ROUND_COLUMNS:
        assert np.array_equal(e.rounds[col], o.rounds[col]), col


def test_wire_loss_rates() -> None:
    c = cfg(effects=(WireLoss(fwd=0.2, rev=0.0),))
    r = simulate(c, 20_000, seed=1).rounds
    assert 0.19 < r["fwd_lost"].mean() < 0.21
    assert not r["rev_lost"].any()
    assert (r["t_PD"][r["fwd_lost"]] == -1).all()


def test_clock_step_moves_readings_not_ticks() -> None:
    base = cfg(controller_phase_ns=1_000_000)
    stepped = base.replace(clock=ClockModel(steps=((100 * TS, 3_000_000),)))
    a, b = simulate(base, 300, 0), simulate(stepped, 300, 0)
    assert np.array_equal(a.trace.ctrl_tick_ns, b.trace.ctrl_tick_ns)
    diff = b.controller_ticks["t_BI"] - a.controller_ticks["t_BI"]
    assert set(diff[:100]) == {0} and set(diff[101:]) == {3_000_000}
    assert np.array_equal(a.rounds["T_r"], b.rounds["T_r"])


def test_summary_and_frames() -> None:
    res = simulate(cfg(loss_rev=0.1, controller_phase_ns=1_000_000), 1000, seed=0)
    s = res.summary()
    assert s["rounds"] == 1000 and sum(s["fates"].values()) == 1000
    assert s["fates"]["applied"] == s["applied"] and s["fates"]["reply_lost"] > 50
    df = res.to_pandas()
    assert list(df.columns) == list(ROUND_COLUMNS) and len(df) == 1000
    assert list(res.controller_ticks_frame().columns) == list(CTRL_COLUMNS)


# ------------------------------------------------------------------ bad parameters
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"plant_period_ns": 0}, "plant_period_ns: sample time must be > 0"),
        ({"controller_period_ns": -5}, "controller_period_ns: sample time must be > 0"),
        ({"plant_buffer": 0}, "plant_buffer: buffer capacity must be an integer >= 1"),
        ({"controller_buffer": 2.5}, "controller_buffer"),
        ({"loss_fwd": 1.0}, "loss_fwd: loss probability must be in [0, 1)"),
        ({"loss_rev": -0.1}, "loss_rev"),
        ({"effects": (ExecOverrun(prob=1.5),)}, "probability must be in [0, 1)"),
        ({"effects": ("jitter",)}, "not an Effect"),
    ],
)
def test_bad_config_raises_parameter_error(kwargs: dict, message: str) -> None:
    with pytest.raises(ParameterError, match=message.replace("[", r"\[").replace(")", r"\)")):
        cfg(**kwargs)


def test_bad_clock_and_trace_raise_parameter_error() -> None:
    with pytest.raises(ParameterError, match="runs backwards"):
        ClockModel(drift_ppm=-1e6)
    with pytest.raises(ParameterError, match="runs backwards"):
        ClockModel(drift_changes=((5, -2e6),))
    with pytest.raises(ParameterError, match="before true time 0"):
        ClockModel(drift_changes=((-5, 20.0),))
    with pytest.raises(ParameterError, match="same time"):
        ClockModel(drift_changes=((5, 20.0), (5, 30.0)))
    with pytest.raises(ParameterError, match="n_rounds"):
        generate_trace(cfg(), 0, seed=1)
    with pytest.raises(ParameterError, match="tick 1 is not after tick 0"):
        trace_from_measurements(plant_tick_ns=[5, 5], plant_send_ns=[6, 6], fwd_arrival_ns=[7, 7],
                                ctrl_tick_ns=[1], ctrl_send_ns=[2], rev_arrival_ns=[3], controller_times="true")
    with pytest.raises(ParameterError, match="arrives before it is sent"):
        trace_from_measurements(plant_tick_ns=[5], plant_send_ns=[6], fwd_arrival_ns=[6],
                                ctrl_tick_ns=[1], ctrl_send_ns=[2], rev_arrival_ns=[3], controller_times="true")
    with pytest.raises(ParameterError, match="shape"):
        trace_from_measurements(plant_tick_ns=[5], plant_send_ns=[6, 7], fwd_arrival_ns=[8],
                                ctrl_tick_ns=[1], ctrl_send_ns=[2], rev_arrival_ns=[3], controller_times="true")
    with pytest.raises(ParameterError):
        ModelConfig.from_dict({"plant_period_ns": 5, "controller_period_ns": 5, "effects": [{"name": "gremlins"}]})


# ----------------------------------------------------------------- stalls
def test_stall_catch_up_runs_the_missed_ticks_back_to_back() -> None:
    # plant stopped from tick 100's deadline for 23.7 ms: ticks 100-104 run on resume, 100 us apart
    st = Stall(host="plant", policy="catch-up", spacing="const:100us", events=((100, 23_700_000),))
    tr = generate_trace(cfg(effects=(st,)), 300, seed=1)
    t = tr.plant_tick_ns
    resume = 100 * 5 * TS // 5 + 23_700_000
    assert t[100:105].tolist() == [resume + i * 100_000 for i in range(5)]
    assert t[99] == 99 * 5 * TS // 5 and t[105] == 105 * 5 * TS // 5 and t[299] == 299 * 5 * TS // 5
    res = run_engine(tr, cfg(plant_buffer=8, effects=(st,)))
    # with room in the plant's buffer the replies that queued up during the stall are popped
    # by the catch-up ticks; the burst of catch-up packets overflows the controller's
    # one-slot buffer: rounds 101-104 are dropped there, every other round is answered
    r = res.rounds
    assert not res.controller_ticks["plant_dropped"].any()
    assert np.flatnonzero(r["ctrl_dropped"]).tolist() == [101, 102, 103, 104]
    assert r["applied"][:290].sum() == 290 - 4
    assert r["T_r"][98] == 33_700_000  # waited for the plant to resume
    # with one slot, the stale replies sent while the plant was stopped are dropped
    one = run_engine(tr, cfg(effects=(st,)))
    assert one.controller_ticks["plant_dropped"].sum() >= 3


def test_stall_skip_drops_the_missed_ticks_and_the_run_gets_longer() -> None:
    st = Stall(host="plant", policy="skip", events=((100, 23_700_000),))
    c = cfg(effects=(st,))
    tr = generate_trace(c, 300, seed=1)
    t = tr.plant_tick_ns
    assert len(t) == 300
    assert t[100] == 100 * 5 * TS // 5 + 23_700_000
    # ticks 101-104 of the grid are dropped: round 101 is the grid's tick 105
    assert t[101] == 105 * 5 * TS // 5 and t[299] == 303 * 5 * TS // 5
    # the controller still answers the last rounds
    assert tr.ctrl_tick_ns[-1] > t[-1] + 2 * 5 * TS // 5
    res = run_engine(tr, c.replace(plant_buffer=8))
    assert res.rounds["applied"][:290].all()
    assert_same_as_oracle(tr, c)


def test_stall_on_the_controller_skip_and_catch_up() -> None:
    base = generate_trace(cfg(), 400, seed=2)
    for policy, n_missing in (("catch-up", 0), ("skip", 3)):
        st = Stall(host="controller", policy=policy, events=((200, 17_500_000),))
        c = cfg(effects=(st,))
        tr = generate_trace(c, 400, seed=2)
        assert tr.n_ctrl == base.n_ctrl - n_missing
        assert tr.ctrl_tick_ns[200] == base.ctrl_tick_ns[200] + 17_500_000
        assert np.array_equal(tr.plant_tick_ns, base.plant_tick_ns)
        assert_same_as_oracle(tr, c)


def test_random_stalls_follow_their_rate_and_length() -> None:
    st = Stall(prob=0.01, length="uniform:low=6ms,high=12ms", host="plant", policy="catch-up", spacing="const:80us")
    tr = generate_trace(cfg(effects=(st,)), 20_000, seed=5)
    late = tr.plant_tick_ns - np.arange(20_000) * 5 * TS // 5
    starts = np.flatnonzero((late > 0) & (np.concatenate([[0], late[:-1]]) == 0))
    # ~200 stalls expected (a stall starting inside another merges with it)
    assert 150 <= len(starts) <= 250
    assert late.max() <= 12 * TS // 5
    back_to_back = np.diff(tr.plant_tick_ns) == 80_000
    assert back_to_back.sum() >= len(starts)  # 6-12 ms stalls miss at least one 5 ms tick


def assert_same_as_oracle(tr, c) -> None:  # type: ignore[no-untyped-def]
    e, o = run_engine(tr, c), run_oracle(tr, c)
    for col in ROUND_COLUMNS:
        assert np.array_equal(e.rounds[col], o.rounds[col]), col
    for col in CTRL_COLUMNS:
        assert np.array_equal(e.controller_ticks[col], o.controller_ticks[col]), col


def test_delivery_spikes_where_measured_then_random() -> None:
    base = cfg(delivery_fwd="gamma:min=100us,mean=200us,shape=2")
    plain = generate_trace(base, 400, seed=4)
    tail = DeliveryTail(prob=0.2, extra="const:3ms", direction="fwd", events=((10, 5_000_000), (390, 1)), span=200)
    tr = generate_trace(base.replace(effects=(tail,)), 400, seed=4)
    extra = (tr.fwd_arrival_ns - tr.plant_send_ns) - (plain.fwd_arrival_ns - plain.plant_send_ns)
    assert extra[10] == 5_000_000 and extra[390] in (1, 3_000_001)
    # no random spike before span (the packet after the measured one waits behind it: a FIFO wire)
    assert np.flatnonzero(extra[:200] >= 1_000_000).tolist() == [10]
    assert 20 < int((extra[200:] >= 3_000_000).sum()) < 60  # 20 % of 200 after it
