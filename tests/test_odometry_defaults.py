"""The classic methods' default settings, held on simulated scan pairs with known motion.

The defaults and how they compare with small_gicp's own ``align()`` defaults are documented
in :mod:`eliot_lo.odometry.classic` (20 neighbours against small_gicp's 10: the same
per-pair accuracy within the noise of a pair, half the drift over simulated 07). This test
fixes the values and the accuracy they give on two stretches (town: KITTI 07 frames 100-102,
0.8 m a frame; fast road: 09 frames 1400-1402, 1.5 m a frame), HDL-64 at 512 columns. The
first pair starts from the identity, the second from the constant-velocity guess.
"""

from __future__ import annotations

import numpy as np
import pytest

from eliot_lo.core.geometry import inverse
from eliot_lo.core.metrics import so3_log_angle
from eliot_lo.io.kitti import KittiSequence
from eliot_lo.odometry import make_estimator
from eliot_lo.odometry.classic import ClassicConfig

STRETCHES = (("07", 100), ("09", 1400))


@pytest.fixture(scope="module")
def pairs(tmp_path_factory, kitti_gt_root):
    """``{stretch: (scans, T_world_lidar ground truth)}``, 3 simulated scans each."""
    from eliot_lo.sim import load_trajectory, simulate_sequence

    out = {}
    for sid, first in STRETCHES:
        root = tmp_path_factory.mktemp(f"pair{sid}")
        T, t = load_trajectory(sid, frames=range(first, first + 3))
        simulate_sequence(root, sid, T, t, azimuth_bins=512, seed=0)
        ds = KittiSequence(root, sid)
        out[(sid, first)] = ([ds[k] for k in range(3)], ds.gt_poses)
    return out


def motion_errors(P: list[np.ndarray], gt: np.ndarray) -> np.ndarray:
    """``(pairs, 2)``: translation (mm) and rotation (deg) error of each frame-to-frame motion."""
    rows = []
    for k in range(1, len(gt)):
        E = inverse(inverse(gt[k - 1]) @ gt[k]) @ (inverse(P[k - 1]) @ P[k])
        rows.append((np.linalg.norm(E[:3, 3]) * 1000.0, np.degrees(so3_log_angle(E))))
    return np.array(rows)


def test_default_values_are_the_documented_ones():
    cfg = ClassicConfig()
    assert (cfg.downsampling_resolution, cfg.max_correspondence_distance, cfg.num_neighbors) == (0.25, 1.0, 20)
    assert (cfg.max_iterations, cfg.num_threads, cfg.initial_guess) == (30, 1, "constant_velocity")
    assert cfg.rotation_epsilon == pytest.approx(np.radians(0.1)) and cfg.translation_epsilon == 1e-3


@pytest.mark.parametrize(
    ("method", "max_mm", "max_deg"),
    [("gicp", 15.0, 0.06), ("icp_pt2pl", 40.0, 0.08), ("icp_pt2pt", 250.0, 0.1), ("kiss_icp", 200.0, 0.15)],
)
def test_defaults_register_simulated_pairs(pairs, method, max_mm, max_deg):
    for (sid, first), (scans, gt) in pairs.items():
        est = make_estimator(method)
        for scan in scans:
            est.register_frame(scan)
        err = motion_errors(est.poses, gt)
        assert (err[:, 0] < max_mm).all() and (err[:, 1] < max_deg).all(), (sid, first, err)


def test_gicp_defaults_against_small_gicp_align_defaults(pairs):
    """Ours (20 neighbours, 30 iterations, previous scan's tree reused) against one
    ``small_gicp.align(target, source)`` call with small_gicp's defaults (10 neighbours, 20
    iterations), both from the same guesses: within the per-pair noise of each other."""
    import small_gicp

    ours, theirs = [], []
    for scans, gt in pairs.values():
        est = make_estimator("gicp")
        for scan in scans:
            est.register_frame(scan)
        ours.append(motion_errors(est.poses, gt))
        P, guess = [np.eye(4)], np.eye(4)
        for k in range(1, len(scans)):
            res = small_gicp.align(
                scans[k - 1][:, :3].astype(np.float64), scans[k][:, :3].astype(np.float64), init_T_target_source=guess
            )
            guess = np.asarray(res.T_target_source)
            P.append(P[-1] @ guess)
        theirs.append(motion_errors(P, gt))
    ours, theirs = np.concatenate(ours).mean(axis=0), np.concatenate(theirs).mean(axis=0)
    assert ours[1] <= 1.25 * theirs[1], (ours, theirs)  # rotation: where 10 neighbours were reported better
    assert ours[0] <= 2.0 * theirs[0] + 1.0, (ours, theirs)  # translation, mm
