"""``eliot odometry`` / ``eliot benchmark`` / ``eliot attention`` end to end, results checked."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from eliot_lo.cli import main
from eliot_lo.core.geometry import inverse
from eliot_lo.core.metrics import kitti_sequence_errors
from eliot_lo.io.kitti import KittiSequence, lidar_to_camera, read_poses
from eliot_lo.io.scans import write_pcd

from _helpers_odometry import sim_root  # noqa: F401 (fixture)


def _frames_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _short_copy(src_root: Path, dst_root: Path, n: int) -> Path:
    """The first ``n`` frames of the simulated 09 as a new KITTI root."""
    src, dst = src_root / "sequences" / "09", dst_root / "sequences" / "09"
    (dst / "velodyne").mkdir(parents=True)
    for k in range(n):
        shutil.copy(src / "velodyne" / f"{k:06d}.bin", dst / "velodyne")
    shutil.copy(src / "calib.txt", dst)
    (dst / "times.txt").write_text("".join((src / "times.txt").read_text().splitlines(True)[:n]))
    (dst_root / "poses").mkdir()
    (dst_root / "poses" / "09.txt").write_text("".join((src_root / "poses" / "09.txt").read_text().splitlines(True)[:n]))
    return dst_root


def test_odometry_cli_results_folder(sim_root, tmp_path, capsys):
    out = tmp_path / "res"
    code = main(["odometry", str(sim_root), "--sequence", "09", "--method", "gicp", "--out", str(out), "--no-progress"])
    assert code == 0
    seq = KittiSequence(sim_root, "09")
    n = len(seq)
    poses = np.load(out / "poses.npy")
    assert poses.shape == (n, 4, 4)
    # KITTI text is the camera frame (a calibration is known) and matches the LiDAR poses
    kitti = read_poses(out / "poses_kitti.txt")
    np.testing.assert_allclose(kitti, lidar_to_camera(poses, seq.calib.Tr), atol=1e-9)
    gt_cam = seq.gt_poses_camera
    gt_from_first = inverse(gt_cam[0]) @ gt_cam  # the estimate starts at the identity
    assert np.abs(kitti[:, :3, 3] - gt_from_first[:, :3, 3]).max() < 0.5
    tum = np.loadtxt(out / "poses_tum.txt")
    np.testing.assert_allclose(tum[:, 0], seq.timestamps, atol=1e-9)
    np.testing.assert_allclose(tum[:, 1:4], poses[:, :3, 3], atol=1e-9)
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["method"]["method"] == "gicp" and cfg["method"]["registration"] == "GICP"
    assert cfg["poses_kitti_frame"] == "camera" and cfg["dataset"]["frames"] == n
    rows = _frames_csv(out / "frames.csv")
    assert len(rows) == n and {r["status"] for r in rows} == {"ok"}
    assert all(float(r["time_ms"]) > 0 for r in rows[1:])
    np.testing.assert_allclose([float(r["timestamp"]) for r in rows], seq.timestamps, atol=1e-6)
    metrics = json.loads((out / "metrics.json").read_text())
    errs = kitti_sequence_errors(seq.gt_poses_camera, kitti)  # recomputed from the written file
    assert metrics["summary"]["t_rel"] == pytest.approx(errs.t_rel, rel=1e-6)
    assert 0 < metrics["summary"]["t_rel"] < 1.0 and metrics["skipped_frames"] == []
    ms = np.mean([float(r["time_ms"]) for r in rows])
    assert metrics["timing"]["ms_per_frame"] == pytest.approx(ms, rel=1e-3)
    for png in ("trajectory.png", "errors.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    summary = next(line for line in printed.splitlines() if line.startswith("gicp:"))
    # one line even when not a terminal (capsys: no 80-column wrapping)
    assert "Hz" in summary and "t_rel" in summary and "ATE" in summary and "segments)" in summary


def test_unreadable_frame_is_skipped_and_flagged(sim_root, tmp_path):
    root = _short_copy(sim_root, tmp_path / "kitti", 15)
    bad = root / "sequences" / "09" / "velodyne" / "000007.bin"
    bad.write_bytes(b"\x00" * 10)  # not a multiple of 16 bytes
    out = tmp_path / "res"
    assert main(["odometry", str(root), "-s", "09", "-m", "gicp", "-o", str(out), "--no-progress"]) == 0
    rows = _frames_csv(out / "frames.csv")
    assert [r["status"] for r in rows].count("skipped") == 1 and rows[7]["status"] == "skipped"
    assert "000007.bin" in rows[7]["message"]
    P = np.load(out / "poses.npy")
    np.testing.assert_allclose(P[7], P[6] @ inverse(P[5]) @ P[6], atol=1e-9)  # constant velocity
    gt = KittiSequence(root, "09").gt_poses
    # frame 8 was registered against frame 6 across the gap: still on the ground truth
    assert np.linalg.norm((inverse(gt[0]) @ gt[8])[:3, 3] - P[8][:3, 3]) < 0.1
    assert json.loads((out / "metrics.json").read_text())["skipped_frames"] == [7]


def test_scan_folder_without_ground_truth(sim_root, tmp_path, capsys):
    seq = KittiSequence(sim_root, "09")
    folder = tmp_path / "pcd"
    for k in range(6):
        write_pcd(folder / f"{k:04d}.pcd", seq[k])
    out = tmp_path / "res"
    (tmp_path / "kiss.yaml").write_text("voxel_size: 0.5\nmax_range: 80.0\n")
    assert main(["odometry", str(folder), "-m", "kiss_icp", "-c", str(tmp_path / "kiss.yaml"), "-o", str(out), "--no-progress"]) == 0
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["poses_kitti_frame"] == "lidar" and cfg["dataset"]["type"] == "ScanFolder"
    assert cfg["method"]["voxel_size"] == 0.5 and cfg["method"]["max_range"] == 80.0
    # without calibration the KITTI text holds the LiDAR-frame poses, 10 Hz clock from indices
    np.testing.assert_allclose(read_poses(out / "poses_kitti.txt"), np.load(out / "poses.npy"), atol=1e-9)
    np.testing.assert_allclose(np.loadtxt(out / "poses_tum.txt")[:, 0], 0.1 * np.arange(6), atol=1e-9)
    metrics = json.loads((out / "metrics.json").read_text())
    assert "summary" not in metrics and metrics["frames"] == 6
    assert not (out / "trajectory.png").exists()
    gt = seq.gt_poses[:6]
    est = np.load(out / "poses.npy")
    assert np.abs((inverse(gt[0]) @ gt[5])[:3, 3] - est[5][:3, 3]).max() < 0.3
    (tmp_path / "bad.yaml").write_text("voxel: 0.5\n")
    assert main(["odometry", str(folder), "-m", "kiss_icp", "-c", str(tmp_path / "bad.yaml"), "-o", str(tmp_path / "r2")]) == 2
    assert "voxel: Extra inputs are not permitted" in capsys.readouterr().err


def test_eliot_cli_batched_and_mismatched_weights(sim_root, tmp_path, weights, capsys):
    out = tmp_path / "res"
    args = ["odometry", str(sim_root), "-s", "09", "-m", "eliot", "-w", str(weights), "--device", "cpu",
            "--max-frames", "6", "--batch-size", "4", "-o", str(out), "--no-progress"]
    assert main(args) == 0
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["method"]["num_points_resolved"] == 2048 and cfg["pipeline"]["batch_size"] == 4
    assert len(_frames_csv(out / "frames.csv")) == 6
    # a weights file whose stored config does not match its tensors
    from safetensors.torch import load_file, save_file
    from safetensors import safe_open

    with safe_open(str(weights), framework="pt") as f:
        meta = dict(f.metadata())
    cfg_json = json.loads(meta["eliot_config"])
    cfg_json["transformer"]["enc_dim"] = 32
    meta["eliot_config"] = json.dumps(cfg_json)
    bad = tmp_path / "bad.safetensors"
    save_file(load_file(str(weights)), str(bad), metadata=meta)
    capsys.readouterr()
    code = main(["odometry", str(sim_root), "-s", "09", "-m", "eliot", "-w", str(bad), "-o", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and "do not match the model config" in err and "bad.safetensors" in err
    assert not (tmp_path / "x").exists()
    import eliot_lo.odometry.learned as learned

    real = learned.shipped_weights
    learned.shipped_weights = lambda: None  # an install without default weights
    try:
        assert main(["odometry", str(sim_root), "-s", "09", "-m", "eliot", "-o", str(tmp_path / "y")]) == 2
    finally:
        learned.shipped_weights = real
    assert "needs --weights" in capsys.readouterr().err


def test_odometry_cli_bad_inputs(sim_root, tmp_path, capsys):
    (tmp_path / "two" / "sequences" / "00").mkdir(parents=True)
    (tmp_path / "two" / "sequences" / "09").symlink_to(sim_root / "sequences" / "09")
    assert main(["odometry", str(tmp_path / "two"), "-m", "gicp", "-o", str(tmp_path / "o")]) == 2
    assert "needs --sequence (has: 00, 09)" in capsys.readouterr().err
    assert main(["odometry", str(sim_root), "-s", "09", "-m", "loam", "-o", str(tmp_path / "o")]) == 2
    assert "unknown odometry method" in capsys.readouterr().err
    from eliot_lo.io.rosbag import write_pointcloud2_bag

    bag = write_pointcloud2_bag(tmp_path / "bag", [np.zeros((20, 4), np.float32)], topic="/points")
    assert main(["odometry", str(bag), "--topic", "/lidar", "-o", str(tmp_path / "o")]) == 2
    assert "topic '/lidar' not in the bag; topics: /points [sensor_msgs/msg/PointCloud2]" in capsys.readouterr().err


def test_benchmark_cli_table_and_json(sim_root, tmp_path, capsys):
    js, md = tmp_path / "bench.json", tmp_path / "bench.md"
    # a method or sequence named twice runs once ("9" and "09" are one sequence)
    code = main(["benchmark", str(sim_root), "--sequences", "9,09", "--methods", "gicp,icp_pt2pl,GICP",
                 "--json", str(js), "--markdown", str(md), "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "Avg" in printed and "ms/frame" in printed and "icp_pt2pl" in printed
    rep = json.loads(js.read_text())
    assert rep["sequences"] == ["09"] and rep["methods"] == ["gicp", "icp_pt2pl"]
    for m in rep["methods"]:
        seq, summ = rep["per_sequence"][m]["09"], rep["summary"][m]
        assert summ["t_rel"] == pytest.approx(seq["t_rel"])  # one sequence: pooled = its own
        assert summ["hz"] == pytest.approx(1000.0 / summ["ms_per_frame"])
        assert seq["frames"] == 78 and summ["frames"] == 78
    assert rep["summary"]["gicp"]["t_rel"] < rep["summary"]["icp_pt2pl"]["t_rel"] < 2.0
    table = md.read_text().splitlines()
    assert table[0].startswith("| Method | 09 t_rel | 09 r_rel | Avg t_rel | Avg r_rel | ATE m | ms/frame | Hz |")
    assert table[2].split("|")[2].strip() == f"{rep['per_sequence']['gicp']['09']['t_rel']:.2f}"
    import eliot_lo.odometry.learned as learned

    real = learned.shipped_weights
    learned.shipped_weights = lambda: None  # an install without default weights
    try:
        assert main(["benchmark", str(sim_root), "--sequences", "09", "--methods", "eliot"]) == 2
    finally:
        learned.shipped_weights = real
    assert "needs --weights" in capsys.readouterr().err


def test_attention_cli_png(sim_root, tmp_path, weights, capsys):
    out = tmp_path / "att.png"
    assert main(["attention", str(sim_root), "-w", str(weights), "-s", "09", "-k", "3", "-o", str(out), "--device", "cpu"]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert "128 queries x 128 keys" in capsys.readouterr().out
    assert main(["attention", str(sim_root), "-w", str(weights), "-s", "09", "-k", "77", "-o", str(out)]) == 2
    assert "--frame must be in 0..76" in capsys.readouterr().err


def test_odometry_cli_deskew_uses_the_pcd_time_field(tmp_path, capsys):
    from _helpers_odometry import pose_error
    from test_deskew import _distorted_drive

    from eliot_lo.odometry.deskew import azimuth_times

    poses, scans = _distorted_drive(6, step=1.5, yaw=0.06)
    folder = tmp_path / "pcd"
    folder.mkdir()
    for k, s in enumerate(scans):  # scans 0.1 s apart (index rule, 10 Hz); the time field in seconds
        write_pcd(folder / f"{k:03d}.pcd", s, compressed=True, times=0.1 * azimuth_times(s))
    errors = {}
    for flag in ("--no-deskew", "--deskew"):
        out = tmp_path / flag.strip("-")
        args = ["odometry", str(folder), "--method", "gicp", flag, "--out", str(out), "--no-progress", "--no-plots"]
        assert main(args) == 0
        cfg = yaml.safe_load((out / "config.yaml").read_text())
        assert cfg["method"]["deskew"] is (flag == "--deskew")
        est = np.load(out / "poses.npy")
        errors[flag] = max(pose_error(inverse(poses[k - 1]) @ poses[k], inverse(est[k - 1]) @ est[k])[0]
                           for k in range(1, 6))
    assert errors["--deskew"] < 0.6 * errors["--no-deskew"]
    # the flag overrides the method's setting; the setting alone turns deskew on
    cfg_file = tmp_path / "m.yaml"
    cfg_file.write_text("deskew: true\n")
    out = tmp_path / "from_config"
    assert main(["odometry", str(folder), "--method", "gicp", "-c", str(cfg_file), "--out", str(out), "--no-progress",
                 "--no-plots"]) == 0
    np.testing.assert_allclose(np.load(out / "poses.npy"), np.load(tmp_path / "deskew" / "poses.npy"), atol=1e-9)
    out = tmp_path / "overridden"
    assert main(["odometry", str(folder), "--method", "gicp", "-c", str(cfg_file), "--no-deskew", "--out", str(out),
                 "--no-progress", "--no-plots"]) == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["method"]["deskew"] is False
