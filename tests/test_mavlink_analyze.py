"""The analyzer on MAVLink HIL pairs (``hiltime simulate rigs/px4-hil.toml``), against the simulation's truth.

The same model run (same seed and parameters) is also written with a raw profile of the
same sample time: the analyzer must find the same timeline in both (two payload
encodings, one truth), and each against the truth: timestamps exact, delays within
2 us, every count exact, the drift within 0.05 ppm.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.timeline.protocol import board_clock
from hiltime.timeline.select import Direction
from test_layouts import Truth

ROOT = Path(__file__).resolve().parents[1]
COMMON = ["--rounds", "4000", "--drift-ppm", "45", "--seed", "7", "--loss", "0.01", "--offset", "0.21",
          "--sample-time", "0.004"]
CASES = {
    "mavlink": ["rigs/px4-hil.toml", *COMMON],
    "raw": ["rigs/loopback.toml", *COMMON],
    "no-lockstep": ["rigs/px4-hil.toml", *COMMON, "--no-lockstep"],
}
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


def test_the_pair_is_mavlink_as_pymavlink_reads_it(pairs: dict[str, Path]) -> None:
    from pymavlink.dialects.v20 import common as mav

    from hiltime.io.capture import read_capture

    cap = read_capture(pairs["mavlink"] / "controller.pcap")
    parser = mav.MAVLink(None)
    names: dict[str, int] = {}
    rig_ports = {4560, 14560}
    for i in range(len(cap)):
        if {int(cap.sport[i]), int(cap.dport[i])} != rig_ports:
            continue  # the background traffic (DNS, NTP ...) beside the rig's
        for m in parser.parse_buffer(cap.payload(i)) or []:
            names[m.get_type()] = names.get(m.get_type(), 0) + 1
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                assert m.flags & 1 and m.get_srcSystem() == 1 and m.get_srcComponent() == 1
    truth = json.loads((pairs["mavlink"] / "truth.json").read_text())["counts"]
    assert names == {"HIL_SENSOR": truth["controller_rig_fwd"], "HIL_ACTUATOR_CONTROLS": truth["controller_rig_rev"]}


def test_same_timeline_as_the_raw_encoding_of_the_same_run(analyses: dict[str, object]) -> None:
    m = analyses["mavlink"].to_pandas()  # type: ignore[attr-defined]
    r = analyses["raw"].to_pandas()  # type: ignore[attr-defined]
    # the simulator's time starts one sample time in: MAVLink round k+1 is raw round k
    assert (m["round"].to_numpy() - 1).tolist() == r["round"].tolist()
    for col in (*TIMES, "T_d", "D_q1"):  # (fates differ: no "consumed" in MAVLink, so "delivered", not "applied")
        assert m[col].astype(str).tolist() == r[col].astype(str).tolist(), col
    sm, sr = analyses["mavlink"].summary, analyses["raw"].summary  # type: ignore[attr-defined]
    assert sm["clock"]["drift_ppm"] == pytest.approx(sr["clock"]["drift_ppm"], abs=1e-9)


def _check_against_truth(d: Path, a: object) -> None:
    t = pd.read_parquet(d / "truth.parquet")
    epoch = json.loads((d / "truth.json").read_text())["epoch_start_ns"]
    df = a.to_pandas()  # type: ignore[attr-defined]
    assert (df["round"].to_numpy() - 1).tolist() == t["round"].tolist()
    body = slice(0, len(t) - END_MARGIN)
    for name in TIMES:
        v = t[name].to_numpy()
        want = np.where(v >= 0, v + epoch, np.nan)[body]
        got = df[name].astype("float64").to_numpy()[body]
        both = ~np.isnan(want)
        assert np.array_equal(got[both], want[both]), name
    td = df["T_d"].astype("float64").to_numpy() - np.where(t["T_d"] >= 0, t["T_d"], np.nan)
    assert np.nanmax(np.abs(td)) < 2_000
    s = a.summary  # type: ignore[attr-defined]
    assert abs(s["clock"]["drift_ppm"] - 45.0) < 0.05
    want_counts = Truth(d).counts()
    for q in ("plant_buffer_drops", "plant_empty_reads"):  # no 'consumed' in MAVLink HIL: unknown, with the reason
        want_counts[q] = None
    assert s["counts"] == want_counts
    assert any("plant_buffer_drops" in n and "consumed" in n for n in s["notes"])


def test_lockstep_pair_against_the_truth(pairs: dict[str, Path], analyses: dict[str, object]) -> None:
    _check_against_truth(pairs["mavlink"], analyses["mavlink"])


def test_pair_without_lockstep_against_the_truth(pairs: dict[str, Path], analyses: dict[str, object]) -> None:
    _check_against_truth(pairs["no-lockstep"], analyses["no-lockstep"])
    s = analyses["no-lockstep"].summary  # type: ignore[attr-defined]
    assert any("no lockstep" in n for n in s["notes"])


def test_board_clock_is_a_third_clock_estimate(analyses: dict[str, object]) -> None:
    """Without lockstep the replies' time_usec is the board's clock: its drift against the
    plant's capture, from the packets, agrees with the truth (us-quantized stamps: 0.1 ppm)."""
    s = analyses["no-lockstep"].summary  # type: ignore[attr-defined]
    assert s["protocol"]["lockstep"] is False
    board = s["protocol"]["board_clock"]
    assert board["pairs"] > 3500 and abs(board["drift_ppm"] - 45.0) < 0.1
    locked = analyses["mavlink"].summary["protocol"]  # type: ignore[attr-defined]
    assert locked["lockstep"] is True
    assert locked["board_clock"]["drift_ppm"] is None and "lockstep" in locked["board_clock"]["unknown"]


