"""``eliot evaluate`` end to end on files the test writes; bad input gives exit code 2."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from eliot_lo.cli import main
from eliot_lo.core import geometry as g
from eliot_lo.core import metrics as m
from eliot_lo.io.kitti import read_poses, write_poses
from _helpers_cli import kitti_root, one_line_error, run  # noqa: F401 (fixture)


@pytest.fixture(scope="module")
def dataset(kitti_gt_root, tmp_path_factory):
    """GT folder with real 04 and 07; EST folder with 04 scaled by 1 % and 07 yaw-biased."""
    root = tmp_path_factory.mktemp("eval")
    gt = {s: read_poses(kitti_gt_root / "poses" / f"{s}.txt") for s in ("04", "07")}
    est = {"04": gt["04"].copy(), "07": g.make_se3(g.rot_y(np.arange(1101) * 1e-3)) @ gt["07"]}
    est["04"][:, :3, 3] *= 1.01
    for s in gt:
        write_poses(root / "gt" / f"{s}.txt", gt[s])
        write_poses(root / "est" / f"{s}.txt", est[s])
    write_poses(root / "est" / "11.txt", gt["04"])  # no ground truth: skipped like the devkit
    return root, gt, est


def run_cli(capsys, *args) -> tuple[int, str, str]:
    rc = main(["evaluate", *map(str, args)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_evaluate_folders_json_and_plots(dataset, capsys):
    root, gt, est = dataset
    rc, out, err = run_cli(
        capsys, root / "gt", root / "est", "--json", root / "r.json", "--plots", root / "plots", "--align", "sim3"
    )
    assert rc == 0, err
    assert "04" in out and "07" in out and "skipped: 11" in out
    data = json.loads((root / "r.json").read_text())
    assert set(data["sequences"]) == {"04", "07"}
    for s in ("04", "07"):
        ref = m.kitti_sequence_errors(gt[s], est[s])
        got = data["sequences"][s]
        assert got["segments"] == ref.num_segments
        np.testing.assert_allclose(got["t_rel"], ref.t_rel, rtol=1e-9)
        np.testing.assert_allclose(got["r_rel"], ref.r_rel, rtol=1e-9)
        np.testing.assert_allclose(got["ate_rmse"], m.ate_rmse(gt[s], est[s], align="sim3"), rtol=1e-9, atol=1e-9)
    assert data["sequences"]["04"]["segments"] == 43 and data["sequences"]["07"]["segments"] == 317
    np.testing.assert_allclose(data["sequences"]["04"]["t_rel"], 1.0049, atol=1e-4)
    assert data["sequences"]["04"]["ate_rmse"] < 1e-6  # a pure scale error vanishes under Sim(3)
    # 07: world-frame yaw drift of 1e-3 rad/frame -> r_err = (last - first) * 1e-3 / len exactly
    ref07 = m.kitti_sequence_errors(gt["07"], gt["07"])
    expected_r = np.mean((ref07.last_frame - ref07.first_frame) * 1e-3 / ref07.length) * 18000 / np.pi
    np.testing.assert_allclose(data["sequences"]["07"]["r_rel"], expected_r, rtol=2e-5)
    pooled = data["pooled"]
    assert pooled["segments"] == 360
    w = (43 * data["sequences"]["04"]["t_rel"] + 317 * data["sequences"]["07"]["t_rel"]) / 360
    np.testing.assert_allclose(pooled["t_rel"], w, rtol=1e-5)
    for name in ("04_path.png", "07_path.png", "04_errors.png", "07_errors.png", "avg_errors.png"):
        png = (root / "plots" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_evaluate_single_files_and_selection(dataset, capsys, tmp_path):
    root, gt, est = dataset
    rc, out, err = run_cli(capsys, root / "gt" / "04.txt", root / "est" / "04.txt", "--json", tmp_path / "a.json")
    assert rc == 0, err
    assert json.loads((tmp_path / "a.json").read_text())["sequences"]["04"]["segments"] == 43
    rc, _, err = run_cli(capsys, root / "gt", root / "est", "--sequences", "7", "--json", tmp_path / "b.json")
    assert rc == 0, err
    assert list(json.loads((tmp_path / "b.json").read_text())["sequences"]) == ["07"]
    rc, _, err = run_cli(capsys, root / "gt", root / "est", "--sequences", "05")
    assert rc == 2 and "no ground truth for sequence 05" in err


def test_short_sequence_reports_no_segments(tmp_path, capsys):
    n = 40
    P = g.make_se3(t=np.column_stack([np.zeros(n), np.zeros(n), np.arange(n, dtype=float)]))
    write_poses(tmp_path / "gt.txt", P)
    write_poses(tmp_path / "est.txt", P)
    rc, out, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt", "-s", "3", "--json", tmp_path / "r.json")
    assert rc == 0, err
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["sequences"]["03"] == data["sequences"]["03"] | {"t_rel": None, "r_rel": None, "segments": 0}
    assert data["pooled"] == {"t_rel": None, "r_rel": None, "segments": 0}


GOOD = "1 0 0 0 0 1 0 0 0 0 1 0\n"


@pytest.mark.parametrize(
    ("bad_line", "reason"),
    [
        ("1 0 0 0 0 1 0 0 0 0 1", "expected 12 columns, found 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 x", "not a number: 'x'"),
        ("1 0 0 0 0 1 0 NaN 0 0 1 0", "non-finite value: 'NaN'"),
    ],
)
def test_bad_poses_file_exit_2_one_line(tmp_path, capsys, bad_line, reason):
    write_poses(tmp_path / "gt.txt", np.broadcast_to(np.eye(4), (3, 4, 4)))
    (tmp_path / "est.txt").write_text(GOOD + bad_line + "\n" + GOOD)
    rc, _, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt", "--json", tmp_path / "r.json")
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"est.txt:2: {reason}" in err
    assert not (tmp_path / "r.json").exists()  # nothing half-written


def test_shorter_estimate_file_needs_its_frames_longer_is_an_error(tmp_path, capsys):
    gt = g.make_se3(t=np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)]))
    write_poses(tmp_path / "gt.txt", gt)
    write_poses(tmp_path / "est.txt", gt[1:] @ g.inverse(gt[1]))  # frames 1-4, from the identity
    rc, out, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt", "--json", tmp_path / "r.json")
    assert rc == 2 and err.count("\n") == 1, err
    assert f"{tmp_path / 'est.txt'}: 4 poses for 5 ground-truth poses" in err and "--frames A:B" in err
    assert not (tmp_path / "r.json").exists()
    rc, out, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt", "--frames", "1:5", "--align", "se3", "--json", tmp_path / "r.json")
    assert rc == 0, err
    assert "the estimate has 4 of the 5 ground-truth poses: scored frames 1-4" in out
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["inputs"]["gt"]["frames"] == [1, 5] and data["sequences"]["gt"]["poses"] == 4
    assert data["sequences"]["gt"]["ate_rmse"] < 1e-9
    # without alignment too: the estimate starts at the identity at frame 1, and so does the
    # ground truth it is scored against (1 m off everywhere if it were taken as it is)
    rc, out, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt", "--frames", "1:5", "--json", tmp_path / "u.json")
    assert rc == 0, err
    assert json.loads((tmp_path / "u.json").read_text())["sequences"]["gt"]["ate_rmse"] < 1e-9
    rc, _, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt", "--frames", "0:3")
    assert rc == 2 and "--frames 0:3 are 3 frames, the estimate has 4 poses" in err, err
    results = tmp_path / "res"  # a results folder's poses file says where it starts
    results.mkdir()
    shutil.copy(tmp_path / "est.txt", results / "poses_kitti.txt")
    (results / "config.yaml").write_text("method: {method: gicp}\npipeline: {}\ndataset:\n  sequence: '00'\n  first_frame: 1\n")
    rc, out, err = run_cli(capsys, tmp_path / "gt.txt", results / "poses_kitti.txt", "--align", "se3", "--json", tmp_path / "r.json")
    assert rc == 0, err
    assert json.loads((tmp_path / "r.json").read_text())["inputs"]["gt"]["frames"] == [1, 5]
    rc, _, err = run_cli(capsys, tmp_path / "est.txt", tmp_path / "gt.txt")  # 5 poses for 4
    assert rc == 2 and err.count("\n") == 1
    assert f"{tmp_path / 'gt.txt'}: 5 poses from frame 0, but ground truth" in err and "longer" in err


def test_eliot_script_bad_input_subprocess(tmp_path):
    write_poses(tmp_path / "gt.txt", np.broadcast_to(np.eye(4), (3, 4, 4)))
    (tmp_path / "est.txt").write_text(GOOD + "1 2 3\n")
    script = shutil.which("eliot")
    cmd = [script] if script else [sys.executable, "-m", "eliot_lo"]
    proc = subprocess.run(
        [*cmd, "evaluate", str(tmp_path / "gt.txt"), str(tmp_path / "est.txt")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("eliot: error: ") and "est.txt:2: expected 12 columns, found 3" in proc.stderr


def test_plots_lidar_plane_several_methods_and_empty_errors(tmp_path, kitti_gt_root):
    from eliot_lo.io.kitti import camera_to_lidar, read_calib
    from eliot_lo.plots import plot_error_curves, plot_trajectory

    Tr = read_calib(kitti_gt_root / "calib" / "00-02.txt").Tr
    P = camera_to_lidar(read_poses(kitti_gt_root / "poses" / "04.txt"), Tr)
    drift = g.make_se3(g.rot_z(np.arange(len(P)) * 1e-3)) @ P
    fig = plot_trajectory(P, {"a": P, "b": drift}, tmp_path / "top.png", plane="xy")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    assert len(ax.lines) == 4  # gt, two estimates, start marker
    # the LiDAR-frame drive of 04 is long in x-y: the plotted gt spans > 300 m
    x, y = ax.lines[0].get_data()
    assert np.hypot(np.ptp(x), np.ptp(y)) > 300
    errs = {"a": m.kitti_sequence_errors(P, P), "b": m.kitti_sequence_errors(P, drift)}
    fig = plot_error_curves(errs, tmp_path / "err.png")
    assert len(fig.axes) == 4 and len(fig.axes[1].lines) == 2
    short = m.kitti_sequence_errors(P[:20], P[:20])
    plot_error_curves(short, tmp_path / "empty.png")  # no segments: empty axes, no crash
    for name in ("top.png", "err.png", "empty.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="plane"):
        plot_trajectory(P, P, plane="zz")


def test_singular_estimate_pose_is_reported(tmp_path, capsys):
    write_poses(tmp_path / "gt.txt", np.broadcast_to(np.eye(4), (3, 4, 4)))
    (tmp_path / "est.txt").write_text(GOOD + "0 0 0 1 0 0 0 2 0 0 0 3\n" + GOOD)
    rc, _, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt")
    assert rc == 2 and err.count("\n") == 1
    assert "est.txt:2: pose is singular (not a rigid transform)" in err
    # blank lines are skipped by the reader: the line number is the file's, not index + 1
    (tmp_path / "gt.txt").write_text("\n" + GOOD + "\n" + GOOD + "0 0 0 1 0 0 0 2 0 0 0 3\n")
    write_poses(tmp_path / "est.txt", np.broadcast_to(np.eye(4), (3, 4, 4)))
    rc, _, err = run_cli(capsys, tmp_path / "gt.txt", tmp_path / "est.txt")
    assert rc == 2 and "gt.txt:5: pose is singular" in err


def _two_sequences(tmp_path):
    gt = g.make_se3(t=np.column_stack([np.arange(30.0), np.zeros(30), np.zeros(30)]))
    for sid in ("00", "01"):
        write_poses(tmp_path / "gt" / f"{sid}.txt", gt)
        write_poses(tmp_path / "est" / f"{sid}.txt", gt)
    return tmp_path / "gt", tmp_path / "est"


def test_evaluate_outputs_appear_together_or_not_at_all(tmp_path, capsys):
    gt, est = _two_sequences(tmp_path)
    plots = tmp_path / "plots"
    (plots / "01_errors.png").mkdir(parents=True)  # a blocked figure path
    rc, _, err = run_cli(capsys, gt, est, "--json", tmp_path / "r.json", "--plots", plots)
    assert rc == 2 and err.count("\n") == 1 and "01_errors.png" in err, err
    assert not (tmp_path / "r.json").exists()
    assert sorted(p.name for p in plots.iterdir()) == ["01_errors.png"]
    rc, _, err = run_cli(capsys, gt, est, "--json", tmp_path / "r.json", "--plots", tmp_path / "new" / "plots")
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "new" / "plots").iterdir()) == [
        "00_errors.png", "00_path.png", "01_errors.png", "01_path.png", "avg_errors.png"]
    assert [p.name for p in tmp_path.rglob(".*")] == []


def test_ctrl_c_while_plotting_commits_nothing(tmp_path, capsys, monkeypatch):
    """matplotlib reports an interrupt in a callback as 'Exception ignored' and goes on."""
    import os
    import signal

    import eliot_lo.plots as plots_module

    real = plots_module.plot_error_curves
    calls = []

    def plot_error_curves(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            try:
                os.kill(os.getpid(), signal.SIGINT)
            except KeyboardInterrupt:  # swallowed
                pass
        return real(*args, **kwargs)

    monkeypatch.setattr(plots_module, "plot_error_curves", plot_error_curves)
    gt, est = _two_sequences(tmp_path)
    # the CLI notes SIGINT where Python's own handler is in place (a caller's is left alone):
    # that is this test's premise, whatever a test before in this worker process left there
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        rc, _, err = run_cli(capsys, gt, est, "--json", tmp_path / "r.json", "--plots", tmp_path / "plots")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert rc == 130, err
    assert not (tmp_path / "r.json").exists() and not (tmp_path / "plots").exists()
    assert [p.name for p in tmp_path.rglob(".*")] == []
def test_evaluate_reads_results_folders_of_shorter_runs(capsys, tmp_path, kitti_root):
    res = tmp_path / "res"
    rc, out, err = run(capsys, "odometry", kitti_root, "-s", "07", "-o", res, "--max-frames", "8", "--no-progress")
    assert rc == 0, err
    rc, out, err = run(capsys, "evaluate", kitti_root, res, "--align", "se3", "--json", tmp_path / "r.json")
    assert rc == 0, err
    assert "sequence 07: the estimate has 8 of the 12 ground-truth poses: scored frames 0-7 (the common prefix)" in out
    data = json.loads((tmp_path / "r.json").read_text())
    ours = json.loads((res / "metrics.json").read_text())["kitti"]["sequences"]["07"]
    assert data["sequences"]["07"]["ate_rmse"] == pytest.approx(ours["ate_rmse"], rel=1e-9)
    assert data["sequences"]["07"]["rpe"]["rot_rmse"] == pytest.approx(ours["rpe"]["rot_rmse"], rel=1e-9)
    assert data["inputs"]["07"]["frames"] == [0, 8]
    # a --frames A:B run is scored on frames A..B-1 of the ground truth
    rc, _, err = run(capsys, "odometry", kitti_root, "-s", "07", "-o", tmp_path / "mid", "--frames", "3:10", "--no-progress")
    assert rc == 0, err
    rc, out, err = run(capsys, "evaluate", kitti_root / "poses" / "07.txt", tmp_path / "mid", "--align", "se3",
                       "--json", tmp_path / "m.json")
    assert rc == 0, err
    assert "scored frames 3-9 (where the run started)" in out
    mid = json.loads((tmp_path / "mid" / "metrics.json").read_text())["kitti"]["sequences"]["07"]
    assert json.loads((tmp_path / "m.json").read_text())["sequences"]["07"]["ate_rmse"] == pytest.approx(mid["ate_rmse"], rel=1e-9)


def test_evaluate_reads_a_benchmark_method_folder(capsys, tmp_path, kitti_root):
    rc, _, err = run(capsys, "benchmark", kitti_root, "-s", "07", "-m", "gicp,icp_pt2pt", "-o", tmp_path / "b",
                     "--no-progress", "--json", tmp_path / "b.json", "--plots", tmp_path / "bp")
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "bp").iterdir()) == ["07_errors.png", "07_path.png", "avg_errors.png"]
    rc, out, err = run(capsys, "evaluate", kitti_root, tmp_path / "b" / "gicp", "--json", tmp_path / "r.json")
    assert rc == 0, err
    assert list(json.loads((tmp_path / "r.json").read_text())["sequences"]) == ["07"]
    assert "ATE without alignment" in out
    # both method folders in one evaluation: the benchmark's own figures, method by method
    rc, out, err = run(capsys, "evaluate", kitti_root, tmp_path / "b" / "gicp", tmp_path / "b" / "icp_pt2pt",
                       "--align", "se3", "--json", tmp_path / "both.json")
    assert rc == 0, err
    both = json.loads((tmp_path / "both.json").read_text())["estimates"]
    table = json.loads((tmp_path / "b.json").read_text())["per_sequence"]
    assert list(both) == ["gicp", "icp_pt2pt"]
    for method in both:
        assert both[method]["sequences"]["07"]["ate_rmse"] == pytest.approx(table[method]["07"]["ate_rmse"], rel=1e-9)


@pytest.fixture(scope="module")
def formats(kitti_gt_root, tmp_path_factory):
    """A KITTI root with real 04 (ground truth, calib.txt) and one drifting estimate of it in
    every format: KITTI text (camera frame), TUM and .npy (LiDAR frame)."""
    from eliot_lo.io.kitti import camera_to_lidar, read_calib
    from eliot_lo.io.tum import write_tum

    root = tmp_path_factory.mktemp("formats")
    gt = read_poses(kitti_gt_root / "poses" / "04.txt")
    write_poses(root / "kitti" / "poses" / "04.txt", gt)
    calib = kitti_gt_root / "calib" / "00-02.txt"
    (root / "kitti" / "sequences" / "04").mkdir(parents=True)
    shutil.copy(calib, root / "kitti" / "sequences" / "04" / "calib.txt")
    est_cam = g.make_se3(g.rot_y(np.arange(len(gt)) * 2e-4)) @ gt
    est_cam[:, :3, 3] *= 1.02
    est_lidar = camera_to_lidar(est_cam, read_calib(calib).Tr)
    write_poses(root / "cam" / "04.txt", est_cam)
    write_tum(root / "lidar" / "04.txt", np.arange(len(gt)) * 0.1, est_lidar)
    np.save(root / "npy.npy", est_lidar)
    return root, gt, est_cam, calib


def test_tum_and_npy_in_the_lidar_frame_score_like_the_camera_frame_file(formats, capsys, tmp_path):
    root, gt, est_cam, calib = formats
    ref = m.kitti_sequence_errors(gt, est_cam)
    assert ref.t_rel > 1.0  # the estimate is off: a frame mix-up would not go unseen
    rc, out, err = run_cli(capsys, root / "kitti", root / "cam", root / "lidar" / "04.txt", root / "npy.npy",
                           "--frame", "lidar", "-s", "04", "--json", tmp_path / "r.json")
    assert rc == 0, err
    data = json.loads((tmp_path / "r.json").read_text())
    assert list(data["estimates"]) == ["cam", "04", "npy"]
    # --frame is for files that do not say it: the KITTI text file here is read as lidar too
    assert data["estimates"]["cam"]["inputs"]["04"]["frame"] == "lidar"
    for name in ("04", "npy"):
        got = data["estimates"][name]
        assert got["inputs"]["04"]["calib"] == str(root / "kitti" / "sequences" / "04" / "calib.txt")
        np.testing.assert_allclose(got["sequences"]["04"]["t_rel"], ref.t_rel, rtol=1e-6)
        # the devkit's rotation angle, acos((trace - 1) / 2), amplifies the text's rounding
        np.testing.assert_allclose(got["sequences"]["04"]["r_rel"], ref.r_rel, rtol=1e-3)
    assert "scored in the camera frame with the Tr of" in out
    # a file not named by a sequence id, against a GT root of one sequence: that sequence's
    shutil.copy(root / "lidar" / "04.txt", tmp_path / "gicp_tum.txt")
    rc, out, err = run_cli(capsys, root / "kitti", tmp_path / "gicp_tum.txt", "--frame", "lidar",
                           "--json", tmp_path / "one.json")
    assert rc == 0, err
    np.testing.assert_allclose(json.loads((tmp_path / "one.json").read_text())["sequences"]["04"]["t_rel"], ref.t_rel,
                               rtol=1e-6)
    # the same with --calib and a GT file outside any KITTI root
    rc, out, err = run_cli(capsys, root / "kitti" / "poses" / "04.txt", root / "lidar" / "04.txt", "--frame", "lidar",
                           "--calib", calib, "--json", tmp_path / "c.json")
    assert rc == 0, err
    np.testing.assert_allclose(json.loads((tmp_path / "c.json").read_text())["sequences"]["04"]["t_rel"], ref.t_rel,
                               rtol=1e-6)


def test_an_estimate_file_without_a_known_frame_is_one_line_and_writes_nothing(formats, capsys, tmp_path):
    root, *_ = formats
    for est, what in ((root / "lidar" / "04.txt", "a TUM trajectory"), (root / "npy.npy", "a .npy poses file")):
        rc, out, err = run_cli(capsys, root / "kitti", root / "cam", est, "-s", "04", "--json", tmp_path / "r.json",
                               "--plots", tmp_path / "p")
        one_line_error(rc, err, str(est), f"{what} does not say the frame of its poses: give --frame lidar")
        assert not (tmp_path / "r.json").exists() and not (tmp_path / "p").exists()
    (tmp_path / "bad.npy").write_bytes(b"not an array")
    rc, _, err = run_cli(capsys, root / "kitti", tmp_path / "bad.npy", "--frame", "lidar", "-s", "04")
    one_line_error(rc, err, "bad.npy: not a .npy array of poses")
    np.save(tmp_path / "flat.npy", np.zeros((5, 12)))
    rc, _, err = run_cli(capsys, root / "kitti", tmp_path / "flat.npy", "--frame", "lidar", "-s", "04")
    one_line_error(rc, err, "flat.npy: poses must have shape (N, 4, 4) or (N, 3, 4), got (5, 12)")


def test_lidar_frame_without_calibration_is_scored_as_given_and_said(formats, capsys, tmp_path):
    root, gt, *_ = formats
    write_poses(tmp_path / "04.txt", gt)
    rc, out, err = run_cli(capsys, tmp_path / "04.txt", tmp_path / "04.txt", "--frame", "lidar",
                           "--json", tmp_path / "r.json")
    assert rc == 0, err
    assert "the estimate is in the LiDAR frame (no calibration is given): scored against the ground truth as it is" in out
    assert json.loads((tmp_path / "r.json").read_text())["sequences"]["04"]["t_rel"] < 1e-9


def _results(folder, poses, method, sequence="07", first=0):
    folder.mkdir(parents=True)
    write_poses(folder / "poses_kitti.txt", poses)
    (folder / "config.yaml").write_text(
        f"method: {{method: {method}}}\npipeline: {{}}\nposes_kitti_frame: camera\n"
        f"dataset:\n  sequence: '{sequence}'\n  first_frame: {first}\n"
    )
    return folder


def test_several_results_folders_one_table_one_json_overlay_plots(dataset, capsys, tmp_path):
    root, gt, est = dataset
    g4 = gt["04"]
    a = _results(tmp_path / "a", est["04"], "gicp", sequence="04")
    b = _results(tmp_path / "b", g.inverse(g4[50]) @ g4[50:250], "kiss_icp", sequence="04", first=50)  # partial, exact
    rc, out, err = run_cli(capsys, root / "gt", a, b, "--json", tmp_path / "r.json", "--plots", tmp_path / "p")
    assert rc == 0, err
    rows = [line for line in out.splitlines() if " 04 " in line]
    assert len(rows) == 2 and "gicp" in rows[0] and "kiss_icp" in rows[1]
    assert "Note: kiss_icp: sequence 04: the estimate has 200 of the 271 ground-truth poses" in out
    data = json.loads((tmp_path / "r.json").read_text())
    assert list(data["estimates"]) == ["gicp", "kiss_icp"]
    alone = m.kitti_sequence_errors(g4, est["04"])
    np.testing.assert_allclose(data["estimates"]["gicp"]["sequences"]["04"]["t_rel"], alone.t_rel, rtol=1e-9)
    assert data["estimates"]["kiss_icp"]["sequences"]["04"]["t_rel"] < 1e-6
    assert data["estimates"]["kiss_icp"]["inputs"]["04"]["frames"] == [50, 250]
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["04_errors.png", "04_path.png", "avg_errors.png"]
    # the same method twice: each is named by its path
    c = _results(tmp_path / "c", est["04"], "gicp", sequence="04")
    rc, out, err = run_cli(capsys, root / "gt", a, c, "--json", tmp_path / "s.json")
    assert rc == 0, err
    assert list(json.loads((tmp_path / "s.json").read_text())["estimates"]) == [str(a), str(c)]
    rc, _, err = run_cli(capsys, root / "gt", a, a / "poses_kitti.txt")
    one_line_error(rc, err, f"is the estimate {a} given twice")
