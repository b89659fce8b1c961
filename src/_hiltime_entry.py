"""The ``hiltime`` console script: Ctrl-C is one line and exit 130 from the first instant.

Importing hiltime (numpy, pandas, numba, matplotlib ...) takes a good part of a
second, and Python turns a Ctrl-C meanwhile into a ``KeyboardInterrupt``
traceback from inside some import.  This module lives outside the package so
that importing it imports nothing but the standard library (``import
hiltime.x`` always runs ``hiltime/__init__.py``, which is not light): it
handles SIGINT first, then imports the CLI.  Until the command proper starts,
a SIGINT ends the process at once (nothing has been written yet);
:func:`hiltime.cli.main` then hands SIGINT back to Python's
``KeyboardInterrupt`` inside its own ``try`` (see :func:`hiltime.cli.take_over_sigint`),
so the rest of the run cleans up as before.  Once :func:`~hiltime.cli.main` has
returned, the outcome is decided: a SIGINT during the interpreter's shutdown (about
half a second after a large analyze) is ignored, so the exit code is the command's
(it was 0 or -SIGINT, whatever had happened, the outputs already in place).
"""

from __future__ import annotations

# _signal, not signal: the C module is built in, while `signal` imports enum and functools
# (milliseconds during which Python's own KeyboardInterrupt would still be a traceback)
import _signal
import os
import sys


def _interrupted_early(signum: int, frame: object) -> None:
    # Inside an import, raising would leave a half-imported module and a traceback; nothing
    # has been written yet, so exit at once (os.write: no Python buffering to trust here).
    os.write(2, b"hiltime: interrupted\n")
    os._exit(130)


#: Marks the handler for :func:`hiltime.cli.take_over_sigint` (which must not import this module).
_interrupted_early.hiltime_early = True  # type: ignore[attr-defined]


def console_main() -> None:
    """Entry point of the ``hiltime`` script (``[project.scripts]`` in pyproject.toml)."""
    if _signal.getsignal(_signal.SIGINT) != _signal.SIG_IGN:  # a background job ignores it: keep that
        _signal.signal(_signal.SIGINT, _interrupted_early)
    # imported here, after the handler: this import is the slow part the handler is for
    from hiltime.cli import main

    # main() returns with SIGINT ignored (see hiltime.cli._too_late_to_interrupt): the outcome is
    # decided, and it stays ignored through the interpreter's shutdown, which Python then leaves
    # alone (a handler of ours would be reset to the default action there: exit -SIGINT)
    sys.exit(main())


if __name__ == "__main__":
    console_main()
