"""Give freed memory back to the operating system (glibc's ``malloc_trim``).

After a capture table of a few hundred MB is freed, glibc keeps much of it in the
process heap (arrays below its mmap threshold, which grows after each large free),
so the next stage's arrays come on top of it in the peak RSS.  :func:`trim` hands
the free pages back; elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Callable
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
