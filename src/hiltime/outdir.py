"""Output files: never overwritten silently, never written through a symlink, never half-written.

Every output of every command goes through this module:

* :func:`check_output_path` refuses what must not be replaced: an existing file
  without ``--force``, an existing symbolic link without ``--force`` (with it,
  the *link* is replaced, its target is never touched), a directory, a device or
  FIFO, a parent that is not a writable directory.
* :func:`atomic_path` / :func:`atomic_write_text` / :func:`atomic_write_bytes`
  write one file: into a new temporary file in the destination directory, moved
  into place with :func:`os.replace` once it is complete.  A failure or Ctrl-C
  removes the temporary file; the old file (if any) stays as it was.
* :class:`Outputs` does the same for all outputs of one run together: each is
  written to its own temporary file and all are moved into place at the end
  (:meth:`Outputs.commit`), so an interrupted or failed run leaves none of them.
  Two outputs on one path are refused.

Examples
--------
>>> import tempfile
>>> d = Path(tempfile.mkdtemp())
>>> with Outputs(force=False) as outs:
...     tmp = outs.add(d / "a.json", "--json")
...     _ = tmp.write_text("{}")
>>> (d / "a.json").read_text(), sorted(p.name for p in d.iterdir())
('{}', ['a.json'])
"""

from __future__ import annotations

import os
import re
import signal
import stat
import sys
import tempfile
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any

from .errors import HiltimeError, OutputError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Prefix of the temporary files beside an output, followed by the writer's pid and "-"
#: (hidden; removed on failure or Ctrl-C, and by :func:`remove_stale_temps` after a SIGKILL).
TEMP_PREFIX = ".hiltime-"
_TEMP_NAME = re.compile(re.escape(TEMP_PREFIX) + r"(\d+)-.+")


def _why(exc: OSError) -> str:
    return " ".join((exc.strerror or str(exc)).split())  # one line, whatever the library said


def _what(p: Path) -> str:
    """What a path that is not a directory is (for the error line)."""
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


def _ensure_parent(p: Path) -> Path:
    parent = p.parent if str(p.parent) else Path(".")
    _check_dirs_on_the_way(parent, p)
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{parent}: cannot create directory: {_why(exc)}") from None
    if not parent.is_dir():
        raise OutputError(f"{parent}: is a file, not a directory (cannot hold {p.name})")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{parent}: directory is not writable")
    return parent


def check_output_path(path: str | Path, force: bool) -> Path:
    """Check that ``path`` may be (re)placed by a new output file; returns it as a Path.

    Refused (:class:`OutputError`, one line): an existing file or symbolic link
    (dangling or not) unless ``force``; a directory, FIFO, socket or device
    (always: ``os.replace`` would remove it); a parent that is not a writable
    directory.  A missing parent is created.

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> (d / "x").symlink_to("/nonexistent")
    >>> check_output_path(d / "x", force=False)
    Traceback (most recent call last):
    hiltime.errors.OutputError: .../x: is a symbolic link (refused: give --force to replace the link itself; its target is never written)
    """
    p = Path(path)
    if str(p) in ("", "."):
        raise OutputError(f"{str(path)!r}: not a file name")
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        _check_dirs_on_the_way(p.parent, p)
        raise OutputError(f"{p}: a parent is a file, not a directory") from None
    except OSError as exc:
        raise OutputError(f"{p}: cannot check: {_why(exc)}") from None
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            if not force:
                raise OutputError(f"{p}: is a symbolic link (refused: give --force to replace the link itself; "
                                  "its target is never written)")
        elif stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{p}: is a directory, not an output file")
        elif not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{p}: exists and is not a regular file (a device, FIFO or socket): refused")
        elif not force:
            raise OutputError(f"{p}: already exists (use --force to overwrite)")
    _ensure_parent(p)
    return p


def check_output_file(path: str | Path, force: bool) -> Path:
    """Check that a single output file may be written (see :func:`check_output_path`)."""
    return check_output_path(path, force)


