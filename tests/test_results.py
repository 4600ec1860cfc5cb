"""The results folder's ground truth of the run's own frames (``gt_kitti.txt``,
``gt_tum.txt``, ``eliot_lo.odometry.results``), held against evo's APE on a partial run."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml

from eliot_lo.core.geometry import inverse
from eliot_lo.core.metrics import ate_rmse
from eliot_lo.io.kitti import KittiSequence, read_poses
from eliot_lo.io.tum import read_tum

from _helpers_cli import good_scans, kitti_root, run  # noqa: F401 (fixture)


@pytest.fixture(scope="module")
def partial_run(kitti_root, tmp_path_factory):
    """gicp over frames 3:11 of the 12-frame sequence 07 (a calibration: the camera frame)."""
    from eliot_lo.cli import main

    out = tmp_path_factory.mktemp("partial") / "res"
    rc = main(["odometry", str(kitti_root), "-s", "07", "-m", "gicp", "--frames", "3:11", "--out", str(out),
               "--no-progress", "--no-plots"])
    assert rc == 0
    return out


def test_ground_truth_of_the_run_frames(kitti_root, partial_run):
    out, seq = partial_run, KittiSequence(kitti_root, "07")
    cam = seq.gt_poses_camera[3:11]
    gt_kitti = read_poses(out / "gt_kitti.txt")
    # the devkit's camera frame, like poses_kitti.txt, from the run's first frame
    np.testing.assert_allclose(gt_kitti, inverse(cam[0]) @ cam, atol=1e-7)  # to the rounding of the text files
    assert len(gt_kitti) == len(read_poses(out / "poses_kitti.txt")) == 8
    t_gt, gt_tum = read_tum(out / "gt_tum.txt")
    t_est, _ = read_tum(out / "poses_tum.txt")
    np.testing.assert_array_equal(t_gt, t_est)
    lidar = inverse(seq.gt_poses[3]) @ seq.gt_poses[3:11]  # poses_tum.txt's frame: the LiDAR's
    np.testing.assert_allclose(gt_tum, lidar, atol=1e-8)
    frames = yaml.safe_load((out / "config.yaml").read_text())["output_frames"]
    assert frames["gt_kitti.txt"].startswith("camera") and frames["gt_tum.txt"].startswith("lidar")


def test_no_ground_truth_no_files(tmp_path, capsys):
    good_scans(tmp_path / "scans", 4)
    rc, _, err = run(capsys, "odometry", tmp_path / "scans", "-m", "gicp", "--out", tmp_path / "res", "--no-progress")
    assert rc == 0, err
    assert not list((tmp_path / "res").glob("gt_*"))


def _evo_ape(gt, est, *, tum: bool, align: bool) -> float:
    """evo's APE (translation part, RMSE) of ``est`` against ``gt``, as ``evo_ape`` computes it."""
    evo_metrics = pytest.importorskip("evo.core.metrics")
    from evo.core import sync
    from evo.tools import file_interface

    if tum:
        ref, traj = sync.associate_trajectories(
            file_interface.read_tum_trajectory_file(str(gt)), file_interface.read_tum_trajectory_file(str(est)))
    else:
        ref, traj = (file_interface.read_kitti_poses_file(str(p)) for p in (gt, est))
    if align:
        traj.align(ref)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    return ape.get_statistic(evo_metrics.StatisticsType.rmse)


def test_evo_ape_equals_our_ate(kitti_root, partial_run, tmp_path, capsys):
    out = partial_run
    gt, est = out / "gt_kitti.txt", out / "poses_kitti.txt"
    # evo_ape kitti gt_kitti.txt poses_kitti.txt -a  ==  eliot evaluate GT RESULTS --align se3
    rc, _, err = run(capsys, "evaluate", kitti_root / "poses" / "07.txt", out, "--align", "se3",
                     "--json", tmp_path / "se3.json")
    assert rc == 0, err
    ours = json.loads((tmp_path / "se3.json").read_text())["sequences"]["07"]["ate_rmse"]
    assert ours > 1e-4
    assert _evo_ape(gt, est, tum=False, align=True) == pytest.approx(ours, rel=1e-9, abs=1e-12)
    assert json.loads((out / "metrics.json").read_text())["summary"]["ate_rmse"] == pytest.approx(ours, rel=1e-9)
    # the folder scored against its own ground truth file: the same figure
    rc, _, err = run(capsys, "evaluate", gt, out, "--align", "se3", "--json", tmp_path / "own.json")
    assert rc == 0, err
    own = json.loads((tmp_path / "own.json").read_text())["sequences"]
    assert [v["ate_rmse"] for v in own.values()] == [pytest.approx(ours, rel=1e-9)]
    # without alignment the two files are the same frames from the same start
    shutil.copy(gt, tmp_path / "gt.txt")
    shutil.copy(est, tmp_path / "est.txt")
    rc, _, err = run(capsys, "evaluate", tmp_path / "gt.txt", tmp_path / "est.txt", "--json", tmp_path / "none.json")
    assert rc == 0, err
    unaligned = json.loads((tmp_path / "none.json").read_text())["sequences"]
    (unaligned,) = unaligned.values()
    assert _evo_ape(gt, est, tum=False, align=False) == pytest.approx(unaligned["ate_rmse"], rel=1e-9, abs=1e-12)
    # evo_ape tum gt_tum.txt poses_tum.txt (-a): the LiDAR frame
    (_, G), (_, P) = read_tum(out / "gt_tum.txt"), read_tum(out / "poses_tum.txt")
    for align in (False, True):
        evo = _evo_ape(out / "gt_tum.txt", out / "poses_tum.txt", tum=True, align=align)
        assert evo == pytest.approx(ate_rmse(G, P, align="se3" if align else None), rel=1e-7, abs=1e-9)
