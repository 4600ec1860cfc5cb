"""The one check of the pose arrays every metric takes, done once at each public entry.

:func:`kitti_evaluate`, :func:`kitti_sequence_errors`, :func:`trajectory_distances`,
:func:`ate_rmse`, :func:`align_trajectory` and :func:`rpe` validate their input here; the
helpers they call take the validated ``(N, 4, 4)`` float64 arrays as they are.
"""

from __future__ import annotations

import numpy as np

from eliot_lo.core.geometry import to_4x4
from eliot_lo.errors import EliotError

__all__ = ["validate_poses", "find_invalid_pose", "validate_pose_pair"]


def validate_poses(poses: np.ndarray, name: str = "trajectory") -> np.ndarray:
    """``(N, 4, 4)`` float64 poses (``(N, 3, 4)`` completed), checked finite and invertible.

    Raises :class:`EliotError` naming the first bad pose (0-based index), e.g. a NaN from a
    diverged estimator or an all-zero rotation, which the devkit's inverse cannot take.
    """
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] not in ((4, 4), (3, 4)):
        raise EliotError(f"{name} poses must have shape (N, 4, 4), got {P.shape}")
    P = to_4x4(P)
    bad = find_invalid_pose(P)
    if bad is not None:
        raise EliotError(f"{name} pose {bad[0]} {bad[1]}")
    return P


def find_invalid_pose(poses: np.ndarray) -> tuple[int, str] | None:
    """``(index, reason)`` of the first non-finite or singular ``(4, 4)`` pose, else ``None``."""
    P = np.asarray(poses, dtype=np.float64)
    if len(P) == 0:
        return None
    finite = np.all(np.isfinite(P.reshape(len(P), -1)), axis=1)
    if not np.all(finite):
        return int(np.argmin(finite)), "is not finite"
    singular = np.abs(np.linalg.det(P[:, :3, :3])) < 1e-12
    if np.any(singular):
        return int(np.argmax(singular)), "is singular (not a rigid transform)"
    return None


def validate_pose_pair(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validated ground-truth and estimated trajectories of the same length."""
    G = validate_poses(gt, "ground-truth")
    P = validate_poses(est, "estimated")
    if len(G) != len(P):
        raise EliotError(f"estimate has {len(P)} poses, ground truth has {len(G)}")
    return G, P
