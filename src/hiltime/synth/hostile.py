"""Hostile copies of real capture directories: the damage a bit flip or a stray packet does.

Each function copies a capture directory (``plant.pcap``, ``controller.pcap``,
``rig.toml``, ``scope.csv`` ...) and edits the classic-pcap records in place
(or splices one in), so that everything else in the capture stays what the
rig or the simulator wrote.  Used by ``bench/bench_hostile.py``, the tests of
outlier handling and the fuzz step of ``make test``.

>>> from hiltime.synth.hostile import extra_round          # doctest: +SKIP
>>> extra_round("captures/sim-slow", "/tmp/h", 10**8)      # doctest: +SKIP
"""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ..errors import CaptureFormatError
from ..rig import FieldSpec, load_rig
from .payload import encode_field

I64 = npt.NDArray[np.int64]

#: Seconds in a (Julian) year.
YEAR_S = 31_557_600


def pcap_records(data: bytes | bytearray) -> tuple[str, bool, I64, I64]:
    """Byte order, nanosecond precision, record-header offsets and caplens of a classic pcap.

    Examples
    --------
    >>> import io
    >>> from hiltime.synth.pcapwrite import write_pcap
    >>> f = io.BytesIO(); write_pcap(f, [5, 9], b"abcdef", [0, 2, 6])
    >>> pcap_records(f.getvalue())[2:]
    (array([24, 42]), array([2, 4]))
    """
    magic = bytes(data[:4])
    table = {b"\xd4\xc3\xb2\xa1": ("<", False), b"\x4d\x3c\xb2\xa1": ("<", True),
             b"\xa1\xb2\xc3\xd4": (">", False), b"\xa1\xb2\x3c\x4d": (">", True)}
    if magic not in table:
        raise CaptureFormatError("offset 0: not a classic pcap file")
    end, ns = table[magic]
    offs, lens = [], []
    pos = 24
    while pos + 16 <= len(data):
        caplen = struct.unpack_from(end + "I", data, pos + 8)[0]
        if pos + 16 + caplen > len(data):
            break
        offs.append(pos)
        lens.append(caplen)
        pos += 16 + caplen
    return end, ns, np.asarray(offs, np.int64), np.asarray(lens, np.int64)


def _copy_dir(src: str | Path, dst: str | Path) -> Path:
    s, d = Path(src), Path(dst)
    d.mkdir(parents=True, exist_ok=True)
    for f in s.iterdir():
        if f.is_file():
            shutil.copyfile(f, d / f.name)
    return d


def _udp_payload_starts(data: bytes | bytearray, offs: I64, port: int, sport: bool) -> tuple[I64, I64]:
    """Record indices and UDP payload offsets of IPv4/Ethernet datagrams with that port."""
    idx, pay = [], []
    for i, h in enumerate(offs.tolist()):
        f = h + 16
        if data[f + 12:f + 14] != b"\x08\x00":
            continue
        ihl = (data[f + 14] & 0x0F) * 4
        if data[f + 14 + 9] != 17:
            continue
        u = f + 14 + ihl
        p = struct.unpack_from(">H", data, u if sport else u + 2)[0]
        if p == port:
            idx.append(i)
            pay.append(u + 8)
    return np.asarray(idx, np.int64), np.asarray(pay, np.int64)


def _read_round(data: bytes | bytearray, at: int, spec: FieldSpec) -> float:
    return float(np.frombuffer(bytes(data[at + spec.offset:at + spec.offset + spec.size]), spec.dtype)[0])


def _write_round(data: bytearray, at: int, spec: FieldSpec, value: int) -> None:
    data[at + spec.offset:at + spec.offset + spec.size] = encode_field(spec, [value]).tobytes()


