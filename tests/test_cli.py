"""The ``eliot`` command line as a whole: signals (SIGTERM like SIGINT, exit 143, no
temporary folder left), hopeless input (exit 2), absurd scans (rejected, one message, no
backend flood), output paths checked up front, CPU threads and flags over config files,
the frames of the output poses, and the labels of what is printed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from eliot_lo.cli import main
from eliot_lo.io.kitti import read_poses, write_velodyne_bin

from _helpers_cli import good_scans, kitti_root, one_line_error, run  # noqa: F401 (fixture)


def final_error(rc: int, err: str, *needles: str) -> None:
    """Exit 2 with ``eliot: error: ...`` as the last line, after one warning line per skipped frame."""
    lines = err.splitlines()
    assert rc == 2 and lines and "Traceback" not in err, err
    assert lines[-1].startswith("eliot: error: ") and all(line.startswith("warning: frame ") for line in lines[:-1]), err
    for needle in needles:
        assert needle in lines[-1], err


def hidden_leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*") if ".tmp-" in p.name or ".old-" in p.name or p.name.endswith(".tmp")]


# ------------------------------------------------------------------ SIGTERM


def _run_killed(tmp_path: Path, patch: str, args: list[str]) -> subprocess.CompletedProcess:
    """``eliot ARGS`` in a fresh interpreter whose ``patch`` sends SIGTERM to itself."""
    script = textwrap.dedent(
        """
        import os, signal, sys
        def kill_me():
            os.kill(os.getpid(), signal.SIGTERM)
        {patch}
        from eliot_lo.cli import main
        sys.argv = ["eliot", *{args!r}]
        main()
        """
    ).format(patch=textwrap.dedent(patch).strip(), args=[str(a) for a in args])
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)


_WRITE_PHASE = """
import eliot_lo.odometry.results as rs
_orig = rs._write_into
def _write_into(out, result, **kw):
    _orig(out, result, **kw)  # the temporary folder is full of result files
    kill_me()
