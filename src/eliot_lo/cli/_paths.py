"""Up-front checks of the output paths of the ``eliot`` commands.

Every command checks its ``--json`` / ``--plots`` / ``--out`` / ``-o`` paths before any
work, so a typo in an output path costs nothing: no benchmark runs for minutes only to fail
at writing its JSON. The checks are the ones the file system would make later: the path
must not be of the wrong kind (a folder where a file goes, a file where a folder goes), and
its nearest existing ancestor must be a folder we can create entries in (the missing ones
are created). That is tried, not guessed from permission bits: a hidden probe folder is made
and removed again, so ``/proc``, read-only mounts and root's unlimited ``os.access`` are
caught too. Every message names the user's path.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from eliot_lo.errors import EliotError

__all__ = ["check_output_dir", "check_output_file"]


def _check_parent(path: Path, option: str) -> None:
    """The nearest existing ancestor of ``path`` must be a folder we can write into."""
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise EliotError(f"{option}: {parent} is not a folder", path=path)
    _probe(parent, path, option)


def _probe(folder: Path, path: Path, option: str) -> None:
    """Create and remove a hidden folder in ``folder``; raise naming ``path`` if that fails."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".eliot-probe-", dir=folder))
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise EliotError(f"{option}: cannot write in {folder} ({reason})", path=path) from None


def check_output_file(path: str | Path | None, option: str = "output") -> Path | None:
    """Raise :class:`EliotError` when the file ``path`` could not be written (``None`` passes)."""
    if path is None:
        return None
    path = Path(path)
    if path.is_dir():
        raise EliotError(f"{option}: is a folder, expected a file name", path=path)
    _check_parent(path, option)
    return path


def check_output_dir(path: str | Path | None, option: str = "output", *, overwrite: bool = True) -> Path | None:
    """Raise :class:`EliotError` when the folder ``path`` could not be created or written.

    ``overwrite=False`` also refuses an existing non-empty folder (its content would be
    replaced).
    """
    if path is None:
        return None
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise EliotError(f"{option}: exists and is not a folder", path=path)
    if path.is_dir():
        _probe(path, path, option)
        if not overwrite and any(path.iterdir()):
            raise EliotError(f"{option}: folder is not empty; pass --overwrite to replace it", path=path)
    _check_parent(path, option)
    return path
