"""MAVLink HIL payloads for synthetic pairs, built with pymavlink (the reference encoder).

The plant (the simulator) sends ``HIL_SENSOR`` with ``time_usec`` = the simulator's
time, one sample time per round, starting one sample time in (time 0 never keys a
round: a reply with ``time_usec`` 0 has none).  The controller answers
``HIL_ACTUATOR_CONTROLS``: with lockstep (PX4 SITL) its ``time_usec`` is the
``time_usec`` of the HIL_SENSOR it used and ``flags`` bit 0 is set; without
(HITL on the board's own clock) ``time_usec`` is the board's clock in us at the control step and
``flags`` is 0.  The header ``seq`` is each sender's counter mod 256: the plant's
round, the controller's tick.  Every frame of one direction has the same length
(v2 drops trailing zero bytes, so the last fields are kept nonzero), one frame per
datagram, as PX4 and its simulators send them.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import common as mav

from ..rig import MessageSpec

I64 = npt.NDArray[np.int64]
#: HIL_SENSOR.fields_updated: accelerometer, gyroscope, magnetometer, pressures, temperature (bits 0-12).
FIELDS_UPDATED = 0x1FFF
#: HIL_ACTUATOR_CONTROLS.mode: MAV_MODE_FLAG_SAFETY_ARMED | MAV_MODE_FLAG_HIL_ENABLED | CUSTOM_MODE_ENABLED.
ARMED_HIL_MODE = 0x80 | 0x20 | 0x01
#: Simulated board clock at the controller clock's zero (us): a board has been up a while.
BOARD_BOOT_US = 10_000_000


def sim_time_us(rounds: I64, sample_time_ns: int) -> I64:
    """The simulator's ``time_usec`` of each round (-1: none -> 0).

    Examples
    --------
    >>> sim_time_us(np.array([0, 1, -1]), 4_000_000).tolist()
    [4000, 8000, 0]
    """
    r = np.asarray(rounds, np.int64)
    return np.where(r >= 0, ((r + 1) * np.int64(sample_time_ns)) // 1000, 0)


def _frames(msgs: list[mav.MAVLink_message], seqs: I64, spec: MessageSpec, default_ids: tuple[int, int]) -> npt.NDArray[np.uint8]:
    link = mav.MAVLink(None, srcSystem=spec.sysid if spec.sysid is not None else default_ids[0],
                       srcComponent=spec.compid if spec.compid is not None else default_ids[1])
    out: list[bytes] = []
    for msg, s in zip(msgs, seqs.tolist(), strict=True):
        link.seq = int(s) & 0xFF
        out.append(bytes(msg.pack(link)))
    if not out:
        return np.zeros((0, 0), np.uint8)
    size = len(out[0])
    if any(len(b) != size for b in out):
        raise AssertionError("MAVLink frames of one direction differ in length")  # the fields above keep them equal
    return np.frombuffer(b"".join(out), np.uint8).reshape(len(out), size).copy()


def hil_sensor_payloads(rounds: I64, sample_time_ns: int, spec: MessageSpec, rng: np.random.Generator) -> npt.NDArray[np.uint8]:
    """``uint8[n, L]``: one HIL_SENSOR frame per plant round (a hovering vehicle's readings)."""
    n = int(np.asarray(rounds).shape[0])
    t = sim_time_us(rounds, sample_time_ns)
    acc = rng.normal(0.0, 0.05, (n, 3)) + np.array([0.0, 0.0, -9.81])
    gyro = rng.normal(0.0, 0.002, (n, 3))
    mag = rng.normal(0.0, 0.001, (n, 3)) + np.array([0.21, 0.0, 0.43])
    msgs = [mav.MAVLink_hil_sensor_message(int(t[i]), *acc[i], *gyro[i], *mag[i], 1013.25, 0.01, 488.0, 25.0,
                                           FIELDS_UPDATED, 0) for i in range(n)]
    return _frames(msgs, np.asarray(rounds, np.int64), spec, (1, 51))


def hil_actuator_payloads(
    round_used: I64, seq: I64, board_local_ns: I64, lockstep: bool, sample_time_ns: int, spec: MessageSpec,
    rng: np.random.Generator,
) -> npt.NDArray[np.uint8]:
    """``uint8[n, L]``: one HIL_ACTUATOR_CONTROLS frame per controller tick.

    ``board_local_ns``: the controller clock at each control step's start, when it read its
    input (used without lockstep; the rig's controller stamps its replies the same way).
    """
    n = int(np.asarray(seq).shape[0])
    if lockstep:
        t = sim_time_us(round_used, sample_time_ns)
    else:
        t = np.asarray(board_local_ns, np.int64) // 1000 + BOARD_BOOT_US
    flags = 1 if lockstep else 0
    controls = np.clip(0.55 + rng.normal(0.0, 0.01, (n, 4)), 0.0, 1.0)
    pad = [0.0] * 12
    msgs = [mav.MAVLink_hil_actuator_controls_message(int(t[i]), [*controls[i], *pad], ARMED_HIL_MODE, flags)
            for i in range(n)]
    return _frames(msgs, np.asarray(seq, np.int64), spec, (1, 1))


__all__ = ["BOARD_BOOT_US", "hil_actuator_payloads", "hil_sensor_payloads", "sim_time_us"]
