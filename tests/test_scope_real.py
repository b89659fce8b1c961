"""Scope readers on real instrument exports (issue 14 §5).

The files under tests/data/scope/real/ were written by the instruments (or their
vendor software), not by this project: provenance and licences in
tests/data/scope/real/PROVENANCE.md.  Every expectation here comes from the file
itself, read independently of hiltime: the ``csv`` module for the rows,
:class:`decimal.Decimal` for exact times in the units the file's header names,
``float()`` for the values, and the header fields (sample interval, model,
record length) or the documented signal (a scope's 1.2 kHz calibrator) for the
rest.  Nothing is compared with hiltime's own earlier output.
"""

from __future__ import annotations

import csv
import datetime
import itertools
import math
import warnings
from decimal import ROUND_HALF_UP, Decimal
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hiltime.errors import AnalysisError, HiltimeWarning, ScopeFormatError
from hiltime.io.scope import extract_pulses, parse_scope, read_scope, sniff
from hiltime.io.scope.levels import measure_levels

REAL = Path(__file__).parent / "data" / "scope" / "real"


def _rows(path: Path, sep: str = ",") -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return [[c.strip() for c in r] for r in csv.reader(f, delimiter=sep)]


def _ns(text: str, shift: int) -> int:
    """Exact ``round(value * 10**shift)`` of a decimal text (half away from zero)."""
    return int((Decimal(text) * (Decimal(10) ** shift)).to_integral_value(rounding=ROUND_HALF_UP))


def _read(path: Path) -> tuple[object, list[str]]:
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        tr = read_scope(path)
    return tr, [str(x.message) for x in w if issubclass(x.category, HiltimeWarning)]


def _check_analog(tr: object, names: list[str], data: list[list[str]], shift: int, volts: float = 1.0) -> None:
    """Every channel: times exact in ns, values as the text says, row for row."""
    t_want = np.array([_ns(r[0], shift) for r in data], np.int64)
    for k, name in enumerate(names, start=1):
        t, v = tr.analog[name]  # type: ignore[attr-defined]
        assert t.dtype == np.int64
        assert np.array_equal(t, t_want), name
        want = np.array([float(r[k]) * volts for r in data])
        np.testing.assert_allclose(v, want, rtol=1e-12, atol=0, err_msg=name)


# -- Keysight / Agilent ---------------------------------------------------------------------------------


def test_agilent_mso7034a_csv() -> None:
    """The whole front-panel CSV of an MSO7034A: 100 points, channels 1 and 2, 20 µs apart."""
    path = REAL / "keysight" / "agilent_mso7034a_scope_6.csv"
    rows = _rows(path)
    assert rows[0] == ["x-axis", "1", "2"] and rows[1] == ["second", "Volt", "Volt"]
    data = rows[2:]
    assert sniff(path.read_bytes()) == "keysight"
    tr, warned = _read(path)
    assert warned == []  # a complete, correct file gets no warnings
    assert tr.format == "keysight"
    assert tr.channels == ["1", "2"]
    assert len(data) == 100 and all(tr.analog[c][0].size == 100 for c in tr.channels)
    steps = {Decimal(b[0]) - Decimal(a[0]) for a, b in zip(data, data[1:], strict=False)}
    assert steps == {Decimal("20.00E-06")}
    assert tr.sample_interval_ns == 20_000
    assert tr.t_end_ns == _ns(data[-1][0], 9) == 980_000
    _check_analog(tr, ["1", "2"], data, 9)


def test_agilent_mso7034a_calibrator_pulses() -> None:
    """The probe-compensation output is a 1.2 kHz square wave of 2.5 V (misc/square_wave_2ch/README).

    The pulses found on channel 1 rise one calibrator period apart (to within
    one 20 µs sample) and sit near 0 V / 2.5 V.
    """
    tr = read_scope(REAL / "keysight" / "agilent_mso7034a_scope_6.csv")
    t, v = tr.analog["1"]
    assert abs(np.median(v[v > 1.25]) - 2.5) < 0.05 and abs(np.median(v[v < 1.25])) < 0.05
    p = extract_pulses(tr, channel="1")
    rises = p.start_ns.tolist()
    assert len(rises) >= 2
    period = 1e9 / 1200
    for a, b in zip(rises, rises[1:], strict=False):
        assert abs((b - a) - period) <= 20_000 + 1


