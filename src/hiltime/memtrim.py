"""Give freed memory back to the operating system (glibc's ``malloc_trim``); fresh memory on small pages.

After a capture table of a few hundred MB is freed, glibc keeps much of it in the
process heap (arrays below its mmap threshold, which grows after each large free),
so the next stage's arrays come on top of it in the peak RSS.  :func:`trim` hands
the free pages back; elsewhere than glibc it does nothing.

:func:`small_pages`: numpy asks for transparent huge pages for every array of 4 MB or
more (``madvise(MADV_HUGEPAGE)``); where the kernel's THP ``defrag`` setting is
``madvise`` (the usual default), a fault on such memory compacts memory to find a
free 2 MB page, right there.  On an idle machine that costs nothing; on a loaded one
it made reading a 100 MB capture cost 0.1 to 0.6 s of system time, from run to run,
against a steady ~0.14 s on ordinary pages (1 M records, ``capinfo``, load 2-5).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import importlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import cache


@cache
def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        fn = ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None
    if fn is not None:
        fn.argtypes = [ctypes.c_size_t]
        fn.restype = ctypes.c_int
    return fn


def trim() -> bool:
    """Release the heap's free pages; True if the C library could.

    Examples
    --------
    >>> trim() in (True, False)
    True
    """
    fn = _malloc_trim()
    return bool(fn(0)) if fn is not None else False


@cache
def _hugepage_setter() -> Callable[[bool], bool] | None:
    """numpy's switch for its huge-page advice (returns the previous setting); None where it has none."""
    try:
        mod = importlib.import_module("numpy._core.multiarray")
    except ImportError:  # numpy 1.x
        mod = importlib.import_module("numpy.core.multiarray")
    fn = getattr(mod, "_set_madvise_hugepage", None)
    return fn if callable(fn) else None


@contextmanager
def small_pages() -> Iterator[None]:
    """numpy's new arrays on ordinary pages while inside (no huge-page advice); as before after.

    The setting is numpy's, for the whole process: a thread allocating meanwhile gets
    small pages too, and two of these overlapping in threads may end with the advice
    back on for the inner one.  Either only changes the cost of faults, never a value.

    Examples
    --------
    >>> with small_pages():
    ...     pass
    """
    setter = _hugepage_setter()
    if setter is None:
        yield
        return
    before = setter(False)
    try:
        yield
    finally:
        setter(before)
