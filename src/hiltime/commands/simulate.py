"""``hiltime simulate``: a synthetic capture pair with known truth.

Runs the latency model (:func:`hiltime.model.simulate`) for a rig profile and
writes what tcpdump on the plant and on the controller and a logic analyzer on
the controller's GPIO pin would have recorded, plus the truth
(:func:`hiltime.synth.simulate_to_dir`).
"""

from __future__ import annotations

import argparse
import math
import shlex
from typing import Any

from ..argtypes import SEED_MAX
from ..rig import load_rig
from ..simoptions import (
    DEFAULT_DELIVERY,
    DEFAULT_EXEC,
    DEFAULT_PHASE,
    DEFAULT_PLANT_EXEC,
    DEFAULT_SPIKES,
    DEFAULT_START,
    MAX_BUFFER,
    MAX_ROUNDS,
    ModelOptions,
    OptionValue,
    parse_start_ns,
)
from ..units import parse_duration_ns

__all__ = ["model_options", "parse_start_ns", "register", "run"]

DESCRIPTION = """\
Simulate a HIL rig with the latency model and write a synthetic capture pair
with known truth into --out DIR:

  plant.pcap       as tcpdump on the plant host sees it, in the plant clock: every
                   plant send and every controller reply that reaches the host
                   (also those then dropped at the full receive buffer)
  controller.pcap  as tcpdump on the controller sees it, in the controller clock:
                   every plant packet that reaches it and every reply it sends
  scope.csv        Saleae Logic 2 digital export of the controller's GPIO pin
                   (high during each control step), on the controller's
                   oscillator, relative to the analyzer's own zero
  rig.toml         the rig profile used
  truth.json       every parameter: model config, seed, clock, epoch start,
                   scope zero, counts, hiltime version
  truth.parquet    the model's per-round table (int64 ns, model time)
  truth_ticks.parquet  the model's per-controller-tick table

Frames are Ethernet/IPv4 (IPv6 for IPv6 rig addresses)/UDP with valid
checksums and the profile's payload layout, plus unrelated traffic (ARP, NTP,
DNS, mDNS, SSDP) unless --no-background.  A capture timestamp is the epoch
--start plus the model time in the capturing host's clock.

Durations take a unit (ns, us, ms, s; a bare number is seconds).
Distributions (DIST): "const:200us", "200us", "normal:mean=27us,std=1us",
"gamma:min=150us,mean=200us,shape=2" (min is a shift, mean includes it),
"lognormal:median=200us,sigma=0.5[,min=..]", "uniform:low=0,high=1ms",
"empirical:100us,200us,350us".  Give a negative value with '=', e.g.
--offset=-2ms or --drift-ppm=-2e3.
"""


