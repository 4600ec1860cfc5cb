"""The estimator contract for every method, the classic baselines on a simulated sequence,
ELiOT's cached / batched modes and the ELiOT + GICP hybrid."""

from __future__ import annotations

import numpy as np
import pytest

from eliot_lo.core.geometry import (
    axis_angle_to_matrix,
    inverse,
    make_se3,
    relative_motions,
)
from eliot_lo.errors import EliotError
from eliot_lo.odometry import METHODS, make_estimator

from _helpers_odometry import pose_error, sim_root, tiny_weights  # noqa: F401 (fixture)
from _helpers_street import street_drive

CLASSIC = ["icp_pt2pt", "icp_pt2pl", "gicp", "kiss_icp"]
LEARNED = ["eliot", "eliot_gicp", "eliot_kiss"]


@pytest.fixture(scope="module")
def drive():
    return street_drive(5)


def _make(method, weights):
    return make_estimator(method, weights=weights) if method in LEARNED else make_estimator(method)


def test_registry_lists_every_method():
    assert set(METHODS) == set(CLASSIC + LEARNED)


@pytest.mark.parametrize("method", CLASSIC)
def test_classic_contract_identity_and_known_motion(method, drive):
    poses, scans = drive
    est = make_estimator(method)
    assert est.name == method
    T0 = est.register_frame(scans[0], 0.0)
    np.testing.assert_array_equal(T0, np.eye(4))
    T1 = est.register_frame(scans[0], 0.1)  # the same scan again: no motion
    assert pose_error(T1, np.eye(4))[0] < 2e-3 and pose_error(T1, np.eye(4))[1] < 0.05
    est.reset()
    assert est.poses == [] and len(est) == 0
    for k, s in enumerate(scans):
        est.register_frame(s, 0.1 * k)
    assert len(est.poses) == len(scans) and est.timestamps == pytest.approx([0.1 * k for k in range(5)])
    for T, G in zip(est.poses, poses):  # 0.8 m and 0.57 deg per frame, recovered
        t_err, r_err = pose_error(T, G)
        assert t_err < 0.03 and r_err < 0.1, (t_err, r_err)
    assert est.skipped == [False] * 5
    assert est.config()["method"] == method


@pytest.mark.parametrize("method", LEARNED)
def test_learned_contract(method, drive, weights):
    _, scans = drive
    est = make_estimator(method, weights=weights, device="cpu")
    assert est.name == method
    out = [est.register_frame(s, 0.1 * k) for k, s in enumerate(scans[:3])]
    np.testing.assert_array_equal(out[0], np.eye(4))
    for T in out:
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert np.isfinite(T).all()
    est.reset()
    again = [est.register_frame(s) for s in scans[:3]]  # deterministic after reset
    np.testing.assert_allclose(np.stack(again), np.stack(out), atol=1e-9)
    cfg = est.config()
    assert cfg["method"] == method and cfg["num_points_resolved"] == 2048


def test_eliot_cached_features_equal_the_pair_forward(drive, weights):
    """Q's cached features reused as the next P give exactly the network's pair output."""
    import torch

    from eliot_lo.core.geometry import dual_quat_to_matrix
    from eliot_lo.model.preprocess import prepare_scan
    from eliot_lo.model.serialization import load_weights

    _, scans = drive
    est = make_estimator("eliot", weights=weights, seed=7, precision="fp32")  # the model runs fp32
    poses = [est.register_frame(s) for s in scans[:3]]
    model = load_weights(weights)
    p = [prepare_scan(s, 2048, seed=7 + k) for k, s in enumerate(scans[:3])]
    with torch.inference_mode():
        dq = model(torch.from_numpy(np.stack(p[:2])), torch.from_numpy(np.stack(p[1:])))["dq"].double().numpy()
    T01, T12 = dual_quat_to_matrix(dq)
    np.testing.assert_allclose(poses[1], T01, atol=1e-5)
    np.testing.assert_allclose(poses[2], T01 @ T12, atol=1e-5)


