"""KITTI / TUM I/O: round trips, frame conversion, strict parsing, the sequence object."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eliot_lo.core import geometry as g
from eliot_lo.errors import EliotError
from eliot_lo.io import kitti
from eliot_lo.io.atomic import atomic_write_text
from eliot_lo.io.tum import read_tum, write_tum


def random_poses(rng, n):
    rotvec = rng.normal(size=(n, 3))
    rotvec *= rng.uniform(0, np.pi, size=(n, 1)) / np.linalg.norm(rotvec, axis=1, keepdims=True)
    return g.make_se3(g.axis_angle_to_matrix(rotvec), rng.normal(scale=50.0, size=(n, 3)))


def make_sequence(root: Path, seq: str, poses_lidar: np.ndarray, calib: kitti.KittiCalib, rng):
    seq_dir = root / "sequences" / seq
    for i in range(len(poses_lidar)):
        kitti.write_velodyne_bin(seq_dir / "velodyne" / f"{i:06d}.bin", rng.normal(size=(10 + i, 4)))
    kitti.write_calib(seq_dir / "calib.txt", calib)
    kitti.write_times(seq_dir / "times.txt", np.arange(len(poses_lidar)) * 0.1036)
    kitti.write_poses_camera_frame(root / "poses" / f"{seq}.txt", poses_lidar, calib)


# --------------------------------------------------------------------------- scans


def test_velodyne_round_trip_and_mmap(tmp_path, rng):
    pts = rng.normal(size=(1000, 4)).astype(np.float32)
    path = kitti.write_velodyne_bin(tmp_path / "000000.bin", pts)
    assert path.stat().st_size == 1000 * 16
    out = kitti.read_velodyne_bin(path)
    assert out.dtype == np.float32 and out.shape == (1000, 4)
    np.testing.assert_array_equal(out, pts)
    mm = kitti.read_velodyne_bin(path, mmap=True)
    np.testing.assert_array_equal(mm, pts)
    assert not mm.flags.writeable
    # no temporary file left behind
    assert [p.name for p in tmp_path.iterdir()] == ["000000.bin"]


def test_velodyne_bad_size_names_file(tmp_path):
    bad = tmp_path / "000001.bin"
    bad.write_bytes(b"\0" * 20)
    with pytest.raises(EliotError, match="000001.bin.*multiple of 16") as info:
        kitti.read_velodyne_bin(bad)
    assert info.value.path == bad
    with pytest.raises(EliotError, match="not found"):
        kitti.read_velodyne_bin(tmp_path / "missing.bin")
    with pytest.raises(EliotError, match=r"\(N, 4\)"):
        kitti.write_velodyne_bin(tmp_path / "x.bin", np.zeros((3, 3)))
    assert not (tmp_path / "x.bin").exists()


# --------------------------------------------------------------------------- calib, times, poses


def test_calib_round_trip_real_file(kitti_gt_root, tmp_path):
    calib = kitti.read_calib(kitti_gt_root / "calib" / "00-02.txt")
    assert calib.P0.shape == (3, 4) and calib.Tr.shape == (4, 4)
    np.testing.assert_allclose(calib.P0[0, 0], 718.856)
    np.testing.assert_allclose(calib.Tr[3], [0, 0, 0, 1])
    assert g.is_se3(calib.Tr, atol=1e-5)  # the published Tr is orthonormal to ~1e-6
    out = kitti.read_calib(kitti.write_calib(tmp_path / "calib.txt", calib))
    for name in ("P0", "P1", "P2", "P3", "Tr"):
        np.testing.assert_allclose(getattr(out, name), getattr(calib, name), rtol=1e-12, atol=1e-15)


def test_calib_tr_velo_to_cam_spelling_and_errors(tmp_path):
    Tr = np.hstack([g.rot_z(0.3), [[1.0], [2.0], [3.0]]]).ravel()
    p = tmp_path / "calib.txt"
    p.write_text(
        "P2: " + " ".join(["1"] * 12)
        + "\nTr_velo_to_cam: " + " ".join(map(str, Tr))
        + "\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
    )
    calib = kitti.read_calib(p)
    np.testing.assert_allclose(calib.Tr[:3].ravel(), Tr)
    np.testing.assert_allclose(calib.P0, np.hstack([np.eye(3), np.zeros((3, 1))]))
    assert set(calib.extra) == {"R0_rect"}
    p.write_text("P0: 1 2 3\n")
    with pytest.raises(EliotError, match="no 'Tr'"):
        kitti.read_calib(p)
    p.write_text("Tr: 1 2 x 4\n")
    with pytest.raises(EliotError, match=r"calib.txt:1: not a number: 'x'"):
        kitti.read_calib(p)
    p.write_text("\nTr: 1 2 3\n")
    with pytest.raises(EliotError, match=r"calib.txt:2: Tr needs 12 or 16 numbers"):
        kitti.read_calib(p)


def test_times_round_trip(kitti_gt_root, tmp_path):
    t = kitti.read_times(kitti_gt_root / "times" / "07.txt")
    assert t.shape == (1101,) and t[0] == 0.0 and np.all(np.diff(t) > 0)
    np.testing.assert_array_equal(kitti.read_times(kitti.write_times(tmp_path / "t.txt", t)), t)


def test_poses_round_trip(kitti_gt_root, tmp_path, rng):
    gt = kitti.read_poses(kitti_gt_root / "poses" / "07.txt")
    assert gt.shape == (1101, 4, 4)
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-6)
    np.testing.assert_array_equal(gt[:, 3], np.broadcast_to([0, 0, 0, 1.0], (1101, 4)))
    P = random_poses(rng, 30)
    out = kitti.read_poses(kitti.write_poses(tmp_path / "p.txt", P))
    np.testing.assert_allclose(out, P, rtol=1e-12, atol=1e-12)
    # 3x4 input is accepted too
    out34 = kitti.read_poses(kitti.write_poses(tmp_path / "p34.txt", P[:, :3]))
    np.testing.assert_allclose(out34, P, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1 0 0 0 0 1 0 0 0 0 1", r"p.txt:3: expected 12 columns, found 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 0 5", r"p.txt:3: expected 12 columns, found 13"),
        ("1 0 0 0 0 1 0 abc 0 0 1 0", r"p.txt:3: not a number: 'abc'"),
        ("1 0 0 nan 0 1 0 0 0 0 1 0", r"p.txt:3: non-finite value: 'nan'"),
        ("1 0 0 0 0 1 0 0 0 0 1 inf", r"p.txt:3: non-finite value: 'inf'"),
    ],
)
def test_poses_strict_parsing(tmp_path, line, message):
    good = "1 0 0 0 0 1 0 0 0 0 1 0\n"
    p = tmp_path / "p.txt"
    p.write_text(good + "\n" + line + "\n" + good)  # line 2 blank (skipped), bad line is 3
    with pytest.raises(EliotError, match=message) as info:
        kitti.read_poses(p)
    assert info.value.line == 3 and info.value.path == p
    assert "\n" not in str(info.value)


def test_poses_empty_and_missing(tmp_path):
    (tmp_path / "e.txt").write_text("\n")
    with pytest.raises(EliotError, match="no poses"):
        kitti.read_poses(tmp_path / "e.txt")
    with pytest.raises(EliotError, match="not found"):
        kitti.read_poses(tmp_path / "nope.txt")
    with pytest.raises(EliotError, match="not finite"):
        kitti.write_poses(tmp_path / "w.txt", np.full((2, 4, 4), np.nan))
    assert not (tmp_path / "w.txt").exists()


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    p = tmp_path / "p.txt"
    p.write_text("old\n")

    class Boom:
        def encode(self, _):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        atomic_write_text(p, Boom())  # type: ignore[arg-type]
    assert p.read_text() == "old\n"
    assert [q.name for q in tmp_path.iterdir()] == ["p.txt"]


# --------------------------------------------------------------------------- frames


def test_camera_lidar_round_trip(kitti_gt_root, rng):
    Tr = kitti.read_calib(kitti_gt_root / "calib" / "00-02.txt").Tr
    P = random_poses(rng, 20)
    np.testing.assert_allclose(kitti.lidar_to_camera(kitti.camera_to_lidar(P, Tr), Tr), P, atol=1e-9)
    # a pure camera-frame forward motion (z) is a LiDAR forward motion (x)
    step = g.make_se3(t=[0.0, 0.0, 1.0])
    T = kitti.camera_to_lidar(step, Tr)
    np.testing.assert_allclose(T[:3, 3], [1.0, 0.0, 0.0], atol=2e-2)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)


def test_kitti_00_lidar_frame_is_z_up(kitti_gt_root):
    Tr = kitti.read_calib(kitti_gt_root / "calib" / "00-02.txt").Tr
    P = kitti.read_poses(kitti_gt_root / "poses" / "00.txt")
    T = kitti.camera_to_lidar(P, Tr)
    np.testing.assert_allclose(T[0], np.eye(4), atol=1e-5)
    xyz = T[:, :3, 3]
    extent = xyz.max(axis=0) - xyz.min(axis=0)
    assert extent[0] > 400 and extent[1] > 400 and extent[2] < 0.1 * min(extent[0], extent[1])
    # the LiDAR z axis stays (nearly) vertical along the whole drive
    assert np.min(T[:, 2, 2]) > 0.98
    # and the car drives forward along its own x axis
    rel = g.relative_motions(T)
    assert np.median(rel[:, 0, 3]) > 0.5 and np.median(np.abs(rel[:, 1, 3])) < 0.05


# --------------------------------------------------------------------------- sequences


def test_kitti_sequence(tmp_path, rng, kitti_gt_root):
    calib = kitti.read_calib(kitti_gt_root / "calib" / "00-02.txt")
    T = random_poses(rng, 5)
    make_sequence(tmp_path, "03", T, calib, rng)
    (tmp_path / "sequences" / "11" / "velodyne").mkdir(parents=True)
    kitti.write_velodyne_bin(tmp_path / "sequences" / "11" / "velodyne" / "000000.bin", np.zeros((2, 4)))
    assert kitti.list_sequences(tmp_path) == ["03", "11"]

    seq = kitti.KittiSequence(tmp_path, 3)
    assert seq.sequence_id == "03" and len(seq) == 5
    assert seq[2].shape == (12, 4) and seq[2].dtype == np.float32
    assert seq[-1].shape == (14, 4)
    assert seq.scan_path(4).name == "000004.bin"
    with pytest.raises(IndexError):
        seq[5]
    assert len(list(seq)) == 5
    np.testing.assert_allclose(seq.timestamps, np.arange(5) * 0.1036)
    np.testing.assert_allclose(seq.gt_poses, T, atol=1e-9)
    np.testing.assert_allclose(seq.calib.Tr, calib.Tr)

    test_seq = kitti.KittiSequence(tmp_path, "11")
    assert test_seq.gt_poses is None and test_seq.calib is None
    np.testing.assert_allclose(test_seq.timestamps, [0.0])

    with pytest.raises(EliotError, match="sequence 05 not found"):
        kitti.KittiSequence(tmp_path, "05")
    with pytest.raises(EliotError, match="no 'sequences' folder"):
        kitti.list_sequences(tmp_path / "sequences")


def test_kitti_sequence_count_mismatch(tmp_path, rng):
    T = random_poses(rng, 3)
    make_sequence(tmp_path, "00", T, kitti.KittiCalib(), rng)
    kitti.write_poses(tmp_path / "poses" / "00.txt", T[:2])
    with pytest.raises(EliotError, match=r"00.txt: 2 poses for 3 scans"):
        _ = kitti.KittiSequence(tmp_path, "00").gt_poses


# --------------------------------------------------------------------------- TUM


def test_tum_round_trip(tmp_path, rng):
    P = random_poses(rng, 25)
    t = 1.3e9 + np.arange(25) * 0.1
    p = write_tum(tmp_path / "traj.tum", t, P)
    first = p.read_text().splitlines()[0].split()
    assert len(first) == 8
    np.testing.assert_allclose(float(first[7]), g.matrix_to_quat(P[0, :3, :3])[0], atol=1e-12)  # qw last
    t2, P2 = read_tum(p)
    np.testing.assert_allclose(t2, t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(P2, P, atol=1e-9)
    # comments are skipped, bad tokens are reported with the file line
    p.write_text("# timestamp tx ty tz qx qy qz qw\n0 1 2 3 0 0 0 1\n1 1 2 3 0 0 0 x\n")
    with pytest.raises(EliotError, match=r"traj.tum:3: not a number"):
        read_tum(p)
    p.write_text("# c\n0 1 2 3 0 0 0 1\n1 1 2 3 0 0 0 0\n")
    with pytest.raises(EliotError, match=r"traj.tum:3: zero quaternion"):
        read_tum(p)


# --------------------------------------------------------------------------- io.text: one strict parser


def test_parse_table_keeps_the_file_line_of_each_row():
    from eliot_lo.io.text import parse_table

    table = parse_table("# header\n1 2\n\n  \n3 4\n# c\n5 6\n", 2, comment="#")
    np.testing.assert_array_equal(table.values, [[1, 2], [3, 4], [5, 6]])
    np.testing.assert_array_equal(table.lines, [2, 5, 7])
    assert len(table) == 3
    empty = parse_table("\n# only a comment\n", (8, 3), comment="#")
    assert empty.values.shape == (0, 8) and empty.lines.shape == (0,)
    with pytest.raises(EliotError, match=r"^expected 2 columns, found 3$") as info:
        parse_table("1 2\n\n1 2 3\n", (2, 3))
    assert info.value.line == 3 and info.value.path is None


def test_read_poses_return_lines_skips_blank_lines(tmp_path):
    p = tmp_path / "p.txt"
    row = "1 0 0 0 0 1 0 0 0 0 1 0\n"
    p.write_text("\n" + row + "\n\n" + row)
    poses, lines = kitti.read_poses(p, return_lines=True)
    assert poses.shape == (2, 4, 4) and list(lines) == [2, 5]
    np.testing.assert_array_equal(poses, kitti.read_poses(p))


def test_parse_calib_is_read_calib_of_the_text(kitti_gt_root, tmp_path):
    from eliot_lo.sim.trajectory import kitti_calib_00_02

    text = (kitti_gt_root / "calib" / "00-02.txt").read_text()
    parsed, read = kitti.parse_calib(text), kitti.read_calib(kitti_gt_root / "calib" / "00-02.txt")
    for name in ("P0", "P1", "P2", "P3", "Tr"):
        np.testing.assert_array_equal(getattr(parsed, name), getattr(read, name))
    np.testing.assert_array_equal(parsed.Tr, kitti_calib_00_02().Tr)
    # without a file: the line only; with path= the file and the line, as read_calib
    with pytest.raises(EliotError, match=r"^not a number: 'x'$") as info:
        kitti.parse_calib("\nTr: 1 2 x 4\n")
    assert info.value.line == 2
    with pytest.raises(EliotError, match=r"c.txt:1: expected 'KEY: numbers'"):
        kitti.parse_calib("Tr 1 2 3\n", path=tmp_path / "c.txt")


def test_to_4x4_is_the_one_completion():
    from eliot_lo.io.text import to_4x4

    T = np.arange(24.0).reshape(2, 3, 4)
    out = to_4x4(T)
    assert out.shape == (2, 4, 4)
    np.testing.assert_array_equal(out[:, :3], T)
    np.testing.assert_array_equal(out[:, 3], [[0, 0, 0, 1]] * 2)
    np.testing.assert_array_equal(to_4x4(T[0]), out[0])
    np.testing.assert_array_equal(to_4x4(out), out)
    calib = kitti.KittiCalib(Tr=T[0])
    np.testing.assert_array_equal(calib.Tr, out[0])


def test_the_10hz_period_is_the_devkits():
    from eliot_lo.core import metrics

    assert kitti.KITTI_FRAME_PERIOD is metrics.KITTI_FRAME_PERIOD == 0.1


@pytest.mark.parametrize(
    "Tr",
    [
        np.zeros(12),  # singular
        2 * np.hstack([g.rot_z(0.3), [[1.0], [2.0], [3.0]]]).ravel(),  # scaled by 2
        np.concatenate([np.eye(4)[:3].ravel(), [5, 5, 5, 5]]),  # a 4x4 with last row 5 5 5 5
        np.hstack([np.diag([1.0, 1.0, -1.0]), np.zeros((3, 1))]).ravel(),  # a reflection
    ],
)
def test_a_calibration_that_is_not_rigid_is_bad_input_naming_its_line(tmp_path, Tr):
    p = tmp_path / "calib.txt"
    p.write_text("P0: " + " ".join(["1"] * 12) + "\nTr: " + " ".join(map(str, Tr)) + "\n")
    with pytest.raises(EliotError, match=r"calib.txt:2: Tr is not a rigid transform"):
        kitti.read_calib(p)


def test_a_poses_file_one_line_short_fails_when_the_sequence_opens(tmp_path):
    from _helpers_train import make_sequence

    root = make_sequence(tmp_path, "07", n_frames=4, points_per_scan=500)
    poses = root / "poses" / "07.txt"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[:3]))
    with pytest.raises(EliotError, match="3 poses for 4 scans"):
        kitti.KittiSequence(root, "07")
