"""Trajectory files in any format the package writes, told apart by their content.

* KITTI poses text: 12 numbers a line (:func:`eliot_lo.io.kitti.read_poses`);
* TUM text: 8 numbers a line, ``timestamp tx ty tz qx qy qz qw``, ``#`` comments
  (:func:`eliot_lo.io.tum.read_tum`);
* ``.npy``: one float array ``(N, 4, 4)`` or ``(N, 3, 4)`` (a results folder's
  ``poses.npy``), read without pickle.

:func:`read_pose_file` reads any of them -> :class:`PoseFile`. A text file is TUM when its
first pose line (not blank, not a ``#`` comment) has 8 numbers, else KITTI, so a malformed
file gets the KITTI reader's ``file:line: reason``. None of the formats says the frame of
its poses (KITTI's camera or the LiDAR); the caller must know it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from eliot_lo.errors import EliotError
from eliot_lo.io.kitti import read_poses
from eliot_lo.io.text import check_poses, require_file, to_4x4
from eliot_lo.io.tum import read_tum

__all__ = ["PoseFile", "PoseFormat", "pose_format", "read_pose_file", "read_poses_npy"]

PoseFormat = Literal["kitti", "tum", "npy"]
TUM_COLUMNS = 8


@dataclass(frozen=True)
class PoseFile:
    """A trajectory file read by :func:`read_pose_file`."""

    path: Path
    format: PoseFormat
    poses: np.ndarray  # (N, 4, 4) float64, as in the file
    lines: np.ndarray | None  # (N,) 1-based file line of each pose; None for .npy
    timestamps: np.ndarray | None = None  # (N,) of a TUM file


def pose_format(path: str | Path) -> PoseFormat:
    """The format of the trajectory file ``path`` (see the module docs)."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        return "npy"
    require_file(path, "poses file")
    try:
        with path.open(encoding="utf-8") as f:
            for line in f:
                text = line.strip()
                if text and not text.startswith("#"):
                    return "tum" if len(text.split()) == TUM_COLUMNS else "kitti"
    except UnicodeDecodeError:
        pass  # the KITTI reader says it is not text
    return "kitti"


def read_poses_npy(path: str | Path) -> np.ndarray:
    """The poses of a ``.npy`` file -> ``(N, 4, 4)`` float64; :class:`EliotError` naming the
    file when it cannot be read, holds no poses, or an array of another shape or a
    non-finite pose."""
    path = Path(path)
    require_file(path, "poses file")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise EliotError(f"not a .npy array of poses ({reason})", path=path) from None
    if not isinstance(data, np.ndarray) or not np.issubdtype(data.dtype, np.number):
        raise EliotError("not a .npy array of poses (expected numbers)", path=path)
    poses = check_poses(data, path)
    if len(poses) == 0:
        raise EliotError("no poses in file", path=path)
    return to_4x4(poses)


def read_pose_file(path: str | Path) -> PoseFile:
    """Read the KITTI, TUM or ``.npy`` trajectory ``path`` (see the module docs)."""
    path = Path(path)
    fmt = pose_format(path)
    if fmt == "npy":
        return PoseFile(path, fmt, read_poses_npy(path), None)
    if fmt == "tum":
        times, poses, lines = read_tum(path, return_lines=True)
        return PoseFile(path, fmt, poses, lines, times)
    poses, lines = read_poses(path, return_lines=True)
    return PoseFile(path, fmt, poses, lines)
