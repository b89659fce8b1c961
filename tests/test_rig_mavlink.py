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
import numpy.typing as npt
import pytest
from pymavlink.dialects.v20 import common as mav
from scipy.optimize import linprog

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.rig import load_rig
from rig_noise import drift_resolution_ppm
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
        sent_replies = self._messages([r for r in c if r[2] != pp], "HIL_ACTUATOR_CONTROLS")
        self.c_sent = self._side(sent_replies)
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


def lower_envelope_slope_ppm(t_ns: npt.NDArray[np.int64], y_ns: npt.NDArray[np.int64]) -> float:
    """Slope (ppm) of the line under every ``(t, y)`` with the largest sum: the one-way delay
    floor's lean as a lower-envelope clock fit sees it (scipy's LP, independent of hiltime's)."""
    x, y = (t_ns - t_ns[0]) / 1e9, (y_ns - y_ns[0]) / 1e3  # s, us: slope in us/s = ppm
    res = linprog([-x.size, -x.sum()], A_ub=np.c_[np.ones_like(x), x], b_ub=y, bounds=[(None, None)] * 2)
    assert res.status == 0, res.message
    return float(res.x[1])


def stamp_lean_ppm(stamps: list[tuple[int, int]]) -> float:
    """The lower envelope's slope (ppm) of capture time minus ``time_usec`` over capture time."""
    a = np.array(stamps, dtype=np.int64)
    return lower_envelope_slope_ppm(a[:, 0], a[:, 0] - a[:, 1] * 1000)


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
    # and the messages the kernel stamped (as the capture shows them) before a step's read had
    # drained the socket but queued to it only after: the read missed them, which no capture
    # shows; the endpoint counts them (seen with a core busy: 1, captured 42 us before the
    # step's scope edge, the analyzer's drops and empty reads one short with no unsure message)
    slack = (unsure[0] if unsure else 0) + (ep["controller"]["late_to_read"] or 0)  # None: TCP, not measured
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
    # plant's capture alone.  It is the lower envelope of (arrival - stamp): first the same
    # envelope fitted by scipy's LP to the stamps pymavlink reads, then the drift
    assert s["protocol"]["lockstep"] is False
    floor_lean = stamp_lean_ppm(run.p_recv_stamps)  # board against plant clock
    board = s["protocol"]["board_clock"]["drift_ppm"]
    # a board clock fast by d (ppm) against the plant's: the floor falls d us per second
    assert abs(-floor_lean - board) <= 0.05, (floor_lean, board)
    # that floor is (send - stamp) + delivery, which the OS leans as it loads the machine (seen
    # with a core busy: the step's shortest intervals 14.8 us longer at the end of a 4 s run,
    # 7.7 ppm): the estimate is the declared drift less the lean of the same floor with the
    # declared drift taken out of the stamps, which holds only if the rig's board clock runs at
    # it (20 saved runs, idle to ~100 ms stalls: errors -2.7..+2.1 ppm, the lean within 0.0011;
    # a bound from the control step's lean alone missed by 0.01 ppm on a busy core)
    a = np.array(run.p_recv_stamps, dtype=np.int64)
    undrifted = np.round(a[:, 1] * 1000 / (1 + DRIFT * 1e-6)).astype(np.int64)
    true_lean = lower_envelope_slope_ppm(a[:, 0], a[:, 0] - undrifted)
    assert abs(board - DRIFT + true_lean) <= 0.01, (s["protocol"], true_lean)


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
