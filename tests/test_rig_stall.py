"""`hiltime rig run --stall`: a real process stall injected into a real run.

Truth: the ticks the seed picks (:func:`hiltime.rigrun.stall_ticks`), and each stall's start
and end as the endpoint measured them (the manifest).  Checked against the captures, read
back with scapy: the stall lies inside the host's send gap, its missed ticks follow it back
to back.  Only orderings and the requested length are asserted, which no load can break: a
busy machine makes a stall longer or a send later, never the other way round."""

from __future__ import annotations

import numpy as np
import pytest

from hiltime.rigrun import StallSpec, stall_ticks
from test_rigrun_run import T_S, Run, shared_run

pytestmark = [pytest.mark.rig, pytest.mark.slow, pytest.mark.xdist_group("rigrun")]

LENGTH_NS = 40_000_000  # 8 sample times: well clear of the catch-up burst and of load stalls
PROB = 0.005
SEED = 2


@pytest.fixture(scope="session")
def stall_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return shared_run(tmp_path_factory, "stall", "--duration", "8", "--seed", str(SEED), "--drift-ppm", "100",
                      "--stall", f"plant:{PROB}:40ms", "--stall", f"controller:{PROB}:40ms")


def _sends(run: Run, host: str) -> dict[int, int]:
    """Capture time of each tick's send on ``host``: plant round -> t, controller seq -> t."""
    if host == "plant":
        return {r: t for t, r, _ in run.p_sent}
    return {s: t for t, _, s in run.c_sent}


@pytest.mark.parametrize("host", ["plant", "controller"])
def test_stalls_are_the_ticks_asked_for(stall_run: Run, host: str) -> None:
    st = stall_run.manifest["stalls"]
    assert st["policy"] == "catch-up"
    assert {"host": host, "probability": PROB, "length_ns": LENGTH_NS, "policy": "catch-up"} in st["requested"]
    mine = [d for d in st["injected"] if d["host"] == host]
    n_ticks = stall_run.manifest["endpoints"][host]["ticks"]
    expect = stall_ticks(StallSpec(host, PROB, LENGTH_NS), n_ticks, SEED)
    assert [d["tick"] for d in mine] == expect.tolist() and len(mine) >= 2
    assert all(d["length_ns"] >= LENGTH_NS and d["end_ns"] - d["start_ns"] == d["length_ns"] for d in mine)
    # the endpoint's own lateness shows them
    assert stall_run.manifest["endpoints"][host]["tick"]["lateness_max_ns"] >= LENGTH_NS


@pytest.mark.parametrize("host", ["plant", "controller"])
def test_each_stall_is_a_send_gap_in_the_capture(stall_run: Run, host: str) -> None:
    sends = _sends(stall_run, host)
    mine = [d for d in stall_run.manifest["stalls"]["injected"] if d["host"] == host]
    checked = 0
    for d in mine:
        k = d["tick"]
        if k - 1 not in sends or k not in sends:
            continue  # the controller sends nothing before its first packet
        # tick k-1's datagram left before the stall began, tick k's after it ended: the stall
        # is inside the send gap, which is at least the stall's length
        assert sends[k - 1] <= d["start_ns"] and sends[k] >= d["end_ns"], (d, sends[k - 1], sends[k])
        assert sends[k] - sends[k - 1] >= d["length_ns"]
        # catch-up: the ticks whose deadlines fell inside the stall are sent after it, back to
        # back (median gap well under a sample time), and the period resumes afterwards
        missed = [j for j in range(k + 1, k + LENGTH_NS // T_S) if j in sends]
        assert missed and all(sends[j] >= d["end_ns"] for j in missed)
        assert np.median(np.diff([sends[k]] + [sends[j] for j in missed])) < T_S / 4
        checked += 1
    assert checked >= 2


def test_unstalled_host_keeps_its_period(stall_run: Run) -> None:
    # the stalled plant's rounds keep their numbers: none is skipped (catch-up, not skip)
    rounds = [r for _, r, _ in stall_run.p_sent]
    assert rounds == list(range(len(rounds)))
    assert abs(len(rounds) - 8_000_000_000 // T_S) <= 3
