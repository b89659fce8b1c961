"""End-to-end runs of ``hiltime rig run``: real processes, namespaces, tcpdump.

The truth: the captures (read back with scapy and with ``tcpdump -r``), the
requested drift / delay / loss, and the process table after a SIGINT.
In namespaces where allowed (root), loopback where refused.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
import scapy.layers.inet  # noqa: F401  (registers Ether/IP/UDP for the reader)
import scapy.layers.l2  # noqa: F401
from scapy.layers.inet import IP, UDP
from scapy.utils import PcapReader
from scipy.stats import theilslopes

from hiltime.cli import main
from hiltime.rig import load_rig
from hiltime.rigrun import EmulatedClock, RigRunConfig, run_rig
from hiltime.rigrun.netns import netem_available
from hiltime.rigrun.pcaptime import pcap_timestamps
from rig_noise import drift_resolution_ppm, tick_lateness_ns

pytestmark = [pytest.mark.rig, pytest.mark.xdist_group("rigrun")]

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "rigs" / "loopback.toml"
T_S = 5_000_000
QUAD_PROFILE = """\
name = "quad-test"
sample_time = 0.005

[plant]
address = "127.0.0.1"
port = 25100
receive_buffer = 8

[controller]
address = "127.0.0.1"
port = 25101
receive_buffer = 1

[payload.plant_to_controller]
size = 72                        # round, consumed, 8 sensor doubles
round = { offset = 0, type = "u32" }
consumed = { offset = 4, type = "u32" }

