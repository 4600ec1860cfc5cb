"""Motion compensation (deskew) of spinning-LiDAR scans, for every odometry method.

A spinning LiDAR fires its columns one after the other over a sweep, while the vehicle
moves, and reports each point in the sensor frame of its own firing time. Deskew maps every
point into the sensor frame of the scan's timestamp (the frame whose pose the odometry
estimates and the ground truth gives), assuming constant velocity within the sweep.

Per-point times, as offsets from the scan's timestamp:

* from the data where it has them: the time field of a PointCloud2 message or a PCD file,
  kept by the readers as seconds from the scan's timestamp
  (:func:`eliot_lo.io.dataset.point_time_offsets`);
* else from the azimuth (:func:`azimuth_times`), for KITTI-like scans: a Velodyne sweep
  turns clockwise seen from above (decreasing azimuth ``atan2(y, x)``), starts and ends
  behind the vehicle (azimuth pi) and faces forward (azimuth 0) at the scan's timestamp.
  The time offset is ``-azimuth / (2 pi)`` sweeps: ``-1/2`` at the start, ``0`` forward,
  ``+1/2`` at the end. This is the simulator's own firing rule
  (:meth:`eliot_lo.sim.config.SensorConfig.column_time_offsets` of the azimuths of
  :meth:`~eliot_lo.sim.config.SensorConfig.azimuths`, ``rotation="clockwise"``), which
  ``tests/test_deskew.py`` checks column by column on ``--motion-distortion`` scans.

The motion within the sweep (:func:`deskew_points`): a point at offset ``f`` (in units of
the motion interval) moves by ``T_ref_f = (exp(f * omega), f * t)``, with ``omega`` the
rotation vector and ``t`` the translation of the motion over that interval; the same
interpolation the simulator fires its columns from. Where the motion comes from: the
learned methods, the constant-velocity prediction
(:meth:`eliot_lo.odometry.base.Estimator.deskew_scan`); frame-to-frame ICP, the motion it
registers, for both scans of each pair (:class:`eliot_lo.odometry.classic.FrameToFrameICP`);
KISS-ICP, its own compensator given the motion it registers
(:class:`eliot_lo.odometry.classic.KissICPEstimator`).
"""

from __future__ import annotations

import numpy as np

from eliot_lo.core.geometry import axis_angle_to_matrix, matrix_to_axis_angle

__all__ = ["DESKEW_HELP", "azimuth_times", "deskew_at_rate", "deskew_points", "motion_rate", "se3_exp", "se3_log"]


def azimuth_times(xyz: np.ndarray) -> np.ndarray:
    """Firing time of each point of a KITTI-like scan, in sweeps from the scan's timestamp
    (``(N,)`` float64 in ``[-1/2, 1/2]``; see the module docs): ``-atan2(y, x) / (2 pi)``."""
    xyz = np.asarray(xyz)
    return -np.arctan2(xyz[:, 1].astype(np.float64), xyz[:, 0].astype(np.float64)) / (2.0 * np.pi)


def deskew_points(points: np.ndarray, f: np.ndarray, T_motion: np.ndarray) -> np.ndarray:
    """``points`` ``(N, 3+)`` (each in the sensor frame of its firing time) in the frame of
    the reference time; ``f`` ``(N,)``: each point's time offset from the reference in units
    of the interval of ``T_motion`` (``(4, 4)``, ``T_ref_next``: the motion over one such
    interval). Columns after x, y, z are kept; returns a new float32 array."""
    pts = np.asarray(points)
    out = np.array(pts, dtype=np.float32, copy=True)
    f = np.asarray(f, dtype=np.float64).reshape(-1)
    xyz = pts[:, :3].astype(np.float64)
    omega = matrix_to_axis_angle(np.asarray(T_motion, dtype=np.float64)[:3, :3])
    t = np.asarray(T_motion, dtype=np.float64)[:3, 3]
    angle = float(np.linalg.norm(omega))
    if angle > 1e-12:  # Rodrigues about the one axis, each point by its own angle
        k = omega / angle
        theta = f * angle
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        xyz = xyz * c + np.cross(k, xyz) * s + np.outer(xyz @ k, k) * (1.0 - c)
    out[:, :3] = xyz + f[:, None] * t
    return out


def motion_rate(T_motion: np.ndarray, interval: float) -> np.ndarray:
    """``(omega, t)`` ``(6,)`` per second of a motion ``T_ref_next`` ``(4, 4)`` over
    ``interval`` seconds: its rotation vector and translation divided by the interval (the
    constant-velocity model of :func:`deskew_points` and of the simulator)."""
    T = np.asarray(T_motion, dtype=np.float64)
    return np.concatenate([matrix_to_axis_angle(T[:3, :3]), T[:3, 3]]) / float(interval)


def deskew_at_rate(points: np.ndarray, seconds: np.ndarray, rate: np.ndarray, interval: float) -> np.ndarray:
    """:func:`deskew_points` at a rate (:func:`motion_rate`): ``seconds`` ``(N,)`` from the
    reference time; ``interval``: any span of the order of the points' times (the motion
    is built over it, so its rotation stays below pi)."""
    rate = np.asarray(rate, dtype=np.float64) * float(interval)
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix(rate[:3])
    T[:3, 3] = rate[3:]
    return deskew_points(points, np.asarray(seconds, dtype=np.float64) / float(interval), T)


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    W = _hat(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * W
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * W
        + (theta - np.sin(theta)) / theta**3 * (W @ W)
    )


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist ``(v, omega)`` ``(6,)`` of a rigid transform (Sophus' ``SE3d::log`` order)."""
    T = np.asarray(T, dtype=np.float64)
    w = matrix_to_axis_angle(T[:3, :3])
    v = np.linalg.solve(_left_jacobian(w), T[:3, 3])
    return np.concatenate([v, w])


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """The rigid transform ``(4, 4)`` of a twist ``(v, omega)`` (Sophus' ``SE3d::exp``)."""
    xi = np.asarray(xi, dtype=np.float64)
    v, w = xi[:3], xi[3:]
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix(w)
    T[:3, 3] = _left_jacobian(w) @ v
    return T


#: the ``deskew`` setting of every method (one description for all of them)
DESKEW_HELP = (
    "move each scan's points into the sensor frame of its timestamp before registering it "
    "(per-point times of the data, else from the azimuth of a KITTI-like sweep; eliot_lo.odometry.deskew)"
)
