"""The estimator contract every odometry method implements (learned or classic).

Modelled on KISS-ICP's pipeline (Vizzo et al., "KISS-ICP: In Defense of Point-to-Point ICP",
RA-L 2023): scans go in one at a time, poses come out::

    est = make_estimator("gicp")
    for points in dataset:               # (N, 4) float32: x, y, z, intensity (LiDAR frame)
        T_world_lidar = est.register_frame(points, timestamp)
    trajectory = np.stack(est.poses)     # (N, 4, 4), the world is the first LiDAR frame

What the base class does for every method, so that the methods only implement the
registration itself (:meth:`Estimator._register`):

* validation of the input scan (:func:`as_scan`: shape ``(N, 4)``, non-finite rows
  dropped, physical coordinates, enough points; :func:`check_voxels`: spread over at least
  :attr:`Estimator.min_voxels` cells of :attr:`Estimator.voxel_size` m, the one rule for a
  scan too small to register, the same for every method), raising
  :class:`~eliot_lo.errors.EliotError`;
* the first frame defines the world: ``T_world_lidar_0 = I``;
* the constant-velocity prediction ``T_world_pred = T_world_{k-1} @ T_{k-2}_{k-1}`` handed
  to the method as its initial guess (the motion model of KISS-ICP and of most
  frame-to-frame ICP odometry);
* :meth:`Estimator.skip_frame`: a frame that could not be read is replaced by the
  constant-velocity prediction, and the method keeps registering the next frame against its
  last *registered* frame (the guess then spans the gap);
* :meth:`Estimator.register_many`: the one loop over consecutive frames, with the one skip
  and error policy (what the pipeline runs, one frame or a batch at a time): a frame that
  was not read (``None``), that is not a plausible scan or that the method rejects
  (:class:`~eliot_lo.errors.EliotError` while preparing or registering it) is skipped as
  above, and each frame's :class:`FrameOutcome` says what happened;
* deskew (:attr:`Estimator.deskew`, every method's ``deskew`` setting): each scan is moved
  into the sensor frame of its timestamp before the method sees it
  (:meth:`Estimator.deskew_scan`, :mod:`eliot_lo.odometry.deskew`), from its per-point times
  where the data has them (``point_times``: seconds from the scan's timestamp), else from the
  azimuth, with the motion of the constant-velocity prediction; a method that deskews with
  its own motion overrides :meth:`Estimator.deskew_scan` to hand the scan and its points'
  seconds (:meth:`Estimator.point_seconds`) to its registration. Frames are then registered
  one at a time (each needs the motion registered before it).

A method registers a frame in three steps, each a hook: :meth:`Estimator._prepare` (per
scan, e.g. ELiOT's crop and point budget; an error skips that frame),
:meth:`Estimator._batch` (work shared by the frames of one call, e.g. ELiOT encoding them in
one batch; default: none) and :meth:`Estimator._register` (the pose, in frame order).
:meth:`Estimator.register_frame` runs the same steps for one frame and raises instead of
skipping.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from eliot_lo.core.geometry import inverse, voxel_keys
from eliot_lo.core.metrics import KITTI_FRAME_PERIOD
from eliot_lo.errors import EliotError

__all__ = [
    "MAX_COORDINATE", "MIN_VOXELS", "VOXEL_SIZE", "Estimator", "FrameOutcome", "FrameToFrameEstimator", "as_scan",
    "check_voxels",
]

#: m; a LiDAR point farther than this along any axis is not a measurement. No LiDAR ranges
#: 10 km (automotive sensors: 100-300 m, long-range ones ~1 km); such values come from a
#: damaged file, a wrong format or dtype, or random bytes. It also keeps small_gicp's 21-bit
#: voxel coordinates in range down to 1 cm voxels (2^20 x 0.01 m = 10.5 km).
MAX_COORDINATE = 1.0e4


def as_scan(points: np.ndarray, *, min_points: int = 1, what: str = "scan") -> np.ndarray:
    """Validate a scan -> contiguous ``(M, 4)`` float32 without non-finite rows.

    Accepts ``(N, 3)`` (intensity set to 0) or ``(N, 4)`` arrays of any real dtype. Rows with
    NaN/Inf (the "no return" points of organised clouds) are dropped. Raises
    :class:`EliotError` when the shape is wrong, when any point lies farther than
    :data:`MAX_COORDINATE` from the sensor along an axis (not a LiDAR scan: the whole scan
    is rejected rather than the absurd points quietly dropped), or when fewer than
    ``min_points`` remain.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise EliotError(f"{what} must have shape (N, 4) (x, y, z, intensity), got {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number):
        raise EliotError(f"{what} must be numeric, got dtype {pts.dtype}")
    if pts.shape[1] == 3:
        pts = np.column_stack([pts, np.zeros(len(pts), dtype=pts.dtype)])
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    # flat reductions first (a clean scan of 120k points: ~0.3 ms); the per-row passes
    # (~9 ms: reductions along a 4-wide axis) only when a row has to be dropped or counted
    if not np.isfinite(pts).all():
        pts = pts[np.isfinite(pts).all(axis=1)]
    xyz = pts[:, :3]
    # the bound over the whole contiguous array first (intensities rarely pass 1e4), the
    # strided x, y, z columns only when it is exceeded
    if len(pts) and max(-float(pts.min()), float(pts.max())) > MAX_COORDINATE and (
        max(-float(xyz.min()), float(xyz.max())) > MAX_COORDINATE
    ):
        absurd = int(np.count_nonzero(np.abs(xyz).max(axis=1) > MAX_COORDINATE))
        raise EliotError(
            f"{what}: {absurd} of {len(pts)} points lie beyond {MAX_COORDINATE:g} m "
            "(not a LiDAR scan: a damaged file, or the wrong format or dtype?)"
        )
    if len(pts) < min_points:
        raise EliotError(f"{what} has {len(pts)} valid points, at least {min_points} needed")
    return pts


#: a scan must occupy at least MIN_VOXELS cells of VOXEL_SIZE m to be registered (the
#: classic methods' defaults, ``ClassicConfig.min_voxels`` / ``downsampling_resolution``)
MIN_VOXELS = 100
VOXEL_SIZE = 0.25
_SAMPLE = 1024  # points looked at first; the whole scan only when they occupy too few cells


def _occupied(xyz: np.ndarray, size: float) -> int:
    return len(np.unique(voxel_keys(xyz, size)))  # |x| <= MAX_COORDINATE: within the keys' range


def check_voxels(pts: np.ndarray, *, voxel_size: float = VOXEL_SIZE, min_voxels: int = MIN_VOXELS) -> None:
    """Raise :class:`EliotError` when the points of a valid scan (:func:`as_scan`) occupy
    fewer than ``min_voxels`` cells of ``voxel_size`` m (all at one place: nothing to align)."""
    xyz = pts[:, :3]
    step = max(1, len(xyz) // _SAMPLE)
    n = _occupied(xyz[::step], voxel_size)
    if n < min_voxels and step > 1:  # a lower bound only: count them all
        n = _occupied(xyz, voxel_size)
    if n < min_voxels:
        raise EliotError(
            f"scan has {n} points after {voxel_size:g} m voxel downsampling, at least {min_voxels} "
            "needed to register it (min_voxels)"
        )


@dataclass(frozen=True)
class FrameOutcome:
    """What :meth:`Estimator.register_many` did with one frame."""

    pose: np.ndarray  # (4, 4) T_world_lidar
    #: ``ok``; ``failed``: registered, but the method gave up and kept its guess
    #: (:meth:`Estimator.gave_up`); ``skipped``: carried forward (:meth:`Estimator.skip_frame`)
    status: Literal["ok", "failed", "skipped"]
    #: why a frame given as a scan was skipped (``None`` for a frame given as ``None``)
    error: EliotError | None = None


class Estimator(abc.ABC):
    """Base class of the odometry estimators (the project's one contract).

    Public API: :meth:`register_frame`, :meth:`register_many`, :meth:`skip_frame`,
    :attr:`poses`, :attr:`last_pose`, :attr:`timestamps`, :meth:`reset`, :attr:`name`,
    :meth:`config`, :attr:`batch_size`.

    Subclasses implement :meth:`_register` (and :meth:`_reset` for their own state) and may
    override :meth:`_prepare`, :meth:`_batch` (then set :attr:`batched`), :meth:`_on_skip`
    and :meth:`gave_up`.
    """

    #: method name as used by :func:`~eliot_lo.odometry.make_estimator`
    name: str = "estimator"
    #: fewest valid points a scan must have (checked before :meth:`_prepare`)
    min_points: int = 10
    #: fewest cells of ``voxel_size`` m its points must occupy (:func:`check_voxels`)
    min_voxels: int = MIN_VOXELS
    voxel_size: float = VOXEL_SIZE
    #: whether :meth:`_batch` shares work across frames, so that :meth:`register_many` of
    #: several frames is faster than one call per frame (ELiOT's offline batched mode)
    batched: bool = False
    #: whether scans are deskewed before registration (:meth:`deskew_scan`; the method's
    #: ``deskew`` setting)
    deskew: bool = False

    def __init__(self) -> None:
        self._poses: list[np.ndarray] = []
        self._timestamps: list[float | None] = []
        self._skipped: list[bool] = []
        self._sweep: float | None = None  # s; the shortest interval between timestamps so far

    # ------------------------------------------------------------------ public API

    def register_frame(
        self, points: np.ndarray, timestamp: float | None = None, point_times: np.ndarray | None = None
    ) -> np.ndarray:
        """Register the next scan; returns its pose ``T_world_lidar`` ``(4, 4)`` float64.

        ``point_times``: ``(N,)`` seconds of each point from ``timestamp`` (the data's own,
        for :attr:`deskew`; ``None``: from the azimuth when deskewing, else unused).
        Raises :class:`EliotError` for a scan that is not plausible or that the method
        rejects (nothing is recorded then); :meth:`register_many` skips such frames instead.
        """
        item = self._batch([self._prepare(self._deskewed(points, timestamp, point_times))])[0]
        return self._commit(item, timestamp)

    def register_many(
        self,
        frames: Sequence[np.ndarray | None],
        timestamps: Sequence[float | None] | None = None,
        point_times: Sequence[np.ndarray | None] | None = None,
    ) -> list[FrameOutcome]:
        """Register consecutive frames (``None``: a frame that could not be read);
        ``point_times``: each frame's per-point times or ``None`` (see :meth:`register_frame`).

        The skip and error policy of every run: a frame that is ``None``, that is not a
        plausible scan (:func:`as_scan`) or that the method rejects (an :class:`EliotError`
        from :meth:`_prepare` or :meth:`_register`) is skipped (:meth:`skip_frame`: its pose
        carried forward by constant velocity, the method's reference kept) and the run goes
        on. The poses equal those of one :meth:`register_frame` / :meth:`skip_frame` call
        per frame, however the frames are split into calls. An error of :meth:`_batch`
        (work shared by all the frames) propagates.
        """
        timestamps = [None] * len(frames) if timestamps is None else list(timestamps)
        if len(timestamps) != len(frames):
            raise EliotError(f"{len(timestamps)} timestamps for {len(frames)} frames")
        point_times = [None] * len(frames) if point_times is None else list(point_times)
        if len(point_times) != len(frames):
            raise EliotError(f"{len(point_times)} per-point times for {len(frames)} frames")
        if self.deskew and len(frames) > 1:  # each frame's motion needs the frames before it
            return [o for f, t, p in zip(frames, timestamps, point_times) for o in self.register_many([f], [t], [p])]
        errors: dict[int, EliotError] = {}
        ready: dict[int, Any] = {}
        for i, frame in enumerate(frames):
            if frame is None:
                continue
            try:
                ready[i] = self._prepare(self._deskewed(frame, timestamps[i], point_times[i]))
            except EliotError as exc:
                errors[i] = exc
        items = dict(zip(ready, self._batch(list(ready.values())))) if ready else {}
        out = []
        for i, timestamp in enumerate(timestamps):
            if i in items:
                try:
                    pose = self._commit(items[i], timestamp)
                    out.append(FrameOutcome(pose, "failed" if self.gave_up() else "ok"))
                    continue
                except EliotError as exc:
                    errors[i] = exc
            out.append(FrameOutcome(self.skip_frame(timestamp), "skipped", errors.get(i)))
        return out

    def _scan(self, points: np.ndarray) -> np.ndarray:
        """``points`` validated by the rules of every method (:func:`as_scan`, :func:`check_voxels`)."""
        scan = as_scan(points, min_points=self.min_points)
        check_voxels(scan, voxel_size=self.voxel_size, min_voxels=self.min_voxels)
        return scan

    def _deskewed(self, points: np.ndarray, timestamp: float | None, point_times: np.ndarray | None) -> np.ndarray:
        """The validated scan (:meth:`_scan`), deskewed when :attr:`deskew` is on."""
        if not self.deskew:
            return self._scan(points)
        pts = np.asarray(points)
        if point_times is not None:
            times = np.asarray(point_times, dtype=np.float64).reshape(-1)
            if pts.ndim != 2 or len(times) != len(pts):
                raise EliotError(f"{len(times)} per-point times for a scan of shape {pts.shape}")
            if np.issubdtype(pts.dtype, np.number):  # rows as_scan drops go with their times
                keep = np.isfinite(times) & np.isfinite(pts).all(axis=1)
                if not keep.all():
                    pts, times = pts[keep], times[keep]
            point_times = times
        return self.deskew_scan(self._scan(pts), timestamp, point_times)

    def deskew_scan(self, scan: np.ndarray, timestamp: float | None, point_times: np.ndarray | None) -> np.ndarray:
        """A validated scan moved into the sensor frame of ``timestamp``
        (:func:`~eliot_lo.odometry.deskew.deskew_points`), for the frame registered next.

        The motion is the constant-velocity prediction's, ``T_{k-2}_{k-1}`` over the interval
        of their timestamps (none before two frames: the scan as it is). The points' times:
        ``point_times`` (seconds from ``timestamp``), else the azimuth rule
        (:func:`~eliot_lo.odometry.deskew.azimuth_times`) with one sweep per scan: the
        shortest interval between the timestamps so far (a dropped scan widens an interval,
        never narrows it). Without timestamps an interval is KITTI's 0.1 s.
        """
        from eliot_lo.odometry.deskew import deskew_points

        if len(self._poses) < 2:
            return scan
        T_motion = inverse(self._poses[-2]) @ self._poses[-1]
        t0, t1 = self._timestamps[-2], self._timestamps[-1]
        interval = t1 - t0 if t0 is not None and t1 is not None and t1 > t0 else KITTI_FRAME_PERIOD
        return deskew_points(scan, self.point_seconds(scan, timestamp, point_times) / interval, T_motion)

    def point_seconds(self, scan: np.ndarray, timestamp: float | None, point_times: np.ndarray | None) -> np.ndarray:
        """``(N,)`` seconds of each point of ``scan`` from ``timestamp``: ``point_times`` where
        the data has them, else the azimuth rule (:func:`~eliot_lo.odometry.deskew.azimuth_times`)
        times one sweep, the shortest interval between the timestamps so far, this one's
        included (KITTI's 0.1 s before two timestamps)."""
        from eliot_lo.odometry.deskew import azimuth_times

        if point_times is not None:
            return np.asarray(point_times, dtype=np.float64).reshape(-1)
        return azimuth_times(scan) * (self._narrowed_sweep(timestamp) or KITTI_FRAME_PERIOD)

    def _narrowed_sweep(self, timestamp: float | None) -> float | None:
        """The shortest interval between the timestamps so far, the step from the last one
        to ``timestamp`` included (None while there is none)."""
        last = self._timestamps[-1] if self._timestamps else None
        if timestamp is None or last is None or not timestamp > last:
            return self._sweep
        step = float(timestamp) - last
        return step if self._sweep is None else min(self._sweep, step)

    def skip_frame(self, timestamp: float | None = None) -> np.ndarray:
        """Account for a frame that could not be read: its pose is the constant-velocity
        prediction, and the method's reference (its last registered scan) is kept."""
        T_world_pred = self.predict()
        self._on_skip(T_world_pred, timestamp)
        self._append(T_world_pred, timestamp, skipped=True)
        return T_world_pred.copy()

    def predict(self) -> np.ndarray:
        """Constant-velocity prediction of the next pose: ``T_{k-1} @ inv(T_{k-2}) T_{k-1}``.

        Identity for the first frame, the last pose for the second.
        """
        if not self._poses:
            return np.eye(4)
        if len(self._poses) == 1:
            return self._poses[-1].copy()
        T_km2_km1 = inverse(self._poses[-2]) @ self._poses[-1]
        return self._poses[-1] @ T_km2_km1

    def gave_up(self) -> bool:
        """Whether the method gave up on the frame it registered last and kept the
        constant-velocity guess (small_gicp: too few inliers, a divergence); default never."""
        return False

    @property
    def batch_size(self) -> int:
        """Frames per :meth:`register_many` call the method is set up for (its own setting,
        e.g. ELiOT's ``batch_size``; 1 for a method that does not batch)."""
        return 1

    @property
    def poses(self) -> list[np.ndarray]:
        """Poses ``T_world_lidar`` of all frames so far (copies)."""
        return [T.copy() for T in self._poses]

    @property
    def last_pose(self) -> np.ndarray:
        """Pose of the latest frame (identity before the first)."""
        return self._poses[-1].copy() if self._poses else np.eye(4)

    @property
    def timestamps(self) -> list[float | None]:
        return list(self._timestamps)

    @property
    def skipped(self) -> list[bool]:
        """Per frame: ``True`` where the pose was carried forward by :meth:`skip_frame`."""
        return list(self._skipped)

    def reset(self) -> None:
        """Forget every frame (the next one defines a new world)."""
        self._poses.clear()
        self._timestamps.clear()
        self._skipped.clear()
        self._sweep = None
        self._reset()

    def expect_intensity_scale(self, scale: float | None) -> None:
        """The stored intensity that means full reflectance in the scans to come (a dataset's
        ``intensity_scale``; None: unknown), told by the pipeline before the first frame.
        Methods that do not read intensity ignore it."""

    def config(self) -> dict[str, Any]:
        """The resolved settings of the method (JSON-serialisable), written to results."""
        return {"method": self.name}

    def __len__(self) -> int:
        return len(self._poses)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, frames={len(self)})"

    # ------------------------------------------------------------------ for subclasses

    @abc.abstractmethod
    def _register(
        self, points: Any, timestamp: float | None, T_world_pred: np.ndarray
    ) -> np.ndarray:
        """Estimate ``T_world_lidar`` of ``points`` (what :meth:`_batch` made of the scan;
        by default the validated ``(M, 4)`` float32 scan itself).

        ``T_world_pred`` is the constant-velocity prediction (identity for the first frame).
        """

    def _prepare(self, scan: np.ndarray) -> Any:
        """Per-scan work before registration (called in frame order; an :class:`EliotError`
        skips the frame in :meth:`register_many`); default: the validated scan itself."""
        return scan

    def _batch(self, prepared: list[Any]) -> list[Any]:
        """Work shared by the prepared frames of one call, in frame order -> one item per
        frame for :meth:`_register`; default: none (the items as given)."""
        return prepared

    def _commit(self, item: Any, timestamp: float | None) -> np.ndarray:
        """Register one prepared frame against the constant-velocity prediction and record it."""
        T_world_pred = self.predict()
        T_world_lidar = np.asarray(self._register(item, timestamp, T_world_pred), dtype=np.float64)
        if T_world_lidar.shape != (4, 4) or not np.all(np.isfinite(T_world_lidar)):
            raise EliotError(f"{self.name}: registration returned an invalid pose")
        self._append(T_world_lidar, timestamp, skipped=False)
        return T_world_lidar.copy()

    def _reset(self) -> None:
        """Drop the method's own state (reference scan, caches, maps)."""

    def _on_skip(self, T_world_pred: np.ndarray, timestamp: float | None) -> None:
        """Hook called when a frame is skipped (default: nothing, keep the reference)."""

    def _append(self, T: np.ndarray, timestamp: float | None, *, skipped: bool) -> None:
        self._sweep = self._narrowed_sweep(timestamp)
        self._poses.append(np.asarray(T, dtype=np.float64).copy())
        self._timestamps.append(None if timestamp is None else float(timestamp))
        self._skipped.append(skipped)


class FrameToFrameEstimator(Estimator):
    """An estimator that registers each scan to the previous registered one.

    Subclasses implement :meth:`_first` (store the first reference) and :meth:`_pair`
    (``T_ref_current`` given a guess); the base turns that into world poses and keeps the
    pose of the reference frame, so a skipped frame simply widens the gap.
    """

    def __init__(self) -> None:
        super().__init__()
        self._T_world_ref: np.ndarray | None = None

    def _register(self, points, timestamp, T_world_pred):
        if self._T_world_ref is None:
            self._first(points, timestamp)
            self._T_world_ref = T_world_pred.copy()
            return T_world_pred
        T_ref_guess = inverse(self._T_world_ref) @ T_world_pred
        T_ref_current = self._pair(points, timestamp, T_ref_guess)
        T_world_lidar = self._T_world_ref @ T_ref_current
        self._T_world_ref = T_world_lidar.copy()
        return T_world_lidar

    @abc.abstractmethod
    def _first(self, points: np.ndarray, timestamp: float | None) -> None:
        """Take ``points`` as the reference for the next frame."""

    @abc.abstractmethod
    def _pair(self, points: np.ndarray, timestamp: float | None, T_ref_guess: np.ndarray) -> np.ndarray:
        """``T_ref_current`` (the motion from the reference scan to ``points``); must make
        ``points`` the new reference."""

    def _reset(self) -> None:
        self._T_world_ref = None
