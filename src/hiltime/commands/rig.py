"""``hiltime rig run``: run the real-time reference rig and capture both ends."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..argtypes import float_in, int_in, seed
from ..errors import ParameterError
from ..rig import MAX_RT_PRIORITY
from ..units import parse_duration_ns

HELP = """\
Run the plant and the controller as two real-time OS processes exchanging UDP
datagrams laid out as RIG.toml says, capture both ends with tcpdump and write
rig.toml, plant.pcap, controller.pcap, scope.csv, manifest.json (and, with
--mode quadcopter, trajectory.parquet) to --out.

The network is two network namespaces joined by veth (impairment through tc
netem where the kernel has it, else a userspace bridge in a third namespace),
or loopback where namespaces are not allowed (needs root).  The controller's
clock is emulated: it is scheduled every T_s/(1+drift) of system time and its
capture's timestamps are mapped into its own clock (offset, drift, steps).
"""


def _duration(text: str) -> int:
    try:
        ns = parse_duration_ns(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if ns <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return ns


def _signed_duration(text: str) -> int:
    t = text.strip()
    sign = -1 if t.startswith("-") else 1
    return sign * _duration_or_zero(t.lstrip("+-"))


def _duration_or_zero(text: str) -> int:
    try:
        return parse_duration_ns(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(subparsers: Any) -> None:
    rig = subparsers.add_parser("rig", help="the real-time reference rig", description="The real-time reference rig.")
    sub = rig.add_subparsers(dest="rig_command", metavar="SUBCOMMAND")
    p = sub.add_parser("run", help="run the rig and capture both ends",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rig", metavar="RIG.toml", help="rig profile")
    p.add_argument("--duration", type=_duration, default=60 * 10**9, metavar="T",
                   help="length of the run (seconds, or with a unit: 5s, 500ms; default 60)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory, e.g. captures/NAME")
    p.add_argument("--mode", choices=("echo", "quadcopter", "mavlink"), default="echo",
                   help="echo: the controller sends back what it popped (thesis Fig. 3.3); "
                        "quadcopter: the real control loop; mavlink: PX4's simulator interface "
                        "(HIL_SENSOR / HIL_ACTUATOR_CONTROLS, a protocol = \"mavlink\" profile such as "
                        "rigs/px4-hil.toml) (default echo)")
    p.add_argument("--transport", choices=("udp", "tcp"), default="udp",
                   help="--mode mavlink: UDP datagrams, or one TCP connection (the plant listens on its port, the "
                        "controller connects from its own, as PX4 SITL connects to port 4560) (default udp)")
    p.add_argument("--lockstep", action="store_true",
                   help="--mode mavlink: the controller's replies carry the triggering HIL_SENSOR's time_usec and "
                        "the lockstep flag (PX4 SITL); without it they carry its board clock (HITL)")
    p.add_argument("--network", choices=("auto", "netns", "loopback"), default="auto",
                   help="auto: namespaces if allowed, else loopback (default auto)")
    p.add_argument("--impair", default="", metavar="SPEC",
                   help="per-direction impairment, e.g. delay=1ms,jitter=0.3ms,loss=0.1%%,spikes=0.5%%@3ms,seed=1")
    p.add_argument("--impair-engine", choices=("auto", "netem", "bridge"), default="auto",
                   help="auto: netem if the kernel has it, else the userspace bridge (default auto)")
    p.add_argument("--drift-ppm", type=float_in(-1e5, 1e5), default=0.0, metavar="X",
                   help="controller clock rate error in ppm (positive: it runs fast; default 0)")
    p.add_argument("--clock-offset", type=_signed_duration, default=0, metavar="T",
                   help="controller clock minus plant clock at its first tick (e.g. 2.5ms; negative "
                        "values as --clock-offset=-1ms; default 0)")
    p.add_argument("--clock-step", action="append", default=[], metavar="AT:STEP",
                   help="a step of the controller's capture clock, e.g. 2s:+1ms (repeatable)")
    p.add_argument("--phase", type=_duration_or_zero, default=None, metavar="T",
                   help="controller's first tick after the plant's (default half a sample time)")
    p.add_argument("--spin", type=_duration_or_zero, default=200_000, metavar="T",
                   help="busy-wait before each deadline (default 200us; 0 = sleep only)")
    p.add_argument("--rt-priority", type=int_in(0, MAX_RT_PRIORITY), default=50, metavar="N",
                   help=f"SCHED_FIFO priority to ask for, 0..{MAX_RT_PRIORITY}, 0 for none; 99 is left to the "
                        "kernel's own threads (default 50)")
    p.add_argument("--socket-buffer", type=int_in(1, 2**30), default=16384, metavar="BYTES",
                   help="SO_RCVBUF of each endpoint's socket, in front of the app FIFO (default 16384)")
    p.add_argument("--seed", type=seed, default=0, metavar="N",
                   help="seed of the quadcopter plant's IMU noise (default 0)")
    p.add_argument("--stall", action="append", default=[], metavar="HOST:PROB:LENGTH",
                   help="stop HOST (plant or controller) for LENGTH at a tick with probability PROB, "
                        "e.g. plant:0.2%%:20ms (repeatable, once per host); it then catches up on the "
                        "ticks it missed; every stall's time and length go into the manifest")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=run)
    rig.set_defaults(func=lambda args: (rig.print_help(), 2)[1])


def _command_line(args: argparse.Namespace) -> tuple[str, ...]:
    """The command as typed, or (when called through ``main([...])``) rebuilt from the options."""
    if sys.argv[1:3] == ["rig", "run"]:
        return ("hiltime", *sys.argv[1:])
    skip = {"func", "rig", "command", "rig_command"}
    opts = [f"--{k.replace('_', '-')}={v}" for k, v in sorted(vars(args).items()) if k not in skip]
    return ("hiltime", "rig", "run", args.rig, *opts)


def run(args: argparse.Namespace) -> int:
    from ..rigrun import RigRunConfig, parse_clock_step, parse_impairment, run_rig
    from ..rigrun.stall import parse_stall

    if args.socket_buffer < 1:
        raise ParameterError(f"--socket-buffer {args.socket_buffer}: must be >= 1")
    cfg = RigRunConfig(
        rig_path=args.rig,
        out=args.out,
        duration_ns=args.duration,
        mode=args.mode,
        lockstep=args.lockstep,
        transport=args.transport,
        network=args.network,
        impairment=parse_impairment(args.impair),
        impair_engine=args.impair_engine,
        drift_ppm=args.drift_ppm,
        clock_offset_ns=args.clock_offset,
        clock_steps=tuple(parse_clock_step(s) for s in args.clock_step),
        phase_ns=args.phase,
        spin_ns=args.spin,
        rt_priority=args.rt_priority,
        socket_buffer=args.socket_buffer,
        seed=args.seed,
        stalls=tuple(parse_stall(s) for s in args.stall),
        force=args.force,
        command_line=_command_line(args),
    )
    run_rig(cfg)
    return 0
