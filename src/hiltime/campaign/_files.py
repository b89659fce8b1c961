"""Atomic output files for campaigns: a temp file beside the target, then ``os.replace``.

A reader of ``C/runs.parquet`` (or an interrupted campaign) never sees half a file, and
an output path that is a symbolic link is refused unless ``force`` (and then the link
itself is replaced, never the file it points to).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from ..errors import OutputError


def check_target(path: Path, force: bool) -> None:
    """Refuse a target that is a symlink or a directory (a symlink only without ``force``)."""
    if path.is_symlink() and not force:
        raise OutputError(f"{path}: is a symbolic link; refusing to write through it (use --force to replace the link)")
    if path.is_dir() and not path.is_symlink():
        raise OutputError(f"{path}: is a directory")


def write_atomic(path: str | Path, write: Callable[[Path], object], force: bool = False) -> Path:
    """Call ``write(tmp)`` on a temp file in ``path``'s directory, then move it onto ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> write_atomic(d / "a.txt", lambda p: p.write_text("hi")).read_text()
    'hi'
    """
    p = Path(path)
    check_target(p, force)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


def write_text_atomic(path: str | Path, text: str, force: bool = False) -> Path:
    """:func:`write_atomic` for a text (UTF-8)."""
    return write_atomic(path, lambda t: t.write_text(text, encoding="utf-8"), force)
