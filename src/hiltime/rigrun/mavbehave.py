"""The rig's MAVLink mode (``hiltime rig run --mode mavlink``): PX4's simulator interface.

The plant is the simulator: every tick it sends ``HIL_SENSOR`` with ``time_usec`` =
its simulated time ((k + 1) sample times, as :mod:`hiltime.synth.mavlink` writes it)
and answers the flight stack's ``TIMESYNC`` requests (``tc1`` = its clock in ns, ``ts1``
echoed) in the datagram of its next HIL_SENSOR.  The controller is the flight stack:
once it has a HIL_SENSOR it answers every tick with ``HIL_ACTUATOR_CONTROLS``: with
lockstep (PX4 SITL) ``time_usec`` is the last HIL_SENSOR's and ``flags`` bit 0 is set;
without, ``time_usec`` is its board clock (the emulated controller clock's rate) and
``flags`` is 0.  Every ``TIMESYNC_EVERY`` ticks it adds a TIMESYNC request (``tc1`` 0,
``ts1`` its board clock in ns) and a HEARTBEAT to the reply's datagram, as PX4 sends
them on its simulator link.  Frames are built with pymavlink and read with
:mod:`hiltime.io.mavlink`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import common as mav

from ..io.mavlink import decode_bytes, fields
from ..rig import MessageSpec
from ..synth.mavlink import ARMED_HIL_MODE, BOARD_BOOT_US, FIELDS_UPDATED

#: Ticks between the flight stack's TIMESYNC requests (and HEARTBEATs): 1 s at 250 Hz.
TIMESYNC_EVERY = 250


def _link(spec: MessageSpec, default: tuple[int, int]) -> mav.MAVLink:
    return mav.MAVLink(None, srcSystem=spec.sysid if spec.sysid is not None else default[0],
                       srcComponent=spec.compid if spec.compid is not None else default[1])


def _warm_up() -> None:
    """Build and read a frame once before the run: the decoder's first call compiles (numba)."""
    frame = bytes(mav.MAVLink_timesync_message(0, 1).pack(mav.MAVLink(None)))
    fields(decode_bytes(frame), "TIMESYNC", ["tc1", "ts1"])
    fields(decode_bytes(frame), "HIL_SENSOR", ["time_usec"])


def _pack(link: mav.MAVLink, msg: mav.MAVLink_message) -> bytes:
    """One frame from the link's sender, with its next header seq (pymavlink's send() does the same)."""
    data = bytes(msg.pack(link))
    link.seq = (link.seq + 1) % 256
    return data


class MavlinkPlant:
    """The simulator: HIL_SENSOR out, HIL_ACTUATOR_CONTROLS and TIMESYNC requests in."""

    def __init__(self, tx: MessageSpec, rx: MessageSpec, sample_time_ns: int, seed: int) -> None:
        self.link = _link(tx, (1, 51))
        self.ts_us = sample_time_ns // 1000
        self.rng = np.random.default_rng([seed, 0x4D41])
        self.pending_ts1: list[int] = []
        self.timesync_answered = 0
        _warm_up()

    def step(self, k: int, reply: bytes | None) -> bytes:
        out = b""
        if reply is not None:
            req = fields(decode_bytes(reply), "TIMESYNC", ["tc1", "ts1"])
            self.pending_ts1 += [int(ts1) for tc1, ts1 in zip(req["tc1"].tolist(), req["ts1"].tolist(), strict=True)
                                 if tc1 == 0]
        acc = self.rng.normal(0.0, 0.05, 3) + (0.0, 0.0, -9.81)
        out += _pack(self.link, mav.MAVLink_hil_sensor_message(
            (k + 1) * self.ts_us, *acc, 0.0, 0.0, 0.0, 0.21, 0.0, 0.43, 1013.25, 0.01, 488.0, 25.0, FIELDS_UPDATED, 0))
        for ts1 in self.pending_ts1:
            out += _pack(self.link, mav.MAVLink_timesync_message(time.monotonic_ns(), ts1))
            self.timesync_answered += 1
        self.pending_ts1 = []
        return out

    def before(self, k: int) -> None:
        pass

    def after(self, k: int) -> None:
        pass

    def arrays(self, n: int) -> dict[str, npt.NDArray[Any]]:
        return {"timesync_answered": np.array([self.timesync_answered], np.int64)}


class MavlinkController:
    """The flight stack: HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out (lockstep or on its board clock)."""

    def __init__(self, tx: MessageSpec, rx: MessageSpec, lockstep: bool, drift_ppm: float) -> None:
        self.link = _link(tx, (1, 1))
        self.lockstep = lockstep
        self.rate = 1.0 + drift_ppm * 1e-6
        self.sensor_time_us: int | None = None
        self.zero: int | None = None
        self.read_board_ns: int | None = None
        self.sent_time_us: list[int] = []
        _warm_up()

    def board_ns(self) -> int:
        """The board's clock: the emulated controller clock's rate, from its first tick on."""
        now = time.monotonic_ns()
        if self.zero is None:
            self.zero = now
        return round((now - self.zero) * self.rate) + BOARD_BOOT_US * 1000

    def before(self, k: int) -> None:
        # the board's time of the step is its read: taken before the drain, so that a message
        # the OS delivered while the step was held between its wake-up and its drain falls
        # after it, in the analyzer's window of messages a step may or may not have read (taken
        # after the drain, a stall there made the endpoint drop 2 more than the captures allow)
        self.read_board_ns = self.board_ns()

    def step(self, k: int, packet: bytes | None) -> bytes | None:
        board = self.board_ns()
        read = self.read_board_ns if self.read_board_ns is not None else board
        if packet is not None:
            got = fields(decode_bytes(packet), "HIL_SENSOR", ["time_usec"])
            if len(got):
                self.sensor_time_us = int(got["time_usec"][-1])
        if self.sensor_time_us is None:
            return None  # PX4 answers nothing before its first HIL_SENSOR
        t_us = self.sensor_time_us if self.lockstep else read // 1000
        controls = [0.55, 0.55, 0.55, 0.55] + [0.0] * 12
        out = _pack(self.link, mav.MAVLink_hil_actuator_controls_message(t_us, controls, ARMED_HIL_MODE,
                                                                           1 if self.lockstep else 0))
        self.sent_time_us.append(t_us)
        if k % TIMESYNC_EVERY == 0:
            out += _pack(self.link, mav.MAVLink_timesync_message(0, board))
            out += _pack(self.link, mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                                                  ARMED_HIL_MODE, 0, mav.MAV_STATE_ACTIVE, 3))
        return out

    def after(self, k: int) -> None:
        pass

    def arrays(self, n: int) -> dict[str, npt.NDArray[Any]]:
        return {"reply_time_usec": np.array(self.sent_time_us, np.int64)}


__all__ = ["TIMESYNC_EVERY", "MavlinkController", "MavlinkPlant"]
