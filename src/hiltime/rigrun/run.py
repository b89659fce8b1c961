"""Run the real-time reference rig: network, captures, endpoints, emulated clock, outputs.

:func:`run_rig` is what ``hiltime rig run`` calls.  Order of events: set up the
network (namespaces, optional impairment), start tcpdump on each endpoint's
interface and wait until it listens, start the bridge and the two endpoint
processes (each prints ``ready`` once its socket is bound), give both a common
absolute start time, wait for the run, then stop the bridge and the captures
(SIGINT) once the last frames have landed.  Afterwards the controller's capture
is moved into its emulated clock domain and ``scope.csv`` / ``manifest.json``
are written.  Every process started is stopped and every namespace deleted on
success, on failure and on SIGINT/SIGTERM.

Examples
--------
>>> cfg = RigRunConfig(rig_path="rigs/loopback.toml", out="captures/demo", duration_ns=5 * 10**9)  # doctest: +SKIP
>>> result = run_rig(cfg)                                                                    # doctest: +SKIP
>>> result.to_pandas()[["lateness_p99_ns", "overruns"]]                                      # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import pandas as pd

from .. import __version__
from ..errors import HiltimeError, ParameterError, RigError
from ..outdir import Outputs, prepare_output_dir, remove_stale_temps
from ..rig import MAX_RT_PRIORITY, MAX_RUN_TICKS, Host, RigProfile, load_rig
from ..units import MAX_DURATION_NS
from .behave import check_quad_layouts
from .clockemu import EmulatedClock
from .impair import Impairment
from .netns import (
    Network,
    namespace_addresses,
    netem_available,
    netns_refusal,
    remove_stale_namespaces,
    setup_netns,
)
from .pcaptime import pcap_timestamps, rewrite_pcap_file
from .rt import parent_death_signal
from .scope import write_scope_csv
from .stall import POLICY as STALL_POLICY
from .stall import StallSpec, stall_ticks
from .tcpdump import Capture, require_tcpdump, tcpdump_version

MODES = ("echo", "quadcopter")
NETWORKS = ("auto", "netns", "loopback")
ENGINES = ("auto", "netem", "bridge")
OUTPUT_FILES = ("rig.toml", "plant.pcap", "controller.pcap", "scope.csv", "manifest.json", "trajectory.parquet")
SCOPE_PRETRIGGER_NS = 1_000_000  # the scope's zero: 1 ms before the first rising edge
WORK_PREFIX = "hiltime-rig-"  # + pid + "-": the run's work directory in /tmp, its private one in --out


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stage_outputs(out: Path, files: list[str], force: bool) -> tuple[Path, Outputs]:
    """The private directory (mode 0700, inside ``out``) that a run writes every output into.

    tcpdump (as root, ``-Z root``) and hiltime write there, never into ``out``
    itself, so nothing is written through a link planted in ``out``; the
    returned :class:`~hiltime.outdir.Outputs` moves each file onto
    ``out/<name>`` with ``os.replace`` at the end (replacing a link, never
    following it), and a failed or interrupted run leaves no output.  The
    caller removes the directory afterwards.
    """
    stage = Path(tempfile.mkdtemp(prefix=f".{WORK_PREFIX}{os.getpid()}-", dir=out))
    outs = Outputs(force=force)
    try:
        for f in files:
            outs.add(out / f, f, temp=stage / f)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return stage, outs


def remove_stale_work_dirs(out: Path, tmp_dir: str | Path | None = None) -> list[str]:
    """Remove what runs killed with SIGKILL left: work directories and temporary outputs.

    ``/tmp/hiltime-rig-<pid>-*`` and ``<out>/.hiltime-rig-<pid>-*`` whose
    process ``pid`` no longer exists, and hiltime's temporary files in ``out``
    (:func:`hiltime.outdir.remove_stale_temps`).  Returns what was removed.
    """
    import re

    removed: list[str] = []
    for where, prefix in ((Path(tmp_dir or tempfile.gettempdir()), WORK_PREFIX), (out, f".{WORK_PREFIX}")):
        try:
            entries = list(where.iterdir())
        except OSError:
            continue
        for p in entries:
            m = re.fullmatch(re.escape(prefix) + r"(\d+)-.*", p.name)
            if m is None or _pid_alive(int(m.group(1))) or p.is_symlink() or not p.is_dir():
                continue
            shutil.rmtree(p, ignore_errors=True)
            if not p.exists():
                removed.append(str(p))
    return removed + remove_stale_temps(out)


@dataclass(frozen=True)
class RigRunConfig:
    """What to run.  Times are int64 nanoseconds.

    Attributes
    ----------
    rig_path : the rig profile (TOML).
    out : output directory (``captures/NAME``).
    duration_ns : length of the plant's run.
    mode : ``"echo"`` (thesis Fig. 3.3) or ``"quadcopter"``.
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


