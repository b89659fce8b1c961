"""``hiltime simulate`` with a MAVLink TCP profile (PX4 SITL's link): one connection, a byte stream
each way, frames split across segments now and then; the analysis equals the UDP pair's of the
same model run, round by round, and both are the truth's.

tcpdump is the reference for the segments (checksums, flags, sequence and ack numbers); pymavlink
for the frames in the reassembled streams.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from hiltime.analysis import analyze
from hiltime.cli import main
from hiltime.io.capture import read_capture
from hiltime.io.tcp import tcp_streams
from test_layouts import Truth

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["--rounds", "4000", "--drift-ppm", "45", "--seed", "7", "--offset", "0.21", "--sample-time", "0.004",
        "--phase", "0.00014"]


def _tcp_profile(d: Path) -> Path:
    text = (ROOT / "rigs" / "px4-hil.toml").read_text()
    p = d / "px4-tcp.toml"
    p.write_text(text.replace('protocol = "mavlink"', 'protocol = "mavlink"\ntransport = "tcp"'))
    return p


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("rigs")
    out = {}
    for name, rig in (("udp", ROOT / "rigs" / "px4-hil.toml"), ("tcp", _tcp_profile(base))):
        d = tmp_path_factory.mktemp(name)
        assert main(["simulate", str(rig), *ARGS, "--out", str(d), "--force", "--quiet"]) == 0
        out[name] = d
    return out


@pytest.fixture(scope="module")
def analyses(pairs: dict[str, Path]) -> dict[str, object]:
    return {k: analyze(d / "plant.pcap", d / "controller.pcap", d / "rig.toml") for k, d in pairs.items()}


def test_tcp_analysis_equals_the_udp_analysis_of_the_same_run(pairs: dict[str, Path], analyses: dict[str, object]) -> None:
    u, t = analyses["udp"], analyses["tcp"]
    assert t.rig.messages.transport == "tcp" and u.rig.messages.transport == "udp"  # type: ignore[attr-defined]
    du, dt = u.to_pandas(), t.to_pandas()  # type: ignore[attr-defined]
    assert list(du.columns) == list(dt.columns) and len(du) == 4000
    for col in du.columns:
        assert du[col].astype(str).tolist() == dt[col].astype(str).tolist(), col
    su, st = u.summary, t.summary  # type: ignore[attr-defined]
    for key in su:
        if key != "sources":
            assert su[key] == st[key], key
    assert st["warnings"] == []
    assert abs(st["clock"]["drift_ppm"] - 45.0) < 0.05
    want = Truth(pairs["tcp"]).counts()
    for q in ("plant_buffer_drops", "plant_empty_reads"):  # no 'consumed' in MAVLink HIL
        want[q] = None
    assert st["counts"] == want
    # the case is no trivial one: the controller's buffer dropped rounds and read empty
    assert want["controller_buffer_drops"] >= 5 and want["controller_empty_reads"] >= 5, want


def test_streams_hold_every_frame_with_splits(pairs: dict[str, Path]) -> None:
    """Each capture's two streams reassemble whole, in order, and pymavlink reads the frames the
    truth counts; some frames were split across two segments and the handshake is there."""
    d = pairs["tcp"]
    counts = json.loads((d / "truth.json").read_text())["counts"]
    for role in ("plant", "controller"):
        cap = read_capture(d / f"{role}.pcap")
        streams = {(s.sport, s.dport): s for s in tcp_streams(cap)}
        assert set(streams) == {(4560, 14560), (14560, 4560)}
        for (sport, _), s in streams.items():
            assert s.syn_seen and s.gaps == [] and s.retransmitted == 0 and s.out_of_order == 0
            names = [m.get_type() for m in mav.MAVLink(None).parse_buffer(bytes(s.data)) or []]
            want = "HIL_SENSOR" if sport == 4560 else "HIL_ACTUATOR_CONTROLS"
            kind = "fwd" if sport == 4560 else "rev"
            assert names == [want] * counts[f"{role}_rig_{kind}"]
            frame = 74 if sport == 4560 else 93  # HIL_SENSOR / HIL_ACTUATOR_CONTROLS v2 frame bytes
            assert s.segments > len(names)  # splits: more segments than frames
            assert s.segments - len(names) >= 0.02 * len(names)
            assert len(s.data) == frame * len(names)


@pytest.mark.skipif(shutil.which("tcpdump") is None, reason="tcpdump not installed")
def test_tcpdump_reads_correct_segments(pairs: dict[str, Path]) -> None:
    """tcpdump -vv: every IP and TCP checksum correct; the handshake first; sequence numbers
    (relative) advance by each segment's length, and every ack is a byte the other side sent."""
    for role in ("plant", "controller"):
        out = subprocess.run(["tcpdump", "-nn", "-vv", "-r", str(pairs["tcp"] / f"{role}.pcap"), "tcp"],
                             capture_output=True, text=True, check=True).stdout
        assert "incorrect" not in out
        lines = [ln for ln in out.splitlines() if "Flags [" in ln]
        assert "Flags [S]," in lines[0] and "Flags [S.]," in lines[1] and "Flags [.]," in lines[2]
        nxt: dict[str, int] = {}
        sent: dict[str, int] = {}
        for ln in lines[3:]:
            m = re.search(r"(\d+) > [\d.]+: Flags \[([^\]]*)\].*?(?:seq (\d+)(?::(\d+))?, )?ack (\d+).*length (\d+)", ln)
            assert m, ln
            port, _, a, b, ack, length = m.groups()
            other = next(p for p in ("4560", "14560") if p != port)
            if int(length):
                assert int(a) == nxt.get(port, 1) and int(b) == int(a) + int(length), ln
                nxt[port] = int(b)
                sent[port] = int(b)
            assert int(ack) <= sent.get(other, 1), ln


def test_wire_loss_over_tcp_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = _tcp_profile(tmp_path)
    assert main(["simulate", str(rig), "--rounds", "100", "--loss", "0.01", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hiltime: error: --loss: ") and "TCP" in err[0]
