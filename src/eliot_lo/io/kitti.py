"""KITTI odometry layout: Velodyne scans, ``calib.txt``, ``times.txt``, ``poses/XX.txt``.

The layout (Geiger, Lenz, Urtasun, "Are we ready for autonomous driving? The KITTI vision
benchmark suite", CVPR 2012; odometry devkit ``readme.txt``)::

    ROOT/
      sequences/XX/velodyne/NNNNNN.bin   float32 x, y, z, reflectance (16 bytes a point)
      sequences/XX/calib.txt             P0..P3 (3x4 projections), Tr (3x4, velodyne -> cam0)
      sequences/XX/times.txt             seconds since the first scan, one a line
      poses/XX.txt                       12 numbers a line: row-major 3x4 T_world_cam0

Frames. Poses files are in the left (grey) camera frame: ``P_k = T_cam0world_cam0k``.
``Tr = T_cam0_velo``. The LiDAR-frame trajectory is ``T_world_lidar = inv(Tr) P Tr``
(the world is the first LiDAR frame when ``P_0`` is the identity), and back
``P = Tr T_world_lidar inv(Tr)``; see :func:`camera_to_lidar` / :func:`lidar_to_camera`.
LiDAR-frame trajectories are scored in the frame the devkit reads (:func:`devkit_frame`,
:func:`kitti_evaluate_lidar`: the camera frame when ``Tr`` is known): the pipeline, the
benchmark and training's validation all score through :func:`kitti_evaluate_lidar`.

Parsing is strict (:mod:`eliot_lo.io.text`): a wrong column count, a token that is not a
number, or NaN/Inf raise :class:`~eliot_lo.errors.EliotError` naming the file and the 1-based
line. Every writer is atomic (:mod:`eliot_lo.io.atomic`): it writes a temporary file in the
destination folder and ``os.replace`` s it, so a reader never sees a half-written file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from eliot_lo.core.geometry import is_se3
from eliot_lo.core.metrics import KITTI_FRAME_PERIOD
from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import atomic_write_bytes, atomic_write_text
from eliot_lo.io.dataset import ScanDataset
from eliot_lo.io.text import check_poses, format_rows, parse_key_values, read_table, read_text, require_file, to_4x4

__all__ = [
    "KITTI_FRAME_PERIOD",
    "KittiCalib",
    "KittiSequence",
    "camera_to_lidar",
    "devkit_frame",
    "kitti_evaluate_lidar",
    "lidar_to_camera",
    "list_sequences",
    "parse_calib",
    "read_calib",
    "read_poses",
    "read_times",
    "read_velodyne_bin",
    "sequence_name",
    "write_calib",
    "write_poses",
    "write_poses_camera_frame",
    "write_times",
    "write_velodyne_bin",
]

POINT_BYTES = 16  # 4 x float32
# KITTI_FRAME_PERIOD: 0.1 s, the HDL-64E at 10 Hz (the devkit's own, from core.metrics)


# --------------------------------------------------------------------------- scans


def read_velodyne_bin(path: str | Path, *, mmap: bool = False) -> np.ndarray:
    """Read a KITTI Velodyne scan: ``(N, 4)`` float32 x, y, z, reflectance (LiDAR frame).

    ``mmap=True`` returns a read-only ``np.memmap`` view (no copy; the file stays open while
    the array lives); the default reads with ``np.fromfile``. Raises :class:`EliotError`
    naming the file when it is missing or its size is not a multiple of 16 bytes.
    """
    path = Path(path)
    require_file(path, "scan")
    size = path.stat().st_size
    if size % POINT_BYTES != 0:
        raise EliotError(
            f"size {size} bytes is not a multiple of {POINT_BYTES} (float32 x, y, z, intensity)",
            path=path,
        )
    if size == 0:
        return np.zeros((0, 4), dtype=np.float32)
    if mmap:
        return np.memmap(path, dtype=np.float32, mode="r").reshape(-1, 4)
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def write_velodyne_bin(path: str | Path, points: np.ndarray) -> Path:
    """Write ``(N, 4)`` points (x, y, z, intensity) as little-endian float32, atomically."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise EliotError(f"points must have shape (N, 4), got {pts.shape}", path=path)
    return atomic_write_bytes(path, np.ascontiguousarray(pts, dtype="<f4").tobytes())


# --------------------------------------------------------------------------- calibration


def _default_projection() -> np.ndarray:
    return np.hstack([np.eye(3), np.zeros((3, 1))])


