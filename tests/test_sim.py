"""The LiDAR simulator: scan statistics, geometry, ground truth, layout, determinism, errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from eliot_lo.core.geometry import inverse, make_se3, rot_y, transform_points
from eliot_lo.errors import EliotError
from eliot_lo.io.kitti import KittiSequence, read_calib, write_poses
from eliot_lo.sim import (
    SENSOR_PRESETS,
    SequenceSimulator,
    WorldConfig,
    load_sensor_config,
    load_trajectory,
    random_drive,
    simulate_sequence,
)
from eliot_lo.sim.trajectory import KITTI_GT_PACKAGE_DATA
from eliot_lo.sim.surfaces import BUILDING, CAR, MOVING_CAR, ROAD, TERRAIN, VEGETATION


def straight(n: int, step: float = 1.0) -> np.ndarray:
    """``n`` poses driving along +x at ``step`` metres a frame, level, from the identity."""
    return make_se3(t=np.stack([np.arange(n) * step, np.zeros(n), np.zeros(n)], 1))


def file_digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*")) if p.is_file()
    }


# --------------------------------------------------------------------------- realism


def test_points_per_scan_like_kitti_on_a_random_urban_drive():
    T, t = random_drive(60, seed=3)
    sim = SequenceSimulator(T, t, azimuth_bins=2048, seed=3)
    assert sim.sensor.num_rays == 64 * 2048
    counts = [len(sim.scan(k).points) for k in (0, 30, 59)]
    assert all(100_000 <= c <= 130_000 for c in counts), counts


def test_points_per_scan_like_kitti_on_kitti_07(kitti_gt_root):
    T, t = load_trajectory("07", frames=range(0, 120))
    sim = SequenceSimulator(T, t, azimuth_bins=2048, seed=0)
    counts = [len(sim.scan(k).points) for k in (0, 60, 119)]
    assert all(100_000 <= c <= 130_000 for c in counts), counts


def test_ground_rings_at_the_radii_the_beam_angles_predict():
    T = straight(3)
    sim = SequenceSimulator(T, sensor="hdl64", azimuth_bins=1024, seed=1)
    scan = sim.scan(1)
    h = sim.sensor_config.mount_height
    elev = sim.sensor_config.elevations()
    road = scan.label == ROAD
    r_h = np.linalg.norm(scan.points[road, :2], axis=1)
    checked = 0
    for ring in np.flatnonzero(elev < np.deg2rad(-1.5)):
        sel = scan.ring[road] == ring
        if sel.sum() < 20:
            continue
        predicted = h / np.tan(-elev[ring])
        measured = np.median(r_h[sel])
        assert measured == pytest.approx(predicted, rel=0.01, abs=0.03), (ring, predicted, measured)
        # and the ground is flat at -h in the sensor frame
        assert np.median(scan.points[road][sel, 2]) == pytest.approx(-h, abs=0.02)
        checked += 1
    assert checked >= 40  # most of the 64 rings see the road


def test_intensity_in_unit_range_and_depends_on_surface():
    T, t = random_drive(5, seed=0)
    scan = SequenceSimulator(T, t, azimuth_bins=512).scan(2)
    i = scan.points[:, 3]
    assert i.dtype == np.float32 and i.min() >= 0.0 and i.max() <= 1.0
    means = {c: i[scan.label == c].mean() for c in np.unique(scan.label) if (scan.label == c).sum() > 50}
    assert means[ROAD] < 0.25  # dark asphalt
    assert max(means.values()) > means[ROAD] + 0.05


def test_nothing_stands_in_the_driven_corridor():
    T, t = random_drive(400, seed=5)  # turns and stops
    world = SequenceSimulator(T, t, azimuth_bins=256, seed=5).world
    corridor = world.config.corridor_half_width
    az = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    dirs = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], 1)
    for k in range(0, 400, 25):
        scene = world.scene_at(T[k][:3, 3])
        ground = T[k][:3, 3] - 1.73 * T[k][:3, 2]
        for height in (0.4, 1.0, 2.0, 3.5):  # the car's body and above
            o = np.broadcast_to(ground + [0, 0, height] - scene.anchor, dirs.shape)
            t_hit, prim, _ = scene.caster.cast(o, dirs)
            hit = prim >= 0
            assert np.all(t_hit[hit] > corridor - 0.05), (k, height, t_hit[hit].min())


def test_density_varies_along_the_route():
    """Dense streets and open, highway-like stretches (as in KITTI 01) in one drive."""
    T, t = random_drive(2500, seed=3)  # 3.6 km
    sim = SequenceSimulator(T, t, azimuth_bins=256, seed=3)
    world = sim.world
    names = np.array(world.zone_names)
    zone_of_frame = np.searchsorted(world.zone_bounds, world.route.s_frames, side="right") - 1
    share = {}
    for kind in ("urban", "open"):
        frames = np.flatnonzero(names[zone_of_frame] == kind)[::40][:6]
        assert len(frames) >= 3, kind
        labels = np.concatenate([sim.scan(k).label for k in frames])
        share[kind] = np.mean(labels > TERRAIN)  # not ground
        share[kind + "_vegetation"] = np.mean(labels == VEGETATION)
    # SemanticKITTI-like town streets (>= 50 % structure), open roads lower but not bare
    assert share["urban"] >= 0.45 and 0.2 <= share["open"] < share["urban"] - 0.1, share
    assert share["urban_vegetation"] > 0.12 and share["open_vegetation"] > 0.08, share


def test_fast_mesh_casts_the_same_hits_as_embreex(monkeypatch):
    """The ctypes mesh path (raycast.FastMesh) loads here and gives exactly embreex's hits."""
    from pathlib import Path

    import embreex

    from eliot_lo.sim import raycast

    if not list((Path(embreex.__file__).parent.parent / "embreex.libs").glob("libembree4*.so*")):
        pytest.skip("this embreex wheel ships no libembree4 beside it (not the Linux wheel)")
    assert raycast.FastMesh.load() is not None  # the Linux wheel's Embree 4, as laid out
    T, t = random_drive(3, seed=4)
    sim = SequenceSimulator(T, t, azimuth_bins=512, seed=4)
    tris = np.concatenate([sim.world.tile(i, j)[0] for i in (-1, 0) for j in (-1, 0)]).astype(np.float32)
    dirs = sim.sensor.directions32
    origins = np.broadcast_to(np.float32([0.0, 0.0, 1.8]), dirs.shape)
    fast = raycast.make_raycaster(tris, threads=1).cast(origins, dirs, 120.0)
    monkeypatch.setattr(raycast, "USE_FAST_MESH", False)
    slow = raycast.make_raycaster(tris, threads=1).cast(origins, dirs, 120.0)
    assert (fast[1] >= 0).mean() > 0.5  # most rays hit something
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a, b)


