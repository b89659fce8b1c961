"""MAVLink frames read as pymavlink reads them: names, ids, sequence numbers, every field value.

The reference is pymavlink's common dialect (tests/mavlink_ref.py), on the real capture of
../shared/corpus/real/ (a vehicle and a ground station, nobody on this project wrote it), on
frames pymavlink built (v1, v2 with truncated payloads, signed, several per datagram) and on
random bytes with frames and garbage mixed (hypothesis): the two readers must agree byte for byte.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as c

from hiltime.cli import main
from hiltime.io import mavlink
from hiltime.io.capture import read_capture
from hiltime.io.tcp import tcp_streams
from mavlink_ref import assert_same, build, hil_messages, reference

REAL = next((p / "shared" / "corpus" / "real" for p in Path(__file__).resolve().parents[1:4]
             if (p / "shared" / "corpus" / "real" / "README.md").is_file()),
            Path(__file__).resolve().parents[1] / ".." / "shared" / "corpus" / "real")
MAV_PCAP = REAL / "ipal_transcriber-MAVLink.pcap"


def regions_of(parts: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    buf = np.frombuffer(b"".join(parts) or b"\x00", np.uint8)
    lengths = np.array([len(p) for p in parts], np.int64)
    starts = (np.cumsum(lengths) - lengths).astype(np.int64)
    return buf, starts, lengths


def decode_parts(parts: list[bytes]) -> mavlink.FrameTable:
    return mavlink.decode(*regions_of(parts))


# --- the real capture ------------------------------------------------------------------------

@pytest.mark.skipif(not MAV_PCAP.is_file(), reason=f"real corpus not found at {REAL}")
def test_real_capture_every_frame_as_pymavlink_reads_it() -> None:
    cap = read_capture(MAV_PCAP)
    frames = mavlink.decode_capture(cap)
    rows = np.flatnonzero(cap.payload_off >= 0)
    ref = reference([cap.payload(int(i)) for i in rows])
    ref.messages = [(int(rows[r]), m) for r, m in ref.messages]  # regions -> record numbers
    assert_same(frames, ref)
    # the README's reading: 10 v2 frames, the vehicle (1) and the ground station (255/190)
    assert len(frames) == 10 and frames.crc_ok.all() and (frames.version == 2).all()
    assert frames.garbage_bytes == 0 and frames.cut_frames == 0
    names = frames.names().tolist()
    assert {"HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "BATTERY_STATUS", "ATTITUDE",
            "SERVO_OUTPUT_RAW", "NAMED_VALUE_FLOAT", "GLOBAL_POSITION_INT", "MANUAL_CONTROL"} == set(names)
    gcs = frames.sysid == 255
    assert names[int(np.flatnonzero(gcs)[0])] == "MANUAL_CONTROL" and (frames.compid[gcs] == 190).all()
    st_row = names.index("SYSTEM_TIME")
    assert int(frames.payload_len[st_row]) == 11 < mavlink.dialect()[2].size  # truncated, zero-extended


# --- frames pymavlink built ------------------------------------------------------------------

def test_hil_messages_v1_v2_several_per_datagram() -> None:
    parts = []
    for i in range(20):
        msgs = hil_messages(i)
        parts.append(b"".join(build(m, version=1 + (i + k) % 2, seq=(i * 6 + k) % 256, sysid=1 + k % 2,
                                    compid=1 + k) for k, m in enumerate(msgs)))
    table = decode_parts(parts)
    assert len(table) == 120 and table.crc_ok.all()
    assert_same(table, reference(parts))
    got = mavlink.fields(table, "HIL_SENSOR", ["time_usec", "fields_updated"])
    assert got["time_usec"].tolist() == [1_000_000 + 4000 * i for i in range(20)]
    assert got.record.tolist() == list(range(20))
    hac = mavlink.fields(table, "HIL_ACTUATOR_CONTROLS", ["controls", "flags", "mode"])
    assert hac["controls"].shape == (20, 16) and (hac["controls"][:, :4] == 0.5).all()
    ts = mavlink.fields(table, "TIMESYNC", ["tc1", "ts1"], sysid=1)
    assert ts["ts1"].tolist() == [i * 7 - 3 for i in range(20) if (i * 6 + 4) % 256 >= 0][: len(ts)]


def test_truncated_v2_payloads_zero_extended() -> None:
    # all-zero tail fields: pymavlink's v2 packer drops those bytes, the reader restores them
    m = c.MAVLink_hil_actuator_controls_message(123, [0.0] * 16, 0, 0)
    frame = build(m, version=2)
    assert frame[1] < mavlink.dialect()[93].size
    table = decode_parts([frame])
    assert_same(table, reference([frame]))
    got = mavlink.fields(table, "HIL_ACTUATOR_CONTROLS")
    assert got["time_usec"].tolist() == [123] and (got["controls"] == 0).all() and got["mode"].tolist() == [0]


def test_signed_frames() -> None:
    parts = [build(m, version=2, seq=k, key=b"\x42" * 32) for k, m in enumerate(hil_messages(3))]
    table = decode_parts([b"".join(parts)])
    assert table.signed.all() and table.crc_ok.all() and len(table) == 6
    assert_same(table, reference([b"".join(parts)]))


def test_bad_crc_kept_and_counted_next_frame_read() -> None:
    a, b = (build(m, seq=k) for k, m in enumerate(hil_messages(1)[:2]))
    bad = bytearray(a)
    bad[20] ^= 0x55
    parts = [bytes(bad) + b, b"junk" + a + a[:7]]
    table = decode_parts(parts)
    assert table.status.tolist() == [mavlink.BAD_CRC, 0, 0]
    assert table.garbage_bytes == 4 + 7 and table.cut_frames == 1
    assert_same(table, reference(parts))
    assert len(mavlink.fields(table, "HIL_SENSOR")) == 1  # only the good one


def test_unknown_message_id_named_and_not_trusted() -> None:
    frame = bytearray(build(c.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)))
    frame[7:10] = (60000).to_bytes(3, "little")
    table = decode_parts([bytes(frame)])
    assert table.names().tolist() == ["UNKNOWN_60000"] and not table.crc_ok[0]
    assert_same(table, reference([bytes(frame)]))


def test_unknown_names_refused() -> None:
    table = decode_parts([build(hil_messages(0)[0])])
    with pytest.raises(KeyError, match="no field 'nope'"):
        mavlink.fields(table, "HIL_SENSOR", ["nope"])
    with pytest.raises(KeyError, match="NOT_A_MESSAGE"):
        mavlink.fields(table, "NOT_A_MESSAGE")


def test_empty_input() -> None:
    table = decode_parts([])
    assert len(table) == 0 and len(mavlink.fields(table, "HIL_SENSOR", ["time_usec"])) == 0
    assert list(table.to_pandas().columns)[:3] == ["record", "offset", "version"]


# --- random bytes: the two readers agree -----------------------------------------------------

_FRAMES = [build(m, version=v, seq=s, sysid=1 + s % 3, key=k)
           for s, (m, v, k) in enumerate((m, v, k) for i in range(2) for m in hil_messages(i)
                                         for v in (1, 2) for k in (None, b"\x01" * 32) if not (v == 1 and k))]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(st.one_of(st.sampled_from(_FRAMES), st.binary(max_size=12),
                                   st.sampled_from(_FRAMES).map(lambda f: f[: len(f) // 2])),
                         max_size=6).map(b"".join), max_size=5))
def test_random_mixtures_read_as_pymavlink_reads_them(parts: list[bytes]) -> None:
    assert_same(decode_parts(parts), reference(parts))


# --- hiltime's own MAVLink captures: simulated pairs, and any shipped ones ------------------

ROOT = Path(__file__).resolve().parents[1]


def assert_capture_as_pymavlink(path: Path) -> int:
    """Every frame of a capture (UDP datagrams; TCP directions reassembled) as pymavlink reads it."""
    cap = read_capture(path)
    n = 0
    if (cap.payload_off >= 0).any():
        rows = np.flatnonzero(cap.payload_off >= 0)
        ref = reference([cap.payload(int(i)) for i in rows])
        ref.messages = [(int(rows[r]), m) for r, m in ref.messages]
        frames = mavlink.decode_capture(cap, rows)
        assert_same(frames, ref)
        n += len(frames)
    for s in tcp_streams(cap):
        frames = mavlink.decode_tcp(s)
        starts = np.array([r[0] for r in s.regions], np.int64)
        ref = reference([bytes(s.data[a : a + k]) for a, k in s.regions])
        rec = frames.record.copy()
        frames.record = np.searchsorted(starts, frames.offset, side="right") - 1  # region numbers
        assert_same(frames, ref)
        frames.record = rec
        n += len(frames)
    return n


@pytest.mark.parametrize("lockstep", [True, False])
def test_simulated_pairs_as_pymavlink_reads_them(tmp_path: Path, lockstep: bool) -> None:
    out = tmp_path / "pair"
    args = ["simulate", str(ROOT / "rigs" / "px4-hil.toml"), "--rounds", "400", "--out", str(out),
            "--quiet", "--no-scope", "--no-background", "--force", "--seed", "3"]
    assert main(args + ([] if lockstep else ["--no-lockstep"])) == 0
    for side in ("plant.pcap", "controller.pcap"):
        assert assert_capture_as_pymavlink(out / side) > 300


SHIPPED = sorted(p for d in (ROOT / "captures").glob("*mavlink*") for p in d.glob("*.pcap*"))


@pytest.mark.parametrize("path", SHIPPED, ids=[f"{p.parent.name}/{p.name}" for p in SHIPPED])
def test_shipped_mavlink_captures_as_pymavlink_reads_them(path: Path) -> None:
    assert assert_capture_as_pymavlink(path) > 0