# -- Tektronix --------------------------------------------------------------------------------------------


def test_tektronix_mdo4104c_csv_head() -> None:
    """An MDO4104C CSV (two analog channels), its first 50 samples: header fields and rows."""
    path = REAL / "tektronix" / "mdo4104c_rtc_head.csv"
    rows = _rows(path)
    h = next(i for i, r in enumerate(rows) if r and r[0] == "TIME")
    header = {r[0]: r[1:] for r in rows[:h] if r and r[0]}
    data = [r for r in rows[h + 1 :] if r]
    assert sniff(path.read_bytes()) == "tektronix"
    tr, warned = _read(path)
    assert tr.format == "tektronix"
    assert tr.channels == rows[h][1:] == ["CH1", "CH2"]
    assert tr.metadata["Model"] == header["Model"][0] == "MDO4104C"
    assert tr.sample_interval_ns == _ns(header["Sample Interval"][0], 9) == 20
    steps = {Decimal(b[0]) - Decimal(a[0]) for a, b in zip(data, data[1:], strict=False)}
    assert steps == {Decimal("2e-08")}
    assert len(data) == 50 and all(tr.analog[c][0].size == 50 for c in tr.channels)
    assert header["Vertical Units"] == ["V", "V"] and header["Horizontal Units"][0] == "s"
    _check_analog(tr, ["CH1", "CH2"], data, 9)
    # The head keeps the header's "Record Length,100000": the reader says the file is cut short.
    assert header["Record Length"][0] == "100000"
    assert len(warned) == 1 and "Record Length 100000" in warned[0] and "holds 50 samples" in warned[0]



def test_tektronix_idle_bus_is_not_pulses() -> None:
    """The MDO4104C head is an idle I2C bus: SDA/SCL high at ~5 V, flickering over 0.08 V ADC steps.

    Its values take six steps (4.88 ... 5.28 V) with most samples on 5.04 or 5.12 V, so the
    median absolute deviation is 0; that once made 5.04 / 5.12 V "two clear levels" and
    three pulses of 90-160 ns.  A flat line must be refused (give a threshold), not pulsed.
    """
    path = REAL / "tektronix" / "mdo4104c_rtc_head.csv"
    rows = _rows(path)
    h = next(i for i, r in enumerate(rows) if r and r[0] == "TIME")
    ch1 = [float(r[1]) for r in rows[h + 1 :] if r]
    assert min(ch1) > 4.8 and max(ch1) < 5.3  # the file itself: no excursion to a low level
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HiltimeWarning)  # the head's Record Length warning
        tr = read_scope(path)
    lv = measure_levels(tr.analog["CH1"][1])
    assert lv is not None and "beyond the levels" in (lv.problem() or "")
    with pytest.raises(AnalysisError, match="no two clear signal levels"):
        extract_pulses(tr, channel="CH1")
    # With a threshold given, the line never crosses 2.5 V: no pulse at all.
    assert len(extract_pulses(tr, channel="CH1", threshold=2.5)) == 0

# -- Saleae Logic 2 ----------------------------------------------------------------------------------------


def _iso_ns(text: str) -> int:
    """ns since the epoch of an ISO 8601 date-time, via :mod:`datetime` plus the exact fraction digits."""
    main, _, rest = text.partition(".")
    digits = "".join(itertools.takewhile(str.isdigit, rest))
    tz = rest[len(digits) :]
    stamp = datetime.datetime.fromisoformat(main + (tz.replace("Z", "+00:00") or "+00:00"))
    return int(stamp.timestamp()) * 10**9 + int((digits + "000000000")[:9])


