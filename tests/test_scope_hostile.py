"""Scope readers on hostile input (issue 9 §4): they sniff before they read, refuse what is not a
regular file, cap columns and line lengths, stream rows, sort rows out of time order with a warning,
and turn every out-of-range header value into one line."""

from __future__ import annotations

import os
import threading
import tracemalloc
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from hiltime.cli import main
from hiltime.errors import HiltimeWarning, InputFileError, ScopeFormatError
from hiltime.io.scope import ScopeTrace, extract_pulses, parse_scope, read_scope
from hiltime.io.scope._table import CHUNK_BYTES
from hiltime.synth.scope import pulse_transitions, saleae_digital_bytes
from hiltime.synth.scope_analog import analog_export, analog_gpio, pulse_train


def _one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str], what: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hiltime: error: ") and err.count("\n") == 1 and what in err, err


def _peak(fn: Callable[[], object]) -> int:
    """Peak bytes allocated (Python and numpy) while ``fn`` runs."""
    return _traced(fn)[0]


def _traced(fn: Callable[[], object]) -> tuple[int, object]:
    """``fn()``'s peak bytes allocated (Python and numpy) and its result (None for a hiltime error)."""
    tracemalloc.start()
    try:
        try:
            out = fn()
        except (ScopeFormatError, InputFileError):
            out = None
        return tracemalloc.get_traced_memory()[1], out
    finally:
        tracemalloc.stop()