def prepare_output_dir(path: str | Path, files: Iterable[str], force: bool) -> Path:
    """Create ``path`` if needed and check each of ``files`` in it with :func:`check_output_path`.

    Raises :class:`OutputError` naming the first file that would be
    overwritten (unless ``force``) or that is a symlink, or why the directory
    cannot be written.
    """
    out = Path(path)
    _check_dirs_on_the_way(out, out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except NotADirectoryError:
        raise OutputError(f"{out}: cannot create directory: a parent is a file, not a directory") from None
    except OSError as exc:
        raise OutputError(f"{out}: cannot create directory: {_why(exc)}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: directory is not writable")
    for name in files:
        check_output_path(out / name, force)
    return out


def _file_mode() -> int:
    """0666 minus the umask: the mode ``open(..., "w")`` would have given."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def _new_temp(final: Path, cannot: str = "cannot write") -> Path:
    """A new empty file beside ``final``, with a hidden name that keeps its suffix.

    The first time a run writes into a directory, the temporary files that killed runs left
    there are removed (:func:`sweep_stale_temps`).
    """
    parent = final.parent if str(final.parent) else Path(".")
    sweep_stale_temps(parent)
    try:
        fd, name = tempfile.mkstemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", suffix=f"-{final.name}", dir=parent)
    except OSError as exc:
        raise OutputError(f"{final}: {cannot}: {_why(exc)}") from None
    _LIVE_TEMPS.add(Path(name))
    try:
        os.fchmod(fd, _file_mode())
    finally:
        os.close(fd)
    return Path(name)


#: This process's temporary files not yet moved into place or removed: :func:`abort_pending`
#: removes what a Ctrl-C left of them (one landing in ``contextlib``'s ``__enter__`` of
#: :func:`atomic_path`, after the file was made and before the ``with`` block, left the file:
#: its cleanup never runs).
_LIVE_TEMPS: set[Path] = set()


def _started_after(pid: int, mtime: float) -> bool:
    """Did the live process ``pid`` start after ``mtime`` (so it is not the file's writer: the
    pid was reused)?  False where /proc cannot tell."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/stat") as fh:
            btime = next(int(x.split()[1]) for x in fh if x.startswith("btime "))
    except (OSError, ValueError, IndexError, StopIteration):
        return False
    return btime + start_ticks / os.sysconf("SC_CLK_TCK") > mtime + 2.0  # btime is whole seconds


def remove_stale_temps(directory: str | Path) -> list[str]:
    """Remove hiltime's temporary files in ``directory`` whose writing process no longer exists.

    Only a run killed with SIGKILL (or a crash of the machine) leaves them.  A file whose
    pid belongs to a live process is kept, unless that process started after the file was
    last written (the pid was reused).  Returns the paths removed.
    """
    removed: list[str] = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for e in entries:
        m = _TEMP_NAME.fullmatch(e.name)
        if m is None or not e.is_file(follow_symlinks=False):
            continue
        pid = int(m.group(1))
        try:
            os.kill(pid, 0)
            alive = True
        except ProcessLookupError:
            alive = False
        except (PermissionError, OverflowError):
            alive = True  # another user's process (or no such pid possible): leave it
        try:
            mtime = e.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        if alive and (pid == os.getpid() or not _started_after(pid, mtime)):
            continue
        _unlink(Path(e.path))
        if not os.path.lexists(e.path):
            removed.append(e.path)
    return removed


#: Directories already swept by this process (see :func:`sweep_stale_temps`).
_SWEPT: set[str] = set()


def sweep_stale_temps(directory: str | Path) -> list[str]:
    """:func:`remove_stale_temps`, once per directory and process, with a note on stderr.

    Called before the first temporary file of a run is created in ``directory``, so that the
    leftovers of a run killed with SIGKILL go with the next run that writes there.
    """
    key = os.path.realpath(directory)
    if key in _SWEPT:
        return []
    _SWEPT.add(key)
    removed = remove_stale_temps(directory)
    if removed:
        names = ", ".join(Path(r).name for r in removed[:3]) + (f" and {len(removed) - 3} more" if len(removed) > 3 else "")
        print(f"hiltime: note: {directory}: removed {len(removed)} temporary file(s) left by killed runs "
              f"(their process no longer exists): {names}", file=sys.stderr)
    return removed


def _sync(path: Path) -> None:
    """fsync a finished temporary file, so that a full disk shows now, not after the replace."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    except OSError:
        pass  # nothing more to do: it is a hidden temporary file
    _LIVE_TEMPS.discard(path)


def _replace(tmp: Path, final: Path) -> None:
    """``os.replace``, and ``tmp`` is no longer this process's temporary file."""
    os.replace(tmp, final)
    _LIVE_TEMPS.discard(tmp)


