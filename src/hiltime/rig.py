"""Rig profiles: the TOML file that describes one HIL rig.

A profile names the two hosts (the plant, whose clock is the reference, and the
controller, on its own clock), their UDP endpoints, receive-buffer capacities,
sample times and the byte layout of the counters inside each direction's
payload.  The analyzer, the simulator and the real rig all read it.

Examples
--------
>>> from pathlib import Path
>>> import hiltime
>>> rig = load_rig(Path(hiltime.__file__).parents[2] / "rigs" / "loopback.toml")
>>> rig.plant.sample_time_ns, rig.controller.receive_buffer
(5000000, 1)
"""

from __future__ import annotations

import ipaddress
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import RigProfileError
from .units import s_to_ns

FIELD_TYPES: dict[str, tuple[str, int]] = {
    # type name -> (numpy kind+size, bytes)
    "u16": ("u2", 2),
    "u32": ("u4", 4),
    "u64": ("u8", 8),
    "i32": ("i4", 4),
    "f32": ("f4", 4),
    "f64": ("f8", 8),
}
ENDIANS = {"little": "<", "big": ">"}
#: Longest sample time a profile may give (one day): a HIL rig ticks far faster.
MAX_SAMPLE_TIME_S = 86_400.0
#: Highest SCHED_FIFO priority ``hiltime rig run`` asks for: 99 is the kernel's own (migration, watchdog).
MAX_RT_PRIORITY = 98
#: Most sample times one ``rig run`` may last (its endpoints keep per-tick arrays in memory).
MAX_RUN_TICKS = 10_000_000

# Optional fields per direction; "round" is required in both.
DIRECTION_FIELDS = {
    "plant_to_controller": ("round", "consumed"),
    "controller_to_plant": ("round", "seq"),
}
#: ``[payload] protocol``: fields at offsets (``raw``, the default) or named in a protocol's messages.
PROTOCOLS = ("raw", "mavlink", "villas")
#: How a protocol profile's messages travel (MAVLink: UDP datagrams or a TCP stream each way).
TRANSPORTS = ("udp", "tcp")
#: Units of a named round field: a time (round = value x unit / sample time) or a counter (the round itself).
ROUND_UNITS: dict[str, int | None] = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000, "count": None}
#: The messages a MAVLink profile may name, with the integer fields that can key a round (common dialect).
MAVLINK_ROUND_FIELDS: dict[str, tuple[str, ...]] = {
    "HIL_SENSOR": ("time_usec",),
    "HIL_ACTUATOR_CONTROLS": ("time_usec",),
    "HIL_STATE_QUATERNION": ("time_usec",),
    "HIL_GPS": ("time_usec",),
    "HIL_CONTROLS": ("time_usec",),
    "HIL_RC_INPUTS_RAW": ("time_usec",),
    "HIL_OPTICAL_FLOW": ("time_usec",),
    "SYSTEM_TIME": ("time_unix_usec", "time_boot_ms"),
}
#: A VILLASnode binary sample's header fields that can key a round.
VILLAS_ROUND_FIELDS = ("sequence", "ts_origin")


@dataclass(frozen=True)
class FieldSpec:
    """Where one counter lives in a UDP payload."""

    offset: int
    type: str
    endian: str = "little"

    @property
    def size(self) -> int:
        return FIELD_TYPES[self.type][1]

    @property
    def dtype(self) -> np.dtype[Any]:
        return np.dtype(ENDIANS[self.endian] + FIELD_TYPES[self.type][0])

    @property
    def is_float(self) -> bool:
        return self.type.startswith("f")

    @property
    def none_value(self) -> int | float:
        """The value meaning "none yet": all ones for unsigned, -1 for signed/float."""
        if self.type.startswith("u"):
            return int(np.iinfo(self.dtype).max)
        return -1

    def encode(self, value: int | float) -> bytes:
        return np.array([value], dtype=self.dtype).tobytes()

    def to_toml_inline(self) -> str:
        return f'{{ offset = {self.offset}, type = "{self.type}", endian = "{self.endian}" }}'


