"""Checks of output paths: the one owner of what may be written where.

Every ``eliot`` command checks its ``--json`` / ``--plots`` / ``--out`` / ``-o`` paths
before any work, and :class:`~eliot_lo.odometry.pipeline.OdometryPipeline` checks its
results folder with the same rules for callers of the Python API, so a typo in an output path costs nothing: no benchmark runs for minutes only to fail
at writing its JSON. The checks are the ones the file system would make later: the path
must not be of the wrong kind (a folder where a file goes, a file where a folder goes), and
its nearest existing ancestor must be a folder we can create entries in (the missing ones
are created). That is tried, not guessed from permission bits: a hidden probe folder is made
and removed again, so ``/proc``, read-only mounts and root's unlimited ``os.access`` are
caught too. Every message names the user's path.

Outputs never replace inputs: an output folder may not be an input nor hold one (a
replaced folder is deleted with all it holds), and an output file may not be an input
file (hard links and symlinks included) nor an existing file inside an input folder.
A dangling symlink or a symlink loop as an output path is refused too (the write at the end
would fail).
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from eliot_lo.errors import EliotError

__all__ = ["check_not_input", "check_output_dir", "check_output_file", "dataset_inputs"]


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


Inputs = Iterable[str | Path | None]


def _real(path: str | Path) -> Path:
    return Path(os.path.realpath(path))


def _same(a: Path, b: Path) -> bool:
    if _real(a) == _real(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_not_input(path: str | Path, option: str, inputs: Inputs, *, folder: bool) -> None:
    """Raise :class:`EliotError` when writing ``path`` (a ``folder``, else a file) would
    replace one of ``inputs`` (files or folders; ``None`` entries pass), see the module docs."""
    path = Path(path)
    out = _real(path)
    for given in inputs:
        if given is None:
            continue
        src = Path(given)
        if _same(path, src):
            raise EliotError(f"{option}: is the input {src}; writing it would destroy it", path=path)
        if folder and out in _real(src).parents:
            raise EliotError(f"{option}: holds the input {src}; replacing it would delete it", path=path)
        if not folder and src.is_dir() and path.exists() and _real(src) in out.parents:
            raise EliotError(f"{option}: is a file of the input folder {src}; writing it would destroy it", path=path)


def dataset_inputs(data: str | Path, dataset) -> list[Path | None]:
    """What a command reads of a dataset opened from ``data``: the path given, the dataset's
    folder or file, its first scan file and its ground-truth poses file (when it has one)."""
    scan = dataset.scan_path(0) if len(dataset) else None
    return [Path(data), dataset.path, scan, getattr(dataset, "gt_poses_path", None)]


def _check_link(path: Path, option: str) -> None:
    """A symlink whose target is missing, or a loop, cannot be written through."""
    if not path.is_symlink() or path.exists():
        return
    try:
        path.resolve(strict=True)
    except (RuntimeError, OSError) as exc:  # RuntimeError: a loop (Python < 3.13)
        if isinstance(exc, RuntimeError) or getattr(exc, "errno", None) == errno.ELOOP:
            raise EliotError(f"{option}: is a symlink loop", path=path) from None
    raise EliotError(f"{option}: is a symlink to {os.readlink(path)}, which does not exist", path=path)


def check_output_file(
    path: str | Path | None, option: str = "output", *, inputs: Inputs = (), overwrite: bool = True
) -> Path | None:
    """Raise :class:`EliotError` when the file ``path`` could not be written, or would
    replace one of ``inputs`` (``None`` passes); ``overwrite=False`` also refuses an
    existing file."""
    if path is None:
        return None
    path = Path(path)
    _check_link(path, option)
    check_not_input(path, option, inputs, folder=False)
    if not overwrite and path.is_file():
        raise EliotError(f"{option}: exists; pass --overwrite to replace it", path=path)
    if path.is_dir():
        raise EliotError(f"{option}: is a folder, expected a file name", path=path)
    _check_parent(path, option)
    return path


def check_output_dir(
    path: str | Path | None, option: str = "output", *, overwrite: bool = True, inputs: Inputs = ()
) -> Path | None:
    """Raise :class:`EliotError` when the folder ``path`` could not be created or written,
    or is (or holds) one of ``inputs``.

    ``overwrite=False`` also refuses an existing non-empty folder (its content would be
    replaced).
    """
    if path is None:
        return None
    path = Path(path)
    _check_link(path, option)
    check_not_input(path, option, inputs, folder=True)
    if path.exists() and not path.is_dir():
        raise EliotError(f"{option}: exists and is not a folder", path=path)
    if path.is_dir():
        _probe(path, path, option)
        if not overwrite and any(path.iterdir()):
            raise EliotError(f"{option}: folder is not empty; pass --overwrite to replace it", path=path)
    _check_parent(path, option)
    return path