def test_tree_crowns_let_part_of_the_rays_through():
    from eliot_lo.sim.raycast import make_raycaster
    from eliot_lo.sim.templates import _leaf_templates

    for v, f in _leaf_templates():
        caster = make_raycaster(v[f].astype(np.float32))
        for radius, lo, hi in ((0.5, 0.05, 0.4), (0.9, 0.2, 0.7)):  # the middle, the silhouette
            yz = np.random.default_rng(0).uniform(-radius, radius, size=(3000, 2))
            yz = yz[np.hypot(yz[:, 0], yz[:, 1]) < radius]
            origins = np.c_[np.full(len(yz), -3.0), yz].astype(np.float32)
            dirs = np.broadcast_to(np.float32([1, 0, 0]), origins.shape)
            t_hit, prim, _ = caster.cast(origins, dirs)
            passed = np.mean(prim < 0)
            assert lo < passed < hi, (radius, passed)  # neither a solid ball nor empty
        assert np.linalg.norm(v, axis=1).max() <= 1.0  # inside the unit ball (corridor margin)


def test_raised_sidewalk_kerb_and_grass_noise():
    from eliot_lo.sim.surfaces import SIDEWALK

    T = straight(30)
    sim = SequenceSimulator(T, azimuth_bins=1024, seed=2, sensor=load_sensor_config(
        "hdl64", range_noise_std=0.0, range_bias_std=0.0))
    world = sim.world
    assert world.zone_names[0] == "urban"
    scan = sim.scan(15)
    h = sim.sensor_config.mount_height
    z_walk = scan.points[scan.label == SIDEWALK, 2]
    assert len(z_walk) > 500
    assert np.median(z_walk) == pytest.approx(-h + world.config.zones["urban"].kerb_height, abs=0.02)
    # grass: terrain heights off the road vary from vertex to vertex by a few cm
    xy = np.stack([np.arange(0, 40, 2.0), np.full(20, -25.0)], 1)
    bumps = np.diff(world.ground_height(xy), 2)
    assert 0.01 < np.std(bumps) < 0.2


