"""Ctrl-C that lands inside a compiled kernel's Python callback, surfaced as what it is.

numba's dispatcher calls back into Python (``_numba_unpickle`` when a kernel that returns arrays
is called, the compiler through llvmlite).  A KeyboardInterrupt raised there comes out as a
``SystemError`` ("returned a result with an exception set") chained to the KeyboardInterrupt,
so ``except KeyboardInterrupt`` (the CLI's, a notebook's) does not see it and the user gets a
traceback for pressing Ctrl-C.  :func:`interruptible` turns it back into a KeyboardInterrupt.

Examples
--------
>>> @interruptible
... def kernel_call() -> None:
...     try:
...         raise KeyboardInterrupt
...     except KeyboardInterrupt as exc:
...         raise SystemError("returned a result with an exception set") from exc
>>> try:
...     kernel_call()
... except KeyboardInterrupt:
...     print("interrupted")
interrupted
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")


def interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` is, or was caused by, a KeyboardInterrupt (through its chain)."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def interruptible(func: Callable[P, R]) -> Callable[P, R]:
    """Decorate a function that calls compiled kernels: a Ctrl-C inside them is a KeyboardInterrupt."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except SystemError as exc:
            if interrupted(exc):
                raise KeyboardInterrupt from exc
            raise

    return wrapper


__all__ = ["interruptible", "interrupted"]
