"""Unit tests of the rig runner's parts (fast; no namespaces, no tcpdump)."""

from __future__ import annotations

import socket
import subprocess
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.errors import CaptureFormatError, ParameterError
from hiltime.rig import FieldSpec, PayloadLayout
from hiltime.rigrun import (
    EmulatedClock,
    StallSpec,
    parse_clock_step,
    parse_impairment,
    parse_stall,
    pcap_timestamps,
    rewrite_pcap_times,
    scope_csv_text,
    sleep_until,
    stall_ticks,
    tick_stats,
)
from hiltime.rigrun.behave import Codec, EchoController, EchoPlant, counter
from hiltime.rigrun.endpoint import SO_TIMESTAMPNS, ReceiveBuffer, run_endpoint
from hiltime.rigrun.pcaptime import pcap_bytes
from hiltime.rigrun.tcpdump import parse_tcpdump_stats

# -- impairment spec ---------------------------------------------------------------------------


def test_parse_impairment_full_spec():
    imp = parse_impairment("delay=1ms, jitter=300us,loss=0.1%,spikes=2%@3ms,seed=7")
    assert (imp.delay_ns, imp.jitter_ns, imp.loss, imp.spike_prob, imp.spike_ns, imp.seed) == (
        1_000_000, 300_000, 0.001, 0.02, 3_000_000, 7)
    assert not imp.is_none and not imp.netem_can
    assert parse_impairment("").is_none and parse_impairment(None).is_none


@pytest.mark.parametrize("bad", ["delay=fast", "loss=150%", "spikes=1%", "colour=red", "delay"])
def test_parse_impairment_rejects(bad):
    with pytest.raises(ParameterError):
        parse_impairment(bad)


def test_impairment_sampling_statistics():
    imp = parse_impairment("delay=1ms,jitter=0.2ms,loss=10%,spikes=5%@4ms")
    rng = np.random.default_rng(1)
    holds = [imp.sample(rng) for _ in range(20000)]
    lost = sum(h is None for h in holds)
    kept = np.array([h for h in holds if h is not None])
    assert abs(lost / 20000 - 0.10) < 0.01
    spiked = kept > 2_800_000  # 1 ms + 4 ms spike is far from the 1 ms +- 0.2 ms bulk
    assert abs(spiked.mean() - 0.05) < 0.01
    assert abs(np.median(kept[~spiked]) - 1_000_000) < 10_000
    assert abs(kept[~spiked].std() - 200_000) < 10_000
    assert (kept >= 0).all()


def test_netem_args():
    assert parse_impairment("delay=1ms,jitter=0.3ms,loss=1%").netem_args() == [
        "netem", "limit", "100000", "delay", "1000.000us", "300.000us", "distribution", "normal",
        "loss", "1.000000%"]


# -- emulated clock ----------------------------------------------------------------------------


def test_clock_ticks_are_one_sample_time_apart_locally():
    clock = EmulatedClock(offset_ns=-123_456, drift_ppm=300.0, t_ref_ns=10**18)
    period = clock.schedule_period_ns(5_000_000)
    ticks = 10**18 + np.round(np.arange(12000) * period).astype(np.int64)
    local = clock.to_local(ticks)
    assert np.abs(np.diff(local) - 5_000_000).max() <= 1
    assert local[0] == 10**18 - 123_456


@given(st.floats(-500, 500), st.integers(-10**9, 10**9), st.integers(0, 3600 * 10**9))
@settings(max_examples=200, deadline=None)
def test_clock_drift_is_the_rate(drift, offset, t):
    clock = EmulatedClock(offset, drift, 0)
    local = clock.to_local(np.array([0, t], dtype=np.int64))
    assert local[0] == offset
    assert abs((local[1] - local[0]) - t * (1 + drift * 1e-6)) <= 1


def test_clock_steps_apply_from_their_time_and_can_be_left_out():
    clock = EmulatedClock(0, 0.0, 1000, ((2000, 500), (3000, -100)))
    t = np.array([1000, 2999, 3000, 4000, 5000])
    assert clock.to_local(t).tolist() == [1000, 2999, 3500, 4400, 5400]
    assert clock.to_local(t, with_steps=False).tolist() == t.tolist()
    assert parse_clock_step("1.5s:-300us") == (1_500_000_000, -300_000)
    with pytest.raises(ParameterError):
        parse_clock_step("2s")


