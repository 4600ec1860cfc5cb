"""The one synthetic street of the tests, in three views:

* :func:`street_world`: the world points of a straight street along +x: ground at z = -1.7,
  two 8 m facades at y = -9 / +9 with bays (so that motion along the street is observable),
  and posts / boxes between them; ``(N, 4)`` x, y, z, intensity in the world frame.
* :func:`street_drive`: scans of that world from a drive along it (every scan is the whole
  world in the LiDAR frame, no occlusion), with the poses: for the odometry, CLI, reader
  and dataset tests.
* :func:`street_cloud`: ``n`` points of a square window of it around the origin, half of
  them ground: for the model tests (rigid pairs, sampling, preprocessing).

Training's KITTI-layout sequences (``_helpers_train.make_sequence``) scan the same world
with a range limit. Simulated, ray-cast scenes are the simulator's (``eliot_lo.sim``).
"""

from __future__ import annotations

import numpy as np

from eliot_lo.core.geometry import inverse, make_se3, rot_z, transform_points

GROUND_Z = -1.7


def street_world(
    seed: int = 7,
    *,
    x_range: tuple[float, float] = (-20.0, 140.0),
    ground_points: int = 30000,
    facade_points: int = 20000,
    objects: int = 80,
    object_points: int = 150,
    return_ground: bool = False,
):
    """The street's points ``(N, 4)`` float32 (and, with ``return_ground``, a ground mask).

    The ground spans ``x_range`` x [-12, 12] m (2 cm height noise, intensity 0.2); each facade
    spans ``x_range`` and 8 m up (intensity varying along x); ``objects`` posts / boxes of
    ``object_points`` points, 1-5 m tall, stand within [x0 + 10, x1 - 10] x [-8, 8] m.
    """
    rng = np.random.default_rng(seed)
    x0, x1 = x_range
    g = rng.uniform([x0, -12], [x1, 12], size=(ground_points, 2))
    parts = [np.c_[g, GROUND_Z + 0.02 * rng.normal(size=len(g)), np.full(len(g), 0.2)]]
    for y in (-9.0, 9.0):
        w = rng.uniform([x0, 0], [x1, 8], size=(facade_points, 2))
        x = w[:, 0]
        yy = y + np.sign(y) * 1.5 * (np.sin(x / 3.0) > 0.6)  # bays
        parts.append(np.c_[x, yy, GROUND_Z + w[:, 1], 0.5 + 0.3 * np.sin(x)])
    for _ in range(objects):
        c = rng.uniform([x0 + 10, -8], [x1 - 10, 8])
        h = rng.uniform(1, 5)
        p = rng.normal(size=(object_points, 3)) * [0.3, 0.3, 0] + [c[0], c[1], 0]
        p[:, 2] = rng.uniform(GROUND_Z, GROUND_Z + h, size=object_points)
        parts.append(np.c_[p, np.full(object_points, rng.uniform(0.1, 0.9))])
    pts = np.concatenate(parts).astype(np.float32)
    if not return_ground:
        return pts
    ground = np.zeros(len(pts), dtype=bool)
    ground[:ground_points] = True
    return pts, ground


def street_drive(n: int, *, step: float = 0.8, yaw: float = 0.01, seed: int = 0):
    """``n`` scans of a 100 m stretch of the street seen from a drive along x, ``step`` m and
    ``yaw`` rad a frame -> ``(T_world_lidar (n, 4, 4), scans)``; ~28k points a scan."""
    world = street_world(seed, x_range=(-40.0, 60.0), ground_points=12000, facade_points=5000, objects=40)
    poses = np.stack([make_se3(rot_z(yaw * k), [step * k, 0.03 * k, 0.0]) for k in range(n)])
    scans = [transform_points(inverse(T), world).astype(np.float32) for T in poses]
    return poses, scans


def street_cloud(rng: np.random.Generator, n: int, extent: float = 12.0) -> np.ndarray:
    """``n`` points ``(n, 4)`` of the street within ``|x|, |y| <= extent`` of a place along
    it drawn from ``rng``: the first ``n // 2`` ground, the rest facades and posts."""
    pts, ground = street_world(int(rng.integers(2**31)), x_range=(-extent - 40.0, extent + 40.0),
                               return_ground=True)
    x_c = rng.uniform(-20.0, 20.0)
    pts[:, 0] -= x_c
    inside = (np.abs(pts[:, 0]) <= extent) & (np.abs(pts[:, 1]) <= extent)
    out = []
    for mask, m in ((inside & ground, n // 2), (inside & ~ground, n - n // 2)):
        idx = np.flatnonzero(mask)
        out.append(pts[rng.choice(idx, size=m, replace=m > len(idx))])
    return np.concatenate(out)