@contextmanager
def _sigint_deferred(redeliver: bool = True) -> Iterator[list[int]]:
    """Hold Ctrl-C for a few system calls (a replace, a registration).

    A SIGINT that arrives meanwhile is noted in the yielded list and, with
    ``redeliver``, raised again once the block is done (so it is never lost).
    """
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    old = signal.getsignal(signal.SIGINT)

    def _note(signum: int, frame: FrameType | None) -> None:
        got.append(signum)

    try:
        signal.signal(signal.SIGINT, _note)
    except (ValueError, OSError):  # not the main interpreter
        yield got
        return
    try:
        yield got
    finally:
        signal.signal(signal.SIGINT, old)
    if got and redeliver:
        signal.raise_signal(signal.SIGINT)


def _rewrite(exc: BaseException, tmp: Path, final: Path) -> str:
    return str(exc).replace(str(tmp), str(final))


@contextmanager
def atomic_path(path: str | os.PathLike[str], force: bool = True, what: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success move it onto ``path``.

    For writers that take a path (pyarrow, matplotlib, ``PdfPages``).  The
    temporary file exists (empty) and keeps ``path``'s suffix.  On any
    exception (including ``KeyboardInterrupt``) it is removed and ``path`` is
    untouched; an ``OSError`` becomes an :class:`OutputError` naming ``path``.
    A symbolic link at ``path`` is replaced, never written through; with
    ``force=False`` an existing file or link is refused first.  ``what``
    names the output in error messages ("cannot write report: ...").

    Examples
    --------
    >>> import tempfile
    >>> p = Path(tempfile.mkdtemp()) / "r.txt"
    >>> with atomic_path(p) as tmp:
    ...     _ = tmp.write_text("done")
    >>> p.read_text()
    'done'
    """
    final = Path(path)
    if not force:
        check_output_path(final, force=False)
    else:
        _refuse_unreplaceable(final)
    cannot = f"cannot write {what}".rstrip()
    tmp = _new_temp(final, cannot)
    try:
        yield tmp
        _sync(tmp)
    except HiltimeError as exc:
        _unlink(tmp)
        if str(tmp) in str(exc):
            raise type(exc)(_rewrite(exc, tmp, final)) from None
        raise
    except OSError as exc:
        _unlink(tmp)
        raise OutputError(f"{final}: {cannot}: {_why(exc)}") from None
    except BaseException:
        _unlink(tmp)
        raise
    with _sigint_deferred():
        try:
            _replace(tmp, final)
        except OSError as exc:
            _unlink(tmp)
            raise OutputError(f"{final}: {cannot}: {_why(exc)}") from None


def _refuse_unreplaceable(final: Path) -> None:
    """Even with force: never replace a directory, device or FIFO with a file."""
    try:
        st = os.lstat(final)
    except OSError:
        return
    if stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{final}: is a directory, not an output file")
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISLNK(st.st_mode)):
        raise OutputError(f"{final}: exists and is not a regular file (a device, FIFO or socket): refused")


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, force: bool = True, what: str = "") -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); returns the path."""
    p = Path(path)
    with atomic_path(p, force=force, what=what) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return p


def atomic_write_text(
    path: str | os.PathLike[str], text: str, force: bool = True, encoding: str = "utf-8", what: str = ""
) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`); returns the path."""
    return atomic_write_bytes(path, text.encode(encoding), force=force, what=what)


#: Runs whose outputs are staged but neither committed nor aborted (see :func:`abort_pending`).
_PENDING: set[Outputs] = set()  # strong references: a dropped traceback must not drop a run


def abort_pending() -> None:
    """Remove the temporary files of every run not committed: the CLI calls this on its way out,
    so an interrupt that lands between staging and the ``with`` block leaves nothing either."""
    for outs in list(_PENDING):
        outs.abort()
    for tmp in list(_LIVE_TEMPS):
        _unlink(tmp)


class Outputs:
    """All the output files of one run: written aside, moved into place together at the end.

    :meth:`add` checks a path (:func:`check_output_path`; a path given twice is
    refused, naming both options) and returns a temporary file beside it to
    write to.  Leaving the ``with`` block normally commits (every temporary file
    is moved onto its output with :func:`os.replace`, Ctrl-C held meanwhile);
    leaving it with an exception (a failure, ``KeyboardInterrupt``) removes every
    temporary file, so no output of the run appears and old files stay intact.
    ``OSError`` raised inside the block becomes an :class:`OutputError`.

    Parameters
    ----------
    force : bool
        Replace existing files (and symbolic links: the link, never its target).
    """

    def __init__(self, force: bool = False) -> None:
        self.force = force
        self._staged: list[tuple[Path, Path, str]] = []  # (final, temp, option)
        self._keys: dict[tuple[str, str], str] = {}
        self.committed = False

    def check(self, path: str | Path, option: str = "output") -> Path:
        """Check ``path`` (see :meth:`add`) without staging it."""
        p = check_output_path(path, self.force)
        parent = p.parent if str(p.parent) else Path(".")
        key = (os.path.realpath(parent), p.name)
        if key in self._keys:
            raise OutputError(f"{p}: given for both {self._keys[key]} and {option}: each output needs its own path")
        self._keys[key] = option
        return p

    def add(self, path: str | Path, option: str = "output", temp: str | Path | None = None) -> Path:
        """Register output ``path`` and return the temporary file to write it to.

        ``temp``: a file elsewhere on the same file system that will be moved
        into place instead (e.g. one written by tcpdump in a private directory).
        """
        try:
            p = self.check(path, option)
            with _sigint_deferred():  # a temporary file is never created without being registered
                tmp = Path(temp) if temp is not None else _new_temp(p)
                self._staged.append((p, tmp, option))
                _PENDING.add(self)
        except BaseException:
            self.abort()  # a refused output: the caller never enters the block, so clean up here
            raise
        return tmp

    def temp(self, path: str | Path) -> Path:
        """The temporary file staged for output ``path``."""
        p = Path(path)
        for final, tmp, _ in self._staged:
            if final == p:
                return tmp
        raise KeyError(str(path))

    @property
    def paths(self) -> list[Path]:
        """The outputs, in the order they were added."""
        return [final for final, _, _ in self._staged]

    def commit(self) -> list[Path]:
        """Move every staged file into place; returns the outputs written.

        Ctrl-C is held meanwhile: one that came before the first move aborts the
        run (no output); one during the moves is dropped, the run being complete.
        """
        with _sigint_deferred(redeliver=False) as got:
            try:
                for _, tmp, _ in self._staged:
                    if os.path.lexists(tmp):
                        _sync(tmp)
            except OSError as exc:
                self.abort()
                raise OutputError(f"{self._staged[0][0]}: cannot write: {_why(exc)}") from None
            if got:  # Ctrl-C before anything was moved: the run did not finish
                self.abort()
                raise KeyboardInterrupt
            done = []
            for final, tmp, _ in self._staged:
                if not os.path.lexists(tmp):
                    continue  # an optional output the run did not produce
                try:
                    _replace(tmp, final)
                except OSError as exc:
                    self.abort()
                    raise OutputError(f"{final}: cannot write: {_why(exc)}") from None
                done.append(final)
        self.committed = True
        _PENDING.discard(self)
        return done

    def abort(self) -> None:
        """Remove every temporary file that was not moved into place."""
        with _sigint_deferred(redeliver=False):  # already unwinding
            for _, tmp, _ in self._staged:
                _unlink(tmp)
        _PENDING.discard(self)

    def __enter__(self) -> Outputs:
        return self

    def __exit__(self, et: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if exc is None:
            self.commit()
            return
        self.abort()
        if isinstance(exc, HiltimeError):
            msg = str(exc)
            for final, tmp, _ in self._staged:
                msg = msg.replace(str(tmp), str(final))
            if msg != str(exc):
                raise type(exc)(msg) from None
            return
        if isinstance(exc, OSError):
            raise OutputError(self._describe(exc)) from None

    def _describe(self, exc: OSError) -> str:
        name = exc.filename if isinstance(exc.filename, str) else None
        for final, tmp, _ in self._staged:
            if name is not None and os.path.abspath(name) == os.path.abspath(tmp):
                return f"{final}: cannot write: {_why(exc)}"
        if name is not None:
            return f"{name}: {_why(exc)}"
        where = ", ".join(str(f) for f in self.paths) or "output"
        return f"{where}: cannot write: {_why(exc)}"


def save_figure(fig: Figure, path: str | Path, **kwargs: Any) -> Path:
    """``fig.savefig(path, **kwargs)``, atomically (the format comes from ``path``'s suffix)."""
    p = Path(path)
    with atomic_path(p) as tmp:
        kwargs.setdefault("format", p.suffix.lstrip(".") or None)
        fig.savefig(tmp, **kwargs)
    return p
