"""The shipped default ELiOT weights register a held-out simulated drive (no collapse)."""

from __future__ import annotations

import numpy as np

from eliot_lo.core import geometry as G

# what the sim_any preset trains on (eliot_lo/weights/README.md): KITTI trajectories
# (id, first, last frame) and random drives (seed, frames)
TRAINING = [("00", 0, 600), ("05", 0, 500), ("02", 0, 500), ("06", 0, 500), ("01", 0, 300), ("03", 0, 400),
            ("04", 0, 271), ("00", 600, 900), ("05", 500, 800), ("02", 500, 800)]
RANDOM = [(11, 400), (12, 400), (13, 400), (14, 400), (15, 400), (19, 300), (20, 400)]


def _mean_training_motion() -> np.ndarray:
    from eliot_lo.sim.trajectory import load_trajectory

    rel = [G.relative_motions(load_trajectory(s, frames=range(a, b))[0]) for s, a, b in TRAINING]
    rel += [G.relative_motions(load_trajectory("random", frames=range(n), seed=sd)[0]) for sd, n in RANDOM]
    return G.mean_motion(np.concatenate(rel))


def test_shipped_weights_track_a_held_out_drive(tmp_path, shipped):
    """Held-out simulated KITTI 09 (frames 0-139, ~117 m): the network's own frame-to-frame
    estimates (no constant-velocity prior, no ICP) beat the constant mean training motion's
    t_rel at least 5x, and their forward translation follows the truth (r > 0.9)."""
    from eliot_lo.core.metrics import kitti_evaluate
    from eliot_lo.io.kitti import KittiSequence, lidar_to_camera
    from eliot_lo.odometry import make_estimator
    from eliot_lo.sim import simulate_sequence
    from eliot_lo.sim.trajectory import load_trajectory

    T_world, times = load_trajectory("09", frames=range(140))
    mean = _mean_training_motion()
    simulate_sequence(tmp_path, "09", T_world, times, progress=False)
    seq = KittiSequence(tmp_path, "09")
    est = make_estimator("eliot", weights=shipped)
    poses = np.stack([est.register_frame(seq[k]) for k in range(len(seq))])
    gt = seq.gt_poses
    rel_est, rel_gt = G.relative_motions(poses), G.relative_motions(gt)
    r = np.corrcoef(rel_est[:, 0, 3], rel_gt[:, 0, 3])[0, 1]
    Tr = seq.calib.Tr
    const = G.accumulate(np.broadcast_to(mean, rel_gt.shape), T_world_first=gt[0])
    score = {name: kitti_evaluate({"09": (lidar_to_camera(gt, Tr), lidar_to_camera(p, Tr))}, lengths=[100.0]).pooled.t_rel
             for name, p in (("eliot", poses), ("mean", const))}  # fmt: skip
    assert r > 0.9, r
    assert score["eliot"] * 5 <= score["mean"], score


def test_shipped_weights_register_the_real_hdl32_pair(shipped):
    """The real HDL-32 pair of koide3/small_gicp (``tests/data/small_gicp_pair``, 0-255
    intensities, no-return points at the origin), read as a scan folder with the default
    settings: the network alone is within 30 mm and 0.4 deg of the repository's reference
    motion (a 0.5 m, 0.7 deg motion; GICP: 9 mm)."""
    from pathlib import Path

    from eliot_lo.io.scans import ScanFolder
    from eliot_lo.odometry import make_estimator

    folder = Path(__file__).parent / "data" / "small_gicp_pair"
    ref = np.loadtxt(folder / "T_target_source.txt")
    scans = ScanFolder(folder)
    assert len(scans) == 2
    est = make_estimator("eliot", weights=shipped)
    est.register_frame(scans[0])
    E = G.inverse(ref) @ est.register_frame(scans[1])
    assert np.linalg.norm(E[:3, 3]) < 0.030, E[:3, 3]
    assert np.degrees(G.rotation_angle(E[:3, :3])) < 0.4


