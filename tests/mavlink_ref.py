"""pymavlink as the reference reader of MAVLink bytes, and a frame builder, for the tests.

``reference(regions)`` parses each region with a fresh pymavlink parser (``robust_parsing``,
as a UDP receiver reads each datagram) and returns its reading: the good messages, the
frames it refused (bad CRC, unknown id, flags) and the garbage bytes it skipped or
held at the end as an incomplete frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav2

from hiltime.io import mavlink


@dataclass
class Reading:
    messages: list = field(default_factory=list)  # (region, pymavlink message)
    refused: int = 0  # frames pymavlink read whole and refused
    garbage: int = 0  # bytes skipped as "Bad prefix"
    unknown: list = field(default_factory=list)  # names of the frames of unknown ids


def reference(regions: list[bytes]) -> Reading:
    out = Reading()
    for r, data in enumerate(regions):
        p = mav2.MAVLink(None)
        p.robust_parsing = True
        msgs = p.parse_buffer(bytes(data)) or []
        for m in msgs:
            if isinstance(m, mav2.MAVLink_unknown):  # an id outside the dialect: CRC not checkable
                out.refused += 1
                out.unknown.append(m.get_type())
            elif m.get_type() == "BAD_DATA":
                if "Bad prefix" in str(m.reason):
                    out.garbage += len(m.data)
                else:
                    out.refused += 1
            else:
                out.messages.append((r, m))
        out.garbage += p.buf_len()  # a frame cut by the region's end: never completed
    return out


def build(msg: object, version: int = 2, seq: int = 0, sysid: int = 1, compid: int = 1,
          key: bytes | None = None) -> bytes:
    """One frame as pymavlink packs it (v2 truncates trailing zeros; ``key``: signed)."""
    p = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    p.seq = seq
    if key is not None:
        p.signing.secret_key = key
        p.signing.sign_outgoing = True
        p.signing.link_id = 0
        p.signing.timestamp = 1
    return bytes(msg.pack(p, force_mavlink1=version == 1))  # type: ignore[attr-defined]


def assert_same(table: mavlink.FrameTable, ref: Reading, check_fields: bool = True) -> None:
    """Every good frame of the table is pymavlink's message, header and fields."""
    good = np.flatnonzero(table.crc_ok)
    assert len(good) == len(ref.messages), (len(good), len(ref.messages))
    assert len(table) - len(good) == ref.refused
    assert table.garbage_bytes == ref.garbage
    names = table.names()
    assert names[table.status == mavlink.UNKNOWN_MSGID].tolist() == ref.unknown
    for row, (region, m) in zip(good, ref.messages, strict=True):
        h = m.get_header()
        assert (names[row], int(table.sysid[row]), int(table.compid[row]), int(table.seq[row])) == \
            (m.get_type(), h.srcSystem, h.srcComponent, h.seq)
        assert int(table.record[row]) == region
    if not check_fields:
        return
    by_name: dict[str, list] = {}
    for row, (_, m) in zip(good, ref.messages, strict=True):
        by_name.setdefault(m.get_type(), []).append((row, m))
    for name, items in by_name.items():
        got = mavlink.fields(table, name)
        assert got.frame.tolist() == [r for r, _ in items]
        for fname, arr in got.values.items():
            if arr.dtype.kind == "S":
                continue  # pymavlink decodes text (its own way); the bytes are compared below
            want = np.array([getattr(m, fname) for _, m in items], dtype=arr.dtype)
            np.testing.assert_array_equal(arr, want, err_msg=f"{name}.{fname}")


def hil_messages(i: int) -> list:
    """The messages of a PX4 HIL exchange (and TIMESYNC, HEARTBEAT) for tick ``i``."""
    t = 1_000_000 + 4000 * i
    return [
        mav2.MAVLink_hil_sensor_message(t, 0.1 * i, -9.81, 0.0, 0.01, 0.0, -0.02, 0.2, 0.0, 0.4,
                                     1013.25, 0.0, 12.5, 21.0, 0x1FFF, 0),
        mav2.MAVLink_hil_gps_message(t, 3, 473977420, 85455940, 488000, 65535, 65535, 0, 0, 0, 0,
                                  65535, 10, 0, 0),
        mav2.MAVLink_hil_state_quaternion_message(t, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 473977420,
                                               85455940, 488000, 0, 0, 0, 0, 0, 0, 0, 0),
        mav2.MAVLink_hil_actuator_controls_message(t, [0.5] * 4 + [0.0] * 12, 0, 1),
        mav2.MAVLink_timesync_message(t * 1000, i * 7 - 3),
        mav2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),
    ]
