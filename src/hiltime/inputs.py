"""What an analysis reads: a capture directory, or the two captures with the rig (and a scope CSV).

One resolver for the library (:func:`hiltime.analyze`) and every analysing command
(``analyze``, ``fit``, ``diagnose``, ``whatif``, ``control predict``), so that both accept
the same things and refuse the same mistakes in the same words.  Light: paths only.

Examples
--------
>>> from hiltime.inputs import resolve
>>> inp = resolve(["captures/sim-slow"])          # doctest: +SKIP
>>> inp.plant.name, inp.rig.name                  # doctest: +SKIP
('plant.pcap', 'rig.toml')
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import InputFileError, ParameterError

#: The capture names of a capture directory.
CAPTURE_NAMES = ("plant.pcap", "plant.pcapng", "controller.pcap", "controller.pcapng")

#: Up to this many rounds (and with both captures), the pipeline also fits and validates
#: the latency model unless told not to (:func:`hiltime.pipeline.wants_validation`).
VALIDATE_AUTO_MAX_ROUNDS = 100_000

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class Inputs:
    """What was named: the captures (None = missing), the rig, the scope CSV."""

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


def find_capture_dir(directory: PathLike, require_rig: bool = True) -> dict[str, Path | None]:
    """The files of a capture directory as ``hiltime simulate`` and the rig write it."""
    d = Path(directory)
    if not d.is_dir():
        raise InputFileError(f"{d}: not a directory")
    found: dict[str, Path | None] = {"plant": None, "controller": None, "rig": None, "scope": None}
    for role in ("plant", "controller"):
        for ext in (".pcap", ".pcapng"):
            if (d / f"{role}{ext}").exists():
                found[role] = d / f"{role}{ext}"
                break
    if (d / "rig.toml").exists():
        found["rig"] = d / "rig.toml"
    if (d / "scope.csv").exists():
        found["scope"] = d / "scope.csv"
    if found["plant"] is None and found["controller"] is None:
        others = sorted(p.name for p in d.iterdir() if p.suffix in (".pcap", ".pcapng", ".cap") and p.is_file())[:4]
        hint = (f"; it has {', '.join(others)}: give them by name (PLANT CONTROLLER --rig RIG.toml)" if others else "")
        raise InputFileError(f"{d}: no plant.pcap(ng) or controller.pcap(ng) in this directory{hint}")
    if found["rig"] is None and require_rig:
        raise InputFileError(f"{d}: no rig.toml in this directory (give --rig)")
    return found


def resolve(inputs: Sequence[PathLike | None], rig: PathLike | None = None, scope: PathLike | None = None,
            no_scope: bool = False) -> Inputs:
    """The files named by a directory (``[DIR]``) or two captures (``[PLANT, CONTROLLER]``, '-' or None = missing).

    Parameters
    ----------
    inputs
        One capture directory, or the plant's and the controller's capture.
    rig
        The rig profile (default: DIR/rig.toml; required with two captures).
    scope
        A scope CSV (default: DIR/scope.csv when there is one, unless ``no_scope``).

    Raises
    ------
    InputFileError, ParameterError
        In one line, what is missing or wrong.
    """
    scope_p = Path(scope) if scope else None
    if scope_p is not None and not scope_p.exists():
        raise InputFileError(f"{scope_p}: no such file (--scope)")
    if rig is not None and not Path(rig).exists():
        raise InputFileError(f"{rig}: no such file (--rig)")
    if len(inputs) == 1:
        if inputs[0] is None:
            raise ParameterError("no capture given: need a capture directory, or the plant's or the controller's capture")
        d = Path(inputs[0])
        if not d.exists():
            raise InputFileError(f"{d}: no such file or directory")
        if not d.is_dir():
            raise ParameterError(f"{d}: give a capture directory, or both captures (PLANT CONTROLLER) with --rig; "
                                 f"for one capture, write '-' for the missing one")
        found = find_capture_dir(d, require_rig=rig is None)
        if rig is not None:
            found["rig"] = Path(rig)
        if scope_p is None and not no_scope:
            scope_p = found["scope"]
        rig_p = found["rig"]
        assert rig_p is not None  # find_capture_dir raises without one
        return Inputs(found["plant"], found["controller"], rig_p, scope_p, d)
    if len(inputs) != 2:
        raise ParameterError("give a capture directory, or exactly two captures (PLANT CONTROLLER)")
    if rig is None:
        raise ParameterError("with two captures, give the rig profile with --rig RIG.toml")
    plant = None if inputs[0] is None or str(inputs[0]) == "-" else Path(inputs[0])
    ctrl = None if inputs[1] is None or str(inputs[1]) == "-" else Path(inputs[1])
    if plant is None and ctrl is None:
        raise ParameterError("both captures are '-': give at least one capture")
    for f in (plant, ctrl):
        if f is not None and not f.exists():
            raise InputFileError(f"{f}: no such file")
        if f is not None and f.is_dir():
            raise ParameterError(f"{f}: a directory, not a capture: give a capture directory alone, or two capture files")
    return Inputs(plant, ctrl, Path(rig), scope_p, None)
