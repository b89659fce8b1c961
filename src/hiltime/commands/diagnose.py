"""``hiltime diagnose DIR``: find what the model misses, effect by effect, with a ledger."""

from __future__ import annotations

import argparse
from typing import Any

from ..argtypes import seed
from ..outdir import check_output_file
from ._inputs import add_input_args, resolve_inputs
from ._scope_options import add_scope_options, analyze_scope_kwargs

HELP = """\
Start from a base model, compare its simulation with the captures (a capture directory
DIR, or PLANT CONTROLLER --rig RIG.toml [--scope CSV]), and look
for the effects that explain the difference: try every effect of the catalog
(clock-drift, clock-step, drift-change, buffer-depth, delivery-tail, wire-loss,
exec-overrun, tick-jitter, read-policy, reordering, stall: a process on either host
stopped now and then, catching up or skipping the missed ticks), fit its
parameters, keep the one that lowers the gap most, and repeat until none lowers it
by more than the complexity penalty (a stall, which nothing else in the model can
produce, is named on its evidence even when it is too rare to move the gap).
The model is judged against several runs of itself, so a history-dependent state
(a standing reply in a buffer that one run has and another lacks) is not taken for a
missing effect.  Prints the ledger: each step's finding in words with a remedy and
the `hiltime whatif` command that quantifies it, the evidence, parameters, the
proposals rejected with the gap they would have given, and the gap before and
after; an unknown effect that remains is described (rounds, seconds, quantity, size,
shape: step, burst, periodic, slow drift) and drawn with --figure.
The gap is a number in [0, 1]: the mean of bounded
distances (above their noise floor) between measured and simulated distributions,
filtered series, event counts and a replay of the measured times; 0 means
indistinguishable.

Base models: 'thesis' (default: constant drift, light-tailed delivery, declared
buffer sizes, FIFO reads, no loss), 'no-drift' (the same without clock drift), or
a model file (JSON, e.g. from `hiltime fit`).
"""


def register(sub: Any) -> None:
    p = sub.add_parser("diagnose", help="name the effects the latency model misses (ledger)",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_args(p)
    p.add_argument("--base", default="thesis", metavar="MODEL",
                   help="base model: thesis (default), no-drift, or a model file")
    p.add_argument("--json", metavar="FILE", help="write the ledger as JSON")
    p.add_argument("--figure", metavar="PNG", help="write the ledger figure (and where an unknown effect shows)")
    p.add_argument("--seed", type=seed, default=1, metavar="K", help="seed of the model simulations (default: 1)")
    add_scope_options(p, analyze_names=True)
    p.add_argument("--force", action="store_true", help="overwrite an existing JSON file")
    p.add_argument("--quiet", "-q", action="store_true", help="do not print the ledger")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import pipeline

    inp = resolve_inputs(args)
    if args.json:
        check_output_file(args.json, args.force)
    if args.figure:
        check_output_file(args.figure, args.force)
    led = pipeline.diagnose(inp, base=args.base, seed=args.seed, **analyze_scope_kwargs(args))
    if args.json:
        led.write_json(args.json)
    if args.figure:
        import matplotlib.pyplot as plt

        from ..outdir import save_figure
        from ..report.fitfigures import ledger_figure

        fig = ledger_figure(led)
        save_figure(fig, args.figure, dpi=100)
        plt.close(fig)
    if not args.quiet:
        print(led.text())
        for f in (args.json, args.figure):
            if f:
                print(f"wrote {f}")
    return 0
