"""What each endpoint does in one tick: the echo system and the quadcopter loop.

A behaviour has ``step(k, packet) -> bytes | None`` (called at tick ``k`` with
the datagram popped from the receive FIFO, or None after an empty read; returns
what to send), ``after(k)`` (work done after the send, so the send leaves right
at the deadline) and ``arrays()`` (per-tick records saved by the endpoint).

* echo (thesis Fig. 3.3): the plant sends its round counter (and ``consumed``,
  the ``seq`` of the reply applied at this tick, held after an empty read);
  the controller sends back the data it popped, repeating the last after an
  empty read, with ``seq`` = its tick counter; before its first packet it
  sends nothing.
* quadcopter: the same counters, plus the 8 sensor doubles (plant to
  controller) and the 4 rotor commands (controller to plant) packed as
  little-endian doubles from the first 8-byte boundary after the counters.
  The plant holds the last command after an empty read; the controller runs
  its step on the last sensors it has.  The roll pulse reference
  (:meth:`hiltime.quad.PulseReference.roll`) is evaluated at the plant round
  the sensors belong to, on both sides.

Counters are packed with :mod:`struct` (a few hundred ns per field) so the
measured execution time is the work, not the encoding.
"""

from __future__ import annotations

import struct
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from ..errors import HiltimeError, ParameterError
from ..rig import FieldSpec, PayloadLayout

_CODES = {"u16": "H", "u32": "I", "u64": "Q", "i32": "i", "f32": "f", "f64": "d"}
N_SENSORS = 8
N_COMMANDS = 4


def counter(spec: FieldSpec | None, value: int | None) -> int | float:
    """Encode-ready value: wraps integer counters, maps None to the none value."""
    if spec is None or value is None:
        return spec.none_value if spec is not None else 0
    if spec.is_float:
        return float(value)
    bits = 8 * spec.size
    if spec.type.startswith("u"):
        return value % (1 << bits)
    return ((value + (1 << (bits - 1))) % (1 << bits)) - (1 << (bits - 1))


class Codec:
    """Fast reading and writing of one layout's counters with :mod:`struct`."""

    def __init__(self, layout: PayloadLayout) -> None:
        self.layout = layout
        self._fmt = {
            name: struct.Struct(("<" if spec.endian == "little" else ">") + _CODES[spec.type])
            for name, spec in layout.fields.items()
        }

    def has(self, name: str) -> bool:
        return name in self._fmt

    def get(self, name: str, payload: bytes) -> int | None:
        """A counter's value, or None for "none" / missing field / short payload."""
        spec = self.layout.fields.get(name)
        if spec is None or len(payload) < spec.offset + spec.size:
            return None
        v = self._fmt[name].unpack_from(payload, spec.offset)[0]
        if spec.is_float:
            return None if not np.isfinite(v) or v < 0 else int(v)
        return None if v == spec.none_value else int(v)

    def put(self, buf: bytearray, **values: int | None) -> None:
        for name, value in values.items():
            spec = self.layout.fields.get(name)
            if spec is not None:
                self._fmt[name].pack_into(buf, spec.offset, counter(spec, value))

    def encode(self, **values: int | None) -> bytes:
        buf = bytearray(self.layout.size)
        self.put(buf, **values)
        return bytes(buf)


def data_offset(layout: PayloadLayout) -> int:
    """First 8-byte boundary after the last counter: where the doubles go."""
    end = max(spec.offset + spec.size for spec in layout.fields.values())
    return (end + 7) // 8 * 8


def check_quad_layouts(p2c: PayloadLayout, c2p: PayloadLayout, source: str) -> None:
    """Raise :class:`ParameterError` if a payload cannot carry the quadcopter's doubles."""
    for direction, layout, n, what in (
        ("plant_to_controller", p2c, N_SENSORS, "sensor"),
        ("controller_to_plant", c2p, N_COMMANDS, "command"),
    ):
        need = data_offset(layout) + 8 * n
        if layout.size < need:
            raise ParameterError(
                f"{source}: payload.{direction}.size: quadcopter mode needs {need} bytes "
                f"({n} {what} doubles after the counters), the profile has {layout.size}"
            )


class Behaviour(Protocol):
    #: at the tick's wake-up, before the endpoint drains its socket into the receive buffer
    def before(self, k: int) -> None: ...
    def step(self, k: int, packet: bytes | None) -> bytes | None: ...
    def after(self, k: int) -> None: ...
    def arrays(self, n: int) -> dict[str, npt.NDArray[Any]]: ...


class EchoPlant:
    """Plant of the echo system (thesis Fig. 3.3a)."""

    def __init__(self, tx: PayloadLayout, rx: PayloadLayout) -> None:
        self.tx, self.rx = Codec(tx), Codec(rx)
        self.reply_id = "seq" if self.rx.has("seq") else "round"
        self.consumed: int | None = None

    def step(self, k: int, reply: bytes | None) -> bytes:
        if reply is not None:
            self.consumed = self.rx.get(self.reply_id, reply)  # the reply applied at this tick
        return self.tx.encode(round=k, consumed=self.consumed)

    def before(self, k: int) -> None:
        pass

    def after(self, k: int) -> None:
        pass

    def arrays(self, n: int) -> dict[str, npt.NDArray[Any]]:
        return {}


