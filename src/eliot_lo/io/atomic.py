"""Atomic file and folder writes: nothing half-written, permissions as the umask says.

Every writer of eliot-lo goes through these: a temporary file (or folder) is made next to
the destination and renamed onto it with ``os.replace`` only once it is complete, so a crash
or a bad input never leaves a truncated file behind. ``tempfile`` creates private files
(0600) and folders (0700); the results are then given the permissions a plain ``open`` /
``mkdir`` would have (0666 / 0777 minus the umask), so shared datasets stay readable.

An ``OSError`` while writing names the destination the caller asked for, never the hidden
temporary file or folder (which the user has never heard of).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_open", "atomic_write_bytes", "atomic_write_text", "current_umask", "make_temp_dir", "replace_dir"]


def current_umask() -> int:
    """The process umask (read without changing it for longer than two calls)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def _naming(path: Path) -> Iterator[None]:
    """Re-raise an ``OSError`` about a hidden temporary name as one about ``path``."""
    try:
        yield
    except OSError as exc:
        name = Path(str(exc.filename)).name if exc.filename is not None else ""
        if exc.filename is None or not name.startswith("."):
            raise
        raise type(exc)(exc.errno, exc.strerror, str(path)) from exc


@contextlib.contextmanager
def atomic_open(path: str | Path, *, fsync: bool = False) -> Iterator[BinaryIO]:
    """Open a temporary binary file that replaces ``path`` when the ``with`` block succeeds.

    Creates the parent folder. On any exception the temporary file is removed and ``path`` is
    left as it was. ``fsync``: flush to disk before the rename (checkpoints).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _naming(path):
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            if fsync:
                with _naming(path):
                    fh.flush()
                    os.fsync(fh.fileno())
        with _naming(path):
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

    Fill it, then ``os.replace`` it onto the destination folder ``dest`` (named in errors;
    default ``parent``).
    """
    with _naming(Path(parent) if dest is None else Path(dest)):
        tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, 0o777 & ~current_umask())
    return tmp


def replace_dir(src: str | Path, dest: str | Path) -> Path:
    """Move the finished folder ``src`` onto ``dest``, replacing what was there.

    The old ``dest`` (if any) is first moved aside, then ``src`` renamed into place; if that
    rename fails the old folder is put back. The old content is deleted only at the end.
    ``src`` and ``dest`` must be on the same file system (make ``src`` with
    :func:`make_temp_dir` in ``dest``'s parent).
    """
    src, dest = Path(src), Path(dest)
    if not dest.exists():
        with _naming(dest):
            os.replace(src, dest)
        return dest
    old = make_temp_dir(dest.parent, f".{dest.name}.old-", dest=dest)
    with _naming(dest):
        os.replace(dest, old / dest.name)
    try:
        with _naming(dest):
            os.replace(src, dest)
    except OSError:
        os.replace(old / dest.name, dest)  # put the old folder back
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)
    return dest
