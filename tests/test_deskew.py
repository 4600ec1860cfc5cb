"""Deskew: the azimuth rule against the simulator's firing times, the compensation against
the simulator's column poses, and every method's ``deskew`` setting on a distorted drive."""

from __future__ import annotations

import numpy as np
import pytest

from _helpers_odometry import pose_error
from _helpers_street import street_drive
from eliot_lo.core.geometry import inverse, make_se3, rot_z
from eliot_lo.errors import EliotError
from eliot_lo.odometry.base import Estimator
from eliot_lo.odometry.deskew import azimuth_times, deskew_points, se3_exp, se3_log
from eliot_lo.odometry.registry import METHODS, RunFlags, make_estimator, resolve
from eliot_lo.sim.config import SensorConfig
from eliot_lo.sim.sensor import LidarSensor


def test_azimuth_rule_is_the_simulators_firing_time():
    cfg = SensorConfig(num_beams=4, azimuth_bins=360)
    sensor = LidarSensor(cfg)
    # each ray's direction (what a point's azimuth shows) against its column's firing time
    fired = sensor.time_offsets[sensor.column] * cfg.rate_hz  # sweeps from the timestamp
    np.testing.assert_allclose(azimuth_times(sensor.directions), fired, atol=1e-9)
    assert fired.min() < -0.49 and fired.max() > 0.49  # the whole sweep, behind to behind


def test_deskew_undoes_the_simulators_column_poses():
    cfg = SensorConfig(num_beams=2, azimuth_bins=720, motion_distortion=True)
    sensor = LidarSensor(cfg)
    rotvec_rate, trans_rate = np.array([0.0, 0.02, 0.6]), np.array([12.0, -0.5, 0.1])  # per second
    R_c, t_c = sensor._column_poses((rotvec_rate, trans_rate))  # T_lidar_k_lidar_c of each column
    rng = np.random.default_rng(0)
    ranges = rng.uniform(5.0, 60.0, sensor.num_rays)
    fired = sensor.directions * ranges[:, None]  # each point in the frame of its firing time
    truth = np.einsum("nij,nj->ni", R_c[sensor.column], fired) + t_c[sensor.column]  # the scan's frame
    T_motion = np.eye(4)  # the motion over one sweep (1 / rate_hz)
    from eliot_lo.core.geometry import axis_angle_to_matrix

    T_motion[:3, :3] = axis_angle_to_matrix(rotvec_rate / cfg.rate_hz)
    T_motion[:3, 3] = trans_rate / cfg.rate_hz
    scan = np.column_stack([fired, np.ones(len(fired))]).astype(np.float32)
    out = deskew_points(scan, azimuth_times(scan), T_motion)
    assert np.abs(out[:, :3] - truth).max() < 1e-3  # float32 points at 60 m
    assert np.abs(fired - truth).max() > 0.5  # the distortion it removed
    np.testing.assert_array_equal(out[:, 3], 1.0)


def test_se3_exp_log_round_trip():
    T = make_se3(rot_z(0.7), [1.0, -2.0, 0.5])
    np.testing.assert_allclose(se3_exp(se3_log(T)), T, atol=1e-12)
    np.testing.assert_allclose(se3_exp(2.0 * se3_log(T)), T @ T, atol=1e-12)


def _distorted_drive(n: int, step: float, yaw: float):
    """The street drive with each point moved to where a sensor sweeping clockwise (the
    azimuth rule) would have seen it while the vehicle moved as it does between frames."""
    poses, scans = street_drive(n, step=step, yaw=yaw)
    out = []
    for k, s in enumerate(scans):
        T_motion = inverse(poses[max(k, 1) - 1]) @ poses[max(k, 1)]  # this frame's motion, its own frame
        f = azimuth_times(s)
        back = s.copy()  # deskew_points' motion undone: T_ref_f^-1 at each point's time
        R = np.stack([rot_z(-yaw * fi) for fi in f])
        back[:, :3] = np.einsum("nij,nj->ni", R, s[:, :3] - f[:, None] * T_motion[:3, 3])
        # a real sensor reports each point at its firing azimuth; moved points near the seam
        # behind the vehicle would cross it (and so change their time by a whole sweep)
        out.append(back[np.abs(azimuth_times(back) - f) < 0.01])
    return poses, out