def test_fifo_is_refused_without_blocking(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "scope.csv"
    os.mkfifo(fifo)

    def unblock() -> None:  # if the reader ever opened the FIFO blocking, give it a writer so the test ends
        try:
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:
            pass

    guard = threading.Timer(10.0, unblock)
    guard.start()
    try:
        with pytest.raises(InputFileError, match=r"scope.csv: is a FIFO \(named pipe\), not a regular file"):
            read_scope(fifo)
        _one_line_exit_2(["scopeinfo", str(fifo)], capsys, "FIFO")
    finally:
        guard.cancel()


def test_devices_are_refused_before_any_read(capsys: pytest.CaptureFixture[str]) -> None:
    # /dev/zero never ends: reading it "to see what it is" grew until memory ran out
    assert _peak(lambda: read_scope("/dev/zero")) < 1 << 20
    with pytest.raises(InputFileError, match="/dev/zero: is a character device, not a regular file"):
        read_scope("/dev/zero")
    _one_line_exit_2(["scopeinfo", "/dev/zero"], capsys, "character device")


def test_big_file_that_is_no_csv_costs_its_head_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    big = tmp_path / "capture.bin"
    with open(big, "wb") as f:  # 2 GiB, sparse: costs nothing to make
        f.truncate(2 << 30)
    noise = tmp_path / "noise.bin"
    noise.write_bytes(np.random.default_rng(1).integers(0, 256, 8 << 20, dtype=np.uint8).tobytes())
    for f in (big, noise):
        assert _peak(lambda f=f: read_scope(f)) < 2 << 20  # the 256 KiB head, never the file
        with pytest.raises(ScopeFormatError, match=f"{f.name}: "):
            read_scope(f)
    _one_line_exit_2(["scopeinfo", str(big)], capsys, "capture.bin: line 1: longer than 256 KiB")
    _one_line_exit_2(["scopeinfo", str(noise)], capsys, "noise.bin")


def test_columns_and_line_lengths_are_capped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    wide = tmp_path / "wide.csv"  # 10^6 columns: the header row alone is 11 MB
    n = 10**6
    wide.write_text("Time [s]," + ",".join(f"Channel {i}" for i in range(n)) + "\n" + "0.0," + ",".join(["0.5"] * n) + "\n")
    assert _peak(lambda: read_scope(wide)) < 2 << 20
    _one_line_exit_2(["scopeinfo", str(wide)], capsys, "wide.csv: line 1: longer than 256 KiB")
    # a header that fits, rows with more fields than any instrument writes
    k = 1500
    rows = "".join(f"{i * 1e-6:.9f}," + ",".join(["0.5"] * k) + "\n" for i in range(3))
    many = tmp_path / "many.csv"
    many.write_text("Time [s]," + ",".join(f"C{i}" for i in range(k)) + "\n" + rows)
    _one_line_exit_2(["scopeinfo", str(many)], capsys, "many.csv: line 2: 1501 fields: more columns than a scope CSV has")
    # one endless line after a valid header
    endless = tmp_path / "endless.csv"
    endless.write_bytes(b"Time [s],Channel 0\n0.000000000,0.1\n" + b"1" * (6 << 20) + b"\n0.000001000,0.2\n")
    _one_line_exit_2(["scopeinfo", str(endless)], capsys, "endless.csv: line 3: longer than 1 MiB")


def _analog(n_pulses: int, fmt: str, pad: int = 0) -> tuple[bytes, np.ndarray]:
    s, e = pulse_train(5_000_000, 27_000, n_pulses, first_ns=1_000_000)
    t, v = analog_gpio(s, e, interval_ns=1000, n=(n_pulses * 5_000_000 + 2_000_000) // 1000, noise_v=0.03, seed=2)
    data = analog_export(fmt, t, v)
    if pad:  # the same values with longer fields (trailing zeros): more bytes, the same rows
        head, body = data.split(b"\n", 1)
        data = head + b"\n" + body.replace(b",", b"0" * pad + b",").replace(b"\n", b"0" * pad + b"\n")
    return data, e - s


def test_memory_follows_the_rows_kept_not_the_bytes(tmp_path: Path) -> None:
    short, truth = _analog(60, "saleae2-analog")
    long, _ = _analog(60, "saleae2-analog", pad=45)
    (tmp_path / "short.csv").write_bytes(short)
    (tmp_path / "long.csv").write_bytes(long)
    assert len(long) > 4 * len(short)
    p_short, a = _traced(lambda: read_scope(tmp_path / "short.csv"))
    p_long, b = _traced(lambda: read_scope(tmp_path / "long.csv"))
    assert isinstance(a, ScopeTrace) and isinstance(b, ScopeTrace)
    assert np.array_equal(a.analog["Channel 0"][0], b.analog["Channel 0"][0])
    assert np.allclose(a.analog["Channel 0"][1], b.analog["Channel 0"][1], rtol=1e-14, atol=0)
    assert np.array_equal(extract_pulses(b).width_ns, extract_pulses(a).width_ns)
    kept = a.analog["Channel 0"][0].nbytes + a.analog["Channel 0"][1].nbytes
    # The whole file in memory would cost len(long) (~33 MB) besides the arrays kept (~5 MB):
    assert p_long < len(long) / 2
    # and besides the values kept (twice while a column's blocks are joined), one block's work
    assert p_long < 1.3 * p_short + (1 << 20) and p_short < 3 * kept + 8 * CHUNK_BYTES


def test_rows_out_of_time_order_are_sorted_with_a_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, truth = _analog(30, "saleae2-analog")
    lines = data.split(b"\n")
    head, body = lines[0], [x for x in lines[1:] if x]
    k = len(body) // 3
    shuffled = b"\n".join([head, *body[k:], *body[:k]]) + b"\n"  # two pieces of the record swapped
    with pytest.warns(HiltimeWarning, match=r"u.csv: line \d+: rows out of time order .* sorted by time"):
        tr = parse_scope(shuffled, "u.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ref = parse_scope(data, "o.csv")  # in order: no warning
    assert np.array_equal(tr.analog["Channel 0"][0], ref.analog["Channel 0"][0])
    p = extract_pulses(tr)
    assert len(p) == truth.size and np.all(p.width_ns > 0) and np.abs(p.width_ns - truth).max() <= 2000
    # digital transition lists too (a sorted spreadsheet, say): never a negative width
    t, lv = pulse_transitions(np.arange(1, 9) * 5_000_000, np.arange(1, 9) * 5_000_000 + 27_000, zero_ns=0)
    dig = saleae_digital_bytes(t, lv).split(b"\n")
    rows = [x for x in dig[1:] if x]
    swapped = b"\n".join([dig[0], rows[0], *rows[9:], *rows[1:9]]) + b"\n"
    with pytest.warns(HiltimeWarning, match="rows out of time order"):
        d = extract_pulses(parse_scope(swapped, "d.csv"))
    assert d.width_ns.tolist() == [27_000] * 8
    f = tmp_path / "u.csv"
    f.write_bytes(shuffled)
    assert main(["scopeinfo", str(f)]) == 0
    assert "hiltime: warning: " in capsys.readouterr().err


@pytest.mark.parametrize(("fmt", "old", "new", "what"), [
    ("tektronix", "Sample Interval,1.000000e-06", "Sample Interval,1e999999999", "Sample Interval '1e999999999' is out of range"),
    ("tektronix", "Sample Interval,1.000000e-06", "Sample Interval,-Infinity", "Sample Interval '-Infinity' is out of range"),
    ("tektronix-tds", "Sample Interval,1.000000e-06", "Sample Interval,9e99999", "Sample Interval '9e99999' is out of range"),
    ("siglent", "Sample Interval,1.000000E-06", "Sample Interval,9E+999999999", "Sample Interval '9E+999999999' is out of range"),
    ("rigol", ",1.000000000e-06\n", ",1e999999999\n", "Increment '1e999999999' is out of range"),
    ("sigrok", "Samplerate: 1 MHz", "Samplerate: " + "9" * 5000 + " Hz", "samplerate '99999"),
    ("sigrok", "Samplerate: 1 MHz", "Samplerate: 99999999999999999999999 THz", "is out of range (at most 1 THz)"),
])
def test_huge_header_values_are_one_line_errors(fmt: str, old: str, new: str, what: str, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    t = np.arange(200, dtype=np.int64) * 1000
    v = np.where((t // 50_000) % 2 == 1, 3.3, 0.0)
    text = analog_export(fmt, t, v).decode()
    assert old in text
    f = tmp_path / f"{fmt}.csv"
    f.write_text(text.replace(old, new, 1))
    with pytest.raises(ScopeFormatError, match="out of range"):
        read_scope(f)
    _one_line_exit_2(["scopeinfo", str(f)], capsys, what)


def test_tiny_increment_and_long_records_stay_exact() -> None:
    # An Increment far below a nanosecond must not build a huge fraction; rounding stays exact.
    raw = b"X,CH1,Start,Increment,\nSequence,Volt,0,1e-999999999\n0,0.0,\n1,3.3,\n"
    tr = parse_scope(raw, "r.csv")
    assert tr.analog["CH1"][0].tolist() == [0, 0]
    # sigrok at 24 MHz, sample numbers past 2^32: times exact where 2 * k * 10^9 would wrap int64
    k = np.array([1, 2**33, 9 * 10**12 + 1])  # levels 1, 0, 1: every row a transition
    body = "".join(f"{int(x) * 41},{x % 2}\n" for x in k)
    tr = parse_scope(("; CSV generated by libsigrok 0.5.2\n; Channels (1/8): D0\n; Samplerate: 24 MHz\nTime,D0\n" + body).encode(), "s.csv")
    assert tr.digital["D0"][0].tolist() == [(2 * int(x) * 10**9 + 24 * 10**6) // (48 * 10**6) for x in k]
