"""``hiltime simulate``: a synthetic capture pair with known truth.

Runs the latency model (:func:`hiltime.model.simulate`) for a rig profile and
writes what tcpdump on the plant and on the controller and a logic analyzer on
the controller's GPIO pin would have recorded, plus the truth
(:func:`hiltime.synth.simulate_to_dir`).
"""

from __future__ import annotations

import argparse
import math
import re
import shlex
from datetime import UTC, datetime
from decimal import Decimal, InvalidOperation
from typing import Any

from ..argtypes import SEED_MAX
from ..errors import ParameterError
from ..rig import RigProfile, load_rig
from ..units import NS_PER_S, parse_duration_ns

# per direction; both together give the thesis's delivery time T_d of about 0.2 ms (§4.2.2)
DEFAULT_DELIVERY = "gamma:min=75us,mean=100us,shape=2"
DEFAULT_SPIKES = "0.002:uniform:low=300us,high=2.8ms"
DEFAULT_EXEC = "normal:mean=27us,std=1us"
DEFAULT_PLANT_EXEC = "normal:mean=50us,std=5us"
DEFAULT_START = "2025-06-02T10:00:00Z"
DEFAULT_PHASE = 0.0025
#: Most rounds one simulation may ask for: about 2.5 KB of memory each (10^7: ~14 h at 5 ms, ~25 GB).
MAX_ROUNDS = 10_000_000
#: Largest receive-buffer capacity (packets) an option may give.
MAX_BUFFER = 1_000_000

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


#: The first second a pcap/pcapng timestamp of 32-bit seconds cannot hold (year 2106).
START_MAX_S = 2**32


def parse_start_ns(text: str) -> int:
    """``--start``: ISO 8601 (fraction up to 9 digits) or epoch seconds -> epoch ns, exactly.

    Examples
    --------
    >>> parse_start_ns("2025-06-02T10:00:00Z"), parse_start_ns("1.5")
    (1748858400000000000, 1500000000)
    >>> parse_start_ns("1970-01-01T00:00:01.000000001+00:00")
    1000000001
    """
    t = text.strip()
    try:
        sec = Decimal(t)
    except InvalidOperation:
        pass
    else:
        if not sec.is_finite() or not 0 <= sec < START_MAX_S:
            raise ParameterError(f"--start: must be a time within 1970..2106 (a pcap's 32-bit seconds), got {text!r}")
        return int(sec * NS_PER_S)
    m = re.fullmatch(r"([^.]*?)(?:\.(\d{1,9}))?(Z|[+-]\d\d:?\d\d)?", t)
    if not m:
        raise ParameterError(f"--start: not an ISO time or epoch seconds: {text!r}")
    base, frac, tz = m.group(1), m.group(2) or "", m.group(3) or "+00:00"
    try:
        dt = datetime.fromisoformat(base + ("+00:00" if tz == "Z" else tz))
    except ValueError:
        raise ParameterError(f"--start: not an ISO time or epoch seconds: {text!r}") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    whole = int((dt - datetime(1970, 1, 1, tzinfo=UTC)).total_seconds())
    ns = whole * NS_PER_S + int(frac.ljust(9, "0")) if frac else whole * NS_PER_S
    if not 0 <= ns < START_MAX_S * NS_PER_S:
        raise ParameterError(f"--start: must be a time within 1970..2106 (a pcap's 32-bit seconds), got {text!r}")
    return ns


def _duration(text: str, option: str) -> int:
    try:
        return parse_duration_ns(text)
    except ValueError as exc:
        raise ParameterError(f"{option}: {exc}") from None


def _pairs(items: list[str], option: str, second: str) -> list[tuple[int, Any]]:
    out: list[tuple[int, Any]] = []
    for item in items:
        t, sep, v = item.partition(":")
        if not sep:
            raise ParameterError(f"{option}: expected T:{second}, got {item!r}")
        t_ns = _duration(t, option)
        if t_ns < 0:
            raise ParameterError(f"{option}: time must be >= 0, got {item!r}")
        if second == "PPM":
            try:
                out.append((t_ns, float(v)))
            except ValueError:
                raise ParameterError(f"{option}: not a ppm value: {v!r}") from None
        else:
            out.append((t_ns, _duration(v, option)))
    return out


#: The model options' defaults (the parser leaves them unset, so that what was given is known).
MODEL_DEFAULTS: dict[str, Any] = {
    "drift_ppm": 0.0, "offset": "0", "clock_step": [], "drift_change": [], "phase": str(DEFAULT_PHASE),
    "delivery": DEFAULT_DELIVERY, "delivery_fwd": None, "delivery_rev": None, "spikes": DEFAULT_SPIKES,
    "loss": 0.0, "loss_fwd": None, "loss_rev": None, "sample_time": None, "exec": DEFAULT_EXEC,
    "plant_exec": DEFAULT_PLANT_EXEC, "controller_buffer": None, "plant_buffer": None,
}