# -- pcap timestamp rewrite ----------------------------------------------------------------------


def test_rewrite_pcap_times_read_back_by_tcpdump(tmp_path):
    frames = [bytes(range(60)), b"\xff" * 42, b"\x00" * 80]
    times = [1_700_000_000_123_456_789, 1_700_000_000_999_999_999, 1_700_000_001_000_000_001]
    data = pcap_bytes(zip(times, frames, strict=True))
    clock = EmulatedClock(offset_ns=2_000_000_000, drift_ppm=1000.0, t_ref_ns=times[0])
    new = rewrite_pcap_times(data, clock.to_local)
    expected = clock.to_local(np.array(times))
    assert pcap_timestamps(new).tolist() == expected.tolist()
    assert new[24 + 16 : 24 + 16 + 60] == frames[0]  # frames untouched
    path = tmp_path / "x.pcap"
    path.write_bytes(new)
    out = subprocess.run(["tcpdump", "-r", str(path), "-tt", "--nano", "-n"], capture_output=True, text=True, check=True)
    stamps = [line.split()[0] for line in out.stdout.splitlines() if line[:1].isdigit()]
    assert stamps == [f"{t // 10**9}.{t % 10**9:09d}" for t in expected.tolist()]


def test_rewrite_microsecond_pcap_rounds_to_microseconds():
    data = bytearray(pcap_bytes([(1_000_000_000, b"\x00" * 20)]))
    data[:4] = b"\xd4\xc3\xb2\xa1"  # microsecond magic: the record now says 1 s + 0 us
    new = rewrite_pcap_times(bytes(data), lambda t: t + 1_499)
    assert pcap_timestamps(new).tolist() == [1_000_001_000]


def test_rewrite_rejects_non_pcap():
    with pytest.raises(CaptureFormatError):
        rewrite_pcap_times(b"not a pcap at all, just text....", lambda t: t)


# -- scope CSV -----------------------------------------------------------------------------------


def test_scope_csv_is_a_logic2_digital_export():
    text = scope_csv_text([5_000_000_000, 5_005_000_000], [5_000_027_000, 5_005_026_500], zero_ns=4_999_000_000)
    assert text.splitlines() == [
        "Time [s],Channel 0", "0.000000000,0", "0.001000000,1", "0.001027000,0", "0.006000000,1", "0.006026500,0"]
    with pytest.raises(ParameterError):
        scope_csv_text([10], [5], zero_ns=0)


# -- tick statistics, sleeping ------------------------------------------------------------------


def test_tick_stats_values():
    d = np.arange(5, dtype=np.int64) * 100
    w = d + np.array([1, 2, 3, 4, 90])
    e = w + np.array([10, 10, 200, 10, 10])  # tick 2 ends after tick 3's deadline
    s = tick_stats(d, w, e)
    assert (s.ticks, s.lateness_max_ns, s.lateness_p50_ns, s.overruns, s.exec_max_ns) == (5, 90, 3, 1, 200)
    assert s.period_jitter_p99_ns > 80


def test_sleep_until_absolute_deadline():
    late = []
    for _ in range(20):
        deadline = time.monotonic_ns() + 2_000_000
        sleep_until(deadline)
        late.append(time.monotonic_ns() - deadline)
    assert min(late) >= 0
    assert np.median(late) < 2_000_000  # never a whole extra period


def test_tcpdump_stats_parse():
    text = "tcpdump: listening on veth0\n1601 packets captured\n1602 packets received by filter\n3 packets dropped by kernel\n"
    assert parse_tcpdump_stats(text) == {"captured": 1601, "received_by_filter": 1602, "dropped_by_kernel": 3}
    assert parse_tcpdump_stats("")["dropped_by_kernel"] is None


# -- injected stalls ----------------------------------------------------------------------------


def test_parse_stall():
    assert parse_stall("plant:0.002:20ms") == StallSpec("plant", 0.002, 20_000_000)
    assert parse_stall(" controller : 0.5% : 8ms ") == StallSpec("controller", 0.005, 8_000_000)


