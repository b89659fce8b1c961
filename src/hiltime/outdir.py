"""Output directories that never silently overwrite what a user has."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from .errors import OutputError


def prepare_output_dir(path: str | Path, files: Iterable[str], force: bool) -> Path:
    """Create ``path`` if needed and check that none of ``files`` exists in it.

    Raises :class:`OutputError` naming the first file that would be
    overwritten (unless ``force``), or why the directory cannot be written.
    """
    out = Path(path)
    _check_dirs_on_the_way(out, out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create directory: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: directory is not writable")
    if not force:
        for name in files:
            if (out / name).exists():
                raise OutputError(f"{out / name}: already exists (use --force to overwrite)")
    return out


def check_output_file(path: str | Path, force: bool) -> Path:
    """Check that a single output file may be written."""
    p = Path(path)
    if p.exists() and not force:
        raise OutputError(f"{p}: already exists (use --force to overwrite)")
    parent = p.parent if str(p.parent) else Path(".")
    _check_dirs_on_the_way(parent, p)
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{parent}: cannot create directory: {exc.strerror or exc}") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{parent}: directory is not writable")
    return p


def _what(p: Path) -> str:
    """What a path that is not a directory is (for the error line)."""
    import stat

    mode = p.lstat().st_mode if p.is_symlink() and not p.exists() else p.stat().st_mode
    for test, kind in ((stat.S_ISREG, "a regular file"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a dangling symlink")):
        if test(mode):
            return kind
    return "not a directory"


def _check_dirs_on_the_way(d: Path, target: Path) -> None:
    """Refuse, naming it, a file where ``d`` or one of its parents must be a directory.

    (A file used as a directory made ``os.access`` say "directory is not writable".)
    """
    for a in (d, *d.parents):
        if a.is_dir():
            return
        if a.exists() or a.is_symlink():
            where = "" if a == target else f" (needed as a directory for {target})"
            raise OutputError(f"{a}: is {_what(a)}, not a directory{where}")
