"""Findings in words: each ledger step as a sentence in the rig's terms, with a remedy.

:func:`explain_step` turns an accepted effect (its fitted params, the gap's details before
and after it) into an ``explanation`` — what the effect is and the evidence, with numbers
and units — and a ``remedy`` — what to do about it, with the ``hiltime whatif`` command that
quantifies it where the model has a lever for it.  :func:`describe_unknown` says where an
unexplained difference sits (rounds and seconds), in which quantity, by how much and its
shape (step, burst, periodic, slow drift).

Examples
--------
>>> e, r = explain_step("wire-loss", {"fwd": 0.01, "rev": 0.0}, {}, {}, source="cap", n_rounds=5000,
...                     period_ns=5_000_000)
>>> e
'packets are lost on the wire: 1.00% of the plant packets (about 50 of 5000) and 0.00% of the replies never reach the other host'
"""

from __future__ import annotations

import shlex
from typing import Any

import numpy as np
import numpy.typing as npt

from .gap import lowpass

#: the compared quantities in the rig's terms
QUANTITY = {
    "T_r": "the round-trip time T_r (plant send to the send of the round that applies the reply)",
    "D_q1": "the wait in the controller's receive buffer D_q1",
    "D_q2": "the wait in the plant's receive buffer D_q2",
    "dt_P": "the time from a plant send to its reply's arrival dt_P",
    "d_fwd": "the plant-to-controller delivery time",
    "d_rev": "the controller-to-plant delivery time",
    "offset": "the controller clock's offset plus delivery time",
    "T_e": "the controller's execution time",
    "tick_interval": "the time between controller ticks",
    "plant_lag": "the plant's send time after its tick grid",
    "fwd_lost": "plant packets lost on the wire",
    "rev_lost": "replies lost on the wire",
    "ctrl_dropped": "plant packets dropped at the controller's full buffer",
    "plant_dropped": "replies dropped at the plant's full buffer",
    "ctrl_empty": "controller ticks that found no new packet",
    "plant_empty": "plant ticks that found no new reply",
    "fwd_reordered": "plant packets that overtook an earlier one",
    "rev_reordered": "replies that overtook an earlier one",
    "used": "which rounds the controller used",
}


def _ms(ns: float) -> str:
    return f"{ns / 1e6:.3g} ms" if abs(ns) >= 100_000 else f"{ns / 1e3:.0f} us"


def _whatif(source: str, *args: str) -> str:
    return "hiltime whatif " + " ".join(shlex.quote(a) for a in (source or "DIR", *args))


def _count_evidence(before: dict[str, Any], after: dict[str, Any], terms_before: dict[str, float],
                    terms_after: dict[str, float]) -> str:
    """The term the step improved most, in words: a count ('a measured, where the model predicts
    b without it and c with it') or a distribution's median."""
    best = None
    for name, tb in terms_before.items():
        d = tb - terms_after.get(name, tb)
        det_b, det_a = before.get(name), after.get(name)
        if d > 0.02 and det_b and det_a and ("measured" in det_b or "measured_median_ns" in det_b) \
                and (best is None or d > best[0]):
            best = (d, name, det_b, det_a)
    if best is None:
        return ""
    _, name, b, a = best
    kind, q = name.split(":", 1)
    what = QUANTITY.get(q, q)
    if kind == "ks":
        return (f"{what}: median {_ms(b['measured_median_ns'])} measured, where the model without it gives "
                f"{_ms(b['simulated_median_ns'])} and with it {_ms(a['simulated_median_ns'])}")
    if kind == "tail":
        what = f"{QUANTITY.get(q, q)} beyond {_ms(b['threshold_ns'])}"
    return (f"{what}: {b['measured']} measured, where the model without it predicts {b['simulated']} "
            f"and with it {a['simulated']}")


def _standing_words(p: dict[str, Any], period_ns: int) -> str:
    """The spikes that left an item standing in a buffer (the catalog's ``standing``), in words:
    what a few spikes do to every round after them."""
    said = []
    for d, item, other, host in (("rev", "reply", "replies", "plant"), ("fwd", "plant packet", "packets", "controller")):
        q = p.get(d)
        for s in (q.get("standing") or []) if isinstance(q, dict) else []:
            steps = s["T_r_step_ns"] / period_ns
            said.append(f"the {item} of round {s['round']} came {_ms(s['late_ns'])} later than usual, after the {host}'s tick, "
                        f"which found nothing new; the next found two {other} and left one standing in the {host}'s "
                        f"{s['buffer']}-slot buffer: from round {s['round']} on T_r is {_ms(s['T_r_step_ns'])} "
                        f"({steps:.0f} sample time{'s' if round(steps) != 1 else ''}) longer, on "
                        f"{s['raised_share']:.0%} of the later rounds")
    return ("; " + "; ".join(said)) if said else ""