@dataclass(frozen=True)
class PayloadLayout:
    """The counters in one direction's payload, and the payload's total size."""

    fields: dict[str, FieldSpec]
    size: int

    def __getitem__(self, name: str) -> FieldSpec:
        return self.fields[name]

    def get(self, name: str) -> FieldSpec | None:
        return self.fields.get(name)

    def encode(self, **values: int | float) -> bytes:
        """Build a payload of :attr:`size` bytes with the given field values (others zero)."""
        buf = bytearray(self.size)
        for name, value in values.items():
            spec = self.fields.get(name)
            if spec is None:
                continue
            buf[spec.offset : spec.offset + spec.size] = spec.encode(value)
        return bytes(buf)


@dataclass(frozen=True)
class RoundField:
    """A named field that keys the round: ``value`` in ``unit``, over the sample time
    (a time field), or the round itself (``unit = "count"``)."""

    field: str
    unit: str

    def round_of(self, value: int, sample_time_ns: int) -> int:
        """The round a field value stands for (integer arithmetic: exact for any int64 time).

        Examples
        --------
        >>> RoundField("time_usec", "us").round_of(15_000, 5_000_000)
        3
        """
        scale = ROUND_UNITS[self.unit]
        return value if scale is None else (value * scale) // sample_time_ns

    def to_toml_inline(self) -> str:
        return f"{{ field = {toml_string(self.field)}, unit = {toml_string(self.unit)} }}"


@dataclass(frozen=True)
class MessageSpec:
    """One direction of a protocol payload: which message carries the round, and from whom.

    Attributes
    ----------
    message : MAVLink message name (``HIL_SENSOR`` ...); None for VILLAS (one kind of sample).
    round : the field that keys the round.
    seq : ``"header"``: the MAVLink header's 8-bit ``seq`` (unwrapped) is the sender's
        ``seq``; None: no seq.
    sysid, compid : only frames from this system / component (None: any).
    """

    message: str | None
    round: RoundField
    seq: str | None = None
    sysid: int | None = None
    compid: int | None = None

    def to_toml_lines(self) -> list[str]:
        lines = [] if self.message is None else [f"message = {toml_string(self.message)}"]
        lines.append(f"round = {self.round.to_toml_inline()}")
        if self.seq is not None:
            lines.append(f"seq = {toml_string(self.seq)}")
        lines += [f"{k} = {v}" for k, v in (("sysid", self.sysid), ("compid", self.compid)) if v is not None]
        return lines


@dataclass(frozen=True)
class ProtocolPayload:
    """A profile's payload in a protocol's terms (``[payload] protocol = "mavlink"`` or ``"villas"``)."""

    protocol: str
    plant_to_controller: MessageSpec
    controller_to_plant: MessageSpec
    #: ``udp`` (one or more frames per datagram) or ``tcp`` (PX4 SITL: a byte stream each way)
    transport: str = "udp"


@dataclass(frozen=True)
class Host:
    """One endpoint of the rig."""

    address: str
    port: int
    receive_buffer: int
    sample_time_ns: int

    @property
    def ip_version(self) -> int:
        return ipaddress.ip_address(self.address).version


@dataclass(frozen=True)
class RigProfile:
    """A validated rig profile.  Times are int64 nanoseconds."""

    name: str
    sample_time_ns: int
    plant: Host
    controller: Host
    plant_to_controller: PayloadLayout
    controller_to_plant: PayloadLayout
    source: str = "<memory>"
    extra: dict[str, Any] = field(default_factory=dict)
    #: The payload in a protocol's terms; None for ``raw`` (the two layouts above hold the offsets).
    messages: ProtocolPayload | None = None

    @property
    def protocol(self) -> str:
        """``raw``, ``mavlink`` or ``villas``."""
        return "raw" if self.messages is None else self.messages.protocol

    def require_raw(self, what: str) -> None:
        """Refuse a protocol profile where only fields at offsets are understood (``what``: by whom)."""
        if self.messages is not None:
            raise RigProfileError(f"{self.source}: payload.protocol: {what} needs a raw payload layout "
                                  f"(fields at offsets), this profile's protocol is {self.protocol!r}")

    def to_toml(self) -> str:
        """Serialise back to the profile format (round-trips through :func:`load_rig`)."""
        lines = [f"name = {toml_string(self.name)}", f"sample_time = {self.sample_time_ns / 1e9!r}", ""]
        for role, host in (("plant", self.plant), ("controller", self.controller)):
            lines += [
                f"[{role}]",
                f"address = {toml_string(host.address)}",
                f"port = {host.port}",
                f"receive_buffer = {host.receive_buffer}",
            ]
            if host.sample_time_ns != self.sample_time_ns:
                lines.append(f"sample_time = {host.sample_time_ns / 1e9!r}")
            lines.append("")
        if self.messages is not None:
            lines += ["[payload]", f"protocol = {toml_string(self.messages.protocol)}",
                      f"transport = {toml_string(self.messages.transport)}", ""]
            for direction in DIRECTION_FIELDS:
                message: MessageSpec = getattr(self.messages, direction)
                lines += [f"[payload.{direction}]", *message.to_toml_lines(), ""]
            return "\n".join(lines)
        for direction in DIRECTION_FIELDS:
            layout: PayloadLayout = getattr(self, direction)
            lines.append(f"[payload.{direction}]")
            lines.append(f"size = {layout.size}")
            for name, spec in layout.fields.items():
                lines.append(f"{name} = {spec.to_toml_inline()}")
            lines.append("")
        return "\n".join(lines)


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def toml_string(text: str) -> str:
    r"""``text`` as a TOML basic string: quotes, backslashes and control characters escaped.

    Examples
    --------
    >>> print(toml_string('a"b\\c\n'))
    "a\"b\\c\n"
    """
    out = []
    for ch in text:
        if ch in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _fail(source: str, key: str, problem: str) -> RigProfileError:
    return RigProfileError(f"{source}: {key}: {problem}")


