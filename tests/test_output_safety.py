"""Outputs never destroy inputs or earlier results: output paths that are inputs, two runs
to one folder, signals during the folder swap or swallowed by the interrupted code, stale
temporaries of a killed run.

Narrow windows are forced: ``os.rename`` / ``os.replace`` are patched to do what a second
process or a signal would do at exactly that moment.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from eliot_lo.io.atomic import make_temp_dir, replace_dir
from eliot_lo.io.kitti import write_poses, write_velodyne_bin

from _helpers_cli import one_line_error, run
from _helpers_street import street_drive
from _helpers_train import make_sequence


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob(".*"))


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scans(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("scans") / "scans"
    folder.mkdir()
    _, clouds = street_drive(4)
    for k, s in enumerate(clouds):
        write_velodyne_bin(folder / f"{k:06d}.bin", s[::8])
    return folder


@pytest.fixture(scope="module")
def kitti(tmp_path_factory) -> Path:
    return make_sequence(tmp_path_factory.mktemp("kitti"), "07", n_frames=4, points_per_scan=2000)


def odometry(capsys, data: Path, out: Path, *extra) -> tuple[int, str, str]:
    return run(capsys, "odometry", data, "-m", "icp_pt2pt", "-o", out, "--no-progress", "--no-plots", *extra)


# ------------------------------------------------------------------ outputs that are inputs


def test_overwrite_never_deletes_the_input_or_a_folder_holding_it(capsys, scans, kitti):
    before = snapshot(scans)
    rc, _, err = odometry(capsys, scans, scans, "--overwrite")
    one_line_error(rc, err, "--out: is the input")
    rc, _, err = odometry(capsys, scans / "000000.bin", scans, "--overwrite")  # a file of the folder
    assert rc == 2, err
    rc, _, err = odometry(capsys, kitti, kitti / "sequences", "--overwrite", "-s", "07")
    one_line_error(rc, err, "--out: holds the input")
    rc, _, err = odometry(capsys, kitti / "sequences" / "07", kitti, "--overwrite")
    one_line_error(rc, err, "--out: holds the input")
    assert snapshot(scans) == before
    assert len(list((kitti / "sequences" / "07" / "velodyne").glob("*.bin"))) == 4
    assert hidden(scans.parent) == [] and hidden(kitti) == []


def test_an_output_file_is_never_an_input_file(capsys, tmp_path, kitti):
    gt = kitti / "poses" / "07.txt"
    est = tmp_path / "est.txt"
    est.write_bytes(gt.read_bytes())
    link = tmp_path / "gt_link.txt"
    os.link(est, link)  # another name of the same file
    for target in (gt, est, link):
        before = target.read_bytes()
        rc, _, err = run(capsys, "evaluate", gt, est, "--json", target)
        one_line_error(rc, err, "--json: is the input")
        assert target.read_bytes() == before
    rc, _, err = run(capsys, "evaluate", kitti / "poses", est, "--json", gt)  # a file of an input folder
    one_line_error(rc, err, "--json: is a file of the input folder")
    ckpt = tmp_path / "last.ckpt"
    ckpt.write_bytes(b"checkpoint")
    rc, _, err = run(capsys, "export", ckpt, "--out", ckpt)
    one_line_error(rc, err, "--out: is the input")
    assert ckpt.read_bytes() == b"checkpoint"
    scan = kitti / "sequences" / "07" / "velodyne" / "000001.bin"
    before = scan.read_bytes()
    rc, _, err = run(capsys, "attention", kitti, "-s", "07", "-w", tmp_path / "w.safetensors", "--out", scan)
    one_line_error(rc, err, "--out: is a file of the input folder")
    assert scan.read_bytes() == before


def test_output_paths_through_dangling_links_or_loops_are_refused_up_front(capsys, tmp_path, scans):
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "missing" / "res")
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    rc, _, err = odometry(capsys, scans, dangling)
    one_line_error(rc, err, "--out: is a symlink to")
    rc, _, err = odometry(capsys, scans, loop)
    one_line_error(rc, err, "--out: is a symlink loop")


def patch_moves(monkeypatch, *, before=None, after=None) -> None:
    """``os.rename`` and ``os.replace`` call ``before(src, dst)`` / ``after(src, dst)`` around the move."""
    real = {name: getattr(os, name) for name in ("rename", "replace")}

    def patched(name):
        def move(src, dst, *a, **kw):
            if before is not None:
                before(Path(src), Path(dst))
            out = real[name](src, dst, *a, **kw)
            if after is not None:
                after(Path(src), Path(dst))
            return out
        return move

    for name in real:
        monkeypatch.setattr(os, name, patched(name))


# ------------------------------------------------------------------ two runs, one folder


def _other_run_finishes_first(monkeypatch, dest: Path) -> None:
    """The first rename onto ``dest`` finds it filled by another run (just checked empty)."""
    def before(src, dst):
        if dst == dest and not dest.exists():
            dest.mkdir(parents=True)
            (dest / "other_run.txt").write_text("the other run")

    patch_moves(monkeypatch, before=before)


def test_two_odometry_runs_to_one_folder_never_replace_each_other(capsys, monkeypatch, tmp_path, scans):
    out = tmp_path / "same"
    _other_run_finishes_first(monkeypatch, out)
    rc, stdout, err = odometry(capsys, scans, out)
    one_line_error(rc, err, "not empty")
    assert "results:" not in stdout
    assert sorted(p.name for p in out.iterdir()) == ["other_run.txt"]
    assert hidden(tmp_path) == []


def test_two_simulate_runs_to_one_sequence_never_replace_each_other(capsys, monkeypatch, tmp_path):
    root = tmp_path / "sim"
    _other_run_finishes_first(monkeypatch, root / "sequences" / "00")
    rc, stdout, err = run(capsys, "simulate", "-o", root, "-t", "random", "--frames", "0:2", "--azimuth-bins", "64", "--no-progress")
    one_line_error(rc, err, "not empty")
    assert "wrote" not in stdout
    assert sorted(p.name for p in (root / "sequences" / "00").iterdir()) == ["other_run.txt"]
    assert not (root / "poses" / "00.txt").exists()
    assert hidden(root) == []


# ------------------------------------------------------------------ signals during the swap


def _results(tmp_path: Path) -> Path:
    res = tmp_path / "res"
    res.mkdir()
    (res / "users_file.txt").write_text("keep me")
    return res


def test_a_failed_or_interrupted_swap_puts_the_old_folder_back(monkeypatch, tmp_path):
    res = _results(tmp_path)
    for error in (OSError(5, "I/O error"), KeyboardInterrupt()):
        new = make_temp_dir(tmp_path, ".res.tmp-")
        (new / "poses.txt").write_text("new")

        def before(src, dst, error=error, new=new):
            if src == new and dst == res and not res.exists():  # the rename-in, old moved aside
                raise error

        with monkeypatch.context() as m:
            patch_moves(m, before=before)
            with pytest.raises(type(error)):
                replace_dir(new, res)
        assert sorted(p.name for p in res.iterdir()) == ["users_file.txt"]
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".res.old-")] == []
        os.rename(new, tmp_path / f"done-{type(error).__name__}")


def test_a_signal_during_the_move_aside_commits_nothing(monkeypatch, tmp_path):
    from eliot_lo.io.atomic import record_signal, reset_signals

    res = _results(tmp_path)
    new = make_temp_dir(tmp_path, ".res.tmp-")
    (new / "poses.txt").write_text("new")

    def after(src, dst):
        if src == res:  # moved aside: the signal arrives now (the CLI's handler only notes it)
            assert record_signal(signal.SIGTERM) is False

    patch_moves(monkeypatch, after=after)
    try:
        with pytest.raises(KeyboardInterrupt):
            replace_dir(new, res)
    finally:
        reset_signals()
    assert sorted(p.name for p in res.iterdir()) == ["users_file.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [new.name, "res"]  # the caller removes its own


def test_sigterm_during_the_swap_of_an_odometry_run_keeps_the_old_results(capsys, monkeypatch, tmp_path, scans):
    res = _results(tmp_path)

    def after(src, dst):
        if src == res:  # the old folder has just been moved aside
            os.kill(os.getpid(), signal.SIGTERM)

    patch_moves(monkeypatch, after=after)
    rc, stdout, err = odometry(capsys, scans, res, "--overwrite")
    assert rc == 143, err
    assert err.splitlines()[-1] == "eliot: terminated (SIGTERM)"
    assert sorted(p.name for p in res.iterdir()) == ["users_file.txt"]
    assert hidden(tmp_path) == []


def test_a_swallowed_signal_commits_nothing(capsys, monkeypatch, tmp_path):
    """Code that catches ``BaseException`` (trimesh's imports) cannot let a run commit."""
    import eliot_lo.io.kitti as kitti

    real = kitti.write_velodyne_bin

    def write(path, points):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
        except BaseException:  # swallowed, as trimesh does
            pass
        return real(path, points)

    monkeypatch.setattr(kitti, "write_velodyne_bin", write)
    root = tmp_path / "sim"
    rc, stdout, err = run(capsys, "simulate", "-o", root, "-t", "random", "--frames", "0:2", "--azimuth-bins", "64", "--no-progress")
    assert rc == 143, err
    assert "wrote" not in stdout
    assert not root.exists() or not any(root.rglob("*.bin")), sorted(root.rglob("*"))
    assert not root.exists() or hidden(root) == []


def test_stale_temporaries_of_a_killed_run_are_removed_by_the_next(capsys, tmp_path, scans):
    out = tmp_path / "res"
    dead = 2**22 + 12345  # above pid_max's default: no such process
    stale = [tmp_path / f".res.tmp-{dead}-abc", tmp_path / f".res.old-{dead}-def"]
    live = tmp_path / f".res.tmp-{os.getppid()}-ghi"  # a run still going
    for d in (*stale, live):
        d.mkdir()
        (d / "poses.npy").write_bytes(b"x")
    rc, _, err = odometry(capsys, scans, out)
    assert rc == 0, err
    assert not any(d.exists() for d in stale)
    assert live.is_dir()
    assert np.load(out / "poses.npy").shape == (4, 4, 4)


def test_a_full_disk_names_the_file_and_leaves_no_folders_behind(capsys, monkeypatch, tmp_path):
    import errno

    import eliot_lo.io.atomic as atomic

    real = os.fdopen

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fdopen", lambda fd, mode: Full(real(fd, mode)))
    root = tmp_path / "sim"
    rc, _, err = run(capsys, "simulate", "-o", root, "-t", "random", "--frames", "0:2", "--azimuth-bins", "64", "--no-progress")
    one_line_error(rc, err, f"{root / 'sequences' / '00' / 'calib.txt'}: No space left on device")
    assert not root.exists(), sorted(root.rglob("*"))