def test_eliot_bf16_precision_stays_close_to_fp32(drive, weights):
    """precision=bf16 autocasts the pair stage: same poses to within centimetres, not garbage."""
    _, scans = drive
    a = make_estimator("eliot", weights=weights, precision="fp32")
    b = make_estimator("eliot", weights=weights, precision="bf16")
    pa = [a.register_frame(s) for s in scans[:4]]
    pb = [b.register_frame(s) for s in scans[:4]]
    assert not np.allclose(pa[1], np.eye(4))  # a motion is predicted, so the comparison means something
    for Ta, Tb in zip(pa, pb):
        assert np.isfinite(Tb).all()
        np.testing.assert_allclose(Tb[:3, 3], Ta[:3, 3], atol=0.05)
        np.testing.assert_allclose(Tb[:3, :3], Ta[:3, :3], atol=0.02)
    assert b.config()["precision"] == "bf16"
    assert make_estimator("eliot", weights=weights).config()["precision"] == "auto"  # the default
    with pytest.raises(EliotError):
        make_estimator("eliot", weights=weights, precision="fp8")


def test_eliot_batched_mode_equals_sequential(drive, weights):
    _, scans = drive
    seq = make_estimator("eliot", weights=weights)
    frames = [scans[0], scans[1], None, scans[3], scans[4]]  # frame 2 unreadable
    ref = []
    for f in frames:
        ref.append(seq.skip_frame() if f is None else seq.register_frame(f))
    bat = make_estimator("eliot", weights=weights)
    got = [o.pose for o in bat.register_many(frames[:2]) + bat.register_many(frames[2:])]
    np.testing.assert_allclose(np.stack(got), np.stack(ref), atol=1e-6)
    assert bat.skipped == [False, False, True, False, False]


class _InMemory:
    """Scans in a list, as a dataset (the pipeline's duck-typed contract)."""

    def __init__(self, scans):
        self.scans = scans

    def __len__(self):
        return len(self.scans)

    def __getitem__(self, k):
        return self.scans[k]


def test_a_scan_the_range_crop_empties_is_skipped_however_the_run_is_batched(drive, tmp_path):
    """One skip policy for single and batched runs (bug: batch_size=1 skipped such a frame,
    batch_size=4 aborted the whole run)."""
    from rich.console import Console

    from eliot_lo.odometry.pipeline import OdometryPipeline

    cropped = tiny_weights(tmp_path / "crop.safetensors", input={"max_range": 100.0})
    _, scans = drive
    far = scans[2].copy()
    far[:, 0] += 500.0  # a plausible scan, but every point beyond the model's 100 m crop
    frames = _InMemory([scans[0], scans[1], far, scans[3], scans[4]])
    poses = {}
    for batch_size in (1, 4):
        est = make_estimator("eliot", weights=cropped)
        res = OdometryPipeline(frames, est, None, batch_size=batch_size, progress=False,
                               console=Console(quiet=True)).run()
        assert res.skipped.tolist() == [False, False, True, False, False], batch_size
        assert "none within the range crop" in res.messages[2]
        poses[batch_size] = res.poses
    np.testing.assert_allclose(poses[4], poses[1], atol=1e-6)
    outcomes = make_estimator("eliot", weights=cropped).register_many(frames.scans)
    assert [o.status for o in outcomes] == ["ok", "ok", "skipped", "ok", "ok"]
    assert "range crop" in outcomes[2].error.reason


def test_hybrid_refines_the_network_guess_with_gicp(drive, weights):
    """ELiOT's motion seeds GICP: a guess 0.3 m / 1.5 deg off is refined to the true motion."""
    poses, scans = drive
    est = make_estimator("eliot_gicp", weights=weights)
    true_rel = relative_motions(poses)
    off = make_se3(axis_angle_to_matrix([0.0, 0.0, np.radians(1.5)]), [0.3, -0.1, 0.05])
    calls = iter(range(len(true_rel)))
    real_next = est.net.next

    def next_with_offset(points):
        real_next(points)  # keep the network's reference in step
        return true_rel[next(calls)] @ off

    est.net.next = next_with_offset
    for s in scans:
        est.register_frame(s)
    for T, G in zip(est.poses, poses):
        t_err, r_err = pose_error(T, G)
        assert t_err < 0.03 and r_err < 0.1
    np.testing.assert_allclose(est.last_prediction, true_rel[-1] @ off)


