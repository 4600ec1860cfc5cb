"""The map of a run: its scans placed by the estimated poses, voxel-downsampled.

:class:`VoxelMap` takes scans one at a time (``add(points, T_world_lidar)``) and keeps one
point per cube of ``voxel_size``: the centroid of the points that fell in it, with their
mean intensity (as stored by the dataset: the map keeps the data's intensity scale). Its
points are in the world frame of the poses: for a run's estimate, the LiDAR frame of the
run's first scan (x forward, y left, z up), not KITTI's camera frame.

Memory is bounded by :attr:`MapSettings.max_points`: whenever the map holds more cubes,
the voxel size grows (by the factor that brings it under the cap, at least
:data:`GROWTH`) and the map is merged on the coarser grid; :meth:`VoxelMap.points` then
warns once, naming the size it ended at. What the map holds beyond the cap is one batch
of downsampled scans waiting to be merged (:data:`MERGE_POINTS` points or the map's size,
whichever is larger).

:func:`build_map` is the one-call form over a dataset (or a list of scans) and its poses;
:class:`~eliot_lo.odometry.pipeline.OdometryPipeline` builds the same map during a run
(``map=MapSettings(...)``) and :mod:`eliot_lo.odometry.results` writes it as ``map.ply``
(:func:`write_map`: binary PLY, vertex ``x y z intensity`` float32, what Open3D,
CloudCompare and :func:`eliot_lo.io.scans.read_scan` read).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from eliot_lo.core.geometry import transform_points, voxel_keys
from eliot_lo.errors import EliotError

__all__ = [
    "DEFAULT_MAX_POINTS",
    "DEFAULT_VOXEL_SIZE",
    "MapSettings",
    "VoxelMap",
    "build_map",
    "voxel_downsample",
    "write_map",
]

DEFAULT_VOXEL_SIZE = 0.2  # m
DEFAULT_MAX_POINTS = 4_000_000  # 64 MB of PLY; 40 bytes a point while built, as much again pending
GROWTH = 1.25  # the least factor by which a voxel size over the cap grows
MERGE_POINTS = 1_000_000  # downsampled scan points gathered before a merge into the map


class MapSettings(BaseModel):
    """How a run's map is made (``eliot odometry --save-map``, ``--map-voxel``, ``--map-max-points``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    voxel_size: float = Field(DEFAULT_VOXEL_SIZE, gt=0, description="edge of the map's cubes (m): one point each")
    max_points: int = Field(DEFAULT_MAX_POINTS, ge=1, description="most points of the map; the voxel size grows beyond")


