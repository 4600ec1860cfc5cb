"""ROS 1 / ROS 2 bags with ``sensor_msgs/PointCloud2`` scans, read with ``rosbags``.

:class:`RosbagDataset` is an odometry dataset (``len``, ``bag[i] -> (N, 4) float32``,
iteration, ``timestamps``; no ground truth) over the PointCloud2 messages of one topic of a
ROS 1 ``.bag`` file or a ROS 2 bag folder (``metadata.yaml`` + ``.db3`` / ``.mcap``), read
through ``rosbags.highlevel.AnyReader`` (pure Python, no ROS installation).

Decoding (:func:`pointcloud2_to_xyzi`) follows ``sensor_msgs/PointCloud2``: a numpy
structured dtype is built from the message's ``fields`` (name, offset, datatype, count),
``point_step`` (the item size, so padding is skipped) and ``is_bigendian``; rows are cut by
``row_step`` (organised clouds may pad rows). Fields ``x y z`` are required; the intensity is
the first of ``intensity``, ``i``, ``reflectance``, ``remission`` present, else 0, as stored
(:attr:`RosbagDataset.intensity_scale`: an integer field's type maximum, for a float field
the ``intensity_scale`` given, else decided from the first decodable message). Points
with a non-finite coordinate (organised clouds' "no return") are dropped. A cloud whose
layout cannot be right (``point_step`` 0 or smaller than its fields, a field past
``point_step``, two fields over the same bytes, ``x`` with several values) is an
:class:`EliotError` naming the bag and the message, so a run skips it with the reason.

A file or folder that is not a readable bag (random bytes, a truncated file, a broken
``metadata.yaml``) raises :class:`EliotError` with one line naming it and what is wrong,
never the reader library's internals (``UnicodeDecodeError``, ``KeyError('version')``).

Timestamps: the message header stamp (s) when set, else the bag's receive time.
Topic: the given one, or the only PointCloud2 topic of the bag; a bag without PointCloud2
on the topic raises :class:`EliotError` listing the topics it has.

:func:`write_pointcloud2_bag` writes scans into a new bag (ROS 1 or ROS 2), e.g. to replay
KITTI scans in ROS tools, and is what the tests use.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np

from eliot_lo.errors import EliotError
from eliot_lo.io.dataset import ScanDataset
from eliot_lo.io.scans import check_point_fields, stored_intensity_scale, structured_times, structured_to_xyzi

__all__ = ["POINTCLOUD2", "RosbagDataset", "pointcloud2_to_xyzi", "write_pointcloud2_bag"]

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ROS1_MAGIC = b"#ROSBAG V2.0\n"
# sensor_msgs/PointField datatype -> numpy type code
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pointcloud2_to_xyzi(msg: Any, *, path: str | Path | None = None, source: str | None = None) -> np.ndarray:
    """Decode a (deserialised) ``sensor_msgs/PointCloud2`` -> ``(N, 4)`` float32 x, y, z, intensity.

    ``source`` names the clouds in the warning about a missing intensity field."""
    return pointcloud2_with_times(msg, None, path=path, source=source)[0]


def pointcloud2_with_times(
    msg: Any, timestamp: float | None, *, path: str | Path | None = None, source: str | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`pointcloud2_to_xyzi` and the points' times in seconds from ``timestamp`` (the
    message's time field, :data:`~eliot_lo.io.scans.TIME_NAMES`), or ``None`` without one."""
    arr = _structured(msg, path)
    out = structured_to_xyzi(arr, path, source=source or f"PointCloud2 in {path or 'a message'}")
    keep = np.isfinite(out[:, :3]).all(axis=1)  # organised clouds mark missing returns NaN
    times = structured_times(arr[keep], timestamp, path)
    return out[keep], times


