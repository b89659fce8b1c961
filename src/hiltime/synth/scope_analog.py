"""Analog oscilloscope exports of a GPIO pulse train with known edges (for tests and benchmarks).

A real scope does not see a clean 0/1 pin: it samples a 3.3 V line with an
offset, noise, a finite rise time, ringing after each edge, the odd glitch and
the ADC's quantisation.  :func:`analog_gpio` builds such a trace from known
pulse edges (the 50 % point of each ramp is the edge time, so the truth is the
pulse train given); :func:`analog_export` writes it in the layout of each
supported analog CSV format (:data:`ANALOG_FORMATS`, readers in
:mod:`hiltime.io.scope`).

Examples
--------
>>> import numpy as np
>>> t, v = analog_gpio([50_000], [77_000], interval_ns=1000, n=200, noise_v=0.0, ring=0.0, rise_ns=0)
>>> float(v[40]), float(v[60]), float(v[90])
(0.0, 3.3, 0.0)
>>> analog_export("saleae2-analog", t[:2], v[:2]).decode()
'Time [s],Channel 0\\n0.000000000,0.000000\\n0.000001000,0.000000\\n'
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from .scope import _decimal_bytes

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


def analog_gpio(
    start_ns: npt.ArrayLike,
    end_ns: npt.ArrayLike,
    *,
    interval_ns: int,
    n: int,
    t0_ns: int = 0,
    low: float = 0.0,
    high: float = 3.3,
    noise_v: float = 0.03,
    rise_ns: int | None = None,
    ring: float = 0.2,
    ring_period_ns: int | None = None,
    ring_tau_ns: int | None = None,
    glitches: int = 0,
    quantum_v: float | None = None,
    seed: int = 0,
) -> tuple[I64, F64]:
    """Samples ``(t_ns, volts)`` of a pin high on ``[start, end)`` of each pulse.

    Parameters
    ----------
    start_ns, end_ns
        The pulses' true edges (the 50 % points of the ramps).
    interval_ns, n, t0_ns
        Sample interval, number of samples, time of the first sample.
    low, high
        The two levels in volts (an offset is a ``low`` other than 0).
    noise_v
        Standard deviation of Gaussian noise on every sample.
    rise_ns
        10-90 % ramp time of both edges, linear (default: one sample interval).
    ring
        Amplitude of the damped ringing after each edge, a fraction of the swing
        (overshoot after a rising edge, undershoot after a falling one).
    ring_period_ns, ring_tau_ns
        Ringing period and decay time (default: 3 and 2 sample intervals).
    glitches
        Number of one- or two-sample spikes to the other level, placed away from the edges and
        from each other (at most that many: spikes closer than 8 samples are dropped).
    quantum_v
        ADC step; samples are rounded to it (default: none).
    seed
        Seed of the noise and of the glitch positions.
    """
    s = np.asarray(start_ns, dtype=np.int64)
    e = np.asarray(end_ns, dtype=np.int64)
    if s.shape != e.shape or (s.size and (np.any(e <= s) or np.any(s[1:] <= e[:-1]))):
        raise ParameterError("pulses must be ordered, not overlap and have positive widths")
    if interval_ns <= 0 or n < 1:
        raise ParameterError("interval_ns and n must be positive")
    rng = np.random.default_rng(seed)
    t = t0_ns + np.arange(n, dtype=np.int64) * interval_ns
    edges = np.empty(2 * s.size, np.int64)
    edges[0::2], edges[1::2] = s, e
    swing = high - low
    rise = float(interval_ns if rise_ns is None else rise_ns)
    # Ideal level, then a linear ramp around each edge (its middle at the edge time).
    k = np.searchsorted(edges, t, side="right")  # edges at or before each sample
    v = np.where(k % 2 == 1, high, low).astype(np.float64)
    if rise > 0 and edges.size:
        for side in (k - 1, k):  # the edge before and the edge after each sample
            ok = (side >= 0) & (side < edges.size)
            j = np.clip(side, 0, edges.size - 1)
            dt = (t - edges[j]).astype(np.float64)
            near = ok & (np.abs(dt) < rise / 1.6)  # the 10-90 % ramp spans 0.8 of the full one
            frac = np.clip(0.5 + dt / (rise / 0.8), 0.0, 1.0)
            up = j % 2 == 0
            v = np.where(near, low + swing * np.where(up, frac, 1.0 - frac), v)
    if ring > 0 and edges.size:
        per = float(ring_period_ns or 3 * interval_ns)
        tau = float(ring_tau_ns or 2 * interval_ns)
        j = np.clip(k - 1, 0, edges.size - 1)
        dt = (t - edges[j]).astype(np.float64) - rise / 1.6
        on = (k >= 1) & (dt >= 0)
        sign = np.where(j % 2 == 0, 1.0, -1.0)
        with np.errstate(over="ignore", under="ignore"):
            v += np.where(on, sign * ring * swing * np.exp(-np.maximum(dt, 0) / tau) * np.cos(2 * np.pi * dt / per), 0.0)
    if glitches > 0:
        guard = max(int(3 * rise), 4 * interval_ns, int(3 * (ring_tau_ns or 2 * interval_ns)))
        far = np.ones(n, bool)
        if edges.size:
            nearest = np.minimum(np.abs(t - edges[np.clip(k - 1, 0, edges.size - 1)]), np.abs(t - edges[np.clip(k, 0, edges.size - 1)]))
            far = nearest > 2 * guard
        cand = np.flatnonzero(far[:-1] & far[1:])
        if cand.size:
            at = np.sort(rng.choice(cand, size=min(glitches, cand.size), replace=False))
            if at.size > 1:  # glitches apart from each other too: two side by side would be a pulse
                apart = np.concatenate(([True], np.diff(at) > 8))
                at = at[apart]
            wide = rng.random(at.size) < 0.5
            for idx, w in zip(at.tolist(), wide.tolist(), strict=True):
                lv = high if k[idx] % 2 == 0 else low
                v[idx : idx + 1 + int(w)] = lv
    if noise_v > 0:
        v = v + rng.normal(0.0, noise_v, n)
    if quantum_v:
        v = np.round(v / quantum_v) * quantum_v
    return t, v


def pulse_train(period_ns: int, width_ns: int, count: int, first_ns: int, jitter_ns: int = 0, seed: int = 0) -> tuple[I64, I64]:
    """``count`` pulses of ``width_ns`` (± ``jitter_ns``) every ``period_ns`` from ``first_ns``."""
    rng = np.random.default_rng(seed + 1)
    s = first_ns + np.arange(count, dtype=np.int64) * period_ns
    w = np.full(count, width_ns, np.int64)
    if jitter_ns:
        w = w + rng.integers(-jitter_ns, jitter_ns + 1, count)
    return s, s + w


def _rows(fmt: str, *cols: npt.ArrayLike) -> str:
    parts = [np.asarray(c).tolist() for c in cols]
    return "".join((fmt % row) + "\n" for row in zip(*parts, strict=True))


def _seconds(t: I64) -> F64:
    return np.asarray(t, dtype=np.int64) / 1e9


def _rigol(t: I64, v: F64, ch: str) -> str:
    inc = int(t[1] - t[0]) if t.size > 1 else 1
    head = f"X,{ch},Start,Increment,\nSequence,Volt,{t[0] / 1e9:.9e},{inc / 1e9:.9e}\n"
    return head + _rows("%d,%.3e,", np.arange(t.size), v)


def _tektronix(t: I64, v: F64, ch: str) -> str:
    si = int(t[1] - t[0]) if t.size > 1 else 1
    meta = ["Model,MSO44", "Firmware Version,1.30", "", "Waveform Type,ANALOG", "Point Format,Y", "Horizontal Units,s",
            f"Sample Interval,{si / 1e9:.6e}", f"Record Length,{t.size}", "Vertical Units,V", "Label,GPIO", f"TIME,{ch}"]
    return "\r\n".join(meta) + "\r\n" + _rows("%.10e,%.5g", _seconds(t), v).replace("\n", "\r\n")


def _tds(t: I64, v: F64, ch: str) -> str:
    si = int(t[1] - t[0]) if t.size > 1 else 1
    keys = [("Record Length", f"{t.size:.6e}"), ("Sample Interval", f"{si / 1e9:.6e}"), ("Trigger Point", "0"),
            ("Source", ch), ("Vertical Units", "V"), ("Horizontal Units", "s"), ("Model Number", "TDS2012B")]
    out = []
    ts, vs = _seconds(t).tolist(), np.asarray(v).tolist()
    for i in range(len(ts)):
        a, b = keys[i] if i < len(keys) else ("", "")
        out.append(f"{a},{b},,{ts[i]:.12f},{vs[i]:.2f},\r\n")
    return "".join(out)


def _keysight(t: I64, v: F64, ch: str) -> str:
    return f"x-axis,{ch}\nsecond,Volt\n" + _rows("%+.9E,%+.6E", _seconds(t), v)


def _siglent(t: I64, v: F64, ch: str) -> str:
    si = int(t[1] - t[0]) if t.size > 1 else 1
    meta = [f"Record Length,Analog:{t.size},Digital:0,", f"Sample Interval,{si / 1e9:.6E},", "Vertical Units,V,",
            "Horizontal Units,S,", "Model Number,SDS1202X-E,", f"Source,{ch},", "Second,Value"]
    return "\n".join(meta) + "\n" + _rows("%.9E,%.6E", _seconds(t), v)


def _picoscope(t: I64, v: F64, ch: str) -> str:
    return f"Time,{ch}\r\n(ms),(V)\r\n\r\n" + _rows("%.8f,%.8f", np.asarray(t) / 1e6, v).replace("\n", "\r\n")


def _picoscope_de(t: I64, v: F64, ch: str) -> str:
    body = _rows("%.8f;%.8f", np.asarray(t) / 1e6, v).replace(".", ",")
    return f"Zeit;{ch}\r\n(ms);(V)\r\n\r\n" + body.replace("\n", "\r\n")


def _saleae2(t: I64, v: F64, ch: str) -> str:
    chars, used = _decimal_bytes(t)
    ts = [row[m].tobytes().decode("ascii") for row, m in zip(chars, used, strict=True)]
    return f"Time [s],{ch}\n" + "".join(f"{a},{b:.6f}\n" for a, b in zip(ts, np.asarray(v).tolist(), strict=True))


def _saleae1(t: I64, v: F64, ch: str) -> str:
    return f"Time[s], {ch}\n" + _rows("%.15f, %.6f", _seconds(t), v)


def _sigrok(t: I64, v: F64, ch: str) -> str:
    si = int(t[1] - t[0]) if t.size > 1 else 1
    if 10**9 % si:
        raise ParameterError("the sigrok writer needs a sample interval dividing 1 s")
    rate = 10**9 // si
    label = "kHz" if rate % 10**6 else "MHz"
    rtext = f"{rate // 1000} kHz" if label == "kHz" else f"{rate // 10**6} MHz"
    head = f"; CSV generated by libsigrok 0.5.2\n; from Demo device on Sat Dec 12 00:00:00 2026\n; Channels (1/1): {ch}\n; Samplerate: {rtext}\n"
    # libsigrok: the time column counts periods of the unit 1000**i >= rate, from one period.
    unit, sr = 0, 1
    while sr < rate:
        unit, sr = unit + 1, sr * 1000
    period = sr // rate
    xl = ["samples", "milliseconds", "microseconds", "nanoseconds"][unit]
    return head + f"{xl},V\n" + _rows("%d,%g", (np.arange(t.size) + 1) * period, v)


#: Analog CSV layouts written by :func:`analog_export` (format name -> writer); the names are
#: :data:`hiltime.io.scope.SCOPE_FORMATS` keys, ``picoscope-de`` is PicoScope in a German locale.
ANALOG_FORMATS: dict[str, Callable[[I64, F64, str], str]] = {
    "rigol": _rigol,
    "tektronix": _tektronix,
    "tektronix-tds": _tds,
    "keysight": _keysight,
    "siglent": _siglent,
    "picoscope": _picoscope,
    "picoscope-de": _picoscope_de,
    "saleae2-analog": _saleae2,
    "saleae1-analog": _saleae1,
    "sigrok": _sigrok,
}

_CHANNEL = {"rigol": "CH1", "tektronix": "CH1", "tektronix-tds": "CH1", "keysight": "1", "siglent": "CH1",
            "picoscope": "Channel A", "picoscope-de": "Kanal A", "saleae2-analog": "Channel 0",
            "saleae1-analog": "Channel 0", "sigrok": "A0"}


def analog_export(fmt: str, t_ns: npt.ArrayLike, volts: npt.ArrayLike, channel: str | None = None) -> bytes:
    """The bytes of a one-channel analog export of ``(t_ns, volts)`` in format ``fmt``.

    Times must be uniform (every analog format states or implies a sample interval).
    """
    if fmt not in ANALOG_FORMATS:
        raise ParameterError(f"unknown analog format {fmt!r} (known: {', '.join(ANALOG_FORMATS)})")
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(volts, dtype=np.float64)
    return ANALOG_FORMATS[fmt](t, v, channel or _CHANNEL[fmt]).encode("utf-8")


def default_channel(fmt: str) -> str:
    """The channel name :func:`analog_export` writes for ``fmt``."""
    return _CHANNEL[fmt]