def _positive_seconds(value: Any, source: str, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(source, key, f"must be a number of seconds, got {value!r}")
    if not value > 0:
        raise _fail(source, key, f"must be > 0, got {value!r}")
    if not math.isfinite(value) or value > MAX_SAMPLE_TIME_S:
        raise _fail(source, key, f"must be a finite number of seconds in (0, {MAX_SAMPLE_TIME_S:g}], got {value!r}")
    ns = s_to_ns(value, key)
    if ns < 1:
        raise _fail(source, key, f"is below one nanosecond: {value!r}")
    return ns


def _host(doc: dict[str, Any], role: str, default_ts: int, source: str) -> Host:
    section = doc.get(role)
    if not isinstance(section, dict):
        raise _fail(source, f"[{role}]", "missing table")
    for key in ("address", "port", "receive_buffer"):
        if key not in section:
            raise _fail(source, f"{role}.{key}", "missing")
    addr = section["address"]
    try:
        ipaddress.ip_address(addr)
    except (ValueError, TypeError):
        raise _fail(source, f"{role}.address", f"not an IP address: {addr!r}") from None
    port = section["port"]
    if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
        raise _fail(source, f"{role}.port", f"must be an integer in 1..65535, got {port!r}")
    buf = section["receive_buffer"]
    if isinstance(buf, bool) or not isinstance(buf, int) or buf < 1:
        raise _fail(source, f"{role}.receive_buffer", f"must be an integer >= 1, got {buf!r}")
    ts = default_ts
    if "sample_time" in section:
        ts = _positive_seconds(section["sample_time"], source, f"{role}.sample_time")
    unknown = set(section) - {"address", "port", "receive_buffer", "sample_time"}
    if unknown:
        raise _fail(source, f"{role}.{sorted(unknown)[0]}", "unknown key")
    return Host(address=str(ipaddress.ip_address(addr)), port=port, receive_buffer=buf, sample_time_ns=ts)


def _layout(doc: dict[str, Any], direction: str, source: str) -> PayloadLayout:
    payload = doc.get("payload")
    if not isinstance(payload, dict):
        raise _fail(source, "[payload]", "missing table")
    section = payload.get(direction)
    if not isinstance(section, dict):
        raise _fail(source, f"[payload.{direction}]", "missing table")
    allowed = DIRECTION_FIELDS[direction]
    fields: dict[str, FieldSpec] = {}
    size_decl = None
    for name, spec in section.items():
        key = f"payload.{direction}.{name}"
        if name == "size":
            if isinstance(spec, bool) or not isinstance(spec, int) or spec < 1:
                raise _fail(source, key, f"must be an integer >= 1, got {spec!r}")
            size_decl = spec
            continue
        if name not in allowed:
            raise _fail(source, key, f"unknown field (known: {', '.join(allowed)}, size)")
        if not isinstance(spec, dict):
            raise _fail(source, key, "must be a table { offset, type, endian }")
        bad = set(spec) - {"offset", "type", "endian"}
        if bad:
            raise _fail(source, f"{key}.{sorted(bad)[0]}", "unknown key")
        off = spec.get("offset")
        if isinstance(off, bool) or not isinstance(off, int) or off < 0:
            raise _fail(source, f"{key}.offset", f"must be an integer >= 0, got {off!r}")
        typ = spec.get("type")
        if typ not in FIELD_TYPES:
            raise _fail(source, f"{key}.type", f"must be one of {', '.join(FIELD_TYPES)}, got {typ!r}")
        endian = spec.get("endian", "little")
        if endian not in ENDIANS:
            raise _fail(source, f"{key}.endian", f"must be 'little' or 'big', got {endian!r}")
        fields[name] = FieldSpec(offset=off, type=typ, endian=endian)
    if "round" not in fields:
        raise _fail(source, f"payload.{direction}.round", "missing (the round counter is required)")
    spans = sorted((f.offset, f.offset + f.size, n) for n, f in fields.items())
    for (_, end_a, name_a), (start_b, _, name_b) in zip(spans, spans[1:], strict=False):
        if start_b < end_a:
            raise _fail(source, f"payload.{direction}.{name_b}", f"overlaps field {name_a!r}")
    need = max(end for _, end, _ in spans)
    if size_decl is not None and size_decl < need:
        raise _fail(source, f"payload.{direction}.size", f"{size_decl} bytes cannot hold fields ending at byte {need}")
    return PayloadLayout(fields=fields, size=size_decl if size_decl is not None else need)


def _id_filter(section: dict[str, Any], key: str, name: str, source: str) -> int | None:
    value = section.get(name)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        what = "system" if name == "sysid" else "component"
        raise _fail(source, f"{key}.{name}", f"must be an integer in 0..255 (a MAVLink {what} id), got {value!r}")
    return value


def _message_spec(section: Any, protocol: str, direction: str, source: str) -> MessageSpec:
    key = f"payload.{direction}"
    if not isinstance(section, dict):
        raise _fail(source, f"[{key}]", "missing table")
    known = ("message", "round", "seq", "sysid", "compid") if protocol == "mavlink" else ("round",)
    for name in section:
        if name not in known:
            hint = " (a raw layout's offsets need protocol = \"raw\")" if name in ("size", "consumed") else ""
            raise _fail(source, f"{key}.{name}", f"unknown key for protocol {protocol!r} (known: {', '.join(known)}){hint}")
    message: str | None = None
    if protocol == "mavlink":
        message = section.get("message")
        if message is None:
            raise _fail(source, f"{key}.message", f"missing (one of {', '.join(MAVLINK_ROUND_FIELDS)})")
        if message not in MAVLINK_ROUND_FIELDS:
            raise _fail(source, f"{key}.message", f"must be one of {', '.join(MAVLINK_ROUND_FIELDS)}, got {message!r}")
        allowed = MAVLINK_ROUND_FIELDS[message]
    else:
        allowed = VILLAS_ROUND_FIELDS
    rnd = section.get("round")
    if rnd is None:
        raise _fail(source, f"{key}.round", "missing (the round key is required), e.g. "
                    + ('{ field = "time_usec", unit = "us" }' if protocol == "mavlink" else '{ field = "sequence", unit = "count" }'))
    if not isinstance(rnd, dict) or set(rnd) - {"field", "unit"}:
        raise _fail(source, f"{key}.round", f"must be a table {{ field, unit }}, got {rnd!r}")
    fname, unit = rnd.get("field"), rnd.get("unit")
    if fname not in allowed:
        where = f"message {message}" if message else "a VILLAS sample"
        raise _fail(source, f"{key}.round.field", f"must be one of {', '.join(allowed)} (in {where}), got {fname!r}")
    if unit not in ROUND_UNITS:
        raise _fail(source, f"{key}.round.unit", f"must be one of {', '.join(ROUND_UNITS)}, got {unit!r}")
    if fname == "sequence" and unit != "count":
        raise _fail(source, f"{key}.round.unit", f"the VILLAS sequence is a counter: unit must be 'count', got {unit!r}")
    if fname != "sequence" and unit == "count":
        raise _fail(source, f"{key}.round.unit", f"{fname} is a time: unit must be one of ns, us, ms, s, got 'count'")
    seq = section.get("seq")
    if seq is not None and (direction != "controller_to_plant" or seq != "header"):
        raise _fail(source, f"{key}.seq", "only the controller's replies may take a seq, and only 'header' "
                    f"(the MAVLink header's sequence number), got {seq!r}")
    return MessageSpec(message=message, round=RoundField(field=str(fname), unit=str(unit)), seq=seq,
                       sysid=_id_filter(section, key, "sysid", source), compid=_id_filter(section, key, "compid", source))


def _protocol(doc: dict[str, Any], source: str) -> ProtocolPayload | None:
    payload = doc.get("payload")
    if not isinstance(payload, dict):
        raise _fail(source, "[payload]", "missing table")
    protocol = payload.get("protocol", "raw")
    if protocol not in PROTOCOLS:
        raise _fail(source, "payload.protocol", f"must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    if protocol == "raw":
        return None
    unknown = set(payload) - {"protocol", "transport", *DIRECTION_FIELDS}
    if unknown:
        raise _fail(source, f"payload.{sorted(unknown)[0]}", "unknown key")
    transport = payload.get("transport", "udp")
    if transport not in TRANSPORTS or (protocol == "villas" and transport != "udp"):
        allowed = "udp" if protocol == "villas" else " or ".join(TRANSPORTS)
        raise _fail(source, "payload.transport", f"must be {allowed} for protocol {protocol!r}, got {transport!r}")
    specs = {d: _message_spec(payload.get(d), protocol, d, source) for d in DIRECTION_FIELDS}
    return ProtocolPayload(protocol=protocol, transport=transport, **specs)


#: The raw layouts of a protocol profile: nothing at fixed offsets.
NO_RAW_LAYOUT = PayloadLayout(fields={}, size=0)


def parse_rig(doc: dict[str, Any], source: str = "<memory>") -> RigProfile:
    """Validate a parsed TOML document as a rig profile."""
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise _fail(source, "name", "missing or not a string")
    if "sample_time" not in doc:
        raise _fail(source, "sample_time", "missing")
    ts = _positive_seconds(doc["sample_time"], source, "sample_time")
    plant = _host(doc, "plant", ts, source)
    controller = _host(doc, "controller", ts, source)
    if (plant.address, plant.port) == (controller.address, controller.port):
        raise _fail(source, "controller.port", "plant and controller use the same address and port")
    extra = {k: v for k, v in doc.items() if k not in {"name", "sample_time", "plant", "controller", "payload"}}
    messages = _protocol(doc, source)
    if messages is not None:
        return RigProfile(name=name, sample_time_ns=ts, plant=plant, controller=controller,
                          plant_to_controller=NO_RAW_LAYOUT, controller_to_plant=NO_RAW_LAYOUT,
                          source=source, extra=extra, messages=messages)
    if "protocol" in doc["payload"]:
        doc = {**doc, "payload": {k: v for k, v in doc["payload"].items() if k != "protocol"}}
    layouts = {d: _layout(doc, d, source) for d in DIRECTION_FIELDS}
    rig = RigProfile(
        name=name,
        sample_time_ns=ts,
        plant=plant,
        controller=controller,
        plant_to_controller=layouts["plant_to_controller"],
        controller_to_plant=layouts["controller_to_plant"],
        source=source,
        extra=extra,
    )
    check_payload_sizes(rig)
    return rig


def check_payload_sizes(rig: RigProfile) -> None:
    """Refuse a payload that does not fit one UDP datagram (its IP/UDP lengths would wrap)."""
    version = min(rig.plant.ip_version, rig.controller.ip_version)
    limit = max_udp_payload(version)
    for direction in DIRECTION_FIELDS:
        size = getattr(rig, direction).size
        if size > limit:
            raise _fail(rig.source, f"payload.{direction}.size",
                        f"{size:,} bytes do not fit one UDP datagram over IPv{version} (at most {limit:,} bytes)")


def max_udp_payload(ip_version: int) -> int:
    """Largest UDP payload of one datagram: 65,535 minus the UDP header and, for IPv4, the IP header.

    Examples
    --------
    >>> max_udp_payload(4), max_udp_payload(6)
    (65507, 65527)
    """
    return 65_535 - 8 - (20 if ip_version == 4 else 0)


def load_rig(path: str | Path) -> RigProfile:
    """Read and validate a rig profile; errors name the file, the key and the problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RigProfileError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigProfileError(f"{p}: cannot read: {exc}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigProfileError(f"{p}: not valid TOML: {exc}") from None
    return parse_rig(doc, source=str(p))