def _layout(msg: Any, path: str | Path | None) -> np.dtype:
    """The numpy dtype of one point of ``msg``, its fields checked against ``point_step``."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        code = _DATATYPES.get(int(f.datatype))
        if code is None:
            raise EliotError(f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}", path=path)
        if f.name in names or not f.name:
            continue
        count = max(int(f.count), 1)
        names.append(f.name)
        formats.append(order + code if count == 1 else (order + code, (count,)))
        offsets.append(int(f.offset))
    point_step = int(msg.point_step)
    spans = sorted((off, off + np.dtype(fmt).itemsize, name) for name, fmt, off in zip(names, formats, offsets))
    for (start, stop, name), nxt in zip(spans, [*spans[1:], None]):
        if start < 0 or stop > point_step:
            raise EliotError(f"PointCloud2 field {name!r} (bytes {start}-{stop}) lies outside point_step {point_step}", path=path)
        if nxt is not None and nxt[0] < stop:
            raise EliotError(f"PointCloud2 fields {name!r} and {nxt[2]!r} overlap (offsets {start}, {nxt[0]})", path=path)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": max(point_step, 1)})
    check_point_fields(dt, path, "PointCloud2 ")
    return dt


def _structured(msg: Any, path: str | Path | None) -> np.ndarray:
    """The points of ``msg`` as a structured array (see :func:`_layout`)."""
    dt = _layout(msg, path)
    point_step = dt.itemsize
    width, height = int(msg.width), int(msg.height)
    if min(width, height) < 0:
        raise EliotError(f"PointCloud2 has a negative size ({height} x {width})", path=path)
    row_step = int(msg.row_step) or width * point_step
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if row_step < width * point_step or data.size < height * row_step - (row_step - width * point_step):
        raise EliotError(
            f"PointCloud2 data has {data.size} bytes, too few for {height} x {width} points "
            f"(point_step {point_step}, row_step {row_step})",
            path=path,
        )
    if row_step == width * point_step:
        arr = np.frombuffer(data.tobytes(), dtype=dt, count=width * height)
    else:
        rows = [
            np.frombuffer(data[r * row_step : r * row_step + width * point_step].tobytes(), dtype=dt, count=width)
            for r in range(height)
        ]
        arr = np.concatenate(rows) if rows else np.zeros(0, dtype=dt)
    return arr


def _bag_paths(path: Path) -> Path:
    """The path AnyReader wants: a ``.bag`` file or a ROS 2 bag folder, checked enough that
    the reader's own failures on garbage never reach the user."""
    if not path.exists():
        raise EliotError("bag not found", path=path)
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        path = path.parent
    if path.is_dir():
        _check_metadata(path / "metadata.yaml")
    elif path.suffix == ".bag":
        with open(path, "rb") as fh:
            head = fh.read(len(ROS1_MAGIC))
        if not head:
            raise EliotError("empty file, not a ROS 1 bag", path=path)
        if head != ROS1_MAGIC:
            raise EliotError("not a ROS 1 bag (it does not start with '#ROSBAG V2.0')", path=path)
    return path


def _check_metadata(meta: Path) -> None:
    """A ROS 2 bag folder's ``metadata.yaml`` must be YAML describing a bag."""
    import yaml

    if not meta.is_file():
        raise EliotError("not a ROS 2 bag folder (no metadata.yaml)", path=meta.parent)
    try:
        data = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise EliotError("not a ROS 2 bag description (not UTF-8 text)", path=meta) from None
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark is not None else None
        raise EliotError(f"invalid YAML: {exc.problem}", path=meta, line=line) from None
    except yaml.YAMLError:
        raise EliotError("invalid YAML", path=meta) from None
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise EliotError("not a ROS 2 bag description (no 'rosbag2_bagfile_information' mapping)", path=meta)
    missing = [k for k in ("version", "storage_identifier") if k not in info]
    if missing:
        raise EliotError(f"ROS 2 bag description without {', '.join(repr(k) for k in missing)}", path=meta)


def _reason(exc: BaseException) -> str:
    """One line about a reader failure, without the library's internals."""
    text = " ".join(str(exc).split())
    own = type(exc).__module__.startswith("rosbags")
    if not own or not text or re.search(r"\b\w+(Error|Exception)\(", text):
        return "the file is damaged, truncated or not a ROS bag"
    return text