@pytest.mark.parametrize("two_starts", [True, False])
def test_hybrid_keeps_the_better_start(drive, weights, two_starts):
    """A network guess 2.5 m / 25 deg off: GICP from it lands in a wrong minimum (or is
    refused), the constant-velocity start registers, and the residual picks that one; the
    single-start hybrid keeps the bad result."""
    poses, scans = drive
    est = make_estimator("eliot_gicp", weights=weights, constant_velocity_start=two_starts)
    true_rel = relative_motions(poses)
    off = make_se3(axis_angle_to_matrix([0.0, 0.0, np.radians(25.0)]), [2.5, 0.0, 0.0])
    calls = iter(range(len(true_rel)))
    real_next = est.net.next

    def bad_next(points):
        real_next(points)
        return true_rel[next(calls)] @ off

    est.net.next = bad_next
    for s in scans:
        est.register_frame(s)
    errs = [pose_error(T, G) for T, G in zip(est.poses, poses)]
    if two_starts:
        assert all(t < 0.03 and r < 0.1 for t, r in errs), errs
        assert est.last_result["start"] == "constant_velocity"
    else:
        assert max(t for t, _ in errs) > 0.5, errs
        assert est.last_result["start"] == "eliot"


def test_hybrid_keeps_the_network_where_the_minima_align_alike(drive, weights, monkeypatch):
    """Two different minima with residuals within the margin: the network's result stays;
    lowering the margin to 0 hands the frame to the lower residual."""
    from eliot_lo.odometry.classic import PairRegistration

    poses, scans = drive
    true_rel = relative_motions(poses)
    for margin, want in [(0.99, "eliot"), (0.0, "constant_velocity")]:
        est = make_estimator("eliot_gicp", weights=weights, switch_margin=margin)
        off = make_se3(np.eye(3), [0.0, 1.5, 0.0])  # the constant-velocity start is 0.8 m off
        calls = iter(range(len(true_rel)))
        real_next = est.net.next

        def next_off(points, calls=calls, real_next=real_next):
            real_next(points)
            return true_rel[next(calls)] @ off

        est.net.next = next_off
        # GICP leaves each start where it is: two minima, the network's the worse one
        monkeypatch.setattr(PairRegistration, "refine", lambda self, src, guess: (np.asarray(guess, float).copy(),
                            {"failed": False, "num_inliers": 100}))  # fmt: skip
        for s in scans[:2]:
            est.register_frame(s)
        info = est.last_result
        assert info["start"] == want, margin
        assert info["residual"] < info["residual_other"] if want != "eliot" else info["residual"] > info["residual_other"]


def test_residual_ranks_the_true_motion_first(drive):
    from eliot_lo.odometry.classic import ClassicConfig, PairRegistration

    poses, scans = drive
    reg = PairRegistration(ClassicConfig())
    reg.set_target(scans[0])
    source = reg.prepare_source(scans[1])
    T = inverse(poses[0]) @ poses[1]
    off = make_se3(axis_angle_to_matrix([0.0, 0.0, np.radians(2.0)]), [0.3, 0.0, 0.0])
    r_true, r_off = reg.residual(source, T), reg.residual(source, T @ off)
    assert 0 <= r_true < 0.5 * r_off <= reg.cfg.max_correspondence_distance**2


def test_skipped_frame_is_carried_forward_and_the_gap_is_registered(drive):
    poses, scans = drive
    est = make_estimator("gicp")
    for s in scans[:3]:
        est.register_frame(s)
    P = est.poses
    T3 = est.skip_frame()
    np.testing.assert_allclose(T3, P[2] @ inverse(P[1]) @ P[2], atol=1e-9)
    T4 = est.register_frame(scans[4])  # registered against scan 2 across the gap
    assert pose_error(T4, poses[4])[0] < 0.03
    assert est.skipped == [False, False, False, True, False]


