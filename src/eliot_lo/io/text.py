"""Strict numeric text, read and written in one place: tables, ``KEY: numbers`` files, poses.

Every text reader of :mod:`eliot_lo.io` (KITTI poses, times and calibration, TUM
trajectories) parses with :func:`parse_table` or :func:`parse_key_values`: a wrong column
count, a token that is not a number, or NaN/Inf raise :class:`~eliot_lo.errors.EliotError`
naming the file and the 1-based line. Parsed rows keep the line they came from
(:attr:`Table.lines`), so a check made after parsing (a zero quaternion, a singular pose)
names the line too without reading the file again. Blank lines are skipped.

The writers format with :func:`format_rows` and validate pose arrays with
:func:`check_poses`; :func:`to_4x4` (from :mod:`eliot_lo.core.geometry`) is the one
``(..., 3, 4) -> (..., 4, 4)`` completion.
The files themselves are written by :mod:`eliot_lo.io.atomic`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eliot_lo.core.geometry import to_4x4  # re-exported: the one completion lives in core
from eliot_lo.errors import EliotError

__all__ = [
    "Table",
    "check_poses",
    "format_rows",
    "parse_key_values",
    "parse_numbers",
    "parse_table",
    "read_table",
    "read_text",
    "require_file",
    "to_4x4",
]


@dataclass(frozen=True)
class Table:
    """Parsed rows: ``values (rows, cols)`` float64 and ``lines (rows,)``, the 1-based file
    line of each row."""

    values: np.ndarray
    lines: np.ndarray

    def __len__(self) -> int:
        return len(self.values)


def require_file(path: str | Path, what: str) -> None:
    """:class:`EliotError` ``"{what} not found"`` unless ``path`` is a file."""
    if not Path(path).is_file():
        raise EliotError(f"{what} not found", path=path)


def read_text(path: str | Path, what: str) -> str:
    """The UTF-8 text of the file ``path`` (:class:`EliotError` when missing or not text)."""
    path = Path(path)
    require_file(path, what)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise EliotError(f"{what} is not a text file ({exc.reason})", path=path) from None


def parse_numbers(tokens: Sequence[str], *, path: str | Path | None = None, line: int | None = None) -> list[float]:
    """``tokens`` as floats; :class:`EliotError` ``not a number: 'tok'`` at ``path:line``."""
    try:
        return [float(tok) for tok in tokens]
    except ValueError:
        bad = next(tok for tok in tokens if not _is_float(tok))
        raise EliotError(f"not a number: {bad!r}", path=path, line=line) from None


def parse_table(
    text: str, ncols: int | Sequence[int], *, path: str | Path | None = None, comment: str | None = None
) -> Table:
    """Parse whitespace-separated numbers, one row a line, strictly -> :class:`Table`.

    ``ncols``: the allowed column count(s); every row must have the first row's. Blank lines,
    and lines starting with ``comment`` when given, are skipped. ``path`` names the file in
    errors (wrong column count, non-numeric token, non-finite value, each with its line).
    An empty table has shape ``(0, ncols)`` (the first allowed count).
    """
    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    rows: list[list[float]] = []
    lines: list[int] = []
    width = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens or (comment is not None and tokens[0].startswith(comment)):
            continue
        if len(tokens) not in allowed or (width is not None and len(tokens) != width):
            expect = width if width is not None else " or ".join(map(str, allowed))
            raise EliotError(f"expected {expect} columns, found {len(tokens)}", path=path, line=lineno)
        width = len(tokens)
        values = parse_numbers(tokens, path=path, line=lineno)
        if not all(math.isfinite(v) for v in values):
            bad = next(tok for tok, v in zip(tokens, values) if not math.isfinite(v))
            raise EliotError(f"non-finite value: {bad!r}", path=path, line=lineno)
        rows.append(values)
        lines.append(lineno)
    if not rows:
        return Table(np.zeros((0, allowed[0])), np.zeros(0, dtype=np.int64))
    return Table(np.asarray(rows, dtype=np.float64), np.asarray(lines, dtype=np.int64))


def read_table(
    path: str | Path, ncols: int | Sequence[int], what: str, *, comment: str | None = None
) -> Table:
    """:func:`parse_table` of the file ``path``; ``what`` names it when missing or not text."""
    return parse_table(read_text(path, what), ncols, path=Path(path), comment=comment)


def parse_key_values(text: str, *, path: str | Path | None = None) -> dict[str, tuple[np.ndarray, int]]:
    """Parse ``KEY: v1 v2 ...`` lines strictly -> ``{key: (numbers float64, line)}``.

    Blank lines are skipped; a line without ``KEY:``, a non-numeric token or a non-finite value
    raises :class:`EliotError` with ``path`` and the line. A repeated key keeps its last line.
    """
    entries: dict[str, tuple[np.ndarray, int]] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise EliotError("expected 'KEY: numbers'", path=path, line=lineno)
        nums = np.array(parse_numbers(rest.split(), path=path, line=lineno), dtype=np.float64)
        if not np.all(np.isfinite(nums)):
            raise EliotError(f"non-finite value in {key}", path=path, line=lineno)
        entries[key] = (nums, lineno)
    return entries


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def format_rows(rows: np.ndarray, fmt: str = "%.12e") -> str:
    """Rows of numbers as text, one line a row, each number as ``fmt``."""
    rows = np.atleast_2d(rows)
    line = " ".join([fmt] * rows.shape[1])
    return "".join(line % tuple(r) + "\n" for r in rows)


def check_poses(poses: np.ndarray, path: str | Path) -> np.ndarray:
    """Poses to write: ``(N, 4, 4)`` or ``(N, 3, 4)`` float64 (one pose may come without the
    ``N`` axis), all finite; :class:`EliotError` naming ``path`` and the first bad pose."""
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim == 2 and P.shape in ((4, 4), (3, 4)):
        P = P[None]
    if P.ndim != 3 or P.shape[1:] not in ((4, 4), (3, 4)):
        raise EliotError(f"poses must have shape (N, 4, 4) or (N, 3, 4), got {P.shape}", path=path)
    if not np.all(np.isfinite(P)):
        bad = int(np.argmax(~np.all(np.isfinite(P.reshape(len(P), -1)), axis=1)))
        raise EliotError(f"pose {bad} is not finite", path=path)
    return P