def _stamp_seconds(msg: Any) -> float | None:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    sec, nsec = int(getattr(stamp, "sec", 0)), int(getattr(stamp, "nanosec", 0))
    if sec == 0 and nsec == 0:
        return None
    return sec + nsec * 1e-9


class RosbagDataset(ScanDataset):
    """The PointCloud2 messages of one topic of a ROS 1 / ROS 2 bag, as an odometry dataset
    (a :class:`~eliot_lo.io.dataset.ScanDataset`: no ground truth, no calibration, and no
    per-scan file, so messages name the bag).

    ``RosbagDataset(path, topic=None)``. Iteration streams the bag once; ``bag[i]`` seeks by
    the message's receive time. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | Path, topic: str | None = None, *, intensity_scale: float | None = None):
        try:
            from rosbags.highlevel import AnyReader
            from rosbags.typesys import Stores, get_typestore
        except ImportError as exc:  # pragma: no cover - the bags extra
            raise EliotError("reading bags needs rosbags (pip install 'eliot-lo[bags]')") from exc
        self.path = Path(path)
        self._given_scale = None if intensity_scale is None else float(intensity_scale)
        self.sequence_id = self.path.stem
        bag = _bag_paths(self.path)
        try:
            self._reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self._reader.open()
        except Exception as exc:  # rosbags raises its own reader errors, and others on garbage
            self._reader = None
            raise EliotError(f"cannot open bag: {_reason(exc)}", path=self.path) from None
        topics = {c.topic: c.msgtype for c in self._reader.connections}
        clouds = sorted(t for t, m in topics.items() if m == POINTCLOUD2)
        listing = ", ".join(f"{t} [{m}]" for t, m in sorted(topics.items())) or "none"
        if topic is None:
            if len(clouds) != 1:
                self.close()
                what = "no PointCloud2 topic" if not clouds else f"{len(clouds)} PointCloud2 topics, pick one with --topic"
                raise EliotError(f"{what}; topics: {listing}", path=self.path)
            topic = clouds[0]
        elif topic not in clouds:
            self.close()
            why = "not in the bag" if topic not in topics else f"is {topics[topic]}, not PointCloud2"
            raise EliotError(f"topic {topic!r} {why}; topics: {listing}", path=self.path)
        self.topic = topic
        self._connections = [c for c in self._reader.connections if c.topic == topic]
        self._bag_times = [t for _, t, _ in self._reader.messages(connections=self._connections)]
        self._stamps: list[float | None] = [None] * len(self._bag_times)

    def __repr__(self) -> str:
        return f"RosbagDataset({str(self.path)!r}, topic={self.topic!r}, len={len(self)})"

    def __len__(self) -> int:
        return len(self._bag_times)

    def _message(self, conn: Any, raw: bytes, index: int) -> Any:
        try:
            msg = self._reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise EliotError(f"message {index} on {self.topic} cannot be decoded: {_reason(exc)}", path=self.path) from None
        self._stamps[index] = _stamp_seconds(msg)
        return msg

    def _decode(self, conn: Any, raw: bytes, index: int) -> tuple[np.ndarray, np.ndarray | None]:
        msg = self._message(conn, raw, index)
        stamp = self._stamps[index]
        try:
            return pointcloud2_with_times(
                msg, stamp if stamp is not None else self._bag_times[index] * 1e-9, path=self.path,
                source=f"PointCloud2 on {self.topic} in {self.path}",
            )
        except EliotError as exc:
            raise EliotError(f"message {index} on {self.topic}: {exc.reason}", path=self.path) from None

    @cached_property
    def intensity_scale(self) -> float | None:
        """The stored value of full reflectance, from the first decodable message (module docs)."""
        for i, (conn, _, raw) in enumerate(self._reader.messages(connections=self._connections)):
            try:
                return stored_intensity_scale(_structured(self._message(conn, raw, i), self.path), self._given_scale)
            except EliotError:
                continue
        return self._given_scale

    def __getitem__(self, index: int) -> np.ndarray:
        return self.scan_with_times(index)[0]

    def scan_with_times(self, index: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Message ``index``'s scan and its points' times in seconds from its stamp (the
        PointCloud2 time field), or ``None`` without one."""
        n = len(self)
        i = index + n if index < 0 else index
        if not 0 <= i < n:
            raise IndexError(f"message index {index} out of range ({n} messages)")
        t = self._bag_times[i]
        nth = i - self._bag_times.index(t)  # several messages may share a receive time
        for k, (conn, _, raw) in enumerate(self._reader.messages(connections=self._connections, start=t, stop=t + 1)):
            if k == nth:
                return self._decode(conn, raw, i)
        raise EliotError(f"message {i} on {self.topic} not found again", path=self.path)  # pragma: no cover

    def __iter__(self) -> Iterator[np.ndarray]:
        for i, (conn, _, raw) in enumerate(self._reader.messages(connections=self._connections)):
            yield self._decode(conn, raw, i)[0]

    @property
    def timestamps(self) -> np.ndarray:
        """Seconds per message: header stamps where decoded and set, else bag receive times.

        Header stamps are read while decoding; before that (or when a stamp is zero) the
        receive time is used. Read the whole bag once (the pipeline does) for header times.
        """
        return np.array(
            [s if s is not None else t * 1e-9 for s, t in zip(self._stamps, self._bag_times)], dtype=np.float64
        )

    def close(self) -> None:
        reader = getattr(self, "_reader", None)
        if reader is not None:
            try:
                reader.close()
            except Exception:  # pragma: no cover - closing a half-open reader
                pass
            self._reader = None

    def __del__(self) -> None:  # pragma: no cover - best effort
        self.close()