def test_saleae_logic2_iso8601_digital_head() -> None:
    """A Logic 2 digital export with ISO 8601 timestamps and named channels (SER, CLK, RCK).

    Before this file, the reader refused it ("time '2026-01-30T14:06:09.197352115+00:00'
    in field 1 is not a number"): the synthetic samples only had seconds.
    """
    path = REAL / "saleae" / "logic2_iso8601_74hc595_head.csv"
    rows = _rows(path)
    names, data = rows[0][1:], [r for r in rows[1:] if r]
    assert rows[0] == ["Time [s]", "SER", "CLK", "RCK"]
    assert sniff(path.read_bytes()) == "saleae2-digital"
    tr, warned = _read(path)
    assert warned == []
    assert tr.format == "saleae2-digital"
    assert tr.channels == names
    abs_ns = [_iso_ns(r[0]) for r in data]
    assert abs_ns == sorted(abs_ns) and len(data) == 41
    t0 = abs_ns[0]
    assert tr.metadata["start_epoch_ns"] == str(t0)
    assert tr.metadata["start_utc"] == "2026-01-30T14:06:09.197352115Z"
    assert tr.t_end_ns == abs_ns[-1] - t0 == 2_629_198  # 14:06:09.199981313 - 14:06:09.197352115
    for k, ch in enumerate(names, start=1):
        # Independent transitions: the first level, then every row where this column changes.
        want_t, want_v, last = [], [], None
        for ns, r in zip(abs_ns, data, strict=True):
            if r[k] != last:
                want_t.append(ns - t0)
                want_v.append(int(r[k]))
                last = r[k]
        t, v = tr.digital[ch]
        assert t.tolist() == want_t, ch
        assert v.tolist() == want_v, ch
    # CLK toggles every ~11 µs while SER shifts; its first falling edge is 642.073 µs after the start.
    assert tr.digital["CLK"][0][1] == 642_073


@settings(max_examples=150, deadline=None)
@given(
    st.datetimes(min_value=datetime.datetime(1900, 1, 1), max_value=datetime.datetime(2200, 12, 31)),
    st.integers(0, 999_999_999),
    st.sampled_from(["", "Z", "+00:00", "+05:30", "-08:00", "-0330"]),
    st.sampled_from(["T", " "]),
)
def test_iso_times_agree_with_datetime(when: datetime.datetime, frac: int, tz: str, sep: str) -> None:
    """The vectorised ISO 8601 column reader agrees with :mod:`datetime` to the ns."""
    text = f"{when:%Y-%m-%d}{sep}{when:%H:%M:%S}.{frac:09d}{tz}"
    tzs = tz if len(tz) != 5 else tz[:3] + ":" + tz[3:]
    want = _iso_ns(f"{when:%Y-%m-%dT%H:%M:%S}.{frac:09d}{tzs}")
    csv_bytes = f"Time [s],Channel 0\n{text},1\n".encode()
    tr = parse_scope(csv_bytes, "iso.csv")
    assert tr.metadata["start_epoch_ns"] == str(want)


def test_iso_time_damage_is_one_line() -> None:
    """A bad date-time names its line and field; never a traceback or a wrong time."""
    good = "2026-01-30T14:06:09.197352115+00:00"
    for bad in ("2026-02-30T14:06:09.1+00:00", "2026-01-30T24:06:09.1Z", "2026-01-30T14:06:09.+00:00",
                "2026-01-30T14:06:09.1+25:00", "2026-01-30T14:06:09.1 junk", "2026-01-30"):
        data = f"Time [s],SER\n{good},1\n{bad},0\n".encode()
        with pytest.raises(ScopeFormatError, match=r"^iso\.csv: line 3: time .* is neither a number nor an ISO 8601 date-time$"):
            parse_scope(data, "iso.csv")


# -- Rigol ---------------------------------------------------------------------------------------------------


