"""CLI smoke matrix (as evo's): ``eliot odometry`` over every input format the CLI opens x
plain / config-file / learned settings. Each run must exit 0, write one pose per scan and
record the settings it ran with (a config file's included), and the classic runs must track
the known drive. The scans are one cheap structured world
seen along a known trajectory (``street_drive``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from eliot_lo.cli import main
from eliot_lo.io.kitti import read_poses
from eliot_lo.io.rosbag import write_pointcloud2_bag
from eliot_lo.io.scans import write_pcd, write_ply

from _helpers_odometry import tiny_weights
from _helpers_street import street_drive
from _helpers_train import _write_layout

N = 4
FORMATS = ["kitti_root", "sequence_folder", "velodyne_folder", "bin_folder", "pcd_folder", "ply_folder",
           "ros1_bag", "ros2_bag"]  # fmt: skip
SETTINGS = ["gicp", "gicp_config", "eliot"]


@pytest.fixture(scope="module")
def drive():
    poses, scans = street_drive(N)
    return poses, [s[::4].copy() for s in scans]  # a quarter of the points: fast, still registrable


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, drive) -> dict[str, tuple[Path, list[str]]]:
    """Each format -> (path, extra CLI arguments)."""
    poses, scans = drive
    root = tmp_path_factory.mktemp("inputs")
    _write_layout(root / "kitti", "00", poses, scans)
    seq = root / "kitti" / "sequences" / "00"
    out = {
        "kitti_root": (root / "kitti", ["--sequence", "00"]),
        "sequence_folder": (seq, []),
        "velodyne_folder": (seq / "velodyne", []),
    }
    for fmt, write in (("pcd_folder", write_pcd), ("ply_folder", write_ply)):
        d = root / fmt
        for k, s in enumerate(scans):
            write(d / f"scan_{k}.{fmt[:3]}", s)
        out[fmt] = (d, [])
    bins = root / "bins"  # a plain folder of .bin files (no KITTI layout around it)
    bins.mkdir()
    for k, s in enumerate(scans):
        s.astype(np.float32).tofile(bins / f"{k:03d}.bin")
    out["bin_folder"] = (bins, [])
    stamps = [5.0 + 0.1 * k for k in range(N)]
    write_pointcloud2_bag(root / "drive.bag", scans, stamps, version=1)
    write_pointcloud2_bag(root / "drive2", scans, stamps, version=2)
    out["ros1_bag"] = (root / "drive.bag", [])
    out["ros2_bag"] = (root / "drive2", [])
    return out


@pytest.fixture(scope="module")
def settings(tmp_path_factory) -> dict[str, list[str]]:
    d = tmp_path_factory.mktemp("settings")
    cfg = d / "gicp.yaml"
    cfg.write_text("max_correspondence_distance: 1.5\nnum_neighbors: 15\n")
    return {
        "gicp": ["--method", "gicp"],
        "gicp_config": ["--method", "gicp", "--config", str(cfg)],
        "eliot": ["--method", "eliot", "--weights", str(tiny_weights(d / "tiny.safetensors"))],
    }


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("fmt", FORMATS)
def test_odometry_cli_smoke(inputs, settings, drive, tmp_path, capsys, fmt, setting):
    path, extra = inputs[fmt]
    out = tmp_path / "out"
    rc = main(["odometry", str(path), *extra, *settings[setting], "--out", str(out), "--no-progress", "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 0, err
    poses = np.load(out / "poses.npy")
    assert poses.shape == (N, 4, 4) and np.isfinite(poses).all()
    assert len(read_poses(out / "poses_kitti.txt")) == N
    assert len(np.loadtxt(out / "poses_tum.txt")) == N
    assert (out / "frames.csv").is_file()
    method = yaml.safe_load((out / "config.yaml").read_text())["method"]  # what ran, with which settings
    assert method["method"] == setting.split("_")[0]
    if setting == "gicp_config":  # the -c file's settings reached the method
        assert (method["max_correspondence_distance"], method["num_neighbors"]) == (1.5, 15)
    elif setting == "gicp":
        assert (method["max_correspondence_distance"], method["num_neighbors"]) == (1.0, 20)
    if setting != "eliot":  # the classic runs track the known drive (the tiny ELiOT is untrained)
        truth = drive[0]
        np.testing.assert_allclose(poses[:, :3, 3], truth[:, :3, 3] - truth[0, :3, 3], atol=0.05)
