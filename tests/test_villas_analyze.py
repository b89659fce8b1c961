"""The analyzer on VILLASnode pairs (``hiltime simulate rigs/villas-loopback.toml``), against the simulation's truth.

The plant sends one VILLAS binary sample per round (sequence = round, origin timestamp =
its tick); the controller, a looped-back VILLASnode path, forwards the sample it used
(sequence and origin kept) and sends nothing before its first sample.  The same model run
is also written with a raw profile: the two encodings must give the same timeline, and each
the truth: timestamps exact, delays within 2 us, every count exact, the drift within
0.05 ppm, and the origin timestamps' one-way delays (the sender's clock) within 2 us.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.io.capture import read_capture
from hiltime.io.villas import decode_capture
from test_layouts import Truth

ROOT = Path(__file__).resolve().parents[1]
COMMON = ["--rounds", "4000", "--drift-ppm", "45", "--seed", "7", "--loss", "0.01", "--offset", "0.21",
          "--sample-time", "0.004", "--phase", "0.00014"]
CASES = {"villas": ["rigs/villas-loopback.toml", *COMMON], "raw": ["rigs/loopback.toml", *COMMON]}
END_MARGIN = 12
TIMES = ("t_PO", "t_PD", "t_BO", "t_BD")


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {}
    for name, args in CASES.items():
        d = tmp_path_factory.mktemp(name)
        assert main(["simulate", str(ROOT / args[0]), *args[1:], "--out", str(d), "--force", "--quiet"]) == 0
        out[name] = d
    return out


@pytest.fixture(scope="module")
def analyses(pairs: dict[str, Path]) -> dict[str, object]:
    return {k: analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml") for k, d in pairs.items()}


def test_the_pair_holds_the_samples_the_model_sent(pairs: dict[str, Path]) -> None:
    """Each capture's samples, decoded, are the model's rounds and the ones each reply used,
    with the origin timestamp of the plant's tick (on the capture's epoch)."""
    d = pairs["villas"]
    t = pd.read_parquet(d / "truth.parquet")
    c = pd.read_parquet(d / "truth_ticks.parquet")
    epoch = json.loads((d / "truth.json").read_text())["epoch_start_ns"]
    cap = read_capture(d / "controller.pcap")
    s = decode_capture(cap)
    fwd = cap.dport[s.record] == 12001
    assert s.sequence[fwd].tolist() == t["round"][~t.fwd_lost].tolist()
    assert s.origin_ns[fwd].tolist() == (t["t_PI"][~t.fwd_lost] + epoch).tolist()
    used = c.round_used[c.round_used >= 0].to_numpy()  # nothing sent before the first sample
    assert s.sequence[~fwd].tolist() == used.tolist()
    assert s.origin_ns[~fwd].tolist() == (t["t_PI"].to_numpy()[used] + epoch).tolist()
    assert set(s.version.tolist()) == {2} and set(s.type.tolist()) == {0}


def test_same_timeline_as_the_raw_encoding_of_the_same_run(analyses: dict[str, object]) -> None:
    v = analyses["villas"].to_pandas()  # type: ignore[attr-defined]
    r = analyses["raw"].to_pandas()  # type: ignore[attr-defined]
    assert v["round"].tolist() == r["round"].tolist()
    for col in TIMES:
        assert v[col].astype(str).tolist() == r[col].astype(str).tolist(), col
    # the clock fits differ by the raw run's replies before the first sample (a VILLAS path sends none)
    for col in ("T_d", "D_q1"):
        diff = v[col].astype("float64").to_numpy() - r[col].astype("float64").to_numpy()
        assert np.array_equal(np.isnan(diff), v[col].isna().to_numpy()) and np.nanmax(np.abs(diff)) <= 5, col
    sv, sr = analyses["villas"].summary, analyses["raw"].summary  # type: ignore[attr-defined]
    assert sv["clock"]["drift_ppm"] == pytest.approx(sr["clock"]["drift_ppm"], abs=1e-3)


def test_pair_against_the_truth(pairs: dict[str, Path], analyses: dict[str, object]) -> None:
    d, a = pairs["villas"], analyses["villas"]
    truth = Truth(d)
    t, c = truth.r, truth.c
    df = a.to_pandas()  # type: ignore[attr-defined]
    assert df["round"].tolist() == t["round"].tolist()
    body = slice(0, len(t) - END_MARGIN)
    for name in TIMES:
        v = t[name].to_numpy()
        want = np.where(v >= 0, v + truth.epoch, np.nan)[body]
        got = df[name].astype("float64").to_numpy()[body]
        both = ~np.isnan(want)
        assert np.array_equal(got[both], want[both]), name
    td = df["T_d"].astype("float64").to_numpy() - np.where(t["T_d"] >= 0, t["T_d"], np.nan)
    assert np.nanmax(np.abs(td)) < 2_000
    s = a.summary  # type: ignore[attr-defined]
    assert s["warnings"] == []
    assert abs(s["clock"]["drift_ppm"] - 45.0) < 0.05
    want = truth.counts()
    for q in ("plant_buffer_drops", "plant_empty_reads"):  # no 'consumed' in a VILLAS sample: unknown, with the reason
        want[q] = None
    # the path's silent ticks before its first sample are in no capture: not counted
    silent = (c.round_used < 0).to_numpy()
    send = c.t_BO_true.to_numpy()
    in_window = (send >= truth.plant_cov[0]) & (send <= truth.plant_cov[1] - 4 * truth.ts)
    assert silent.sum() >= 1
    assert silent.sum() >= 1  # (the case has one: the controller ticks before the first sample arrives)
    want["controller_empty_reads"] -= int((c["empty"].to_numpy() & silent).sum())
    want["wire_loss_rev"] -= int((c.rev_lost.to_numpy() & silent & in_window).sum())
    assert s["counts"] == want
    assert min(v for v in want.values() if v is not None) >= 10, want  # hard enough to mean something
    assert s["protocol"]["name"] == "villas"


def _stats(v: np.ndarray) -> dict[str, float]:
    f = v.astype(np.float64) / 1e9
    return {"median": float(np.median(f)), "p99": float(np.percentile(f, 99)), "max": float(f.max())}


def test_origin_timestamps_give_the_one_way_delay_on_the_senders_clock(pairs: dict[str, Path],
                                                                       analyses: dict[str, object]) -> None:
    """Arrival at the controller host minus origin, on the plant's clock: the truth's plant
    execution (origin at the tick, send after it) plus the forward delivery, within 2 us; the
    plant's send latency and the echo's round trip (both on the plant's clock alone) exact."""
    truth = Truth(pairs["villas"])
    t, c = truth.r, truth.c
    o = analyses["villas"].summary["protocol"]["origin"]  # type: ignore[attr-defined]
    arrived = ~t.fwd_lost.to_numpy()
    one_way = (t.t_PO + t.d_fwd - t.t_PI).to_numpy()[arrived]
    assert o["rounds"] == int(arrived.sum())
    for k, want in _stats(one_way).items():
        assert o["one_way_s"][k] == pytest.approx(want, abs=2e-6), k
    # uncorrected (as VILLASnode's own stats would show it): the controller's clock as read, offset and drift in it
    assert o["one_way_uncorrected_s"] == pytest.approx(_stats((t.t_PD - t.t_PI).to_numpy()[arrived]), abs=1e-9)
    assert o["send_s"] == pytest.approx(_stats((t.t_PO - t.t_PI).to_numpy()), abs=1e-9)
    got = (~c.rev_lost & (c.round_used >= 0)).to_numpy()
    rtt = c.arrival_true.to_numpy()[got] - t.t_PI.to_numpy()[c.round_used.to_numpy()[got]]
    assert o["echoed"] is True
    assert o["echo_round_trip_s"] == pytest.approx(_stats(rtt), abs=1e-9)


def test_origin_timestamp_as_the_round_key(pairs: dict[str, Path], analyses: dict[str, object], tmp_path: Path) -> None:
    """``round = { field = "ts_origin" }``: the origin over the sample time keys the same rounds (the
    plant ticks on its sample time), offset by the epoch's rounds: the same timeline."""
    d = pairs["villas"]
    text = (d / "rig.toml").read_text()
    assert text.count('field = "sequence", unit = "count"') == 2
    rig = tmp_path / "origin.toml"
    rig.write_text(text.replace('field = "sequence", unit = "count"', 'field = "ts_origin", unit = "ns"'))
    a = analyze(d / "plant.pcap", d / "controller.pcap", rig)
    v, o = analyses["villas"].to_pandas(), a.to_pandas()  # type: ignore[attr-defined]
    epoch_rounds = json.loads((d / "truth.json").read_text())["epoch_start_ns"] // 4_000_000
    assert (o["round"] - epoch_rounds).tolist() == v["round"].tolist()
    for col in (*TIMES, "T_d", "D_q1", "fate"):
        assert o[col].astype(str).tolist() == v[col].astype(str).tolist(), col
    assert a.summary["counts"] == analyses["villas"].summary["counts"]  # type: ignore[attr-defined]