def write_pointcloud2_bag(
    path: str | Path,
    scans: Sequence[np.ndarray],
    timestamps: Sequence[float] | None = None,
    *,
    topic: str = "/velodyne_points",
    frame_id: str = "velodyne",
    version: Literal[1, 2] = 2,
    extra_topics: dict[str, str] | None = None,
) -> Path:
    """Write ``(N, 4)`` scans as PointCloud2 (fields x y z intensity, float32) into a new bag.

    ``version=1``: a ROS 1 ``.bag`` file; ``version=2``: a ROS 2 bag folder (sqlite3).
    ``timestamps`` in seconds (default 10 Hz from 0). ``extra_topics`` (topic -> msgtype)
    adds empty connections of other types (to test topic selection). Fails if ``path`` exists.
    """
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if path.exists():
        raise EliotError("bag exists already, not overwriting", path=path)
    if timestamps is None:
        timestamps = [0.1 * k for k in range(len(scans))]
    if len(timestamps) != len(scans):
        raise EliotError(f"{len(timestamps)} timestamps for {len(scans)} scans", path=path)
    store = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = store.types
    PointField = T["sensor_msgs/msg/PointField"]
    fields = [PointField(name=n, offset=4 * k, datatype=PointField.FLOAT32, count=1) for k, n in enumerate("xyz")]
    fields.append(PointField(name="intensity", offset=12, datatype=PointField.FLOAT32, count=1))

    def message(points: np.ndarray, t: float, seq: int):
        pts = np.ascontiguousarray(points, dtype="<f4")
        sec = int(np.floor(t))
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
        hdr_kw = {"stamp": stamp, "frame_id": frame_id}
        if version == 1:
            hdr_kw["seq"] = seq
        return T[POINTCLOUD2](
            header=T["std_msgs/msg/Header"](**hdr_kw),
            height=1, width=len(pts), fields=fields, is_bigendian=False, point_step=16,
            row_step=16 * len(pts), data=np.frombuffer(pts.tobytes(), dtype=np.uint8), is_dense=True,
        )

    if version == 1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        serialize = store.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(path, version=8)
        serialize = store.serialize_cdr
    with writer:
        conn = writer.add_connection(topic, POINTCLOUD2, typestore=store)
        for name, msgtype in (extra_topics or {}).items():
            writer.add_connection(name, msgtype, typestore=store)
        for k, (pts, t) in enumerate(zip(scans, timestamps)):
            writer.write(conn, int(round(float(t) * 1e9)), serialize(message(pts, float(t), k), POINTCLOUD2))
    return path
