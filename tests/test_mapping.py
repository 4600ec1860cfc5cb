"""The run's map (``eliot_lo.mapping``): voxel centroids, placement, the point cap,
``--save-map`` end to end (map.ply read back by the package's reader and by trimesh)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from eliot_lo.core.geometry import make_se3, rot_z
from eliot_lo.errors import EliotError
from eliot_lo.io.kitti import KittiSequence
from eliot_lo.io.scans import read_scan
from eliot_lo import mapping
from eliot_lo.mapping import MapSettings, VoxelMap, build_map, voxel_downsample, write_map

from _helpers_cli import kitti_root, one_line_error, run  # noqa: F401 (fixture)
from _helpers_street import street_drive


def _rows(points: np.ndarray) -> np.ndarray:
    """``points`` in a canonical row order (to compare maps built in other orders)."""
    p = np.round(np.asarray(points, dtype=np.float64), 4)
    return p[np.lexsort(p.T[::-1])]


def test_one_centroid_per_cube_with_mean_intensity():
    pts = np.array([[0.01, 0.01, 0.01, 10.0], [0.09, 0.05, 0.03, 30.0], [0.15, 0.0, 0.0, 5.0],
                    [np.nan, 0.0, 0.0, 1.0]], dtype=np.float32)
    out = _rows(voxel_downsample(pts, 0.1))
    np.testing.assert_allclose(out, [[0.05, 0.03, 0.02, 20.0], [0.15, 0.0, 0.0, 5.0]], atol=1e-6)


def test_scans_are_placed_by_their_poses():
    T = make_se3(rot_z(np.pi / 2), [10.0, -2.0, 1.0])
    vmap = VoxelMap(MapSettings(voxel_size=0.01))
    vmap.add(np.array([[1.0, 0.0, 0.0, 0.5], [0.0, 2.0, 0.0, 0.25]]), T)
    np.testing.assert_allclose(_rows(vmap.points()), [[8.0, -2.0, 1.0, 0.25], [10.0, -1.0, 1.0, 0.5]], atol=1e-5)


def test_the_same_map_however_the_scans_are_merged(monkeypatch):
    poses, scans = street_drive(6)
    whole = build_map(scans, poses, MapSettings(voxel_size=0.5))
    monkeypatch.setattr(mapping, "MERGE_POINTS", 1000)  # a merge after every scan
    vmap = VoxelMap(MapSettings(voxel_size=0.5))
    for T, s in zip(poses, scans):
        vmap.add(s, T)
    np.testing.assert_allclose(_rows(vmap.points()), _rows(whole), atol=2e-3)
    # a static street seen from six true poses: the scans land on each other
    one = voxel_downsample(scans[0], 0.5, T_world_lidar=poses[0])
    assert len(whole) < 1.5 * len(one)


def test_point_cap_grows_the_voxel_size_with_a_warning():
    poses, scans = street_drive(4)
    fine = build_map(scans, poses, MapSettings(voxel_size=0.1))
    cap = len(fine) // 5
    with pytest.warns(UserWarning, match=r"more than \d+ points at voxel size 0.1 m; voxel size grown to"):
        vmap = VoxelMap(MapSettings(voxel_size=0.1, max_points=cap))
        for T, s in zip(poses, scans):
            vmap.add(s, T)
        capped = vmap.points()
    assert 0 < len(capped) <= cap and vmap.voxel_size > 0.2
    # the same street, coarser: the extent is kept
    np.testing.assert_allclose(capped[:, :3].min(0), fine[:, :3].min(0), atol=vmap.voxel_size)
    np.testing.assert_allclose(capped[:, :3].max(0), fine[:, :3].max(0), atol=vmap.voxel_size)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vmap.points()  # warned once


def test_build_map_checks_poses_against_the_scans():
    poses, scans = street_drive(3)
    with pytest.raises(EliotError, match="3 poses from frame 1, but the dataset has 3 frames"):
        build_map(scans, poses, first_frame=1)
    with pytest.raises(EliotError, match="one flag per pose"):
        build_map(scans, poses, use=[True])
    with pytest.raises(ValueError):
        MapSettings(voxel_size=0)


def test_write_map_reads_back(tmp_path):
    _, scans = street_drive(1)
    pts = voxel_downsample(scans[0], 0.3)
    back = read_scan(write_map(tmp_path / "map.ply", pts))
    np.testing.assert_array_equal(back, pts)


def test_save_map_cli(kitti_root, tmp_path, capsys):
    out = tmp_path / "res"
    rc, printed, err = run(capsys, "odometry", kitti_root, "--sequence", "07", "--method", "gicp", "--save-map",
                           "--map-voxel", "0.25", "--out", out, "--no-progress", "--no-plots")
    assert rc == 0, err
    pts = read_scan(out / "map.ply")
    seq = KittiSequence(kitti_root, "07")
    # the map of the estimated poses, as the Python API builds it
    expected = build_map(seq, np.load(out / "poses.npy"), MapSettings(voxel_size=0.25))
    np.testing.assert_allclose(_rows(pts), _rows(expected), atol=2e-3)
    assert len(pts) > 2000
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["map"]["points"] == len(pts) and metrics["map"]["voxel_size"] == 0.25
    assert f"map: {len(pts)} points at voxel size 0.25 m" in printed
    trimesh = pytest.importorskip("trimesh")  # another reader of the same file
    np.testing.assert_array_equal(np.asarray(trimesh.load(out / "map.ply").vertices, dtype=np.float32), pts[:, :3])


def test_without_save_map_no_map(kitti_root, tmp_path, capsys):
    out = tmp_path / "res"
    rc, _, err = run(capsys, "odometry", kitti_root, "-s", "07", "-m", "gicp", "--max-frames", "3", "--out", out,
                     "--no-progress", "--no-plots")
    assert rc == 0, err
    assert not (out / "map.ply").exists() and "map" not in json.loads((out / "metrics.json").read_text())


def test_help_names_the_defaults(capsys):
    rc, printed, _ = run(capsys, "odometry", "--help")
    assert rc == 0
    text = " ".join(printed.replace("│", " ").split())
    assert f"(default {mapping.DEFAULT_VOXEL_SIZE:g})" in text and f"(default {mapping.DEFAULT_MAX_POINTS})" in text


def test_map_settings_without_save_map_are_refused(kitti_root, tmp_path, capsys):
    rc, _, err = run(capsys, "odometry", kitti_root, "-s", "07", "--map-voxel", "0.5", "--out", tmp_path / "res")
    one_line_error(rc, err, "--map-voxel and --map-max-points are settings of --save-map")
    assert not (tmp_path / "res").exists()


def test_save_map_cap_is_one_warning_line(kitti_root, tmp_path, capsys):
    out = tmp_path / "res"
    rc, printed, err = run(capsys, "odometry", kitti_root, "-s", "07", "-m", "gicp", "--max-frames", "4", "--save-map",
                           "--map-max-points", "500", "--out", out, "--no-progress", "--no-plots")
    assert rc == 0, err
    (line,) = [x for x in err.splitlines() if "map:" in x]
    assert line.startswith("eliot: warning: map: more than 500 points at voxel size 0.2 m; voxel size grown to")
    pts = read_scan(out / "map.ply")
    assert 0 < len(pts) <= 500
    assert json.loads((out / "metrics.json").read_text())["map"]["voxel_size"] > 0.2
