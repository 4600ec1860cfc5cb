"""Atomic file and folder writes: nothing half-written, permissions as the umask says.

Every writer of eliot-lo goes through these: a temporary file (or folder) is made next to
the destination and renamed onto it with ``os.replace`` only once it is complete, so a crash
or a bad input never leaves a truncated file behind. ``tempfile`` creates private files
(0600) and folders (0700); the results are then given the permissions a plain ``open`` /
``mkdir`` would have (0666 / 0777 minus the umask), so shared datasets stay readable.

An ``OSError`` while writing names the destination the caller asked for, never the hidden
temporary file or folder (which the user has never heard of).

Interrupts. The ``eliot`` command line reports SIGINT / SIGTERM through
:func:`record_signal`; from then on every commit (the final rename of :func:`atomic_open`
and :func:`replace_dir`) raises ``KeyboardInterrupt`` instead of making anything visible,
even when the interrupted code swallowed the first exception (trimesh catches
``BaseException`` while it imports; matplotlib ignores one raised in a callback). A signal
that arrives during a commit is held until the commit is complete or undone, so it never
leaves a folder half-swapped. :func:`reset_signals` forgets them (a new command).

Temporary names carry the writer's process id (``.NAME.tmp-PID-*``, ``.NAME.old-PID-*``):
:func:`remove_stale` deletes those of processes that no longer run (a SIGKILL'ed run) and
never the folder of a run still going.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from eliot_lo.errors import EliotError

__all__ = [
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_not_interrupted",
    "commit",
    "current_umask",
    "make_temp_dir",
    "record_signal",
    "remove_stale",
    "replace_dir",
    "reset_signals",
    "signals_received",
    "Staging",
]

_received: list[int] = []  # the signals reported by record_signal, in order
_committing = 0  # > 0 while a commit runs: a signal handler must not raise then


def record_signal(signum: int) -> bool:
    """Note that ``signum`` arrived. Returns whether the signal handler should raise now:
    ``False`` while a commit is running (it raises once the commit is complete or undone)."""
    _received.append(int(signum))
    return _committing == 0


def signals_received() -> list[int]:
    """The signals noted by :func:`record_signal` since :func:`reset_signals` (the list itself)."""
    return _received


def reset_signals() -> None:
    """Forget the signals noted so far (a new command starts)."""
    _received.clear()


def check_not_interrupted() -> None:
    """Raise ``KeyboardInterrupt`` when a signal was noted: nothing may be committed after it."""
    if _received:
        raise KeyboardInterrupt(f"signal {_received[0]} received: nothing committed")


@contextlib.contextmanager
def commit() -> Iterator[None]:
    """The block that makes a result visible: refused (``KeyboardInterrupt``) after a signal;
    a signal arriving inside is held until the outermost block ends, then raised."""
    global _committing
    if _committing == 0:
        check_not_interrupted()
    _committing += 1
    try:
        yield
    finally:
        _committing -= 1
    if _committing == 0:
        check_not_interrupted()


_TEMP_PID = re.compile(r"\.(?:tmp|old)-(\d+)-")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale(dest: str | Path) -> None:
    """Delete the hidden temporaries of ``dest`` (``.NAME.tmp-PID-*``, ``.NAME.old-PID-*``
    beside it) left by processes that no longer run; those of live processes stay."""
    dest = Path(dest)
    parent = dest.parent
    if not parent.is_dir():
        return
    prefix = f".{dest.name}."
    for p in parent.iterdir():
        if not p.name.startswith(prefix):
            continue
        m = _TEMP_PID.match(p.name, len(prefix) - 1)
        if m is None or _alive(int(m.group(1))):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def current_umask() -> int:
    """The process umask (read without changing it for longer than two calls)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


_TEMP_DIRS: dict[Path, Path] = {}  # temporary folder -> the destination it becomes


def _shown(path: Path) -> Path:
    """``path`` as the user will know it: inside a temporary folder, its place in the destination."""
    for tmp, dest in _TEMP_DIRS.items():
        if path.is_relative_to(tmp):
            return dest / path.relative_to(tmp)
    return path


@contextlib.contextmanager
def _naming(path: Path) -> Iterator[None]:
    """Re-raise an ``OSError`` about a hidden temporary name, or about no file at all (a full
    disk), as one about ``path`` (where it becomes visible, see :func:`_shown`)."""
    try:
        yield
    except OSError as exc:
        name = Path(str(exc.filename)).name if exc.filename is not None else ""
        if exc.filename is not None and not name.startswith("."):
            raise
        raise type(exc)(exc.errno, exc.strerror or str(exc), str(_shown(path))) from exc


@contextlib.contextmanager
def atomic_open(path: str | Path, *, fsync: bool = False) -> Iterator[BinaryIO]:
    """Open a temporary binary file that replaces ``path`` when the ``with`` block succeeds.

    Creates the parent folder. On any exception the temporary file is removed and ``path`` is
    left as it was. ``fsync``: flush to disk before the rename (checkpoints).
    """
    path = Path(path)
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-{os.getpid()}-", suffix=".tmp")
    try:
        with _naming(path), os.fdopen(fd, "wb") as fh:
            yield fh
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        with _naming(path), commit():
            os.chmod(tmp, 0o666 & ~current_umask())
            os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def make_temp_dir(parent: str | Path, prefix: str, *, dest: str | Path | None = None) -> Path:
    """A new hidden temporary folder in ``parent`` with the umask's permissions.

    Its name is ``prefix`` + this process's id + a random part (see :func:`remove_stale`).
    Fill it, then move it onto the destination folder ``dest`` (named in errors; default
    ``parent``) with :func:`replace_dir`.
    """
    with _naming(Path(parent) if dest is None else Path(dest)):
        tmp = Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-", dir=parent))
    os.chmod(tmp, 0o777 & ~current_umask())
    if dest is not None:
        _TEMP_DIRS[tmp] = Path(dest)
    return tmp


