"""TUM RGB-D trajectory text: ``timestamp tx ty tz qx qy qz qw`` a line.

The format of the TUM RGB-D benchmark (Sturm et al., IROS 2012), read by evo's
``evo_* tum``. Quaternions in the file are ``(x, y, z, w)`` (scalar last, Hamilton); the
project's geometry core uses ``(w, x, y, z)``, the conversion happens here. Lines starting
with ``#`` are comments. Parsing is strict (file and line named on any bad value) and writing
is atomic, like :mod:`eliot_lo.io.kitti` (:mod:`eliot_lo.io.text`, :mod:`eliot_lo.io.atomic`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eliot_lo.core.geometry import make_se3, matrix_to_quat, quat_to_matrix
from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import atomic_write_text
from eliot_lo.io.text import check_poses, read_table

__all__ = ["read_tum", "write_tum"]


def read_tum(path: str | Path, *, return_lines: bool = False):
    """Read a TUM trajectory -> ``(timestamps (N,), poses (N, 4, 4))``.

    Quaternions are normalised; a zero quaternion raises :class:`EliotError` with its line.
    ``return_lines=True``: ``(timestamps, poses, lines)``, with ``lines (N,)`` the 1-based
    file line of each pose (as :func:`eliot_lo.io.kitti.read_poses`).
    """
    table = read_table(path, 8, "TUM trajectory", comment="#")
    if len(table) == 0:
        raise EliotError("no poses in file", path=path)
    rows = table.values
    q_xyzw = rows[:, 4:8]
    norms = np.linalg.norm(q_xyzw, axis=1)
    if np.any(norms < 1e-12):
        bad = int(np.argmax(norms < 1e-12))
        raise EliotError("zero quaternion", path=path, line=int(table.lines[bad]))
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    out = rows[:, 0].copy(), make_se3(quat_to_matrix(q_wxyz), rows[:, 1:4])
    return (*out, table.lines) if return_lines else out


def write_tum(path: str | Path, timestamps: np.ndarray, poses: np.ndarray) -> Path:
    """Write ``poses (N, 4, 4)`` with ``timestamps (N,)`` as a TUM trajectory, atomically."""
    P = check_poses(poses, path)
    t = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if len(t) != len(P):
        raise EliotError(f"{len(t)} timestamps for {len(P)} poses", path=path)
    if not np.all(np.isfinite(t)):
        raise EliotError("timestamps must be finite", path=path)
    q = matrix_to_quat(P[:, :3, :3])[:, [1, 2, 3, 0]]  # (w,x,y,z) -> TUM (x,y,z,w)
    rows = np.column_stack([t, P[:, :3, 3], q])
    text = "".join(
        f"{r[0]:.9f} " + " ".join(f"{v:.12e}" for v in r[1:]) + "\n" for r in rows
    )
    return atomic_write_text(path, text)
