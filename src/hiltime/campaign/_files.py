"""Campaign outputs, written through :mod:`hiltime.outdir`'s atomic writer.

A campaign directory is rewritten on purpose (a rerun resumes it and refreshes
``runs.parquet`` and the reports), so an existing regular file there is replaced; a
symbolic link is refused unless ``force`` (and then the link itself is replaced, never
the file it points to), as is anything that is not a regular file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..outdir import atomic_path, check_output_path


def check_target(path: Path, force: bool) -> None:
    """Refuse a target that is a symlink (without ``force``), a directory, device or FIFO."""
    if path.is_symlink() and not force:
        check_output_path(path, force=False)  # raises the shared one-line message
    if path.exists() or path.is_symlink():
        check_output_path(path, force=True)  # a directory, device or FIFO: always refused


def write_atomic(path: str | Path, write: Callable[[Path], object], force: bool = False) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then move it onto ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> write_atomic(d / "a.txt", lambda p: p.write_text("hi")).read_text()
    'hi'
    """
    p = Path(path)
    check_target(p, force)
    with atomic_path(p, force=True) as tmp:
        write(tmp)
    return p


def write_text_atomic(path: str | Path, text: str, force: bool = False) -> Path:
    """:func:`write_atomic` for a text (UTF-8)."""
    return write_atomic(path, lambda t: t.write_text(text, encoding="utf-8"), force)
