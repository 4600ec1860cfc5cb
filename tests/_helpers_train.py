"""Small KITTI-layout data sets for the training tests.

``make_sequence`` writes ``ROOT/sequences/XX/{velodyne,times.txt,calib.txt}`` and
``ROOT/poses/XX.txt`` (camera frame, as KITTI). With ``simulated=True`` it runs
``eliot_lo.sim.simulate_sequence`` (ray-cast HDL-64 scans) on a random drive; otherwise it
scans the test street (``_helpers_street.street_world``) from the trajectory: every
scan holds the world points within range, in the LiDAR frame, so consecutive scans overlap
as real ones do and their relative motion is learnable.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eliot_lo.core.geometry import inverse, make_se3, rot_z, transform_points
from eliot_lo.io.kitti import KittiCalib, lidar_to_camera, write_calib, write_poses, write_times, write_velodyne_bin

from _helpers_street import street_world

# KITTI 00-02 Tr (velodyne -> cam0), rounded: a non-trivial camera/LiDAR extrinsic.
TR = np.array(
    [[4.276802e-04, -9.999672e-01, -8.084491e-03, -1.198459e-02],
     [-7.210626e-03, 8.081198e-03, -9.999413e-01, -5.403984e-02],
     [9.999738e-01, 4.859485e-04, -7.206933e-03, -2.921968e-01],
     [0.0, 0.0, 0.0, 1.0]]
)


def random_trajectory(n: int, seed: int = 0, speed: tuple[float, float] = (0.6, 1.4)) -> np.ndarray:
    """``T_world_lidar`` (n, 4, 4): forward motion with varying speed and gentle yaw."""
    rng = np.random.default_rng(seed)
    poses = [np.eye(4)]
    yaw_rate = rng.uniform(-0.02, 0.02)
    for _ in range(n - 1):
        v = rng.uniform(*speed)
        dyaw = yaw_rate + rng.normal(0, 0.01)
        step = make_se3(rot_z(dyaw), [v, rng.normal(0, 0.02), rng.normal(0, 0.005)])
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def _write_layout(root: Path, seq: str, T_world_lidar: np.ndarray, scans: list[np.ndarray]) -> Path:
    d = root / "sequences" / seq
    for i, pts in enumerate(scans):
        write_velodyne_bin(d / "velodyne" / f"{i:06d}.bin", pts)
    write_times(d / "times.txt", np.arange(len(scans)) * 0.1)
    write_calib(d / "calib.txt", KittiCalib(Tr=TR))
    write_poses(root / "poses" / f"{seq}.txt", lidar_to_camera(T_world_lidar, TR))
    return root


def make_sequence(
    root: str | Path,
    seq: str = "00",
    n_frames: int = 30,
    *,
    seed: int = 0,
    points_per_scan: int = 4000,
    max_range: float = 40.0,
    simulated: bool = False,
    azimuth_bins: int = 360,
) -> Path:
    """Write one KITTI-layout sequence under ``root`` and return ``root``."""
    root = Path(root)
    if simulated:
        from eliot_lo.sim import load_trajectory, simulate_sequence

        T, times = load_trajectory("random", frames=f"0:{n_frames}", seed=seed)
        simulate_sequence(root, seq, T, times, sensor="hdl64", azimuth_bins=azimuth_bins, seed=seed)
        return root
    world = street_world(7, x_range=(-20.0, 140.0))
    T = random_trajectory(n_frames, seed=seed)
    rng = np.random.default_rng(seed + 100)
    scans = []
    for k in range(n_frames):
        local = transform_points(inverse(T[k]), world)
        r = np.linalg.norm(local[:, :3], axis=1)
        local = local[(r < max_range) & (r > 1.0)]
        keep = rng.choice(len(local), size=min(points_per_scan, len(local)), replace=False)
        scans.append(local[keep].astype(np.float32))
    return _write_layout(root, seq, T, scans)