def test_fast_driving_gets_an_open_road():
    fast = SequenceSimulator(straight(400, step=2.5), azimuth_bins=64).world  # 25 m/s
    slow = SequenceSimulator(straight(400, step=0.8), azimuth_bins=64).world  # 8 m/s
    assert set(fast.zone_names) == {"open"}
    assert slow.zone_names[0] == "urban"

    def per_km(world, cls):
        return np.isin(world.parts["cls"], cls).sum() / world.route.s[-1] * 1000

    assert per_km(fast, [CAR]) == 0 and per_km(slow, [CAR]) > 50  # parked cars in town only
    assert per_km(fast, [BUILDING]) < 0.2 * per_km(slow, [BUILDING])


def test_sensor_presets():
    for name, cfg in SENSOR_PRESETS.items():
        assert cfg.name == name
        el = np.rad2deg(cfg.elevations())
        assert len(el) == cfg.num_beams and el[0] == pytest.approx(cfg.elevation_max_deg)
    hdl = load_sensor_config("hdl64")
    assert (hdl.num_beams, hdl.elevation_max_deg, hdl.elevation_min_deg, hdl.max_range, hdl.mount_height) == (
        64, 2.0, -24.33, 120.0, 1.73
    )
    assert load_sensor_config("hdl64_uniform").elevation_min_deg == -24.8
    assert {16, 32, 128} <= {c.num_beams for c in SENSOR_PRESETS.values()}
    scan = SequenceSimulator(straight(2), sensor="vlp16", azimuth_bins=360).scan(0)
    el = np.rad2deg(np.arctan2(scan.points[:, 2], np.linalg.norm(scan.points[:, :2], axis=1)))
    assert scan.ring.max() <= 15 and el.min() > -15.5 and el.max() < 15.5
    with pytest.raises(EliotError, match="unknown sensor"):
        load_sensor_config("hdl65")


def test_hdl64_beam_table_two_blocks_non_uniform():
    el = np.rad2deg(load_sensor_config("hdl64").elevations())
    upper, lower = el[:32], el[32:]
    assert (upper[0], upper[-1], lower[0], lower[-1]) == pytest.approx((2.0, -8.33, -8.83, -24.33))
    step_u, step_l = -np.diff(upper), -np.diff(lower)
    assert np.all(step_u > 0) and np.all(step_l > 0)
    assert step_u.mean() == pytest.approx(1 / 3, abs=0.01) and step_l.mean() == pytest.approx(0.5, abs=0.01)
    assert step_u.std() > 0.02 and step_l.std() > 0.02  # measured-style, not evenly spaced
    # the scan's rings follow the table: every point's elevation is its ring's angle
    scan = SequenceSimulator(straight(2), azimuth_bins=256, seed=0).scan(0)
    r = np.linalg.norm(scan.points[:, :3], axis=1)
    measured = np.rad2deg(np.arcsin(scan.points[:, 2] / r))
    assert np.abs(measured - el[scan.ring]).max() < 0.01
    with pytest.raises(EliotError, match="decrease"):
        load_sensor_config("hdl64", elevations_deg=tuple(el[::-1]))


def test_per_laser_range_bias_and_noise_fixed_per_sensor_seed():
    cfg = load_sensor_config("hdl64")
    bias, sigma = cfg.laser_errors()
    assert bias.shape == sigma.shape == (64,)
    assert 0.005 < bias.std() < 0.04 and np.abs(bias).max() < 0.1  # a few cm
    assert 0.005 < sigma.min() < sigma.max() < 0.04
    np.testing.assert_array_equal(cfg.laser_errors()[0], bias)  # fixed
    other = load_sensor_config("hdl64", laser_seed=7).laser_errors()[0]
    assert not np.allclose(other, bias)
    # the same rays with and without the biases: every point of a laser is off by its bias
    T = straight(1)
    sensor = load_sensor_config("hdl64", azimuth_bins=512, range_noise_std=0.0, dropout=0.0)
    sim = SequenceSimulator(T, sensor=sensor, seed=0)
    exact = SequenceSimulator(T, sensor=sensor.model_copy(update={"range_bias_std": 0.0}), seed=0)
    a, b = sim.scan(0), exact.scan(0)
    assert np.array_equal(a.ring, b.ring)
    err = np.linalg.norm(a.points[:, :3], axis=1) - np.linalg.norm(b.points[:, :3], axis=1)
    for ring in (0, 20, 40, 63):
        np.testing.assert_allclose(err[a.ring == ring], bias[ring], atol=2e-4)


