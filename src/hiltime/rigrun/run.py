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
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import ParameterError, RigError
from ..outdir import Outputs, prepare_output_dir
from ..rig import RigProfile, load_rig
from ..synth.mavlink import BOARD_BOOT_US
from .capwait import expected_records, wait_quiet, wait_written
from .children import Processes, restore_signals, signals_unwind, start_child, terminate, wait_ready
from .clockemu import EmulatedClock
from .config import RigRunConfig, validate_config
from .machine import cpu_jiffies, machine_load, realtime_minus_monotonic
from .mavbehave import TIMESYNC_EVERY
from .netns import (
    Network,
    namespace_addresses,
    remove_stale_namespaces,
    setup_netns,
)
from .netplan import choose_network, effective_profile, loopback_addresses
from .outputs import (
    OUTPUT_FILES,
    WORK_PREFIX,
    RigRunResult,
    remove_stale_work_dirs,
    stage_outputs,
    stall_record,
    summary_text,
    write_trajectory,
)
from .pcaptime import pcap_timestamps, rewrite_pcap_file
from .scope import write_scope_csv
from .stall import stall_ticks
from .tcpdump import TCP_RING_KIB, TCP_SNAPLEN, Capture, require_tcpdump, tcpdump_version

SCOPE_PRETRIGGER_NS = 1_000_000  # the scope's zero: 1 ms before the first rising edge


def run_rig(cfg: RigRunConfig, verbose: bool = True) -> RigRunResult:
    """Run the rig as configured and write its outputs; see the module docstring.

    Returns a :class:`RigRunResult`.  Raises :class:`RigError` if the rig cannot
    be set up or a process fails, :class:`ParameterError` for impossible
    options; ``KeyboardInterrupt`` on SIGINT/SIGTERM (after cleaning up).
    ``verbose`` prints progress and the summary to stdout.
    """
    rig = load_rig(cfg.rig_path)
    validate_config(cfg, rig)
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
    procs = Processes()
    net: Network | None = None
    stage, outs = stage_outputs(out, files, cfg.force)
    work = Path(tempfile.mkdtemp(prefix=f"{WORK_PREFIX}{os.getpid()}-"))
    try:
        with signals_unwind():
            network, engine = choose_network(cfg, notes)
            if network == "netns":
                pa, ca = namespace_addresses(rig.plant.address, rig.controller.address)
                net = setup_netns(pa, ca, engine, cfg.impairment.netem_args() if engine == "netem" else None)
            else:
                pa, ca = loopback_addresses(rig.plant, rig.controller)
                net = Network(kind="loopback", plant_addr=pa, ctrl_addr=ca)
            eff = effective_profile(rig, pa, ca)
            if eff.messages is not None:  # the transport run is the one the written profile names
                eff = dataclasses.replace(eff, messages=dataclasses.replace(eff.messages, transport=cfg.transport))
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
        restore_signals(old_handlers)


def _endpoint_config(role: str, cfg: RigRunConfig, eff: RigProfile, work: Path, period_ns: float, n_ticks: int) -> Path:
    me, peer = (eff.plant, eff.controller) if role == "plant" else (eff.controller, eff.plant)
    doc = {
        "role": role,
        "mode": cfg.mode,
        "lockstep": cfg.lockstep,
        "transport": cfg.transport,
        "drift_ppm": cfg.drift_ppm,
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



def _run(
    cfg: RigRunConfig, eff: RigProfile, net: Network, engine: str, notes: list[str],
    procs: Processes, work: Path, out: Path, files: list[str], verbose: bool,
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
        bpf = (f"{cfg.transport} and ((host {eff.plant.address} and port {eff.plant.port}) or "
               f"(host {eff.controller.address} and port {eff.controller.port}))")
    else:
        bpf = cfg.transport
    for role, iface in (("plant", net.plant_if), ("controller", net.ctrl_if)):
        cap = (Capture(stage / f"{role}.pcap", iface, bpf, net.exec_prefix(role)) if cfg.transport == "udp" else
               Capture(stage / f"{role}.pcap", iface, bpf, net.exec_prefix(role), TCP_SNAPLEN, TCP_RING_KIB))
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
            start_child(net.exec_prefix("bridge"), "hiltime.rigrun.bridge", bcfg, started)
        finally:
            procs.bridge = started[0] if started else None
        assert procs.bridge is not None
        wait_ready(procs.bridge, "impairment bridge")

    n_plant = cfg.duration_ns // ts
    n_ctrl = max(1, math.ceil((cfg.duration_ns - phase) / ctrl_period))
    plant = start_child(net.exec_prefix("plant"), "hiltime.rigrun.endpoint",
                   _endpoint_config("plant", cfg, eff, work, float(ts), n_plant), procs.endpoints)
    if cfg.transport == "tcp":
        wait_ready(plant, "plant process")  # listening: the controller connects at its start
    ctrl = start_child(net.exec_prefix("controller"), "hiltime.rigrun.endpoint",
                  _endpoint_config("controller", cfg, eff, work, ctrl_period, n_ctrl), procs.endpoints)
    if cfg.transport != "tcp":
        wait_ready(plant, "plant process")
    wait_ready(ctrl, "controller process")

    rt_off = realtime_minus_monotonic()
    cpu_before = cpu_jiffies()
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
    machine = machine_load(cpu_before, cpu_jiffies())
    # let frames still held by the impairment stage land before stopping the captures
    endpoints = {role: json.loads((work / f"{role}.json").read_text()) for role in ("plant", "controller")}
    hold = cfg.impairment.delay_ns + 4 * cfg.impairment.jitter_ns + cfg.impairment.spike_ns
    time.sleep(0.05 + hold / 1e9)
    if procs.bridge is not None:
        wait_quiet(procs.captures)  # the bridge may still hold frames if it was stalled
        terminate(procs.bridge)
        bridge_result = json.loads((work / "bridge.json").read_text())
    # TCP: segments are not sends (ACKs, coalescing): wait until the captures are quiet
    expected: list[int | None] = [None, None]
    if cfg.transport == "udp":
        expected = expected_records(net.kind, engine, endpoints, bridge_result)
    wait_written(procs.captures, expected)  # tcpdump writes what it has read before SIGINT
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
        write_trajectory(stage / "trajectory.parquet", arrays["plant"], rt_off)
    stalls = stall_record(cfg, arrays, rt_off, clock)

    tcp_drops = {r: s.get("dropped_by_kernel") for r, s in tcpdump.items()}
    if any(d != 0 for d in tcp_drops.values()):
        notes.append(f"tcpdump reported kernel drops or no statistics: {tcp_drops}")
    engine_name = {"none": "none", "netem": "netem", "bridge": "userspace-bridge"}[engine]
    manifest: dict[str, Any] = {
        "hiltime_rig_run": 1,
        "mode": cfg.mode,
        **({"mavlink": {"lockstep": cfg.lockstep, "transport": cfg.transport, "timesync_every_ticks": TIMESYNC_EVERY,
                        "board_clock": "the controller's emulated clock rate (drift_ppm), zero at its first tick "
                                       f"+ {BOARD_BOOT_US} us"}} if cfg.mode == "mavlink" else {}),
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