rs._write_into = _write_into
"""


@pytest.mark.parametrize("command", ["odometry", "benchmark", "simulate", "train"])
def test_sigterm_removes_temporary_folder_and_exits_143(tmp_path, kitti_root, command):
    out = tmp_path / "out"
    if command == "odometry":
        patch, args = _WRITE_PHASE, ["odometry", kitti_root, "-s", "07", "-m", "gicp", "-o", out, "--no-progress"]
    elif command == "benchmark":
        patch, args = _WRITE_PHASE, ["benchmark", kitti_root, "-s", "07", "-m", "gicp", "-o", out, "--no-progress"]
    elif command == "simulate":
        patch = """
        import eliot_lo.io.kitti as kitti
        _orig = kitti.write_velodyne_bin
        def write_velodyne_bin(path, points):
            _orig(path, points)
            if path.name == "000001.bin":  # calib, times, poses and two scans written
                kill_me()
        kitti.write_velodyne_bin = write_velodyne_bin
        """
        args = ["simulate", "-o", out, "-t", "random", "--frames", "0:3", "--azimuth-bins", "64", "--no-progress"]
    else:  # training: Lightning turns an interrupt into sys.exit(1); the exit code must still say SIGTERM
        patch = """
        import eliot_lo.train.trainer as t
        def train(cfg, data, out_dir, resume=False):
            out_dir.mkdir(parents=True, exist_ok=True)
            try:
                kill_me()
                while True:
                    pass
            except KeyboardInterrupt:
                sys.exit(1)
        t.train = train
        """
        args = ["train", "--data", kitti_root, "-c", "tiny", "-o", out]
    proc = _run_killed(tmp_path, patch, args)
    assert proc.returncode == 143, proc.stderr
    assert proc.stderr.splitlines()[-1] == "eliot: terminated (SIGTERM)", proc.stderr
    assert "Traceback" not in proc.stderr
    assert hidden_leftovers(tmp_path) == []
    if command != "train":
        assert not out.exists() or not any(out.rglob("*.txt")), sorted(out.rglob("*"))


def test_sigterm_handler_is_restored_after_a_command(capsys):
    import signal

    before = signal.getsignal(signal.SIGTERM)
    assert main(["--version"]) == 0
    assert signal.getsignal(signal.SIGTERM) is before
    assert capsys.readouterr().out.strip() == "eliot-lo 0.1.0"


# ------------------------------------------------------------------ hopeless input


def test_every_frame_unreadable_is_exit_2(capsys, tmp_path):
    folder = tmp_path / "scans"
    folder.mkdir()
    for k in range(6):
        (folder / f"{k:06d}.bin").write_bytes(b"\x00" * 10)
    rc, _, err = run(capsys, "odometry", folder, "-o", tmp_path / "res", "--no-progress")
    final_error(rc, err, f"{folder}: 4 of 6 frames could not be used (more than 50%", "000000.bin")
    assert not (tmp_path / "res").exists() and hidden_leftovers(tmp_path) == []


def test_most_frames_unreadable_is_exit_2_and_the_share_is_a_setting(capsys, tmp_path):
    folder = tmp_path / "scans"
    paths = good_scans(folder, 30, step=16)
    for p in paths[2:]:  # 28 of 30 unreadable
        p.write_bytes(b"\x00" * 10)
    rc, _, err = run(capsys, "odometry", folder, "-o", tmp_path / "res", "--no-progress")
    final_error(rc, err, f"{folder}: 16 of 30 frames could not be used")
    assert not (tmp_path / "res").exists()
    # 3 of 6 unreadable is exactly 50 %: allowed by default, refused with --max-skipped 0.4
    small = tmp_path / "small"
    paths = good_scans(small, 6)
    for p in paths[1:4]:
        p.write_bytes(b"\x00" * 10)
    rc, _, err = run(capsys, "odometry", small, "-o", tmp_path / "ok", "--no-progress")
    assert rc == 0, err
    rc, _, err = run(capsys, "odometry", small, "-o", tmp_path / "no", "--no-progress", "--max-skipped", "0.4")
    final_error(rc, err, "3 of 6 frames could not be used (more than 40%")


def test_one_scan_is_an_error(capsys, tmp_path):
    folder = tmp_path / "one"
    good_scans(folder, 1)
    rc, _, err = run(capsys, "odometry", folder, "-o", tmp_path / "res", "--no-progress")
    one_line_error(rc, err, f"{folder}: 1 scan: odometry needs at least 2 scans")
    assert not (tmp_path / "res").exists()


def test_no_pair_registered_is_an_error(capsys, tmp_path):
    folder = tmp_path / "scans"
    good_scans(folder, 4)
    (tmp_path / "gicp.yaml").write_text("min_inliers: 100000000\n")  # every alignment gives up
    rc, _, err = run(capsys, "odometry", folder, "-c", tmp_path / "gicp.yaml", "-o", tmp_path / "res", "--no-progress")
    one_line_error(rc, err, f"{folder}: no pair of frames could be registered (0 of 4 frames skipped, 3 registrations failed)")
    assert not (tmp_path / "res").exists()


# ------------------------------------------------------------------ absurd scans


def test_random_bytes_scan_is_rejected_without_backend_flood(capfd, tmp_path):
    folder = tmp_path / "scans"
    paths = good_scans(folder, 3)
    rng = np.random.default_rng(0)
    paths[1].write_bytes(rng.integers(0, 256, 16 * 5000, dtype=np.uint8).tobytes())  # a multiple of 16
    rc = main(["odometry", str(folder), "-o", str(tmp_path / "res"), "--no-progress"])
    captured = capfd.readouterr()  # file-descriptor level: small_gicp's C++ warnings too
    assert rc == 0, captured.err
    assert len(captured.err.splitlines()) <= 2, captured.err[:2000]
    assert "voxel coord is out of range" not in captured.err
    rows = (tmp_path / "res" / "frames.csv").read_text().splitlines()
    assert rows[2].startswith("1,") and ",skipped," in rows[2]
    assert f"{paths[1]}: frame 1: " in rows[2] and "points lie beyond 10000 m" in rows[2]


def test_scan_of_zeros_is_refused_before_the_backend(capfd, tmp_path):
    folder = tmp_path / "scans"
    paths = good_scans(folder, 3)
    write_velodyne_bin(paths[1], np.zeros((1000, 4), np.float32))
    rc = main(["odometry", str(folder), "-o", str(tmp_path / "res"), "--no-progress"])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    assert "too small" not in captured.err  # small_gicp's own complaint
    rows = (tmp_path / "res" / "frames.csv").read_text().splitlines()
    assert ",skipped," in rows[2] and "1 points after 0.25 m voxel downsampling, at least 100 needed" in rows[2]


def test_as_scan_rejects_non_physical_coordinates():
    from eliot_lo.errors import EliotError
    from eliot_lo.odometry.base import MAX_COORDINATE, as_scan

    pts = np.zeros((20, 4), np.float32)
    pts[:, 0] = np.linspace(1, 50, 20)
    assert len(as_scan(pts)) == 20
    pts[3, 1] = 3e38
    with pytest.raises(EliotError, match=f"1 of 20 points lie beyond {MAX_COORDINATE:g} m"):
        as_scan(pts)
    pts[3, 1] = np.nan  # a no-return point is dropped, not an error
    assert len(as_scan(pts)) == 19
    pts[3, 1] = 0.0
    pts[:, 3] = 65535.0  # 16-bit intensities beyond the coordinate bound are no coordinates
    assert len(as_scan(pts)) == 20
    pts[5, 2] = -2e4
    with pytest.raises(EliotError, match="1 of 20 points"):
        as_scan(pts)


# ------------------------------------------------------------------ output paths up front


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_unwritable_outputs_fail_before_any_work_naming_the_users_path(capsys, tmp_path, kitti_root):
    # the data does not exist: the output path must be the first thing checked
    rc, _, err = run(capsys, "odometry", tmp_path / "nodata", "-o", "/proc/x", "--no-progress")
    one_line_error(rc, err, "eliot: error: /proc/x: --out: cannot write in /proc")
    gt = kitti_root / "poses" / "07.txt"
    rc, _, err = run(capsys, "evaluate", gt, gt, "--json", "/proc/x.json")
    one_line_error(rc, err, "eliot: error: /proc/x.json: --json: cannot write in /proc")
    assert ".tmp" not in err


def test_late_write_failure_names_the_destination(monkeypatch, tmp_path):
    import errno

    import eliot_lo.io.atomic as atomic

    def full(*args, dir=None, prefix="", **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(Path(dir) / f"{prefix}abc.tmp"))

    monkeypatch.setattr(atomic.tempfile, "mkstemp", full)
    with pytest.raises(OSError) as info:
        atomic.atomic_write_text(tmp_path / "r.json", "{}")
    assert info.value.filename == str(tmp_path / "r.json") and info.value.errno == errno.ENOSPC


# ------------------------------------------------------------------ threads


def test_threads_default_one_and_option(capsys, tmp_path):
    folder = tmp_path / "scans"
    good_scans(folder, 3)

    def method_cfg(out):
        return yaml.safe_load((out / "config.yaml").read_text())

    rc, _, err = run(capsys, "odometry", folder, "-m", "gicp", "-o", tmp_path / "a", "--no-progress")
    assert rc == 0, err
    cfg = method_cfg(tmp_path / "a")
    assert cfg["method"]["num_threads"] == 1 and cfg["command"]["threads"] == 1
    rc, _, err = run(capsys, "odometry", folder, "-m", "kiss_icp", "-o", tmp_path / "b", "--no-progress", "--threads", "2")
    assert rc == 0, err
    assert method_cfg(tmp_path / "b")["method"]["max_num_threads"] == 2
    # a method config's thread count beats the default; --threads beats both
    (tmp_path / "two.yaml").write_text("num_threads: 2\n")
    rc, _, _ = run(capsys, "odometry", folder, "-c", tmp_path / "two.yaml", "-o", tmp_path / "c", "--no-progress")
    assert rc == 0 and method_cfg(tmp_path / "c")["method"]["num_threads"] == 2
    rc, _, _ = run(capsys, "odometry", folder, "-c", tmp_path / "two.yaml", "-o", tmp_path / "d", "--no-progress",
                   "--threads", "1")
    assert rc == 0 and method_cfg(tmp_path / "d")["method"]["num_threads"] == 1


def test_torch_threads_during_an_eliot_run_and_restored_after(capsys, tmp_path, monkeypatch):
    import torch

    import eliot_lo.odometry.pipeline as pl
    from _helpers_odometry import tiny_weights

    folder = tmp_path / "scans"
    good_scans(folder, 3)
    weights = tiny_weights(tmp_path / "w.safetensors")
    seen = []
    orig = pl.OdometryPipeline.run

    def spy(self):
        seen.append(torch.get_num_threads())
        return orig(self)

    monkeypatch.setattr(pl.OdometryPipeline, "run", spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rc, _, err = run(capsys, "odometry", folder, "-m", "eliot", "-w", weights, "--device", "cpu",
                         "-o", tmp_path / "res", "--no-progress")
        assert rc == 0, err
        assert seen == [1]  # not torch's default (all cores), which stalls on a busy machine
        assert torch.get_num_threads() == 2  # the caller's setting is back
        rc, _, err = run(capsys, "odometry", folder, "-m", "eliot", "-w", weights, "--device", "cpu",
                         "-o", tmp_path / "res2", "--no-progress", "--threads", "2")
        assert rc == 0 and seen == [1, 2]
    finally:
        torch.set_num_threads(before)


# ------------------------------------------------------------------ one method table: names, flags, settings


@pytest.fixture(scope="module")
def tiny_eliot(tmp_path_factory) -> Path:
    from _helpers_odometry import tiny_weights

    return tiny_weights(tmp_path_factory.mktemp("w") / "tiny.safetensors")


def test_odometry_batch_size_of_a_config_file_is_kept_unless_the_flag_is_given(capsys, tmp_path, tiny_eliot):
    """--batch-size overrides the -c file's batch_size only when it is given."""
    folder = tmp_path / "scans"
    good_scans(folder, 3)
    (tmp_path / "eliot.yaml").write_text("batch_size: 2\nseed: 5\n")
    base = ["odometry", folder, "-m", "ELIOT", "-w", tiny_eliot, "--device", "cpu", "-c", tmp_path / "eliot.yaml",
            "--no-progress", "--no-plots"]
    for extra, want in (([], 2), (["--batch-size", "3"], 3)):
        out = tmp_path / f"res{want}"
        rc, _, err = run(capsys, *base, "-o", out, *extra)
        assert rc == 0, err
        cfg = yaml.safe_load((out / "config.yaml").read_text())
        assert cfg["method"]["batch_size"] == want and cfg["pipeline"]["batch_size"] == want
        assert cfg["method"]["seed"] == 5 and cfg["method"]["device"] == "cpu"