def given_options(args: argparse.Namespace) -> list[str]:
    """The model options given on the command line; the others are set to their defaults."""
    given = [k for k in MODEL_DEFAULTS if hasattr(args, k)]
    for k, v in MODEL_DEFAULTS.items():
        if not hasattr(args, k):
            setattr(args, k, list(v) if isinstance(v, list) else v)
    return given


def apply_to_model(cfg: Any, args: argparse.Namespace, given: list[str], model: str) -> Any:
    """``--model FILE`` with model options: apply each given option to the model, or refuse it."""
    import dataclasses

    from ..model import Distribution

    refused = [k for k in given if k in ("sample_time", "spikes")]
    if refused:
        opt = "--" + refused[0].replace("_", "-")
        raise ParameterError(f"{opt}: cannot be applied to the model file {model} (its sample times and effects are the "
                             f"fitted ones): edit the model file, or drop --model")

    def dist(text: str, option: str) -> Distribution:
        try:
            return Distribution.parse(text)
        except ParameterError as exc:
            raise ParameterError(f"{option}: {exc}") from None

    clock: dict[str, Any] = {}
    if "drift_ppm" in given:
        clock["drift_ppm"] = args.drift_ppm
        if "drift_change" not in given and cfg.clock.drift_changes:
            raise ParameterError(f"--drift-ppm: the model file {model} has drift changes; give them with --drift-change "
                                 f"too, or edit the model file")
    if "offset" in given:
        clock["offset_ns"] = _duration(args.offset, "--offset")
    if "clock_step" in given:
        clock["steps"] = tuple(_pairs(args.clock_step, "--clock-step", "SIZE"))
    if "drift_change" in given:
        clock["drift_changes"] = tuple(_pairs(args.drift_change, "--drift-change", "PPM"))
    change: dict[str, Any] = {}
    if clock:
        change["clock"] = dataclasses.replace(cfg.clock, **clock)
    if "phase" in given:
        change["controller_phase_ns"] = _duration(args.phase, "--phase")
    if "delivery" in given:
        change["delivery_fwd"] = change["delivery_rev"] = dist(args.delivery, "--delivery")
    for k in ("delivery_fwd", "delivery_rev"):
        if k in given:
            change[k] = dist(getattr(args, k), "--" + k.replace("_", "-"))
    if "loss" in given:
        change["loss_fwd"] = change["loss_rev"] = args.loss
    for k in ("loss_fwd", "loss_rev"):
        if k in given:
            change[k] = getattr(args, k)
    if "exec" in given:
        change["exec_controller"] = dist(args.exec, "--exec")
    if "plant_exec" in given:
        change["exec_plant"] = dist(args.plant_exec, "--plant-exec")
    for k in ("plant_buffer", "controller_buffer"):
        if k in given:
            if not 1 <= getattr(args, k) <= MAX_BUFFER:
                raise ParameterError(f"--{k.replace('_', '-')}: buffer capacity must be within 1..{MAX_BUFFER:,}, "
                                     f"got {getattr(args, k)}")
            change[k] = getattr(args, k)
    return dataclasses.replace(cfg, **change) if change else cfg