def _merge(sums: np.ndarray, counts: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Sum the rows of ``sums`` (x, y, z, intensity sums) and ``counts`` that share a cube of
    ``voxel_size`` (keyed by their centroids, which lie in their own cubes)."""
    keys = voxel_keys(sums[:, :3] / counts[:, None], voxel_size)
    unique, inverse = np.unique(keys, return_inverse=True)
    out = np.zeros((len(unique), 4))
    for j in range(4):
        out[:, j] = np.bincount(inverse, weights=sums[:, j], minlength=len(unique))
    return out, np.bincount(inverse, weights=counts, minlength=len(unique))


def _placed(points: np.ndarray, T_world_lidar: np.ndarray | None) -> np.ndarray:
    """``(N, 4)`` float64 x, y, z placed by ``T_world_lidar`` (``None``: as given) and the
    intensity of ``points`` ``(N, >= 4)``, rows with a non-finite value dropped."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 4:
        raise EliotError(f"map: points must have shape (N, 4), got {pts.shape}")
    pts = pts[:, :4].astype(np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    return pts if T_world_lidar is None else transform_points(np.asarray(T_world_lidar, dtype=np.float64), pts)


def voxel_downsample(points: np.ndarray, voxel_size: float, *, T_world_lidar: np.ndarray | None = None) -> np.ndarray:
    """``points`` ``(N, >= 4)`` placed by ``T_world_lidar`` (default: as given), one point per
    cube of ``voxel_size``: the centroid and mean intensity of its points -> ``(M, 4)`` float32."""
    sums = _placed(points, T_world_lidar)
    sums, counts = _merge(sums, np.ones(len(sums)), float(voxel_size))
    return (sums / counts[:, None]).astype(np.float32)


class VoxelMap:
    """A map built scan by scan (see the module docs); ``settings`` default :class:`MapSettings`."""

    def __init__(self, settings: MapSettings | None = None):
        self.settings = settings or MapSettings()
        self.voxel_size = float(self.settings.voxel_size)  # grows past max_points
        self.scans = 0
        self._sums = np.zeros((0, 4))  # per cube: x, y, z, intensity sums
        self._counts = np.zeros(0)  # per cube: points summed
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._pending_points = 0
        self._warned = False

    def add(self, points: np.ndarray, T_world_lidar: np.ndarray) -> None:
        """Add the scan ``points`` ``(N, >= 4)`` (LiDAR frame; rows with a non-finite value
        are dropped) placed by ``T_world_lidar`` ``(4, 4)``."""
        sums = _placed(points, T_world_lidar)
        self.scans += 1
        if len(sums):
            sums, counts = _merge(sums, np.ones(len(sums)), self.voxel_size)
            self._pending.append((sums, counts))
            self._pending_points += len(counts)
        if self._pending_points >= max(MERGE_POINTS, len(self._counts)):
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            sums = np.concatenate([self._sums, *(s for s, _ in self._pending)])
            counts = np.concatenate([self._counts, *(c for _, c in self._pending)])
            self._pending, self._pending_points = [], 0
            self._sums, self._counts = _merge(sums, counts, self.voxel_size)
        cap = self.settings.max_points
        while len(self._counts) > cap:  # a surface's cubes fall with the square of their size
            self.voxel_size *= max(GROWTH, float(np.sqrt(len(self._counts) / cap)))
            self._sums, self._counts = _merge(self._sums, self._counts, self.voxel_size)

    def __len__(self) -> int:
        self._flush()
        return len(self._counts)

    def points(self) -> np.ndarray:
        """The map, ``(M, 4)`` float32 (x, y, z in the world frame, mean intensity), at most
        ``max_points`` rows; warns (once) when the voxel size had to grow to stay under it."""
        self._flush()
        if self.voxel_size != self.settings.voxel_size and not self._warned:
            self._warned = True
            warnings.warn(
                f"map: more than {self.settings.max_points} points at voxel size {self.settings.voxel_size:g} m; "
                f"voxel size grown to {self.voxel_size:.3g} m (raise --map-max-points for a finer map)",
                UserWarning, stacklevel=2,
            )
        return (self._sums / self._counts[:, None]).astype(np.float32)

    def summary(self) -> dict[str, Any]:
        """What ``metrics.json`` records of the map: its points, scans and final voxel size."""
        return {"points": len(self), "scans": self.scans, "voxel_size": self.voxel_size,
                "voxel_size_asked": self.settings.voxel_size, "max_points": self.settings.max_points}


def build_map(
    scans: Any, T_world_lidar: np.ndarray, settings: MapSettings | None = None, *, first_frame: int = 0,
    use: Sequence[bool] | np.ndarray | None = None,
) -> np.ndarray:
    """The map of ``scans`` (a dataset of :mod:`eliot_lo.io.dataset`, or a list of ``(N, 4)``
    scans) placed by ``T_world_lidar`` ``(K, 4, 4)``: pose ``k`` places scan ``first_frame + k``
    (a results folder's ``poses.npy`` and its ``config.yaml`` ``dataset.first_frame``).
    ``use``: ``(K,)`` which of them to add (e.g. the frames of ``frames.csv`` with status
    ``ok``; default all) -> ``(M, 4)`` float32 (:meth:`VoxelMap.points`)."""
    from eliot_lo.io.dataset import as_dataset

    dataset = as_dataset(scans)
    poses = np.asarray(T_world_lidar, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise EliotError(f"map: poses must have shape (K, 4, 4), got {poses.shape}")
    if first_frame < 0 or first_frame + len(poses) > len(dataset):
        raise EliotError(f"map: {len(poses)} poses from frame {first_frame}, but the dataset has {len(dataset)} frames")
    keep = np.ones(len(poses), dtype=bool) if use is None else np.asarray(use, dtype=bool)
    if keep.shape != (len(poses),):
        raise EliotError(f"map: use must have one flag per pose ({len(poses)}), got {keep.shape}")
    vmap = VoxelMap(settings)
    for k in np.flatnonzero(keep):
        vmap.add(dataset[first_frame + int(k)], poses[k])
    return vmap.points()


def write_map(path: str | Path, points: np.ndarray) -> Path:
    """Write the map ``points`` ``(M, 4)`` as a binary PLY (see the module docs), atomically."""
    from eliot_lo.io.scans import write_ply

    return write_ply(path, points)