def explain_step(effect: str, params: dict[str, Any], detail_before: dict[str, Any], detail_after: dict[str, Any],
                 *, source: str = "", n_rounds: int = 0, period_ns: int = 5_000_000,
                 terms_before: dict[str, float] | None = None, terms_after: dict[str, float] | None = None,
                 declared: dict[str, int] | None = None) -> tuple[str, str]:
    """``(explanation, remedy)`` of one accepted effect (see the module docstring)."""
    p = params
    span_s = n_rounds * period_ns / 1e9
    ev = _count_evidence(detail_before, detail_after, terms_before or {}, terms_after or {})
    dec = declared or {}
    if effect == "buffer-depth":
        parts = []
        for host, key in (("controller", "controller"), ("plant", "plant")):
            decl = dec.get(host, p.get(f"declared_{key}"))
            cap = p.get(key)
            if cap is not None and decl is not None and cap != decl:
                parts.append(f"the {host}'s receive buffer holds {cap} packets, not the declared {decl}")
        text = "; ".join(parts) or f"the receive buffers hold {p.get('controller')} (controller) and {p.get('plant')} (plant) packets"
        ex = text + (f": {ev}" if ev else "")
        host = "controller" if "controller's" in text else "plant"
        decl = dec.get(host, p.get(f"declared_{host}", 1))
        rem = (f"set the {host}'s socket receive buffer to the declared depth (or declare the real one in the rig "
               f"profile); `{_whatif(source, f'--{host}-buffer', str(decl))}` quantifies the declared depth")
    elif effect == "stall":
        subs = [p[h] for h in ("plant", "controller") if isinstance(p.get(h), dict)] or [p]
        sent = []
        for s in subs:
            after = {"catch-up": (f"then ran the {s['missed_ticks']} missed ticks back to back"
                                  + (f" ({_ms(s['catch_up_spacing_median_ns'])} apart)" if s.get("catch_up_spacing_median_ns") else "")),
                     "skip": f"then dropped the {s['missed_ticks']} missed ticks"}.get(s["policy"], "")
            sent.append(f"the {s['host']} process stopped {s['stalls']} times in {span_s:.0f} s "
                        f"({s['per_minute']:.2g} per minute), for up to {_ms(s['length_max_ns'])} "
                        f"(median {_ms(s['length_median_ns'])}): a tick more than half a sample time late, "
                        f"{after}".rstrip(", "))
        ex = "; ".join(sent) + (f" ({ev})" if ev else "")
        host = p["host"] if p["host"] in ("plant", "controller") else "both"
        other = "skip" if p.get("policy") == "catch-up" else "catch-up"
        rem = (f"run the {'plant and controller' if host == 'both' else host} with real-time priority on a core of "
               f"its own (hiltime rig run --rt-priority; no other load on that host); "
               f"`{_whatif(source, '--stall-max', '1ms', '--stall-host', host)}` quantifies stalls of at most 1 ms, "
               f"`{_whatif(source, '--stall-policy', other, '--stall-host', host)}` the {other} policy")
    elif effect == "delivery-tail":
        parts = []
        for d, label in (("fwd", "plant-to-controller"), ("rev", "controller-to-plant")):
            q = p.get(d)
            if isinstance(q, dict):
                parts.append(f"{q['spikes']} {label} packets ({q['prob']:.2%}) took {_ms(q['extra_median_ns'])} longer "
                             f"than usual (up to {_ms(q['extra_max_ns'])})")
        ex = "delivery-time spikes: " + "; ".join(parts) + _standing_words(p, period_ns) + (f" ({ev})" if ev else "")
        rem = ("find what holds the packets up (other traffic on the link, interrupt coalescing, a busy switch); "
               f"`{_whatif(source, '--controller-buffer', '2')}` quantifies a deeper controller buffer absorbing them")
        hosts = [h for d, h in (("rev", "plant"), ("fwd", "controller"))
                 if isinstance(p.get(d), dict) and p[d].get("standing")]
        if hosts:  # what keeps a late packet from standing in a buffer for the rest of the run
            rem += "; " + ", ".join(f"`{_whatif(source, f'--{h}-buffer', '1')}` a one-slot {h} buffer, which keeps "
                                    f"no packet standing" for h in hosts)
    elif effect == "wire-loss":
        pf, pr = float(p.get("fwd", 0.0)), float(p.get("rev", 0.0))
        ex = (f"packets are lost on the wire: {pf:.2%} of the plant packets (about {pf * n_rounds:.0f} of {n_rounds}) "
              f"and {pr:.2%} of the replies never reach the other host")
        rem = "check the link (cable, NIC error counters, a full queue on the way); the model has no what-if lever for loss"
    elif effect == "exec-overrun":
        ex = (f"{p['overruns']} controller steps ({p['prob']:.2%}) took {_ms(p['extra_median_ns'])} longer than usual"
              + (f" ({ev})" if ev else ""))
        rem = ("profile the controller's step (what runs on it now and then); a longer sample time leaves room: "
               f"`{_whatif(source, '--controller-sample-time', f'{period_ns * 1.2 / 1e6:g}ms')}` quantifies it")
    elif effect == "tick-jitter":
        subs = [p[h] for h in ("controller", "plant") if isinstance(p.get(h), dict)] or [p]
        parts = []
        for s in subs:
            if s.get("host") == "controller":
                parts.append(f"the controller's ticks run late by up to {_ms(s['p99_ns'])} (99th percentile; median "
                             f"{_ms(s['median_ns'])}) after its clock's grid")
            else:
                parts.append(f"{s['late_ticks']} plant ticks ({s['late_ticks'] / max(n_rounds, 1):.2%}) ran late, "
                             f"by up to {_ms(s['max_ns'])}")
        ex = "tick jitter: " + "; ".join(parts) + (f" ({ev})" if ev else "")
        rem = ("give the late process real-time priority (hiltime rig run --rt-priority) or a core of its own; "
               "the model has no what-if lever for jitter")
    elif effect == "read-policy":
        ex = (f"the {p.get('host')} reads the newest packet and discards the older ones (not FIFO as declared)"
              + (f": {ev}" if ev else ""))
        rem = f"declare the policy in the rig profile; `{_whatif(source, '--controller-buffer', '1')}` shows one slot"
    elif effect == "reordering":
        ex = (f"packets overtake each other on the wire: {p.get('fwd_reordered', 0)} plant packets and "
              f"{p.get('rev_reordered', 0)} replies arrived before an earlier one")
        rem = "find the path that reorders (several queues or links); the model has no what-if lever for it"
    elif effect == "clock-step":
        steps = p.get("steps", [])
        desc = ", ".join(f"{s['size_ns'] / 1e6:+.3f} ms at {s['time_s']:.2f} s" for s in steps)
        ex = f"the controller's clock reading jumped {desc} (a time synchronisation step)"
        rem = ("let the time daemon slew rather than step the clock (e.g. chrony without makestep), or time "
               "the controller from a monotonic clock; the analyzer already corrects for the step")
    elif effect == "clock-drift":
        ppm = float(p.get("drift_ppm", 0.0))
        ex = (f"the controller's clock runs {abs(ppm):.1f} ppm {'fast' if ppm > 0 else 'slow'} against the plant's: "
              f"{abs(ppm) * span_s / 1e3:.3g} ms over the {span_s:.0f} s run")
        rem = ("nothing to change for latency (the analyzer corrects for it); synchronise the clocks (PTP) "
               "when absolute times matter")
    elif effect == "drift-change":
        ch = p.get("changes", [])
        desc = ", ".join(f"{c['drift_ppm']:.2f} ppm from {c['time_s']:.1f} s" for c in ch)
        ex = f"the controller oscillator's rate changes: {p.get('initial_ppm', 0.0):.2f} ppm, then {desc} (temperature, a sync daemon)"
        rem = "keep the hosts' temperature steady or discipline the oscillator (PTP); the analyzer follows the change"
    else:
        ex = f"{effect}: {p}"
        rem = "see `hiltime diagnose --help`"
    return ex, rem