def test_bad_scans_raise(drive):
    est = make_estimator("gicp")
    with pytest.raises(EliotError, match="shape"):
        est.register_frame(np.zeros((10, 5), np.float32))
    with pytest.raises(EliotError, match="valid points"):
        est.register_frame(np.full((50, 4), np.nan, np.float32))
    pts = drive[1][0].copy()
    pts[::7] = np.nan  # non-finite rows are dropped, not fatal
    np.testing.assert_array_equal(est.register_frame(pts), np.eye(4))
    assert len(est) == 1  # the rejected scans left no trace


def test_factory_errors(tmp_path):
    with pytest.raises(EliotError, match="unknown odometry method"):
        make_estimator("loam")
    with pytest.raises(EliotError, match="max_correspondence_distance"):
        make_estimator("gicp", max_correspondence_distance=-1)
    with pytest.raises(EliotError, match="weights"):
        make_estimator("eliot")
    with pytest.raises(EliotError, match="weights not found"):
        make_estimator("eliot", weights=tmp_path / "none.safetensors")
    with pytest.raises(EliotError, match="registration"):
        make_estimator("gicp", registration="ICP")


def test_one_call_align_matches_the_reused_target(drive):
    poses, scans = drive
    a = make_estimator("gicp", reuse_target=False)
    b = make_estimator("gicp")
    for s in scans[:3]:
        a.register_frame(s)
        b.register_frame(s)
    assert pose_error(a.poses[-1], b.poses[-1])[0] < 0.01


def test_open3d_backend_is_optional():
    try:
        import open3d  # noqa: F401
    except ImportError:
        with pytest.raises(EliotError, match=r"open3d.*pip install"):
            make_estimator("icp_pt2pl", backend="open3d")
    else:  # pragma: no cover - only where open3d is installed
        poses, scans = street_drive(3)
        est = make_estimator("icp_pt2pl", backend="open3d")
        for s in scans:
            est.register_frame(s)
        for T, G in zip(est.poses, poses):  # the same bound as the small_gicp backends'
            t_err, r_err = pose_error(T, G)
            assert t_err < 0.03 and r_err < 0.1



@pytest.mark.parametrize(
    "setting, value",
    [("reuse_target", False), ("num_threads", 4), ("rotation_epsilon", 1e-4), ("translation_epsilon", 1e-4)],
)
def test_open3d_backend_refuses_the_settings_it_would_ignore(setting, value):
    """Checked before open3d is imported: refused whether or not it is installed, through
    the method table and by PairRegistration itself; small_gicp takes the same setting."""
    with pytest.raises(EliotError, match=rf"backend 'open3d' ignores {setting} .*small_gicp"):
        make_estimator("icp_pt2pl", backend="open3d", **{setting: value})
    from eliot_lo.odometry.classic import ClassicConfig, PairRegistration

    with pytest.raises(EliotError, match=setting):
        PairRegistration(ClassicConfig(backend="open3d", **{setting: value}))
    assert make_estimator("icp_pt2pl", **{setting: value}).cfg.backend == "small_gicp"


def test_open3d_backend_ignores_nothing_else():
    """Every other setting is read by the Open3D path (or by PairRegistration for both)."""
    import inspect

    from eliot_lo.odometry import classic

    refused = set(classic.Open3dBackend.ignores)
    assert refused == {"reuse_target", "num_threads", "rotation_epsilon", "translation_epsilon"}
    used = "".join(inspect.getsource(c) for c in (classic._Backend, classic.Open3dBackend, classic.PairRegistration))
    used += inspect.getsource(classic.FrameToFrameICP)  # initial_guess
    for setting in set(classic.ClassicConfig.model_fields) - refused - {"backend"}:
        assert f"cfg.{setting}" in used, setting