def test_rigol_ds1054z_start_increment_head() -> None:
    """A DS1054Z CSV (``X,CH1..CH4,Start,Increment``): times from the sample number, 0.5 ns apart.

    Start -300 ns, Increment 0.5 ns: finer than hiltime's 1 ns resolution, so
    every other sample time is a half nanosecond, rounded (half up) once per
    sample from the exact rational; the sample interval is stated as unknown
    (None) rather than a wrong 0 or 1 ns.
    """
    path = REAL / "rigol" / "ds1054z_a_head.csv"
    rows = _rows(path)
    assert rows[0][:5] == ["X", "CH1", "CH2", "CH3", "CH4"] and rows[1][0] == "Sequence"
    start = Fraction(Decimal(rows[1][rows[0].index("Start")])) * 10**9
    inc = Fraction(Decimal(rows[1][rows[0].index("Increment")])) * 10**9
    assert (start, inc) == (-300, Fraction(1, 2))
    data = [r for r in rows[2:] if r]
    assert sniff(path.read_bytes()) == "rigol"
    tr, warned = _read(path)
    assert warned == []
    assert tr.format == "rigol" and tr.channels == ["CH1", "CH2", "CH3", "CH4"]
    assert len(data) == 50
    exact = [start + int(r[0]) * inc for r in data]
    want = np.array([math.floor(x + Fraction(1, 2)) for x in exact], np.int64)
    for ch in tr.channels:
        t, _ = tr.analog[ch]
        assert np.array_equal(t, want), ch
        assert max(abs(Fraction(int(a)) - b) for a, b in zip(t, exact, strict=True)) <= Fraction(1, 2)
    assert tr.sample_interval_ns is None
    for k, ch in enumerate(tr.channels, start=1):
        np.testing.assert_allclose(tr.analog[ch][1], [float(r[k]) for r in data], rtol=1e-12, atol=0)


def test_rigol_ds1102e_seconds_head() -> None:
    """A DS1102E CSV (``X,CH1,`` / ``Second,Volt,``): the times as the scope wrote them (float32 digits)."""
    path = REAL / "rigol" / "ds1102e_b_head.csv"
    rows = _rows(path)
    assert rows[0] == ["X", "CH1", ""] and rows[1] == ["Second", "Volt", ""]
    data = [r for r in rows[2:] if r]
    assert sniff(path.read_bytes()) == "rigol"
    tr, warned = _read(path)
    assert warned == []
    assert tr.channels == ["CH1"] and len(data) == 40
    _check_analog(tr, ["CH1"], data, 9)
    assert tr.analog["CH1"][0][:3].tolist() == [-6000, -5980, -5960]  # -5.9999998e-06 s is -6 µs to the ns
    steps = np.diff([_ns(r[0], 9) for r in data])
    assert set(steps.tolist()) == {20} and tr.sample_interval_ns == 20


def test_rigol_ds1204b_original_head() -> None:
    """A DS1204B CSV: ``,CH1,CH2,CH3,CH4`` (no name over the time column), rows ending in ``, ``.

    Before this file the reader refused it as no known format (it knew only the
    ``X,...`` header of the DS1000E/Z).
    """
    path = REAL / "rigol" / "ds1204b_original_head.csv"
    rows = _rows(path)
    assert rows[0] == ["", "CH1", "CH2", "CH3", "CH4"] and rows[1] == ["Second", "Volt", "Volt", "Volt", "Volt"]
    data = [r for r in rows[2:] if r]
    assert all(len(r) == 6 and r[5] == "" for r in data)  # the trailing ", "
    assert sniff(path.read_bytes()) == "rigol"
    tr, warned = _read(path)
    assert warned == []
    assert tr.format == "rigol" and tr.channels == ["CH1", "CH2", "CH3", "CH4"]
    assert len(data) == 40
    _check_analog(tr, tr.channels, data, 9)
    steps = {Decimal(b[0]) - Decimal(a[0]) for a, b in zip(data, data[1:], strict=False)}
    assert steps == {Decimal("8e-06")} and tr.sample_interval_ns == 8000


# -- Siglent (layout only: no redistributable real file was found) ------------------------------------------


