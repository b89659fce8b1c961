"""capinfo on the real captures of ../shared/corpus/real/ (records and timestamps as tshark reads
them; protocols, message tables and sequence gaps as pymavlink reads the frames) and on a crafted
MAVLink-over-TCP capture with a capture gap."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from scapy.layers.inet import IP, TCP, UDP
from scapy.layers.l2 import Ether
from scapy.utils import wrpcap

from hiltime.cli import main
from hiltime.io.capture import read_capture
from mavlink_ref import build, hil_messages, reference

REAL = next((p / "shared" / "corpus" / "real" for p in Path(__file__).resolve().parents[1:4]
             if (p / "shared" / "corpus" / "real" / "README.md").is_file()),
            Path(__file__).resolve().parents[1] / ".." / "shared" / "corpus" / "real")
FILES = {"ipal_transcriber-MAVLink.pcap": 10, "VILLASnode-lab3.pcap": 10, "ipal_transcriber-ethercat.pcapng": 37}
needs_real = pytest.mark.skipif(not (REAL / "README.md").is_file(), reason=f"real corpus not found at {REAL}")


def capinfo_json(path: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    assert main(["capinfo", "--json", str(path)]) == 0
    return json.loads(capsys.readouterr().out)


def tshark_ns(path: Path) -> list[int]:
    out = subprocess.run(["tshark", "-r", str(path), "-T", "fields", "-e", "frame.time_epoch"],
                         capture_output=True, text=True, check=True).stdout.split()
    return [int(s.split(".")[0]) * 10**9 + int(s.split(".")[1].ljust(9, "0")[:9]) for s in out]


@needs_real
@pytest.mark.skipif(shutil.which("tshark") is None, reason="tshark not installed (apt package tshark)")
@pytest.mark.parametrize("name", sorted(FILES))
def test_records_and_timestamps_as_tshark(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    doc = capinfo_json(REAL / name, capsys)
    ts = tshark_ns(REAL / name)
    assert doc["records"] == len(ts) == FILES[name]
    assert (doc["first_ns"], doc["last_ns"]) == (min(ts), max(ts))
    assert read_capture(REAL / name).ts_ns.tolist() == ts
    assert doc["damage"] == []


@needs_real
def test_mavlink_message_table_as_pymavlink_reads_the_frames(capsys: pytest.CaptureFixture[str]) -> None:
    path = REAL / "ipal_transcriber-MAVLink.pcap"
    doc = capinfo_json(path, capsys)
    cap = read_capture(path)
    flows = {(f["sport"], f["dport"]): f for f in doc["protocols"]}
    assert {f["protocol"] for f in flows.values()} == {"MAVLink v2"}
    for (sport, dport), f in flows.items():
        rows = [i for i in range(len(cap)) if cap.sport[i] == sport and cap.dport[i] == dport]
        ref = reference([cap.payload(i) for i in rows])
        want = Counter((m.get_type(), m.get_header().srcSystem, m.get_header().srcComponent)
                       for _, m in ref.messages)
        assert {(r["message"], r["sysid"], r["compid"]): r["frames"] for r in f["messages"]} == dict(want)
        assert f["frames"] == len(ref.messages) and f["bad_frames"] == 0 and f["garbage_bytes"] == 0
        for s in f["senders"]:
            seqs = [m.get_header().seq for _, m in ref.messages
                    if (m.get_header().srcSystem, m.get_header().srcComponent) == (s["sysid"], s["compid"])]
            steps = [(b - a) % 256 for a, b in zip(seqs, seqs[1:], strict=False)]
            assert s["frames"] == len(seqs)
            assert (s["seq_gaps"], s["seq_lost"], s["seq_repeats"], s["seq_back"]) == (
                sum(1 < d < 128 for d in steps), sum(d - 1 for d in steps if 1 < d < 128),
                steps.count(0), sum(d >= 128 for d in steps))
    main(["capinfo", str(path)])
    text = capsys.readouterr().out
    assert "MAVLink v2" in text and "MANUAL_CONTROL           sys 255 comp 190" in text


@needs_real
def test_villas_flow(capsys: pytest.CaptureFixture[str]) -> None:
    doc = capinfo_json(REAL / "VILLASnode-lab3.pcap", capsys)
    (f,) = doc["protocols"]
    assert (f["protocol"], f["frames"], f["sport"], f["dport"]) == ("VILLAS", 10, 12000, 12001)
    (s,) = f["senders"]
    assert (s["samples"], s["seq_gaps"], s["seq_lost"], s["seq_repeats"], s["seq_back"]) == (10, 0, 0, 0, 0)
    assert 110_000 <= s["delay_min_ns"] and 15_000_000 < s["delay_max_ns"] < 17_000_000  # README: first +16 ms
    assert 110_000 <= s["delay_median_ns"] <= 205_000


@needs_real
def test_ethercat_has_no_hil_protocol(capsys: pytest.CaptureFixture[str]) -> None:
    doc = capinfo_json(REAL / "ipal_transcriber-ethercat.pcapng", capsys)
    assert doc["protocols"] == []


def test_tcp_mavlink_with_a_capture_gap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = [build(m, version=1 + (k % 2), seq=(6 * i + k) % 256, compid=1)
              for i in range(10) for k, m in enumerate(hil_messages(i))]
    data = b"".join(frames)
    pkts, pos, n = [], 0, 0
    while pos < len(data):
        load = data[pos : pos + 150]
        if n != 5:  # the capture lost segment 5; the receiver did not
            p = Ether() / IP(src="10.0.0.1", dst="10.0.0.2") / TCP(sport=4560, dport=50000, flags="PA",
                                                                   seq=1 + pos) / load
            p.time = 1_700_000_000 + n * 0.004
            pkts.append(p)
        pos += len(load)
        n += 1
    noise = Ether() / IP(src="10.0.0.1", dst="10.0.0.9") / UDP(sport=9, dport=9) / b"not a hil protocol"
    noise.time = 1_700_000_001
    wrpcap(str(tmp_path / "t.pcap"), [*pkts, noise])
    doc = capinfo_json(tmp_path / "t.pcap", capsys)
    (t,) = doc["protocols"]  # the UDP noise is in udp_flows only
    assert len(doc["udp_flows"]) == 1
    assert t["protocol"] == "MAVLink v1+v2" and t["tcp"]["gaps"] == [{"stream_offset": 750, "size": 150}]
    lost_ref = reference([data[:750], data[900:]])
    assert t["frames"] == len(lost_ref.messages) < len(frames)
    assert t["garbage_bytes"] == lost_ref.garbage
    hs = {r["message"]: r["frames"] for r in t["messages"]}
    assert sum(hs.values()) == t["frames"] and set(hs) <= {m.get_type() for m in hil_messages(0)}
    (s,) = t["senders"]
    assert s["seq_gaps"] == 1 and s["seq_lost"] == len(frames) - t["frames"]
    assert s["seq_repeats"] == s["seq_back"] == 0


def test_capinfo_json_of_raw_payloads_loads_neither_numba_nor_pandas() -> None:
    # protocol detection must not undo capinfo's light path (issue 11 §5): a flow is decoded
    # as MAVLink only when its datagrams start with a MAVLink marker
    cap = Path(__file__).resolve().parents[1] / "captures" / "sim-fast" / "plant.pcap"
    code = ("import sys, io, contextlib; from hiltime.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()): rc = main(['capinfo', '--json', sys.argv[1]])\n"
            "print(rc, [m for m in ('numba', 'pandas') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code, str(cap)], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "0 []"
