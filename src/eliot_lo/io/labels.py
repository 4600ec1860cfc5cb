"""SemanticKITTI per-point labels: ``sequences/XX/labels/NNNNNN.label`` beside ``velodyne/``.

One little-endian uint32 per point of the scan of the same name, in the scan's point order:
the lower 16 bits are the semantic class id of SemanticKITTI (``config/semantic-kitti.yaml``:
car 10, road 40, sidewalk 48, building 50, fence 51, vegetation 70, trunk 71, terrain 72,
pole 80, traffic-sign 81, other-object 99, moving-car 252, ...), the upper 16 bits the
instance id (0: none). ``eliot simulate --labels`` writes them; real SemanticKITTI label
files read the same way.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eliot_lo.errors import EliotError

__all__ = [
    "GROUND_IDS",
    "SEMANTIC_KITTI_NAMES",
    "label_path",
    "read_label_file",
    "read_scan_labels",
    "write_label_file",
]

LABEL_BYTES = 4
POINT_BYTES = 16  # a KITTI scan point: float32 x, y, z, intensity

# SemanticKITTI's class ids and names (config/semantic-kitti.yaml, "labels")
SEMANTIC_KITTI_NAMES: dict[int, str] = {
    0: "unlabeled", 1: "outlier", 10: "car", 11: "bicycle", 13: "bus", 15: "motorcycle",
    16: "on-rails", 18: "truck", 20: "other-vehicle", 30: "person", 31: "bicyclist",
    32: "motorcyclist", 40: "road", 44: "parking", 48: "sidewalk", 49: "other-ground",
    50: "building", 51: "fence", 52: "other-structure", 60: "lane-marking", 70: "vegetation",
    71: "trunk", 72: "terrain", 80: "pole", 81: "traffic-sign", 99: "other-object",
    252: "moving-car", 253: "moving-bicyclist", 254: "moving-person", 255: "moving-motorcyclist",
    256: "moving-on-rails", 257: "moving-bus", 258: "moving-truck", 259: "moving-other-vehicle",
}
# the ground classes: everything else (but unlabeled / outlier) is structure
GROUND_IDS = (40, 44, 48, 49, 60, 72)


def label_path(scan_path: str | Path) -> Path:
    """``.../velodyne/NNNNNN.bin`` -> ``.../labels/NNNNNN.label``."""
    scan_path = Path(scan_path)
    return scan_path.parent.parent / "labels" / (scan_path.stem + ".label")


def read_label_file(path: str | Path, num_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``.label`` file: ``(semantic (N,) uint16, instance (N,) uint16)``.

    Raises :class:`EliotError` naming the file when it is missing, its size is not a
    multiple of 4 bytes, or (with ``num_points``) it holds a different number of labels.
    """
    path = Path(path)
    count = _count(path, LABEL_BYTES, "label file", "uint32 labels")
    if num_points is not None and count != num_points:
        raise EliotError(f"{count} labels for a scan of {num_points} points", path=path)
    raw = np.fromfile(path, dtype="<u4")
    return (raw & 0xFFFF).astype(np.uint16), (raw >> 16).astype(np.uint16)


def read_scan_labels(scan_path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The labels of the scan ``scan_path`` (``velodyne/NNNNNN.bin``), checked against its
    point count (from the scan's size, 16 bytes a point)."""
    scan_path = Path(scan_path)
    return read_label_file(label_path(scan_path), _count(scan_path, POINT_BYTES, "scan", "float32 x, y, z, i"))


def _count(path: Path, unit: int, what: str, layout: str) -> int:
    """Records of ``unit`` bytes in file ``path``; EliotError naming it when it is missing or
    its size is not a multiple of ``unit``."""
    if not path.is_file():
        raise EliotError(f"{what} not found", path=path)
    size = path.stat().st_size
    if size % unit != 0:
        raise EliotError(f"size {size} bytes is not a multiple of {unit} ({layout})", path=path)
    return size // unit


def write_label_file(path: str | Path, semantic: np.ndarray, instance: np.ndarray | None = None) -> Path:
    """Write ``semantic | instance << 16`` as little-endian uint32, atomically."""
    from eliot_lo.io.atomic import atomic_write_bytes

    sem = np.asarray(semantic)
    inst = np.zeros_like(sem) if instance is None else np.asarray(instance)
    if sem.ndim != 1 or inst.shape != sem.shape:
        raise EliotError(f"semantic {sem.shape} and instance {inst.shape} must be equal (N,) arrays", path=path)
    if sem.size and (sem.min() < 0 or sem.max() > 0xFFFF or inst.min() < 0 or inst.max() > 0xFFFF):
        raise EliotError("semantic and instance ids must fit in 16 bits", path=path)
    raw = sem.astype("<u4") | (inst.astype("<u4") << np.uint32(16))
    return atomic_write_bytes(path, raw.astype("<u4").tobytes())
