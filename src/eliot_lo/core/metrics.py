"""Trajectory metrics: the KITTI odometry devkit's t_rel / r_rel, ATE and RPE (numpy only).

KITTI relative error
--------------------
:func:`kitti_sequence_errors` follows ``evaluate_odometry.cpp`` of the KITTI odometry
devkit (Geiger, Lenz, Urtasun, CVPR 2012; ``devkit/cpp/evaluate_odometry.cpp``, functions
``loadPoses``, ``trajectoryDistances``, ``lastFrameFromSegmentLength``, ``rotationError``,
``translationError``, ``calcSequenceErrors``, ``saveErrorPlots``, ``saveStats``) step by
step, including its numeric types:

* ``loadPoses`` reads the 12 numbers with ``%lf`` into a double ``Matrix``: poses are float64.
* ``trajectoryDistances``: ``float dx = P1[0][3] - P2[0][3]`` (difference in double, stored
  as float), ``dist[i] = dist[i-1] + sqrt(dx*dx + dy*dy + dz*dz)`` all in float, stored in a
  ``vector<float>``: the path length is accumulated in **single precision**.
* ``lastFrameFromSegmentLength``: the first frame ``i >= first`` with
  ``dist[i] > dist[first] + len`` (float), ``-1`` when there is none.
* Start frames ``0, 10, 20, ...`` (``step_size = 10``), lengths ``100, 200, ..., 800`` m.
* ``pose_delta_gt = inv(G_first) G_last``, ``pose_delta_result = inv(R_first) R_last``,
  ``pose_error = inv(pose_delta_result) pose_delta_gt`` with a general (Gauss-Jordan)
  4x4 inverse in double; we use ``np.linalg.inv`` (also general, so non-orthonormal poses
  read from text are treated alike).
* ``rotationError``: ``a, b, c`` = the diagonal cast to float,
  ``d = 0.5 * (a + b + c - 1.0)`` (float sum, then double), stored as float,
  ``acos(max(min(d, 1), -1))`` in float. ``translationError``: ``sqrt(dx^2+dy^2+dz^2)`` in
  float. Stored per segment: ``r_err / len`` (rad/m), ``t_err / len`` (m/m) as float.
* ``speed = len / (0.1 * (last - first + 1))`` (double, stored as float), 10 Hz assumed.
* ``getStats`` / ``saveStats``: sums accumulated in float in segment order, divided by the
  count. The pooled mean (``stats.txt``) runs over all segments of all sequences
  (sequences in ascending id order, like the devkit's ``for i in 0..21`` loop): it weighs
  sequences by their segment counts, not equally.
* ``saveErrorPlots``: per length, segments with ``|len - L| < 1``; per speed
  ``s = 2, 4, ..., 24`` m/s, segments with ``|speed - s| < 2``; a point needs at least 3
  segments (``num > 2.5``).

``single_precision=False`` does the same in float64 (a setting for analysis; the default is
the devkit's float32). ``tests/test_metrics.py`` compiles a C++ program with the devkit's
types and loops (when a compiler is present) and checks on the KITTI ground truth 00-10
that the segments (first and last frames) and speeds are bit-identical and every
``t_err`` / ``r_err`` is within one float ulp (more than 99.9 % bit-identical; the rest
differ because a different double 4x4 inverse moves ``E`` by ~1e-16 before the rounding to
float). ``acosf`` is evaluated as a double ``acos`` rounded once to float, which matches
glibc's ``acosf``; numpy's float32 ``arccos`` differs from it by a few ulp.

Units. Segment rows keep the devkit's units (fraction, rad/m); the summary values are in
the units of the ELiOT paper and the KITTI leaderboard: ``t_rel`` in %, ``r_rel`` in
deg/100 m (devkit value x 100, and x 180/pi x 100). A sequence shorter than the shortest
length has no segment: its ``t_rel`` / ``r_rel`` are NaN (``null`` in ``to_dict``), never a
division by zero.

ATE and RPE
-----------
:func:`ate_rmse` is the RMSE of position differences after an optional Umeyama alignment
(Umeyama, "Least-squares estimation of transformation parameters between two point
patterns", TPAMI 1991): SE(3) (rotation + translation) or Sim(3) (+ scale). :func:`rpe` is
evo's relative pose error ``E_i = inv(inv(Q_i) Q_{i+d}) inv(P_i) P_{i+d}`` (Q reference,
P estimate) over frame pairs ``d`` apart, translation in m and rotation angle in degrees
(Sturm et al., IROS 2012; Grupp, evo ``metrics.RPE`` with ``translation_part`` and
``rotation_angle_deg``), computed exactly as evo does:

* every inverse is evo's ``lie.se3_inverse``, ``[R^T | -R^T t]`` (not a general inverse);
* the angle is evo's ``lie.so3_log_angle``: scipy's ``Rotation.from_matrix`` first projects
  a rotation block that is not orthonormal (poses read from text files never quite are)
  onto the nearest rotation (SVD, ``U V^T``), then the angle is that of its quaternion.
  Here: :func:`~eliot_lo.core.geometry.orthonormalize`, then
  ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)`` (the same angle, accurate for the tiny
  frame-to-frame errors where ``acos`` of the trace loses half the digits).

Without the projection, the devkit's ``acos((tr E - 1) / 2)`` on a 300-frame run read 5.5 %
more rotation error than evo (0.017747 vs 0.016828 deg). ``tests/test_metrics.py`` checks
the RPE against evo's formula (scipy) on perturbed KITTI ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from eliot_lo.core.geometry import orthonormalize, rotation_angle
from eliot_lo.errors import EliotError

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

KITTI_LENGTHS: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_SPEEDS: tuple[float, ...] = tuple(float(s) for s in range(2, 25, 2))  # m/s
KITTI_STEP_SIZE = 10  # a start frame every 10 frames (1 s at 10 Hz)
KITTI_FRAME_PERIOD = 0.1  # s; the devkit's hard-coded 0.1 in the speed

_RAD_PER_M_TO_DEG_PER_100M = 180.0 / math.pi * 100.0
_FRACTION_TO_PERCENT = 100.0


class Unit(str, Enum):
    """Units of reported values (evo style: enums, not loose strings)."""

    meters = "m"
    degrees = "deg"
    percent = "%"
    deg_per_100m = "deg/100m"
    fraction = "m/m"
    rad_per_m = "rad/m"
    m_per_s = "m/s"


def _nan_to_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _seq_sum(values: np.ndarray, dtype) -> float:
    """Sum in segment order in ``dtype`` (sequential like the devkit's loop, not pairwise)."""
    if len(values) == 0:
        return 0.0
    return np.cumsum(np.asarray(values, dtype=dtype), dtype=dtype)[-1]


def _mean(values: np.ndarray, dtype) -> float:
    """Devkit mean: sequential sum in ``dtype`` divided by the count in ``dtype``; NaN if empty."""
    if len(values) == 0:
        return float("nan")
    return float(dtype(_seq_sum(values, dtype)) / dtype(len(values)))


# --------------------------------------------------------------------------- devkit steps


def validate_poses(poses: np.ndarray, name: str = "trajectory") -> np.ndarray:
    """``(N, 4, 4)`` float64 poses (``(N, 3, 4)`` completed), checked finite and invertible.

    Raises :class:`EliotError` naming the first bad pose (0-based index), e.g. a NaN from a
    diverged estimator or an all-zero rotation, which the devkit's inverse cannot take.
    """
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] not in ((4, 4), (3, 4)):
        raise EliotError(f"{name} poses must have shape (N, 4, 4), got {P.shape}")
    if P.shape[1:] == (3, 4):
        bottom = np.broadcast_to([[[0.0, 0.0, 0.0, 1.0]]], (len(P), 1, 4))
        P = np.concatenate([P, bottom], axis=1)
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


