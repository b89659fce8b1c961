"""The capture inputs every analysing command takes: ``DIR`` or ``PLANT CONTROLLER --rig [--scope]``.

One parser fragment and one resolver, so that ``analyze``, ``fit``, ``diagnose``, ``whatif``
and ``control predict`` accept the same things (Wireshark's own file names work without
renaming them to ``plant.pcap``), and one rule for default outputs: they never land inside
an input directory (the bundled ``captures/`` stay clean).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputFileError, OutputError, ParameterError


@dataclass(frozen=True)
class Inputs:
    """What the command line named: the captures (None = missing), the rig, the scope CSV."""

    plant: Path | None
    controller: Path | None
    rig: Path
    scope: Path | None
    #: The capture directory when one was given (its trajectory.parquet, its name).
    directory: Path | None

    @property
    def source(self) -> str:
        """A short name of the inputs for result files."""
        if self.directory is not None:
            return str(self.directory)
        return " + ".join(str(p) if p is not None else "-" for p in (self.plant, self.controller))

    def dirs(self) -> list[Path]:
        """Every directory an input came from (default outputs must not go there)."""
        out = [self.directory] if self.directory is not None else []
        out += [p.parent for p in (self.plant, self.controller) if p is not None]
        return out


def add_input_args(p: Any, scope: bool = True) -> None:
    """Add ``inputs`` (DIR | PLANT CONTROLLER), ``--rig`` and (optionally) ``--scope``/``--no-scope``."""
    p.add_argument("inputs", nargs="+", metavar="DIR | PLANT CONTROLLER",
                   help="a capture directory, or the plant's and the controller's capture "
                        "(pcap/pcapng, any file names; '-' = missing)")
    p.add_argument("--rig", metavar="RIG.toml", help="the rig profile (default: DIR/rig.toml)")
    if scope:
        p.add_argument("--scope", metavar="CSV",
                       help="oscilloscope/logic-analyzer CSV of the controller's GPIO (default: DIR/scope.csv if present)")
        p.add_argument("--no-scope", action="store_true", help="ignore DIR/scope.csv")


def resolve_inputs(args: argparse.Namespace) -> Inputs:
    """The files named by :func:`add_input_args`' options; a one-line error for what is wrong."""
    from ..analysis import find_capture_dir

    scope_arg = getattr(args, "scope", None)
    scope = Path(scope_arg) if scope_arg else None
    if scope is not None and not scope.exists():
        raise InputFileError(f"{scope}: no such file (--scope)")
    if args.rig is not None and not Path(args.rig).exists():
        raise InputFileError(f"{args.rig}: no such file (--rig)")
    if len(args.inputs) == 1:
        d = Path(args.inputs[0])
        if not d.exists():
            raise InputFileError(f"{d}: no such file or directory")
        if not d.is_dir():
            raise ParameterError(f"{d}: give a capture directory, or both captures (PLANT CONTROLLER) with --rig; "
                                 f"for one capture, write '-' for the missing one")
        found = find_capture_dir(d, require_rig=args.rig is None)
        if args.rig is not None:
            found["rig"] = Path(args.rig)
        if scope is None and not getattr(args, "no_scope", False):
            scope = found["scope"]
        rig = found["rig"]
        assert rig is not None
        return Inputs(found["plant"], found["controller"], rig, scope, d)
    if len(args.inputs) != 2:
        raise ParameterError("give a capture directory, or exactly two captures (PLANT CONTROLLER)")
    if args.rig is None:
        raise ParameterError("with two captures, give the rig profile with --rig RIG.toml")
    plant = None if args.inputs[0] == "-" else Path(args.inputs[0])
    ctrl = None if args.inputs[1] == "-" else Path(args.inputs[1])
    if plant is None and ctrl is None:
        raise ParameterError("both captures are '-': give at least one capture")
    for f in (plant, ctrl):
        if f is not None and not f.exists():
            raise InputFileError(f"{f}: no such file")
        if f is not None and f.is_dir():
            raise ParameterError(f"{f}: a directory, not a capture: give a capture directory alone, or two capture files")
    return Inputs(plant, ctrl, Path(args.rig), scope, None)


def default_output(inputs: Inputs, name: str, option: str = "--out") -> Path:
    """``name`` in the current directory, unless that is an input directory (then ask for ``option``)."""
    out = Path(name)
    here = Path(os.getcwd()).resolve()
    for d in inputs.dirs():
        if d.resolve() == here:
            raise OutputError(f"{out}: the default output would land in the input directory {d}: give {option}")
    return out


def measure(inputs: Inputs, purpose: str, **scope: Any) -> Any:
    """Analyse the inputs and prepare them for fitting (:class:`hiltime.fitting.observe.Measurement`).

    ``scope`` holds :func:`hiltime.analysis.analyze`'s ``scope_*`` options (see ``_scope_options``)."""
    from ..analysis import analyze
    from ..errors import AnalysisError
    from ..fitting.observe import measurement_from_analysis

    missing = [r for r, f in (("plant", inputs.plant), ("controller", inputs.controller)) if f is None]
    if missing:
        raise AnalysisError(f"{inputs.source}: {purpose} needs both captures (plant and controller); "
                            f"the {' and '.join(missing)} capture is missing")
    a = analyze(inputs.plant, inputs.controller, inputs.rig, inputs.scope, **scope)
    return measurement_from_analysis(a, source=inputs.source)
