"""`hiltime rig run --stall`: a real process stall injected into a real run.

Truth: the ticks the seed picks (:func:`hiltime.rigrun.stall_ticks`), and each stall's start
and end as the endpoint measured them (the manifest).  Checked against the captures, read
back with scapy: the stall lies inside the host's send gap, its missed ticks follow it back
to back.  Only orderings and the requested length are asserted, which no load can break: a
busy machine makes a stall longer or a send later, never the other way round.  Then
`hiltime diagnose` on the run names `stall` on each host, with that host's stall length (the
two hosts stall for different lengths, so a swapped host cannot pass)."""

from __future__ import annotations

import numpy as np
import pytest

from hiltime.fitting import diagnose, load_measurement
from hiltime.fitting.stalls import controller_stalls, plant_stalls
from hiltime.rigrun import StallSpec, stall_ticks
from test_rigrun_run import T_S, Run, shared_run

pytestmark = [pytest.mark.rig, pytest.mark.slow, pytest.mark.xdist_group("rigrun")]

#: 8 and ~5 sample times: well clear of the catch-up burst, and told apart from each other
LENGTH_NS = {"plant": 40_000_000, "controller": 24_000_000}
PROB = 0.005
SEED = 2


@pytest.fixture(scope="session")
def stall_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return shared_run(tmp_path_factory, "stall", "--duration", "8", "--seed", str(SEED), "--drift-ppm", "100",
                      "--stall", f"plant:{PROB}:40ms", "--stall", f"controller:{PROB}:24ms")


def _sends(run: Run, host: str) -> dict[int, int]:
    """Capture time of each tick's send on ``host``: plant round -> t, controller seq -> t."""
    if host == "plant":
        return {r: t for t, r, _ in run.p_sent}
    return {s: t for t, _, s in run.c_sent}


@pytest.mark.parametrize("host", ["plant", "controller"])
def test_stalls_are_the_ticks_asked_for(stall_run: Run, host: str) -> None:
    st = stall_run.manifest["stalls"]
    assert st["policy"] == "catch-up"
    assert {"host": host, "probability": PROB, "length_ns": LENGTH_NS[host], "policy": "catch-up"} in st["requested"]
    mine = [d for d in st["injected"] if d["host"] == host]
    n_ticks = stall_run.manifest["endpoints"][host]["ticks"]
    expect = stall_ticks(StallSpec(host, PROB, LENGTH_NS[host]), n_ticks, SEED)
    assert [d["tick"] for d in mine] == expect.tolist() and len(mine) >= 2
    assert all(d["length_ns"] >= LENGTH_NS[host] and d["end_ns"] - d["start_ns"] == d["length_ns"] for d in mine)
    # the endpoint's own lateness shows them
    assert stall_run.manifest["endpoints"][host]["tick"]["lateness_max_ns"] >= LENGTH_NS[host]


@pytest.mark.parametrize("host", ["plant", "controller"])
def test_each_stall_is_a_send_gap_in_the_capture(stall_run: Run, host: str) -> None:
    sends = _sends(stall_run, host)
    mine = [d for d in stall_run.manifest["stalls"]["injected"] if d["host"] == host]
    checked = 0
    lengthened = []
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
        missed = [j for j in range(k + 1, k + LENGTH_NS[host] // T_S) if j in sends]
        assert missed and all(sends[j] >= d["end_ns"] for j in missed)
        gaps = np.diff([sends[k]] + [sends[j] for j in missed])
        if d["length_ns"] - LENGTH_NS[host] > T_S:
            # the machine stopped the process around the injected stall too (its measured length
            # is a sample time over the one asked for), and its catch-up then runs at the
            # machine's pace: seen with a core busy, 24 ms asked, 42.7 ms stalled, then the missed
            # ticks sent 8.3 and 7.7 ms apart
            lengthened.append(f"tick {k}: {d['length_ns'] / 1e6:.1f} ms, then {np.round(gaps / 1e6, 1).tolist()} ms")
            continue
        assert np.median(gaps) < T_S / 4, (d, gaps)
        checked += 1
    if checked < 2 and lengthened:
        pytest.skip(f"machine too loaded: {len(lengthened)} of the {host}'s stalls lengthened by more than a sample "
                    f"time, {checked} left to judge the catch-up by ({'; '.join(lengthened)})")
    assert checked >= 2


def test_unstalled_host_keeps_its_period(stall_run: Run) -> None:
    # the stalled plant's rounds keep their numbers: none is skipped (catch-up, not skip)
    rounds = [r for _, r, _ in stall_run.p_sent]
    assert rounds == list(range(len(rounds)))
    assert abs(len(rounds) - 8_000_000_000 // T_S) <= 3


def test_diagnose_names_the_stall_with_its_host(stall_run: Run) -> None:
    m = load_measurement(stall_run.out)
    led = diagnose(m)
    print(led.text())
    per_host: dict[str, dict] = {}
    for step in led.steps:
        if step.effect == "stall":
            p = step.params
            per_host.update({"plant": p["plant"], "controller": p["controller"]} if p["host"] == "both" else {p["host"]: p})
    assert set(per_host) == {"plant", "controller"}, [s.effect for s in led.steps]
    injected = stall_run.manifest["stalls"]["injected"]
    for host, p in per_host.items():
        assert p["policy"] == "catch-up"
        mine = [d for d in injected if d["host"] == host]
        # the load may add stalls of its own (seen: 15 read where 9 were injected, with a core
        # busy), never remove one; the longest is at least this host's own injected length
        assert p["stalls"] >= len(mine), (host, p)
        assert p["length_max_ns"] >= LENGTH_NS[host] - 500_000, (host, p)
    # each injected stall, read from the captures at its tick with its length (also one that
    # starts 12 ticks after another: find_stalls once read such a pair as a skip of 3 ticks
    # and misplaced every later stall, see test_stalls_rig_shapes.py)
    # The length read is the tick's lateness: at least the stall (less the detector's on-time
    # base, an execution time, < 0.5 ms), at most the lateness of the send that followed it in
    # the capture, against the tick's deadline in that capture's time base (the controller's
    # deadlines are exactly T_s apart in its emulated clock, from t_ref + offset).
    found = {"plant": dict(plant_stalls(m)[0].events), "controller": dict(controller_stalls(m).events)}
    st, cc = stall_run.manifest["start"], stall_run.manifest["controller_clock"]
    grid0 = {"plant": st["plant_t0_monotonic_ns"] + st["realtime_minus_monotonic_ns"],
             "controller": cc["t_ref_ns"] + cc["offset_ns"]}
    checked = 0
    for host in ("plant", "controller"):
        sends = _sends(stall_run, host)
        for d in injected:
            k = d["tick"]
            if d["host"] != host or k not in sends:
                continue
            if k not in found[host]:
                # under load the OS may have stopped the process just before the injected stall
                # (seen: VM freezes of 60-300 ms with a core busy): the two are then one stall,
                # read at the earlier tick, that must still cover this one
                before = [g for g in found[host] if g < k and g * T_S + found[host][g] >= k * T_S]
                assert before, (host, d, sorted(found[host]))
                continue
            got = found[host][k]
            send_late = sends[k] - (grid0[host] + k * T_S)
            assert d["length_ns"] - 500_000 <= got <= send_late + 500_000, (host, d, got, send_late)
            checked += 1
    assert checked >= 6
