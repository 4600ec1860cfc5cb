"""Helpers of the CLI tests: run a command in-process, check a one-line error, small data."""

from __future__ import annotations

from pathlib import Path

import pytest

from eliot_lo.cli import main
from eliot_lo.io.kitti import write_velodyne_bin

from _helpers_street import street_drive
from _helpers_train import make_sequence


def run(capsys, *args) -> tuple[int, str, str]:
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def one_line_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2, err
    assert err.startswith("eliot: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory) -> Path:
    """A 12-frame KITTI-layout sequence 07 (synthetic street, non-trivial Tr, ground truth)."""
    return make_sequence(tmp_path_factory.mktemp("kitti"), "07", n_frames=12, points_per_scan=3000)


def good_scans(folder: Path, n: int, *, step: int = 8) -> list[Path]:
    _, scans = street_drive(n)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, s in enumerate(scans):
        write_velodyne_bin(folder / f"{k:06d}.bin", s[::step])
        paths.append(folder / f"{k:06d}.bin")
    return paths
