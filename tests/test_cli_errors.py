"""Bad output paths, clashing inputs and unforeseen OS errors: every ``eliot`` command
answers with one line ``eliot: error: ...`` and exit code 2, before any work, with no
traceback and nothing half-written."""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np
import pytest

from eliot_lo.cli import main
from eliot_lo.errors import EliotError
from eliot_lo.io.kitti import write_poses
from eliot_lo.io.scans import write_pcd

from _helpers_cli import one_line_error
from _helpers_odometry import tiny_weights
from _helpers_street import street_drive


def run(capsys, *args) -> tuple[int, str]:
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    return rc, err


@pytest.fixture
def poses(tmp_path) -> Path:
    write_poses(tmp_path / "gt.txt", np.broadcast_to(np.eye(4), (3, 4, 4)))
    return tmp_path / "gt.txt"


@pytest.fixture
def a_file(tmp_path) -> Path:
    (tmp_path / "afile").write_text("keep me\n")
    return tmp_path / "afile"


@pytest.fixture(scope="module")
def scan_folder(tmp_path_factory) -> Path:
    """Four scans of a small street (a few thousand points each), no ground truth."""
    _, scans = street_drive(4)
    folder = tmp_path_factory.mktemp("scans")
    for k, s in enumerate(scans):
        write_pcd(folder / f"{k:04d}.pcd", s[::8])
    return folder


# ------------------------------------------------------------------ output paths, up front


def test_evaluate_bad_output_paths(capsys, tmp_path, poses, a_file):
    rc, err = run(capsys, "evaluate", poses, poses, "--plots", a_file)
    one_line_error(rc, err, f"{a_file}: --plots: exists and is not a folder")
    (tmp_path / "adir").mkdir()
    rc, err = run(capsys, "evaluate", poses, poses, "--json", tmp_path / "adir")
    one_line_error(rc, err, "adir: --json: is a folder")
    rc, err = run(capsys, "evaluate", poses, poses, "--json", a_file / "r.json")
    one_line_error(rc, err, f"--json: {a_file} is not a folder")
    assert a_file.read_text() == "keep me\n"


def test_odometry_bad_out_before_any_work(capsys, tmp_path, a_file):
    # the data does not even exist: the output path is checked first
    rc, err = run(capsys, "odometry", tmp_path / "nodata", "-s", "07", "-o", a_file)
    one_line_error(rc, err, f"{a_file}: --out: exists and is not a folder")
    rc, err = run(capsys, "odometry", tmp_path / "nodata", "-o", a_file / "sub" / "res")
    one_line_error(rc, err, f"--out: {a_file} is not a folder")


def test_simulate_attention_benchmark_bad_outputs(capsys, tmp_path, a_file):
    rc, err = run(capsys, "simulate", "--out", a_file, "-t", "random", "--frames", "0:2")
    one_line_error(rc, err, f"{a_file}: --out: exists and is not a folder")
    (tmp_path / "adir").mkdir()
    rc, err = run(capsys, "attention", tmp_path / "nodata", "-w", tmp_path / "w.safetensors", "-o", tmp_path / "adir")
    one_line_error(rc, err, "adir: --out: is a folder")
    bench = ["benchmark", tmp_path / "nodata", "-s", "07", "-m", "gicp"]
    rc, err = run(capsys, *bench, "--json", tmp_path / "adir")
    one_line_error(rc, err, "adir: --json: is a folder")
    rc, err = run(capsys, *bench, "--markdown", a_file / "t.md")
    one_line_error(rc, err, "--markdown:")
    rc, err = run(capsys, *bench, "--out", a_file)
    one_line_error(rc, err, f"{a_file}: --out: exists and is not a folder")


