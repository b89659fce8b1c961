"""One exception root for hiltime.

Every error a user can cause is a :class:`HiltimeError`; each subclass also
inherits the builtin it means, so ``except ValueError`` keeps working for
callers who do not know hiltime.  The CLI turns any of them into one line on
stderr and exit code 2.
"""

from __future__ import annotations


class HiltimeError(Exception):
    """Root of every error hiltime raises on purpose."""


class RigProfileError(HiltimeError, ValueError):
    """A rig profile (``rigs/*.toml``) is invalid or incomplete."""


class ParameterError(HiltimeError, ValueError):
    """A parameter is impossible (sample time <= 0, buffer < 1, ...)."""


class CaptureFormatError(HiltimeError, ValueError):
    """A capture file is not pcap/pcapng, or is damaged beyond reading."""


class ScopeFormatError(HiltimeError, ValueError):
    """An oscilloscope / logic-analyzer CSV is in no known format or is damaged."""


class AnalysisError(HiltimeError, ValueError):
    """Inputs are readable but cannot be analysed together (no common rounds, ...)."""


class InputFileError(HiltimeError, OSError):
    """An input file is missing or unreadable."""


class OutputError(HiltimeError, OSError):
    """An output location cannot be written, or would overwrite without --force."""


class RigError(HiltimeError, RuntimeError):
    """The real-time rig could not be set up or run."""


class OptionError(HiltimeError, TypeError):
    """A function of the Python API was called with a keyword it does not take (or a missing argument)."""


class HiltimeWarning(UserWarning):
    """Something was read but is not right (damage, undecoded link type, ...)."""
