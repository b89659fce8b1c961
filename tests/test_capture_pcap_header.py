"""The pcap file header's refusals name the file, the offset and what was found."""

from __future__ import annotations

import numpy as np
import pytest

from hiltime.errors import CaptureFormatError
from hiltime.io.capture.pcap import parse


def _buf(b: bytes) -> np.ndarray:
    return np.frombuffer(b, dtype=np.uint8)


def test_not_a_pcap_names_the_four_magic_bytes() -> None:
    with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 0: not a pcap file \(magic 0a0b0c0d\)$"):
        parse(_buf(bytes.fromhex("0a0b0c0d0e0f") + bytes(18)), "x.pcap")


def test_an_archaic_version_is_refused_with_its_number() -> None:
    head = bytes.fromhex("d4c3b2a1") + (1).to_bytes(2, "little") + (4).to_bytes(2, "little") + bytes(16)
    with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 4: archaic pcap savefile format \(version 1\.4\)$"):
        parse(_buf(head), "x.pcap")


def test_a_short_header_is_refused_with_its_length() -> None:
    with pytest.raises(CaptureFormatError, match=r"^x\.pcap: offset 0: truncated pcap file header \(10 of 24 bytes\)$"):
        parse(_buf(bytes.fromhex("d4c3b2a1") + bytes(6)), "x.pcap")
