"""Collecting the :class:`~hiltime.errors.HiltimeWarning` s raised while a result is computed.

A doubtful result must say so twice: on stderr (``hiltime: warning: ...``, printed by the
CLI's warning filter) and in the result itself (the JSON summary's ``warnings`` list), so
that a script reading only the JSON is told too.  :func:`collect_warnings` records every
warning raised inside it, keeps the HiltimeWarnings' messages (once each, in order) and
re-issues every warning when it ends, so the caller's filters (the CLI's printing, a
test's ``simplefilter("error")``) still see them.

>>> import warnings
>>> from hiltime.errors import HiltimeWarning
>>> found: list[str] = []
>>> with warnings.catch_warnings():
...     warnings.simplefilter("ignore")
...     with collect_warnings(found):
...         warnings.warn("doubtful", HiltimeWarning)
>>> found
['doubtful']
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager

from .errors import HiltimeWarning


@contextmanager
def collect_warnings(into: list[str]) -> Iterator[list[str]]:
    """Append the message of every HiltimeWarning raised inside the block to ``into``.

    Each distinct message is kept (and re-issued) once; other warnings are re-issued as
    they were.  The warnings are re-issued even when the block raises.
    """
    records: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                yield into
            finally:
                records = list(caught or [])
    finally:
        _reissue(records, into)


def _reissue(records: list[warnings.WarningMessage], into: list[str]) -> None:
    seen = set(into)
    for w in records:
        if issubclass(w.category, HiltimeWarning):
            msg = str(w.message)
            if msg in seen:
                continue
            seen.add(msg)
            into.append(msg)
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