class EchoController:
    """Controller of the echo system (Fig. 3.3b): sends back the data it popped."""

    def __init__(self, tx: PayloadLayout, rx: PayloadLayout) -> None:
        self.tx, self.rx = Codec(tx), Codec(rx)
        self.size = tx.size
        self.last: bytes | None = None

    def step(self, k: int, packet: bytes | None) -> bytes | None:
        if packet is not None:
            self.last = packet
        if self.last is None:
            return None
        body = bytearray(self.last[: self.size].ljust(self.size, b"\0"))  # the same data back
        self.tx.put(body, round=self.rx.get("round", self.last), seq=k)
        return bytes(body)

    def before(self, k: int) -> None:
        pass

    def after(self, k: int) -> None:
        pass

    def arrays(self, n: int) -> dict[str, npt.NDArray[Any]]:
        return {}


class QuadPlantSide:
    """The quadcopter plant (the PC's side): sensors out, rotor commands in."""

    def __init__(self, tx: PayloadLayout, rx: PayloadLayout, sample_time_ns: int, seed: int, n_ticks: int) -> None:
        from ..quad import PulseReference, QuadPlant

        check_quad_layouts(tx, rx, "<rig>")
        QuadPlant(seed=seed).step(np.zeros(4), sample_time_ns)  # load / compile the kernels now
        self.tx, self.rx = Codec(tx), Codec(rx)
        self.tx_off, self.rx_off = data_offset(tx), data_offset(rx)
        self.size = tx.size
        self.ts = sample_time_ns
        self.plant = QuadPlant(seed=seed)
        self.cmd = np.full(N_COMMANDS, self.plant.params.hover_omega, dtype=np.float64)
        self.y = self.plant.sensors()
        self.consumed: int | None = None
        self.reference = PulseReference.roll().sample(np.arange(n_ticks, dtype=np.int64) * sample_time_ns)
        self.state = np.zeros((n_ticks, self.plant.state.size), dtype=np.float64)
        self.applied = np.zeros((n_ticks, N_COMMANDS), dtype=np.float64)
        self.consumed_log = np.full(n_ticks, -1, dtype=np.int64)
        self.errors = 0

    def step(self, k: int, reply: bytes | None) -> bytes:
        if reply is not None and len(reply) >= self.rx_off + 8 * N_COMMANDS:
            self.cmd = np.array(struct.unpack_from(f"<{N_COMMANDS}d", reply, self.rx_off))
            self.consumed = self.rx.get("seq" if self.rx.has("seq") else "round", reply)
        buf = bytearray(self.size)
        self.tx.put(buf, round=k, consumed=self.consumed)
        struct.pack_into(f"<{N_SENSORS}d", buf, self.tx_off, *self.y.tolist())
        self.state[k] = self.plant.state
        self.applied[k] = self.cmd
        self.consumed_log[k] = -1 if self.consumed is None else self.consumed
        return bytes(buf)

    def before(self, k: int) -> None:
        pass

    def after(self, k: int) -> None:
        try:
            self.y = self.plant.step(self.cmd, self.ts)  # the command holds over [k, k+1)
        except HiltimeError:
            self.errors += 1  # a non-finite command: keep the old sensors, count it
            self.y = self.plant.sensors()

    def arrays(self, n: int) -> dict[str, npt.NDArray[Any]]:
        return {"state": self.state[:n], "command": self.applied[:n], "reference": self.reference[:n],
                "consumed": self.consumed_log[:n]}


class QuadControllerSide:
    """The quadcopter controller (the board's side): Kalman filter + PID, rotor commands out."""

    def __init__(self, tx: PayloadLayout, rx: PayloadLayout, sample_time_ns: int) -> None:
        from ..quad import PulseReference, QuadController

        check_quad_layouts(rx, tx, "<rig>")
        QuadController().step(np.zeros(N_SENSORS), np.zeros(4), sample_time_ns)  # compile now
        self.tx, self.rx = Codec(tx), Codec(rx)
        self.tx_off, self.rx_off = data_offset(tx), data_offset(rx)
        self.size = tx.size
        self.ts = sample_time_ns
        self.ctrl = QuadController()
        self.ref = PulseReference.roll()
        self.last: bytes | None = None
        self.cmd: list[float] | None = None
        self.errors = 0

    def step(self, k: int, packet: bytes | None) -> bytes | None:
        if packet is not None and len(packet) >= self.rx_off + 8 * N_SENSORS:
            self.last = packet
        if self.last is None:
            return None
        rnd = self.rx.get("round", self.last)
        y = struct.unpack_from(f"<{N_SENSORS}d", self.last, self.rx_off)
        try:
            self.cmd = self.ctrl.step(y, self.ref.at_round(rnd or 0, self.ts), self.ts).tolist()
        except ParameterError:
            self.errors += 1  # non-finite sensors: hold the last command
        if self.cmd is None:
            return None
        buf = bytearray(self.size)
        self.tx.put(buf, round=rnd, seq=k)
        struct.pack_into(f"<{N_COMMANDS}d", buf, self.tx_off, *self.cmd)
        return bytes(buf)

    def before(self, k: int) -> None:
        pass

    def after(self, k: int) -> None:
        pass

    def arrays(self, n: int) -> dict[str, npt.NDArray[Any]]:
        return {}
