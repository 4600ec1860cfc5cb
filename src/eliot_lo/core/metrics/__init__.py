"""Trajectory metrics (numpy only): the KITTI odometry devkit's t_rel / r_rel, ATE and RPE.

Split like evo's ``core`` (metrics / results / units):

* :mod:`.devkit`: the devkit replica, :func:`kitti_sequence_errors` (one sequence's
  segments, :class:`SequenceErrors`), :func:`trajectory_distances`, the KITTI constants;
* :mod:`.trajectory`: :func:`ate_rmse` after an optional Umeyama alignment, :func:`rpe`
  (exactly evo's), :class:`RpeResult`;
* :mod:`.results`: :class:`SequenceReport`, :class:`KittiReport`, :func:`kitti_evaluate`
  (several sequences) and :func:`merge_reports`;
* :mod:`.units`: :class:`Unit` and the conversions of reported values;
* :mod:`.poses`: :func:`validate_poses`, the one check of the input poses, done once at each
  public entry (the helpers behind it take validated arrays).

Every public name is importable from here (``from eliot_lo.core.metrics import ...``).
"""

from __future__ import annotations

from eliot_lo.core.metrics.devkit import (
    KITTI_FRAME_PERIOD,
    KITTI_LENGTHS,
    KITTI_SPEEDS,
    KITTI_STEP_SIZE,
    ErrorCurve,
    SequenceErrors,
    kitti_sequence_errors,
    last_frame_from_segment_length,
    pool_errors,
    trajectory_distances,
)
from eliot_lo.core.metrics.poses import find_invalid_pose, validate_poses
from eliot_lo.core.metrics.results import KittiReport, SequenceReport, kitti_evaluate, merge_reports
from eliot_lo.core.metrics.trajectory import RpeResult, align_trajectory, ate_rmse, rpe, so3_log_angle, umeyama_alignment
from eliot_lo.core.metrics.units import Unit

__all__ = [
    "KITTI_LENGTHS",
    "KITTI_SPEEDS",
    "KITTI_STEP_SIZE",
    "KITTI_FRAME_PERIOD",
    "Unit",
    "ErrorCurve",
    "SequenceErrors",
    "SequenceReport",
    "KittiReport",
    "RpeResult",
    "trajectory_distances",
    "validate_poses",
    "find_invalid_pose",
    "last_frame_from_segment_length",
    "kitti_sequence_errors",
    "kitti_evaluate",
    "merge_reports",
    "pool_errors",
    "umeyama_alignment",
    "align_trajectory",
    "ate_rmse",
    "rpe",
    "so3_log_angle",
]