@dataclass(frozen=True, eq=False)
class KittiCalib:
    """A sequence's ``calib.txt``.

    ``P0..P3``: ``(3, 4)`` projection matrices of the four cameras (rectified, in cam0
    coordinates). ``Tr``: ``(4, 4)`` ``T_cam0_velo`` (Velodyne -> left grey camera).
    ``extra`` keeps any other keys of the file (values as flat float arrays) so that a
    read/write round trip loses nothing.
    """

    P0: np.ndarray = field(default_factory=_default_projection)
    P1: np.ndarray = field(default_factory=_default_projection)
    P2: np.ndarray = field(default_factory=_default_projection)
    P3: np.ndarray = field(default_factory=_default_projection)
    Tr: np.ndarray = field(default_factory=lambda: np.eye(4))
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("P0", "P1", "P2", "P3"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3, 4):
                raise EliotError(f"calib {name} must be 3x4, got {value.shape}")
            object.__setattr__(self, name, value)
        Tr = to_4x4(self.Tr)
        if Tr.shape != (4, 4):
            raise EliotError(f"calib Tr must be 3x4 or 4x4, got {Tr.shape}")
        object.__setattr__(self, "Tr", Tr)

    @property
    def T_cam0_velo(self) -> np.ndarray:
        """Alias of ``Tr``."""
        return self.Tr

    @property
    def T_velo_cam0(self) -> np.ndarray:
        """``inv(Tr)``."""
        return np.linalg.inv(self.Tr)


_TR_KEYS = ("Tr", "Tr_velo_to_cam", "Tr_velo_cam")
#: how far a calibration's rotation may be from orthonormal (KITTI's files: ~1e-7)
RIGID_TOLERANCE = 1e-4


def read_calib(path: str | Path) -> KittiCalib:
    """Read a KITTI ``calib.txt`` (``KEY: v1 v2 ...`` lines); see :func:`parse_calib`."""
    return parse_calib(read_text(path, "calibration file"), path=Path(path))


def parse_calib(text: str, *, path: str | Path | None = None) -> KittiCalib:
    """Parse the text of a KITTI ``calib.txt`` (``KEY: v1 v2 ...`` lines).

    ``Tr`` may also be spelled ``Tr_velo_to_cam`` (the object-detection calib files). ``Tr``
    is required and must be a rigid transform (within :data:`RIGID_TOLERANCE`: the files'
    rounding); a missing ``P0..P3`` defaults to ``[I | 0]``. Malformed lines raise
    :class:`EliotError` with the line (and ``path``, the file it came from, when given).
    """
    entries = parse_key_values(text, path=path)
    values = {key: nums for key, (nums, _) in entries.items()}

    def matrix(key: str, shapes: tuple[tuple[int, int], ...]) -> np.ndarray:
        v = values.pop(key)
        for shape in shapes:
            if v.size == shape[0] * shape[1]:
                return v.reshape(shape)
        want = " or ".join(str(s[0] * s[1]) for s in shapes)
        raise EliotError(f"{key} needs {want} numbers, found {v.size}", path=path, line=entries[key][1])

    tr_key = next((k for k in _TR_KEYS if k in values), None)
    if tr_key is None:
        raise EliotError("no 'Tr' (velodyne to camera 0) entry", path=path)
    tr_line = entries[tr_key][1]
    Tr = matrix(tr_key, ((3, 4), (4, 4)))
    if not is_se3(to_4x4(Tr), atol=RIGID_TOLERANCE):
        raise EliotError(
            f"{tr_key} is not a rigid transform (rotation not orthonormal with determinant 1, "
            "or a last row other than 0 0 0 1)",
            path=path, line=tr_line,
        )
    Ps = {
        name: matrix(name, ((3, 4),)) if name in values else _default_projection()
        for name in ("P0", "P1", "P2", "P3")
    }
    return KittiCalib(Tr=Tr, extra=values, **Ps)


def write_calib(path: str | Path, calib: KittiCalib) -> Path:
    """Write ``calib.txt`` in the KITTI odometry format (P0..P3, Tr as 12 numbers), atomically."""
    out = []
    for name in ("P0", "P1", "P2", "P3"):
        out.append(f"{name}: " + format_rows(getattr(calib, name).reshape(1, 12)))
    out.append("Tr: " + format_rows(calib.Tr[:3].reshape(1, 12)))
    for key, v in calib.extra.items():
        out.append(f"{key}: " + format_rows(np.asarray(v, dtype=np.float64).reshape(1, -1)))
    return atomic_write_text(path, "".join(out))


# --------------------------------------------------------------------------- times


def read_times(path: str | Path) -> np.ndarray:
    """Read ``times.txt``: one timestamp (seconds) a line -> ``(N,)`` float64."""
    return read_table(path, 1, "times file").values[:, 0].copy()


def write_times(path: str | Path, times: np.ndarray) -> Path:
    """Write ``times.txt`` (one ``%.12e`` a line; KITTI's own ``%e`` would round to 1 us), atomically."""
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(t)):
        raise EliotError("timestamps must be finite", path=path)
    return atomic_write_text(path, format_rows(t[:, None]))


