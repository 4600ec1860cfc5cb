"""``--rerun FILE.rrd`` / ``--visualize`` (``eliot_lo.odometry.recording``): the recording is
read back with rerun's own reader and checked against the results folder; rerun missing,
no display, a failed run."""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from eliot_lo.core.geometry import inverse, rotation_angle
from eliot_lo.io.kitti import KittiSequence
from eliot_lo.mapping import voxel_downsample
from eliot_lo.odometry.recording import RECORDING_VOXEL_SIZE

from _helpers_cli import kitti_root, one_line_error, run  # noqa: F401 (fixture)


def read_rrd(path: Path) -> dict[str, dict[str, list]]:
    """``{entity: {column: values}}`` of the recording at ``path``, read by rerun's own
    reader (``rerun.chunk.RrdReader``, rerun-sdk >= 0.46: the extra's pin)."""
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).stream().to_chunks():
        for column, values in chunk.to_record_batch().to_pydict().items():
            out[chunk.entity_path][column.split(":")[-1]].extend(values)
    return out


@pytest.fixture
def rerun_sdk():
    return pytest.importorskip("rerun")


def test_odometry_recording(rerun_sdk, kitti_root, tmp_path, capsys):
    out, rrd = tmp_path / "res", tmp_path / "rec.rrd"
    rc, printed, err = run(capsys, "odometry", kitti_root, "-s", "07", "-m", "gicp", "--frames", "2:10",
                           "--rerun", rrd, "--out", out, "--no-progress", "--no-plots")
    assert rc == 0, err
    assert f"recording: {rrd}" in printed and not list(tmp_path.glob(".rec.rrd*"))
    rec = read_rrd(rrd)
    seq = KittiSequence(kitti_root, "07")
    poses = np.load(out / "poses.npy")
    gt = inverse(seq.gt_poses[2]) @ seq.gt_poses[2:10]
    scan = rec["/world/07/gicp/scan"]
    assert scan["frame"] == list(range(2, 10))
    np.testing.assert_allclose([t.total_seconds() for t in scan["time"]], seq.timestamps[2:10] - seq.timestamps[2],
                               atol=1e-6)
    # each scan in the world frame of the estimate, downsampled
    first = np.asarray(scan["positions"][3], dtype=np.float32)
    expected = voxel_downsample(seq[5], RECORDING_VOXEL_SIZE, T_world_lidar=poses[3])[:, :3]
    np.testing.assert_allclose(np.sort(first, axis=0), np.sort(expected, axis=0), atol=1e-4)
    ((strip,),) = rec["/world/07/ground_truth"]["strips"]  # one row (static), one strip
    np.testing.assert_allclose(np.asarray(strip), gt[:, :3, 3], atol=1e-5)
    strips = rec["/world/07/gicp/trajectory"]["strips"]  # one a frame: the positions so far
    assert [len(row[0]) for row in strips] == list(range(1, 9))
    np.testing.assert_allclose(np.asarray(strips[-1][0]), poses[:, :3, 3], atol=1e-5)
    # per-frame errors against the ground truth from the run's first frame
    E = inverse(gt) @ poses
    errors = rec["/errors/07/gicp/translation_m"]
    assert errors["frame"] == list(range(2, 10))
    np.testing.assert_allclose(np.ravel(errors["scalars"]), np.linalg.norm(E[:, :3, 3], axis=1), atol=1e-9)
    np.testing.assert_allclose(np.ravel(rec["/errors/07/gicp/rotation_deg"]["scalars"]),
                               np.degrees(rotation_angle(E)), atol=1e-9)
    step = inverse(inverse(gt[:-1]) @ gt[1:]) @ inverse(poses[:-1]) @ poses[1:]
    assert rec["/errors/07/gicp/step_translation_m"]["frame"] == list(range(3, 10))
    np.testing.assert_allclose(np.ravel(rec["/errors/07/gicp/step_translation_m"]["scalars"]),
                               np.linalg.norm(step[:, :3, 3], axis=1), atol=1e-9)
    assert np.ravel(errors["scalars"]).max() > 0


def test_benchmark_records_every_method(rerun_sdk, kitti_root, tmp_path, capsys):
    rrd = tmp_path / "bench.rrd"
    rc, _, err = run(capsys, "benchmark", kitti_root, "-s", "07", "-m", "gicp,icp_pt2pl", "--max-frames", "4",
                     "--rerun", rrd, "--no-progress")
    assert rc == 0, err
    rec = read_rrd(rrd)
    for m in ("gicp", "icp_pt2pl"):
        assert rec[f"/world/07/{m}/scan"]["frame"] == [0, 1, 2, 3]
        assert len(rec[f"/errors/07/{m}/rotation_deg"]["scalars"]) == 4


def test_failed_run_leaves_no_recording(rerun_sdk, kitti_root, tmp_path, capsys):
    rrd = tmp_path / "rec.rrd"
    rc, _, err = run(capsys, "odometry", kitti_root, "-s", "07", "--frames", "3:4", "--rerun", rrd,
                     "--out", tmp_path / "res", "--no-progress")
    one_line_error(rc, err, "odometry needs at least 2 scans")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["odometry", "benchmark", "demo"])
def test_rerun_not_installed_is_one_line_before_any_work(command, kitti_root, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun raises ImportError
    out = tmp_path / "out"
    args = {"odometry": ["odometry", kitti_root, "-s", "07", "--out", out],
            "benchmark": ["benchmark", kitti_root, "-s", "07", "--out", out],
            "demo": ["demo", "--out", out, "--no-learned"]}[command]
    rc, _, err = run(capsys, *args, "--rerun", tmp_path / "rec.rrd")
    one_line_error(rc, err, "--rerun needs rerun-sdk", 'pip install "eliot-lo[rerun]"')
    assert not out.exists() and list(tmp_path.iterdir()) == []
    rc, _, err = run(capsys, *args, "--visualize")
    one_line_error(rc, err, "--visualize needs rerun-sdk")


def test_visualize_without_a_display(rerun_sdk, kitti_root, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    base = ["odometry", kitti_root, "-s", "07", "-m", "gicp", "--max-frames", "3", "--no-progress", "--no-plots"]
    rc, _, err = run(capsys, *base, "--visualize", "--out", tmp_path / "a")
    one_line_error(rc, err, "--visualize: no display here", "--rerun FILE.rrd")
    assert not (tmp_path / "a").exists()
    rrd = tmp_path / "rec.rrd"
    rc, _, err = run(capsys, *base, "--visualize", "--rerun", rrd, "--out", tmp_path / "b")
    assert rc == 0, err
    assert "eliot: warning: --visualize: no display here; writing the recording" in err
    assert rrd.stat().st_size > 0 and read_rrd(rrd)["/world/07/gicp/scan"]["frame"] == [0, 1, 2]


def test_recording_is_not_an_input(rerun_sdk, kitti_root, tmp_path, capsys):
    gt = kitti_root / "poses" / "07.txt"
    rc, _, err = run(capsys, "odometry", kitti_root, "-s", "07", "--rerun", gt, "--out", tmp_path / "res")
    one_line_error(rc, err, "--rerun: is a file of the input folder")
    assert gt.stat().st_size > 0
