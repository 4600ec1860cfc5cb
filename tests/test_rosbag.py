"""ROS 1 / ROS 2 bags: PointCloud2 decoding, topic selection, and odometry on a written bag."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from eliot_lo.errors import EliotError
from eliot_lo.io.rosbag import RosbagDataset, pointcloud2_to_xyzi, write_pointcloud2_bag

from _helpers_street import street_drive


def _field(name, offset, datatype, count=1):
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=count)


@pytest.mark.parametrize("big", [False, True])
def test_pointcloud2_offsets_padding_endianness_row_step(rng, big):
    """x y z float32 at 0/4/8, a padding gap, intensity uint16 at 16, point_step 20,
    two rows each padded by 8 bytes, one NaN point (dropped)."""
    o = ">" if big else "<"
    width, height, step, row_step = 3, 2, 20, 3 * 20 + 8
    dt = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": [o + "f4"] * 3 + [o + "u2"],
                   "offsets": [0, 4, 8, 16], "itemsize": step})
    pts = np.zeros(width * height, dtype=dt)
    xyz = rng.normal(size=(width * height, 3)).astype(np.float32)
    pts["x"], pts["y"], pts["z"] = xyz.T
    pts["intensity"] = np.arange(width * height) * 100
    pts["x"][4] = np.nan
    raw = b"".join(pts[r * width : (r + 1) * width].tobytes() + b"\xff" * 8 for r in range(height))
    msg = SimpleNamespace(
        fields=[_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 7), _field("intensity", 16, 4)],
        is_bigendian=big, point_step=step, row_step=row_step, width=width, height=height,
        data=np.frombuffer(raw, dtype=np.uint8),
    )
    out = pointcloud2_to_xyzi(msg)
    keep = [0, 1, 2, 3, 5]
    np.testing.assert_array_equal(out[:, :3], xyz[keep])
    np.testing.assert_array_equal(out[:, 3], np.arange(6)[keep] * 100.0)


def test_pointcloud2_without_xyz_is_an_error():
    msg = SimpleNamespace(fields=[_field("x", 0, 7)], is_bigendian=False, point_step=4, row_step=4, width=1,
                          height=1, data=np.zeros(4, np.uint8))
    with pytest.raises(EliotError, match="no field"):
        pointcloud2_to_xyzi(msg)


@pytest.mark.parametrize("version", [1, 2])
def test_bag_round_trip_and_topics(tmp_path, rng, version):
    scans = [rng.normal(size=(100 + k, 4)).astype(np.float32) for k in range(3)]
    path = tmp_path / ("run.bag" if version == 1 else "run")
    write_pointcloud2_bag(path, scans, [100.0, 100.1, 100.2], version=version, topic="/points",
                          extra_topics={"/imu": "sensor_msgs/msg/Imu"})
    with RosbagDataset(path) as bag:  # the only PointCloud2 topic is picked
        assert bag.topic == "/points" and len(bag) == 3
        np.testing.assert_array_equal(bag[1], scans[1])
        for a, b in zip(bag, scans):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(bag.timestamps, [100.0, 100.1, 100.2], atol=1e-9)
    with pytest.raises(EliotError, match=r"'/imu' is sensor_msgs/msg/Imu.*topics: /imu .*/points"):
        RosbagDataset(path, topic="/imu")
    with pytest.raises(EliotError, match=r"'/velodyne' not in the bag; topics:"):
        RosbagDataset(path, topic="/velodyne")


def test_bag_without_pointcloud2(tmp_path):
    path = tmp_path / "imu_only"
    write_pointcloud2_bag(path, [], [], topic="/points")  # an empty cloud topic ...
    with RosbagDataset(path) as bag:
        assert len(bag) == 0
    path2 = tmp_path / "imu.bag"
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path2) as w:
        w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
    with pytest.raises(EliotError, match=r"no PointCloud2 topic; topics: /imu \[sensor_msgs/msg/Imu\]"):
        RosbagDataset(path2)
    with pytest.raises(EliotError, match="not found"):
        RosbagDataset(tmp_path / "missing.bag")


@pytest.mark.parametrize("version", [1, 2])
def test_odometry_on_a_bag(tmp_path, version):
    """Scans of a known trajectory written to a bag, read back and registered with GICP."""
    from eliot_lo.odometry import make_estimator
    from eliot_lo.io.factory import open_dataset
    from eliot_lo.odometry.pipeline import OdometryPipeline

    poses, scans = street_drive(6)
    path = tmp_path / ("drive.bag" if version == 1 else "drive")
    write_pointcloud2_bag(path, scans, [10 + 0.1 * k for k in range(6)], version=version)
    ds = open_dataset(path)
    res = OdometryPipeline(ds, make_estimator("gicp"), tmp_path / "out", progress=False).run()
    err = np.abs(res.poses[:, :3, 3] - poses[:, :3, 3]).max()
    assert err < 0.02
    tum = np.loadtxt(tmp_path / "out" / "poses_tum.txt")
    np.testing.assert_allclose(tum[:, 0], 10 + 0.1 * np.arange(6), atol=1e-6)
    np.testing.assert_allclose(tum[:, 1:4], res.poses[:, :3, 3], atol=1e-9)
    ds.close()


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda p: (p / "a.bag").write_bytes(bytes(range(256)) * 12), "a.bag: not a ROS 1 bag"),
        (lambda p: (p / "a.bag").write_bytes(b""), "a.bag: empty file, not a ROS 1 bag"),
        (lambda p: (p / "a.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x07" * 300), "a.bag: cannot open bag: "),
        (lambda p: (p / "a").mkdir() or (p / "a" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n"),
         "metadata.yaml: ROS 2 bag description without 'version'"),
        (lambda p: (p / "a").mkdir() or (p / "a" / "metadata.yaml").write_bytes(b"\xff\xfe\x00 garbage"),
         "metadata.yaml: not a ROS 2 bag description (not UTF-8 text)"),
        (lambda p: (p / "a").mkdir() or (p / "a" / "metadata.yaml").write_text("foo: [1\n"),
         "metadata.yaml:2: invalid YAML"),
    ],
)
def test_garbage_bag_is_one_line_naming_the_file(tmp_path, capsys, make, reason):
    """Random bytes, an empty or truncated .bag and broken metadata.yaml: one line naming the
    file, no reader internals (they used to read 'UnicodeDecodeError: ...', 'KeyError('version')')."""
    from eliot_lo.cli import main

    make(tmp_path)
    data = tmp_path / "a.bag" if (tmp_path / "a.bag").exists() else tmp_path / "a"
    rc = main(["odometry", str(data), "-o", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("eliot: error: "), err
    assert reason in err and str(tmp_path) in err, err
    for internal in ("Error(", "Error:", "Traceback", "codec", "KeyError"):
        assert internal not in err, err
    assert not (tmp_path / "out").exists()


def test_bag_clouds_without_intensity_warn_once(tmp_path):
    poses, scans = street_drive(3)
    path = tmp_path / "drive"
    write_pointcloud2_bag(path, [s[::20] for s in scans], version=2)
    with RosbagDataset(path) as bag:
        msg = None
        for conn, _, raw in bag._reader.messages(connections=bag._connections):
            msg = bag._reader.deserialize(raw, conn.msgtype)
            break
    msg.fields = [f for f in msg.fields if f.name != "intensity"]
    with pytest.warns(UserWarning, match=r"PointCloud2 on /points in .*: no intensity field \(fields: x, y, z\)"):
        pts = pointcloud2_to_xyzi(msg, path=path, source=f"PointCloud2 on /points in {path}")
    assert (pts[:, 3] == 0).all()


def _cloud(fields, point_step, n=2):
    return SimpleNamespace(fields=fields, is_bigendian=False, point_step=point_step, row_step=point_step * n,
                           width=n, height=1, data=np.zeros(max(point_step, 16) * n, np.uint8))


_XYZI = [_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 7), _field("intensity", 12, 7)]


@pytest.mark.parametrize(
    ("fields", "step", "reason"),
    [
        (_XYZI, 8, "'z' .*outside point_step 8"),
        (_XYZI, 0, "outside point_step 0"),
        ([*_XYZI[:3], _field("intensity", 20, 7)], 16, "'intensity' .*outside point_step 16"),
        ([_field("x", 0, 7, count=3), _field("y", 12, 7), _field("z", 16, 7)], 20, "field 'x' has 3 values per point"),
        ([_field("x", 0, 7), _field("y", 0, 7), _field("z", 8, 7)], 16, "'x' and 'y' overlap"),
    ],
)
def test_pointcloud2_whose_layout_cannot_be_right_is_an_error(fields, step, reason):
    with pytest.raises(EliotError, match=reason):
        pointcloud2_to_xyzi(_cloud(fields, step))


def test_bag_intensity_scale_from_the_field_type_or_the_first_message(tmp_path):
    scans = [np.array([[1, 2, 3, 200.0], [4, 5, 6, 0]], np.float32)] * 2
    write_pointcloud2_bag(tmp_path / "b", scans)
    with RosbagDataset(tmp_path / "b") as bag:
        assert bag.intensity_scale == 255.0  # float32 field, values up to 200
        np.testing.assert_array_equal(bag[0][:, 3], [200, 0])  # as stored
    with RosbagDataset(tmp_path / "b", intensity_scale=1000.0) as bag:
        assert bag.intensity_scale == 1000.0
    msg = _cloud([*_XYZI[:3], _field("intensity", 12, 4)], 16)  # uint16
    from eliot_lo.io.rosbag import _structured
    from eliot_lo.io.scans import stored_intensity_scale

    assert stored_intensity_scale(_structured(msg, None)) == 65535.0