def test_motion_distortion():
    T = straight(3, step=2.0)  # 20 m/s
    plain = SequenceSimulator(T, azimuth_bins=256, seed=0).scan(1).points
    skew = SequenceSimulator(T, azimuth_bins=256, seed=0, motion_distortion=True).scan(1).points
    assert plain.shape[1] == 4 and not np.array_equal(plain, skew)
    # standing still there is nothing to distort
    still = make_se3(t=np.zeros((3, 3)))
    a = SequenceSimulator(still, azimuth_bins=256, seed=0).scan(1).points
    b = SequenceSimulator(still, azimuth_bins=256, seed=0, motion_distortion=True).scan(1).points
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_moving_vehicles_appear_when_asked():
    T, t = random_drive(40, seed=4)
    world = WorldConfig(moving_vehicle_rate=20.0)
    on = SequenceSimulator(T, t, azimuth_bins=256, world=world, moving_vehicles=True, seed=4)
    off = SequenceSimulator(T, t, azimuth_bins=256, world=world, seed=4)
    n_on = sum(int((on.scan(k).label == MOVING_CAR).sum()) for k in range(0, 40, 8))
    n_off = sum(int((off.scan(k).label == MOVING_CAR).sum()) for k in range(0, 40, 8))
    assert n_on > 0 and n_off == 0


# --------------------------------------------------------------------------- ground truth


def test_relative_motion_between_frames_equals_the_poses_file(tmp_path):
    """Scan k+1 placed with the poses file lies on the surfaces that scan k's pose sees."""
    T, t = random_drive(30, seed=7)
    T, t = T[10:], t[10:]  # moving by now
    clean = load_sensor_config("hdl64", azimuth_bins=1024, range_noise_std=0.0, range_bias_std=0.0,
                               dropout=0.0)
    simulate_sequence(tmp_path, "00", T, t, sensor=clean, seed=7)
    seq = KittiSequence(tmp_path, "00")
    P = seq.gt_poses  # read back from the camera-frame poses file
    world = SequenceSimulator(T, t, sensor=clean, seed=7).world  # the same world

    def on_surface(k: int, T_k_kp1: np.ndarray) -> float:
        """Share of scan k+1's points (within 40 m) that a ray from pose k meets exactly."""
        pts = seq[k + 1][:, :3].astype(np.float64)
        pts = pts[np.linalg.norm(pts, axis=1) < 40]
        in_k = transform_points(T_k_kp1, pts)  # in frame k
        world_pts = transform_points(P[k], in_k)
        scene = world.scene_at(P[k][:3, 3])
        ray = world_pts - P[k][:3, 3]
        dist = np.linalg.norm(ray, axis=1)
        origins = np.broadcast_to(P[k][:3, 3] - scene.anchor, ray.shape)
        t_hit, _, _ = scene.caster.cast(origins, ray / dist[:, None])
        return float(np.mean(np.abs(t_hit - dist) < 0.01))

    for k in (0, 10):
        T_k_kp1 = inverse(P[k]) @ P[k + 1]
        right = on_surface(k, T_k_kp1)
        up = on_surface(k, make_se3(T_k_kp1[:3, :3], T_k_kp1[:3, 3] + [0.0, 0.0, 0.05]))
        pitched = on_surface(k, make_se3(rot_y(np.deg2rad(0.3))) @ T_k_kp1)
        assert right > 0.9, right
        assert up < 0.5 and pitched < 0.5, (up, pitched)
    # and a classic registration recovers the motion of the poses file
    small_gicp = pytest.importorskip("small_gicp")
    res = small_gicp.align(seq[0][:, :3].astype(np.float64), seq[1][:, :3].astype(np.float64),
                           downsampling_resolution=0.3, num_threads=1)
    T_gt = inverse(P[0]) @ P[1]
    assert np.linalg.norm(res.T_target_source[:3, 3] - T_gt[:3, 3]) < 0.03


