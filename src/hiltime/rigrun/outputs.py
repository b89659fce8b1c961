"""A run's outputs: the private staging directory, what killed runs left, the result and its summary."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..outdir import Outputs, remove_stale_temps
from .clockemu import EmulatedClock
from .config import RigRunConfig
from .stall import POLICY as STALL_POLICY

OUTPUT_FILES = ("rig.toml", "plant.pcap", "controller.pcap", "scope.csv", "manifest.json", "trajectory.parquet")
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
        ticks, sent, received (``received_after_end`` of them read after the last tick, which no
        buffer dropped), app_drops (while the loop ran), empty_reads
        (``empty_reads_unsent`` of them on ticks that sent nothing), late_to_read (datagrams
        stamped before a tick's read emptied the socket, queued to it after), kernel drops, sched and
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



def write_trajectory(path: Path, arr: Any, rt_off: int) -> None:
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


def stall_record(cfg: RigRunConfig, arrays: dict[str, Any], rt_off: int, clock: EmulatedClock) -> dict[str, Any]:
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
