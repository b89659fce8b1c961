"""``hiltime analyze``: a capture pair (and a scope CSV) -> per-round timeline, clock fit, report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..argtypes import seed
from ..errors import ParameterError
from ..inputs import VALIDATE_AUTO_MAX_ROUNDS
from ..outdir import Outputs
from ._inputs import add_input_args, resolve_inputs
from ._scope_options import add_scope_options, analyze_scope_kwargs

HELP = """\
Analyse the captures taken at both ends of a HIL rig.

Give either a capture directory (as `hiltime simulate` and `hiltime rig run` write it:
plant.pcap[ng], controller.pcap[ng], rig.toml and, when there is one, scope.csv), or the two
captures and --rig. Either capture may be missing ('-'): what the other determines is still
reported, the rest is shown as unknown.

Measured per round (thesis ch. 3-4): t_PO, t_PD, t_BO, t_BD, dt_P = t_BD - t_PO,
dt_B = t_BO - t_PD (corrected for the controller clock's drift), delivery time
T_d = dt_P - dt_B (eq. 3.5), the queuing delays D_q1 (controller buffer) and D_q2 (plant
buffer, eq. 4.2), round-trip time T_r, execution time T_e (from the scope), each round's fate;
and the controller clock's offset, drift (ppm) and steps.
"""


def register(sub: Any) -> None:
    p = sub.add_parser(
        "analyze",
        help="measure every timing quantity from a capture pair (and a scope CSV)",
        description=HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_input_args(p)
    add_scope_options(p, analyze_names=True)
    p.add_argument("--backend", choices=("native", "scapy", "pyshark"), default="native", help="capture reader (default: native)")
    p.add_argument("--json", metavar="FILE", help="write the JSON summary (times in seconds, unknown = null)")
    p.add_argument("--html", metavar="FILE", help="write a self-contained HTML timing report")
    p.add_argument("--pdf", metavar="FILE", help="write the timing report as PDF")
    p.add_argument("--rounds-out", metavar="FILE", help="write the per-round table (.parquet or .csv; ns, empty = unknown)")
    p.add_argument("--title", help="report title")
    val = p.add_mutually_exclusive_group()
    val.add_argument("--validate", dest="validate", action="store_true", default=None,
                     help="fit the latency model to the captures and add the validation section "
                          f"(default: on for captures of up to {VALIDATE_AUTO_MAX_ROUNDS:,} rounds with both sides)")
    val.add_argument("--no-validate", dest="validate", action="store_false", help="no model fit and validation")
    p.add_argument("--no-control", dest="control", action="store_false", default=None,
                   help="no control prediction (default: predicted when DIR has a quadcopter trajectory)")
    p.add_argument("--diagnose", action="store_true",
                   help="also name the effects the base model misses (as `hiltime diagnose`): the summary's "
                        "'diagnosis' and the report's first page give their words")
    p.add_argument("--base", default="thesis", metavar="MODEL",
                   help="with --diagnose: the base model, thesis (default), no-drift, or a model file")
    p.add_argument("--seed", type=seed, default=1, metavar="K", help="with --diagnose: seed of the model simulations (default: 1)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress and no summary on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import pipeline
    from ..progress import Steps

    inp = resolve_inputs(args)
    pipeline.check_validate(inp, args.validate, args.diagnose)
    scope_kw = analyze_scope_kwargs(args)
    if args.rounds_out and Path(args.rounds_out).suffix not in (".parquet", ".csv"):
        raise ParameterError(f"{args.rounds_out}: --rounds-out must end in .parquet or .csv")
    # every output is written aside and moved into place only when all are complete:
    # a failure or Ctrl-C leaves none of them (and old files intact)
    outs = Outputs(force=args.force)
    tmp = {opt: outs.add(path, f"--{opt.replace('_', '-')}")  # refused here, before the work
           for opt, path in (("json", args.json), ("rounds_out", args.rounds_out), ("html", args.html), ("pdf", args.pdf))
           if path}
    outputs = [str(p) for p in outs.paths]
    steps = Steps(total=4 + args.diagnose + bool(args.html) + bool(args.pdf), quiet=args.quiet)
    with outs, steps:
        a = pipeline.run(inp, validate=args.validate, control=args.control, diagnose=args.diagnose, base=args.base, seed=args.seed,
                         backend=args.backend, progress=steps.step, **scope_kw)
        if args.json:
            a.write_json(tmp["json"])
        if args.rounds_out:
            a.write_rounds(tmp["rounds_out"])
        if args.html or args.pdf:  # matplotlib loads in ~0.5 s: not for --json alone
            from ..report.assemble import render

            render(a, html=tmp.get("html"), pdf=tmp.get("pdf"), title=args.title, progress=steps.step)
    if not args.quiet:
        print(format_summary(a.summary))
        for o in outputs:
            print(f"wrote {o}")
    return 0


def _fmt(v: float | None, unit: str = "ms") -> str:
    """Seconds as text in ``unit``, or ``unknown``."""
    if v is None:
        return "unknown"
    scale = {"ms": 1e3, "us": 1e6}[unit]
    return f"{v * scale:.3f} {unit}"


def format_summary(s: dict[str, Any]) -> str:
    """The human-readable summary printed by ``hiltime analyze``."""
    c = s["clock"]
    lines = [
        f"rounds            {s['rounds']}  (sample time {s['sample_time_s'] * 1e3:g} ms)",
        "clock drift       " + (f"{c['drift_ppm']:+.3f} ppm, offset {c['offset_s']:+.6f} s" if c["drift_ppm"] is not None else "unknown"),
    ]
    if c.get("steps"):
        lines.append("clock steps       " + ", ".join(f"round {st['round']}: {st['size_s'] * 1e3:+.3f} ms" for st in c["steps"]))
    d, r, q, e = s["delivery_s"], s["roundtrip_s"], s["queue_s"], s["exec_s"]
    for key, label in (("dt_P_s", "plant dt_P       "), ("dt_B_s", "controller dt_B  ")):
        v = s.get(key)
        if v and v.get("median") is not None:
            lines.append(f"{label} median {_fmt(v['median'])}, p99 {_fmt(v['p99'])}, max {_fmt(v['max'])}")
    lines += [
        f"delivery time     median {_fmt(d['median'])}, p99 {_fmt(d['p99'])}, max {_fmt(d['max'])}",
        f"round-trip time   median {_fmt(r['median'])}, p99 {_fmt(r['p99'])}, max {_fmt(r['max'])}",
        f"queue controller  mean {_fmt(q['controller']['mean'])}, max {_fmt(q['controller']['max'])}",
        f"queue plant       mean {_fmt(q['plant']['mean'])}, max {_fmt(q['plant']['max'])}",
        f"execution time    median {_fmt(e['median'], 'us')}, max {_fmt(e['max'], 'us')}",
        "counts            " + ", ".join(f"{k} {'unknown' if v is None else v}" for k, v in s["counts"].items()),
    ]
    v = s.get("validation")
    if v:
        agree = (v.get("replay") or {}).get("agreement", {}).get("T_r")
        ks = ((v.get("distances") or {}).get("T_r") or {}).get("ks")
        lines.append(f"model validation  gap {v['gap']:.3f} (0 = a simulation of the fitted model is indistinguishable "
                     f"from the captures, 1 = nothing alike)")
        if agree is not None:
            lines.append(f"  replay           the measured arrivals replayed through the fitted queues give the measured "
                         f"T_r in {100 * agree:.1f} % of rounds (the queue model, given the real timing)")
        if ks is not None:
            lines.append(f"  simulation       a fresh simulation's T_r distribution is at KS distance {ks:.2f} from the "
                         f"measured one (0 = same, 1 = disjoint; the timing model as a whole)")
    dg = s.get("diagnosis")
    if dg:
        named = ", ".join(dg["effects"]) or "none"
        lines.append(f"diagnosis         from the {dg['base']} model: {named} (gap {dg['gap_initial']:.3f} -> "
                     f"{dg['gap_final']:.3f}{'; an unknown effect remains' if dg['unexplained'] else ''})")
        lines += [f"  {st['effect']}: {st['explanation']}" for st in dg["steps"] if st["explanation"]]
        if dg["where"].get("sentence"):
            lines.append(f"  {dg['where']['sentence']}")
    ctl = s.get("control")
    if ctl:
        r, o = ctl.get("mae_rise_time_s"), ctl.get("mae_overshoot_pct")
        lines.append(f"control           {ctl['pulses']} roll pulses predicted from their latency: mean abs error "
                     f"rise time {'unknown' if r is None else f'{r * 1e3:.2f} ms'}, "
                     f"overshoot {'unknown' if o is None else f'{o:.1f} %'}")
        lines += [f"note: control: {n}" for n in ctl.get("notes", [])]
    for n in s.get("notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(1)
