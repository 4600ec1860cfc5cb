"""The one factory of datasets: open a path by what it is.

:func:`open_dataset` opens a KITTI root, sequence or ``velodyne`` folder, a bag or a scan
folder as the reader of :mod:`eliot_lo.io.kitti`, :mod:`eliot_lo.io.rosbag` or
:mod:`eliot_lo.io.scans`; :func:`open_sequences` opens the ground-truth sequences of a
KITTI-layout root for training and the benchmark, every problem reported before any work.
Each returns datasets of the contract of :mod:`eliot_lo.io.dataset`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from eliot_lo.errors import EliotError
from eliot_lo.io.dataset import ScanDataset
from eliot_lo.io.kitti import KittiSequence, list_sequences, sequence_name
from eliot_lo.io.rosbag import RosbagDataset
from eliot_lo.io.scans import ScanFolder

__all__ = ["open_dataset", "open_sequences"]


def open_dataset(data: str | Path, *, sequence: str | None = None, topic: str | None = None) -> ScanDataset:
    """Open ``data`` as an odometry dataset, by what it is:

    * a KITTI odometry root (has ``sequences/``) with ``sequence`` (not needed when the root
      has one sequence) -> :class:`KittiSequence`;
      a sequence folder ``ROOT/sequences/XX`` (has ``velodyne/``) and its ``velodyne/``
      folder work without ``sequence`` and give the same dataset (calibration, ground truth);
    * a ``.bag`` file or a ROS 2 bag folder (``metadata.yaml``) -> :class:`RosbagDataset`
      (``topic``: the PointCloud2 topic, default the only one);
    * a folder of ``.bin`` / ``.pcd`` / ``.ply`` scans -> :class:`ScanFolder`.
    """
    path = Path(data)
    if not path.exists():
        raise EliotError("data not found", path=path)
    if path.is_dir() and (path / "sequences").is_dir():
        if sequence is None:
            found = list_sequences(path)
            if len(found) != 1:
                raise EliotError(f"a KITTI root needs --sequence (has: {', '.join(found) or 'none'})", path=path)
            sequence = found[0]
        return KittiSequence(path, sequence)
    if path.is_dir() and (path / "velodyne").is_dir() and path.parent.name == "sequences":
        return KittiSequence(path.parent.parent, sequence or path.name)
    if path.is_dir() and path.name == "velodyne" and path.parent.parent.name == "sequences":
        return KittiSequence(path.parent.parent.parent, sequence or path.parent.name)
    if (path.is_file() and path.suffix in (".bag", ".db3", ".mcap")) or (path.is_dir() and (path / "metadata.yaml").is_file()):
        return RosbagDataset(path, topic)
    if path.is_dir():
        return ScanFolder(path)
    raise EliotError("not a KITTI root, scan folder or bag (.bag file or ROS 2 bag folder)", path=path)


def open_sequences(
    root: str | Path, sequences: Sequence[str | int], *, what: str = "training", min_scans: int = 2
) -> list[ScanDataset]:
    """The sequences ``sequences`` of the KITTI-layout ``root``, each with ground truth.

    Every problem is an :class:`EliotError` raised before any work starts, naming what the
    sequences are for (``what``: training, validation, benchmark): a missing root or
    ``sequences`` folder, an unknown sequence, fewer than ``min_scans`` scans, no
    ground-truth poses (or a pose count that does not match the scans).
    """
    root = Path(root).expanduser()
    if not root.is_dir():
        raise EliotError("data root not found", path=root)
    if not (root / "sequences").is_dir():
        raise EliotError("not a KITTI-layout data root (no 'sequences' folder)", path=root)
    if not sequences:
        raise EliotError(f"no {what} sequences configured", path=root)
    out = []
    for sid in sequences:
        sid = sequence_name(sid)
        if not (root / "sequences" / sid).is_dir():
            raise EliotError(f"{what} sequence {sid} not found", path=root / "sequences" / sid)
        seq = KittiSequence(root, sid)
        if len(seq) < min_scans:
            raise EliotError(f"{what} sequence {sid} has {len(seq)} scans; pairs need at least {min_scans}", path=seq.path)
        if seq.gt_poses is None:
            raise EliotError(f"{what} sequence {sid} has no ground-truth poses", path=seq.gt_poses_path)
        out.append(seq)
    return out