def classify_shape(diff: npt.ArrayLike) -> str:
    """The shape of a difference series (measured minus model, low-pass filtered): ``step``
    (one change of level that stays), ``burst`` (large only in a few short stretches),
    ``periodic`` (a dominant period), or ``slow drift`` (a trend).

    Examples
    --------
    >>> import numpy as np
    >>> x = np.zeros(2000); x[1200:] = 1.0
    >>> classify_shape(x)
    'step'
    >>> x = np.zeros(2000); x[500:560] = 1.0
    >>> classify_shape(x)
    'burst'
    >>> classify_shape(np.linspace(0, 1, 2000))
    'slow drift'
    >>> classify_shape(np.sin(np.arange(2000) / 20.0))
    'periodic'
    """
    d = np.asarray(diff, dtype=np.float64)
    d = d[np.isfinite(d)]
    n = d.size
    if n < 20 or float(np.ptp(d)) == 0.0:
        return "burst"
    a = np.abs(d - np.median(d))
    big = a > 0.5 * a.max()
    if big.mean() < 0.1:
        return "burst"
    # one change point: the best two-level fit explains most of the variance
    c = np.cumsum(d)
    k = np.arange(1, n)
    m1 = c[:-1] / k
    m2 = (c[-1] - c[:-1]) / (n - k)
    between = k * (n - k) / n * (m1 - m2) ** 2
    var = float(((d - d.mean()) ** 2).sum())
    i = int(np.argmax(between))
    step_r2 = float(between[i]) / var if var > 0 else 0.0
    t = np.arange(n, dtype=np.float64)
    slope, icpt = np.polyfit(t, d, 1)
    lin_r2 = 1.0 - float(((d - (slope * t + icpt)) ** 2).sum()) / var if var > 0 else 0.0
    spec = np.abs(np.fft.rfft(d - d.mean())) ** 2
    per = float(spec[2:].max() / spec[1:].sum()) if spec.size > 3 and spec[1:].sum() > 0 else 0.0
    if per > 0.5 and int(np.argmax(spec[2:])) + 2 >= 3:
        return "periodic"
    if step_r2 > 0.8 and step_r2 > lin_r2 + 0.05:
        return "step"
    if lin_r2 > 0.7:
        return "slow drift"
    return "step" if step_r2 > 0.6 else "burst"


