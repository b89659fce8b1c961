"""The Python API's calls checked as argparse checks a command line (light: standard library only).

A misspelt keyword to :func:`hiltime.analyze` (``scope_chanel=...``) raises an
:class:`~hiltime.errors.OptionError` (a ``TypeError`` and a ``HiltimeError``) in one line that
names it, the close match and the allowed keywords, as ``hiltime analyze --scope-chanel`` is
answered with "did you mean"; a notebook user gets the same words as a shell user.

Examples
--------
>>> @check_keywords()
... def f(path: str, *, seed: int = 1, rounds: int = 10) -> int:
...     return seed
>>> f("x", sede=2)
Traceback (most recent call last):
hiltime.errors.OptionError: f(): unknown keyword 'sede' (did you mean 'seed'?); allowed: path, seed, rounds
"""

from __future__ import annotations

import difflib
import functools
import inspect
from collections.abc import Callable
from typing import ParamSpec, TypeVar

from .errors import OptionError

__all__ = ["check_keywords", "unknown_keyword"]

P = ParamSpec("P")
R = TypeVar("R")
_NAMED = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)


def unknown_keyword(where: str, name: str, allowed: tuple[str, ...]) -> OptionError:
    """The error for ``name``, not one of ``allowed`` (with the closest allowed name, if one is close)."""
    close = difflib.get_close_matches(name, allowed, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return OptionError(f"{where}: unknown keyword {name!r}{hint}; allowed: {', '.join(allowed)}")


def check_keywords(*extra: str) -> Callable[[Callable[P, R]], Callable[P, R]]:
    """Decorate an API function: a call it cannot take raises :class:`OptionError` before any work.

    ``extra`` names the keywords a ``**options`` parameter takes (they are allowed, any other is not)."""

    def decorate(func: Callable[P, R]) -> Callable[P, R]:
        sig = inspect.signature(func)
        allowed = tuple(p.name for p in sig.parameters.values() if p.kind in _NAMED) + extra
        # a **options without its names listed takes any keyword: only the call's shape is checked
        names_checked = bool(extra) or not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
        where = f"{func.__name__}()"

        @functools.wraps(func)
        def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
            for name in kwargs:
                if names_checked and name not in allowed:
                    raise unknown_keyword(where, name, allowed)
            try:
                sig.bind(*args, **kwargs)
            except TypeError as exc:
                raise OptionError(f"{where}: {exc}") from None
            return func(*args, **kwargs)

        return wrapper

    return decorate