# the drift's error bound per shipped run (the target): 0.002 ppm seen over UDP, 0.033 ppm
# over TCP (0.076 ppm before the clock fit dropped a drift change the envelope puts at 0.06 ppm:
# window minima that moved with the machine's load, bent to +-0.5 ppm by the refinement)
SHIPPED = [("rig-mavlink-udp", 0.05), ("rig-mavlink-tcp", 0.05)]


@pytest.mark.parametrize(("name", "drift_tol"), SHIPPED)
def test_shipped_rig_capture_against_its_manifest(name: str, drift_tol: float) -> None:
    """captures/rig-mavlink-* (``hiltime rig run rigs/px4-hil.toml --mode mavlink --lockstep``,
    UDP and ``--transport tcp``, see each manifest): the counts equal the endpoints' own
    counters, the drift and offset are the emulated clock's, and the flight stack's
    TIMESYNC/HEARTBEAT frames on the same link are counted, not taken for replies."""
    from hiltime.rigrun.mavbehave import TIMESYNC_EVERY

    d = ROOT / "captures" / name
    m = json.loads((d / "manifest.json").read_text())
    a = analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml")
    s = a.summary
    ep = m["endpoints"]
    assert s["warnings"] == []
    assert s["counts"]["controller_buffer_drops"] == ep["controller"]["app_drops"]
    assert s["counts"]["controller_empty_reads"] == ep["controller"]["empty_reads"]
    assert s["counts"]["wire_loss_fwd"] == 0 and s["counts"]["wire_loss_rev"] == 0
    assert s["rounds"] == ep["plant"]["sent"]
    assert m["mavlink"]["transport"] == name.rsplit("-", 1)[1] == a.rig.messages.transport  # type: ignore[union-attr]
    assert abs(s["clock"]["drift_ppm"] - m["controller_clock"]["drift_ppm"]) < drift_tol
    assert len(a.clock.segments) == 1  # the emulated clock's drift is constant: no drift change claimed  # type: ignore[union-attr]
    assert abs(s["clock"]["offset_s"] - m["controller_clock"]["offset_ns"] / 1e9) < 5e-6
    assert s["protocol"]["lockstep"] is True
    # the flight stack's own TIMESYNC estimate: within the bound its round trips allow (seen:
    # +15.6 ppm over UDP, -43 ppm over TCP, against bounds of 168 and 295 ppm)
    sync = s["protocol"]["timesync"]
    assert sync["exchanges"] >= 20 and sync["used"] >= sync["exchanges"] // 2
    assert abs(sync["minus_capture_drift_ppm"]) <= sync["resolution_ppm"], sync
    assert abs(sync["drift_ppm"] - s["clock"]["drift_ppm"]) == pytest.approx(abs(sync["minus_capture_drift_ppm"]))
    requests = -(-ep["controller"]["ticks"] // TIMESYNC_EVERY)  # ticks 0, 250, ... that had a reply
    other = [n for n in s["notes"] if n.startswith("controller out:") and "other MAVLink" in n]
    assert other and f"TIMESYNC 1/1 x{requests}" in other[0] and f"HEARTBEAT 1/1 x{requests}" in other[0]


def test_board_clock_holds_under_stalls() -> None:
    """A real rig run (``rig run --mode mavlink``, no lockstep, emulated board clock +150 ppm,
    exact by construction) made while both cores were stalled 60-150 ms at random by a
    SCHED_FIFO 99 spinner, as the CI machine stalls: the replies' ``time_usec`` against their
    arrival in the plant's capture.  Whole quarter-seconds of replies never reach the delay
    floor (the first one, and those a stall covers, sit 90-190 us above it): a regression of
    window minima read 176.5 ppm; the lower envelope is the floor's line."""
    data = np.load(Path(__file__).parent / "data" / "board-clock-under-stalls.npz")
    arrival, board = data["arrival_plant_ns"], data["board_time_ns"]
    bd = Direction(name="controller->plant", ts_ns=arrival, round=np.arange(arrival.size, dtype=np.int64),
                   stamp_ns=board, lockstep=False)
    got = board_clock(bd)
    assert got["pairs"] == 1000
    assert abs(float(got["drift_ppm"]) - 150.0) < 0.5, got  # type: ignore[arg-type]