def test_siglent_channel_prefixed_header_values() -> None:
    """Newer SDS1000X-E firmware writes ``Sample Interval,CH1:...`` and ``Vertical Units,CH1:V``.

    Layout seen in a real SDS1202X-E export (firmware 1.3.26) whose repository
    has no licence, so the file is not copied here: these lines follow its
    structure with values of this test's own.  ``Horizontal Units,us`` does not
    change the ``Second`` column, which is in seconds.
    """
    text = ("Record Length,Analog:4\nSample Interval,CH1:0.0000020000000\nVertical Units,CH1:mV,,,\n"
            "Vertical Scale,CH1:500,,,\nVertical Offset,CH1:0.00,,,\nHorizontal Units,us,,,\n"
            "Horizontal Scale,20000.0000000000,,,\nModel Number,SDS1202X-E,,,\nSerial Number,SDS1XXXXXXXXXX,,,\n"
            "Software Version,1.3.26,,,\nSource,CH1\nSecond,Volt\n"
            " 0.00000000000,1160.000\n 0.00000200000,1180.000\n 0.00000400000,1200.000\n 0.00000600000,1220.000\n")
    tr = parse_scope(text.encode(), "sds.csv")
    assert tr.format == "siglent" and tr.channels == ["CH1"]
    assert tr.sample_interval_ns == 2000  # from the header, CH1: prefix dropped
    assert tr.analog["CH1"][0].tolist() == [0, 2000, 4000, 6000]
    np.testing.assert_allclose(tr.analog["CH1"][1], [1.16, 1.18, 1.20, 1.22], rtol=1e-12)  # mV -> V
    with pytest.warns(HiltimeWarning, match=r"Record Length Analog:4 but the file holds 3 samples"):
        parse_scope(text.rsplit("\n", 2)[0].encode() + b"\n", "sds.csv")


# -- Tektronix TBS/TDS (layout only: the real exports found carry no licence) -------------------------------


def test_tektronix_tbs_layout_quirks() -> None:
    """Quirks of a real TBS1052B-EDU ``F0000CH1.CSV`` (firmware FV:v4.06), in a file of this test's own.

    The real file pads times with spaces (``,  -0.049600000000,``) and, past the
    metadata rows, writes them as ``-00.048880000000``; the values are exact all
    the same, and the header's Record Length (here 21) is checked against the rows.
    """
    meta = ["Record Length,2.100000e+01,", "Sample Interval,4.000000e-05,", "Trigger Point,1.000000000000e+01,",
            ",,", ",,", ",,", "Source,CH1,", "Vertical Units,V,", "Vertical Scale,5.000000e+00,",
            "Vertical Offset,0.000000e+00,", "Horizontal Units,s,", "Horizontal Scale,1.000000e-02,", "Pt Fmt,Y,",
            "Yzero,0.000000e+00,", "Probe Atten,1.000000e+00,", "Model Number,TBS1052B-EDU,",
            "Serial Number,C000000,", "Firmware Version,FV:v4.06,"]
    times = [f"{-0.0496 + 0.00004 * k:.12f}" for k in range(21)]
    volts = [f"{-5.0 + 0.2 * k:.5f}" for k in range(21)]
    lines = []
    for k in range(21):
        key = meta[k] if k < len(meta) else ",,"
        tt = f"  {times[k]}" if k < len(meta) else times[k].replace("-0.", "-00.")
        lines.append(f"{key},{tt},  {volts[k]},")
    tr = parse_scope(("\n".join(lines) + "\n").encode(), "F0000CH1.CSV")
    assert tr.format == "tektronix-tds" and tr.channels == ["CH1"]
    assert tr.metadata["Model Number"] == "TBS1052B-EDU"
    assert tr.analog["CH1"][0].tolist() == [_ns(x, 9) for x in times]
    assert tr.analog["CH1"][0][-1] == -48_800_000  # written as -00.048800000000
    np.testing.assert_allclose(tr.analog["CH1"][1], [float(v) for v in volts], rtol=1e-12)
    assert tr.sample_interval_ns == 40_000
    with pytest.warns(HiltimeWarning, match=r"Record Length 2.100000e\+01 but the file holds 20 samples"):
        parse_scope(("\n".join(lines[:-1]) + "\n").encode(), "F0000CH1.CSV")