_as_poses = validate_poses


def _as_pose_pair(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validated ground-truth and estimated trajectories of the same length."""
    G = _as_poses(gt, "ground-truth")
    P = _as_poses(est, "estimated")
    if len(G) != len(P):
        raise EliotError(f"estimate has {len(P)} poses, ground truth has {len(G)}")
    return G, P


def trajectory_distances(poses: np.ndarray, *, single_precision: bool = True) -> np.ndarray:
    """Path length from frame 0 to each frame, accumulated like the devkit (float32 default).

    ``dist[0] = 0``, ``dist[i] = dist[i-1] + |t_i - t_{i-1}|``; returns ``(N,)`` float32
    (float64 when ``single_precision=False``).
    """
    ft = np.float32 if single_precision else np.float64
    P = _as_poses(poses, "trajectory")
    if len(P) == 0:
        return np.zeros(0, dtype=ft)
    d = (P[:-1, :3, 3] - P[1:, :3, 3]).astype(ft)  # double difference, stored as float
    step = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    dist = np.empty(len(P), dtype=ft)
    dist[0] = 0
    # np.cumsum (add.accumulate) adds sequentially in the array dtype, like the C++ loop.
    dist[1:] = np.cumsum(step, dtype=ft)
    return dist


def last_frame_from_segment_length(dist: np.ndarray, first_frame: np.ndarray | int, length: float) -> np.ndarray:
    """First frame ``i >= first`` with ``dist[i] > dist[first] + length``; ``-1`` if none.

    Vectorised over ``first_frame``; ``dist`` is non-decreasing, so a binary search gives the
    devkit's linear scan. The threshold is formed in ``dist``'s dtype (float32 in the devkit).
    """
    dist = np.asarray(dist)
    first = np.asarray(first_frame, dtype=np.int64)
    thr = dist[first] + dist.dtype.type(length)
    last = np.searchsorted(dist, thr, side="right")
    return np.where(last >= len(dist), -1, last)


def _rotation_error(E: np.ndarray, ft) -> np.ndarray:
    if ft is np.float32:
        a, b, c = (E[:, i, i].astype(np.float32) for i in range(3))
        s = (a + b) + c  # float sum
        d = (0.5 * (s.astype(np.float64) - 1.0)).astype(np.float32)  # double, stored as float
        d = np.maximum(np.minimum(d, np.float32(1.0)), np.float32(-1.0))
        # acosf: evaluated in double and rounded once to float (correctly rounded, like glibc's
        # acosf), not numpy's float32 SIMD arccos (which differs by a few ulp).
        return np.arccos(d.astype(np.float64)).astype(np.float32)
    return rotation_angle(E)


def _translation_error(E: np.ndarray, ft) -> np.ndarray:
    t = E[:, :3, 3].astype(ft)
    return np.sqrt(t[:, 0] * t[:, 0] + t[:, 1] * t[:, 1] + t[:, 2] * t[:, 2])


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ErrorCurve:
    """Mean errors per bin (path length in m or speed in m/s), like ``saveErrorPlots``.

    Only bins with at least ``min_count`` (3) segments are kept. ``t_rel`` in %, ``r_rel``
    in deg/100 m.
    """

    x: np.ndarray
    t_rel: np.ndarray
    r_rel: np.ndarray
    count: np.ndarray
    x_unit: Unit

    def to_dict(self) -> dict:
        return {
            "x": self.x.tolist(),
            "x_unit": self.x_unit.value,
            "t_rel": self.t_rel.tolist(),
            "r_rel": self.r_rel.tolist(),
            "count": self.count.tolist(),
        }


@dataclass(frozen=True)
class SequenceErrors:
    """Per-segment errors of one sequence (or of several pooled), in the devkit's order.

    Columns (arrays of equal length, one entry per segment): ``first_frame``,
    ``last_frame``, ``length`` (m), ``t_err`` (m/m, fraction), ``r_err`` (rad/m), ``speed``
    (m/s). ``dtype`` is the accumulation type used for means (float32 like the devkit).
    """

    first_frame: np.ndarray
    last_frame: np.ndarray
    length: np.ndarray
    t_err: np.ndarray
    r_err: np.ndarray
    speed: np.ndarray
    single_precision: bool = True

    @property
    def _ft(self):
        return np.float32 if self.single_precision else np.float64

    @property
    def num_segments(self) -> int:
        return int(len(self.t_err))

    @property
    def t_err_mean(self) -> float:
        """Mean translation error as the devkit prints it (fraction); NaN without segments."""
        return _mean(self.t_err, self._ft)

    @property
    def r_err_mean(self) -> float:
        """Mean rotation error as the devkit prints it (rad/m); NaN without segments."""
        return _mean(self.r_err, self._ft)

    @property
    def t_rel(self) -> float:
        """Mean relative translation error in % (NaN without segments)."""
        return self.t_err_mean * _FRACTION_TO_PERCENT

    @property
    def r_rel(self) -> float:
        """Mean relative rotation error in deg/100 m (NaN without segments)."""
        return self.r_err_mean * _RAD_PER_M_TO_DEG_PER_100M

    def _curve(
        self, centers: Sequence[float], values: np.ndarray, tol: float, unit: Unit, min_count: int
    ) -> ErrorCurve:
        ft = self._ft
        xs, ts, rs, ns = [], [], [], []
        for c in centers:
            mask = np.abs(values - ft(c)) < tol
            n = int(mask.sum())
            if n >= min_count:
                xs.append(float(c))
                ts.append(_mean(self.t_err[mask], ft) * _FRACTION_TO_PERCENT)
                rs.append(_mean(self.r_err[mask], ft) * _RAD_PER_M_TO_DEG_PER_100M)
                ns.append(n)
        return ErrorCurve(np.array(xs), np.array(ts), np.array(rs), np.array(ns, dtype=np.int64), unit)

    def by_length(self, lengths: Sequence[float] = KITTI_LENGTHS, *, min_count: int = 3) -> ErrorCurve:
        """Mean errors per segment length (``|len - L| < 1``), like the devkit's ``_tl`` / ``_rl``."""
        return self._curve(lengths, self.length, 1.0, Unit.meters, min_count)

    def by_speed(self, speeds: Sequence[float] = KITTI_SPEEDS, *, min_count: int = 3) -> ErrorCurve:
        """Mean errors per speed bin (``|speed - s| < 2`` m/s), like the devkit's ``_ts`` / ``_rs``."""
        return self._curve(speeds, self.speed, 2.0, Unit.m_per_s, min_count)

    def to_dict(self, *, segments: bool = False) -> dict:
        out = {"t_rel": _nan_to_none(self.t_rel), "r_rel": _nan_to_none(self.r_rel), "segments": self.num_segments}
        if segments:
            out["segment_errors"] = {
                "first_frame": self.first_frame.tolist(),
                "last_frame": self.last_frame.tolist(),
                "length": self.length.tolist(),
                "t_err": self.t_err.tolist(),
                "r_err": self.r_err.tolist(),
                "speed": self.speed.tolist(),
            }
        return out


def pool_errors(errors: Sequence[SequenceErrors]) -> SequenceErrors:
    """Concatenate segments of several sequences (in the given order): the devkit's ``total_err``."""
    if not errors:
        return _empty_errors(True)
    columns = ("first_frame", "last_frame", "length", "t_err", "r_err", "speed")
    return SequenceErrors(
        *(np.concatenate([getattr(e, name) for e in errors]) for name in columns),
        single_precision=errors[0].single_precision,
    )


def _empty_errors(single_precision: bool) -> SequenceErrors:
    ft = np.float32 if single_precision else np.float64
    z = np.zeros(0, dtype=ft)
    zi = np.zeros(0, dtype=np.int64)
    return SequenceErrors(zi, zi, z, z, z, z, single_precision)


def kitti_sequence_errors(
    gt_poses: np.ndarray,
    est_poses: np.ndarray,
    *,
    step_size: int = KITTI_STEP_SIZE,
    lengths: Sequence[float] = KITTI_LENGTHS,
    frame_period: float = KITTI_FRAME_PERIOD,
    single_precision: bool = True,
) -> SequenceErrors:
    """The devkit's ``calcSequenceErrors`` for one sequence (see the module docstring).

    ``gt_poses``/``est_poses``: ``(N, 4, 4)`` (or ``(N, 3, 4)``), in the frame the devkit would
    read (KITTI camera frame for KITTI results). Path lengths come from the ground truth.
    ``frame_period`` replaces the devkit's hard-coded 0.1 s in the speed only (keep 0.1 for
    KITTI). Raises :class:`EliotError` when the two have a different number of poses.
    """
    ft = np.float32 if single_precision else np.float64
    G, R = _as_pose_pair(gt_poses, est_poses)
    if step_size < 1:
        raise EliotError(f"step_size must be >= 1, got {step_size}")
    if len(G) == 0:
        return _empty_errors(single_precision)
    dist = trajectory_distances(G, single_precision=single_precision)
    firsts = np.arange(0, len(G), step_size)
    # devkit order: for each first frame, for each length
    first = np.repeat(firsts, len(lengths))
    length = np.tile(np.asarray(lengths, dtype=ft), len(firsts))
    last = np.empty_like(first)
    for j, L in enumerate(lengths):
        last[j :: len(lengths)] = last_frame_from_segment_length(dist, firsts, L)
    keep = last != -1
    first, last, length = first[keep], last[keep], length[keep]
    if len(first) == 0:
        return _empty_errors(single_precision)

    delta_gt = np.linalg.inv(G[first]) @ G[last]
    delta_est = np.linalg.inv(R[first]) @ R[last]
    E = np.linalg.inv(delta_est) @ delta_gt
    r_err = _rotation_error(E, ft).astype(ft)
    t_err = _translation_error(E, ft).astype(ft)
    num_frames = (last - first + 1).astype(ft)
    speed = (length.astype(np.float64) / (frame_period * num_frames.astype(np.float64))).astype(ft)
    return SequenceErrors(
        first_frame=first,
        last_frame=last,
        length=length,
        t_err=(t_err / length).astype(ft),
        r_err=(r_err / length).astype(ft),
        speed=speed,
        single_precision=single_precision,
    )


# --------------------------------------------------------------------------- ATE / RPE


def umeyama_alignment(
    source: np.ndarray, target: np.ndarray, *, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R, t, s)`` with ``target ~ s R source + t`` (Umeyama 1991, eqs. 38-42).

    ``source``/``target``: ``(N, 3)``. ``s = 1`` unless ``with_scale``. Needs ``N >= 3``
    non-collinear points for a unique rotation (degenerate input still returns a proper
    rotation via the sign correction ``S``).
    """
    X = np.asarray(source, dtype=np.float64)
    Y = np.asarray(target, dtype=np.float64)
    if X.shape != Y.shape or X.ndim != 2 or X.shape[1] != 3:
        raise EliotError(f"alignment needs two (N, 3) point sets, got {X.shape} and {Y.shape}")
    if len(X) < 2:
        raise EliotError("alignment needs at least 2 poses")
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    sigma_x = np.mean(np.sum(Xc * Xc, axis=1))
    cov = Yc.T @ Xc / len(X)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    Rm = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / sigma_x) if with_scale and sigma_x > 0 else 1.0
    t = my - s * Rm @ mx
    return Rm, t, s


_ALIGN_MODES = {None: None, "none": None, "se3": False, "sim3": True}


def align_trajectory(gt: np.ndarray, est: np.ndarray, align: str | None) -> np.ndarray:
    """``est`` aligned onto ``gt`` by positions: ``None`` (as is), ``"se3"`` or ``"sim3"``.

    The similarity ``(s, R, t)`` is applied as ``p -> s R p + t`` to positions and ``R`` to
    orientations.
    """
    if align not in _ALIGN_MODES:
        raise EliotError(f"unknown alignment {align!r}; use none, se3 or sim3")
    G, P = _as_pose_pair(gt, est)
    P = P.copy()
    with_scale = _ALIGN_MODES[align]
    if with_scale is None:
        return P
    Rm, t, s = umeyama_alignment(P[:, :3, 3], G[:, :3, 3], with_scale=with_scale)
    P[:, :3, :3] = Rm @ P[:, :3, :3]
    P[:, :3, 3] = s * P[:, :3, 3] @ Rm.T + t
    return P


def ate_rmse(gt: np.ndarray, est: np.ndarray, align: str | None = None) -> float:
    """Absolute trajectory error: RMSE of position differences (m) after optional alignment."""
    G, P = _as_pose_pair(gt, est)
    if len(G) == 0:
        return float("nan")
    P = align_trajectory(G, P, align)
    diff = G[:, :3, 3] - P[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))


@dataclass(frozen=True)
class RpeResult:
    """Relative pose errors over frame pairs ``delta`` apart: ``trans`` (m), ``rot`` (deg)."""

    trans: np.ndarray
    rot: np.ndarray
    delta: int

    @property
    def trans_rmse(self) -> float:
        return float(np.sqrt(np.mean(self.trans**2))) if len(self.trans) else float("nan")

    @property
    def rot_rmse(self) -> float:
        return float(np.sqrt(np.mean(self.rot**2))) if len(self.rot) else float("nan")

    @property
    def trans_mean(self) -> float:
        return float(np.mean(self.trans)) if len(self.trans) else float("nan")

    @property
    def rot_mean(self) -> float:
        return float(np.mean(self.rot)) if len(self.rot) else float("nan")

    def to_dict(self) -> dict:
        return {
            "delta": self.delta,
            "trans_rmse": _nan_to_none(self.trans_rmse),
            "rot_rmse": _nan_to_none(self.rot_rmse),
            "trans_mean": _nan_to_none(self.trans_mean),
            "rot_mean": _nan_to_none(self.rot_mean),
            "units": {"trans": Unit.meters.value, "rot": Unit.degrees.value},
        }


def _se3_inverse(T: np.ndarray) -> np.ndarray:
    """evo's ``lie.se3_inverse``: ``[R^T | -R^T t]`` of ``(..., 4, 4)`` poses."""
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros(T.shape)
    out[..., :3, :3] = R_inv
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", R_inv, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def so3_log_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of the nearest rotation to ``R`` ``(..., 3, 3)``: evo's
    ``lie.so3_log_angle`` (scipy ``Rotation.from_matrix(R).magnitude()``)."""
    Rn = orthonormalize(np.asarray(R, dtype=np.float64)[..., :3, :3])
    axis = np.stack([Rn[..., 2, 1] - Rn[..., 1, 2], Rn[..., 0, 2] - Rn[..., 2, 0], Rn[..., 1, 0] - Rn[..., 0, 1]], -1)
    cos = 0.5 * (Rn[..., 0, 0] + Rn[..., 1, 1] + Rn[..., 2, 2] - 1.0)
    return np.arctan2(0.5 * np.linalg.norm(axis, axis=-1), cos)


def rpe(gt: np.ndarray, est: np.ndarray, delta: int = 1) -> RpeResult:
    """Frame-to-frame (``delta`` = 1) relative pose error, exactly evo's (see module doc)."""
    G, P = _as_pose_pair(gt, est)
    if delta < 1:
        raise EliotError(f"RPE delta must be >= 1, got {delta}")
    if len(G) <= delta:
        return RpeResult(np.zeros(0), np.zeros(0), delta)
    Q_rel = _se3_inverse(G[:-delta]) @ G[delta:]
    P_rel = _se3_inverse(P[:-delta]) @ P[delta:]
    E = _se3_inverse(Q_rel) @ P_rel
    return RpeResult(np.linalg.norm(E[:, :3, 3], axis=1), np.degrees(so3_log_angle(E)), delta)


# --------------------------------------------------------------------------- several sequences


@dataclass(frozen=True)
class SequenceReport:
    """Everything computed for one sequence."""

    errors: SequenceErrors
    ate_rmse: float
    rpe: RpeResult
    num_poses: int

    @property
    def t_rel(self) -> float:
        return self.errors.t_rel

    @property
    def r_rel(self) -> float:
        return self.errors.r_rel

    @property
    def segments(self) -> int:
        return self.errors.num_segments

    def to_dict(self, *, segments: bool = False) -> dict:
        out = self.errors.to_dict(segments=segments)
        out["ate_rmse"] = _nan_to_none(self.ate_rmse)
        out["rpe"] = self.rpe.to_dict()
        out["poses"] = self.num_poses
        return out


@dataclass(frozen=True)
class KittiReport:
    """Per-sequence results and the pooled (segment-weighted, ``stats.txt``) mean."""

    sequences: dict[str, SequenceReport]
    pooled: SequenceErrors
    align: str | None = None
    settings: dict = field(default_factory=dict)

    def to_dict(self, *, segments: bool = False) -> dict:
        return {
            "sequences": {k: v.to_dict(segments=segments) for k, v in self.sequences.items()},
            "pooled": self.pooled.to_dict(),
            "units": {
                "t_rel": Unit.percent.value,
                "r_rel": Unit.deg_per_100m.value,
                "ate_rmse": Unit.meters.value,
            },
            "settings": dict(self.settings, ate_align=self.align or "none"),
        }


def _seq_key(name: str) -> tuple:
    return (0, int(name), name) if name.isdigit() else (1, 0, name)


def kitti_evaluate(
    pairs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    step_size: int = KITTI_STEP_SIZE,
    lengths: Sequence[float] = KITTI_LENGTHS,
    frame_period: float = KITTI_FRAME_PERIOD,
    single_precision: bool = True,
    align: str | None = None,
    rpe_delta: int = 1,
) -> KittiReport:
    """Evaluate several sequences ``{id: (gt_poses, est_poses)}`` like the devkit's ``eval``.

    Sequences are processed in ascending id order (numeric ids numerically), which is also
    the order segments are pooled in. ``align`` applies to the ATE only (the relative
    errors are invariant to a rigid alignment, as in the devkit).
    """
    reports: dict[str, SequenceReport] = {}
    for sid in sorted(pairs, key=_seq_key):
        gt, est = pairs[sid]
        try:
            errs = kitti_sequence_errors(
                gt, est, step_size=step_size, lengths=lengths, frame_period=frame_period,
                single_precision=single_precision,
            )
        except EliotError as exc:
            raise EliotError(f"sequence {sid}: {exc.reason}") from None
        reports[sid] = SequenceReport(
            errors=errs,
            # an alignment needs 2 poses at least; a 1-pose sequence has no ATE then
            ate_rmse=ate_rmse(gt, est, align=align) if len(gt) >= 2 or align in (None, "none") else math.nan,
            rpe=rpe(gt, est, delta=rpe_delta),
            num_poses=len(gt),
        )
    pooled = pool_errors([r.errors for r in reports.values()]) if reports else _empty_errors(single_precision)
    settings = {
        "step_size": step_size,
        "lengths": [float(x) for x in lengths],
        "frame_period": frame_period,
        "single_precision": single_precision,
        "rpe_delta": rpe_delta,
    }
    return KittiReport(reports, pooled, align if align not in (None, "none") else None, settings)


def merge_reports(reports: Sequence[KittiReport]) -> KittiReport:
    """One report of the sequences of several (each sequence in one of them, all with the
    same settings), pooled as :func:`kitti_evaluate` of all the sequences at once would: the
    same per-sequence results and the same ``pooled`` mean, without evaluating again."""
    if not reports:
        raise EliotError("no reports to merge")
    first = reports[0]
    merged: dict[str, SequenceReport] = {}
    for r in reports:
        if r.settings != first.settings or r.align != first.align:
            raise EliotError("reports with different metric settings cannot be pooled")
        for sid, seq in r.sequences.items():
            if sid in merged:
                raise EliotError(f"sequence {sid} is in two reports")
            merged[sid] = seq
    merged = {sid: merged[sid] for sid in sorted(merged, key=_seq_key)}
    pooled = pool_errors([r.errors for r in merged.values()]) if merged else first.pooled
    return KittiReport(merged, pooled, first.align, dict(first.settings))
