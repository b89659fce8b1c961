"""TCP edge cases in real tcpdump captures (loopback, taken here) and one crafted with scapy.

- A port pair reused by a new connection (PX4 retrying its connect from the same port): a new
  SYN starts a new stream; tshark numbers the same two streams and follows the same bytes.
- IPv6 destination options before TCP (a real kernel's, set with ``IPV6_DSTOPTS``): the segments
  are read through the extension header, as the UDP decoder reads them.
- TCP inside IP fragments (crafted: Linux sets DF on TCP): not reassembled, counted per host pair,
  and the analyzer warns that the frames in them are missing.
"""

from __future__ import annotations

import shutil
import socket
import struct
import subprocess
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from hiltime.errors import HiltimeWarning
from hiltime.io import mavlink
from hiltime.io.capture import read_capture
from hiltime.io.tcp import tcp_streams
from hiltime.rig import Host, MessageSpec, RoundField
from hiltime.timeline.protocol import select_mavlink

needs_tcpdump = pytest.mark.skipif(shutil.which("tcpdump") is None, reason="tcpdump not installed")
FRAMES = 5


def _frames(conn: int) -> list[bytes]:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=51)
    return [bytes(mav.MAVLink_hil_sensor_message(1000 * (10 * conn + i + 1), *([0.5] * 9), 1013.0, 0.1, 100.0, 25.0,
                                                 0x1FFF, 0).pack(link)) for i in range(FRAMES)]