@pytest.mark.parametrize("bad", ["plant", "plant:0.1", "board:0.1:1ms", "plant:x:1ms", "plant:0:1ms",
                                 "plant:1:1ms", "plant:-0.1:1ms", "plant:nan:1ms", "plant:0.1:0ms",
                                 "plant:0.1:inf", "plant:0.1:11s", "plant:0.1:abc", "plant:0.1:1ms:2"])
def test_parse_stall_rejects(bad):
    with pytest.raises(ParameterError, match="--stall"):
        parse_stall(bad)


def test_stall_ticks_binomial_and_reproducible():
    spec = StallSpec("plant", 0.01, 1_000_000)
    counts = [stall_ticks(spec, 20_000, seed).size for seed in range(20)]
    # Binomial(20000, 0.01): mean 200, sd 14.1; the mean of 20 seeds within 4 standard errors
    assert abs(np.mean(counts) - 200) < 4 * 14.07 / np.sqrt(20)
    assert np.array_equal(stall_ticks(spec, 500, 3), stall_ticks(spec, 500, 3))
    other = stall_ticks(StallSpec("controller", 0.01, 1_000_000), 20_000, 0)
    assert not np.array_equal(stall_ticks(spec, 20_000, 0), other)  # the hosts stall independently


def test_endpoint_stall_stops_the_loop_then_catches_up(tmp_path):
    """A stall at tick 10 of 40 ms (8 periods of 5 ms): nothing happens during it (no tick
    starts before it ends), then the missed ticks run at once, and it is logged as measured."""
    p2c = PayloadLayout({"round": FieldSpec(0, "u32"), "consumed": FieldSpec(4, "u32")}, 48)
    c2p = PayloadLayout({"round": FieldSpec(0, "u32"), "seq": FieldSpec(4, "u32")}, 40)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    cfg = {"role": "plant", "fifo_capacity": 8, "peer": ["127.0.0.1", 9], "bind": ["127.0.0.1", sock.getsockname()[1]],
           "period_ns": 5_000_000, "spin_ns": 100_000, "arrays": str(tmp_path / "a.npz"),
           "stall_ticks": [10], "stall_length_ns": 40_000_000}
    t0 = time.monotonic_ns() + 20_000_000
    res = run_endpoint(cfg, t0, 24, sock, EchoPlant(p2c, c2p))
    sock.close()
    arr = np.load(tmp_path / "a.npz")
    (k, start, end), = arr["stalls"].tolist()
    assert k == 10 and start >= arr["deadline"][10] and end - start >= 40_000_000
    assert arr["wake"][10] >= end  # the tick's work came after the stall
    # ticks 11..17 (deadlines within the stall) could not start before it ended: catch-up
    late = arr["deadline"][11:18] < end
    assert late.all() and (arr["wake"][11:18] >= end).all()
    assert res["tick"]["lateness_max_ns"] >= 40_000_000 and res["ticks"] == 24


# -- receive buffer and echo behaviour (real sockets) -------------------------------------------


def test_receive_buffer_drop_tail_and_fifo_order():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    buf = ReceiveBuffer(rx, capacity=2)
    for i in range(5):
        tx.sendto(bytes([i]) * 8, rx.getsockname())
    time.sleep(0.05)
    buf.wait_until(time.monotonic_ns() + 1_000_000, spin_ns=200_000)
    assert (buf.received, buf.app_drops, len(buf.fifo)) == (5, 3, 2)
    assert buf.pop() == b"\x00" * 8 and buf.pop() == b"\x01" * 8 and buf.pop() is None
    rx.close()
    tx.close()


