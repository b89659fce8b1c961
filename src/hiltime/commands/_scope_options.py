"""The scope options shared by ``scopeinfo``, ``analyze``, ``fit`` and ``diagnose``.

One definition, so that ``--scope-format --channel --threshold --hysteresis
--min-glitch`` mean the same everywhere and are checked at the edge.
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING, Any

from ..errors import ParameterError
from ..units import parse_duration_ns

if TYPE_CHECKING:  # the parser stays light: the analyzer imports pandas
    from ..analysis import ScopeOptions

#: The longest --min-glitch accepted (a glitch is a short stretch; a second is no glitch).
MAX_GLITCH_NS = 1_000_000_000


def add_scope_options(p: argparse.ArgumentParser, *, semantics: bool = True, analyze_names: bool = False) -> None:
    """Add the scope options to ``p``; ``analyze_names`` also accepts ``--scope-channel`` etc."""
    p.add_argument("--scope-format", metavar="FMT", help="the scope CSV's format (default: sniffed; see `hiltime scopeinfo --help`)")
    ch = ["--channel", "--scope-channel"] if analyze_names else ["--channel"]
    p.add_argument(*ch, dest="scope_channel", metavar="NAME", help="the scope channel with the GPIO (default: the first)")
    if semantics:
        p.add_argument("--semantics", "--scope-semantics", dest="scope_semantics", choices=("level", "start-end"), default="level",
                       help="'level': the pin is high while the step executes (default); 'start-end': one pulse marks the start, the next the end")
    p.add_argument("--threshold", type=float, metavar="VOLTS",
                   help="analog threshold (default: midway between the channel's two levels; a trace without two clear levels is refused)")
    p.add_argument("--hysteresis", type=float, metavar="VOLTS",
                   help="analog hysteresis band (default: 6x the channel's noise, within 10-50%% of its swing)")
    p.add_argument("--min-glitch", metavar="DURATION",
                   help="drop high/low stretches shorter than this, e.g. 1us (default: 2.5 sample intervals on analog channels, 0 on digital ones)")


def scope_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The checked pulse settings of ``args``: ``threshold``, ``hysteresis``, ``min_glitch_ns``."""
    for opt, x in (("--threshold", args.threshold), ("--hysteresis", args.hysteresis)):
        if x is not None and not math.isfinite(x):
            raise ParameterError(f"{opt}: must be a finite number of volts, got {x}")
    if args.hysteresis is not None and args.hysteresis < 0:
        raise ParameterError(f"--hysteresis: must be >= 0 V, got {args.hysteresis}")
    glitch = None
    if args.min_glitch is not None:
        try:
            glitch = parse_duration_ns(args.min_glitch)
        except (ValueError, OverflowError):
            raise ParameterError(f"--min-glitch: not a duration: {args.min_glitch!r} (e.g. 1us, 0.5us, 0)") from None
        if not 0 <= glitch <= MAX_GLITCH_NS:
            raise ParameterError(f"--min-glitch: must be between 0 and 1 s, got {args.min_glitch!r}")
    return {"threshold": args.threshold, "hysteresis": args.hysteresis, "min_glitch_ns": glitch}


def analyze_scope_kwargs(args: argparse.Namespace) -> ScopeOptions:
    """Keyword arguments of :func:`hiltime.analysis.analyze` for the scope options in ``args``."""
    st = scope_settings(args)
    return {
        "scope_format": args.scope_format,
        "scope_semantics": getattr(args, "scope_semantics", "level"),
        "scope_channel": args.scope_channel,
        "scope_threshold": st["threshold"],
        "scope_hysteresis": st["hysteresis"],
        "scope_min_glitch_ns": st["min_glitch_ns"],
    }