def _free_port(fam: socket.AddressFamily, host: str) -> int:
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def capture_connections(path: Path, v6: bool, dstopts: bool) -> tuple[int, int, list[bytes]]:
    """Two connections from one client port to one server on loopback, captured by tcpdump;
    (server port, client port, the bytes each connection sent)."""
    fam = socket.AF_INET6 if v6 else socket.AF_INET
    host = "::1" if v6 else "127.0.0.1"
    port, cport = _free_port(fam, host), _free_port(fam, host)
    # libpcap's "tcp" does not look past IPv6 extension headers: take every ::1 packet
    bpf = "ip6 and host ::1" if v6 else f"tcp port {port}"
    dump = subprocess.Popen(["tcpdump", "-i", "lo", "--immediate-mode", "-Z", "root", "-U", "-n", "-w", str(path), bpf],
                            stderr=subprocess.PIPE, text=True)
    try:
        assert dump.stderr is not None
        first = dump.stderr.readline()
        if "listening on" not in first:
            pytest.skip(f"tcpdump cannot capture on lo here: {first.strip()}")
        srv = socket.socket(fam, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((host, port))
        srv.listen(2)
        got: list[bytes] = []

        def serve() -> None:
            for _ in range(2):
                c, _ = srv.accept()
                data = b""
                while d := c.recv(4096):
                    data += d
                got.append(data)
                c.close()

        t = threading.Thread(target=serve)
        t.start()
        sent = []
        for k in range(2):
            s = socket.socket(fam, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # no TIME_WAIT: reuse the port
            if dstopts:  # a destination options header (PadN) on every segment the client sends
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_DSTOPTS, bytes([0, 0, 1, 4, 0, 0, 0, 0]))
            s.bind((host, cport))
            s.connect((host, port))
            for f in _frames(k):
                s.sendall(f)
                time.sleep(0.002)
            sent.append(b"".join(_frames(k)))
            s.shutdown(socket.SHUT_WR)
            time.sleep(0.05)
            s.close()
        t.join(timeout=10)
        srv.close()
        assert got == sent
        time.sleep(0.2)
    finally:
        dump.terminate()  # the tcpdump this test started
        dump.wait(timeout=10)
    return port, cport, sent


def _client_streams(path: Path, cport: int, port: int) -> list:  # type: ignore[type-arg]
    return [s for s in tcp_streams(read_capture(path)) if (s.sport, s.dport) == (cport, port)]


def _tshark_streams(path: Path, cport: int) -> list[bytes]:
    """tshark's own reassembly: each TCP stream it numbers, the client's bytes (follow,tcp,raw)."""
    ids = subprocess.run(["tshark", "-r", str(path), "-T", "fields", "-e", "tcp.stream", "-Y", f"tcp.srcport == {cport}"],
                         capture_output=True, text=True, check=True).stdout.split()
    out = []
    for sid in sorted({int(i) for i in ids}):
        text = subprocess.run(["tshark", "-r", str(path), "-q", "-z", f"follow,tcp,raw,{sid}"],
                              capture_output=True, text=True, check=True).stdout
        body = text.split("=" * 67)[1].splitlines()
        node0 = next(ln for ln in text.splitlines() if ln.startswith("Node 0:"))
        client_first = node0.endswith(f":{cport}")
        out.append(b"".join(bytes.fromhex(ln.strip()) for ln in body
                            if ln.strip() and ":" not in ln and ln.startswith("\t") != client_first))
    return out


def _check_two_connections(path: Path, port: int, cport: int, sent: list[bytes]) -> None:
    streams = _client_streams(path, cport, port)
    assert [bytes(s.data) for s in streams] == sent  # one stream per connection, not one garbled
    for k, s in enumerate(streams):
        assert s.syn_seen and s.gaps == [] and s.retransmitted == 0
        frames = mavlink.decode_tcp(s)
        got = mavlink.fields(frames, "HIL_SENSOR", ["time_usec"])
        assert np.asarray(got["time_usec"]).tolist() == [1000 * (10 * k + i + 1) for i in range(FRAMES)]
    if shutil.which("tshark"):
        assert _tshark_streams(path, cport) == sent


@needs_tcpdump
def test_a_new_syn_on_a_reused_port_pair_starts_a_new_stream(tmp_path: Path) -> None:
    path = tmp_path / "reconnect.pcap"
    port, cport, sent = capture_connections(path, v6=False, dstopts=False)
    _check_two_connections(path, port, cport, sent)


@needs_tcpdump
def test_ipv6_destination_options_before_tcp(tmp_path: Path) -> None:
    path = tmp_path / "dstopts.pcap"
    port, cport, sent = capture_connections(path, v6=True, dstopts=True)
    # the precondition: the client's segments carry the extension header (tcpdump's reading)
    text = subprocess.run(["tcpdump", "-nn", "-v", "-r", str(path)], capture_output=True, text=True, check=True).stdout
    assert text.count("DSTOPT") >= 2 * FRAMES
    _check_two_connections(path, port, cport, sent)


def test_tcp_in_ip_fragments_is_counted_and_warned(tmp_path: Path) -> None:
    from scapy.layers.inet import IP, TCP, fragment
    from scapy.layers.l2 import Ether
    from scapy.utils import wrpcap

    sim, px4 = ("10.0.0.1", 4560), ("10.0.0.2", 50312)
    frames = _frames(0)
    pkts = []
    seq = 1001
    for i, f in enumerate(frames):
        ip = IP(src=sim[0], dst=px4[0], flags=0) / TCP(sport=sim[1], dport=px4[1], flags="PA", seq=seq, ack=1) / f
        seq += len(f)
        parts = fragment(ip, fragsize=32) if i == 2 else [ip]  # the third frame crosses a path that fragments
        for p in parts:
            e = Ether() / p
            e.time = 1_700_000_000 + len(pkts) * 1e-3
            pkts.append(e)
    n_frag = len(fragment(IP(src=sim[0], dst=px4[0]) / TCP() / frames[2], fragsize=32))
    assert n_frag >= 2
    path = tmp_path / "frag.pcap"
    wrpcap(str(path), pkts)
    cap = read_capture(path)
    (s,) = tcp_streams(cap)
    assert s.fragments == n_frag and len(s.gaps) == 1 and s.gaps[0].size == len(frames[2])
    spec = MessageSpec("HIL_SENSOR", RoundField("time_usec", "us"))
    src, dst = Host(sim[0], sim[1], 8, 1_000_000), Host(px4[0], px4[1], 1, 1_000_000)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        d = select_mavlink(cap, "controller in", src, dst, spec, 1_000_000, dedupe_window_ns=500_000,
                           replies=False, transport="tcp")
    msgs = [str(x.message) for x in w if issubclass(x.category, HiltimeWarning)]
    assert len(msgs) == 1 and f"{n_frag} TCP record(s) inside IP fragments" in msgs[0] and "not reassembled" in msgs[0]
    assert d.round.tolist() == [1, 2, 4, 5]  # the fragmented frame is missing, the rest are read