def test_a_wrong_coarse_pose_gives_way_to_the_still_start(shipped, monkeypatch):
    """On the real HDL-32 pair, the coarse pass made to put P's keypoints 4 m off with a
    close check (as a repeated structure along the road does): with
    ``irfe.coarse_rerun_band`` the still start's final pose wins and is within 30 mm of
    the reference; without it the output follows the wrong coarse pose."""
    from pathlib import Path

    import torch

    from eliot_lo.io.scans import ScanFolder
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor

    folder = Path(__file__).parent / "data" / "small_gicp_pair"
    ref = np.loadtxt(folder / "T_target_source.txt")
    scans = ScanFolder(folder)
    net = EliotPredictor(EliotConfig(weights=shipped))
    fp, fq = net.encode([net.prepare(scans[0])]), net.encode([net.prepare(scans[1])])
    coarse = net.model.coarse
    real_forward = coarse.forward

    def wrong(*args):
        dq, T, q_hat, valid, p, close = real_forward(*args)
        T = T.clone()
        T[:, 0, 3] += 4.0
        return dq, T, q_hat, valid, p, torch.ones_like(close)

    monkeypatch.setattr(coarse, "forward", wrong)
    errors = {}
    for rerun in (True, False):
        monkeypatch.setattr(net.model, "rerun_radius", 0.3 if rerun else None)
        with torch.inference_mode():
            out = net.model.forward_features(fp, fq)
        T = G.dual_quat_to_matrix(out["dq"].double().numpy())[0]
        errors[rerun] = np.linalg.norm((G.inverse(ref) @ T)[:3, 3])
        assert bool(out["coarse_close"][0]) and bool(out["still_start"][0]) is rerun
    assert errors[True] < 0.030, errors
    assert errors[False] > 0.5, errors


def test_a_standstill_never_reruns(shipped, monkeypatch):
    """A scan paired with itself: the coarse pose and no motion start the main pass in the
    same place, so even a check that no motion wins by a hair is not close and the pair stage
    runs once; the same scan moved 2 m ahead, with the same check, is close."""
    from pathlib import Path

    import torch

    import eliot_lo.model.flow as flow
    from eliot_lo.io.scans import ScanFolder
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor

    scan = ScanFolder(Path(__file__).parent / "data" / "small_gicp_pair")[0]
    ahead = scan.copy()
    ahead[:, 0] -= 2.0  # the sensor 2 m further along x
    net = EliotPredictor(EliotConfig(weights=shipped))
    f, g = net.encode([net.prepare(scan)]), net.encode([net.prepare(ahead)])
    # the check as close as it gets: no motion explains 0.02 more than the coarse pose
    tied = [torch.tensor([0.30]), torch.tensor([0.32])]
    monkeypatch.setattr(flow, "consensus", lambda p, q, poses, r, mask=None: tied[: len(poses)])
    calls = []
    real_main = net.model._main
    net.model._main = lambda *a, **k: calls.append(1) or real_main(*a, **k)
    with torch.inference_mode():
        out = net.model.forward_features(f, f)
        assert len(calls) == 1 and not out["coarse_close"].any() and not out["still_start"].any()
        T = G.dual_quat_to_matrix(out["dq"].double().numpy())[0]
        assert np.linalg.norm(T[:3, 3]) < 0.05  # the soft matches of a scan with itself: 28 mm
        assert bool(net.model.forward_features(f, g)["coarse_close"][0])


def test_a_tied_coarse_check_is_close(shipped, monkeypatch):
    """Where no motion explains exactly as many upright keypoints as the coarse pose (the
    shares are counts, so ties happen), the check is close and the still start may run; a
    smaller share for no motion is not close (``irfe.coarse_rerun_band`` 0)."""
    from pathlib import Path

    import torch

    import eliot_lo.model.flow as flow
    from eliot_lo.io.scans import ScanFolder
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor

    scan = ScanFolder(Path(__file__).parent / "data" / "small_gicp_pair")[0]
    ahead = scan.copy()
    ahead[:, 0] -= 2.0
    net = EliotPredictor(EliotConfig(weights=shipped))
    f, g = net.encode([net.prepare(scan)]), net.encode([net.prepare(ahead)])
    assert net.model.coarse.close_band == 0.0
    for still, close in ((0.30, True), (0.29, False)):
        shares = [torch.tensor([0.30]), torch.tensor([still])]
        monkeypatch.setattr(flow, "consensus", lambda p, q, poses, r, mask=None, s=shares: s[: len(poses)])
        with torch.inference_mode():
            assert bool(net.model.forward_features(f, g)["coarse_close"][0]) is close, still
