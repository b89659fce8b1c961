"""Every payload layout gets the whole workflow, checked against the simulation's truth.

The same model run (same seed, same options) is written four times by `hiltime simulate`,
once per payload layout: the round alone; + the controller's seq; + the plant's consumed;
both.  Hard on purpose: 4 % loss each way, delivery spikes longer than a period (replies
overtake each other), a one-slot plant buffer that overflows, a controller clock slow
enough to drop packets.  Every count the analyzer reports is compared EXACTLY with the
truth, the definitions (README, "Counts") applied to the truth's per-packet tables; what a
layout cannot determine must be null, with the reason in the notes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.fitting import fit_model
from hiltime.fitting.observe import measurement_from_analysis, reply_ticks
from hiltime.fitting.validate import validate
from hiltime.io.capture import read_capture
from hiltime.model import ClockModel, ModelConfig
from hiltime.model.effects import Stall
from hiltime.rig import load_rig
from hiltime.synth import simulate_to_dir
from hiltime.timeline.match import match_by_round

pytestmark = pytest.mark.xdist_group("layouts")

LAYOUTS = ("round", "round+seq", "round+consumed", "round+seq+consumed")
ROUNDS = 3000
TS = 5_000_000
DRIFT = -900.0
SIM = ["--rounds", str(ROUNDS), "--seed", "21", f"--drift-ppm={DRIFT}", "--offset=0.42", "--loss", "0.04",
       "--spikes", "0.03:uniform:low=1ms,high=7ms", "--plant-buffer", "1"]


def rig_toml(layout: str) -> str:
    fwd = 'round = { offset = 0, type = "f64", endian = "little" }\n'
    rev = 'round = { offset = 0, type = "u32", endian = "big" }\n'
    if "consumed" in layout:
        fwd += 'consumed = { offset = 8, type = "f64", endian = "little" }\n'
    if "seq" in layout:
        rev += 'seq = { offset = 4, type = "u32", endian = "big" }\n'
    return (f'name = "layout-{layout}"\nsample_time = 0.005\n'
            '[plant]\naddress = "10.0.0.1"\nport = 25000\nreceive_buffer = 64\n'
            '[controller]\naddress = "10.0.0.2"\nport = 25001\nreceive_buffer = 1\n'
            f"[payload.plant_to_controller]\nsize = 48\n{fwd}"
            f"[payload.controller_to_plant]\nsize = 40\n{rev}")


@pytest.fixture(scope="module")
def dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    base = tmp_path_factory.mktemp("layouts")
    for lay in LAYOUTS:
        rig = base / f"{lay}.toml"
        rig.write_text(rig_toml(lay))
        d = base / lay
        assert main(["simulate", str(rig), *SIM, "--out", str(d), "--quiet"]) == 0
        out[lay] = d
    return out


@pytest.fixture(scope="module")
def analyses(dirs: dict[str, Path]) -> dict[str, object]:
    return {lay: analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml", d / "scope.csv")
            for lay, d in dirs.items()}


def drift_bound_ns(df: pd.DataFrame, summary: dict, truth: dict) -> np.ndarray:
    """How far the clock fit can move a drift-corrected round (T_d, D_q1), in ns: its Δt_B times
    the fitted drift's error against the truth, plus 2 ns of integer rounding.  T_d left
    uncorrected is off by the whole drift times Δt_B (≈ 360 ns at +120 ppm): outside it."""
    err_ppm = abs(summary["clock"]["drift_ppm"] - truth["clock"]["drift_ppm"])
    return np.abs(df["dt_B"].astype("float64").to_numpy()) * err_ppm * 1e-6 + 2.0


class Truth:
    """The truth tables of one simulated pair, and each count by its README definition."""

    def __init__(self, d: Path) -> None:
        self.doc = json.loads((d / "truth.json").read_text())
        self.r = pd.read_parquet(d / "truth.parquet")
        self.c = pd.read_parquet(d / "truth_ticks.parquet")
        self.epoch = int(self.doc["epoch_start_ns"])
        clock = ClockModel.from_dict(self.doc["clock"])
        ts = np.asarray(read_capture(d / "plant.pcap").ts_ns)
        self.plant_cov = (int(ts.min()) - self.epoch, int(ts.max()) - self.epoch)
        tc = np.asarray(read_capture(d / "controller.pcap").ts_ns) - self.epoch
        lo, hi = clock.to_true(np.array([tc.min(), tc.max()], dtype=np.int64))
        self.ctrl_cov = (int(lo), int(hi))
        self.ts = int(self.doc["model"]["plant_period_ns"])

    def counts(self) -> dict[str, int]:
        r, c = self.r, self.c
        po = r.t_PO.to_numpy()
        send = c.t_BO_true.to_numpy()
        last_used = int(c.round_used.max())
        applied = r.consumed.to_numpy()
        last_applied = int(applied.max())
        return {
            # plant packets sent while the controller captured (up to 2 periods before its end), never there
            "wire_loss_fwd": int((r.fwd_lost & (po >= self.ctrl_cov[0]) & (po <= self.ctrl_cov[1] - 2 * self.ts)).sum()),
            # every reply (stale ones too) sent while the plant captured (up to 4 periods before its end), never there
            "wire_loss_rev": int((c.rev_lost & (send >= self.plant_cov[0]) & (send <= self.plant_cov[1] - 4 * self.ts)).sum()),
            # rounds that reached the controller and no reply carries, before the last round a reply carries
            "controller_buffer_drops": int((r.ctrl_dropped & (r["round"] < last_used)).sum()),
            # replies that reached the plant and were never applied, before the last reply applied
            "plant_buffer_drops": int((c.plant_dropped & (c.seq < last_applied)).sum()),
            # controller ticks that popped nothing, those before the first packet included
            "controller_empty_reads": int(c["empty"].sum()),
            # plant ticks that applied nothing new, those before the first reply included
            "plant_empty_reads": int(r.plant_empty.sum()),
        }


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_count_exact_or_unknown(dirs: dict[str, Path], analyses: dict[str, object], layout: str) -> None:
    truth = Truth(dirs[layout])
    s = analyses[layout].summary  # type: ignore[attr-defined]
    want = truth.counts()
    unknown = s["layout"]["unknown"]
    assert s["layout"]["name"] == layout
    assert s["warnings"] == []  # a correct pair: a layout without seq or consumed is no mistake
    for name, value in s["counts"].items():
        if name in unknown:
            assert value is None, name
            assert any(name in n and unknown[name] in n for n in s["notes"]), name
        else:
            assert value == want[name], (name, value, want[name])
    # the case is hard enough to mean something
    assert min(want.values()) >= 20, want
    # and packet by packet: which replies were lost (stale ones included), which plant packets
    rep = analyses[layout].timeline.replies.to_pandas()  # type: ignore[attr-defined]
    rep = rep[rep.t_BO.notna()].sort_values("t_BO")
    send = truth.c.t_BO_true.to_numpy()
    in_window = (send >= truth.plant_cov[0]) & (send <= truth.plant_cov[1] - 4 * TS)
    assert np.array_equal(rep["lost"].to_numpy(), truth.c.rev_lost.to_numpy() & in_window)
    stale_lost = truth.c.rev_lost.to_numpy() & truth.c["empty"].to_numpy() & in_window
    assert stale_lost.sum() >= 5  # lost stale replies are among them
    fate = analyses[layout].to_pandas()["fate"].astype(str).to_numpy()  # type: ignore[attr-defined]
    assert (fate == "lost_fwd").sum() == want["wire_loss_fwd"]
    assert set(np.flatnonzero(fate == "lost_fwd")) <= set(np.flatnonzero(truth.r.fwd_lost.to_numpy()))
    expect_unknown = {"round": 4, "round+seq": 4, "round+consumed": 2, "round+seq+consumed": 0}[layout]
    assert len(unknown) == expect_unknown


@pytest.mark.parametrize("layout", LAYOUTS)
def test_delays_and_round_trip_per_layout(dirs: dict[str, Path], analyses: dict[str, object], layout: str) -> None:
    truth = Truth(dirs[layout])
    t = truth.r
    a = analyses[layout]
    df = a.to_pandas()  # type: ignore[attr-defined]
    s = a.summary  # type: ignore[attr-defined]
    assert abs(s["clock"]["drift_ppm"] - DRIFT) < 0.2

    def col(name: str) -> np.ndarray:
        return df[name].astype("float64").to_numpy()

    # arrival of each round's first reply: exact, with or without seq (unknown where it was lost)
    tbd = np.where(t.t_BD >= 0, t.t_BD + truth.epoch, np.nan)
    body = slice(0, ROUNDS - 12)
    assert np.array_equal(col("t_BD")[body], tbd[body], equal_nan=True)
    bound = drift_bound_ns(df, s, truth.doc)  # the clock fit's error, round by round
    dq1 = np.abs(col("D_q1") - np.where(t.D_q1 >= 0, t.D_q1, np.nan))
    assert np.nanmax(dq1 - bound - 100) <= 0, np.nanmax(dq1)  # D_q1 = dt_P - T_d - T_e: T_e's 100 ns too
    first = (t.reply_seq == t.ctrl_tick).to_numpy()  # the truth's T_d follows the applied reply
    td = np.abs(col("T_d") - np.where(t.T_d >= 0, t.T_d, np.nan))
    assert np.nanmax((td - bound)[first]) <= 0, np.nanmax(td[first])
    po = t.t_PO.to_numpy()
    k = t.apply_tick.to_numpy()
    want_tr = np.where(k >= 0, po[np.clip(k, 0, ROUNDS - 1)] - po, np.nan)
    if "consumed" in layout:  # the plant says what it applied: T_r exact, seq or not
        assert np.array_equal(col("T_r")[body], want_tr[body], equal_nan=True)
        assert s["roundtrip_s"]["median"] == pytest.approx(np.nanmedian(want_tr) / 1e9)
    else:
        assert df["T_r"].isna().all() and df["D_q2"].isna().all()
        assert s["roundtrip_s"]["median"] is None and s["queue_s"]["plant"]["mean"] is None
        assert "applied" not in set(df["fate"].astype(str))


def test_layouts_agree_round_by_round(analyses: dict[str, object]) -> None:
    """Two implementations agreeing: replies joined by seq and replies matched by round and
    order give the same timeline; a layout only adds what it can measure."""
    full = analyses["round+seq+consumed"].to_pandas()  # type: ignore[attr-defined]
    for lay in LAYOUTS[:-1]:
        df = analyses[lay].to_pandas()  # type: ignore[attr-defined]
        for name in ("t_PO", "t_PD", "t_BO", "t_BD", "dt_P", "d_rev", "D_q1"):
            assert df[name].equals(full[name]), (lay, name)
        if "consumed" in lay:
            for name in ("T_r", "D_q2"):
                assert df[name].equals(full[name]), (lay, name)
            assert (df["fate"] == full["fate"]).all()


def _ticks_match_truth(tl: object, truth: Truth) -> None:
    seq, per_round = reply_ticks(tl)
    rep = tl.replies  # type: ignore[attr-defined]
    sent = rep.t_BO >= 0
    order = np.argsort(rep.t_BO[sent])
    assert np.array_equal(seq[sent][order], truth.c.seq.to_numpy())
    ok = per_round >= 0
    assert ok.sum() > 0.9 * len(truth.r)
    assert np.array_equal(per_round[ok], truth.r.ctrl_tick.to_numpy()[ok])


@pytest.mark.parametrize("layout", ["round", "round+consumed"])
def test_controller_ticks_numbered_without_seq(dirs: dict[str, Path], analyses: dict[str, object], layout: str) -> None:
    _ticks_match_truth(analyses[layout].timeline, Truth(dirs[layout]))  # type: ignore[attr-defined]


@pytest.mark.parametrize("policy", ["catch-up", "skip"])
def test_controller_ticks_numbered_through_stalls(tmp_path: Path, policy: str) -> None:
    """A controller that stalls (23 ms, a few times a second) and then runs its missed
    ticks back to back, or drops them: the replies still get the model's tick numbers,
    and the counts stay exact."""
    rig_path = tmp_path / "rig.toml"
    rig_path.write_text(rig_toml("round"))
    rig = load_rig(rig_path)
    cfg = ModelConfig.from_rig(rig, clock=ClockModel(offset_ns=0, drift_ppm=60.0), controller_phase_ns=2_500_000,
                               delivery_fwd="gamma:min=75us,mean=100us,shape=2",
                               delivery_rev="gamma:min=75us,mean=100us,shape=2",
                               exec_controller="normal:mean=27us,std=1us", exec_plant="normal:mean=50us,std=5us",
                               loss_fwd=0.02, loss_rev=0.02,
                               effects=(Stall(prob=0.004, length="const:23ms", host="controller", policy=policy),))
    simulate_to_dir(rig, cfg, 2000, 3, tmp_path / "run", command="test")
    d = tmp_path / "run"
    a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")
    truth = Truth(d)
    assert int(truth.c["empty"].sum()) > 20  # the stalls show
    _ticks_match_truth(a.timeline, truth)
    want = truth.counts()
    for name in ("wire_loss_fwd", "wire_loss_rev", "controller_buffer_drops", "controller_empty_reads"):
        assert a.summary["counts"][name] == want[name], name


@pytest.mark.parametrize("layout", ["round", "round+consumed"])
def test_fit_and_validate_on_what_is_observable(dirs: dict[str, Path], analyses: dict[str, object], layout: str) -> None:
    truth = Truth(dirs[layout])
    m = measurement_from_analysis(analyses[layout], source=layout)
    fm = fit_model(m)
    cfg = fm.config
    assert abs(cfg.clock.drift_ppm - DRIFT) < 0.2
    n_rev = len(truth.c)
    assert abs(cfg.loss_fwd - 0.04) < 3 * np.sqrt(0.04 * 0.96 / ROUNDS)
    assert abs(cfg.loss_rev - 0.04) < 3 * np.sqrt(0.04 * 0.96 / n_rev)
    assert "delivery-tail" in [e["effect"] for e in fm.effects]
    assert abs(cfg.controller_phase_ns - 2_500_000) < 100_000
    # the model file says what no measurement tested
    assert set(fm.unobserved) == set(analyses[layout].timeline.layout.unknown())  # type: ignore[attr-defined]
    assert ("T_r" in fm.unobserved) == ("consumed" not in layout)
    v = validate(m, cfg)
    assert v.gap.value < 0.02
    # the plant's drops and empty reads (and T_r without consumed) are neither fitted nor compared
    assert not any("plant_dropped" in k or "plant_empty" in k for k in v.gap.terms)
    assert v.replay.counts["plant_buffer_drops"][0] is None
    assert ("T_r" in v.replay.agreement) == ("consumed" in layout)
    assert v.replay.agreement["used"] > 0.99 and v.replay.agreement["D_q1"] > 0.97


@pytest.mark.slow
def test_whole_workflow_on_the_round_only_layout(dirs: dict[str, Path], tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """The commonest real layout: analyze with every output, fit, diagnose, whatif."""
    d = dirs["round"]
    out = tmp_path
    assert main(["analyze", str(d), "--json", str(out / "s.json"), "--html", str(out / "r.html"),
                 "--pdf", str(out / "r.pdf"), "--quiet"]) == 0
    s = json.loads((out / "s.json").read_text())
    assert s["validation"]["gap"] < 0.02
    assert s["counts"]["plant_buffer_drops"] is None and s["roundtrip_s"]["median"] is None
    assert (out / "r.pdf").read_bytes()[:5] == b"%PDF-" and "Model validation" in (out / "r.html").read_text()
    assert main(["fit", str(d), "--out", str(out / "model.json"), "--quiet"]) == 0
    model = json.loads((out / "model.json").read_text())["model"]
    assert abs(model["clock"]["drift_ppm"] - DRIFT) < 0.2
    assert main(["diagnose", str(d), "--json", str(out / "ledger.json")]) == 0
    ledger = json.loads((out / "ledger.json").read_text())
    assert "wire-loss" in [st["effect"] for st in ledger["steps"]] and not ledger["unexplained"]
    assert main(["whatif", str(d), "--controller-buffer", "4", "--model", str(out / "model.json"),
                 "--out", str(out / "w"), "--quiet"]) == 0
    w = json.loads((out / "w" / "whatif.json").read_text())
    assert w["current"]["ctrl_dropped"] > 20 and w["predicted"]["ctrl_dropped"] < w["current"]["ctrl_dropped"]
    # measured beside the model: what the layout does not determine is not shown as measured
    assert w["measured"]["plant_dropped"] is None and w["measured"]["T_r_median_ns"] is None
    assert w["measured"]["ctrl_dropped"] == s["counts"]["controller_buffer_drops"]


# ----------------------------------------------------------------- the two pieces, on their own
@settings(max_examples=250, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.booleans(), st.integers(50, 9_000)), min_size=1, max_size=60))
def test_match_by_round_counts_every_loss(chain: list[tuple[int, bool, int]]) -> None:
    """Replies of consecutive ticks (5 us apart) carrying rounds that repeat (stale), some
    lost, delays up to almost two periods: the lost count per round is exact."""
    send_round, send_t, arr_round, arr_t, lost = [], [], [], [], 0
    rnd = 0
    for j, (step, is_lost, delay) in enumerate(chain):
        rnd += 1 if step == 0 else 0  # a new round, or the same one again (stale)
        send_round.append(rnd)
        send_t.append(j * 5_000)
        if is_lost:
            lost += 1
        else:
            arr_round.append(rnd)
            arr_t.append(j * 5_000 + delay)
    a = np.array
    p = match_by_round(a(send_round), a(send_t), a(arr_round, dtype=np.int64), a(arr_t, dtype=np.int64), 20_000)
    assert (p >= 0).all()  # every arrival has its send
    assert np.unique(p).size == p.size
    assert len(send_round) - p.size == lost
    assert (a(arr_t)[p >= 0] >= a(send_t)[p]).all() if p.size else True


@pytest.mark.parametrize("layout", ["round", "round+consumed"])
def test_plant_capture_alone(dirs: dict[str, Path], analyses: dict[str, object], layout: str) -> None:
    """One capture, the plant's: with 'consumed' the round trip is still measured, round by
    round the same as with both captures; nothing is claimed that needs the other one."""
    d = dirs[layout]
    a = analyze(d / "plant.pcap", None, d / "rig.toml")
    s = a.summary
    both = analyses[layout].to_pandas()  # type: ignore[attr-defined]
    df = a.to_pandas()
    known = both["dt_P"].notna()  # where the first reply was lost, the plant sees only a later one
    assert df["dt_P"][known].equals(both["dt_P"][known]) and known.sum() > 0.8 * ROUNDS
    if "consumed" in layout:
        assert df["T_r"].equals(both["T_r"]) and df["T_r"].notna().sum() > 0.8 * ROUNDS
    else:
        assert df["T_r"].isna().all()
    assert all(v is None for v in s["counts"].values())
    assert not any("counted from the replies" in n or "matched to a send" in n for n in s["notes"])


@pytest.mark.parametrize("run", ["rig-echo-impaired", "rig-quadcopter"])
def test_real_rig_runs_read_as_every_layout(tmp_path: Path, run: str) -> None:
    """Real captures (the impaired link: spikes, a clock step; the quadcopter: stalls),
    read once with their full profile and once with a profile that omits seq and consumed:
    matching replies by round and order gives what joining them by seq gives, round by
    round and count by count."""
    import re

    d = Path(__file__).resolve().parents[1] / "captures" / run
    rig = tmp_path / "round-only.toml"
    rig.write_text(re.sub(r"(?m)^(seq|consumed) = .*\n", "", (d / "rig.toml").read_text()))
    full = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")
    bare = analyze(d / "plant.pcap", d / "controller.pcap", rig)
    assert bare.timeline.layout.name == "round" and full.timeline.layout.name == "round+seq+consumed"
    a, b = full.to_pandas(), bare.to_pandas()
    for name in ("t_BO", "t_BD", "dt_P", "dt_B_corr", "d_rev", "T_d", "D_q1"):
        assert b[name].equals(a[name]), name
    sa, sb = full.summary, bare.summary
    for name, value in sb["counts"].items():
        assert value == (None if name in sb["layout"]["unknown"] else sa["counts"][name]), name
    assert sb["warnings"] == sa["warnings"]
    seq, _ = reply_ticks(bare.timeline)
    rep = full.timeline.replies
    assert np.array_equal(np.sort(seq[seq >= 0]), np.sort(rep.seq[rep.t_BO >= 0]) - rep.seq[rep.t_BO >= 0].min())


@pytest.mark.parametrize("layout", ["round", "round+consumed"])
def test_hidden_plant_buffer(dirs: dict[str, Path], tmp_path: Path, layout: str) -> None:
    """The rig profile declares a 64-packet plant buffer; the run had one slot.  With
    'consumed' the diagnosis finds it from the round trip alone (the plant's drops and empty
    reads are unknown in this layout); without, nothing in the captures depends on it, and
    the fit says the plant side is modelled only, instead of naming a capacity."""
    import shutil

    from hiltime.fitting import diagnose

    d = tmp_path / "declared-64"
    shutil.copytree(dirs[layout], d)
    rig = (d / "rig.toml").read_text()
    (d / "rig.toml").write_text(rig.replace("receive_buffer = 1\n", "receive_buffer = 64\n", 1))
    a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml", d / "scope.csv")
    assert a.rig.plant.receive_buffer == 64
    led = diagnose(measurement_from_analysis(a, source=str(d)))
    plant_caps = [s.params.get("plant") for s in led.steps if s.effect == "buffer-depth"]
    if "consumed" in layout:
        assert plant_caps == [1], [s.to_dict() for s in led.steps]
        assert led.gap_final < 0.02
    else:
        assert plant_caps == [] and led.config.core_params().plant_buffer == 64
        assert not led.unexplained


def test_duplicates_without_seq(dirs: dict[str, Path], analyses: dict[str, object], tmp_path: Path) -> None:
    """`tcpdump -i any` sees a reply twice: without seq the copy carries the same round as a
    stale reply would, but the same bytes: it is removed, the stale replies are kept."""
    from test_analyze_timeline import Records

    d = dirs["round"]
    rec = Records(d / "plant.pcap")
    idx = rec.udp(25000)[::25]  # replies arriving at the plant
    rec.write(tmp_path / "plant.pcap", extra=[(int(rec.ts[i]) + 1_000, bytes(rec.frames[i])) for i in idx])
    a = analyze(tmp_path / "plant.pcap", d / "controller.pcap", d / "rig.toml", d / "scope.csv")
    base = analyses["round"]
    assert a.summary["counts"] == base.summary["counts"]  # type: ignore[attr-defined]
    assert a.to_pandas().equals(base.to_pandas())  # type: ignore[attr-defined]
    assert any(f"{len(idx)} duplicate" in n for n in a.summary["notes"])


@settings(max_examples=12, deadline=None, derandomize=True)
@given(layout=st.sampled_from(LAYOUTS), seed=st.integers(0, 10_000), loss=st.sampled_from([0.0, 0.01, 0.1]),
       spikes=st.sampled_from(["none", "0.05:uniform:low=1ms,high=12ms"]), plant_buffer=st.sampled_from([1, 2, 64]),
       drift=st.sampled_from([-900.0, 0.0, 700.0]))
def test_counts_exact_on_random_runs(tmp_path_factory: pytest.TempPathFactory, layout: str, seed: int, loss: float,
                                     spikes: str, plant_buffer: int, drift: float) -> None:
    """Any layout, any seed, losses, spikes past two periods, buffers, drifts: every count the
    layout determines equals its definition on the truth; the others are null."""
    d = tmp_path_factory.mktemp("random")
    rig = d / "rig-in.toml"
    rig.write_text(rig_toml(layout))
    assert main(["simulate", str(rig), "--rounds", "600", "--seed", str(seed), "--loss", str(loss), "--spikes", spikes,
                 "--plant-buffer", str(plant_buffer), f"--drift-ppm={drift}", "--no-scope", "--out", str(d / "run"),
                 "--quiet"]) == 0
    r = d / "run"
    s = analyze(r / "plant.pcap", r / "controller.pcap", r / "rig.toml").summary
    want = Truth(r).counts()
    for name, value in s["counts"].items():
        assert value == (None if name in s["layout"]["unknown"] else want[name]), (name, value, want[name])


@pytest.mark.parametrize("with_seq", [False, True])
def test_every_none_yet_reply_is_an_empty_read(with_seq: bool) -> None:
    """Ticks before the first plant packet arrived: each sends a reply carrying no round, and
    each is an empty read (found by the random runs: the second one was not counted)."""
    from hiltime.timeline.rounds import join_replies
    from hiltime.timeline.select import Direction

    t = np.arange(5, dtype=np.int64) * TS
    rnd = np.array([-1, -1, -1, 0, 0], dtype=np.int64)
    seq = np.arange(5, dtype=np.int64) if with_seq else None
    bo = Direction("controller out", t, rnd, seq=seq)
    bd = Direction("plant in", t + 100_000, rnd.copy(), seq=None if seq is None else seq.copy())
    rep = join_replies(bo, bd, lambda x: x, TS)
    assert rep.stale.tolist() == [True, True, True, False, True]


@settings(max_examples=10, deadline=None, derandomize=True)
@given(layout=st.sampled_from(LAYOUTS), seed=st.integers(0, 10_000),
       stall=st.sampled_from([None, ("controller", "catch-up"), ("controller", "skip"), ("plant", "catch-up"),
                              ("plant", "skip")]),
       newest=st.booleans(), reorder=st.booleans(), overrun=st.booleans(), ctrl_buffer=st.sampled_from([1, 3]),
       plant_buffer=st.sampled_from([1, 64]))
def test_counts_exact_with_effects(tmp_path_factory: pytest.TempPathFactory, layout: str, seed: int,
                                   stall: tuple[str, str] | None, newest: bool, reorder: bool, overrun: bool,
                                   ctrl_buffer: int, plant_buffer: int) -> None:
    """The catalog's effects in any mix (stalls on either host, newest-packet reads, reordering
    on the wire, execution overruns), any layout: the counts stay exact."""
    from hiltime.model.effects import ExecOverrun, ReadPolicy, Reordering

    d = tmp_path_factory.mktemp("effects")
    rig_path = d / "rig.toml"
    rig_path.write_text(rig_toml(layout).replace("receive_buffer = 1\n", f"receive_buffer = {ctrl_buffer}\n")
                        .replace("receive_buffer = 64\n", f"receive_buffer = {plant_buffer}\n"))
    rig = load_rig(rig_path)
    effects: list[object] = []
    if stall is not None:
        effects.append(Stall(prob=0.004, length="uniform:low=8ms,high=40ms", host=stall[0], policy=stall[1]))
    if newest:
        effects.append(ReadPolicy(policy="newest", host="controller"))
    if reorder:
        effects.append(Reordering(direction="both"))
    if overrun:
        effects.append(ExecOverrun(prob=0.01, extra="uniform:low=1ms,high=4ms", host="controller"))
    cfg = ModelConfig.from_rig(rig, clock=ClockModel(offset_ns=0, drift_ppm=-300.0), controller_phase_ns=1_000_000,
                               delivery_fwd="gamma:min=75us,mean=300us,shape=1.5",
                               delivery_rev="gamma:min=75us,mean=300us,shape=1.5",
                               exec_controller="normal:mean=27us,std=1us", exec_plant="normal:mean=50us,std=5us",
                               loss_fwd=0.03, loss_rev=0.03, effects=tuple(effects))
    from hiltime.synth import SynthOptions

    simulate_to_dir(rig, cfg, 800, seed, d / "run", SynthOptions(scope=False), command="test")
    r = d / "run"
    s = analyze(r / "plant.pcap", r / "controller.pcap", r / "rig.toml").summary
    want = Truth(r).counts()
    for name, value in s["counts"].items():
        assert value == (None if name in s["layout"]["unknown"] else want[name]), (name, value, want[name])