def test_layout_read_back_by_kitti_sequence(tmp_path):
    T, t = random_drive(12, seed=1)
    path = simulate_sequence(tmp_path, 5, T, t, azimuth_bins=512, seed=1)
    assert path == tmp_path / "sequences" / "05"
    seq = KittiSequence(tmp_path, "05")
    assert len(seq) == 12
    np.testing.assert_allclose(seq.timestamps, t, atol=1e-9)
    np.testing.assert_allclose(seq.gt_poses, T, atol=1e-9)
    calib = read_calib(path / "calib.txt")
    ref = KITTI_GT_PACKAGE_DATA / "calib" / "00-02.txt"
    np.testing.assert_allclose(calib.Tr, read_calib(ref).Tr, atol=1e-12)
    np.testing.assert_allclose(calib.P2, read_calib(ref).P2, atol=1e-9)
    pts = seq[3]
    assert pts.dtype == np.float32 and pts.shape[1] == 4 and len(pts) > 20_000
    assert [p.name for p in seq.scan_paths][:2] == ["000000.bin", "000001.bin"]
    assert sorted(p.name for p in (tmp_path / "sequences").iterdir()) == ["05"]  # no leftovers
    # the written poses file is itself a trajectory spec: same poses, same clock
    T2, t2 = load_trajectory(tmp_path / "poses" / "05.txt")
    np.testing.assert_allclose(T2, T, atol=1e-9)
    np.testing.assert_allclose(t2, t, atol=1e-9)


def test_builtin_calibration_is_kittis(kitti_gt_root):
    real = read_calib(kitti_gt_root / "calib" / "00-02.txt")
    from eliot_lo.sim.trajectory import kitti_calib_00_02

    np.testing.assert_array_equal(kitti_calib_00_02().Tr, real.Tr)


def test_kitti_trajectory_converted_to_the_lidar_frame(kitti_gt_root):
    from eliot_lo.io.kitti import camera_to_lidar, read_poses

    T, t = load_trajectory("07", frames=slice(100, 140))
    P = read_poses(kitti_gt_root / "poses" / "07.txt")[100:140]
    Tr = read_calib(kitti_gt_root / "calib" / "00-02.txt").Tr
    np.testing.assert_allclose(T, camera_to_lidar(P, Tr), atol=1e-12)
    assert len(t) == 40 and t[0] > 9.0  # KITTI's own clock at frame 100
    # LiDAR frame: the car drives along x and z is up
    d = inverse(T[0]) @ T[-1]
    assert d[0, 3] > 5 * abs(d[1, 3]) and abs(d[2, 3]) < 0.1 * d[0, 3]


def test_random_drive_is_kitti_like():
    T, t = random_drive(3000, seed=11)
    np.testing.assert_array_equal(T[0], np.eye(4))
    np.testing.assert_allclose(np.diff(t), 0.1)
    speed = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) / 0.1
    assert speed.max() <= 25.0 + 1e-9 and (speed < 0.01).any() and speed.max() > 12
    yaw = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    assert np.ptp(yaw) > np.deg2rad(60)  # it turns
    np.testing.assert_array_equal(random_drive(50, seed=11)[0], T[:50])


# --------------------------------------------------------------------------- determinism


def test_same_seed_gives_byte_identical_files(tmp_path):
    """Same seed, same bytes: also on 1 and on 3 ray-casting threads (rays cast in chunks)."""
    T, t = random_drive(8, seed=0)
    for name, threads in (("a", 1), ("b", 3)):
        simulate_sequence(tmp_path / name, "00", T, t, azimuth_bins=512, seed=9, moving_vehicles=True,
                          labels=True, threads=threads)
    simulate_sequence(tmp_path / "c", "00", T, t, azimuth_bins=512, seed=10, moving_vehicles=True,
                      labels=True)
    a, b, c = (file_digests(tmp_path / n) for n in "abc")
    assert len(a) == 2 * 8 + 3 and a == b
    assert a["sequences/00/velodyne/000004.bin"] != c["sequences/00/velodyne/000004.bin"]
    assert a["sequences/00/labels/000004.label"] != c["sequences/00/labels/000004.label"]
    # a frame is the same simulated alone (world and sensor noise depend on the seed only)
    alone = SequenceSimulator(T, t, azimuth_bins=512, seed=9, moving_vehicles=True).scan(4).points
    assert hashlib.sha256(alone.astype("<f4").tobytes()).hexdigest() == a["sequences/00/velodyne/000004.bin"]


# --------------------------------------------------------------------------- labels


