"""The ``hiltime`` command: a thin layer over the public Python API.

Each subcommand lives in ``hiltime/commands/<name>.py`` and exposes
``register(subparsers)`` (which adds its parser and sets ``func``) and the
function ``func(args) -> int``.  Adding a subcommand is one line in
:data:`COMMANDS`.  Every :class:`~hiltime.errors.HiltimeError` becomes one line
on stderr and exit code 2; nothing reaches the user as a traceback.
"""

from __future__ import annotations

import _thread
import argparse
import importlib
import signal
import sys
import threading
import warnings
from collections.abc import Sequence
from types import FrameType
from typing import NoReturn

from . import __version__
from .errors import HiltimeError, HiltimeWarning
from .interrupts import interrupted
from .outdir import abort_pending

COMMANDS: tuple[str, ...] = (
    "analyze",
    "simulate",
    "capinfo",
    "scopeinfo",
    "rig",
    "control",
    "fit",
    "diagnose",
    "whatif",
    "batch",
    "sweep",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``hiltime simulate: error: ...``), exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``hiltime`` parser with every subcommand, or only the one named ``only``.

    ``only`` is what :func:`main` passes when the command line starts with a command:
    the other commands' modules (the scope readers, the simulation options ...) are then
    not imported at all, which is most of the start-up of a short command.
    """
    parser = OneLineParser(
        prog="hiltime",
        description=(
            "Timing analysis of network-based hardware-in-the-loop simulation: "
            "measure, explain and model the latency between a plant and a controller "
            "that exchange UDP packets every sample time."
        ),
    )
    parser.add_argument("--version", action="version", version=f"hiltime {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name in (only,) if only in COMMANDS else COMMANDS:
        module = importlib.import_module(f"hiltime.commands.{name.replace('-', '_')}")
        module.register(sub)
    return parser


def _format_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int, line: str | None = None) -> str:
    return f"hiltime: warning: {message}\n"


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: object = None, line: str | None = None) -> None:
    print(_format_warning(message, category, filename, lineno, line), end="", file=sys.stderr)


#: True once :func:`take_over_sigint` found the console script's early handler (see ``_hiltime_entry``).
_console: list[bool] = [False]


def take_over_sigint() -> None:
    """From here on, SIGINT is a ``KeyboardInterrupt`` again (caught by :func:`main`; see :func:`_int_handler`).

    The console script (``_hiltime_entry``) ends the process at once on a SIGINT while
    hiltime is imported; once the command runs, Ctrl-C must unwind (temporary files removed).
    Another handler (a test's, an embedding program's) is left alone.
    """
    current = signal.getsignal(signal.SIGINT)
    # the console script's early handler, or ``python -m hiltime.cli`` with Python's own (not
    # SIG_IGN: a process started in the background keeps ignoring Ctrl-C)
    if getattr(current, "hiltime_early", False) or (_console[0] and current is signal.default_int_handler):
        _console[0] = True
        signal.signal(signal.SIGINT, _int_handler)


def _too_late_to_interrupt() -> None:
    """In the console script, once the command has returned or unwound: a SIGINT no longer
    changes the outcome (the outputs are in place, or none are left), so it is ignored until
    the script takes over with the exit code known (a KeyboardInterrupt here, or Python's
    default handler during shutdown, made the exit code 0 or -SIGINT whatever had happened)."""
    if _console[0]:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _redeliver_lost_interrupt(hook: object) -> object:
    """A ``sys.unraisablehook`` that delivers again a Ctrl-C Python could not raise where it landed.

    A KeyboardInterrupt raised inside a ctypes callback (numba's compiler calls back into
    Python through llvmlite), a ``__del__`` or a weakref callback is printed as "Exception
    ignored ..." with a traceback, and the run went on as if Ctrl-C had not been pressed.
    It is raised again at the next point where it can unwind: SIGINT is tripped again a
    moment later, from another thread (tripped from here, its handler ran at the
    interpreter's next check, inside this hook, every time: the "Exception ignored in
    sys.unraisablehook" traceback, and the Ctrl-C lost again), and :func:`_int_handler`
    puts it off again should it still land inside the hook.
    Under another SIGINT handler (``main()`` called in-process leaves SIGINT alone) it is
    Python's own hook.
    """
    def _hook(args: sys.UnraisableHookArgs) -> None:
        if (args.exc_type is not None and issubclass(args.exc_type, KeyboardInterrupt)
                and signal.getsignal(signal.SIGINT) is _int_handler):
            _trip_soon()
            return
        hook(args)  # type: ignore[operator]

    return _hook


_HOOK_CODE = _redeliver_lost_interrupt(None).__code__  # type: ignore[attr-defined]


def _int_handler(signum: int, frame: FrameType | None) -> None:
    """SIGINT in the console script while the command runs: a ``KeyboardInterrupt``, as
    Python's default handler raises, but never inside the redelivery hook of
    :func:`_redeliver_lost_interrupt`, where it would escape the hook and be lost: there it
    is tripped again, and raised at the interpreter's first check outside the hook."""
    f = frame
    while f is not None:
        if f.f_code is _HOOK_CODE:
            _trip_soon()  # not interrupt_main() here: its handler would run at once, in this frame
            return
        f = f.f_back
    raise KeyboardInterrupt


def _trip_soon() -> None:
    """Trip SIGINT again in a few milliseconds, from a thread of its own (a lost Ctrl-C)."""
    timer = threading.Timer(0.005, _thread.interrupt_main)
    timer.daemon = True
    timer.start()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 2 bad input, 130 interrupted)."""
    try:
        args_list = list(argv) if argv is not None else sys.argv[1:]
        # `hiltime CMD ...` builds CMD's parser alone; `hiltime --help` (or a typo) all of them
        parser = build_parser(only=args_list[0] if args_list else None)
    except KeyboardInterrupt:  # Ctrl-C right after starting: a line, not a traceback
        print("hiltime: interrupted", file=sys.stderr)
        return 130
    try:
        args = parser.parse_args(args_list)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code) if isinstance(exc.code, int) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    old_format = warnings.formatwarning
    warnings.formatwarning = _format_warning  # type: ignore[assignment]
    old_unraisable = sys.unraisablehook
    sys.unraisablehook = _redeliver_lost_interrupt(old_unraisable)  # type: ignore[assignment]
    try:
        take_over_sigint()  # inside the try: a SIGINT from this instant on is caught below
        with warnings.catch_warnings():
            warnings.simplefilter("always", HiltimeWarning)
            # print them ourselves: the one-line form on stderr, whoever called main()
            warnings.showwarning = _show_warning
            return int(args.func(args) or 0)
    except HiltimeError as exc:
        print(f"hiltime: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:  # the options or the input ask for more than this machine has
        print("hiltime: error: out of memory: the input or the options need more memory than is available "
              "(fewer rounds, a shorter run or a smaller file)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hiltime: interrupted", file=sys.stderr)
        return 130
    except SystemError as exc:  # a Ctrl-C inside a compiled kernel's callback (hiltime.interrupts)
        if not interrupted(exc):
            raise
        print("hiltime: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `hiltime analyze ... | head`: the reader left; not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        _too_late_to_interrupt()
        sys.unraisablehook = old_unraisable
        warnings.formatwarning = old_format
        abort_pending()  # a run that did not commit its outputs leaves none (not even temporary files)


def console_main() -> None:
    """``python -m hiltime.cli``: as the ``hiltime`` script once hiltime is imported (a SIGINT
    after the command has returned is ignored, see :func:`_too_late_to_interrupt`)."""
    _console[0] = True
    sys.exit(main())


if __name__ == "__main__":
    console_main()