def test_benchmark_refuses_nonempty_results_before_running(capsys, tmp_path):
    stale = tmp_path / "res" / "gicp" / "07" / "old.txt"
    stale.parent.mkdir(parents=True)
    stale.write_text("old\n")
    # a missing data root would be the next error: the results folder is checked first
    rc, err = run(capsys, "benchmark", tmp_path / "nodata", "-s", "7", "-m", "gicp", "-o", tmp_path / "res")
    one_line_error(rc, err, f"{tmp_path / 'res'}: --out: folder is not empty", "--overwrite")
    assert stale.read_text() == "old\n"


def test_benchmark_refuses_any_nonempty_out_without_overwrite(capsys, tmp_path):
    notes = tmp_path / "res" / "notes.txt"  # not a results folder of the run, still replaced by none
    notes.parent.mkdir()
    notes.write_text("mine\n")
    rc, err = run(capsys, "benchmark", tmp_path / "nodata", "-s", "7", "-m", "gicp", "-o", tmp_path / "res")
    one_line_error(rc, err, f"{notes.parent}: --out: folder is not empty", "--overwrite")


# ------------------------------------------------------------------ unforeseen OS errors


def test_oserror_is_one_line_exit_2(capsys, monkeypatch, poses):
    import eliot_lo.io.kitti as kitti
    import eliot_lo.io.poses  # noqa: F401 (imported first: its own reference stays the real reader)

    def broken(path, *args, **kwargs):
        raise OSError(errno.EIO, "Input/output error", str(path))

    monkeypatch.setattr(kitti, "read_poses", broken)
    rc, err = run(capsys, "evaluate", poses, poses)
    one_line_error(rc, err, f"eliot: error: {poses}: Input/output error")


# ------------------------------------------------------------------ odometry results folder


def test_odometry_out_refuses_nonempty_and_overwrite_replaces(capsys, tmp_path, scan_folder):
    out = tmp_path / "res"
    out.mkdir()
    (out / "stale.txt").write_text("from an earlier run\n")
    args = ["odometry", scan_folder, "-m", "gicp", "-o", out, "--no-progress"]
    rc, err = run(capsys, *args)
    one_line_error(rc, err, f"{out}: --out: folder is not empty; pass --overwrite")
    assert (out / "stale.txt").exists()
    rc, err = run(capsys, *args, "--overwrite")
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == [
        "config.yaml", "frames.csv", "metrics.json", "poses.npy", "poses_kitti.txt", "poses_tum.txt"
    ]
    assert np.load(out / "poses.npy").shape == (4, 4, 4)
    assert [p.name for p in tmp_path.iterdir()] == ["res"]  # no temporary folder left behind
    # an empty existing folder is fine without --overwrite
    (tmp_path / "empty").mkdir()
    rc, err = run(capsys, "odometry", scan_folder, "-m", "gicp", "-o", tmp_path / "empty", "--no-progress")
    assert rc == 0, err
    assert (tmp_path / "empty" / "poses.npy").is_file()


def test_pipeline_failed_write_leaves_old_results_untouched(tmp_path, scan_folder, monkeypatch):
    import eliot_lo.io.tum as tum
    from eliot_lo.io.scans import ScanFolder
    from eliot_lo.odometry import make_estimator
    from eliot_lo.odometry.pipeline import OdometryPipeline

    out = tmp_path / "res"
    out.mkdir()
    (out / "old.txt").write_text("old\n")
    with pytest.raises(EliotError, match="not empty"):
        OdometryPipeline(ScanFolder(scan_folder), make_estimator("gicp"), out, progress=False)

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", "poses_tum.txt")

    monkeypatch.setattr(tum, "write_tum", full_disk)
    pipe = OdometryPipeline(ScanFolder(scan_folder), make_estimator("gicp"), out, progress=False, overwrite=True)
    with pytest.raises(OSError, match="No space"):
        pipe.run()
    assert [p.name for p in out.iterdir()] == ["old.txt"]  # the old results stay whole
    assert [p.name for p in tmp_path.iterdir()] == ["res"]  # and no temporary folder is left


# ------------------------------------------------------------------ inputs


