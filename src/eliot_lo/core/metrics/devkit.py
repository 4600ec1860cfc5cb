"""The KITTI odometry devkit's relative errors t_rel / r_rel, replicated (numpy only).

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

Units (:mod:`.units`). Segment rows keep the devkit's units (fraction, rad/m); ``t_rel`` is
in %, ``r_rel`` in deg/100 m. A sequence shorter than the shortest length has no segment:
its ``t_rel`` / ``r_rel`` are NaN (``null`` in ``to_dict``), never a division by zero.

The public functions validate their poses once (:mod:`.poses`); ``_sequence_errors`` and
``_distances`` take validated arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from eliot_lo.core.geometry import rotation_angle
from eliot_lo.core.metrics.poses import validate_pose_pair, validate_poses
from eliot_lo.core.metrics.units import FRACTION_TO_PERCENT, RAD_PER_M_TO_DEG_PER_100M, Unit, finite_or_none
from eliot_lo.errors import EliotError

__all__ = [
    "KITTI_LENGTHS",
    "KITTI_SPEEDS",
    "KITTI_STEP_SIZE",
    "KITTI_FRAME_PERIOD",
    "ErrorCurve",
    "SequenceErrors",
    "trajectory_distances",
    "last_frame_from_segment_length",
    "kitti_sequence_errors",
    "pool_errors",
]

KITTI_LENGTHS: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_SPEEDS: tuple[float, ...] = tuple(float(s) for s in range(2, 25, 2))  # m/s
KITTI_STEP_SIZE = 10  # a start frame every 10 frames (1 s at 10 Hz)
KITTI_FRAME_PERIOD = 0.1  # s; the devkit's hard-coded 0.1 in the speed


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


def trajectory_distances(poses: np.ndarray, *, single_precision: bool = True) -> np.ndarray:
    """Path length from frame 0 to each frame, accumulated like the devkit (float32 default).

    ``dist[0] = 0``, ``dist[i] = dist[i-1] + |t_i - t_{i-1}|``; returns ``(N,)`` float32
    (float64 when ``single_precision=False``).
    """
    return _distances(validate_poses(poses, "trajectory"), np.float32 if single_precision else np.float64)


def _distances(P: np.ndarray, ft) -> np.ndarray:
    """:func:`trajectory_distances` of validated poses, accumulated in ``ft``."""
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


# --------------------------------------------------------------------------- per-segment errors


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
        return self.t_err_mean * FRACTION_TO_PERCENT

    @property
    def r_rel(self) -> float:
        """Mean relative rotation error in deg/100 m (NaN without segments)."""
        return self.r_err_mean * RAD_PER_M_TO_DEG_PER_100M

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
                ts.append(_mean(self.t_err[mask], ft) * FRACTION_TO_PERCENT)
                rs.append(_mean(self.r_err[mask], ft) * RAD_PER_M_TO_DEG_PER_100M)
                ns.append(n)
        return ErrorCurve(np.array(xs), np.array(ts), np.array(rs), np.array(ns, dtype=np.int64), unit)

    def by_length(self, lengths: Sequence[float] = KITTI_LENGTHS, *, min_count: int = 3) -> ErrorCurve:
        """Mean errors per segment length (``|len - L| < 1``), like the devkit's ``_tl`` / ``_rl``."""
        return self._curve(lengths, self.length, 1.0, Unit.meters, min_count)

    def by_speed(self, speeds: Sequence[float] = KITTI_SPEEDS, *, min_count: int = 3) -> ErrorCurve:
        """Mean errors per speed bin (``|speed - s| < 2`` m/s), like the devkit's ``_ts`` / ``_rs``."""
        return self._curve(speeds, self.speed, 2.0, Unit.m_per_s, min_count)

    def to_dict(self, *, segments: bool = False) -> dict:
        out = {"t_rel": finite_or_none(self.t_rel), "r_rel": finite_or_none(self.r_rel), "segments": self.num_segments}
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
        return empty_errors(True)
    columns = ("first_frame", "last_frame", "length", "t_err", "r_err", "speed")
    return SequenceErrors(
        *(np.concatenate([getattr(e, name) for e in errors]) for name in columns),
        single_precision=errors[0].single_precision,
    )


def empty_errors(single_precision: bool) -> SequenceErrors:
    """The errors of a sequence without segments."""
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
    G, R = validate_pose_pair(gt_poses, est_poses)
    return _sequence_errors(
        G, R, step_size=step_size, lengths=lengths, frame_period=frame_period, single_precision=single_precision
    )


def _sequence_errors(
    G: np.ndarray, R: np.ndarray, *, step_size: int, lengths: Sequence[float], frame_period: float,
    single_precision: bool,
) -> SequenceErrors:
    """:func:`kitti_sequence_errors` of validated poses ``G`` (ground truth), ``R`` (result)."""
    ft = np.float32 if single_precision else np.float64
    if step_size < 1:
        raise EliotError(f"step_size must be >= 1, got {step_size}")
    if len(G) == 0:
        return empty_errors(single_precision)
    dist = _distances(G, ft)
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
        return empty_errors(single_precision)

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
