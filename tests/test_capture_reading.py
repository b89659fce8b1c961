"""How captures are read (issue 9 §4): a file truncated while it is being read is an error line or
a warning, never SIGBUS; a FIFO, a device or a directory is named as what it is."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hiltime.cli import main
from hiltime.io.capture import read_capture
from hiltime.synth.hostile import pcap_records

ROOT = Path(__file__).resolve().parents[1]
CAP = ROOT / "captures/sim-slow/plant.pcap"


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    return capsys.readouterr().err.strip()


def test_fifo_is_named_and_not_opened(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "plant.pcap"
    os.mkfifo(fifo)  # nobody writes to it: opening it for reading would block forever
    assert main(["capinfo", str(fifo)]) == 2
    msg = _err(capsys)
    assert msg.count("\n") == 0 and "is a FIFO (named pipe), not a capture file" in msg
    assert "empty file" not in msg


@pytest.mark.parametrize(("path", "kind"), [("/dev/zero", "a character device"), (".", "a directory")])
def test_non_regular_files_are_named(path: str, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["capinfo", path]) == 2
    assert f"is {kind}, not a capture file" in _err(capsys)


def test_symlink_to_a_fifo_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    os.mkfifo(tmp_path / "f")
    (tmp_path / "link.pcap").symlink_to(tmp_path / "f")
    assert main(["capinfo", str(tmp_path / "link.pcap")]) == 2
    assert "is a FIFO" in _err(capsys)


def test_truncated_after_opening_is_no_sigbus(tmp_path: Path) -> None:
    """The file is cut to 1000 bytes after the reader has it and before it is parsed and
    decoded: a memory map dies with SIGBUS here; the reader keeps what it read."""
    p = tmp_path / "plant.pcap"
    p.write_bytes(CAP.read_bytes())
    script = (
        "import os, sys\n"
        "from hiltime.io.capture import FORMATS, load_buffer, sniff_format, table_from_records\n"
        "buf, name = load_buffer(sys.argv[1])\n"
        "os.truncate(sys.argv[1], 1000)\n"
        "rec = FORMATS[sniff_format(bytes(buf[:16]))].parse(buf, name)\n"
        "t = table_from_records(rec, buf, name)\n"
        "print(t.n_records, int(t.sport.max()))\n"
    )
    r = subprocess.run([sys.executable, "-c", script, str(p)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, (r.returncode, r.stderr[-500:])
    n, _ = (int(x) for x in r.stdout.split())
    assert n == len(pcap_records(CAP.read_bytes())[2])  # every record of the file as it was


def test_truncated_during_capinfo_is_an_error_line_or_a_warning(tmp_path: Path) -> None:
    """A big capture cut while `hiltime capinfo` reads it, at a few moments: exit 0 or 2 with
    lines on stderr, never a signal or a traceback."""
    data = CAP.read_bytes()
    big = data[:24] + data[24:] * 12  # ~30 MB of real records (timestamps repeat: still a valid file)
    for delay in (0.0, 0.05, 0.15, 0.4):
        p = tmp_path / "big.pcap"
        p.write_bytes(big)
        proc = subprocess.Popen([sys.executable, "-m", "hiltime.cli", "capinfo", str(p)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        cut = threading.Timer(delay, os.truncate, (p, len(big) // 3 + 7))
        cut.start()
        _, err = proc.communicate(timeout=120)
        cut.join()
        assert proc.returncode in (0, 2), (delay, proc.returncode, err[-500:])
        assert "Traceback" not in err


def test_reading_is_a_copy_not_a_map(tmp_path: Path) -> None:
    p = tmp_path / "plant.pcap"
    p.write_bytes(CAP.read_bytes())
    cap = read_capture(p)
    assert not isinstance(cap.buffer, np.memmap)
    n = cap.n_records
    p.write_bytes(b"")  # the file emptied under a table in use: the table still reads
    t0 = time.perf_counter()
    flows = cap.udp_flows()
    assert n > 0 and len(flows) >= 2 and time.perf_counter() - t0 < 60