def _nonneg_int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return x


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="write a synthetic capture pair (plant.pcap, controller.pcap, scope.csv) with known truth",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("rig", metavar="RIG.toml", help="rig profile (addresses, ports, buffers, sample time, payload layout)")
    p.add_argument("--out", metavar="DIR", required=True, help="output directory (created if missing)")
    p.add_argument("--rounds", metavar="N", type=_nonneg_int, default=12000, help=f"plant rounds to simulate, 1..{MAX_ROUNDS:,} (default: 12000 = 60 s at 5 ms)")
    p.add_argument("--seed", metavar="K", type=_nonneg_int, default=0, help=f"random seed in 0..{SEED_MAX}; same seed and options give identical files (default: 0)")
    p.add_argument("--model", metavar="FILE", default=None, help="run this model file (JSON, as `hiltime fit` writes it) instead of the model the options below describe; the rig profile still gives addresses, ports and payload layout; the clock, network, execution and buffer options given beside it change the model (--sample-time and --spikes are refused) (default: none)")

    g = p.add_argument_group("controller clock (relative to the plant clock, which is true time)")
    g.add_argument("--drift-ppm", metavar="X", type=_float, default=argparse.SUPPRESS, help="controller oscillator rate error in ppm; > 0 = controller clock runs fast (default: 0)")
    g.add_argument("--offset", metavar="S", default=argparse.SUPPRESS, help="controller clock minus plant clock at plant tick 0, seconds or a duration; write a negative value as --offset=-2ms (default: 0)")
    g.add_argument("--clock-step", metavar="T:SIZE", action="append", default=argparse.SUPPRESS, help="at true time T (s) the controller clock reading jumps by SIZE (duration, may be negative), its rate unchanged; repeatable (default: none)")
    g.add_argument("--drift-change", metavar="T:PPM", action="append", default=argparse.SUPPRESS, help="at true time T (s) the controller oscillator's drift becomes PPM; repeatable (default: none)")
    g.add_argument("--phase", metavar="S", default=argparse.SUPPRESS, help=f"true time of the controller's first tick after the plant's first tick, seconds or a duration (default: {DEFAULT_PHASE})")

    g = p.add_argument_group("network")
    g.add_argument("--delivery", metavar="DIST", default=argparse.SUPPRESS, help=f"delivery-time distribution of each direction (default: {DEFAULT_DELIVERY}: mean 0.1 ms each way, so T_d = t1 + t2 is about 0.2 ms as in thesis §4.2.2)")
    g.add_argument("--delivery-fwd", metavar="DIST", default=argparse.SUPPRESS, help="plant -> controller delivery time (default: --delivery)")
    g.add_argument("--delivery-rev", metavar="DIST", default=argparse.SUPPRESS, help="controller -> plant delivery time (default: --delivery)")
    g.add_argument("--spikes", metavar="RATE:DIST", default=argparse.SUPPRESS, help=f"delivery-time spikes: with probability RATE per packet the delivery takes DIST longer; 'none' disables (default: {DEFAULT_SPIKES}, the rare tail up to ~3 ms of thesis §4.2.2)")
    g.add_argument("--loss", metavar="P", type=_float, default=argparse.SUPPRESS, help="probability a packet is lost on the wire, both directions, in [0, 1) (default: 0)")
    g.add_argument("--loss-fwd", metavar="P", type=_float, default=argparse.SUPPRESS, help="plant -> controller loss probability (default: --loss)")
    g.add_argument("--loss-rev", metavar="P", type=_float, default=argparse.SUPPRESS, help="controller -> plant loss probability (default: --loss)")

    g = p.add_argument_group("hosts (override the rig profile)")
    g.add_argument("--sample-time", metavar="S", default=argparse.SUPPRESS, help="sample time of both hosts, seconds or a duration, > 0 (default: the profile's)")
    g.add_argument("--exec", metavar="DIST", default=argparse.SUPPRESS, help=f"controller execution time, tick to reply send (default: {DEFAULT_EXEC}, thesis §4.2.1)")
    g.add_argument("--plant-exec", metavar="DIST", default=argparse.SUPPRESS, help=f"plant execution time, tick to send (default: {DEFAULT_PLANT_EXEC})")
    g.add_argument("--controller-buffer", metavar="L", type=_nonneg_int, default=argparse.SUPPRESS, help=f"controller receive-buffer capacity in packets, 1..{MAX_BUFFER:,} (default: the profile's)")
    g.add_argument("--plant-buffer", metavar="L", type=_nonneg_int, default=argparse.SUPPRESS, help=f"plant receive-buffer capacity in packets, 1..{MAX_BUFFER:,} (default: the profile's)")

    g = p.add_argument_group("output")
    g.add_argument("--format", choices=("pcap", "pcapng"), default="pcap", help="capture file format (default: pcap)")
    g.add_argument("--precision", choices=("ns", "us"), default="ns", help="capture timestamp resolution: ns or us (truncated) (default: ns)")
    g.add_argument("--start", metavar="TIME", default=DEFAULT_START, help=f"epoch time of the plant's first tick: ISO 8601 (UTC unless an offset is given; up to 9 decimals) or epoch seconds (default: {DEFAULT_START})")
    g.add_argument("--no-background", action="store_true", help="no unrelated traffic (ARP, NTP, DNS, mDNS, SSDP) in the captures")
    g.add_argument("--no-scope", action="store_true", help="do not write scope.csv")
    g.add_argument("--no-lockstep", action="store_true",
                   help="MAVLink profiles: replies carry the board's own clock in time_usec and no lockstep flag "
                        "(HITL), not the triggering HIL_SENSOR's time_usec (PX4 SITL's lockstep, the default)")
    g.add_argument("--force", action="store_true", help="overwrite existing output files")
    g.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)


def _command_line(args: argparse.Namespace) -> str:
    """A command line equivalent to ``args`` (for truth.json), with every option spelled out."""
    parts = ["hiltime", "simulate", shlex.quote(args.rig)]
    for key, value in sorted(vars(args).items()):
        if key in ("rig", "func", "command", "force", "quiet") or value is None or value is False or value == []:
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif isinstance(value, list):
            parts += [f"{flag}={shlex.quote(str(v))}" for v in value]
        else:
            parts.append(f"{flag}={shlex.quote(str(value))}")
    return " ".join(parts)


def model_options(args: argparse.Namespace) -> ModelOptions:
    """The model options given on the command line (the parser leaves the others unset)."""
    return ModelOptions.of(**{k: getattr(args, k) for k in ModelOptions.names() if hasattr(args, k)})


def run(args: argparse.Namespace) -> int:
    from ..simulation import simulate

    rig = load_rig(args.rig)
    o = model_options(args)
    out = simulate(rig, args.rounds, args.seed, out=args.out, model=args.model, force=args.force, format=args.format,
                   precision=args.precision, start=args.start, background=not args.no_background,
                   scope=not args.no_scope, lockstep=not args.no_lockstep, command=_command_line(args), **_given(o))
    if not args.quiet:
        s = out.summary
        c = out.pair.counts

        def ms(ns: int) -> str:
            return "n/a" if ns < 0 else f"{ns / 1e6:.3f} ms"

        ts = parse_duration_ns(o.sample_time) if o.sample_time is not None else rig.sample_time_ns
        print(f"simulated {s['rounds']} rounds ({s['rounds'] * ts / 1e9:g} s) of {rig.name}, seed {args.seed}, drift {s['drift_ppm']:g} ppm")
        print(f"  forward: {s['fwd_lost']} lost on the wire, {s['ctrl_dropped']} dropped at the controller buffer; controller empty reads: {s['ctrl_empty']}")
        print(f"  reverse: {s['rev_lost']} lost on the wire, {s['plant_dropped']} dropped at the plant buffer; plant empty reads: {s['plant_empty']}")
        print(f"  round trip T_r: median {ms(s['T_r_median_ns'])}, p99 {ms(s['T_r_p99_ns'])} over {s['applied']} applied rounds")
        print(f"  wrote {out.out_dir}: plant {c['plant_frames']} frames, controller {c['controller_frames']} frames" + (f", scope {c['scope_rows']} rows" if not args.no_scope else ""))
    return 0


def _given(o: ModelOptions) -> dict[str, OptionValue]:
    return {k: getattr(o, k) for k in ModelOptions.names() if k in o.given}