def test_benchmark_method_names_in_any_spelling_keep_flags_and_settings(capsys, tmp_path, kitti_root, tiny_eliot):
    """Bug: names were compared as typed, so settings of ``ELIOT:`` / ``GICP:`` in a -c file
    never reached the methods (and --device could miss ``--methods ELIOT``)."""
    (tmp_path / "bench.yaml").write_text("ELIOT:\n  seed: 3\nGICP:\n  max_iterations: 7\n")
    js = tmp_path / "b.json"
    rc, _, err = run(capsys, "benchmark", kitti_root, "-s", "07", "-m", "ELIOT,gicp", "-w", tiny_eliot,
                     "--device", "cpu", "-c", tmp_path / "bench.yaml", "--max-frames", "3", "--json", js, "--no-progress")
    assert rc == 0, err
    configs = json.loads(js.read_text())["settings"]["method_configs"]
    assert configs["eliot"]["device"] == "cpu" and configs["eliot"]["seed"] == 3
    assert configs["gicp"]["max_iterations"] == 7
    (tmp_path / "twice.yaml").write_text("gicp: {}\nGICP: {}\n")
    rc, _, err = run(capsys, "benchmark", kitti_root, "-s", "07", "-m", "gicp", "-c", tmp_path / "twice.yaml")
    assert rc == 2 and "given twice" in err and len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------ frames of the output poses