@dataclass
class RigRunResult:
    """What ran and how well.

    Attributes
    ----------
    out_dir : where the files are.
    files : names of the files written there.
    network_kind : ``loopback``, ``veth``, ``veth+netem`` or ``veth+bridge``.
    impairment_engine : ``none``, ``netem`` or ``userspace-bridge``.
    notes : fallbacks taken and why (loopback instead of namespaces, bridge instead of netem ...).
    endpoints : per role (``plant``, ``controller``) the endpoint's statistics:
        ticks, sent, received, app_drops, empty_reads, kernel drops, sched and
        the ``tick`` timing (:class:`hiltime.rigrun.rt.TickStats` fields).
    tcpdump : per role tcpdump's final counters (captured, dropped_by_kernel ...).
    manifest : the full ``manifest.json`` content.
    """

    out_dir: Path
    files: list[str]
    network_kind: str
    impairment_engine: str
    notes: list[str]
    endpoints: dict[str, dict[str, Any]]
    tcpdump: dict[str, dict[str, int | None]]
    manifest: dict[str, Any]

    def to_pandas(self) -> pd.DataFrame:
        """One row per endpoint: counts and tick timing (ns)."""
        rows = []
        for role, st in self.endpoints.items():
            row = {"role": role, **{k: v for k, v in st.items() if not isinstance(v, dict)}}
            row.update(st["tick"])
            row["sched_policy"] = st["sched"]["policy"]
            row["tcpdump_dropped_by_kernel"] = self.tcpdump.get(role, {}).get("dropped_by_kernel")
            rows.append(row)
        return pd.DataFrame(rows).set_index("role")


# -- process bookkeeping ---------------------------------------------------------------------

class _Processes:
    """Every child process of a run, stopped in reverse order of importance."""

    def __init__(self) -> None:
        self.endpoints: list[subprocess.Popen[bytes]] = []
        self.bridge: subprocess.Popen[bytes] | None = None
        self.captures: list[Capture] = []

    def stop_all(self) -> None:
        for proc in self.endpoints:
            _terminate(proc)
        if self.bridge is not None:
            _terminate(self.bridge)
        for cap in self.captures:
            cap.stop()