# --------------------------------------------------------------------------- poses


def read_poses(path: str | Path, *, return_lines: bool = False):
    """Read a KITTI poses file (12 numbers a line, row-major 3x4) -> ``(N, 4, 4)`` float64.

    The poses are returned as in the file (camera frame for KITTI ground truth). Raises
    :class:`EliotError` with file and line on a wrong column count, a non-numeric token or a
    NaN/Inf, and on a file without any pose. ``return_lines=True``: ``(poses, lines)``, with
    ``lines (N,)`` the 1-based file line of each pose (blank lines are skipped), for checks
    made after reading.
    """
    table = read_table(path, 12, "poses file")
    if len(table) == 0:
        raise EliotError("no poses in file", path=path)
    poses = to_4x4(table.values.reshape(-1, 3, 4))
    return (poses, table.lines) if return_lines else poses


def write_poses(path: str | Path, poses: np.ndarray) -> Path:
    """Write ``(N, 4, 4)`` (or ``(N, 3, 4)``) poses as a KITTI poses file, atomically.

    The poses are written as given (no frame change); evo reads it with ``evo_* kitti``.
    """
    P = check_poses(poses, path)
    return atomic_write_text(path, format_rows(P[:, :3, :].reshape(len(P), 12)))


def write_poses_camera_frame(
    path: str | Path, T_world_lidar: np.ndarray, calib: KittiCalib | np.ndarray
) -> Path:
    """Write a LiDAR-frame trajectory as a KITTI (left-camera-frame) poses file.

    ``P = Tr @ T_world_lidar @ inv(Tr)`` with ``Tr = T_cam0_velo`` from ``calib`` (a
    :class:`KittiCalib` or the 4x4 matrix). This is the file the devkit and leaderboards
    expect.
    """
    T = to_4x4(check_poses(T_world_lidar, path))
    Tr = calib.Tr if isinstance(calib, KittiCalib) else calib
    return write_poses(path, lidar_to_camera(T, Tr))


def _as_tr(Tr: KittiCalib | np.ndarray) -> np.ndarray:
    M = Tr.Tr if isinstance(Tr, KittiCalib) else to_4x4(Tr)
    if M.shape != (4, 4):
        raise EliotError(f"Tr must be 4x4, got {M.shape}")
    return M


def camera_to_lidar(poses_cam: np.ndarray, Tr: KittiCalib | np.ndarray) -> np.ndarray:
    """KITTI camera-frame poses ``P`` -> LiDAR-frame ``T_world_lidar = inv(Tr) @ P @ Tr``."""
    M = _as_tr(Tr)
    return np.linalg.inv(M) @ np.asarray(poses_cam, dtype=np.float64) @ M


def lidar_to_camera(poses_lidar: np.ndarray, Tr: KittiCalib | np.ndarray) -> np.ndarray:
    """LiDAR-frame ``T_world_lidar`` -> KITTI camera-frame ``P = Tr @ T_world_lidar @ inv(Tr)``."""
    M = _as_tr(Tr)
    return M @ np.asarray(poses_lidar, dtype=np.float64) @ np.linalg.inv(M)


def devkit_frame(poses_lidar: np.ndarray, Tr: KittiCalib | np.ndarray | None) -> np.ndarray:
    """LiDAR-frame poses in the frame the KITTI devkit reads them: the camera frame
    (:func:`lidar_to_camera`) when the calibration ``Tr`` is known, else as given."""
    if Tr is None:
        return np.asarray(poses_lidar, dtype=np.float64)
    return lidar_to_camera(poses_lidar, Tr)


def kitti_evaluate_lidar(
    sequences: Mapping[str, tuple[np.ndarray, np.ndarray, KittiCalib | np.ndarray | None]], **options
):
    """The devkit metric of LiDAR-frame trajectories ``{id: (gt, est, Tr or None)}``, each
    scored in the devkit's frame (:func:`devkit_frame`) -> ``KittiReport``.

    ``options``: those of :func:`eliot_lo.core.metrics.kitti_evaluate` (``align``,
    ``lengths``, ``step_size``, ...).
    """
    from eliot_lo.core.metrics import kitti_evaluate

    pairs = {sid: (devkit_frame(gt, Tr), devkit_frame(est, Tr)) for sid, (gt, est, Tr) in sequences.items()}
    return kitti_evaluate(pairs, **options)


# --------------------------------------------------------------------------- sequences


def sequence_name(sequence_id: str | int) -> str:
    """``7`` / ``"7"`` / ``"07"`` -> ``"07"``; other names (``"my_run"``) pass through."""
    s = str(sequence_id).strip()
    return f"{int(s):02d}" if s.isdigit() else s