def test_divergence_keeps_the_guess(drive):
    """A registration that jumps farther than max_correction from the guess is rejected."""
    _, scans = drive
    est = make_estimator("icp_pt2pt", max_correction=1e-6, max_iterations=1)
    est.register_frame(scans[0])
    T = est.register_frame(scans[1])
    np.testing.assert_array_equal(T, np.eye(4))  # the guess (identity for frame 1)
    assert est.last_result["failed"]


# --------------------------------------------------------------------------- simulated sequence

#: t_rel [%] bounds on a simulated 64-beam (512 azimuth bins) 112 m stretch of KITTI 09
SIM_BOUNDS = {"gicp": 1.0, "icp_pt2pl": 2.0, "kiss_icp": 2.0, "icp_pt2pt": 6.0}


@pytest.mark.parametrize("method", CLASSIC)
def test_classic_on_a_simulated_sequence(method, sim_root):
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry.pipeline import OdometryPipeline

    seq = KittiSequence(sim_root, "09")
    res = OdometryPipeline(seq, make_estimator(method), None, progress=False).run()
    s = res.metrics["summary"]
    assert s["segments"] >= 1
    assert 0.0 < s["t_rel"] < SIM_BOUNDS[method], s
    assert s["r_rel"] < 3.0, s
    assert s["rpe_trans_rmse"] < 0.1, s  # m per frame (the car moves ~1.45 m a frame)
    assert not res.skipped.any() and res.hz > 0


@pytest.mark.parametrize("method", LEARNED)
def test_learned_on_a_simulated_sequence(method, sim_root, weights):
    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry.pipeline import OdometryPipeline

    seq = KittiSequence(sim_root, "09")
    res = OdometryPipeline(seq, make_estimator(method, weights=weights), None, max_frames=8, progress=False).run()
    assert res.poses.shape == (8, 4, 4) and np.isfinite(res.poses).all()
    assert res.metrics["summary"]["ate_rmse"] is not None


@pytest.mark.parametrize("method", METHODS)
def test_hopeless_input_is_the_same_error_for_every_method(method, weights, tmp_path, capsys):
    """Six scans of 1000 points all at the origin: nothing any method could align."""
    from eliot_lo.cli import main
    from eliot_lo.io.kitti import write_velodyne_bin

    for k in range(6):
        write_velodyne_bin(tmp_path / "scans" / f"{k:06d}.bin", np.zeros((1000, 4), np.float32))
    extra = ["-w", str(weights)] if method in ("eliot", "eliot_gicp", "eliot_kiss") else []
    rc = main(["odometry", str(tmp_path / "scans"), "-m", method, "-o", str(tmp_path / "res"), "--no-progress", *extra])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2, err
    assert err[-1].startswith("eliot: error: ") and "frames could not be used" in err[-1], err
    assert "1 points after 0.25 m voxel downsampling, at least 100 needed" in err[-1]
    assert not (tmp_path / "res").exists()


def test_pipeline_runs_a_frame_range_and_records_each_frame_from_its_outcome(drive):
    """The pipeline's frames are one range, bounded once; the poses and flags of the result
    are the estimator's outcomes, frame by frame (a scan of zeros is refused once, by the
    estimator, and named with its frame)."""
    from rich.console import Console

    from eliot_lo.odometry.pipeline import OdometryPipeline

    _, scans = drive
    frames = list(scans[:5])
    frames[3] = np.zeros((50, 4), dtype=np.float32)
    est = make_estimator("gicp")
    res = OdometryPipeline(frames, est, None, frames=range(1, 5), max_frames=3, progress=False,
                           console=Console(quiet=True)).run()
    assert len(res.poses) == 3 and res.first_frame == 1
    assert res.skipped.tolist() == [False, False, True] and res.messages[2].startswith("frame 3: ")
    np.testing.assert_array_equal(res.poses, np.stack(est.poses))
    for bad in (range(0, 5, 2), range(4, 9), range(2, 2)):
        with pytest.raises(EliotError, match="not a range within the dataset's 0:5"):
            OdometryPipeline(frames, make_estimator("gicp"), None, frames=bad, progress=False)