def test_receive_buffer_counts_datagrams_stamped_before_a_read_that_missed_them():
    """``late_to_read``: by the kernel's own receive stamps (SO_TIMESTAMPNS, the captures' time),
    a datagram stamped before a tick's read had emptied the socket but taken only by a later
    drain was missed by that read.  Datagrams queued before a read are not late (it takes them);
    a read's end stands in here for one the receive path beat by a few microseconds."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    buf = ReceiveBuffer(rx, capacity=8)
    for i in range(2):
        tx.sendto(bytes([i]) * 8, rx.getsockname())
    time.sleep(0.02)
    buf.read()  # takes both: queued before it
    assert (buf.received, buf.late_to_read) == (2, 0)
    for i in range(3):
        tx.sendto(bytes([i]) * 8, rx.getsockname())
    time.sleep(0.02)
    buf._read_end_rt = time.time_ns()  # a read that ended after their stamps and did not take them
    buf.drain()
    assert (buf.received, buf.late_to_read) == (5, 3)
    tx.sendto(b"x" * 8, rx.getsockname())  # stamped after that read: not late
    time.sleep(0.02)
    buf.read()
    assert (buf.received, buf.late_to_read) == (6, 3)
    rx.close()
    tx.close()


def test_echo_controller_returns_popped_round_and_repeats_after_empty_read():
    p2c = PayloadLayout({"round": FieldSpec(0, "u32"), "consumed": FieldSpec(4, "u32")}, 48)
    c2p = PayloadLayout({"round": FieldSpec(0, "u32"), "seq": FieldSpec(4, "u32")}, 40)
    plant = EchoPlant(p2c, c2p)
    ctrl = EchoController(c2p, p2c)
    a, b = Codec(p2c), Codec(c2p)
    assert ctrl.step(0, None) is None  # nothing to echo yet
    first = plant.step(0, None)
    assert first == p2c.encode(round=0, consumed=0xFFFFFFFF)  # agrees with the profile's own encoder
    assert a.get("round", first) == 0 and a.get("consumed", first) is None
    r1 = ctrl.step(1, first)
    assert r1 is not None and len(r1) == 40 and (b.get("round", r1), b.get("seq", r1)) == (0, 1)
    r2 = ctrl.step(2, None)  # empty read: repeat the last data with the new tick counter
    assert r2 is not None and (b.get("round", r2), b.get("seq", r2)) == (0, 2)
    nxt = plant.step(1, r2)
    assert (a.get("round", nxt), a.get("consumed", nxt)) == (1, 2)
    held = plant.step(2, None)
    assert a.get("consumed", held) == 2  # the applied reply is held


@pytest.mark.parametrize("typ", ["u16", "u32", "u64", "i32", "f32", "f64"])
@pytest.mark.parametrize("endian", ["little", "big"])
def test_codec_agrees_with_profile_encoder(typ, endian):
    lay = PayloadLayout({"round": FieldSpec(3, typ, endian), "seq": FieldSpec(11, "u32", endian)}, 24)
    codec = Codec(lay)
    for value in (0, 1, 1000, 65535 if typ != "i32" else 7):
        wire = codec.encode(round=value, seq=value + 1)
        assert wire == lay.encode(round=value, seq=value + 1)
        assert codec.get("round", wire) == (None if value == lay["round"].none_value else value)
    assert codec.get("round", codec.encode(round=None)) is None


def test_counter_wraps():
    assert counter(FieldSpec(0, "u16"), 65537) == 1
    assert counter(FieldSpec(0, "u16"), None) == 65535
    assert counter(FieldSpec(0, "i32"), 2**31) == -(2**31)
    assert counter(FieldSpec(0, "f64"), 7) == 7.0


# -- network decision ----------------------------------------------------------------------------


def test_without_root_falls_back_to_loopback_and_says_so(monkeypatch, tmp_path):
    from hiltime.errors import RigError
    from hiltime.rigrun import RigRunConfig, netns
    from hiltime.rigrun.netplan import choose_network

    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)  # what an unprivileged user sees
    assert netns.netns_refusal() == "not running as root"
    notes: list[str] = []
    cfg = RigRunConfig(rig_path="x", out=tmp_path, duration_ns=10**9, impairment=parse_impairment("delay=1ms"))
    assert choose_network(cfg, notes) == ("loopback", "none")
    assert any("fell back to loopback" in n for n in notes) and any("NOT applied" in n for n in notes)
    with pytest.raises(RigError, match="not running as root"):
        choose_network(RigRunConfig(rig_path="x", out=tmp_path, duration_ns=10**9, network="netns"), [])
