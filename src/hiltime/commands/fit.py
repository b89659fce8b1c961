"""``hiltime fit DIR``: estimate the latency model's parameters from a capture pair."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..argtypes import seed
from ..outdir import check_output_file
from ..units import format_duration
from ._inputs import add_input_args, default_output, resolve_inputs
from ._scope_options import add_scope_options, analyze_scope_kwargs

HELP = """\
Fit the latency model (thesis ch. 3) to a capture directory (plant.pcap[ng],
controller.pcap[ng], rig.toml, and scope.csv when there is one), or to two captures
given by name (PLANT CONTROLLER --rig RIG.toml [--scope CSV]), and write a model
file that `hiltime simulate RIG.toml --model FILE` runs (default: ./model.json; never
inside the input directory).

Estimated, each with an uncertainty (bootstrap for the delivery distributions,
analytic otherwise): the controller clock's offset, drift, steps and drift changes;
the delivery-time distribution of each direction (a shifted gamma for the body, its
tail as delivery-time spikes; the empirical quantiles are stored too); execution
times (from the scope); the phase between the two processes; wire-loss rates; the
effective receive-buffer capacities and read policies (searched by simulation);
tick jitter, execution overruns and reordering when the captures show them.
Effects are kept only if they lower the gap between simulation and measurement
(the same selection as `hiltime diagnose`).
"""


def register(sub: Any) -> None:
    p = sub.add_parser("fit", help="fit the latency model to a capture pair; write a model file",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_args(p)
    p.add_argument("--out", metavar="FILE", help="model file to write (JSON; default: model.json in the current directory)")
    p.add_argument("--seed", type=seed, default=1, metavar="K", help="seed of the model simulations (default: 1)")
    add_scope_options(p, analyze_names=True)
    p.add_argument("--force", action="store_true", help="overwrite an existing model file")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)


def dist_text(d: Any) -> str:
    """A delivery/execution distribution with units on its durations (``gamma: min=150 us, ...``)."""
    import numpy as np

    from ..model.distribution import _DIMENSIONLESS

    if d.kind == "empirical":
        return f"empirical: {len(d.values)} values, median {format_duration(float(np.median(d.values)))}"
    return d.kind + ": " + ", ".join(f"{k}={v:.4g}" if k in _DIMENSIONLESS else f"{k}={format_duration(v)}"
                                     for k, v in d.params)


def describe(fm: Any) -> str:
    """A short text of a fitted model (every duration with its unit)."""
    c = fm.config
    u = fm.uncertainty
    p = c.core_params()
    lines = [
        f"clock: offset {c.clock.offset_ns / 1e9:.9f} s +- {u.get('offset_ns', float('nan')) / 1e3:.1f} us, "
        f"drift {c.clock.drift_ppm:.3f} +- {u.get('drift_ppm', float('nan')):.3f} ppm, "
        f"{len(c.clock.steps)} step(s), {len(c.clock.drift_changes)} drift change(s)",
        f"controller phase: {c.controller_phase_ns / 1e6:.4f} ms after plant tick 0",
        f"delivery plant->controller: {dist_text(c.delivery_fwd)}; controller->plant: {dist_text(c.delivery_rev)}",
        f"execution: controller {dist_text(c.exec_controller)}; plant {dist_text(c.exec_plant)}",
        f"loss (probability per packet): fwd {c.loss_fwd:.4g}, rev {c.loss_rev:.4g}",
        f"buffers (packets): plant {p.plant_buffer} ({p.plant_policy}), controller {p.controller_buffer} ({p.controller_policy})",
        "effects: " + (", ".join(e["effect"] for e in fm.effects) or "none beyond the thesis base"),
        f"gap of a simulation against the captures (0 = indistinguishable, 1 = nothing alike): {fm.gap:.3f}",
    ]
    if getattr(fm, "unobserved", None):  # the payload layout leaves these to the model's assumptions
        lines.append(f"not in the captures, modelled only: {', '.join(fm.unobserved)}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from .. import pipeline

    inp = resolve_inputs(args)
    out = Path(args.out) if args.out else default_output(inp, "model.json")
    check_output_file(out, args.force)
    fm = pipeline.fit(inp, seed=args.seed, **analyze_scope_kwargs(args))
    fm.save(out)
    if not args.quiet:
        print(describe(fm))
        print(f"wrote {out}")
    return 0
