"""``hiltime whatif DIR``: predict the latency under another buffer size or sample time,
shorter process stalls, or another policy after a stall."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..argtypes import int_in, seed
from ..errors import InputFileError, ParameterError
from ..outdir import prepare_output_dir
from ..units import parse_duration_ns
from ..warnlog import collect_warnings
from ._inputs import add_input_args, measure, resolve_inputs

HELP = """\
With the model fitted to the captures (a capture directory DIR, or PLANT CONTROLLER
--rig RIG.toml [--scope CSV]; or --model FILE), predict how the
latency would change under the two remedies of thesis ch. 5: another receive-buffer
size, or another sample time; or, when the model has process stalls (diagnose names
them `stall`), with stalls no longer than --stall-max or with the other policy after a
stall (--stall-policy catch-up: the missed ticks run back to back; skip: they are
dropped).  Prints, for T_r (median, p99), the mean queuing delays D_q1 / D_q2, buffer
drops and empty reads: the measured value, the fitted model's and the predicted one
(model and prediction simulated with the same seed), and warns when the fitted model
leaves a gap above 0.02 against the captures; with --out writes whatif.json and
whatif.png.  When DIR holds a
quadcopter run (trajectory.parquet, or --trajectory FILE), also the roll pulses' rise time and overshoot at
the current and the predicted median latency, read off the SIL curve (thesis Fig. 4.2).
Durations take a unit (ns, us, ms, s); a bare number is seconds.
"""


def register(sub: Any) -> None:
    p = sub.add_parser("whatif", help="predict latency under another buffer size or sample time",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_args(p)
    p.add_argument("--trajectory", metavar="FILE",
                   help="the quadcopter run's trajectory.parquet (default: DIR/trajectory.parquet if present)")
    p.add_argument("--model", metavar="FILE", help="use this model file instead of fitting one")
    p.add_argument("--controller-buffer", type=int_in(1, 1_000_000), metavar="L", help="controller receive-buffer capacity")
    p.add_argument("--plant-buffer", type=int_in(1, 1_000_000), metavar="L", help="plant receive-buffer capacity")
    p.add_argument("--plant-sample-time", metavar="S", help="plant sample time (e.g. 0.0049 or 4.9ms)")
    p.add_argument("--controller-sample-time", metavar="S", help="controller sample time")
    p.add_argument("--stall-max", metavar="S", help="every process stall lasts at most S (e.g. 2ms; 0: no stalls)")
    p.add_argument("--stall-policy", choices=("catch-up", "skip"),
                   help="after a stall run the missed ticks back to back (catch-up) or drop them (skip)")
    p.add_argument("--stall-host", choices=("plant", "controller", "both"),
                   help="whose stalls --stall-max / --stall-policy change (default: both)")
    p.add_argument("--rounds", type=int_in(10, 10_000_000), metavar="N", help="rounds to simulate (default: as many as DIR has)")
    p.add_argument("--seed", type=seed, default=1, metavar="K", help="seed (default: 1)")
    p.add_argument("--out", metavar="OUTDIR", help="write whatif.json and whatif.png here")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)


def _dur(text: str | None, option: str) -> int | None:
    if text is None:
        return None
    try:
        v = parse_duration_ns(text)
    except ValueError as exc:
        raise ParameterError(f"{option}: {exc}") from None
    if v <= 0:
        raise ParameterError(f"{option}: sample time must be > 0, got {text!r}")
    return v


def run(args: argparse.Namespace) -> int:
    from ..fitting import fit_model, load_model
    from ..fitting.whatif import predict_control_change, whatif

    inp = resolve_inputs(args)
    traj = Path(args.trajectory) if args.trajectory else (
        inp.directory / "trajectory.parquet" if inp.directory is not None else None)
    if args.trajectory and not Path(args.trajectory).is_file():
        raise InputFileError(f"{args.trajectory}: no such file (--trajectory)")
    stall_max = None
    if args.stall_max is not None:
        try:
            stall_max = parse_duration_ns(args.stall_max)
        except ValueError:
            raise ParameterError(f"--stall-max: not a duration: {args.stall_max!r}") from None
        if stall_max < 0:
            raise ParameterError(f"--stall-max: must be >= 0, got {args.stall_max!r}")
    changes = {
        "controller_buffer": args.controller_buffer,
        "plant_buffer": args.plant_buffer,
        "plant_period_ns": _dur(args.plant_sample_time, "--plant-sample-time"),
        "controller_period_ns": _dur(args.controller_sample_time, "--controller-sample-time"),
        "stall_max_ns": stall_max,
        "stall_policy": args.stall_policy,
    }
    if all(v is None for v in changes.values()):
        raise ParameterError("nothing to change: give --controller-buffer, --plant-buffer, --plant-sample-time, "
                             "--controller-sample-time, --stall-max or --stall-policy")
    if args.stall_host is not None:
        if stall_max is None and args.stall_policy is None:
            raise ParameterError("--stall-host: give --stall-max or --stall-policy too")
        changes["stall_host"] = args.stall_host
    for option, v in (("--controller-buffer", args.controller_buffer), ("--plant-buffer", args.plant_buffer)):
        if v is not None and v < 1:  # refuse before fitting
            raise ParameterError(f"{option}: buffer capacity must be >= 1, got {v}")
    if args.rounds is not None and args.rounds < 10:
        raise ParameterError(f"--rounds: need at least 10, got {args.rounds}")
    out = prepare_output_dir(args.out, ("whatif.json", "whatif.png"), args.force) if args.out else None
    caught: list[str] = []
    with collect_warnings(caught):  # every doubt of the analysis, the fit and the prediction: into whatif.json
        m = measure(inp, "what-if")
        if args.model:
            from ..fitting import evaluate

            cfg = load_model(args.model)
            gap = evaluate(cfg, m, args.seed + 1000).value
        else:
            fm = fit_model(m, seed=args.seed)
            cfg, gap = fm.config, fm.gap
        n = args.rounds or m.n_rounds
        w = whatif(cfg, n, args.seed, measured=m.obs if n == m.n_rounds else None, model_gap=gap, **changes)
        if traj is not None and traj.exists():
            w.control = predict_control_change(w, traj, cfg.plant_period_ns, changes["plant_period_ns"])
    w.warnings = caught
    if out is not None:
        w.write(out)
    if not args.quiet:
        print(w.text())
        if out is not None:
            print(f"wrote {out / 'whatif.json'}, {out / 'whatif.png'}")
    return 0
