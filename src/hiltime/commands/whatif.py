"""``hiltime whatif DIR``: predict the latency under another buffer size or sample time,
shorter process stalls, or another policy after a stall."""

from __future__ import annotations

import argparse
from typing import Any

from ..argtypes import int_in, seed
from ..outdir import prepare_output_dir
from ._inputs import add_input_args, resolve_inputs

FILES = ("whatif.json", "whatif.png")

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


def run(args: argparse.Namespace) -> int:
    import json

    from .. import pipeline
    from ..outdir import Outputs

    inp = resolve_inputs(args)
    pipeline.trajectory_of(inp, args.trajectory)  # refused before the work
    changes = pipeline.whatif_changes(
        controller_buffer=args.controller_buffer, plant_buffer=args.plant_buffer,
        plant_sample_time=args.plant_sample_time, controller_sample_time=args.controller_sample_time,
        stall_max=args.stall_max, stall_policy=args.stall_policy, stall_host=args.stall_host)
    out = prepare_output_dir(args.out, FILES, args.force) if args.out else None
    w = pipeline.whatif(inp, changes, model=args.model, rounds=args.rounds, seed=args.seed, trajectory=args.trajectory)
    if out is not None:
        from ..report.fitfigures import whatif_figure  # matplotlib: only for --out

        outs = Outputs(force=True)  # checked above; both files appear together or neither
        tmp = {name: outs.add(out / name, name) for name in FILES}
        with outs:
            tmp["whatif.json"].write_text(json.dumps(w.to_dict(), indent=2) + "\n")
            whatif_figure(w).savefig(tmp["whatif.png"], dpi=100, format="png")
    if not args.quiet:
        print(w.text())
        if out is not None:
            print(f"wrote {out / 'whatif.json'}, {out / 'whatif.png'}")
    return 0