def test_same_poses_files_however_the_sequence_is_addressed(capsys, tmp_path, kitti_root):
    seq = kitti_root / "sequences" / "07"
    outs = {}
    for name, args in {"root": [kitti_root, "-s", "07"], "seq": [seq], "velodyne": [seq / "velodyne"]}.items():
        outs[name] = tmp_path / name
        rc, _, err = run(capsys, "odometry", *args, "-o", outs[name], "--no-progress", "--max-frames", "5")
        assert rc == 0, err
    ref = read_poses(outs["root"] / "poses_kitti.txt")
    for name, out in outs.items():
        np.testing.assert_allclose(read_poses(out / "poses_kitti.txt"), ref, atol=1e-12)
        cfg = yaml.safe_load((out / "config.yaml").read_text())
        assert cfg["poses_kitti_frame"] == "camera", name
        assert cfg["output_frames"]["poses_kitti.txt"].startswith("camera")
        assert cfg["output_frames"]["poses_tum.txt"].startswith("lidar") and cfg["output_frames"]["poses.npy"].startswith("lidar")


# ------------------------------------------------------------------ small lies in the interface


def test_ate_is_labelled_with_its_alignment(capsys, tmp_path, kitti_root):
    rc, out, err = run(capsys, "odometry", kitti_root, "-s", "07", "-o", tmp_path / "r", "--no-progress")
    assert rc == 0, err
    assert "ATE after SE(3) alignment" in out
    gt = kitti_root / "poses" / "07.txt"
    rc, out, _ = run(capsys, "evaluate", gt, gt)
    assert rc == 0 and "ATE without alignment" in out
    rc, out, _ = run(capsys, "evaluate", gt, gt, "--align", "se3")
    assert rc == 0 and "ATE after se3 Umeyama alignment" in out