def _run(method: str, scans, deskew: bool, **options):
    est = make_estimator(method, deskew=deskew, **options)
    return np.stack([est.register_frame(s, 0.1 * k) for k, s in enumerate(scans)])


def test_the_estimator_deskews_with_its_constant_velocity_motion():
    poses, scans = _distorted_drive(3, step=1.5, yaw=0.08)
    est = make_estimator("gicp", deskew=True)
    for k in range(2):
        est._append(poses[k], 0.1 * k, skipped=False)  # two registered frames: a motion to deskew with
    out = Estimator.deskew_scan(est, est._scan(scans[2]), 0.2, None)  # the base's compensator (ELiOT's)
    err = np.abs(deskew_points(scans[2], azimuth_times(scans[2]), inverse(poses[0]) @ poses[1]) - out).max()
    assert err < 1e-4
    fresh = make_estimator("gicp", deskew=True)
    assert Estimator.deskew_scan(fresh, scans[0], 0.0, None) is scans[0]  # no motion yet
    # frame-to-frame ICP and KISS-ICP deskew themselves: they get the scan and its seconds
    for m in ("gicp", "kiss_icp"):
        scan, seconds = make_estimator(m, deskew=True).deskew_scan(scans[0], 0.0, None)
        assert scan is scans[0]
        np.testing.assert_allclose(seconds, 0.1 * azimuth_times(scans[0]))  # KITTI's sweep before timestamps


@pytest.mark.parametrize("method", ["gicp", "kiss_icp"])
def test_deskew_brings_each_motion_closer_to_the_truth(method):
    poses, scans = _distorted_drive(8, step=1.5, yaw=0.06)
    errors = {}
    for deskew in (False, True):
        est = _run(method, scans, deskew)
        rel = [pose_error(inverse(poses[k - 1]) @ poses[k], inverse(est[k - 1]) @ est[k]) for k in range(1, 8)]
        errors[deskew] = max(r[0] for r in rel), max(r[1] for r in rel)
    assert errors[True][0] < 0.6 * errors[False][0] and errors[True][0] < 0.01  # m per frame
    assert errors[True][1] < 0.6 * errors[False][1]  # deg per frame
    # the world is the first scan's timestamp frame, with deskew too
    np.testing.assert_allclose(_run(method, scans, True)[0], np.eye(4), atol=1e-12)


def test_every_method_takes_the_deskew_setting_and_flag(tmp_path):
    for m in METHODS:
        assert resolve(m, None, RunFlags(deskew=True)).config.deskew is True
        assert resolve(m, {"deskew": True}, RunFlags()).config.deskew is True
        assert resolve(m, {"deskew": True}, RunFlags(deskew=False)).config.deskew is False
    with pytest.raises(EliotError, match="the method's own deskew"):
        make_estimator("eliot_gicp", resolve("eliot_gicp", {"gicp": {"deskew": True}}).config)


def test_deskewing_registers_one_frame_at_a_time_and_checks_the_times():
    poses, scans = _distorted_drive(4, step=1.0, yaw=0.05)
    one = _run("gicp", scans, True)
    est = make_estimator("gicp", deskew=True)
    outcomes = est.register_many(scans, [0.1 * k for k in range(4)])
    np.testing.assert_allclose(np.stack([o.pose for o in outcomes]), one, atol=1e-9)
    times = [azimuth_times(s) * 0.1 for s in scans]  # the same times, as a time field gives them
    est = make_estimator("gicp", deskew=True)
    given = np.stack([o.pose for o in est.register_many(scans, [0.1 * k for k in range(4)], times)])
    np.testing.assert_allclose(given, one, atol=1e-6)
    with pytest.raises(EliotError, match="per-point times"):
        make_estimator("gicp", deskew=True).register_frame(scans[0], 0.0, np.zeros(3))


@pytest.mark.parametrize("method", ["gicp", "kiss_icp"])
def test_a_time_field_of_zeros_registers_the_scans_as_they_are(method):
    poses, scans = _distorted_drive(4, step=1.0, yaw=0.05)
    plain = _run(method, scans, False)
    est = make_estimator(method, deskew=True)
    zeros = np.stack([est.register_frame(s, 0.1 * k, np.zeros(len(s))) for k, s in enumerate(scans)])
    assert np.all(np.isfinite(zeros))
    np.testing.assert_allclose(zeros, plain, atol=2e-3)  # registered again from its own result: the same minimum
