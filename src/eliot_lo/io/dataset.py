"""Odometry datasets: the one contract every reader implements.

A dataset is a sequence of LiDAR scans and what is known about them, as KISS-ICP's
datasets carry their scans, timestamps, ground truth and ``apply_calibration``. The
contract (:class:`Dataset`) is what the odometry pipeline, the benchmark, ``eliot
attention`` and training's pair datasets read, and nothing else:

===================== =====================================================================
``len(ds)``           number of scans
``ds[i]``             scan ``i``: ``(N, 4)`` float32 x, y, z, intensity in the LiDAR frame
``ds.path``           the folder or file the scans come from (for messages), or ``None``
``ds.sequence_id``    a name for results and reports (``"07"``, a folder's or bag's name)
``ds.timestamps``     ``(len,)`` seconds, one per scan
``ds.gt_poses``       ``(len, 4, 4)`` ground truth ``T_world_lidar``, or ``None``
``ds.T_cam0_lidar``   ``(4, 4)``: how its LiDAR-frame poses map to the frame the KITTI devkit
                      scores (``P = T_cam0_lidar @ T_world_lidar @ inv(T_cam0_lidar)``, the
                      calibration's ``Tr``), or ``None``: scored and written as they are
``ds.scan_path(i)``   the file that holds scan ``i`` alone, or ``None`` (a bag's messages):
                      named in messages and the key of training's scan cache
``ds.close()``        release what it holds open (bags); nothing for files
``ds.intensity_scale`` the stored intensity that means full reflectance (KITTI 1.0, an
                      integer field its type's maximum), or ``None``: unknown; scans keep
                      their intensities as stored, :func:`unit_intensity` maps them to [0, 1]
===================== =====================================================================

Optional: ``ds.scan_with_times(i) -> (scan, times)``, scan ``i`` and its points' times in
seconds from ``ds.timestamps[i]`` (:func:`point_time_offsets`), ``times`` ``None`` where the
data has no time field (:class:`ScanDataset`'s default); what deskew reads
(:mod:`eliot_lo.odometry.deskew`).

:class:`ScanDataset` is the base of every reader here (:class:`~eliot_lo.io.kitti.KittiSequence`,
:class:`~eliot_lo.io.scans.ScanFolder`, :class:`~eliot_lo.io.rosbag.RosbagDataset`,
:class:`InMemoryDataset`): a reader defines ``__len__`` and ``__getitem__`` and overrides
what it knows; the rest has the documented defaults (a 10 Hz clock, no ground truth, no
calibration, no per-scan file). Readers of other formats (a user's own) may subclass it or
implement the members themselves.

:mod:`eliot_lo.io.factory` opens a path as a dataset by what it is.
:func:`as_dataset` takes a plain sequence of scans (a list of arrays) as an
:class:`InMemoryDataset` and refuses an object that implements the contract in part.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from eliot_lo.core.metrics import KITTI_FRAME_PERIOD
from eliot_lo.errors import EliotError

__all__ = [
    "CONTRACT",
    "Dataset",
    "InMemoryDataset",
    "ScanDataset",
    "as_dataset",
    "location",
    "point_time_offsets",
    "scale_of_values",
    "unit_intensity",
]

#: the members of the contract besides ``len`` and indexing
CONTRACT = ("path", "sequence_id", "timestamps", "gt_poses", "T_cam0_lidar", "scan_path", "close")


class Dataset(Protocol):
    """The dataset contract (see the module docs); :class:`ScanDataset` implements it."""

    path: Path | None
    sequence_id: str
    intensity_scale: float | None

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> np.ndarray: ...

    @property
    def timestamps(self) -> np.ndarray: ...

    @property
    def gt_poses(self) -> np.ndarray | None: ...

    @property
    def T_cam0_lidar(self) -> np.ndarray | None: ...

    def scan_path(self, index: int) -> Path | None: ...

    def close(self) -> None: ...


class ScanDataset:
    """Base of the datasets: the contract's defaults, iteration and ``with`` support.

    Subclasses define ``__len__`` and ``__getitem__``; they override ``timestamps``
    (default: ``i * frame_period``, KITTI's 10 Hz), ``gt_poses`` (default ``None``),
    ``calib`` (default ``None``; ``T_cam0_lidar`` is its ``Tr``), ``scan_path`` (default
    ``None``) and ``close`` (default: nothing) where they know better.
    """

    path: Path | None = None
    sequence_id: str = ""
    intensity_scale: float | None = None  # unknown unless the reader knows it
    gt_poses: np.ndarray | None = None
    calib: Any = None  # a KittiCalib (Tr = T_cam0_velo) where the data has calib.txt
    frame_period: float = KITTI_FRAME_PERIOD

    def __len__(self) -> int:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def __getitem__(self, index: int) -> np.ndarray:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self[i]

    @property
    def timestamps(self) -> np.ndarray:
        """Seconds per scan; this default is a clock at ``frame_period`` (10 Hz) from 0."""
        return np.arange(len(self), dtype=np.float64) * self.frame_period

    @property
    def T_cam0_lidar(self) -> np.ndarray | None:
        """The calibration's ``Tr`` (``T_cam0_velo``), or ``None`` without one."""
        return None if self.calib is None else np.asarray(self.calib.Tr, dtype=np.float64)

    def scan_path(self, index: int) -> Path | None:
        """The file holding scan ``index`` alone; ``None`` here (no per-scan file)."""
        return None

    def scan_with_times(self, index: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Scan ``index`` and its points' times (seconds from its timestamp); here ``None``
        (no time field): readers of formats with one override it."""
        return self[index], None

    def close(self) -> None:
        """Release what the dataset holds open; nothing here."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class InMemoryDataset(ScanDataset):
    """Scans already in memory (a list of ``(N, 4)`` arrays, or any sequence of them) as a
    dataset, with optional ``timestamps``, ``gt_poses`` (``T_world_lidar``) and
    ``T_cam0_lidar``. The scans are indexed as given (not copied). ``intensity_scale``: the
    stored value of full reflectance, else decided from the first scan (:func:`scale_of_values`)."""

    def __init__(
        self,
        scans: Sequence[np.ndarray],
        *,
        timestamps: np.ndarray | None = None,
        gt_poses: np.ndarray | None = None,
        T_cam0_lidar: np.ndarray | None = None,
        sequence_id: str = "",
        intensity_scale: float | None = None,
    ):
        self.scans = scans
        self._given_scale = intensity_scale
        n = len(scans)
        self.sequence_id = str(sequence_id)
        self._timestamps = None if timestamps is None else self._checked(timestamps, (n,), "timestamps")
        self.gt_poses = None if gt_poses is None else self._checked(gt_poses, (n, 4, 4), "ground-truth poses")
        self._Tr = None if T_cam0_lidar is None else self._checked(T_cam0_lidar, (4, 4), "T_cam0_lidar")

    @staticmethod
    def _checked(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != shape:
            raise EliotError(f"{what} must have shape {shape}, got {arr.shape}")
        return arr

    def __repr__(self) -> str:
        return f"InMemoryDataset(len={len(self)})"

    def __len__(self) -> int:
        return len(self.scans)

    def __getitem__(self, index: int) -> np.ndarray:
        return self.scans[index]

    @property
    def timestamps(self) -> np.ndarray:
        return super().timestamps if self._timestamps is None else self._timestamps

    @property
    def T_cam0_lidar(self) -> np.ndarray | None:
        return self._Tr

    @property
    def intensity_scale(self) -> float | None:
        if self._given_scale is not None or len(self) == 0:
            return self._given_scale
        return scale_of_values(np.asarray(self.scans[0])[:, 3])


def scale_of_values(intensity: np.ndarray) -> float | None:
    """The full-reflectance value of float intensities, decided from one scan's values: a
    largest finite value <= 1 is 1.0, <= 255 is 255, <= 65535 is 65535, else ``None``."""
    values = np.asarray(intensity, dtype=np.float64)
    values = values[np.isfinite(values)]
    top = float(values.max()) if values.size else 0.0
    return next((float(s) for s in (1.0, 255.0, 65535.0) if top <= s), None)


def unit_intensity(points: np.ndarray, scale: float) -> np.ndarray:
    """A copy of ``points`` ``(N, 4)`` with the intensity mapped to [0, 1] by ``scale`` (the
    stored value of full reflectance, a dataset's :attr:`intensity_scale`): a NaN or negative
    intensity becomes 0, one above ``scale`` 1. Rows with a NaN x, y or z are left as they
    are (the code that drops such points drops them)."""
    if scale is None or not np.isfinite(scale) or scale <= 0:
        raise EliotError(f"intensity scale must be a positive number, got {scale}")
    out = np.array(points, dtype=np.float32, copy=True)
    if out.ndim != 2 or out.shape[1] != 4:
        raise EliotError(f"points must have shape (N, 4), got {out.shape}")
    rows = ~np.isnan(out[:, :3]).any(axis=1)
    i = out[rows, 3] / np.float32(scale)
    out[rows, 3] = np.clip(np.nan_to_num(i, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return out


#: a sweep lasts less than this (s): a span of per-point times beyond it is in ms, us or ns
_MAX_SWEEP = 1.0
#: times beyond this (s) are absolute (a clock since an epoch), not offsets within a scan
_ABSOLUTE = 1.0e3


def point_time_offsets(values: np.ndarray, timestamp: float | None, path: Any = None) -> np.ndarray:
    """Per-point times of a scan's time field -> ``(N,)`` float64 seconds from the scan's
    ``timestamp`` (the frame deskew moves the points into).

    The unit is the first of s, ms, us, ns in which the span of the values is under a
    second (a sweep: Velodyne drivers' ``time`` in s, Ouster's ``t`` in ns). Values beyond
    1000 s are absolute (Hesai's ``timestamp``): ``timestamp`` is subtracted when it lies
    within a second of them, else their middle ``(min + max) / 2`` (the clocks differ).
    Smaller values are offsets from the scan's timestamp already (the message header stamp
    of ROS drivers). :class:`EliotError` naming ``path`` for non-finite times.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if not np.isfinite(v).all():
        raise EliotError(f"{int(np.count_nonzero(~np.isfinite(v)))} per-point times are not finite", path=path)
    if v.size == 0:
        return v
    lo, hi = float(v.min()), float(v.max())
    scale = next((s for s in (1.0, 1e-3, 1e-6, 1e-9) if (hi - lo) * s < _MAX_SWEEP), 1e-9)
    v = (v - lo) * scale + lo * scale  # exact for large clocks: the span first
    lo, hi = lo * scale, hi * scale
    if max(abs(lo), abs(hi)) <= _ABSOLUTE:
        return v
    if timestamp is not None and lo - _MAX_SWEEP <= float(timestamp) <= hi + _MAX_SWEEP:
        return v - float(timestamp)
    return v - 0.5 * (lo + hi)


def _has(obj: Any, name: str) -> bool:
    """``obj`` has member ``name``, found without running a property (no file is read)."""
    try:
        inspect.getattr_static(obj, name)
    except AttributeError:
        return False
    return True


def location(ds: Dataset, index: int | None = None) -> Path | None:
    """What a message about scan ``index`` of ``ds`` names: the scan's own file where it has
    one (KITTI, scan folders), else the dataset's folder or file (bags), else ``None``."""
    if index is not None:
        try:
            found = ds.scan_path(index)
        except (IndexError, OSError, EliotError):  # pragma: no cover - defensive
            found = None
        if found is not None:
            return Path(found)
    return None if ds.path is None else Path(ds.path)


def as_dataset(obj: Any) -> Dataset:
    """``obj`` as a :class:`Dataset`: a :class:`ScanDataset` or an object with every member
    of the contract as it is; a plain sequence of scans (``len`` and indexing, none of the
    contract's other members) as an :class:`InMemoryDataset` view. An object with only some
    of the members is refused, naming the missing ones (it would lose what it has)."""
    if isinstance(obj, ScanDataset):
        return obj
    if not (_has(obj, "__len__") and _has(obj, "__getitem__")):
        raise EliotError(f"a dataset needs len() and indexing; got {type(obj).__name__}")
    present = [m for m in CONTRACT if _has(obj, m)]
    if not present:
        return InMemoryDataset(obj)
    missing = [m for m in CONTRACT if m not in present]
    if missing:
        raise EliotError(
            f"{type(obj).__name__} implements the dataset contract in part: missing {', '.join(missing)} "
            "(see eliot_lo.io.dataset; subclass ScanDataset for the defaults)"
        )
    return obj