def test_evaluate_duplicate_sequence_files(capsys, tmp_path):
    for name in ("07.txt", "7.txt"):
        write_poses(tmp_path / "est" / name, np.broadcast_to(np.eye(4), (3, 4, 4)))
        write_poses(tmp_path / "gt" / name, np.broadcast_to(np.eye(4), (3, 4, 4)))
    rc, err = run(capsys, "evaluate", tmp_path / "gt" / "07.txt", tmp_path / "est")
    one_line_error(rc, err, "07.txt and 7.txt are both sequence 07", str(tmp_path / "est"))
    rc, err = run(capsys, "evaluate", tmp_path / "gt", tmp_path / "est")
    one_line_error(rc, err, "07.txt and 7.txt are both sequence 07")


def test_attention_empty_scan_names_the_file(capsys, tmp_path):
    _, scans = street_drive(3)
    folder = tmp_path / "scans"
    for k, s in enumerate(scans):
        if k == 1:
            s = np.full((100, 4), np.nan, np.float32)
        folder.mkdir(exist_ok=True)
        s[::16].astype(np.float32).tofile(folder / f"{k:06d}.bin")  # KITTI .bin: float32 x y z i
    weights = tiny_weights(tmp_path / "w.safetensors")
    rc, err = run(capsys, "attention", folder, "-w", weights, "-k", "0", "-o", tmp_path / "a.png", "--device", "cpu")
    one_line_error(rc, err, f"{folder / '000001.bin'}: scan 1: empty scan")
    assert not (tmp_path / "a.png").exists()


def test_parse_list_deduplicates_in_order():
    from eliot_lo.odometry.benchmark import parse_list

    assert parse_list("gicp, kiss_icp,gicp,,icp_pt2pt") == ["gicp", "kiss_icp", "icp_pt2pt"]
    assert parse_list(["08", "07", "08"]) == ["08", "07"]


@pytest.mark.parametrize("rich_output", [False, True])
def test_a_closed_standard_output_is_one_line_exit_2(tmp_path, poses, rich_output):
    import os
    import subprocess
    import sys

    args = ["evaluate", str(poses), str(poses)] if rich_output else ["--version"]
    read, write = os.pipe()
    os.close(read)  # `eliot ... | head -c 0`
    try:
        proc = subprocess.run([sys.executable, "-m", "eliot_lo", *args], stdout=write, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(write)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == "eliot: error: <standard output>: closed before the command finished (broken pipe)\n"


def test_export_never_replaces_existing_weights_without_overwrite(capsys, tmp_path):
    ckpt = tmp_path / "last.ckpt"
    ckpt.write_bytes(b"not read: the output is checked first")
    for existing in ("model.safetensors", "model.json"):
        (tmp_path / existing).write_text("mine")
        rc, err = run(capsys, "export", ckpt, "--out", tmp_path / "model.safetensors")
        one_line_error(rc, err, f"{tmp_path / existing}: --out: exists; pass --overwrite")
        assert (tmp_path / existing).read_text() == "mine"
        (tmp_path / existing).unlink()
    rc, err = run(capsys, "export", ckpt, "--out", tmp_path / "model.safetensors", "--overwrite")
    one_line_error(rc, err, "cannot read checkpoint")  # --overwrite: on to reading it


def test_results_folder_filled_during_the_run_is_kept_and_the_run_refused(tmp_path, scan_folder):
    from eliot_lo.io.scans import ScanFolder
    from eliot_lo.odometry import make_estimator
    from eliot_lo.odometry.pipeline import OdometryPipeline

    out = tmp_path / "res"
    pipe = OdometryPipeline(ScanFolder(scan_folder), make_estimator("gicp"), out, progress=False)
    out.mkdir()
    (out / "other.txt").write_text("another run\n")  # after the check, before the final rename
    with pytest.raises(EliotError, match="written meanwhile"):
        pipe.run()
    assert [p.name for p in out.iterdir()] == ["other.txt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".res")]  # no temporary left
