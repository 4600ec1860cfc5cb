"""``eliot odometry --config FILE``: a method's settings, or a results folder's config.yaml,
which replays that run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from eliot_lo.cli import main
from eliot_lo.io.kitti import write_velodyne_bin

from _helpers_odometry import tiny_weights
from _helpers_street import street_drive


@pytest.fixture(scope="module")
def scans(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("scans") / "scans"
    _, clouds = street_drive(3)
    for k, s in enumerate(clouds):
        write_velodyne_bin(folder / f"{k:06d}.bin", s[::8])
    return folder


def run(capsys, *args) -> tuple[int, str]:
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().err


def odometry(capsys, scans, out, *extra) -> tuple[int, str]:
    return run(capsys, "odometry", scans, "-o", out, "--no-progress", "--no-plots", *extra)


@pytest.mark.parametrize("method", ["kiss_icp", "icp_pt2pl", "eliot_gicp"])
def test_a_runs_config_yaml_replays_the_run(capsys, tmp_path, scans, method):
    extra = ["-w", tiny_weights(tmp_path / "w.safetensors")] if method == "eliot_gicp" else []
    rc, err = odometry(capsys, scans, tmp_path / "a", "-m", method, *extra)
    assert rc == 0, err
    rc, err = odometry(capsys, scans, tmp_path / "b", "--config", tmp_path / "a" / "config.yaml")
    assert rc == 0, err
    a, b = (yaml.safe_load((tmp_path / r / "config.yaml").read_text()) for r in "ab")
    assert b["method"] == a["method"]  # the same method with the same settings
    np.testing.assert_allclose(np.load(tmp_path / "b" / "poses.npy"), np.load(tmp_path / "a" / "poses.npy"), atol=1e-6)
    rc, err = odometry(capsys, scans, tmp_path / "c", "--config", tmp_path / "a" / "config.yaml", "-m", "gicp")
    assert rc == 2 and err.count("\n") == 1 and f"the config file is a run of method {method}, not gicp" in err, err


def test_a_settings_file_with_a_method_key_is_one_line_error(capsys, tmp_path, scans):
    """A method's settings file holds its settings; a ``method:`` key that is not a results
    folder's is refused in one line (no traceback)."""
    (tmp_path / "s.yaml").write_text("method: GICP\nmax_iterations: 7\n")
    rc, err = odometry(capsys, scans, tmp_path / "a", "--config", tmp_path / "s.yaml")
    assert rc == 2 and err.count("\n") == 1 and "method" in err and "Traceback" not in err, err
    (tmp_path / "t.yaml").write_text("max_iterations: 7\n")
    rc, err = odometry(capsys, scans, tmp_path / "b", "--config", tmp_path / "t.yaml")
    assert rc == 0, err
    assert yaml.safe_load((tmp_path / "b" / "config.yaml").read_text())["method"]["max_iterations"] == 7