def _not_empty(exc: OSError) -> bool:
    return exc.errno in (errno.ENOTEMPTY, errno.EEXIST)


def replace_dir(src: str | Path, dest: str | Path, *, overwrite: bool = True) -> Path:
    """Move the finished folder ``src`` onto ``dest`` in one commit (see :func:`commit`).

    A missing or empty ``dest`` is replaced by one rename, which the file system refuses
    when another process filled ``dest`` meanwhile: without ``overwrite`` that is an
    :class:`EliotError` (``dest`` keeps the other run's content, ``src`` is left to the
    caller). With ``overwrite`` a non-empty ``dest`` is first moved aside, then ``src``
    renamed into place; if that fails or is interrupted (any exception, a signal) the old
    folder is put back. The old content is deleted only once the new one is in place.
    ``src`` and ``dest`` must be on the same file system (make ``src`` with
    :func:`make_temp_dir` in ``dest``'s parent).
    """
    src, dest = Path(src), Path(dest)
    with commit():
        check_not_interrupted()  # also inside a caller's commit: nothing of it is visible yet
        try:
            with _naming(dest):
                os.rename(src, dest)
            _TEMP_DIRS.pop(src, None)
            return dest
        except OSError as exc:
            if not _not_empty(exc) or not dest.is_dir():
                raise
            if not overwrite:
                raise EliotError("folder is not empty (written meanwhile?); pass --overwrite to replace it",
                                 path=dest) from None
        old = make_temp_dir(dest.parent, f".{dest.name}.old-", dest=dest)
        aside = old / dest.name
        try:
            with _naming(dest):
                os.rename(dest, aside)
            try:
                check_not_interrupted()  # a signal since the commit began: undo the move aside
                with _naming(dest):
                    os.rename(src, dest)
                _TEMP_DIRS.pop(src, None)
            except BaseException:
                os.rename(aside, dest)  # put the old folder back
                raise
        finally:  # the old content once the new one is in place, never one not put back
            if not (aside.exists() and src.exists()):  # both there: the put-back failed
                shutil.rmtree(old, ignore_errors=True)
    return dest


class Staging:
    """Several outputs written under temporary names, made visible together by :meth:`commit`.

    :meth:`file` and :meth:`folder` return where to write each destination. The folders this
    creates to hold them (missing parents) are removed again when nothing is committed.
    Use as a context manager: on any exception (or a signal) every temporary is removed and
    no destination changes; :meth:`commit` (one :func:`commit` block) renames them all.
    A new or empty destination folder is replaced whole; the files of a non-empty one are
    added to it (a file of the same name replaced), the rest of it kept. Stale temporaries
    of a destination (:func:`remove_stale`) are removed first.
    """

    def __init__(self) -> None:
        self._moves: list[tuple[Path, Path, bool]] = []  # (temporary, destination, whole folder)
        self._temps: list[Path] = []
        self._made: list[Path] = []

    def _mkdirs(self, folder: Path) -> None:
        missing = [p for p in (folder, *folder.parents) if not p.exists()]
        with _naming(folder):
            folder.mkdir(parents=True, exist_ok=True)
        self._made.extend(missing)  # deepest first

    def file(self, dest: str | Path) -> Path:
        """The temporary file to write instead of ``dest``."""
        dest = Path(dest)
        self._mkdirs(dest.parent)
        remove_stale(dest)
        tmp = make_temp_dir(dest.parent, f".{dest.name}.tmp-", dest=dest.parent)
        self._temps.append(tmp)
        self._moves.append((tmp / dest.name, dest, False))
        return tmp / dest.name

    def folder(self, dest: str | Path) -> Path:
        """The temporary folder to fill instead of ``dest``."""
        dest = Path(dest)
        whole = not dest.is_dir() or not any(dest.iterdir())
        parent = dest.parent if whole else dest
        self._mkdirs(parent)
        remove_stale(parent / dest.name)
        tmp = make_temp_dir(parent, f".{dest.name}.tmp-", dest=dest)
        self._temps.append(tmp)
        self._moves.append((tmp, dest, whole))
        return tmp

    def commit(self) -> None:
        """Make every destination visible (refused after a signal: nothing changes)."""
        with commit():
            check_not_interrupted()
            for tmp, dest, whole in self._moves:
                if whole:
                    replace_dir(tmp, dest)
                elif tmp.is_dir():  # files added to a folder that holds others
                    for p in sorted(tmp.iterdir()):
                        with _naming(dest / p.name):
                            os.replace(p, dest / p.name)
                else:
                    with _naming(dest):
                        os.replace(tmp, dest)
            self._made.clear()

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc) -> None:
        for tmp in self._temps:
            shutil.rmtree(tmp, ignore_errors=True)
            _TEMP_DIRS.pop(tmp, None)
        for folder in self._made:  # only folders this made for outputs never committed
            with contextlib.suppress(OSError):
                folder.rmdir()
