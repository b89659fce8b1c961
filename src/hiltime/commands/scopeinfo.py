"""``hiltime scopeinfo``: what a scope / logic-analyzer CSV holds (format, channels, edges, pulses)."""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from ..units import ns_to_s
from ._scope_options import add_scope_options, scope_settings


def _help() -> str:
    from ..io.scope import SCOPE_FORMATS

    lines = "\n".join(f"  {name:<16} {fmt.description}" for name, fmt in SCOPE_FORMATS.items())
    return (
        "Show what an oscilloscope or logic-analyzer CSV holds: its format (sniffed unless\n"
        "--scope-format is given), channels, sample interval, edges per channel and statistics\n"
        "of the pulses (control steps, thesis §3.5.1) on the chosen channel: count, width T_e\n"
        "(min / median / mean / max) and the median period.\n\n"
        "Analog channels: unless given, the threshold is midway between the channel's own two\n"
        "levels (the two modes of its amplitude histogram), the hysteresis comes from its noise\n"
        "and stretches shorter than 2.5 sample intervals are glitches; a channel without two\n"
        "clear levels is refused (give --threshold).\n\n"
        f"Supported formats:\n{lines}\n"
    )


def register(sub: Any) -> None:
    p = sub.add_parser(
        "scopeinfo",
        help="show the format, channels, edges and pulse widths of a scope CSV",
        description=_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE", help="the scope / logic-analyzer CSV")
    add_scope_options(p)
    p.add_argument("--json", action="store_true", help="print JSON (times in seconds) instead of text")
    p.set_defaults(func=run)


def _stats(w: np.ndarray) -> dict[str, float | None]:
    if w.size == 0:
        return {"min_s": None, "median_s": None, "mean_s": None, "max_s": None}
    return {"min_s": ns_to_s(int(w.min())), "median_s": ns_to_s(float(np.median(w))),
            "mean_s": ns_to_s(float(w.mean())), "max_s": ns_to_s(int(w.max()))}


def info(args: argparse.Namespace) -> dict[str, Any]:
    from ..errors import AnalysisError
    from ..io.scope import extract_pulses, find_edges, read_scope

    st = scope_settings(args)
    tr = read_scope(args.file, format=args.scope_format)
    chosen = args.scope_channel or (tr.channels[0] if tr.channels else None)
    chans = []
    for name in tr.channels:
        t = (tr.digital.get(name) or tr.analog[name])[0]
        c: dict[str, Any] = {"name": name, "kind": "digital" if name in tr.digital else "analog", "rows": int(t.size)}
        try:
            e = find_edges(tr, name, **(st if name == chosen else {"min_glitch_ns": st["min_glitch_ns"]}))
        except AnalysisError as exc:
            if name == chosen:
                raise
            c.update({"rising_edges": None, "falling_edges": None, "threshold_v": None, "problem": str(exc)})
            chans.append(c)
            continue
        lv = e.levels
        c.update({
            "rising_edges": int(e.rising_ns.size),
            "falling_edges": int(e.falling_ns.size),
            "threshold_v": e.threshold,
            "hysteresis_v": e.hysteresis,
            "levels_v": [lv.low, lv.high] if lv is not None else None,
            "noise_v": lv.noise if lv is not None else None,
            "min_glitch_s": ns_to_s(e.min_glitch_ns),
            "glitches_removed": e.glitches,
        })
        chans.append(c)
    p = extract_pulses(tr, args.scope_channel, args.scope_semantics, **st)
    period = np.diff(p.start_ns)
    return {
        "file": tr.path,
        "format": tr.format,
        "channels": chans,
        "sample_interval_s": ns_to_s(tr.sample_interval_ns) if tr.sample_interval_ns else None,
        "sample_rate_hz": (1e9 / tr.sample_interval_ns) if tr.sample_interval_ns else None,
        "pulses": {
            "channel": p.channel,
            "semantics": p.semantics,
            "count": len(p),
            "first_start_s": ns_to_s(int(p.start_ns[0])) if len(p) else None,
            "width": _stats(p.width_ns),
            "period_median_s": ns_to_s(float(np.median(period))) if period.size else None,
        },
    }


def _fmt(s: float | None) -> str:
    if s is None:
        return "-"
    a = abs(s)
    if a >= 1 or a == 0:
        return f"{s:.6f} s"
    if a >= 1e-3:
        return f"{s * 1e3:.3f} ms"
    if a >= 1e-6:
        return f"{s * 1e6:.3f} us"
    return f"{s * 1e9:.1f} ns"


def run(args: argparse.Namespace) -> int:
    d = info(args)
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    print(f"file:            {d['file']}")
    print(f"format:          {d['format']}")
    rate = d["sample_rate_hz"]
    print(f"sample interval: {_fmt(d['sample_interval_s'])}" + (f" ({rate:.6g} Sa/s)" if rate else ""))
    for c in d["channels"]:
        head = f"channel {c['name']!r}: {c['kind']}, {c['rows']} rows"
        if c["rising_edges"] is None:
            print(f"{head}, no edges: {c['problem']}")
            continue
        extra = ""
        if c.get("levels_v"):
            extra += f", levels {c['levels_v'][0]:.3f} / {c['levels_v'][1]:.3f} V (noise {c['noise_v'] * 1e3:.1f} mV)"
        if c["threshold_v"] is not None:
            extra += f", threshold {c['threshold_v']:.3f} V, hysteresis {c['hysteresis_v']:.3f} V"
        if c["min_glitch_s"]:
            extra += f", {c['glitches_removed']} glitch(es) under {_fmt(c['min_glitch_s'])} removed"
        print(f"{head}, {c['rising_edges']} rising / {c['falling_edges']} falling edges{extra}")
    p = d["pulses"]
    w = p["width"]
    print(f"pulses on {p['channel']!r} ({p['semantics']}): {p['count']}")
    if p["count"]:
        print(f"  width T_e: min {_fmt(w['min_s'])}, median {_fmt(w['median_s'])}, mean {_fmt(w['mean_s'])}, max {_fmt(w['max_s'])}")
        print(f"  period (median): {_fmt(p['period_median_s'])}")
    return 0