def build_config(args: argparse.Namespace, rig: RigProfile) -> tuple[RigProfile, Any]:
    """The :class:`~hiltime.model.ModelConfig` the options describe (raises ParameterError)."""
    import dataclasses

    given_options(args)

    from ..model import ClockModel, Distribution
    from ..model.config import ModelConfig
    from ..model.effects import DeliveryTail

    def dist(text: str, option: str) -> Distribution:
        try:
            return Distribution.parse(text)
        except ParameterError as exc:
            raise ParameterError(f"{option}: {exc}") from None

    if args.sample_time is not None:
        ts = _duration(args.sample_time, "--sample-time")
        if ts <= 0:
            raise ParameterError(f"--sample-time: sample time must be > 0, got {args.sample_time!r}")
        rig = dataclasses.replace(
            rig,
            sample_time_ns=ts,
            plant=dataclasses.replace(rig.plant, sample_time_ns=ts),
            controller=dataclasses.replace(rig.controller, sample_time_ns=ts),
        )
    for option, value in (("--plant-buffer", args.plant_buffer), ("--controller-buffer", args.controller_buffer)):
        if value is not None and not 1 <= value <= MAX_BUFFER:
            raise ParameterError(f"{option}: buffer capacity must be within 1..{MAX_BUFFER:,}, got {value}")
    if args.plant_buffer is not None or args.controller_buffer is not None:
        rig = dataclasses.replace(
            rig,
            plant=dataclasses.replace(rig.plant, receive_buffer=args.plant_buffer or rig.plant.receive_buffer),
            controller=dataclasses.replace(rig.controller, receive_buffer=args.controller_buffer or rig.controller.receive_buffer),
        )
    clock = ClockModel(
        offset_ns=_duration(args.offset, "--offset"),
        drift_ppm=args.drift_ppm,
        steps=tuple(_pairs(args.clock_step, "--clock-step", "SIZE")),
        drift_changes=tuple(_pairs(args.drift_change, "--drift-change", "PPM")),
    )
    effects: list[Any] = []
    if args.spikes.strip().lower() not in ("none", "off", "0"):
        rate, sep, size = args.spikes.partition(":")
        try:
            prob = float(rate)
        except ValueError:
            raise ParameterError(f"--spikes: expected RATE:DIST, got {args.spikes!r}") from None
        if not sep or not 0.0 <= prob < 1.0:
            raise ParameterError(f"--spikes: expected RATE:DIST with RATE in [0, 1), got {args.spikes!r}")
        effects.append(DeliveryTail(prob=prob, extra=dist(size, "--spikes")))
    loss_fwd = args.loss if args.loss_fwd is None else args.loss_fwd
    loss_rev = args.loss if args.loss_rev is None else args.loss_rev
    cfg = ModelConfig.from_rig(
        rig,
        clock=clock,
        controller_phase_ns=_duration(args.phase, "--phase"),
        delivery_fwd=dist(args.delivery_fwd or args.delivery, "--delivery-fwd" if args.delivery_fwd else "--delivery"),
        delivery_rev=dist(args.delivery_rev or args.delivery, "--delivery-rev" if args.delivery_rev else "--delivery"),
        loss_fwd=loss_fwd,
        loss_rev=loss_rev,
        exec_plant=dist(args.plant_exec, "--plant-exec"),
        exec_controller=dist(args.exec, "--exec"),
        effects=tuple(effects),
    )
    return rig, cfg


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


def run(args: argparse.Namespace) -> int:
    from ..synth import SynthOptions, simulate_to_dir

    rig = load_rig(args.rig)
    if rig.protocol == "villas":
        rig.require_raw("hiltime simulate (MAVLink or raw; VILLAS pairs are not simulated)")
    if not 1 <= args.rounds <= MAX_ROUNDS:
        raise ParameterError(f"--rounds: must be within 1..{MAX_ROUNDS:,}, got {args.rounds}")
    if not 0 <= args.seed <= SEED_MAX:
        raise ParameterError(f"--seed: must be within 0..{SEED_MAX}, got {args.seed}")
    given = given_options(args)
    rig, cfg = build_config(args, rig)
    if getattr(args, "model", None):
        from ..fitting.fit import load_model

        # the options given beside the model change it (or are refused): never silently ignored
        cfg = apply_to_model(load_model(args.model), args, given, args.model)
    options = SynthOptions(
        start_ns=parse_start_ns(args.start),
        background=not args.no_background,
        scope=not args.no_scope,
        precision=args.precision,
        fmt=args.format,
        lockstep=not args.no_lockstep,
    )
    out = simulate_to_dir(rig, cfg, args.rounds, args.seed, args.out, options, force=args.force, command=_command_line(args))
    if not args.quiet:
        s = out.summary
        c = out.pair.counts

        def ms(ns: int) -> str:
            return "n/a" if ns < 0 else f"{ns / 1e6:.3f} ms"

        print(f"simulated {s['rounds']} rounds ({s['rounds'] * rig.sample_time_ns / 1e9:g} s) of {rig.name}, seed {args.seed}, drift {s['drift_ppm']:g} ppm")
        print(f"  forward: {s['fwd_lost']} lost on the wire, {s['ctrl_dropped']} dropped at the controller buffer; controller empty reads: {s['ctrl_empty']}")
        print(f"  reverse: {s['rev_lost']} lost on the wire, {s['plant_dropped']} dropped at the plant buffer; plant empty reads: {s['plant_empty']}")
        print(f"  round trip T_r: median {ms(s['T_r_median_ns'])}, p99 {ms(s['T_r_p99_ns'])} over {s['applied']} applied rounds")
        print(f"  wrote {out.out_dir}: plant {c['plant_frames']} frames, controller {c['controller_frames']} frames" + (f", scope {c['scope_rows']} rows" if options.scope else ""))
    return 0