def list_sequences(root: str | Path) -> list[str]:
    """Names of the sequence folders under ``ROOT/sequences`` (sorted)."""
    seq_dir = Path(root) / "sequences"
    if not seq_dir.is_dir():
        raise EliotError("not a KITTI odometry root (no 'sequences' folder)", path=root)
    return sorted(p.name for p in seq_dir.iterdir() if p.is_dir() and not p.name.startswith("."))


class KittiSequence(ScanDataset):
    """One KITTI odometry sequence: ``ROOT/sequences/XX`` plus ``ROOT/poses/XX.txt``.

    * ``len(seq)``: number of scans (``velodyne/*.bin``, sorted by name).
    * ``seq[i]``: the scan as ``(N, 4)`` float32 (x, y, z, reflectance), LiDAR frame.
    * ``seq.timestamps``: ``(len,)`` seconds from ``times.txt``; when the file is missing, a
      10 Hz clock ``i * frame_period`` (documented fallback, KITTI's HDL-64E rate).
    * ``seq.gt_poses``: ``(len, 4, 4)`` ``T_world_lidar`` (``inv(Tr) P Tr``), or ``None``
      when ``ROOT/poses/XX.txt`` does not exist (the test sequences 11-21).
    * ``seq.calib``: :class:`KittiCalib` from ``calib.txt``, or ``None`` when absent (then
      ground-truth poses cannot be converted and :attr:`gt_poses` raises);
      ``seq.T_cam0_lidar`` is its ``Tr``, the map to the devkit's camera frame.
    * ``seq.scan_path(i)``: the ``.bin`` file of scan ``i``.
    * ``seq.intensity_scale``: 1.0 (KITTI's reflectance is in [0, 1]).

    ``times.txt`` and the poses file are read and checked against the scans when the
    sequence is opened, so a file one line short fails before any work.

    A :class:`~eliot_lo.io.dataset.ScanDataset` (the dataset contract of
    :mod:`eliot_lo.io.dataset`).
    """

    intensity_scale = 1.0

    def __init__(
        self,
        root: str | Path,
        sequence_id: str | int,
        *,
        frame_period: float = KITTI_FRAME_PERIOD,
        mmap: bool = False,
    ):
        self.root = Path(root)
        self.sequence_id = sequence_name(sequence_id)
        self.path = self.root / "sequences" / self.sequence_id
        self.frame_period = float(frame_period)
        self.mmap = mmap
        if not self.path.is_dir():
            raise EliotError(f"sequence {self.sequence_id} not found", path=self.path)
        velo = self.path / "velodyne"
        if not velo.is_dir():
            raise EliotError("no 'velodyne' folder in the sequence", path=self.path)
        self._scans = sorted(velo.glob("*.bin"))
        self.calib = read_calib(self.path / "calib.txt") if (self.path / "calib.txt").is_file() else None
        self.timestamps, self.gt_poses_camera  # checked now, before any scan is registered

    def __repr__(self) -> str:
        return f"KittiSequence(root={str(self.root)!r}, sequence_id={self.sequence_id!r}, len={len(self)})"

    def __len__(self) -> int:
        return len(self._scans)

    def __getitem__(self, index: int) -> np.ndarray:
        return read_velodyne_bin(self.scan_path(index), mmap=self.mmap)

    def scan_path(self, index: int) -> Path:
        """Path of scan ``index`` (negative indices count from the end)."""
        n = len(self._scans)
        i = int(index)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"scan index {index} out of range for sequence {self.sequence_id} ({n} scans)")
        return self._scans[i]

    @property
    def scan_paths(self) -> list[Path]:
        return list(self._scans)

    @cached_property
    def timestamps(self) -> np.ndarray:
        path = self.path / "times.txt"
        if not path.is_file():
            return super().timestamps  # the base's clock at frame_period
        t = read_times(path)
        if len(t) != len(self):
            raise EliotError(f"{len(t)} timestamps for {len(self)} scans", path=path)
        return t

    @property
    def gt_poses_path(self) -> Path:
        return self.root / "poses" / f"{self.sequence_id}.txt"

    @cached_property
    def gt_poses_camera(self) -> np.ndarray | None:
        """Ground truth as in the poses file (left camera frame), or ``None``."""
        path = self.gt_poses_path
        if not path.is_file():
            return None
        P = read_poses(path)
        if len(P) != len(self):
            raise EliotError(f"{len(P)} poses for {len(self)} scans", path=path)
        return P

    @cached_property
    def gt_poses(self) -> np.ndarray | None:
        """Ground truth ``T_world_lidar`` ``(N, 4, 4)``, or ``None`` without a poses file."""
        P = self.gt_poses_camera
        if P is None:
            return None
        if self.calib is None:
            raise EliotError("ground-truth poses need calib.txt for the LiDAR frame", path=self.path)
        return camera_to_lidar(P, self.calib.Tr)
