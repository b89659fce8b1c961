"""The real rig in MAVLink mode (``hiltime rig run rigs/px4-hil.toml --mode mavlink``), UDP and TCP.

Each run is read twice: by the analyzer (through ``hiltime.io.mavlink`` / ``io.tcp``) and,
for the truth, by pymavlink from the packets tcpdump wrote (UDP datagrams by scapy; the
TCP stream as the receiver got it).  The analyzer's counts must equal the endpoints' own
counters, and the drift the emulated clock's within what this run's delivery-time noise
allows (tests/rig_noise.py: measured in the same run, from the true delays).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.rig import load_rig
from rig_noise import delivery_shift_ns, drift_resolution_ppm
from test_rigrun_run import SOCKET_BUFFER, _shared_root, read_udp, rig_lock

pytestmark = pytest.mark.rig

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "rigs" / "px4-hil.toml"
DRIFT = 150.0
DRIFT_RESOLUTION_MAX_PPM = 10.0


def _unwrap8(seq: list[int]) -> list[int]:
    out, base, last = [], 0, None
    for s in seq:
        if last is not None and s < last - 128:
            base += 256
        out.append(base + s)
        last = s
    return out


class MavRun:
    """A MAVLink rig run as pymavlink reads it: (t, round, seq) per HIL message, each direction, each capture."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.manifest = json.loads((out / "manifest.json").read_text())
        rig = load_rig(out / "rig.toml")
        self.ts_us = rig.sample_time_ns // 1000
        pp = rig.plant.port
        p = read_udp(out / "plant.pcap")
        c = read_udp(out / "controller.pcap")
        replies = self._messages([r for r in p if r[2] != pp], "HIL_ACTUATOR_CONTROLS")
        self.p_sent, self.p_recv = self._side(self._messages([r for r in p if r[2] == pp], "HIL_SENSOR")), self._side(replies)
        self.c_recv = self._side(self._messages([r for r in c if r[2] == pp], "HIL_SENSOR"))
        self.c_sent = self._side(self._messages([r for r in c if r[2] != pp], "HIL_ACTUATOR_CONTROLS"))
        # (arrival in the plant's capture, the reply's time_usec in us) of every reply
        self.p_recv_stamps = [(t, us) for t, us, _ in replies]

    @staticmethod
    def _messages(records: list[tuple[int, str, int, bytes]], name: str) -> list[tuple[int, int, int]]:
        """(t, time_usec, 8-bit seq) of every ``name`` message in ``records``."""
        parser = mav.MAVLink(None)
        return [(t, m.time_usec, m.get_seq()) for t, _, _, payload in records
                for m in parser.parse_buffer(payload) or [] if m.get_type() == name]

    def _side(self, rows: list[tuple[int, int, int]]) -> list[tuple[int, int, int]]:
        """(t, round, unwrapped seq) of :meth:`_messages`' rows."""
        seqs = _unwrap8([s for _, _, s in rows])
        return [(t, us // self.ts_us, s) for (t, us, _), s in zip(rows, seqs, strict=True)]


def board_floor_resolution_ppm(run: MavRun) -> tuple[float, float]:
    """How far the floor of the replies' one-way delay (board time stamp to arrival in the plant's
    capture, the declared drift taken out) moved in the run: ``(shift / duration in ppm, shift in us)``.

    That floor (the lowest delay in each quarter of the run) is what the board-clock estimate
    fits a line under; it holds the control step between the stamp and the send, whose shortest
    duration moves with the load (seen in 16 saved runs: 1-15 us in most, 75-160 us in three,
    one of them with a core busy), so no drift read from it can be better than ``shift / duration``.
    """
    a = np.array(run.p_recv_stamps, dtype=np.int64)
    rate = 1 + run.manifest["controller_clock"]["drift_ppm"] * 1e-6
    floor = a[:, 0] - a[:, 1] * 1e3 / rate
    duration_s = run.manifest["duration_ns"] / 1e9
    shift_ns = delivery_shift_ns((a[:, 0] - a[0, 0]) / 1e9, floor, "min", window_s=duration_s / 4)
    return shift_ns / 1e3 / duration_s, shift_ns / 1e3


def _run(factory: pytest.TempPathFactory, name: str, *extra: str) -> Path:
    out = _shared_root(factory) / f"rigrun-mavlink-{name}"
    with rig_lock(factory):
        if not (out / "manifest.json").exists():
            assert main(["rig", "run", str(PX4), "--mode", "mavlink", "--out", str(out), "--force", "--duration", "4",
                         f"--drift-ppm={DRIFT}", "--clock-offset=-1ms", *SOCKET_BUFFER, *extra]) == 0
    return out


def _counts_as_the_endpoints_counted(out: Path) -> dict:
    m = json.loads((out / "manifest.json").read_text())
    s = analyze(out / "plant.pcap", out / "controller.pcap", out / "rig.toml").summary
    ep = m["endpoints"]
    assert s["warnings"] == []
    # without lockstep, messages that came while a step computed may or may not have been read
    # (the analyzer says how many: 0 with lockstep, where the replies carry their round)
    unsure = [int(n.split(": ")[1].split()[0]) for n in s["notes"] if n.startswith("replies without lockstep:")]
    slack = unsure[0] if unsure else 0
    # and the messages that reached the controller before its last send and were never answered
    # are left in flight, dropped or still queued (seen with a core busy: a 38 ms stall before the
    # last tick, then the plant's last 8 messages in one drain at a full 1-slot buffer, 8 drops)
    said = re.search(r"(\d+) round\(s\) reached the controller before", " ".join(s["notes"]))
    edge = int(said.group(1)) if said else 0
    assert -slack <= ep["controller"]["app_drops"] - s["counts"]["controller_buffer_drops"] <= slack + edge, (
        s["counts"], ep["controller"], s["notes"])
    # the controller sends nothing before its first sensor message (nor on a last empty tick): those
    # empty reads leave no trace in any capture (the endpoint counts them; seen: 2, and 5 where the
    # plant's first 11 messages came in one burst after a stall at the start)
    seen = ep["controller"]["empty_reads"] - ep["controller"]["empty_reads_unsent"]
    assert -slack <= seen - s["counts"]["controller_empty_reads"] <= slack, (s["counts"], ep["controller"])
    assert s["counts"]["wire_loss_fwd"] == 0 and s["counts"]["wire_loss_rev"] == 0
    assert s["fates"].get("unknown", 0) == 0
    assert s["rounds"] == ep["plant"]["sent"]
    return s


def test_mavlink_udp_without_lockstep(tmp_path_factory: pytest.TempPathFactory) -> None:
    out = _run(tmp_path_factory, "udp")
    s = _counts_as_the_endpoints_counted(out)
    run = MavRun(out)
    assert len(run.p_sent) == run.manifest["endpoints"]["plant"]["sent"]
    resolution, shifts = drift_resolution_ppm(run, "min")
    if resolution > DRIFT_RESOLUTION_MAX_PPM:
        pytest.skip(f"delivery-time envelope moved {shifts} us in a 4 s run "
                    f"(drift resolution {resolution:.1f} ppm > {DRIFT_RESOLUTION_MAX_PPM} ppm): machine too loaded")
    assert abs(s["clock"]["drift_ppm"] - DRIFT) <= 2 * resolution + 0.5, (s["clock"], resolution)
    # the board clock in the replies (no lockstep): a third estimate, from the packets and the
    # plant's capture alone.  Its envelope is one-way and includes the control step, so it is
    # held to how far that floor moved in this run (a fixed +10 ppm failed on a busy core: 128.9
    # for 150, its floor moved 75 us over the 4 s run, 18.7 ppm)
    assert s["protocol"]["lockstep"] is False
    board, board_shift = board_floor_resolution_ppm(run)
    assert abs(s["protocol"]["board_clock"]["drift_ppm"] - DRIFT) <= 2 * max(board, resolution) + 0.5, (
        s["protocol"], board_shift)


# (once an xfail: 96 controller buffer drops in the captures against the endpoint's 122, when a
# 2 KiB snap length cut one ~100 ms stall's frames in one segment; since the 16 KiB snap length
# it passed in every run, CI's and ~100 ms stalls included)
def test_mavlink_tcp_lockstep(tmp_path_factory: pytest.TempPathFactory) -> None:
    out = _run(tmp_path_factory, "tcp", "--transport", "tcp", "--lockstep")
    notes = analyze(out / "plant.pcap", out / "controller.pcap", out / "rig.toml").summary["notes"]
    assert not any("gap" in n for n in notes), notes  # no segment cut by the snap length
    s = _counts_as_the_endpoints_counted(out)
    assert s["protocol"]["lockstep"] is True
    # every HIL_SENSOR the plant sent is in its capture's reassembled stream, one round each
    assert s["rounds"] == json.loads((out / "manifest.json").read_text())["endpoints"]["plant"]["sent"]
