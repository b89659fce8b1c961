"""End to end on the real rig: `hiltime rig run` (two processes, namespaces, tcpdump) ->
captures -> `hiltime analyze` -> report.  The analyzer sees only the files; the rig's own
counters (its manifest) and its emulated clock are the truth."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hiltime.analysis import analyze
from hiltime.cli import main
from rig_noise import drift_resolution_ppm, scope_matchable_fraction
from test_rigrun_run import (  # the runs are shared with the rig's own tests
    DRIFT_RUN,
    SLIP_RUN,
    Run,
    shared_run,
)

pytestmark = pytest.mark.rig

#: Above this, the kernel's delivery time moved so much within the 4 s run that its drift is
#: not determined well enough to check the analyzer: skip (counted) with the figure.
DRIFT_RESOLUTION_MAX_PPM = 10.0


@pytest.fixture(scope="session")
def drift_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return shared_run(tmp_path_factory, "drift", *DRIFT_RUN)


@pytest.fixture(scope="session")
def slipping_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return shared_run(tmp_path_factory, "slip", *SLIP_RUN)


def _check_against_manifest(run: Run) -> dict:
    a = analyze(run.out / "plant.pcap", run.out / "controller.pcap", run.out / "rig.toml", run.out / "scope.csv")
    s = a.summary
    m = run.manifest["endpoints"]
    c = s["counts"]
    # every packet sent is accounted for: nothing is "unknown", and exactly the rounds after
    # the last one whose reply the plant applied are in flight (on the wire, or queued when the
    # captures stopped) -- the truth from the payload counters: the plant's last `consumed` is
    # the seq of the reply it applied, which carries the round it answered.  (A fixed bound,
    # the buffer depths + 3, failed with one core busy: a stall near the end leaves 16.)
    fates = s["fates"]
    assert fates.get("unknown", 0) == 0, fates
    round_of_seq = {seq: r for _, r, seq in run.c_sent}
    last_round, last_consumed = run.p_sent[-1][1], run.p_sent[-1][2]
    pending = last_round - round_of_seq[last_consumed]
    # ... less those of them a full buffer dropped (seen with a core busy: 1 of the last 8 rounds
    # dropped at the controller, so 7 in flight)
    after = a.rounds.loc[a.rounds["round"] > round_of_seq[last_consumed], "fate"].astype(str)
    assert set(after) <= {"in_flight", "outside_capture", "dropped_controller", "dropped_plant"}, after.value_counts()
    dropped_after = int(after.isin(["dropped_controller", "dropped_plant"]).sum())
    assert fates.get("in_flight", 0) + fates.get("outside_capture", 0) == pending - dropped_after, (fates, pending)
    assert sum(fates.values()) == s["rounds"]
    # the analyzer's counts, from the captures alone, equal the endpoints' own counters, but
    # for the packets that reached a host before its last send and were never used, which the
    # analyzer leaves in flight: whether a full buffer dropped them or they were still queued
    # when the run stopped is not in the captures (a last step may pop its packet long before
    # its send; seen with a core busy: the controller's last two, which it dropped)
    fate = dict(zip(a.rounds["round"].tolist(), a.rounds["fate"].astype(str).tolist(), strict=True))
    last_c, last_p = max(t for t, _, _ in run.c_sent), max(t for t, _, _ in run.p_sent)
    answered, consumed = {r for _, r, _ in run.c_sent}, {cs for _, _, cs in run.p_sent}
    unsettled_c = sum(1 for t, r, _ in run.c_recv if t < last_c and r not in answered and fate.get(r) == "in_flight")
    unsettled_p = sum(1 for t, r, sq in run.p_recv if t < last_p and sq not in consumed and fate.get(r) == "in_flight")
    assert 0 <= m["controller"]["app_drops"] - c["controller_buffer_drops"] <= unsettled_c, (
        c["controller_buffer_drops"], m["controller"]["app_drops"], unsettled_c)
    assert 0 <= m["plant"]["app_drops"] - c["plant_buffer_drops"] <= unsettled_p, (
        c["plant_buffer_drops"], m["plant"]["app_drops"], unsettled_p)
    # and the summary says so: its note bounds what the counts may miss
    note = " ".join(n for n in s["notes"] if n.startswith("at the end of the captures"))
    for host, missed in (("controller", m["controller"]["app_drops"] - c["controller_buffer_drops"]),
                         ("plant", m["plant"]["app_drops"] - c["plant_buffer_drops"])):
        said = re.search(rf"(\d+) round\(s\) reached the {host} before", note)
        assert missed <= (int(said.group(1)) if said else 0), (host, missed, note)
    # the controller sends nothing before its first packet, so its empty reads before that
    # tick leave no trace in any capture (seen: 59, after an OS freeze of 288 ms at the start):
    # they are the one part of its counter that the captures cannot give, and are left out
    silent = min(s for _, _, s in run.c_sent)
    assert c["controller_empty_reads"] == m["controller"]["empty_reads"] - silent
    assert c["plant_empty_reads"] == m["plant"]["empty_reads"]
    assert c["wire_loss_fwd"] == 0 and c["wire_loss_rev"] == 0
    return s


def test_drift_and_conservation_on_the_real_rig(drift_run: Run, tmp_path: Path) -> None:
    """The emulated clock is exact (``test_explicit_loopback_run``); what limits a drift
    estimate on veth is the kernel's delivery time, which switches between regimes
    (~1.5 us and ~17 us, more under load) for seconds at a time: the lower envelope the
    clock fit rests on moves by that shift, so over the run's duration D the drift is
    determined only to shift / D, and a shift half-way tilts a fitted line by up to 2 shift / D
    (seen with a core busy: shift / D 2.7-4.4 ppm, analyzer error 0.3-3.8 ppm).  The shift is
    measured in this run (true delays, through the declared clock)."""
    s = _check_against_manifest(drift_run)
    resolution, shifts = drift_resolution_ppm(drift_run, "min")
    if resolution > DRIFT_RESOLUTION_MAX_PPM:
        pytest.skip(f"delivery-time envelope moved {shifts} us in a 4 s run "
                    f"(drift resolution {resolution:.1f} ppm > {DRIFT_RESOLUTION_MAX_PPM} ppm): machine too loaded")
    err = s["clock"]["drift_ppm"] - 300.0
    assert abs(err) <= 2 * resolution + 0.5, (s["clock"]["drift_ppm"], resolution, shifts)
    assert abs(s["clock"]["offset_s"] - (-1.5e-3)) < 50e-6
    # pulses of ticks the OS held up may find no reply near them (a fixed 0.9 was the OS's
    # call): every pulse whose own reply is within the aligner's 50 us of the run's typical
    # lag is matched, but for those within 10 us of the tolerance's edge, which may fall either
    # side (the aligner's typical lag is not exactly the median; 0.9775 against 0.980 was seen
    # with a core busy), and one more
    matchable = scope_matchable_fraction(drift_run, 50_000)
    edge = scope_matchable_fraction(drift_run, 50_000, band_ns=10_000)
    n = drift_run.manifest["endpoints"]["controller"]["ticks"]
    assert s["exec_s"]["median"] is not None
    assert s["scope"]["matched_fraction"] >= matchable - edge - 1 / n, (s["scope"]["matched_fraction"], matchable, edge)
    # and the report renders from it
    html, js = tmp_path / "r.html", tmp_path / "s.json"
    assert main(["analyze", str(drift_run.out), "--html", str(html), "--json", str(js), "--quiet"]) == 0
    assert html.stat().st_size > 50_000
    assert json.loads(js.read_text())["rounds"] == s["rounds"]


def test_buffers_overflow_and_run_empty_as_the_rig_counted(slipping_run: Run) -> None:
    s = _check_against_manifest(slipping_run)
    assert s["counts"]["plant_buffer_drops"] > 0
    assert abs(s["clock"]["drift_ppm"] - 20000.0) < 5.0
