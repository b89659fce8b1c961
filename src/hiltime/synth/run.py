"""Run the model and write a complete synthetic capture pair into a directory.

Examples
--------
>>> from hiltime.rig import load_rig                       # doctest: +SKIP
>>> from hiltime.model import ModelConfig, ClockModel      # doctest: +SKIP
>>> rig = load_rig("rigs/thesis-bbb.toml")                 # doctest: +SKIP
>>> cfg = ModelConfig.from_rig(rig, clock=ClockModel(drift_ppm=40.0))   # doctest: +SKIP
>>> out = simulate_to_dir(rig, cfg, 2000, seed=1, out_dir="/tmp/sim", force=True)  # doctest: +SKIP
>>> out.summary["rounds"]                                  # doctest: +SKIP
2000
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import ParameterError
from ..outdir import Outputs, atomic_write_text, prepare_output_dir
from ..rig import RigProfile, check_payload_sizes
from .pair import CapturePair, SynthOptions, build_capture_pair
from .pcapwrite import save
from .scope import write_saleae_digital
from .truth import write_parquet, write_truth_json


def output_files(options: SynthOptions) -> dict[str, str]:
    """Role -> file name of everything :func:`simulate_to_dir` writes."""
    ext = options.fmt
    files = {
        "plant": f"plant.{ext}",
        "controller": f"controller.{ext}",
        "rig": "rig.toml",
        "truth_json": "truth.json",
        "truth": "truth.parquet",
        "truth_ticks": "truth_ticks.parquet",
    }
    if options.scope:
        files["scope"] = "scope.csv"
    return files


@dataclass
class SimulationOutput:
    """What :func:`simulate_to_dir` produced.

    Attributes
    ----------
    out_dir : Path
    files : dict of role -> Path
        ``plant``, ``controller``, ``scope`` (if written), ``rig``,
        ``truth_json``, ``truth``, ``truth_ticks``.
    result : ModelResult
        The model run (per-round and per-tick tables).
    pair : CapturePair
        The frames and scope transitions as written.
    summary : dict
        ``rounds``, ``controller_ticks``, ``fwd_lost``, ``ctrl_dropped``,
        ``rev_lost``, ``plant_dropped``, ``ctrl_empty``, ``plant_empty``,
        ``applied``, ``T_r_median_ns``, ``T_r_p99_ns`` (over applied rounds,
        -1 if none), ``drift_ppm``.
    """

    out_dir: Path
    files: dict[str, Path]
    result: Any
    pair: CapturePair
    summary: dict[str, Any]

    def to_pandas(self) -> pd.DataFrame:
        """The per-round truth table."""
        return pd.DataFrame({k: np.asarray(v) for k, v in self.result.rounds.items()})


def run_summary(result: Any) -> dict[str, Any]:
    """Counts and round-trip statistics of a model run."""
    r, t = result.rounds, result.controller_ticks
    applied = np.asarray(r["applied"], bool)
    tr = np.asarray(r["T_r"], np.int64)[applied]
    clock = result.trace.clock
    return {
        "rounds": int(len(r["round"])),
        "controller_ticks": int(len(t["seq"])),
        "fwd_lost": int(np.count_nonzero(r["fwd_lost"])),
        "ctrl_dropped": int(np.count_nonzero(r["ctrl_dropped"])),
        "rev_lost": int(np.count_nonzero(t["rev_lost"])),
        "plant_dropped": int(np.count_nonzero(t["plant_dropped"])),
        "ctrl_empty": int(np.count_nonzero(t["empty"])),
        "plant_empty": int(np.count_nonzero(r["plant_empty"])),
        "applied": int(np.count_nonzero(applied)),
        "T_r_median_ns": int(np.median(tr)) if tr.size else -1,
        "T_r_p99_ns": int(np.percentile(tr, 99, method="higher")) if tr.size else -1,
        "drift_ppm": float(clock.drift_ppm),
    }


def simulate_to_dir(
    rig: RigProfile,
    config: Any,
    n_rounds: int,
    seed: int,
    out_dir: str | Path,
    options: SynthOptions | None = None,
    force: bool = False,
    command: str | None = None,
) -> SimulationOutput:
    """Simulate ``n_rounds`` plant rounds and write the capture pair and truth files.

    Parameters
    ----------
    rig : RigProfile
    config : hiltime.model.ModelConfig
    n_rounds : int
        Plant rounds (>= 1).
    seed : int
        Seeds the model and everything synthetic around it.
    out_dir : path
        Created if needed; no existing file is overwritten unless ``force``.
    options : SynthOptions
    force : bool
    command : str, optional
        The command line that made the pair, recorded in ``truth.json``.

    Returns
    -------
    SimulationOutput
    """

    opt = options or SynthOptions()
    if isinstance(n_rounds, bool) or not isinstance(n_rounds, int | np.integer) or n_rounds < 1:
        raise ParameterError(f"rounds: must be an integer >= 1, got {n_rounds!r}")
    if opt.precision not in ("ns", "us"):
        raise ParameterError(f"precision: must be 'ns' or 'us', got {opt.precision!r}")
    if opt.fmt not in ("pcap", "pcapng"):
        raise ParameterError(f"format: must be 'pcap' or 'pcapng', got {opt.fmt!r}")
    check_payload_sizes(rig)  # a larger payload's IP/UDP length fields would wrap
    names = output_files(opt)
    out = prepare_output_dir(out_dir, (), force)
    files = {role: out / name for role, name in names.items()}
    # each file is written aside and all are moved into place at the end: a failure or
    # Ctrl-C leaves no partial pair, and --force keeps the old files until the new are complete
    outs = Outputs(force=force)
    tmp = {role: outs.add(path, name) for (role, name), path in zip(names.items(), files.values(), strict=True)}
    with outs:
        result, pair, summary = _write_all(rig, config, int(n_rounds), int(seed), opt, command, names, tmp)
    return SimulationOutput(out_dir=out, files=files, result=result, pair=pair, summary=summary)


def _write_all(
    rig: RigProfile, config: Any, n_rounds: int, seed: int, opt: SynthOptions, command: str | None,
    names: dict[str, str], files: dict[str, Path],
) -> tuple[Any, CapturePair, dict[str, Any]]:
    """Simulate and write every file to ``files`` (the run's temporary files)."""
    from ..model import simulate

    result = simulate(config, int(n_rounds), int(seed))
    pair = build_capture_pair(rig, result, int(seed), opt)
    for role, frames in (("plant", pair.plant), ("controller", pair.controller)):
        # check before writing anything, so a bad --start/--offset leaves no partial pair
        if len(frames) and (frames.ts_ns[0] < 0 or frames.ts_ns[-1] >= (1 << 32) * 1_000_000_000):
            raise ParameterError(
                f"{role} capture: timestamps {frames.ts_ns[0]}..{frames.ts_ns[-1]} ns fall outside 1970..2106; "
                "change --start or --offset"
            )
    for role, frames in (("plant", pair.plant), ("controller", pair.controller)):
        save(files[role], frames.ts_ns, frames.buf, frames.offsets, fmt=opt.fmt, precision=opt.precision)
    if opt.scope:
        write_saleae_digital(files["scope"], pair.scope_t_ns, pair.scope_level)
    atomic_write_text(files["rig"], rig.to_toml())
    write_parquet(files["truth"], result.rounds)
    write_parquet(files["truth_ticks"], result.controller_ticks)
    summary = run_summary(result)
    clock = result.trace.clock
    doc = {
        "seed": int(seed),
        "rounds": int(n_rounds),
        "command": command,
        "rig": {"name": rig.name, "source": rig.source},
        "model": config.to_dict(),
        "clock": clock.to_dict(),
        "epoch_start_ns": int(opt.start_ns),
        "time_base": (
            "capture timestamp = epoch_start_ns + model time in the capturing host's clock; "
            "plant clock = true time; controller clock = clock.to_local(true)"
        ),
        "options": asdict(opt),
        "macs": pair.macs,
        "scope": (
            {
                "file": names["scope"],
                "format": "saleae2-digital",
                "channel": "Channel 0",
                "semantics": "level: high from the controller tick (t_BI) to the reply send (t_BO)",
                "timebase": "controller oscillator (the controller clock without its steps)",
                "zero_local_ns": int(pair.scope_zero_local_ns),
                "zero_epoch_ns": int(opt.start_ns + pair.scope_zero_local_ns),
                "rows": int(pair.scope_t_ns.shape[0]),
            }
            if opt.scope
            else None
        ),
        "files": {role: name for role, name in names.items()},
        "counts": {**pair.counts, **summary},
    }
    write_truth_json(files["truth_json"], doc)
    return result, pair, summary
