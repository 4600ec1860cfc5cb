"""Folders of LiDAR scans: KITTI ``.bin``, PCD (ascii / binary) and PLY (ascii / binary).

:class:`ScanFolder` is an odometry dataset (``len``, ``folder[i] -> (N, 4) float32``,
``timestamps``; no ground truth) over every scan file in a folder, sorted naturally (numeric
stems by value, ``2.pcd`` before ``10.pcd``).

Formats

* ``.bin``: KITTI Velodyne, float32 x, y, z, reflectance (:func:`eliot_lo.io.kitti.read_velodyne_bin`).
* ``.pcd``: the Point Cloud Library format (PCL ``io/pcd_io``), header ``VERSION FIELDS SIZE
  TYPE COUNT WIDTH HEIGHT VIEWPOINT POINTS DATA``; ``DATA ascii``, ``binary`` and
  ``binary_compressed`` (what PCL and pypcd4 write by default: the fields one after the
  other, LZF-compressed, :func:`lzf_decompress`) are read. Fields ``x y z`` are
  required; the intensity is the first field named like one of :data:`INTENSITY_NAMES`
  (any case: ``intensity``, ``i``, ``reflectance``, ``remission``, ``reflectivity``,
  CloudCompare's ``scalar_intensity`` / ``scalar_Intensity``, ...), else 0 with a warning
  (once per folder) that lists the fields the file has.
* ``.ply``: Stanford PLY (Turk, 1994), ``ascii``, ``binary_little_endian`` and
  ``binary_big_endian``; the ``vertex`` element with ``x y z`` and the same intensity names.
  List properties (faces) are allowed only after the vertex element.

Per-point times: the first field named like one of :data:`TIME_NAMES` (``t``, ``time``,
``timestamp``, ...; PCD and PLY here, PointCloud2 in :mod:`eliot_lo.io.rosbag`) is kept,
as seconds from the scan's timestamp (:func:`eliot_lo.io.dataset.point_time_offsets`), by
``scan_with_times``; deskew reads them.

Timestamps (``timestamps=`` of :class:`ScanFolder`): ``"auto"`` uses ``times.txt`` in the
folder when present (one per scan, KITTI style), else the file names when every stem is a
number and the numbers are not just the frame indices (stems above ``1e17`` are read as
nanoseconds, above ``1e14`` as microseconds, above ``1e11`` as milliseconds, else seconds),
else ``index / rate_hz``. ``"names"``, ``"index"`` and ``"file"`` force one rule.

Intensities are returned as stored. A folder's ``intensity_scale`` is the stored value that
means full reflectance (:func:`stored_intensity_scale`): ``.bin`` 1.0, an integer field its
type's maximum (uint8 255, uint16 65535, ...), a float field the ``intensity_scale`` given,
else decided from the first readable scan (:func:`eliot_lo.io.dataset.scale_of_values`), no
intensity field ``None``; :func:`eliot_lo.io.dataset.unit_intensity` maps to ``[0, 1]``.

Malformed files (a ``COUNT`` of 0, ``x`` with several values per point, a negative point
count, a duplicate property, data shorter than the header says) raise :class:`EliotError`
naming the file, so a run skips that scan with the reason. A scan file that is a dangling
symlink or a symlink loop stays in the folder's list (frame indices do not shift) and is
reported when read.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np

from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import atomic_write_bytes
from eliot_lo.io.dataset import ScanDataset, point_time_offsets, scale_of_values
from eliot_lo.io.kitti import read_times, read_velodyne_bin

__all__ = [
    "SCAN_SUFFIXES",
    "TIME_NAMES",
    "ScanFolder",
    "lzf_decompress",
    "read_pcd",
    "read_ply",
    "read_scan",
    "write_pcd",
    "write_ply",
]

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")
#: field names read as the intensity, in order of preference, compared without case;
#: ``scalar_*`` is how CloudCompare exports scalar fields (``scalar_Intensity``)
INTENSITY_NAMES = (
    "intensity", "i", "reflectance", "remission", "reflectivity", "intensities", "scalar_intensity",
    "scalar_reflectance", "scalar_remission", "scalar_reflectivity",
)

#: field names read as per-point times, in order of preference, compared without case
#: (Ouster ``t``, Velodyne ``time``, Hesai ``timestamp``, Livox ``offset_time``)
TIME_NAMES = ("t", "time", "timestamp", "time_stamp", "offset_time", "time_offset")

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4",
              ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def intensity_field(names) -> str | None:
    """The field of ``names`` that holds the intensity (see :data:`INTENSITY_NAMES`), or ``None``."""
    lower = {str(n).lower(): n for n in reversed(list(names))}  # the first of equal spellings wins
    return next((lower[k] for k in INTENSITY_NAMES if k in lower), None)


def time_field(names) -> str | None:
    """The field of ``names`` that holds per-point times (see :data:`TIME_NAMES`), or ``None``."""
    lower = {str(n).lower(): n for n in reversed(list(names))}
    return next((lower[k] for k in TIME_NAMES if k in lower), None)


def structured_times(arr: np.ndarray, timestamp: float | None, path: str | Path | None) -> np.ndarray | None:
    """Per-point times of structured points (their :func:`time_field`) as seconds from the
    scan's ``timestamp`` (:func:`~eliot_lo.io.dataset.point_time_offsets`); ``None`` without
    such a field."""
    name = time_field(arr.dtype.names or ())
    if name is None:
        return None
    if arr.dtype[name].shape != ():
        raise EliotError(f"time field {name!r} has {arr.dtype[name].shape[0]} values per point, expected 1", path=path)
    return point_time_offsets(arr[name], timestamp, path)


def check_point_fields(dtype: np.dtype, path: str | Path | None, prefix: str = "") -> None:
    """``x``, ``y``, ``z`` (and the intensity field) must be there, one number each per point;
    ``prefix`` starts the message (``"PointCloud2 "``)."""
    names = dtype.names or ()
    missing = [c for c in "xyz" if c not in names]
    if missing:
        lacks = f"{prefix}has no" if prefix else "no"
        raise EliotError(f"{lacks} field(s) {', '.join(missing)} (has: {', '.join(names) or 'none'})", path=path)
    for c in ("x", "y", "z", intensity_field(names)):
        if c is not None and dtype[c].shape != ():
            raise EliotError(f"{prefix}field {c!r} has {dtype[c].shape[0]} values per point, expected 1", path=path)


def stored_intensity_scale(arr: np.ndarray, given: float | None = None) -> float | None:
    """The stored value of full reflectance of structured points (see the module docs)."""
    name = intensity_field(arr.dtype.names or ())
    if name is None:
        return None
    kind = arr.dtype[name]
    if kind.kind in "iu":
        return float(np.iinfo(kind).max)
    return float(given) if given is not None else scale_of_values(np.asarray(arr[name], dtype=np.float64))


def structured_to_xyzi(arr: np.ndarray, path: str | Path | None, *, source: str | None = None) -> np.ndarray:
    """Structured points (fields x, y, z and optionally an intensity, :func:`intensity_field`)
    -> ``(N, 4)`` float32, intensity as stored. Without an intensity field it is 0 and a
    ``UserWarning`` says so, naming ``source`` (default: ``path``'s folder: the text, and so
    Python's once-per-message filter, is the same for every file of a folder)."""
    check_point_fields(arr.dtype, path)
    names = arr.dtype.names or ()
    out = np.zeros((len(arr), 4), dtype=np.float32)
    for j, c in enumerate("xyz"):
        out[:, j] = arr[c]
    name = intensity_field(names)
    if name is not None:
        out[:, 3] = arr[name]
    else:
        where = source or (f"{Path(path).suffix.lstrip('.').upper()} scans in {Path(path).parent}" if path else "scan")
        warnings.warn(
            f"{where}: no intensity field (fields: {', '.join(names)}); intensity set to 0. "
            f"Accepted names: {', '.join(INTENSITY_NAMES)}",
            UserWarning, stacklevel=2,
        )
    return out


# --------------------------------------------------------------------------- PCD


def _header_lines(raw: bytes, path: Path, missing: str) -> Iterator[tuple[int, str, int]]:
    """``(line number, stripped text, offset after the line)`` of each line of a PCD / PLY
    header in ``raw``; :class:`EliotError` ``missing`` (naming the line after the last) when
    the file ends first. The caller stops at its header's last line."""
    pos = lineno = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise EliotError(missing, path=path, line=lineno + 1)
        lineno += 1
        yield lineno, raw[pos:end].decode("ascii", errors="replace").strip(), end + 1
        pos = end + 1


def read_pcd(path: str | Path) -> np.ndarray:
    """Read a PCD file -> ``(N, 4)`` float32 (x, y, z, intensity); see the module docs."""
    return structured_to_xyzi(_pcd_array(Path(path)), path)


def _pcd_array(path: Path) -> np.ndarray:
    """The points of a PCD file as a structured array (one field per PCD field)."""
    if not path.is_file():
        raise EliotError("scan not found", path=path)
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    for _, line, pos in _header_lines(raw, path, "PCD header has no DATA line"):
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        n_fields = len(fields)
        sizes = [int(v) for v in header.get("SIZE", ["4"] * n_fields)]
        types = [v.upper() for v in header.get("TYPE", ["F"] * n_fields)]
        counts = [int(v) for v in header.get("COUNT", ["1"] * n_fields)]
        width = int(header["WIDTH"][0])
        height = int(header.get("HEIGHT", ["1"])[0])
        n_points = int(header.get("POINTS", [str(width * height)])[0])
        data = header["DATA"][0].lower()
    except (KeyError, ValueError, IndexError) as exc:
        raise EliotError(f"bad PCD header ({exc!r})", path=path) from None
    if not (len(sizes) == len(types) == len(counts) == n_fields):
        raise EliotError("PCD header: FIELDS, SIZE, TYPE and COUNT differ in length", path=path)
    if min(counts, default=1) < 1:
        raise EliotError(f"PCD header: COUNT {' '.join(map(str, counts))} (every field needs at least 1)", path=path)
    if min(width, height, n_points) < 0:
        raise EliotError(f"PCD header: negative size (WIDTH {width}, HEIGHT {height}, POINTS {n_points})", path=path)
    formats = []
    for name, t, s, c in zip(fields, types, sizes, counts):
        code = _PCD_TYPES.get((t, s))
        if code is None:
            raise EliotError(f"PCD field {name!r}: unsupported TYPE {t} SIZE {s}", path=path)
        formats.append((code, (c,)) if c > 1 else code)
    # unique names ("_" padding fields repeat in PCL files)
    names = [f if fields.count(f) == 1 else f"{f}__{k}" for k, f in enumerate(fields)]
    if data == "ascii":
        try:
            table = np.loadtxt(raw[pos:].decode("ascii").splitlines(), dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise EliotError(f"bad PCD ascii data ({exc})", path=path) from None
        if table.size == 0:
            table = table.reshape(0, sum(counts))
        if table.shape[1] != sum(counts) or len(table) != n_points:
            raise EliotError(
                f"PCD ascii data has {table.shape[0]} x {table.shape[1]} values, header says "
                f"{n_points} x {sum(counts)}",
                path=path,
            )
        cols = np.cumsum([0] + counts)
        arr = np.zeros(n_points, dtype=[(n, "f8", (c,)) if c > 1 else (n, "f8") for n, c in zip(names, counts)])
        for k, n in enumerate(names):
            arr[n] = table[:, cols[k]] if counts[k] == 1 else table[:, cols[k] : cols[k + 1]]
    elif data == "binary":
        dt = np.dtype({"names": names, "formats": ["<" + f if isinstance(f, str) else ("<" + f[0], f[1]) for f in formats]})
        need = n_points * dt.itemsize
        if len(raw) - pos < need:
            raise EliotError(f"PCD binary data truncated: {len(raw) - pos} bytes, {need} expected", path=path)
        arr = np.frombuffer(raw, dtype=dt, count=n_points, offset=pos)
    elif data == "binary_compressed":
        arr = _pcd_compressed(raw, pos, names, formats, n_points, path)
    else:
        raise EliotError(f"unknown PCD DATA type {data!r}", path=path)
    check_point_fields(arr.dtype, path)
    return arr


def _pcd_compressed(raw: bytes, pos: int, names: list[str], formats: list, n: int, path: Path) -> np.ndarray:
    """The points of a ``DATA binary_compressed`` body: two uint32 (compressed and raw
    size), then LZF data that holds each field's values for all points, field after field."""
    if len(raw) - pos < 8:
        raise EliotError("PCD binary_compressed data truncated: no sizes", path=path)
    packed, size = (int(v) for v in np.frombuffer(raw, dtype="<u4", count=2, offset=pos))
    if len(raw) - pos - 8 < packed:
        raise EliotError(f"PCD binary_compressed data truncated: {len(raw) - pos - 8} bytes, {packed} expected", path=path)
    dts = [np.dtype("<" + f) if isinstance(f, str) else np.dtype(("<" + f[0], f[1])) for f in formats]
    need = n * sum(d.itemsize for d in dts)
    if size != need:
        raise EliotError(f"PCD binary_compressed data holds {size} bytes, the header says {need}", path=path)
    body = lzf_decompress(raw[pos + 8 : pos + 8 + packed], size, path)
    arr = np.zeros(n, dtype=list(zip(names, dts)))
    start = 0
    for name, d in zip(names, dts):
        arr[name] = np.frombuffer(body, dtype=d, count=n, offset=start)
        start += n * d.itemsize
    return arr


def lzf_decompress(data: bytes, size: int, path: str | Path | None = None) -> bytes:
    """LZF (liblzf, Lehmann) ``data`` -> exactly ``size`` bytes; :class:`EliotError` naming
    ``path`` when the data is damaged. The ``lzf`` module (python-neo-lzf) when installed,
    else this decoder: control byte ``c < 32``: ``c + 1`` literal bytes follow; else a
    back reference of ``(c >> 5) + 2`` bytes (7: one more length byte) at distance
    ``((c & 31) << 8 | next byte) + 1``."""
    damaged = EliotError(f"PCD binary_compressed data is damaged (LZF: not {size} bytes)", path=path)
    try:
        import lzf
    except ImportError:
        lzf = None
    if lzf is not None:
        out = lzf.decompress(bytes(data), size) if size else b""
        if out is None or len(out) != size:
            raise damaged
        return out
    out = bytearray()
    ip, n = 0, len(data)
    try:
        while ip < n:
            ctrl = data[ip]
            ip += 1
            if ctrl < 32:
                out += data[ip : ip + ctrl + 1]
                ip += ctrl + 1
                continue
            length = ctrl >> 5
            if length == 7:
                length += data[ip]
                ip += 1
            ref = len(out) - ((ctrl & 31) << 8) - data[ip] - 1
            ip += 1
            length += 2
            if ref < 0:
                raise damaged
            if ref + length <= len(out):
                out += out[ref : ref + length]
            else:  # the copy overlaps what it writes: byte by byte
                for k in range(length):
                    out.append(out[ref + k])
    except IndexError:
        raise damaged from None
    if len(out) != size:
        raise damaged
    return bytes(out)


def _lzf_literals(body: bytes) -> bytes:
    """``body`` as LZF data of literal runs only (valid for every LZF decoder)."""
    out = bytearray()
    for k in range(0, len(body), 32):
        chunk = body[k : k + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def write_pcd(
    path: str | Path, points: np.ndarray, *, binary: bool = True, compressed: bool = False,
    times: np.ndarray | None = None,
) -> Path:
    """Write ``(N, 4)`` points as a PCD file (fields ``x y z intensity``, float32, and ``t``
    float64 with per-point ``times``), atomically: ``DATA binary``, ``ascii``
    (``binary=False``) or ``binary_compressed`` (``compressed=True``; LZF by the ``lzf``
    module when installed, else literal runs)."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise EliotError(f"points must have shape (N, 4), got {pts.shape}", path=path)
    n = len(pts)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")]
    if times is not None:
        fields.append(("t", "<f8"))
        if np.shape(times) != (n,):
            raise EliotError(f"{np.size(times)} per-point times for {n} points", path=path)
    rows = np.zeros(n, dtype=fields)
    for k, (name, _) in enumerate(fields[:4]):
        rows[name] = pts[:, k]
    if times is not None:
        rows["t"] = times
    data = "binary_compressed" if compressed else "binary" if binary else "ascii"
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(f for f, _ in fields)}\nSIZE {' '.join(str(np.dtype(t).itemsize) for _, t in fields)}\n"
        f"TYPE {' '.join('F' for _ in fields)}\nCOUNT {' '.join('1' for _ in fields)}\nWIDTH {n}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
    if compressed:
        body = b"".join(np.ascontiguousarray(rows[f]).tobytes() for f, _ in fields)
        try:
            import lzf

            packed = lzf.compress(body) if body else b""
        except ImportError:
            packed = None
        packed = packed or _lzf_literals(body)  # lzf gives None where it cannot shrink the data
        payload = np.array([len(packed), len(body)], dtype="<u4").tobytes() + packed
    elif binary:
        payload = rows.tobytes()
    else:
        payload = "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in rows.tolist()).encode("ascii")
    return atomic_write_bytes(path, header.encode("ascii") + payload)


def _points_body(pts: np.ndarray, binary: bool) -> bytes:
    """The data section of a PCD / PLY file: little-endian float32 rows, or ASCII lines."""
    if binary:
        return pts.tobytes()
    return "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in pts).encode("ascii")


# --------------------------------------------------------------------------- PLY


def read_ply(path: str | Path) -> np.ndarray:
    """Read a PLY point cloud -> ``(N, 4)`` float32 (x, y, z, intensity); see the module docs."""
    return structured_to_xyzi(_ply_array(Path(path)), path)


def _ply_array(path: Path) -> np.ndarray:
    """The vertices of a PLY file as a structured array (one field per property)."""
    if not path.is_file():
        raise EliotError("scan not found", path=path)
    raw = path.read_bytes()
    if not raw.startswith(b"ply"):
        raise EliotError("not a PLY file (no 'ply' magic)", path=path, line=1)
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]], bool]] = []  # name, count, props, has_list
    for lineno, line, pos in _header_lines(raw, path, "PLY header has no end_header"):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info", "ply"):
            continue
        if tok[0] == "end_header":
            break
        try:
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                if int(tok[2]) < 0:
                    raise ValueError(f"negative count {tok[2]}")
                elements.append((tok[1], int(tok[2]), [], False))
            elif tok[0] == "property":
                if not elements:
                    raise ValueError("property before element")
                if tok[1] == "list":
                    elements[-1] = (*elements[-1][:3], True)
                    elements[-1][2].append((tok[4], "list"))
                else:
                    if tok[1] not in _PLY_TYPES:
                        raise ValueError(f"unknown type {tok[1]!r}")
                    if any(name == tok[2] for name, _ in elements[-1][2]):
                        raise ValueError(f"duplicate property {tok[2]!r}")
                    elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
        except (ValueError, IndexError) as exc:
            raise EliotError(f"bad PLY header line ({exc})", path=path, line=lineno) from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise EliotError(f"unknown PLY format {fmt!r}", path=path)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise EliotError("PLY has no vertex element", path=path)
    vi = names.index("vertex")
    _, n, props, has_list = elements[vi]
    if has_list:
        raise EliotError("PLY vertex element has list properties", path=path)
    if fmt == "ascii":
        lines = raw[pos:].decode("ascii", errors="replace").splitlines()
        skip = sum(e[1] for e in elements[:vi])
        try:
            table = np.loadtxt(lines[skip : skip + n], dtype=np.float64, ndmin=2) if n else np.zeros((0, len(props)))
        except ValueError as exc:
            raise EliotError(f"bad PLY ascii data ({exc})", path=path) from None
        if table.shape != (n, len(props)):
            raise EliotError(f"PLY vertex data is {table.shape}, header says ({n}, {len(props)})", path=path)
        arr = np.zeros(n, dtype=[(p, "f8") for p, _ in props])
        for k, (p, _) in enumerate(props):
            arr[p] = table[:, k]
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        offset = pos
        for e in elements[:vi]:
            if e[3]:
                raise EliotError("binary PLY with list properties before the vertex element", path=path)
            offset += e[1] * np.dtype([(p, order + t) for p, t in e[2]]).itemsize
        dt = np.dtype([(p, order + t) for p, t in props])
        if len(raw) - offset < n * dt.itemsize:
            raise EliotError("PLY vertex data truncated", path=path)
        arr = np.frombuffer(raw, dtype=dt, count=n, offset=offset)
    check_point_fields(arr.dtype, path)
    return arr


def write_ply(path: str | Path, points: np.ndarray, *, binary: bool = True) -> Path:
    """Write ``(N, 4)`` points as a PLY (vertex ``x y z intensity`` float32), atomically."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise EliotError(f"points must have shape (N, 4), got {pts.shape}", path=path)
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\nelement vertex {len(pts)}\nproperty float x\nproperty float y\n"
        "property float z\nproperty float intensity\nend_header\n"
    )
    return atomic_write_bytes(path, header.encode("ascii") + _points_body(pts, binary))


# --------------------------------------------------------------------------- any scan / folders


def read_scan(path: str | Path) -> np.ndarray:
    """Read a ``.bin`` / ``.pcd`` / ``.ply`` scan by its suffix -> ``(N, 4)`` float32."""
    path = Path(path)
    suffix = path.suffix.lower()
    _check_link(path)
    if suffix == ".bin":
        return read_velodyne_bin(path)
    if suffix in _STRUCTURED:
        return structured_to_xyzi(_STRUCTURED[suffix](path), path)
    raise EliotError(f"unknown scan format {suffix!r} (expected one of {', '.join(SCAN_SUFFIXES)})", path=path)


_STRUCTURED = {".pcd": _pcd_array, ".ply": _ply_array}


def _check_link(path: Path) -> None:
    if path.is_symlink() and not path.exists():
        raise EliotError(f"scan is a dangling symlink or a symlink loop (-> {os.readlink(path)})", path=path)


def scan_intensity_scale(path: str | Path, given: float | None = None) -> float | None:
    """The stored value of full reflectance of the scan file ``path`` (see the module docs)."""
    path = Path(path)
    suffix = path.suffix.lower()
    _check_link(path)
    if suffix == ".bin":
        return 1.0
    if suffix not in _STRUCTURED:
        raise EliotError(f"unknown scan format {suffix!r}", path=path)
    return stored_intensity_scale(_STRUCTURED[suffix](path), given)


_NUM = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


def _natural_key(p: Path) -> tuple:
    stem = p.stem
    if _NUM.match(stem):
        return (0, float(stem), stem)
    parts = re.split(r"(\d+)", stem)
    return (1, 0.0, tuple(int(s) if s.isdigit() else s for s in parts))


class ScanFolder(ScanDataset):
    """Every ``.bin`` / ``.pcd`` / ``.ply`` file of a folder as an odometry dataset (a
    :class:`~eliot_lo.io.dataset.ScanDataset`).

    ``ScanFolder(path, timestamps="auto", rate_hz=10.0, intensity_scale=None)``; one format per
    folder is expected but mixing is allowed. ``intensity_scale``: the stored value of full
    reflectance of float intensity fields, when known (see the module docs). No ground truth or calibration
    (``gt_poses`` and ``T_cam0_lidar`` are ``None``); ``scan_path(i)`` is scan ``i``'s file.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        timestamps: Literal["auto", "file", "names", "index"] = "auto",
        rate_hz: float = 10.0,
        intensity_scale: float | None = None,
    ):
        self.path = Path(path)
        if not self.path.is_dir():
            raise EliotError("scan folder not found", path=self.path)
        self.files = sorted(
            (p for p in self.path.iterdir() if p.suffix.lower() in SCAN_SUFFIXES and (p.is_file() or p.is_symlink())),
            key=_natural_key,
        )
        if not self.files:
            raise EliotError(f"no scans ({', '.join(SCAN_SUFFIXES)}) in folder", path=self.path)
        if rate_hz <= 0:
            raise EliotError(f"rate_hz must be positive, got {rate_hz}")
        self.timestamp_rule = timestamps
        self.rate_hz = float(rate_hz)
        if intensity_scale is not None and not (np.isfinite(intensity_scale) and intensity_scale > 0):
            raise EliotError(f"intensity_scale must be a positive number, got {intensity_scale}")
        self._given_scale = None if intensity_scale is None else float(intensity_scale)
        self.sequence_id = self.path.name
        self.timestamps  # checked now, before any scan is registered

    @cached_property
    def intensity_scale(self) -> float | None:
        """The stored value of full reflectance, from the first readable scan (module docs)."""
        for p in self.files:
            try:
                return scan_intensity_scale(p, self._given_scale)
            except (EliotError, OSError):
                continue
        return self._given_scale

    def __repr__(self) -> str:
        return f"ScanFolder({str(self.path)!r}, len={len(self)})"

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> np.ndarray:
        return read_scan(self.files[index])

    def scan_path(self, index: int) -> Path:
        return self.files[index]

    def scan_with_times(self, index: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Scan ``index`` and its points' times in seconds from its timestamp (a PCD / PLY
        time field, :data:`TIME_NAMES`), or ``None`` (``.bin``, no such field)."""
        path = self.files[index]
        suffix = path.suffix.lower()
        if suffix not in _STRUCTURED:
            return self[index], None
        _check_link(path)
        arr = _STRUCTURED[suffix](path)
        return structured_to_xyzi(arr, path), structured_times(arr, float(self.timestamps[index]), path)

    @cached_property
    def timestamps(self) -> np.ndarray:
        """Seconds per scan, following :attr:`timestamp_rule` (see the module docs)."""
        rule = self.timestamp_rule
        times_file = self.path / "times.txt"
        if rule == "file" or (rule == "auto" and times_file.is_file()):
            t = read_times(times_file)
            if len(t) != len(self):
                raise EliotError(f"{len(t)} timestamps for {len(self)} scans", path=times_file)
            return t
        index_times = np.arange(len(self), dtype=np.float64) / self.rate_hz
        if rule == "index":
            return index_times
        stems = [p.stem for p in self.files]
        numeric = all(_NUM.match(s) for s in stems)
        if rule == "names" and not numeric:
            bad = next(p for p in self.files if not _NUM.match(p.stem))
            raise EliotError("file name is not a timestamp", path=bad)
        if numeric:
            values = np.array([float(s) for s in stems])
            if not np.all(np.isfinite(values)):
                bad = self.files[int(np.flatnonzero(~np.isfinite(values))[0])]
                raise EliotError("file name is not a finite timestamp", path=bad)
            is_index = np.array_equal(values, np.arange(len(values))) or np.array_equal(
                values, np.arange(1, len(values) + 1)
            )
            if rule == "names" or not is_index:
                big = float(np.max(np.abs(values))) if len(values) else 0.0
                scale = 1e-9 if big > 1e17 else 1e-6 if big > 1e14 else 1e-3 if big > 1e11 else 1.0
                t = values * scale
                if len(t) > 1 and not np.all(np.diff(t) > 0):
                    raise EliotError("timestamps from file names are not increasing", path=self.path)
                return t
        return index_times