def test_labels_round_trip_with_semantic_kitti_ids_and_car_instances(tmp_path):
    from eliot_lo.io.labels import GROUND_IDS, read_scan_labels
    from eliot_lo.sim import semantic_kitti_labels
    from eliot_lo.sim.surfaces import SEMANTIC_KITTI_IDS

    T, t = random_drive(6, seed=2)
    world = WorldConfig(moving_vehicle_rate=30.0)
    path = simulate_sequence(tmp_path, "00", T, t, azimuth_bins=512, seed=2, labels=True, world=world,
                             moving_vehicles=True)
    sim = SequenceSimulator(T, t, azimuth_bins=512, seed=2, world=world, moving_vehicles=True)
    seq = KittiSequence(tmp_path, "00")
    seen = set()
    for k in (0, 5):
        scan = sim.scan(k)
        sem, inst = read_scan_labels(seq.scan_paths[k])
        assert len(sem) == len(seq[k]) == len(scan.points)
        np.testing.assert_array_equal(sem, semantic_kitti_labels(scan)[0])
        np.testing.assert_array_equal(inst, scan.instance)
        seen |= set(np.unique(sem).tolist())
        cars = np.isin(sem, (10, 252))
        assert np.all(inst[cars] > 0) and np.all(inst[~cars] == 0)  # instances: cars only
        for i in np.unique(inst[cars]):  # one instance is one car: a few metres across
            pts = scan.points[inst == i, :2]
            assert np.ptp(pts, axis=0).max() < 6.0
    assert {40, 48, 50, 70, 72, 10} <= seen <= set(SEMANTIC_KITTI_IDS.values())
    assert set(GROUND_IDS) >= {40, 48, 72}
    raw = np.fromfile(path / "labels" / "000000.label", dtype="<u4")
    assert raw.dtype.itemsize == 4 and len(raw) == len(seq[0])


def test_label_reader_names_the_file_on_a_count_mismatch(tmp_path):
    from eliot_lo.io.labels import read_label_file, read_scan_labels, write_label_file

    T, t = random_drive(2, seed=0)
    path = simulate_sequence(tmp_path, "00", T, t, azimuth_bins=128, labels=True)
    label = path / "labels" / "000001.label"
    n = len(KittiSequence(tmp_path, "00")[1])
    write_label_file(label, np.full(n - 3, 40, np.uint16))
    with pytest.raises(EliotError, match=f"{n - 3} labels for a scan of {n} points") as exc:
        read_scan_labels(path / "velodyne" / "000001.bin")
    assert exc.value.path == label
    label.write_bytes(b"\x00" * 7)
    with pytest.raises(EliotError, match="multiple of 4") as exc:
        read_label_file(label)
    assert exc.value.path == label
    (path / "labels" / "000000.label").unlink()
    with pytest.raises(EliotError, match="not found") as exc:
        read_scan_labels(path / "velodyne" / "000000.bin")
    assert exc.value.path == path / "labels" / "000000.label"
    with pytest.raises(EliotError, match="16 bits"):
        write_label_file(tmp_path / "x.label", np.array([70000]))


# --------------------------------------------------------------------------- bad input


def test_unknown_trajectory_ids():
    for spec in ("11", "42", "no_such_file.txt"):
        with pytest.raises(EliotError, match="unknown trajectory"):
            load_trajectory(spec)


