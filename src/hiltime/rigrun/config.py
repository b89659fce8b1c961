"""What one ``hiltime rig run`` runs: :class:`RigRunConfig` and its validation against the profile."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ParameterError, RigProfileError
from ..rig import MAX_RT_PRIORITY, MAX_RUN_TICKS, TRANSPORTS, RigProfile
from ..units import MAX_DURATION_NS
from .behave import check_quad_layouts
from .impair import Impairment
from .stall import StallSpec

MODES = ("echo", "quadcopter", "mavlink")
NETWORKS = ("auto", "netns", "loopback")
ENGINES = ("auto", "netem", "bridge")


@dataclass(frozen=True)
class RigRunConfig:
    """What to run.  Times are int64 nanoseconds.

    Attributes
    ----------
    rig_path : the rig profile (TOML).
    out : output directory (``captures/NAME``).
    duration_ns : length of the plant's run.
    mode : ``"echo"`` (thesis Fig. 3.3), ``"quadcopter"`` or ``"mavlink"`` (:mod:`hiltime.rigrun.mavbehave`).
    lockstep : ``mavlink`` mode: replies carry the HIL_SENSOR's time_usec (PX4 SITL), else the board clock.
    transport : ``"udp"``, or ``"tcp"`` (``mavlink`` mode: the plant listens, the controller connects).
    network : ``"auto"`` (namespaces if allowed, else loopback), ``"netns"`` or ``"loopback"``.
    impairment : per-direction delay / jitter / loss / spikes (namespaces only).
    impair_engine : ``"auto"`` (netem if the kernel has it and it can express
        the impairment, else the userspace bridge), ``"netem"`` or ``"bridge"``.
    drift_ppm, clock_offset_ns, clock_steps : the controller's emulated clock.
    phase_ns : controller's first deadline after the plant's (default T_s / 2).
    spin_ns : busy-wait before each deadline.
    rt_priority : SCHED_FIFO priority to ask for (0: none).
    socket_buffer : SO_RCVBUF requested for each endpoint's socket (bytes).
    seed : seed of the quadcopter plant's IMU noise and of the stall ticks.
    stalls : process stalls to inject (at most one spec per host), see :mod:`hiltime.rigrun.stall`.
    force : overwrite existing output files.
    command_line : recorded in the manifest.
    """

    rig_path: str | Path
    out: str | Path
    duration_ns: int
    mode: str = "echo"
    lockstep: bool = False
    transport: str = "udp"
    network: str = "auto"
    impairment: Impairment = field(default_factory=Impairment)
    impair_engine: str = "auto"
    drift_ppm: float = 0.0
    clock_offset_ns: int = 0
    clock_steps: tuple[tuple[int, int], ...] = ()
    phase_ns: int | None = None
    spin_ns: int = 200_000
    rt_priority: int = 50
    socket_buffer: int = 16384
    seed: int = 0
    stalls: tuple[StallSpec, ...] = ()
    force: bool = False
    command_line: tuple[str, ...] = ()



def check_mavlink_profile(rig: RigProfile) -> None:
    """``--mode mavlink`` speaks HIL_SENSOR / HIL_ACTUATOR_CONTROLS keyed by time_usec in us."""
    want = {"plant_to_controller": "HIL_SENSOR", "controller_to_plant": "HIL_ACTUATOR_CONTROLS"}
    if rig.messages is None or rig.messages.protocol != "mavlink":
        raise RigProfileError(f"{rig.source}: payload.protocol: --mode mavlink needs protocol = \"mavlink\" "
                              f"(e.g. rigs/px4-hil.toml), this profile's is {rig.protocol!r}")
    for direction, message in want.items():
        spec = getattr(rig.messages, direction)
        if spec.message != message or (spec.round.field, spec.round.unit) != ("time_usec", "us"):
            raise RigProfileError(f"{rig.source}: payload.{direction}: --mode mavlink sends {message} keyed by "
                                  f"time_usec in us, the profile names {spec.message} {spec.round.field} in {spec.round.unit}")
    if rig.sample_time_ns % 1000:
        raise RigProfileError(f"{rig.source}: sample_time: --mode mavlink needs a whole number of microseconds "
                              f"(time_usec), got {rig.sample_time_ns} ns")


def validate_config(cfg: RigRunConfig, rig: RigProfile) -> None:
    if cfg.mode not in MODES:
        raise ParameterError(f"--mode {cfg.mode}: must be one of {', '.join(MODES)}")
    if cfg.mode == "mavlink":
        check_mavlink_profile(rig)
    else:
        rig.require_raw(f"--mode {cfg.mode}")
    if cfg.transport not in TRANSPORTS:
        raise ParameterError(f"--transport {cfg.transport}: must be one of {', '.join(TRANSPORTS)}")
    if cfg.transport == "tcp" and cfg.mode != "mavlink":
        raise ParameterError(f"--transport tcp: only with --mode mavlink (not --mode {cfg.mode})")
    if cfg.transport == "tcp" and not cfg.impairment.is_none:
        raise ParameterError("--transport tcp: no --impair (the impairment stages forward UDP only)")
    if cfg.lockstep and cfg.mode != "mavlink":
        raise ParameterError(f"--lockstep: only with --mode mavlink (not --mode {cfg.mode})")
    if cfg.network not in NETWORKS:
        raise ParameterError(f"--network {cfg.network}: must be one of {', '.join(NETWORKS)}")
    if cfg.impair_engine not in ENGINES:
        raise ParameterError(f"--impair-engine {cfg.impair_engine}: must be one of {', '.join(ENGINES)}")
    ts = rig.sample_time_ns
    if cfg.duration_ns < 2 * ts:
        raise ParameterError(f"--duration: must be at least two sample times ({2 * ts} ns)")
    if cfg.duration_ns // ts > MAX_RUN_TICKS:
        raise ParameterError(f"--duration {cfg.duration_ns / 1e9:g} s: at most {MAX_RUN_TICKS:,} sample times "
                             f"({MAX_RUN_TICKS * ts / 3.6e12:g} h at {ts / 1e6:g} ms)")
    if not -1e5 < cfg.drift_ppm < 1e5:  # also refuses NaN
        raise ParameterError(f"--drift-ppm {cfg.drift_ppm}: must be within +-100000")
    if not 0 <= cfg.rt_priority <= MAX_RT_PRIORITY:
        raise ParameterError(f"--rt-priority {cfg.rt_priority}: must be within 0..{MAX_RT_PRIORITY} (0: no SCHED_FIFO)")
    # a busy-wait as long as the period never sleeps: at SCHED_FIFO that takes a core from everything else
    spin_max = ts // 2 if cfg.rt_priority > 0 else ts - 1
    if not 0 <= cfg.spin_ns <= spin_max:
        raise ParameterError(
            f"--spin {cfg.spin_ns / 1e6:g} ms: must be within 0..{spin_max / 1e6:g} ms ("
            + ("half the sample time with --rt-priority > 0: a SCHED_FIFO busy-wait over the whole run starves the machine)"
               if cfg.rt_priority > 0 else "below the sample time)"))
    if not 1 <= cfg.socket_buffer <= 2**30:
        raise ParameterError(f"--socket-buffer {cfg.socket_buffer}: must be within 1..{2**30}")
    if not 0 <= cfg.seed <= 2**32 - 1:
        raise ParameterError(f"--seed {cfg.seed}: must be within 0..{2**32 - 1}")
    if abs(cfg.clock_offset_ns) > MAX_DURATION_NS or (cfg.phase_ns is not None and not 0 <= cfg.phase_ns < cfg.duration_ns):
        raise ParameterError("--clock-offset / --phase: out of range (offset within +-1e9 s, phase within the run)")
    if rig.plant.sample_time_ns != rig.controller.sample_time_ns:
        raise ParameterError(f"{rig.source}: the rig runner needs one sample time for both hosts")
    if cfg.mode == "quadcopter":
        check_quad_layouts(rig.plant_to_controller, rig.controller_to_plant, rig.source)
    hosts = [s.host for s in cfg.stalls]
    for host in set(hosts):
        if hosts.count(host) > 1:
            raise ParameterError(f"--stall: give at most one stall spec per host ({host} has {hosts.count(host)})")
    for spec in cfg.stalls:
        if spec.length_ns >= cfg.duration_ns:
            raise ParameterError(f"--stall {spec.host}: LENGTH {spec.length_ns} ns must be shorter than the run")