def _terminate(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        try:
            proc.terminate()
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            try:
                stream.close()
            except OSError:
                pass


class _Terminated(KeyboardInterrupt):
    """SIGTERM/SIGHUP turned into the same unwinding as Ctrl-C."""


@contextmanager
def _signals_unwind() -> Iterator[None]:
    """Make SIGINT/SIGTERM/SIGHUP raise, and ignore them while cleaning up."""
    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may set handlers; the caller's own handling applies
        return

    def _raise(signum: int, frame: FrameType | None) -> None:
        raise _Terminated(f"signal {signum}")

    for s in sigs:
        signal.signal(s, _raise)
    try:
        yield
    finally:
        for s in sigs:
            signal.signal(s, signal.SIG_IGN)


def _restore_signals(old: dict[signal.Signals, Any]) -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    for s, h in old.items():
        signal.signal(s, h)


def _wait_ready(proc: subprocess.Popen[bytes], what: str, timeout_s: float = 30.0) -> None:
    """Wait for the child's ``ready`` line on stdout."""
    assert proc.stdout is not None
    import select

    fd = proc.stdout.fileno()
    buf = b""
    deadline = time.monotonic() + timeout_s
    while b"ready" not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            raise RigError(f"{what}: not ready within {timeout_s:.0f} s")
        r, _, _ = select.select([fd], [], [], left)
        if r:
            chunk = os.read(fd, 1024)
            if not chunk:
                err = proc.stderr.read().decode(errors="replace").strip().splitlines() if proc.stderr else []
                raise RigError(f"{what}: exited before it was ready: {err[-1] if err else 'no message'}")
            buf += chunk


def _cpu_jiffies() -> dict[str, int]:
    """Aggregate CPU time counters from /proc/stat (user, system, idle, steal ...), in ticks."""
    names = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return {}
    return {n: int(v) for n, v in zip(names, first[1:], strict=False)}


def _machine_load(before: dict[str, int], after: dict[str, int]) -> dict[str, Any]:
    """What the machine was doing during the run: the context of the jitter figures."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    delta = {k: (after.get(k, 0) - before.get(k, 0)) * 1000 // hz for k in before}
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return {"cpus": os.cpu_count(), "loadavg_1_5_15": list(load),
            "cpu_ms_during_run": delta,  # summed over CPUs; "steal" = time the hypervisor took
            }


def _realtime_minus_monotonic() -> int:
    """CLOCK_REALTIME - CLOCK_MONOTONIC (ns), from the tightest of a few bracketed reads."""
    best: tuple[int, int] | None = None
    for _ in range(50):
        a = time.monotonic_ns()
        r = time.time_ns()
        b = time.monotonic_ns()
        if best is None or b - a < best[0]:
            best = (b - a, r - (a + b) // 2)
    assert best is not None
    return best[1]


# -- decisions --------------------------------------------------------------------------------

def _effective_profile(rig: RigProfile, plant_addr: str, ctrl_addr: str) -> RigProfile:
    plant = dataclasses.replace(rig.plant, address=plant_addr)
    ctrl = dataclasses.replace(rig.controller, address=ctrl_addr)
    return dataclasses.replace(rig, plant=plant, controller=ctrl)


def _loopback_addresses(plant: Host, ctrl: Host) -> tuple[str, str]:
    import ipaddress

    pa = plant.address if ipaddress.ip_address(plant.address).is_loopback else "127.0.0.1"
    ca = ctrl.address if ipaddress.ip_address(ctrl.address).is_loopback else "127.0.0.1"
    if ipaddress.ip_address(pa).version != 4:
        pa = "127.0.0.1"
    if ipaddress.ip_address(ca).version != 4:
        ca = "127.0.0.1"
    if (pa, plant.port) == (ca, ctrl.port):
        ca = "127.0.0.2"
    return pa, ca


def _validate(cfg: RigRunConfig, rig: RigProfile) -> None:
    if cfg.mode not in MODES:
        raise ParameterError(f"--mode {cfg.mode}: must be one of {', '.join(MODES)}")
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


def _choose_network(cfg: RigRunConfig, notes: list[str]) -> tuple[str, str]:
    """Returns (network, engine): network "netns"/"loopback", engine "none"/"netem"/"bridge"."""
    network = cfg.network
    if network in ("auto", "netns"):
        refusal = netns_refusal()
        if refusal is not None:
            if network == "netns":
                raise RigError(f"--network netns: {refusal}")
            notes.append(f"network namespaces unavailable ({refusal}): fell back to loopback")
            network = "loopback"
        else:
            network = "netns"
            stale = remove_stale_namespaces()
            if stale:
                notes.append(f"removed namespaces left by killed runs: {', '.join(stale)}")
    if network == "loopback":
        if not cfg.impairment.is_none:
            notes.append("impairment NOT applied: it needs network namespaces (loopback run)")
        return network, "none"
    if cfg.impairment.is_none:
        return network, "none"
    if cfg.impair_engine in ("auto", "netem"):
        ok, why = netem_available()
        if ok and cfg.impairment.netem_can:
            return network, "netem"
        if cfg.impair_engine == "netem":
            raise RigError(f"--impair-engine netem: {why or 'netem has no spike model'}")
        notes.append(f"netem unavailable ({why or 'spikes requested'}): using the userspace impairment bridge")
    return network, "bridge"


# -- the run ------------------------------------------------------------------------------------

def run_rig(cfg: RigRunConfig, verbose: bool = True) -> RigRunResult:
    """Run the rig as configured and write its outputs; see the module docstring.

    Returns a :class:`RigRunResult`.  Raises :class:`RigError` if the rig cannot
    be set up or a process fails, :class:`ParameterError` for impossible
    options; ``KeyboardInterrupt`` on SIGINT/SIGTERM (after cleaning up).
    ``verbose`` prints progress and the summary to stdout.
    """
    rig = load_rig(cfg.rig_path)
    _validate(cfg, rig)
    require_tcpdump()
    files = [f for f in OUTPUT_FILES if cfg.mode == "quadcopter" or f != "trajectory.parquet"]
    out = prepare_output_dir(cfg.out, files, cfg.force)
    notes: list[str] = []
    stale = remove_stale_work_dirs(out)
    if stale:
        notes.append(f"removed files left by killed runs: {', '.join(stale)}")
    if cfg.network == "loopback" and os.geteuid() == 0 and shutil.which("ip"):
        # auto/netns runs do this when they choose the network; a loopback run cleans up too
        stale_ns = remove_stale_namespaces()
        if stale_ns:
            notes.append(f"removed namespaces left by killed runs: {', '.join(stale_ns)}")
    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    old_handlers = {s: signal.getsignal(s) for s in sigs}
    procs = _Processes()
    net: Network | None = None
    stage, outs = stage_outputs(out, files, cfg.force)
    work = Path(tempfile.mkdtemp(prefix=f"{WORK_PREFIX}{os.getpid()}-"))
    try:
        with _signals_unwind():
            network, engine = _choose_network(cfg, notes)
            if network == "netns":
                pa, ca = namespace_addresses(rig.plant.address, rig.controller.address)
                net = setup_netns(pa, ca, engine, cfg.impairment.netem_args() if engine == "netem" else None)
            else:
                pa, ca = _loopback_addresses(rig.plant, rig.controller)
                net = Network(kind="loopback", plant_addr=pa, ctrl_addr=ca)
            eff = _effective_profile(rig, pa, ca)
            (work / "rig.toml").write_text(eff.to_toml(), encoding="utf-8")
            (stage / "rig.toml").write_text(eff.to_toml(), encoding="utf-8")
            if verbose:
                print(f"hiltime rig: network {net.kind}, impairment {engine}"
                      + "".join(f"; {n}" for n in notes), flush=True)
            return _run(cfg, eff, net, engine, notes, procs, work, out, files, verbose, stage, outs)
    finally:
        procs.stop_all()
        if net is not None:
            net.teardown()
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(stage, ignore_errors=True)  # after a commit it is empty; else the run's partial files
        _restore_signals(old_handlers)


def _endpoint_config(role: str, cfg: RigRunConfig, eff: RigProfile, work: Path, period_ns: float, n_ticks: int) -> Path:
    me, peer = (eff.plant, eff.controller) if role == "plant" else (eff.controller, eff.plant)
    doc = {
        "role": role,
        "mode": cfg.mode,
        "rig": str(work / "rig.toml"),
        "bind": [me.address, me.port],
        "peer": [peer.address, peer.port],
        "fifo_capacity": me.receive_buffer,
        "socket_buffer": cfg.socket_buffer,
        "period_ns": period_ns,
        "n_ticks": n_ticks,
        "seed": cfg.seed,
        "spin_ns": cfg.spin_ns,
        "rt_priority": cfg.rt_priority,
        "result": str(work / f"{role}.json"),
        "arrays": str(work / f"{role}.npz"),
    }
    for spec in cfg.stalls:
        if spec.host == role:
            doc["stall_ticks"] = stall_ticks(spec, n_ticks, cfg.seed).tolist()
            doc["stall_length_ns"] = spec.length_ns
    path = work / f"{role}-config.json"
    path.write_text(json.dumps(doc))
    return path


def _start(prefix: list[str], module: str, config: Path, registry: list[subprocess.Popen[bytes]]) -> subprocess.Popen[bytes]:
    """Start ``python -m module config`` and register it at once, for the cleanup."""
    proc = subprocess.Popen(
        [*prefix, sys.executable, "-m", module, str(config)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        start_new_session=True,  # Ctrl-C reaches the parent only; it stops children in order
        preexec_fn=parent_death_signal,
    )
    registry.append(proc)
    return proc


def _run(
    cfg: RigRunConfig, eff: RigProfile, net: Network, engine: str, notes: list[str],
    procs: _Processes, work: Path, out: Path, files: list[str], verbose: bool,
    stage: Path, outs: Outputs,
) -> RigRunResult:
    ts = eff.sample_time_ns
    phase = ts // 2 if cfg.phase_ns is None else cfg.phase_ns
    if not 0 <= phase < cfg.duration_ns:
        raise ParameterError(f"--phase: must be within 0 and the duration, got {phase} ns")
    clock0 = EmulatedClock(cfg.clock_offset_ns, cfg.drift_ppm, 0, cfg.clock_steps)
    ctrl_period = clock0.schedule_period_ns(ts)

    # captures first: nothing may be sent before both listen
    if net.kind == "loopback":
        bpf = (f"udp and ((host {eff.plant.address} and port {eff.plant.port}) or "
               f"(host {eff.controller.address} and port {eff.controller.port}))")
    else:
        bpf = "udp"
    for role, iface in (("plant", net.plant_if), ("controller", net.ctrl_if)):
        cap = Capture(stage / f"{role}.pcap", iface, bpf, net.exec_prefix(role))
        procs.captures.append(cap)
        cap.start()

    bridge_result: dict[str, Any] | None = None
    if engine == "bridge":
        bcfg = work / "bridge-config.json"
        bcfg.write_text(json.dumps({
            "a": net.bridge_ifs[0], "b": net.bridge_ifs[1], "impair": cfg.impairment.to_dict(),
            "rt_priority": max(cfg.rt_priority - 1, 0) if cfg.rt_priority > 0 else 0,
            "result": str(work / "bridge.json"),
        }))
        started: list[subprocess.Popen[bytes]] = []
        try:
            _start(net.exec_prefix("bridge"), "hiltime.rigrun.bridge", bcfg, started)
        finally:
            procs.bridge = started[0] if started else None
        assert procs.bridge is not None
        _wait_ready(procs.bridge, "impairment bridge")

    n_plant = cfg.duration_ns // ts
    n_ctrl = max(1, math.ceil((cfg.duration_ns - phase) / ctrl_period))
    plant = _start(net.exec_prefix("plant"), "hiltime.rigrun.endpoint",
                   _endpoint_config("plant", cfg, eff, work, float(ts), n_plant), procs.endpoints)
    ctrl = _start(net.exec_prefix("controller"), "hiltime.rigrun.endpoint",
                  _endpoint_config("controller", cfg, eff, work, ctrl_period, n_ctrl), procs.endpoints)
    _wait_ready(plant, "plant process")
    _wait_ready(ctrl, "controller process")

    rt_off = _realtime_minus_monotonic()
    cpu_before = _cpu_jiffies()
    t0 = time.monotonic_ns() + 300_000_000
    t0c = t0 + phase
    for proc, start in ((plant, t0), (ctrl, t0c)):
        assert proc.stdin is not None
        proc.stdin.write(f"start {start}\n".encode())
        proc.stdin.flush()
    if verbose:
        print(f"hiltime rig: running {cfg.duration_ns / 1e9:g} s ({n_plant} plant ticks of {ts / 1e6:g} ms)", flush=True)
    end_at = t0 + cfg.duration_ns
    for proc, what in ((plant, "plant process"), (ctrl, "controller process")):
        left = (end_at - time.monotonic_ns()) / 1e9 + 15.0
        try:
            rc = proc.wait(timeout=max(left, 1.0))
        except subprocess.TimeoutExpired:
            raise RigError(f"{what}: did not finish within 15 s after the end of the run") from None
        if rc != 0:
            err = proc.stderr.read().decode(errors="replace").strip().splitlines() if proc.stderr else []
            raise RigError(f"{what}: exited with status {rc}: {err[-1] if err else 'no message'}")
    machine = _machine_load(cpu_before, _cpu_jiffies())
    # let frames still held by the impairment stage land before stopping the captures
    endpoints = {role: json.loads((work / f"{role}.json").read_text()) for role in ("plant", "controller")}
    hold = cfg.impairment.delay_ns + 4 * cfg.impairment.jitter_ns + cfg.impairment.spike_ns
    time.sleep(0.05 + hold / 1e9)
    if procs.bridge is not None:
        _wait_quiet(procs.captures)  # the bridge may still hold frames if it was stalled
        _terminate(procs.bridge)
        bridge_result = json.loads((work / "bridge.json").read_text())
    expected = _expected_records(net.kind, engine, endpoints, bridge_result)
    _wait_written(procs.captures, expected)  # tcpdump writes what it has read before SIGINT
    tcpdump: dict[str, dict[str, int | None]] = {}
    for role, cap in zip(("plant", "controller"), procs.captures, strict=True):
        tcpdump[role] = cap.stop()
    arrays = {role: np.load(work / f"{role}.npz") for role in ("plant", "controller")}

    # the controller's clock domain: its first deadline, in the capture's time base, is t_ref
    clock = dataclasses.replace(clock0, t_ref_ns=t0c + rt_off)
    n_ctrl_records = rewrite_pcap_file(stage / "controller.pcap", clock.to_local)
    n_plant_records = len(pcap_timestamps((stage / "plant.pcap").read_bytes(), str(out / "plant.pcap")))
    starts = clock.to_local(arrays["controller"]["wake"] + rt_off, with_steps=False)
    ends = clock.to_local(arrays["controller"]["end"] + rt_off, with_steps=False)
    scope_zero = int(starts[0]) - SCOPE_PRETRIGGER_NS if starts.size else 0
    write_scope_csv(stage / "scope.csv", starts, ends, scope_zero)

    if cfg.mode == "quadcopter":
        _write_trajectory(stage / "trajectory.parquet", arrays["plant"], rt_off)
    stalls = _stall_record(cfg, arrays, rt_off, clock)

    tcp_drops = {r: s.get("dropped_by_kernel") for r, s in tcpdump.items()}
    if any(d != 0 for d in tcp_drops.values()):
        notes.append(f"tcpdump reported kernel drops or no statistics: {tcp_drops}")
    engine_name = {"none": "none", "netem": "netem", "bridge": "userspace-bridge"}[engine]
    manifest: dict[str, Any] = {
        "hiltime_rig_run": 1,
        "mode": cfg.mode,
        "rig": {"source": str(cfg.rig_path), "name": eff.name, "sample_time_ns": ts},
        "duration_ns": int(cfg.duration_ns),
        "network": net.describe(),
        "impairment": {"engine": engine_name,
                       **cfg.impairment.to_dict(), "bridge": bridge_result},
        "controller_clock": {**clock.to_dict(), "schedule_period_ns": ctrl_period, "phase_ns": int(phase),
                             "time_base": "pcap timestamps (CLOCK_REALTIME of the shared kernel)"},
        "start": {"plant_t0_monotonic_ns": int(t0), "controller_t0_monotonic_ns": int(t0c),
                  "realtime_minus_monotonic_ns": int(rt_off)},
        "scope": {"zero_local_ns": scope_zero, "pretrigger_ns": SCOPE_PRETRIGGER_NS, "edges": int(2 * starts.size)},
        "endpoints": endpoints,
        "stalls": stalls,
        "tcpdump": tcpdump,
        "pcap_records": {"plant": n_plant_records, "controller": n_ctrl_records},
        "spin_ns": cfg.spin_ns,
        "machine": machine,
        "notes": notes,
        "versions": {
            "hiltime": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "tcpdump": tcpdump_version(), "kernel": platform.release(),
        },
        "command_line": list(cfg.command_line) or [sys.argv[0], *sys.argv[1:]],
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    (stage / "manifest.json").write_text(json.dumps(manifest, indent=2), encoding="utf-8")
    outs.commit()  # every file into place at once
    result = RigRunResult(
        out_dir=out, files=[f for f in files if (out / f).exists()], network_kind=net.kind,
        impairment_engine=engine_name, notes=notes, endpoints=endpoints,
        tcpdump=tcpdump, manifest=manifest,
    )
    if verbose:
        print(summary_text(result), flush=True)
    return result


def _records_in(path: Path) -> int:
    try:
        return len(pcap_timestamps(path.read_bytes(), str(path)))
    except (OSError, HiltimeError):
        return -1  # not yet a complete file


def _wait_quiet(captures: list[Capture], quiet_s: float = 0.15, timeout_s: float = 3.0) -> None:
    """Wait until no capture file has grown for ``quiet_s`` (or the timeout)."""
    last = [_records_in(c.path) for c in captures]
    since = time.monotonic()
    end = since + timeout_s
    while time.monotonic() < end:
        time.sleep(0.03)
        now = [_records_in(c.path) for c in captures]
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return


def _expected_records(kind: str, engine: str, endpoints: dict[str, Any], bridge: dict[str, Any] | None) -> list[int | None]:
    """How many UDP frames each capture must hold, where that is known (netem loses an unknown number)."""
    sent_p, sent_c = endpoints["plant"]["sent"], endpoints["controller"]["sent"]
    if kind == "loopback":
        return [sent_p + sent_c, sent_p + sent_c]
    if engine == "none":
        return [sent_p + sent_c, sent_p + sent_c]
    if bridge is not None:
        d = bridge["directions"]
        return [sent_p + d["b_to_a"]["udp_forwarded"], sent_c + d["a_to_b"]["udp_forwarded"]]
    return [None, None]


def _wait_written(captures: list[Capture], expected: list[int | None], timeout_s: float = 5.0) -> None:
    """Wait until each capture file holds its expected record count (else until it is quiet)."""
    end = time.monotonic() + timeout_s
    for cap, want in zip(captures, expected, strict=True):
        if want is None:
            _wait_quiet([cap])
            continue
        while _records_in(cap.path) < want and time.monotonic() < end:
            time.sleep(0.02)


def _write_trajectory(path: Path, arr: Any, rt_off: int) -> None:
    """The plant's state per tick: t_ns (plant clock = capture time base), round, state, reference."""
    from ..quad import COMMAND_FIELDS, REFERENCE_FIELDS, STATE_FIELDS

    n = arr["deadline"].size
    cols: dict[str, Any] = {"t_ns": (arr["deadline"] + rt_off).astype(np.int64), "round": np.arange(n, dtype=np.int64)}
    for i, name in enumerate(STATE_FIELDS):
        cols[name] = arr["state"][:, i]
    for i, name in enumerate(REFERENCE_FIELDS):
        cols[f"ref_{name}"] = arr["reference"][:, i]
    for i, name in enumerate(COMMAND_FIELDS):
        cols[name] = arr["command"][:, i]
    cols["consumed"] = arr["consumed"].astype(np.int64)
    pd.DataFrame(cols).to_parquet(path, index=False)


def _stall_record(cfg: RigRunConfig, arrays: dict[str, Any], rt_off: int, clock: EmulatedClock) -> dict[str, Any]:
    """The manifest's ``stalls``: what was asked, and every stall as it happened, in the
    time base of that host's capture (the controller's: its emulated clock)."""
    injected = []
    for role in ("plant", "controller"):
        st = arrays[role]["stalls"] if "stalls" in arrays[role] else np.empty((0, 3), dtype=np.int64)
        if not st.size:
            continue
        start, end = st[:, 1] + rt_off, st[:, 2] + rt_off
        if role == "controller":
            start, end = clock.to_local(start), clock.to_local(end)
        injected += [{"host": role, "tick": int(k), "start_ns": int(a), "end_ns": int(b), "length_ns": int(b - a)}
                     for k, a, b in zip(st[:, 0].tolist(), start.tolist(), end.tolist(), strict=True)]
    return {"policy": STALL_POLICY, "requested": [s.to_dict() for s in cfg.stalls],
            "time_base": "each host's capture clock (the controller's: its emulated clock)",
            "injected": sorted(injected, key=lambda d: (d["start_ns"], d["host"]))}


def summary_text(result: RigRunResult) -> str:
    """The printed summary: one line per endpoint, then drops and notes."""
    lines = [f"hiltime rig: wrote {result.out_dir} ({', '.join(result.files)})"]
    for role, st in result.endpoints.items():
        t = st["tick"]
        lines.append(
            f"  {role:<10} {st['sched']['policy']:<11} ticks {t['ticks']}  sent {st['sent']}  recv {st['received']}  "
            f"lateness p50/p99/max {t['lateness_p50_ns'] / 1e3:.1f}/{t['lateness_p99_ns'] / 1e3:.1f}/"
            f"{t['lateness_max_ns'] / 1e3:.1f} us  overruns {t['overruns']}  app drops {st['app_drops']}  "
            f"kernel drops {st['kernel_drops_rxq_ovfl']}  empty reads {st['empty_reads']}"
        )
    lines.append("  tcpdump dropped by kernel: " + ", ".join(
        f"{r} {s.get('dropped_by_kernel')}" for r, s in result.tcpdump.items()))
    injected = result.manifest.get("stalls", {}).get("injected", [])
    if injected:
        per = {h: [d["length_ns"] for d in injected if d["host"] == h] for h in ("plant", "controller")}
        lines.append("  stalls injected: " + ", ".join(
            f"{h} {len(v)} ({sum(v) / len(v) / 1e6:.1f} ms mean)" for h, v in per.items() if v))
    lines += [f"  note: {n}" for n in result.notes]
    return "\n".join(lines)
