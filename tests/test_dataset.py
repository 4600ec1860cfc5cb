"""The dataset contract (``eliot_lo.io.dataset``): every reader keeps it, the pipeline and
training read only through it, and a dataset built in memory is scored like the same data
read from disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eliot_lo.errors import EliotError
from eliot_lo.io.dataset import (
    CONTRACT,
    InMemoryDataset,
    ScanDataset,
    as_dataset,
    location,
)
from eliot_lo.io.factory import open_dataset, open_sequences
from eliot_lo.io.kitti import KittiSequence, read_poses
from eliot_lo.io.rosbag import RosbagDataset, write_pointcloud2_bag
from eliot_lo.io.scans import ScanFolder, write_pcd

from _helpers_street import street_drive
from _helpers_train import TR, _write_layout

N = 4


@pytest.fixture(scope="module")
def drive():
    poses, scans = street_drive(N)
    return poses, [s[::4].copy() for s in scans]


@pytest.fixture(scope="module")
def on_disk(tmp_path_factory, drive):
    """The same four scans as a KITTI sequence, a .pcd folder and a ROS 2 bag."""
    poses, scans = drive
    root = tmp_path_factory.mktemp("ds")
    _write_layout(root / "kitti", "00", poses, scans)
    for k, s in enumerate(scans):
        write_pcd(root / "pcd" / f"{k}.pcd", s)
    write_pointcloud2_bag(root / "bag", scans, [5.0 + 0.1 * k for k in range(N)], version=2)
    return root


def test_every_reader_keeps_the_contract(on_disk, drive):
    poses, scans = drive
    kitti = open_dataset(on_disk / "kitti", sequence="0")
    folder = open_dataset(on_disk / "pcd")
    bag = open_dataset(on_disk / "bag")
    memory = as_dataset(scans)
    assert isinstance(kitti, KittiSequence) and isinstance(folder, ScanFolder)
    assert isinstance(bag, RosbagDataset) and isinstance(memory, InMemoryDataset)
    for ds in (kitti, folder, bag, memory):
        assert isinstance(ds, ScanDataset) and as_dataset(ds) is ds
        assert all(hasattr(ds, m) for m in CONTRACT)
        assert len(ds) == N and ds.timestamps.shape == (N,)
        for k in (0, N - 1):
            np.testing.assert_allclose(ds[k][:, :3], scans[k][:, :3], atol=1e-5)
    # what each knows
    np.testing.assert_allclose(kitti.gt_poses, poses, atol=1e-9)
    np.testing.assert_allclose(kitti.T_cam0_lidar, TR, atol=1e-6)
    assert kitti.sequence_id == "00" and kitti.scan_path(1).name == "000001.bin"
    assert folder.gt_poses is None and folder.T_cam0_lidar is None and folder.scan_path(2).name == "2.pcd"
    assert bag.gt_poses is None and bag.T_cam0_lidar is None and bag.scan_path(0) is None
    np.testing.assert_allclose(bag.timestamps, 5.0 + 0.1 * np.arange(N))
    np.testing.assert_allclose(memory.timestamps, 0.1 * np.arange(N))  # the 10 Hz default
    # what a message about a scan names: its file, else the dataset's path
    assert location(kitti, 3) == kitti.scan_path(3) and location(bag, 3) == on_disk / "bag"
    assert location(memory, 1) is None
    bag.close()


def test_as_dataset_refuses_a_half_kept_contract(drive):
    _, scans = drive

    class Half:
        gt_poses = None
        timestamps = np.zeros(2)

        def __len__(self):
            return 2

        def __getitem__(self, k):
            return scans[k]

    with pytest.raises(EliotError, match="in part: missing path, sequence_id, T_cam0_lidar, scan_path, close"):
        as_dataset(Half())
    with pytest.raises(EliotError, match="needs len"):
        as_dataset(42)
    with pytest.raises(EliotError, match=r"ground-truth poses must have shape \(4, 4, 4\)"):
        InMemoryDataset(scans, gt_poses=np.zeros((3, 4, 4)))


def test_a_dataset_in_memory_is_scored_like_the_same_data_on_disk(on_disk, drive, tmp_path):
    """The pipeline reads nothing but the contract: the same scans, timestamps, ground truth
    and camera map give the same poses, metric and camera-frame poses file."""
    from eliot_lo.odometry.pipeline import OdometryPipeline
    from eliot_lo.odometry.registry import make_estimator

    _, scans = drive
    kitti = KittiSequence(on_disk / "kitti", "00")
    memory = InMemoryDataset(scans, timestamps=kitti.timestamps, gt_poses=kitti.gt_poses,
                             T_cam0_lidar=kitti.T_cam0_lidar, sequence_id="00")
    runs = {}
    for name, ds in (("disk", kitti), ("memory", memory)):
        runs[name] = OdometryPipeline(ds, make_estimator("gicp", num_threads=1), tmp_path / name,
                                      progress=False, plots=False).run()
    a, b = runs["disk"], runs["memory"]
    np.testing.assert_array_equal(a.poses, b.poses)
    assert a.kitti_frame == b.kitti_frame == "camera"
    assert a.metrics["summary"] == b.metrics["summary"]
    np.testing.assert_array_equal(read_poses(tmp_path / "disk" / "poses_kitti.txt"),
                                  read_poses(tmp_path / "memory" / "poses_kitti.txt"))
    assert a.metrics["summary"]["ate_rmse"] < 0.05  # GICP tracks the known drive (too short for t_rel)


def test_pair_dataset_reads_through_the_contract(on_disk, drive):
    """Training's pairs of a sequence in memory (no scan files: no disk cache) equal those of
    the same sequence read from disk."""
    from eliot_lo.train.data import PairDataset

    _, scans = drive
    kitti = open_sequences(on_disk / "kitti", ["00"])[0]
    memory = InMemoryDataset(scans, gt_poses=kitti.gt_poses, T_cam0_lidar=kitti.T_cam0_lidar, sequence_id="00")
    a = PairDataset([kitti], 256, cache_dir=None, seed=3)
    b = PairDataset([memory], 256, cache_dir=None, seed=3)
    assert len(a) == len(b) == N - 1
    for i in range(len(a)):
        x, y = a[(2, i)], b[(2, i)]
        np.testing.assert_allclose(x["points_p"], y["points_p"], atol=1e-6)
        np.testing.assert_allclose(x["T_p_q"], y["T_p_q"], atol=1e-12)
    assert b.pair_paths(0) == (None, None) and a.pair_paths(0)[1] == kitti.scan_path(1)
    with pytest.raises(EliotError, match="needs ground-truth poses"):
        PairDataset([InMemoryDataset(scans)], 64)


def test_a_kitti_root_with_one_sequence_needs_no_sequence_id(on_disk, drive, tmp_path):
    poses, scans = drive
    ds = open_dataset(on_disk / "kitti")  # only 00
    assert isinstance(ds, KittiSequence) and ds.sequence_id == "00" and len(ds) == N
    np.testing.assert_array_equal(ds[1][0], open_dataset(on_disk / "kitti", sequence="00")[1][0])
    _write_layout(tmp_path / "two", "00", poses, scans)
    _write_layout(tmp_path / "two", "01", poses, scans)
    with pytest.raises(EliotError, match=r"a KITTI root needs --sequence \(has: 00, 01\)"):
        open_dataset(tmp_path / "two")
    assert open_dataset(tmp_path / "two", sequence="1").sequence_id == "01"


def test_open_sequences_reports_before_any_work(on_disk, tmp_path):
    with pytest.raises(EliotError, match="benchmark sequence 05 not found"):
        open_sequences(on_disk / "kitti", ["00", "05"], what="benchmark")
    with pytest.raises(EliotError, match="no 'sequences' folder"):
        open_sequences(on_disk / "pcd", ["00"])
    bare = tmp_path / "bare"
    (bare / "sequences" / "03" / "velodyne").mkdir(parents=True)
    for k in range(2):
        np.zeros((10, 4), np.float32).tofile(bare / "sequences" / "03" / "velodyne" / f"{k:06d}.bin")
    with pytest.raises(EliotError, match="benchmark sequence 03 has no ground-truth poses") as err:
        open_sequences(bare, ["3"], what="benchmark")
    assert Path(err.value.path).name == "03.txt"


def test_every_dataset_says_what_intensity_means_full_reflectance(tmp_path):
    from eliot_lo.io.dataset import InMemoryDataset, ScanDataset
    from eliot_lo.io.kitti import KittiSequence

    from _helpers_train import make_sequence

    assert ScanDataset.intensity_scale is None
    assert KittiSequence(make_sequence(tmp_path, "00", n_frames=2, points_per_scan=200), "00").intensity_scale == 1.0
    scans = [np.array([[1, 2, 3, 40000.0]], np.float32)] * 2
    assert InMemoryDataset(scans).intensity_scale == 65535.0
    assert InMemoryDataset(scans, intensity_scale=50000.0).intensity_scale == 50000.0