[payload.controller_to_plant]
size = 40                        # round, seq, 4 rotor speeds
round = { offset = 0, type = "u32" }
seq = { offset = 4, type = "u32" }
"""


#: The shared runs (one per session, whichever test asks first; test_rig_e2e.py uses them too).
#: A socket buffer of 256 KiB (the kernel caps it at rmem_max) in front of the declared FIFOs:
#: with the default 16 KiB a stall of ~170 ms -- the OS gives such stalls with a core busy --
#: overflows the socket, and a kernel drop is a loss that neither the declared FIFO nor the
#: captures account for (the FIFO replay and the buffer counts then disagree for a reason
#: that is not under test).
SOCKET_BUFFER = ("--socket-buffer", "262144")
DRIFT_RUN = ("--duration", "4", "--drift-ppm", "300", "--clock-offset=-1.5ms", *SOCKET_BUFFER)
SLIP_RUN = ("--duration", "4", "--drift-ppm", "20000", *SOCKET_BUFFER)


def read_udp(path: Path) -> list[tuple[int, str, int, bytes]]:
    """(t_ns, src address, src port, payload) of every UDP frame."""
    out = []
    with PcapReader(str(path)) as reader:
        for pkt in reader:
            if UDP in pkt:
                out.append((int(pkt.time * 10**9), pkt[IP].src, int(pkt[UDP].sport), bytes(pkt[UDP].payload)))
    return out


def tcpdump_count(path: Path) -> int:
    res = subprocess.run(["tcpdump", "-r", str(path), "-n", "-q"], capture_output=True, text=True, check=True)
    return sum(1 for line in res.stdout.splitlines() if line.strip())


def u32(payload: bytes, offset: int) -> int:
    return int(np.frombuffer(payload, "<u4", 1, offset)[0])


class Run:
    def __init__(self, out: Path) -> None:
        self.out = out
        self.manifest = json.loads((out / "manifest.json").read_text())
        self.rig = load_rig(out / "rig.toml")
        self.plant = read_udp(out / "plant.pcap")
        self.ctrl = read_udp(out / "controller.pcap")
        pp, cp = self.rig.plant.port, self.rig.controller.port
        self.p_sent = [(t, u32(p, 0), u32(p, 4)) for t, _, sp, p in self.plant if sp == pp]  # (t, round, consumed)
        self.p_recv = [(t, u32(p, 0), u32(p, 4)) for t, _, sp, p in self.plant if sp == cp]  # (t, round, seq)
        self.c_recv = [(t, u32(p, 0), u32(p, 4)) for t, _, sp, p in self.ctrl if sp == pp]
        self.c_sent = [(t, u32(p, 0), u32(p, 4)) for t, _, sp, p in self.ctrl if sp == cp]


def rig_run(out: Path, *extra: str) -> Run:
    rc = main(["rig", "run", str(LOOPBACK), "--out", str(out), *extra])
    assert rc == 0
    return Run(out)


def _shared_root(factory: pytest.TempPathFactory) -> Path:
    base = factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # common to all workers


@contextmanager
def rig_lock(factory: pytest.TempPathFactory) -> Iterator[None]:
    """One rig run at a time across xdist workers (they would disturb each other's timing)."""
    with open(_shared_root(factory) / "rigrun.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


def shared_run(factory: pytest.TempPathFactory, name: str, *extra: str) -> Run:
    """A run made once per test session, whichever worker asks first."""
    out = _shared_root(factory) / f"rigrun-{name}"
    with rig_lock(factory):
        if not (out / "manifest.json").exists():
            rig_run(out, "--force", *extra)
    return Run(out)


@pytest.fixture(scope="session")
def drift_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return shared_run(tmp_path_factory, "drift", *DRIFT_RUN)


def test_pcaps_read_back(drift_run: Run):
    for name, records in (("plant", drift_run.plant), ("controller", drift_run.ctrl)):
        n = tcpdump_count(drift_run.out / f"{name}.pcap")
        assert n == len(records) == drift_run.manifest["pcap_records"][name]
        assert drift_run.manifest["tcpdump"][name]["captured"] == n
    assert drift_run.p_sent and drift_run.p_recv and drift_run.c_recv and drift_run.c_sent


def test_plant_sends_one_packet_per_sample_time(drift_run: Run):
    n = len(drift_run.p_sent)
    assert abs(n - 4_000_000_000 // T_S) <= 3
    missing = sorted(set(range(drift_run.manifest["endpoints"]["plant"]["sent"])) - {r for _, r, _ in drift_run.p_sent})
    assert n == drift_run.manifest["endpoints"]["plant"]["sent"], (missing, drift_run.manifest["tcpdump"])
    # the period over half the run (each send against the one n/2 later): a send the OS held up
    # moves only the pairs it is in (the median of the gaps between neighbours did not hold with
    # a core busy: gaps of 4.97, 4.88, 5.08, 4.90, 5.10 ms ... around a 5 ms period, median 4.970)
    t = np.array([t for t, _, _ in drift_run.p_sent], dtype=np.int64)
    lag = t.size // 2
    assert abs(np.median(t[lag:] - t[:-lag]) / lag - T_S) < 1_000


def test_payload_counters_consecutive(drift_run: Run):
    rounds = [r for _, r, _ in drift_run.p_sent]
    assert rounds == list(range(len(rounds)))
    seqs = np.array([s for _, _, s in drift_run.c_sent])
    assert (np.diff(seqs) == 1).all()
    # the plant saw the controller's replies in order, none duplicated
    seen = np.array([s for _, _, s in drift_run.p_recv])
    assert (np.diff(seen) > 0).all()


def replay_fifo(arrival_t: list[int], arrival_id: list[int], tick_t: list[int], capacity: int,
                observed: list[int | None] | None = None, drops: list[int] | None = None,
                resync: npt.NDArray[np.bool_] | None = None) -> list[int | None]:
    """What a drop-tail FIFO of ``capacity`` pops (or holds, after an empty read) at each tick.

    With ``observed`` (what the endpoint really popped per tick, None = unknown), the replay
    is put back in step after a disagreement at the ticks ``resync`` allows (default: all;
    the check allows it where an arrival fell within the tick, and after OS stalls): a
    datagram that arrives while a tick is under way (between the endpoint's drain and the send
    that timestamps the tick) may count for either tick, and with a standing full FIFO (after a
    stall's catch-up burst) one such datagram would otherwise shift every later pop by one.
    Arrival ids must increase in arrival order (rounds, seqs).  ``drops`` (a list) receives
    the number of arrivals that found the FIFO full.
    """
    fifo: deque[int] = deque()
    held: int | None = None
    out: list[int | None] = []
    if drops is not None:
        drops[:] = [0]
    i = 0
    for k, t in enumerate(tick_t):
        while i < len(arrival_t) and arrival_t[i] < t:
            if len(fifo) < capacity:
                fifo.append(arrival_id[i])
            elif drops is not None:
                drops[0] += 1
            i += 1
        if fifo:
            held = fifo.popleft()
        out.append(held)
        real = observed[k] if observed is not None and (resync is None or resync[k]) else None
        if real is not None and held is not None and real != held:
            if real < held:  # the endpoint is one behind: what we popped is still queued there
                fifo.appendleft(held)
                while len(fifo) > capacity:
                    fifo.pop()
            while fifo and fifo[0] <= real:
                fifo.popleft()
            held = real
    return out


#: ticks after an OS stall in which the FIFO replay may be put back in step
DISTURBED_AFTER = 50


def check_fifo_replay(run: Run, min_agree: float) -> None:
    """Replies and ``consumed`` agree with a replay of the captures through the declared FIFOs:
    in at least ``min_agree`` of the ticks, and where not, off by one or two datagrams (one
    that arrived during the tick) -- except just after an OS stall of that host, measured in its
    tick times, where the captures' order of arrivals and ticks is not the endpoint's.
    Latest-wins or another depth would be off by more, and for long."""
    # controller: ticks from the scope (its clock, like its capture); reply at tick k has seq k
    zero = run.manifest["scope"]["zero_local_ns"]
    rows = [line.split(",") for line in (run.out / "scope.csv").read_text().splitlines()[2::2]]
    ticks = [round(float(t) * 1e9) + zero for t, _ in rows]
    replies = {s: r for _, r, s in run.c_sent}
    observed = [replies.get(k) for k in range(len(ticks))]
    drops = [0]
    arrivals = [t for t, _, _ in run.c_recv]
    amb = ambiguous_ticks(ticks, arrivals, run, "controller")
    expect = replay_fifo(arrivals, [r for _, r, _ in run.c_recv], ticks, run.rig.controller.receive_buffer,
                         observed, drops, disturbed_ticks(ticks) | amb)
    assert any(e is not None for e in expect)  # (the first ticks may find nothing: a stall at the start)
    _check_agreement(observed, expect, ticks, min_agree, "controller",
                     drops[0], run.manifest["endpoints"]["controller"]["app_drops"], amb)
    # plant: consumed = seq of the reply its FIFO gave at the tick (held after an empty read)
    none = 0xFFFFFFFF
    assert run.p_sent[0][2] == none
    consumed: list[int | None] = [None if c == none else c for _, _, c in run.p_sent]
    sends = [t for t, _, _ in run.p_sent]
    arrivals = [t for t, _, _ in run.p_recv]
    amb = ambiguous_ticks(sends, arrivals, run, "plant")
    expect_p = replay_fifo(arrivals, [s for _, _, s in run.p_recv], sends, run.rig.plant.receive_buffer,
                           consumed, drops, disturbed_ticks(sends) | amb)
    _check_agreement(consumed, expect_p, sends, min_agree, "plant",
                     drops[0], run.manifest["endpoints"]["plant"]["app_drops"], amb)


def disturbed_ticks(tick_t: list[int], after: int = DISTURBED_AFTER) -> npt.NDArray[np.bool_]:
    """Ticks an OS stall disturbed: it shows in the host's tick times as a long gap or as a
    catch-up burst (ticks back to back); the ticks in it and the ``after`` ones after it."""
    gaps = np.diff(np.asarray(tick_t, dtype=np.int64))
    odd = np.flatnonzero((gaps > 1.5 * T_S) | (gaps < T_S / 4)) + 1
    out = np.zeros(len(tick_t) + after + 1, dtype=bool)
    for k in odd.tolist():
        out[k - 1:k + after + 1] = True
    return out[: len(tick_t)]


def ambiguous_ticks(tick_t: list[int], arrival_t: list[int], run: Run, role: str) -> npt.NDArray[np.bool_]:
    """Ticks with an arrival within the tick's own execution: from its wake-up (the run's grid:
    the tick's lateness, measured from the tick times of this run) to the timestamp that stands
    for it, and twice the endpoint's median step (at least 200 us) before that.  Whether the
    endpoint's drain saw such an arrival is not in the captures.  (With a core busy the OS holds
    an endpoint between drain and send for hundreds of us now and then: 5.6 % of the slipping
    run's replay disagreed, each at a tick held up like that, against a 2 % allowance.)"""
    window = max(2 * run.manifest["endpoints"][role]["tick"]["exec_p50_ns"], 200_000)
    t = np.asarray(tick_t, dtype=np.int64)
    a = np.asarray(arrival_t, dtype=np.int64)
    held = tick_lateness_ns(t, T_S)
    return np.searchsorted(a, t, side="left") > np.searchsorted(a, t - window - held, side="left")


def _check_agreement(observed: list[int | None], expect: list[int | None], tick_t: list[int],
                     min_agree: float, who: str, replay_drops: int, app_drops: int,
                     ambiguous: npt.NDArray[np.bool_]) -> None:
    """``min_agree`` of the ticks agree, not counting a disagreement by one datagram at a tick
    with an arrival during its execution (:func:`ambiguous_ticks`: the OS's holding of the
    endpoint in this run, measured, not a fixed allowance), and counting a run of ticks off by
    the same amount once; none is off by more than two outside the ticks an OS stall
    disturbed; the drops are the endpoint's.  (Another depth or latest-wins is off by more
    than two, or drops tens more or fewer.)"""
    disturbed = disturbed_ticks(tick_t)
    ks = [k for k, (o, e) in enumerate(zip(observed, expect, strict=True)) if e is not None and o is not None]
    off = {k: observed[k] - expect[k] for k in ks if observed[k] != expect[k]}  # type: ignore[operator]
    explained = {k for k, d in off.items() if ambiguous[k] and abs(d) == 1}
    # one datagram the endpoint saw at the other tick shifts every later pop by one while a
    # queue stands (the replay is put back in step only where the captures allow it): a run of
    # ticks off by the same amount is one disagreement (seen with the CI machine's ~100 ms
    # stalls: one such shift at a tick outside the ambiguous windows lasted 30 ticks)
    unexplained = [k for k in sorted(set(off) - explained) if off.get(k - 1) != off[k]]
    assert ks and 1 - len(unexplained) / len(ks) >= min_agree, (
        who, len(unexplained), len(explained), len(ks), [(k, off[k]) for k in unexplained][:20])
    far = {k: d for k, d in off.items() if abs(d) > 2 and not disturbed[k]}
    assert not far, (who, far)
    # and the declared depth drops what the endpoint dropped: each disagreement (a datagram
    # counted at the other tick) may move one drop; another depth drops tens more or fewer
    shifts = [k for k in sorted(off) if off.get(k - 1) != off[k]]
    assert abs(replay_drops - app_drops) <= len(shifts) + 2, (who, replay_drops, app_drops, len(shifts))


def test_echo_follows_the_declared_receive_buffers(drift_run: Run):
    # >= 98%: on a loaded machine a process can be descheduled between its wake-up and its
    # drain, so a datagram captured just after the tick started may still be popped at it.
    # After an OS stall the replay is put back in step (a standing full FIFO after a catch-up
    # burst turned one such datagram into 200 ticks off by one, with a core busy), and a run of
    # ticks off by the same amount counts once (the CI machine: 30 ticks after one shift).
    # Checked on 14 saved real runs (idle, one core busy, ~100 ms stalls): the declared depths
    # pass all; on the 7 slipping runs depth 4 (plant) fails all 7, depth 16 fails 5 and depth
    # 2 (controller) 1; on the drift runs, where little is dropped, they fail 5, 5 and 1.
    check_fifo_replay(drift_run, 0.98)


@pytest.fixture(scope="session")
def slipping_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    # the controller 2 % fast: it slips a whole period every 50 ticks, so the plant's FIFO (8)
    # fills up and overflows, and the controller reads its FIFO (1) empty now and then
    return shared_run(tmp_path_factory, "slip", *SLIP_RUN)


def test_receive_buffers_overflow_and_empty_as_declared(slipping_run: Run):
    m = slipping_run.manifest["endpoints"]
    assert m["plant"]["fifo_max_occupancy"] == 8 and m["plant"]["app_drops"] > 0
    assert m["controller"]["empty_reads"] >= 10
    # the plant's consumed lags the newest reply by up to the FIFO depth: latest-wins would fail this
    # (over the whole run: stalls let the FIFO run down now and then, and one near the end left the
    # last 50 sends lagging by 2-3, under ~100 ms stalls)
    check_fifo_replay(slipping_run, 0.98)
    assert max(_consumed_lags(slipping_run)) >= 5


def _consumed_lags(run: Run) -> list[int]:
    """Per plant send after the first reply: the newest reply's seq the plant had received, less
    the seq of the reply it applied."""
    recv = sorted(run.p_recv)
    lags, i, newest = [], 0, -1
    for t, _, consumed in sorted(run.p_sent):
        while i < len(recv) and recv[i][0] < t:
            newest = max(newest, recv[i][2])
            i += 1
        if newest >= 0 and consumed != 0xFFFFFFFF:
            lags.append(newest - consumed)
    return lags


def test_tcpdump_drops_zero_and_manifest(drift_run: Run):
    m = drift_run.manifest
    assert m["tcpdump"]["plant"]["dropped_by_kernel"] == 0
    assert m["tcpdump"]["controller"]["dropped_by_kernel"] == 0
    assert m["mode"] == "echo"
    assert m["network"]["kind"] in ("veth", "loopback")
    if os.geteuid() == 0:
        assert m["network"]["kind"] == "veth"
    assert m["impairment"]["engine"] == "none"
    assert m["controller_clock"]["drift_ppm"] == 300.0 and m["controller_clock"]["offset_ns"] == -1_500_000
    for role in ("plant", "controller"):
        ep = m["endpoints"][role]
        assert ep["ticks"] == ep["tick"]["ticks"] > 700
        assert ep["tick"]["lateness_max_ns"] >= ep["tick"]["lateness_p99_ns"] >= ep["tick"]["lateness_p50_ns"] >= 0
        assert ep["kernel_drops_rxq_ovfl"] == 0 and ep["sched"]["policy"] in ("SCHED_FIFO", "SCHED_OTHER")
    assert m["endpoints"]["controller"]["fifo_capacity"] == 1 and m["endpoints"]["plant"]["fifo_capacity"] == 8
    assert "--drift-ppm=300.0" in m["command_line"]
    assert {"hiltime", "python", "tcpdump", "kernel"} <= set(m["versions"])
    addrs = (drift_run.rig.plant.address, drift_run.rig.controller.address)
    assert addrs == (m["network"]["plant_address"], m["network"]["controller_address"])
    assert {a for _, a, _, _ in drift_run.plant} == set(addrs)


def test_controller_capture_follows_emulated_drift(drift_run: Run):
    """Independent of the analyzer: Theil-Sen slopes of matched timestamps.  The rig's clock
    is exact (``test_explicit_loopback_run``); on veth the slopes also carry the change of the
    kernel's delivery time over the run (regimes ~1.5 us and ~17 us that last seconds, more
    under load: 5.9 ppm was seen with one core busy), so they are checked to what that change
    allows: the range of per-window median delays over the duration (the resolution), twice
    that for a shift half-way through the run (seen: 5.2 ppm off at a resolution of 4.7)."""
    # matched packets, controller timestamp against plant timestamp, in both directions
    # (the mean of the two slopes cancels slow changes of the real delivery time, as NTP does)
    plant_t = {r: t for t, r, _ in drift_run.p_sent}
    pairs = np.array([(plant_t[r], t) for t, r, _ in drift_run.c_recv if r in plant_t], dtype=np.int64)
    ctrl_t = {s: t for t, _, s in drift_run.c_sent}
    back = np.array([(t, ctrl_t[s]) for t, _, s in drift_run.p_recv if s in ctrl_t], dtype=np.int64)
    assert len(pairs) > 700 and len(back) > 700
    x = (pairs[:, 0] - pairs[0, 0]).astype(np.float64)
    y = (pairs[:, 1] - pairs[0, 0]).astype(np.float64)
    # Theil-Sen: robust to the delivery outliers a loaded machine produces
    slope, intercept = theilslopes(y, x)[:2]
    slope_back = theilslopes((back[:, 1] - back[0, 0]).astype(np.float64), (back[:, 0] - back[0, 0]).astype(np.float64))[0]
    resolution, shifts = drift_resolution_ppm(drift_run, "median")
    if resolution > 10.0:
        pytest.skip(f"median delivery time moved {shifts} us in a 4 s run "
                    f"(drift resolution {resolution:.1f} ppm > 10 ppm): machine too loaded")
    tol = 2 * resolution + 0.5
    for sl in (slope, slope_back, (slope + slope_back) / 2):
        assert abs((sl - 1) * 1e6 - 300.0) <= tol, ((slope - 1) * 1e6, (slope_back - 1) * 1e6, shifts)
    # offset -1.5 ms at the controller's first deadline, plus a delivery of some microseconds
    t_ref = drift_run.manifest["controller_clock"]["t_ref_ns"]
    offset_at_ref = intercept + (slope - 1) * (t_ref - pairs[0, 0])
    assert -1_500_000 < offset_at_ref < -1_500_000 + 300_000


def test_scope_csv_in_controller_clock(drift_run: Run):
    lines = (drift_run.out / "scope.csv").read_text().splitlines()
    assert lines[0] == "Time [s],Channel 0" and lines[1] == "0.000000000,0"
    rows = [line.split(",") for line in lines[1:]]
    assert all(len(t.split(".")[1]) == 9 for t, _ in rows)
    ticks = drift_run.manifest["endpoints"]["controller"]["ticks"]
    assert len(rows) == 2 * ticks + 1
    t = np.array([round(float(a) * 1e9) for a, _ in rows[1:]], dtype=np.int64)
    levels = [int(b) for _, b in rows[1:]]
    assert levels == [1, 0] * ticks and (np.diff(t) > 0).all()
    starts, ends = t[0::2], t[1::2]
    # one step every T_s of the controller's clock (the system-time period is 1.5 us shorter)
    slope = theilslopes(starts.astype(np.float64), np.arange(starts.size))[0]  # robust to late ticks
    assert abs(slope - T_S) < 200
    # each reply leaves during its step: scope zero + edge times bracket the capture timestamp
    zero = drift_run.manifest["scope"]["zero_local_ns"]
    send_t = np.array([ts for ts, _, _ in drift_run.c_sent]) - zero
    k = np.searchsorted(starts, send_t) - 1
    inside = (k >= 0) & (send_t <= ends[np.clip(k, 0, None)])
    assert inside.mean() > 0.99


@pytest.fixture(scope="session")
def impaired_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    if os.geteuid() != 0:
        pytest.skip("impairment needs network namespaces (root)")
    return shared_run(tmp_path_factory, "impaired", "--duration", "3", "--impair", "delay=1ms,jitter=0.1ms,loss=5%,seed=3")


def test_impairment_engine_is_the_one_the_kernel_allows(impaired_run: Run):
    m = impaired_run.manifest
    has_netem, _ = netem_available()
    assert m["impairment"]["engine"] == ("netem" if has_netem else "userspace-bridge")
    assert m["network"]["kind"] == ("veth+netem" if has_netem else "veth+bridge")
    if not has_netem:
        assert any("netem" in n for n in m["notes"])


def _requested_holds(seed: int, direction: int, frames: int, delay_ns: int, jitter_ns: int,
                     loss: float) -> list[int | None]:
    """The hold the bridge drew for each frame of a direction, in the order it received them
    (None: lost): one generator per direction seeded ``[seed, direction]``, per frame a uniform
    draw against the loss, then a normal one for the jitter (the documented model, written here
    again rather than taken from hiltime)."""
    rng = np.random.default_rng([seed, direction])
    out: list[int | None] = []
    for _ in range(frames):
        if loss > 0 and rng.random() < loss:
            out.append(None)
        else:
            out.append(max(delay_ns + (int(round(rng.normal(0.0, jitter_ns))) if jitter_ns else 0), 0))
    return out


def _beyond_hold(sent: list[tuple[int, int, int]], arrived: dict[int, int], key: int,
                 holds: list[int | None]) -> npt.NDArray[np.int64]:
    """Per datagram that arrived: its delay less the hold drawn for it (ns)."""
    at = {x[key]: (x[0], h) for x, h in zip(sent, holds, strict=True)}
    return np.array([t - at[k][0] - (at[k][1] or 0) for k, t in arrived.items()], dtype=np.int64)


def test_impairment_adds_requested_delay(impaired_run: Run):
    m = impaired_run.manifest["impairment"]
    bridge = m["bridge"]
    q = {p: bridge.get(f"release_lateness_p{p}_ns", 0) for p in (25, 50, 75)} if bridge else {25: 0, 50: 0, 75: 0}
    if q[75] > 500_000:
        pytest.skip(f"machine too loaded: the impairment bridge released half its frames late by "
                    f"{q[25] / 1e3:.0f}-{q[75] / 1e3:.0f} us (p25-p75, > 500 us), the size of the jitter under test")
    if bridge is None:  # netem: the kernel draws the delays; their distribution is what can be checked
        plant_t = {r: t for t, r, _ in impaired_run.p_sent}
        ctrl_t = {s: t for t, _, s in impaired_run.c_sent}
        fwd = np.array([t - plant_t[r] for t, r, _ in impaired_run.c_recv if r in plant_t])
        back = np.array([t - ctrl_t[s] for t, _, s in impaired_run.p_recv if s in ctrl_t])
        for d in (fwd, back):
            assert len(d) > 450
            assert abs(np.median(d) - 1_000_000) < 300_000
            assert 0.5 * 134_900 < np.subtract(*np.percentile(d, [75, 25])) < 1.5 * 134_900
        return
    # The userspace bridge: its draws are known frame by frame (the seed is in the manifest), so
    # each frame's delay is checked against its own requested hold.  The frames the draws lose
    # are exactly the ones missing at the receiver; the rest arrive their hold plus the path's own
    # latency, never earlier (a hold skipped, doubled or drawn anew is off by 0.1-1 ms for
    # most frames; at least half arrive within 0.5 ms of their hold).  A shared VM stops
    # the bridge or the kernel's delivery for up to tens of ms now and then (seen with a core
    # busy: the path's latency 25 us at the median, 89 us at p75, 10 ms at p99, where the bridge's
    # own release lateness was 4 us at p75), which widened the delays' IQR to 211 us against the
    # requested 135: the lateness falls on some frames, not on the distribution's width.
    for direction, (sent, recv, key, name) in enumerate(((impaired_run.p_sent, impaired_run.c_recv, 1, "a_to_b"),
                                                         (impaired_run.c_sent, impaired_run.p_recv, 2, "b_to_a"))):
        st = bridge["directions"][name]
        assert st["udp_received"] == len(sent), st
        sent_at = {x[key]: x[0] for x in sent}
        arrived = {x[key]: x[0] for x in recv if x[key] in sent_at}
        # a frame that is not a datagram (an IPv6 router solicitation at link-up: seen once in
        # ~10 runs) took its draws too, at a place the captures do not show: the one place where
        # the draws lose exactly the datagrams the receiver lacks
        draws = _requested_holds(m["seed"], direction, st["received"], m["delay_ns"], m["jitter_ns"], m["loss"])
        strays = st["received"] - st["udp_received"]
        assert 0 <= strays <= 1, st
        lost = set(sent_at) - set(arrived)
        fits = [draws[:p] + draws[p + 1:] for p in (range(len(draws)) if strays else [len(draws)])]
        fits = [h for h in fits if {x[key] for x, v in zip(sent, h, strict=True) if v is None} == lost]
        assert fits, (name, sorted(lost))
        # of those places, the stray frame's is the one after which no datagram came early (past
        # it, every later hold is one draw off: ~0.1 ms early for about half of them)
        holds, extra = max(((h, _beyond_hold(sent, arrived, key, h)) for h in fits), key=lambda he: int(he[1].min()))
        drawn = np.array([h for h in holds if h is not None], dtype=np.int64)
        assert len(drawn) > 450
        assert abs(drawn.mean() - 1_000_000) < 20_000  # 5 standard errors of the mean of ~570 draws
        assert 0.8 * 134_900 < np.subtract(*np.percentile(drawn, [75, 25])) < 1.2 * 134_900
        assert extra.min() > -10_000, (name, np.percentile(extra, [0, 1, 50]))
        assert np.median(extra) < 500_000, (name, np.percentile(extra, [1, 25, 50, 75, 99]), q)


def test_impairment_loss_matches_counts(impaired_run: Run):
    m = impaired_run.manifest
    sent = len(impaired_run.p_sent)
    arrived = len(impaired_run.c_recv)
    assert 0.02 < 1 - arrived / sent < 0.09
    bridge = m["impairment"]["bridge"]
    if bridge is not None:
        assert bridge["directions"]["a_to_b"]["udp_forwarded"] == arrived
        assert bridge["directions"]["a_to_b"]["udp_received"] == sent
        assert bridge["directions"]["b_to_a"]["udp_forwarded"] == len(impaired_run.p_recv)


def _time_then_payload(rec: tuple[int, str, int, bytes]) -> tuple[int, bytes]:
    return rec[0], rec[3]


def test_explicit_loopback_run(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory):
    pid = os.getpid()  # addresses of our own in 127/8, so parallel runs on lo never collide
    a, b = f"127.{(pid >> 8) & 255}.{pid & 255}.1", f"127.{(pid >> 8) & 255}.{pid & 255}.2"
    rig = load_rig(LOOPBACK)
    rig = replace(rig, plant=replace(rig.plant, address=a), controller=replace(rig.controller, address=b))
    (tmp_path / "lo.toml").write_text(rig.to_toml())
    out = tmp_path / "lo"
    cfg = RigRunConfig(rig_path=tmp_path / "lo.toml", out=out, duration_ns=2_000_000_000, network="loopback",
                       drift_ppm=300.0, clock_offset_ns=-1_500_000)
    with rig_lock(tmp_path_factory):
        result = run_rig(cfg, verbose=False)
    assert (result.network_kind, result.impairment_engine) == ("loopback", "none")
    assert set(result.files) == {"rig.toml", "plant.pcap", "controller.pcap", "scope.csv", "manifest.json"}
    table = result.to_pandas()
    assert list(table.index) == ["plant", "controller"]
    assert table.loc["plant", "sent"] == result.endpoints["plant"]["sent"] and table["lateness_p99_ns"].ge(0).all()
    assert (table["tcpdump_dropped_by_kernel"] == 0).all()
    run = Run(out)
    assert run.manifest["network"]["kind"] == "loopback"
    assert (run.rig.plant.address, run.rig.controller.address) == (a, b)
    assert abs(len(run.p_sent) - 400) <= 3 and [r for _, r, _ in run.p_sent] == list(range(len(run.p_sent)))
    # both captures are on lo: the same frames with the same kernel timestamps, so the
    # controller's capture must be exactly the declared clock of the plant's -- whatever the
    # load did to the endpoints' ticks (the emulated clock is exact by construction)
    # (in time order: the two tcpdumps may take a send and a reply of the same moment, made on two
    # CPUs, in either order -- seen once with a core busy)
    assert len(run.plant) == len(run.ctrl)
    assert [p for *_, p in sorted(run.plant, key=_time_then_payload)] == [p for *_, p in sorted(run.ctrl, key=_time_then_payload)]
    cc = run.manifest["controller_clock"]
    clock = EmulatedClock(cc["offset_ns"], cc["drift_ppm"], cc["t_ref_ns"])
    t_plant = np.sort(pcap_timestamps((out / "plant.pcap").read_bytes()))
    t_ctrl = np.sort(pcap_timestamps((out / "controller.pcap").read_bytes()))
    assert np.abs(t_ctrl - clock.to_local(t_plant)).max() <= 1  # ns (rounding of the mapping)
    assert t_ctrl[-1] - t_ctrl[0] - (t_plant[-1] - t_plant[0]) == pytest.approx(300e-6 * (t_plant[-1] - t_plant[0]), abs=2)
    # and with a delivery time that does not move, the analyzer's clock fit is exact too
    from hiltime.analysis import analyze

    clock_fit = analyze(out / "plant.pcap", out / "controller.pcap", out / "rig.toml").summary["clock"]
    # the summary's offset is the one at the run's first round: the declared -1.5 ms at t_ref
    # plus 300 ppm of the time from t_ref to the first send (7.6 us seen after a slow start)
    expected_offset_ns = int(clock.to_local(t_plant[:1])[0] - t_plant[0])
    assert abs(clock_fit["drift_ppm"] - 300.0) < 0.05, clock_fit
    assert abs(clock_fit["offset_s"] * 1e9 - expected_offset_ns) < 1_000, (clock_fit, expected_offset_ns)
    assert run.manifest["tcpdump"]["plant"]["dropped_by_kernel"] == 0
    # refuses to overwrite without --force: one line, exit 2
    assert main(["rig", "run", str(tmp_path / "lo.toml"), "--duration", "1", "--network", "loopback",
                 "--out", str(out)]) == 2


def test_without_tcpdump_says_how_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]):
    monkeypatch.setenv("PATH", str(tmp_path))  # no tcpdump (and no ip) on this PATH
    rc = main(["rig", "run", str(LOOPBACK), "--duration", "1", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "tcpdump" in err[0] and "apt-get install tcpdump" in err[0]
    assert not (tmp_path / "x").exists()


def _leftovers(tag: str) -> list[str]:
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if tag in cmd:
            found.append(f"{pid}: {cmd}")
    return found


def test_sigint_midway_leaves_no_namespace_or_process(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory):
    with rig_lock(tmp_path_factory):
        _sigint_midway(tmp_path)


def _sigint_midway(tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    extra = ["--impair", "delay=1ms"] if os.geteuid() == 0 else []
    proc = subprocess.Popen(
        [sys.executable, "-c", "from hiltime.cli import console_main; console_main()", "rig", "run", str(LOOPBACK), "--duration", "30", "--out", str(out), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    tag = f"ht{proc.pid}"
    assert proc.stdout is not None
    deadline = time.monotonic() + 30
    line = ""
    while "running" not in line and time.monotonic() < deadline:
        line = proc.stdout.readline()
        assert line or proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    assert "running" in line
    time.sleep(1.0)
    if os.geteuid() == 0:
        ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert tag in ns  # the run really was inside its namespaces
    assert _leftovers(str(out))  # tcpdump is running, writing into out
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    if os.geteuid() == 0:
        ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert tag not in ns
    assert _leftovers(str(out)) == []
    assert _leftovers(f"hiltime-rig-{proc.pid}-") == []
    assert not (out / "manifest.json").exists()


@pytest.mark.slow  # each endpoint imports hiltime.quad (numba, pandas): seconds on a loaded machine
def test_quadcopter_mode_closes_the_loop_over_udp(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory):
    (tmp_path / "quad.toml").write_text(QUAD_PROFILE)
    out = tmp_path / "quad"
    with rig_lock(tmp_path_factory):
        assert main(["rig", "run", str(tmp_path / "quad.toml"), "--mode", "quadcopter", "--duration", "3",
                     "--out", str(out)]) == 0
    run = Run(out)
    traj = __import__("pandas").read_parquet(out / "trajectory.parquet")
    n = run.manifest["endpoints"]["plant"]["ticks"]
    assert len(traj) == n == len(run.p_sent)
    assert (np.diff(traj["t_ns"].to_numpy()) == T_S).all() and traj["round"].tolist() == list(range(n))
    assert {"x", "z", "phi", "theta", "psi", "ref_roll", "omega1", "consumed"} <= set(traj.columns)
    # the trajectory's applied command at round k is the one in the reply the plant consumed (capture truth)
    sent = {r: c for _, r, c in run.p_sent}
    replies = {u32(p, 4): np.frombuffer(p, "<f8", 4, 8) for _, _, sp, p in run.plant if sp == run.rig.controller.port}
    checked = 0
    for k in range(0, n, 7):
        seq = sent[k]
        assert traj["consumed"][k] == (-1 if seq == 0xFFFFFFFF else seq)
        if seq in replies:
            assert np.array_equal(traj.loc[k, ["omega1", "omega2", "omega3", "omega4"]].to_numpy(float), replies[seq])
            checked += 1
    assert checked > n // 8
    # the sensors in the plant's packets are the model's (altitude = z one tick later)
    alt = np.array([np.frombuffer(p, "<f8", 8, 8)[6] for _, _, sp, p in run.plant if sp == run.rig.plant.port])
    assert np.allclose(alt[1:200], traj["z"].to_numpy()[1:200], atol=0.05)
    # closed loop: the roll follows the 0.1 rad pulse that starts at 2 s -- closely where the
    # machine ran both processes on time; where it stopped them for more than two sample times the
    # loop's latency grew by as much and the roll overshoots (seen under ~100 ms stalls: a mean of
    # 0.178 rad), but an open loop (commands not applied, or of the wrong sign) stays off the pulse
    phi = traj["phi"].to_numpy()
    late = max(ep["tick"]["lateness_max_ns"] for ep in run.manifest["endpoints"].values())
    assert abs(phi[300:390]).max() < 0.03
    if late <= 2 * T_S:
        assert abs(phi[500:595].mean() - 0.1) < 0.03, late
    else:
        assert 0.05 < phi[500:595].mean() < 0.25, late
    assert abs(traj["z"]).max() < 0.5