def describe_unknown(meas: Any, sim: Any, terms: dict[str, float], period_ns: int, window: int = 200,
                     sim2: Any = None) -> list[dict[str, Any]]:
    """Where, in which quantity, by how much and in what shape the measurement and the final model
    differ: per series (``T_r``, ``dt_P``, ``offset``) whose filtered difference stands out — above
    the difference between two runs of the model (``sim`` and ``sim2``, other seeds), so that a
    history-dependent state one run has and another lacks is not reported — the rounds and
    seconds, the largest difference (ns) and the shape; and the worst other terms."""

    out: list[dict[str, Any]] = []
    n = min(meas.n_rounds, sim.n_rounds)
    for name in ("T_r", "dt_P", "offset"):
        a, b = meas.values[name][:n], sim.values[name][:n]
        if np.isfinite(a).sum() < 2 * window or np.isfinite(b).sum() < 2 * window:
            continue
        fb = lowpass(b, "mean", window)
        d = lowpass(a, "mean", window) - fb
        spread = 0.0
        if sim2 is not None:
            spread = float(np.nanmax(np.abs(lowpass(sim2.values[name][:n], "mean", window) - fb)))
        big = np.abs(d) > max(0.5 * float(np.nanmax(np.abs(d))), 1.5 * spread, 20_000.0)
        if not big.any():
            continue
        lo, hi = int(np.argmax(big)), int(n - 1 - np.argmax(big[::-1]))
        i = int(np.nanargmax(np.abs(d)))
        out.append({
            "quantity": name, "what": QUANTITY.get(name, name),
            "rounds": [lo, hi], "seconds": [round(lo * period_ns / 1e9, 2), round(hi * period_ns / 1e9, 2)],
            "difference_ns": float(d[i]), "shape": classify_shape(d),
            "fraction_of_rounds": round(float(big.mean()), 4),
        })
    for name, v in sorted(terms.items(), key=lambda t: -t[1])[:3]:
        q = name.split(":", 1)[-1]
        if v > 0 and not any(o["quantity"] == q for o in out):
            out.append({"quantity": q, "what": QUANTITY.get(q, q), "term": name, "distance": round(v, 4)})
    return out


def unknown_sentence(items: list[dict[str, Any]], gap: float) -> str:
    """One paragraph for the console: where and what the unexplained difference is."""
    parts = []
    for it in items:
        if "rounds" in it:
            sign = "longer" if it["difference_ns"] > 0 else "shorter"
            parts.append(f"{it['what']} is {_ms(abs(it['difference_ns']))} {sign} in the captures than in the model "
                         f"on rounds {it['rounds'][0]}-{it['rounds'][1]} ({it['seconds'][0]}-{it['seconds'][1]} s, "
                         f"{it['fraction_of_rounds']:.0%} of the rounds differ), shaped like a {it['shape']}")
        else:
            parts.append(f"{it['what']} differs in distribution ({it['term']}: {it['distance']:.2f})")
    return f"an unknown effect remains (gap {gap:.3f}): " + "; ".join(parts) if parts else \
        f"an unknown effect remains (gap {gap:.3f})"
