"""``hiltime control``: the quadcopter's control loop and the effect of latency on it.

``hiltime control sil RIG.toml --latency 1..12 [--out DIR]`` flies the plant and
the controller in one process with a fixed latency of n samples (thesis
§3.5.3, §4.1), measures rise time and overshoot of the roll pulse responses
(python-control ``step_info``), and writes ``sil.csv``, ``sil_responses.png``
(roll responses per latency, and the four axes at the first latency, Fig.
4.1) and ``sil_latency.png`` (Fig. 4.2).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from ..argtypes import seed
from ..errors import InputFileError, ParameterError
from ..outdir import Outputs, prepare_output_dir
from ..rig import load_rig
from ..units import NS_PER_S, parse_duration_ns
from ._inputs import Inputs, add_input_args, default_output, resolve_inputs

SIL_FILES = ("sil.csv", "sil_responses.png", "sil_latency.png")


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "control",
        help="the quadcopter in the loop: SIL latency sweeps, and control performance predicted from latency",
        description="The quadcopter plant and controller of the thesis, and the effect of latency on control.",
    )
    sub = parser.add_subparsers(dest="control_command", metavar="ACTION")
    sil = sub.add_parser(
        "sil",
        help="software-in-the-loop sweep: rise time and overshoot against latency",
        description=(
            "Fly the quadcopter plant and its controller in one process with a fixed latency of n "
            "samples (the rig's sample time), and measure the roll pulse response (10-90 %% rise "
            "time and overshoot, python-control step_info) at each latency. Writes DIR/sil.csv, "
            "DIR/sil_responses.png and DIR/sil_latency.png."
        ),
    )
    sil.add_argument("rig", metavar="RIG.toml", help="rig profile (its sample_time is the loop's sample time)")
    sil.add_argument(
        "--latency", default="1..12", metavar="LIST",
        help="latencies in samples: 3, 1..12 (inclusive), 1,2,5 or a mix (default 1..12)",
    )
    sil.add_argument("--out", default="reports/sil", metavar="DIR", help="output directory (default reports/sil)")
    sil.add_argument("--duration", default="10s", metavar="TIME", help="flight time per latency (default 10s)")
    sil.add_argument("--amplitude", type=float, default=0.1, metavar="RAD", help="roll pulse amplitude in rad (default 0.1)")
    sil.add_argument(
        "--jitter", default="0", metavar="TIME",
        help="mean of a random (exponential) extra delivery time added to each command, e.g. 2ms (default 0)",
    )
    sil.add_argument("--seed", type=seed, default=0, help="seed of the IMU noise and the jitter (default 0)")
    sil.add_argument("--force", action="store_true", help="overwrite existing output files")
    sil.set_defaults(func=run_sil_command)
    pred = sub.add_parser(
        "predict",
        help="predict rise time and overshoot of each pulse of a HIL run from its measured latency",
        description=(
            "From a quadcopter run of the rig (`hiltime rig run --mode quadcopter`): measure the "
            "round-trip latency during each roll pulse (with the analyzer), read the SIL curve "
            "(rise time and overshoot against latency, as `hiltime control sil`) at that latency, "
            "and compare with the rise time and overshoot measured on the run's trajectory "
            "(thesis Fig. 4.11, 4.12). Give the run directory (captures, rig.toml, trajectory.parquet), "
            "or the two captures with --rig and --trajectory. Writes predict.csv, predict.json, "
            "predict_responses.png and predict_vs_measured.png into --out (default: the current "
            "directory; never into the run directory)."
        ),
    )
    add_input_args(pred, scope=False)
    pred.add_argument("--trajectory", metavar="FILE", help="the run's trajectory.parquet (default: DIR/trajectory.parquet)")
    pred.add_argument("--out", metavar="DIR", help="output directory (default: the current directory)")
    pred.add_argument("--latency", default="1..12", metavar="LIST", help="SIL latencies to sweep (default 1..12)")
    pred.add_argument("--force", action="store_true", help="overwrite existing output files")
    pred.set_defaults(func=run_predict_command)
    parser.set_defaults(func=lambda args: _no_action(parser))


def _no_action(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _duration(text: str, option: str, allow_zero: bool) -> int:
    try:
        ns = parse_duration_ns(text)
    except ValueError:
        raise ParameterError(f"{option}: {text!r}: not a duration (examples: 10s, 500ms)") from None
    if ns < 0 or (ns == 0 and not allow_zero):
        raise ParameterError(f"{option}: {text!r}: must be {'>= 0' if allow_zero else '> 0'}")
    return ns


def run_sil_command(args: argparse.Namespace) -> int:
    from ..quad import PulseReference, QuadParams, parse_latencies, run_sil, sil_curve
    from ..quad.plots import plot_latency, plot_responses

    rig = load_rig(args.rig)
    latencies = parse_latencies(args.latency)
    duration_ns = _duration(args.duration, "--duration", allow_zero=False)
    jitter_ns = _duration(args.jitter, "--jitter", allow_zero=True)
    if not (math.isfinite(args.amplitude) and 0 < abs(args.amplitude) < 1.0):
        raise ParameterError(f"--amplitude: {args.amplitude!r}: must be a roll angle with 0 < |amplitude| < 1 rad")
    params = QuadParams(sample_time_ns=rig.sample_time_ns)
    reference = PulseReference.roll(amplitude=args.amplitude)
    if duration_ns <= reference.trains[0].start_ns:
        raise ParameterError(
            f"--duration: {args.duration!r}: must exceed the first pulse at {reference.trains[0].start_ns / NS_PER_S:g} s"
        )
    out = prepare_output_dir(args.out, SIL_FILES, args.force)
    outs = Outputs(force=args.force)  # all files appear together, when complete, or none
    tmp = {name: outs.add(out / name, name) for name in SIL_FILES}
    curve = sil_curve(
        params, latencies, duration_ns=duration_ns, reference=reference, seed=args.seed,
        jitter_ns=jitter_ns, keep_runs=True,
    )
    four = run_sil(params, latencies[0], duration_ns=20 * NS_PER_S, reference=PulseReference.all_axes(),
                   seed=args.seed, jitter_ns=jitter_ns)
    df = curve.to_pandas()
    with outs:
        df.to_csv(tmp["sil.csv"], index=False)
        plot_responses(curve, four, tmp["sil_responses.png"])
        plot_latency(curve, tmp["sil_latency.png"])
    print(f"hiltime control sil: {rig.name}, sample time {rig.sample_time_ns / 1e6:g} ms, "
          f"roll pulses of {args.amplitude:g} rad, {duration_ns / NS_PER_S:g} s per latency")
    table = df[["latency_samples", "rise_time_s", "overshoot_pct", "stable"]].rename(columns={
        "latency_samples": "latency [samples]", "rise_time_s": "rise time [ms]", "overshoot_pct": "overshoot [%]"})
    table["rise time [ms]"] = table["rise time [ms]"] * 1e3
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    unstable = df.latency_samples[~df.stable].tolist()
    if unstable:
        print(f"unstable at latency {', '.join(str(n) for n in unstable)} sample(s)")
    print(f"wrote {', '.join(str(out / f) for f in SIL_FILES)}")
    return 0


PREDICT_FILES = ("predict.csv", "predict.json", "predict_responses.png", "predict_vs_measured.png")


def run_predict_command(args: argparse.Namespace) -> int:
    import json

    from .. import pipeline
    from ..quad.plots import plot_prediction
    from ..quad.sil import parse_latencies

    if args.trajectory is None and len(args.inputs) == 1:  # before the captures: not a quadcopter run
        named = Path(args.inputs[0]) / "trajectory.parquet"
        if Path(args.inputs[0]).is_dir() and not named.is_file():
            raise InputFileError(f"{named}: no such file (a quadcopter run of `hiltime rig run --mode quadcopter` has one)")
    inp = resolve_inputs(args)
    traj = pipeline.trajectory_of(inp, args.trajectory, required=True)
    assert traj is not None  # required
    if args.out:
        out_dir = Path(args.out)
    else:
        default_output(Inputs(inp.plant, inp.controller, inp.rig, None, traj.parent), PREDICT_FILES[0])
        out_dir = Path(".")
    parse_latencies(args.latency)  # refused before the work
    out = prepare_output_dir(out_dir, PREDICT_FILES, args.force)
    outs = Outputs(force=args.force)  # all files appear together, when complete, or none
    tmp = {name: outs.add(out / name, name) for name in PREDICT_FILES}
    pred = pipeline.control_prediction(inp, trajectory=traj, latencies=args.latency)
    with outs:
        pred.to_pandas().to_csv(tmp["predict.csv"], index=False)
        tmp["predict.json"].write_text(json.dumps(pred.to_dict(), indent=2) + "\n")
        plot_prediction(pred, tmp["predict_responses.png"], tmp["predict_vs_measured.png"])
    print(format_prediction(pred))
    for f in PREDICT_FILES:
        print(f"wrote {out / f}")
    return 0


def format_prediction(pred: Any) -> str:
    """The per-pulse table and the mean errors, each quantity with its unit."""
    df = pred.to_pandas()
    table = df.rename(columns={
        "start_ns": "start [s]",
        "latency_samples": "latency [samples]",
        "predicted_rise_time_s": "pred. rise [ms]",
        "predicted_overshoot_pct": "pred. overshoot [%]",
        "measured_rise_time_s": "meas. rise [ms]",
        "measured_overshoot_pct": "meas. overshoot [%]",
    })
    t0 = int(pred.trajectory["t_ns"].iloc[0]) if len(pred.trajectory) else 0
    table = table.rename(columns={"start [s]": "start [s into the run]"})
    table["start [s into the run]"] = (df["start_ns"] - t0) / NS_PER_S
    for c in ("pred. rise [ms]", "meas. rise [ms]"):
        table[c] = table[c] * 1e3
    keep = [c for c in table.columns if "[" in c]
    lines = [table[keep].to_string(index=False, float_format=lambda v: f"{v:.3f}")]
    e = pred.errors()
    r, o = e["mae_rise_time_s"], e["mae_overshoot_pct"]
    lines.append("mean abs error: rise time " + ("unknown" if r is None else f"{r * 1e3:.3f} ms")
                 + ", overshoot " + ("unknown" if o is None else f"{o:.2f} percentage points"))
    for n in getattr(pred, "notes", []):
        lines.append(f"note: {n}")
    return "\n".join(lines)
