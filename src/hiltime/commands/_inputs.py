"""The capture inputs every analysing command takes: ``DIR`` or ``PLANT CONTROLLER --rig [--scope]``.

One parser fragment and one resolver, so that ``analyze``, ``fit``, ``diagnose``, ``whatif``
and ``control predict`` accept the same things (Wireshark's own file names work without
renaming them to ``plant.pcap``), and one rule for default outputs: they never land inside
an input directory (the bundled ``captures/`` stay clean).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from ..errors import OutputError
from ..inputs import Inputs, resolve

__all__ = ["Inputs", "add_input_args", "default_output", "resolve_inputs"]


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
    """The files named by :func:`add_input_args`' options (:func:`hiltime.inputs.resolve`)."""
    return resolve(args.inputs, rig=args.rig, scope=getattr(args, "scope", None),
                   no_scope=getattr(args, "no_scope", False))


def default_output(inputs: Inputs, name: str, option: str = "--out") -> Path:
    """``name`` in the current directory, unless that is an input directory (then ask for ``option``)."""
    out = Path(name)
    here = Path(os.getcwd()).resolve()
    for d in inputs.dirs():
        if d.resolve() == here:
            raise OutputError(f"{out}: the default output would land in the input directory {d}: give {option}")
    return out