def extra_round(src: str | Path, dst: str | Path, value: int, where: float = 0.5) -> Path:
    """Copy ``src`` with one extra plant packet (a copy of one at ``where`` of the run) whose
    round counter reads ``value``, in the plant capture."""
    d = _copy_dir(src, dst)
    rig = load_rig(d / "rig.toml")
    path = d / "plant.pcap"
    data = bytearray(path.read_bytes())
    _, _, offs, lens = pcap_records(data)
    idx, pay = _udp_payload_starts(data, offs, rig.plant.port, sport=True)
    k = int(len(idx) * where)
    i = int(idx[k])
    rec = bytearray(data[offs[i]:offs[i] + 16 + lens[i]])
    _write_round(rec, int(pay[k] - offs[i]), rig.plant_to_controller["round"], value)
    at = int(offs[i] + 16 + lens[i])
    path.write_bytes(bytes(data[:at]) + bytes(rec) + bytes(data[at:]))
    return d


def timestamp_off(src: str | Path, dst: str | Path, years: float = 3.0, where: float = 0.5,
                  capture: str = "plant.pcap") -> Path:
    """Copy ``src`` with one rig record of ``capture`` timestamped ``years`` later (or earlier)."""
    d = _copy_dir(src, dst)
    rig = load_rig(d / "rig.toml")
    path = d / capture
    data = bytearray(path.read_bytes())
    end, _, offs, _ = pcap_records(data)
    idx, _ = _udp_payload_starts(data, offs, rig.plant.port, sport=True)
    i = int(idx[int(len(idx) * where)])
    sec = struct.unpack_from(end + "I", data, int(offs[i]))[0]
    struct.pack_into(end + "I", data, int(offs[i]), int(sec + years * YEAR_S))
    path.write_bytes(bytes(data))
    return d


def counter_jump(src: str | Path, dst: str | Path, jump: int, where: float = 0.5) -> Path:
    """Copy ``src`` where the plant's round counter jumps by ``jump`` at ``where`` of the run and
    keeps counting from there: in both captures, in the plant's packets and in the rounds the
    controller's replies carry."""
    d = _copy_dir(src, dst)
    rig = load_rig(d / "rig.toml")
    fspec, rspec = rig.plant_to_controller["round"], rig.controller_to_plant["round"]
    p = d / "plant.pcap"
    data = bytearray(p.read_bytes())
    _, _, offs, _ = pcap_records(data)
    _, pay = _udp_payload_starts(data, offs, rig.plant.port, sport=True)
    r_mid = _read_round(data, int(pay[int(len(pay) * where)]), fspec)
    for name in ("plant.pcap", "controller.pcap"):
        path = d / name
        data = bytearray(path.read_bytes())
        _, _, offs, _ = pcap_records(data)
        for port, spec in ((rig.plant.port, fspec), (rig.controller.port, rspec)):
            _, pay = _udp_payload_starts(data, offs, port, sport=True)
            for at in pay.tolist():
                r = _read_round(data, at, spec)
                if np.isfinite(r) and r >= r_mid:
                    _write_round(data, at, spec, int(r) + jump)
        path.write_bytes(bytes(data))
    return d


__all__ = ["YEAR_S", "counter_jump", "extra_round", "pcap_records", "timestamp_off"]


def stray_field(src: str | Path, dst: str | Path, fname: str, value: int, where: float = 0.5,
                capture: str = "plant.pcap") -> Path:
    """Copy ``src`` where one datagram of ``capture`` has its ``fname`` field read ``value`` (a bit
    flip): ``"consumed"`` in a plant packet, ``"seq"`` in a controller reply."""
    d = _copy_dir(src, dst)
    rig = load_rig(d / "rig.toml")
    port, layout = ((rig.plant.port, rig.plant_to_controller) if fname == "consumed"
                    else (rig.controller.port, rig.controller_to_plant))
    path = d / capture
    data = bytearray(path.read_bytes())
    _, _, offs, _ = pcap_records(data)
    _, pay = _udp_payload_starts(data, offs, port, sport=True)
    _write_round(data, int(pay[int(len(pay) * where)]), layout[fname], value)
    path.write_bytes(bytes(data))
    return d