def test_poses_file_with_wrong_column_count(tmp_path):
    good = " ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"])
    bad = tmp_path / "bad.txt"
    bad.write_text(f"{good}\n{good}\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(EliotError) as exc:
        load_trajectory(bad)
    assert exc.value.path == bad and exc.value.line == 3


def test_non_rigid_pose_names_the_file_line(tmp_path):
    good = "1 0 0 0 0 1 0 0 0 0 1 0"
    bad = tmp_path / "bad.txt"
    bad.write_text(f"{good}\n\n\n2 0 0 0 0 1 0 0 0 0 1 0\n{good}\n")  # blank lines 2-3 skipped
    with pytest.raises(EliotError, match="not a rigid transform") as exc:
        load_trajectory(bad)
    assert exc.value.path == bad and exc.value.line == 4


def test_builtin_calibration_without_data_writes_nothing(tmp_path, monkeypatch):
    import tempfile

    from eliot_lo.io.kitti import read_calib
    from eliot_lo.sim.trajectory import kitti_calib_00_02

    monkeypatch.setenv("ELIOT_KITTI_GT", str(tmp_path / "none"))

    def refuse(*args, **kwargs):
        raise AssertionError("no temporary files for the built-in calibration")

    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    np.testing.assert_array_equal(kitti_calib_00_02().Tr, read_calib(KITTI_GT_PACKAGE_DATA / "calib" / "00-02.txt").Tr)


def test_poses_file_trajectory_and_frame_ranges(tmp_path):
    T, _ = random_drive(10, seed=2)
    path = tmp_path / "poses" / "03.txt"
    path.parent.mkdir()
    write_poses(path, T)  # read as camera frame with the 00-02 Tr
    from eliot_lo.io.kitti import camera_to_lidar
    from eliot_lo.sim.trajectory import kitti_calib_00_02

    T2, t2 = load_trajectory(path, frames="2:6")
    np.testing.assert_allclose(T2, camera_to_lidar(T[2:6], kitti_calib_00_02().Tr), atol=1e-9)
    np.testing.assert_allclose(t2, [0.2, 0.3, 0.4, 0.5])
    for frames in (range(5, 12), slice(-1, 3), "8:4", (0, 11), "x:y"):
        with pytest.raises(EliotError):
            load_trajectory(path, frames=frames)
    assert len(load_trajectory("random", frames=range(5, 9))[0]) == 4


def test_refuses_existing_output_and_writes_nothing_half(tmp_path, monkeypatch):
    T, t = random_drive(6, seed=0)
    simulate_sequence(tmp_path, "01", T, t, azimuth_bins=256)
    before = file_digests(tmp_path)
    with pytest.raises(EliotError, match="already exists"):
        simulate_sequence(tmp_path, "01", T[:3], t[:3], azimuth_bins=256)
    assert file_digests(tmp_path) == before
    # a failure half way leaves no trace, and an --overwrite that fails keeps the old data
    calls = {"n": 0}
    real_scan = SequenceSimulator.scan

    def failing_scan(self, k):
        calls["n"] += 1
        if calls["n"] > 2:
            raise RuntimeError("disk full")
        return real_scan(self, k)

    monkeypatch.setattr(SequenceSimulator, "scan", failing_scan)
    with pytest.raises(RuntimeError):
        simulate_sequence(tmp_path, "02", T, t, azimuth_bins=256)
    calls["n"] = 0
    with pytest.raises(RuntimeError):
        simulate_sequence(tmp_path, "01", T, t, azimuth_bins=256, overwrite=True)
    assert file_digests(tmp_path) == before
    assert sorted(p.name for p in (tmp_path / "sequences").iterdir()) == ["01"]
    monkeypatch.setattr(SequenceSimulator, "scan", real_scan)
    simulate_sequence(tmp_path, "01", T[:3], t[:3], azimuth_bins=256, overwrite=True)
    assert len(KittiSequence(tmp_path, "01")) == 3


def test_bad_arguments():
    T, t = random_drive(4)
    with pytest.raises(EliotError):
        SequenceSimulator(T, t[:3])
    with pytest.raises(EliotError):
        SequenceSimulator(T[:, :3])
    with pytest.raises(EliotError):
        SequenceSimulator(T, seed=-1)
    with pytest.raises(EliotError, match="open3d|backend"):
        SequenceSimulator(T, backend="optix")
    with pytest.raises(EliotError):
        load_sensor_config("hdl64", azimuth_bins=2)


def test_open3d_backend_optional():
    T, _ = random_drive(2)
    try:
        import open3d  # noqa: F401
    except ImportError:
        with pytest.raises(EliotError, match="open3d"):
            SequenceSimulator(T, azimuth_bins=64, backend="open3d")
    else:  # pragma: no cover - open3d is not installed here
        a = SequenceSimulator(T, azimuth_bins=64, backend="open3d").scan(0).points
        b = SequenceSimulator(T, azimuth_bins=64).scan(0).points
        assert abs(len(a) - len(b)) < 0.02 * len(b)


# --------------------------------------------------------------------------- CLI


def test_cli_simulate(tmp_path, capsys):
    from eliot_lo.cli import main

    out = tmp_path / "kitti"
    argv = ["simulate", "--out", str(out), "--trajectory", "random", "--frames", "0:4",
            "--sequence", "9", "--azimuth-bins", "256", "--seed", "3", "--no-progress"]
    assert main(argv) == 0
    seq = KittiSequence(out, "09")
    assert len(seq) == 4 and seq.gt_poses.shape == (4, 4, 4)
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(argv + ["--overwrite", "--sensor", "vlp16"]) == 0
    assert main(["simulate", "--out", str(out), "--trajectory", "12"]) == 2
    assert main(["simulate", "--out", str(out), "--trajectory", "random", "--frames", "5"]) == 2
    err = capsys.readouterr().err
    assert "unknown trajectory" in err and "A:B" in err


def test_class_stats_script_on_a_labelled_root(tmp_path):
    """benchmarks/sim_class_stats.py: shares per class add up, structure share and points."""
    import importlib.util
    import json

    T, t = random_drive(4, seed=1)
    simulate_sequence(tmp_path, "03", T, t, azimuth_bins=256, seed=1, labels=True)
    simulate_sequence(tmp_path, "04", T, t, azimuth_bins=256, seed=1)  # no labels: skipped
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "sim_class_stats.py"
    spec = importlib.util.spec_from_file_location("sim_class_stats", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "stats.json"
    assert module.main(["--root", str(tmp_path), "--step", "2", "--json", str(out)]) == 0
    shares = json.loads(out.read_text())["shares"]
    assert set(shares) == {"03", "all"}
    s = shares["03"]
    classes = {k: v for k, v in s.items() if k not in ("structure", "structure_within", "points_per_scan")}
    assert sum(classes.values()) == pytest.approx(100.0)
    ground = sum(classes.get(k, 0.0) for k in ("road", "sidewalk", "terrain"))
    assert s["structure"] == pytest.approx(100.0 - ground)
    assert s["points_per_scan"] == pytest.approx(np.mean([len(KittiSequence(tmp_path, "03")[k]) for k in (0, 2)]))
    assert module.main(["--root", str(tmp_path / "nothing")]) == 2


def test_cli_labels_into_a_sequence_without_labels(tmp_path, capsys):
    from eliot_lo.cli import main

    out = tmp_path / "kitti"
    argv = ["simulate", "--out", str(out), "--trajectory", "random", "--frames", "0:2",
            "--azimuth-bins", "128", "--no-progress"]
    assert main(argv) == 0
    assert main(argv + ["--labels"]) == 2
    err = capsys.readouterr().err
    assert "has scans but no labels" in err and "--overwrite" in err and str(out / "sequences" / "00") in err
    assert not (out / "sequences" / "00" / "labels").exists()
    assert main(argv + ["--labels", "--overwrite"]) == 0
    assert len(list((out / "sequences" / "00" / "labels").glob("*.label"))) == 2


@pytest.mark.slow  # ~40 s; test_odometry holds GICP on a simulated stretch in a few seconds
def test_gicp_registers_a_simulated_kitti_07_stretch(tmp_path, kitti_gt_root):
    """benchmarks/sim_gicp_check.py: frame-to-frame GICP on 300 frames, t_rel < 3 %."""
    pytest.importorskip("small_gicp")
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "sim_gicp_check.py"
    spec = importlib.util.spec_from_file_location("sim_gicp_check", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--out", str(tmp_path), "--frames", "300"]) == 0


def test_one_id_rule_for_kitti_trajectories():
    """A KITTI id is read by io.kitti.sequence_name's rule wherever it appears: the
    trajectory, and the id of the sequence simulated along it."""
    from eliot_lo.sim.trajectory import simulated_sequence_id

    assert [simulated_sequence_id(s) for s in ("7", "07", "007", " 10 ", "random")] == ["07", "07", "07", "10", "00"]
    np.testing.assert_array_equal(load_trajectory("007", frames="0:3")[0], load_trajectory("07", frames="0:3")[0])
    with pytest.raises(EliotError, match="KITTI ground truth exists for 00-10 only"):
        load_trajectory("011")


def test_a_trajectory_no_road_has_is_simulated_with_a_warning(tmp_path, recwarn):
    from eliot_lo.sim import load_trajectory
    from eliot_lo.sim.route import MAX_CLIMB, steepest_climb

    T, _ = random_drive(60, seed=1)
    assert steepest_climb(T)[0] < MAX_CLIMB
    steep = T.copy()
    steep[20:, 2, 3] += 3.0 * np.arange(40)  # 3 m up a frame (about a metre on) from frame 20
    climb, at = steepest_climb(steep)
    assert climb > 1.0 and at >= 15
    assert steepest_climb(T[:2])[0] == 0.0  # shorter than the run
    # KITTI 08's ground truth starts with such a climb; from frame 100 on it is a road
    assert steepest_climb(load_trajectory("08", frames=range(0, 100))[0])[0] > 1.0
    assert steepest_climb(load_trajectory("08", frames=range(100, 400))[0])[0] < MAX_CLIMB
    simulate_sequence(tmp_path, "00", steep[18:26], azimuth_bins=128, seed=1)
    assert any("climbs" in str(w.message) and "frame" in str(w.message) for w in recwarn)
