"""What the network is fed: the voxel point budget, the intensity contract, the coarse pass."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from _helpers_model import rigid_pairs
from _helpers_street import street_cloud
from eliot_lo.errors import EliotError
from eliot_lo.model import build_model, load_model_config
from eliot_lo.model.geometry_torch import matrix_to_dual_quat
from eliot_lo.model.preprocess import prepare_scan, voxel_budget
from eliot_lo.model.serialization import save_weights
from eliot_lo.io.dataset import unit_intensity
from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, auto_intensity_scale

C2F_TINY = dict(
    input={"num_points": 512, "max_range": None},
    set_abstraction={"n_key": 64, "radii": [1.0, 2.0], "nsample": [8, 8]},
    irfe={"k": 16, "mlp": [32, 32], "q_points": 256, "refine_k": 8, "coarse_k": 16},
    transformer={"enc_layers": 1, "enc_dim": 32, "enc_heads": 2, "enc_ffn": 64, "dec_dim": 32, "dec_n_query": 32},
)  # fmt: skip


def _dense_scan(rng, n=20000):
    """A street cloud with a dense near range (as a spinning LiDAR sees it)."""
    far = street_cloud(rng, n)
    near = far[np.linalg.norm(far[:, :3], axis=1) < 8.0]
    return np.concatenate([far, near, near + rng.normal(0, 0.01, near.shape).astype(np.float32)])


def test_voxel_budget_is_deterministic_idempotent_and_keeps_measured_points(rng):
    scan = _dense_scan(rng)
    a = voxel_budget(scan, 1024, 0.3)
    assert a.shape == (1024, 4) and a.dtype == np.float32
    np.testing.assert_array_equal(voxel_budget(scan, 1024, 0.3), a)
    np.testing.assert_array_equal(voxel_budget(a, 1024, 0.3), a)  # a budgeted scan budgets to itself
    cells = np.floor(a[:, :3].astype(np.float64) / 0.3).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == 1024  # one point per cube
    # each is the first point of its cube in the input's order (a measured point)
    all_cells = np.floor(scan[:, :3].astype(np.float64) / 0.3).astype(np.int64)
    for row, cell in zip(a[:20], cells[:20]):
        first = np.flatnonzero(np.all(all_cells == cell, axis=1))[0]
        np.testing.assert_array_equal(row, scan[first])
    # a permuted scan keeps the same cubes (other first points)
    b = voxel_budget(scan[rng.permutation(len(scan))], 1024, 0.3)
    np.testing.assert_array_equal(np.floor(b[:, :3].astype(np.float64) / 0.3).astype(np.int64), cells)


def test_voxel_budget_fast_path_keeps_the_same_points(rng):
    from eliot_lo.model import preprocess

    scan = _dense_scan(rng)
    if preprocess._kiss_voxel_grid() is None:
        pytest.skip("kiss_icp not installed")
    fast = voxel_budget(scan[:, :3], 1024, 0.3)  # x, y, z only: KISS-ICP's voxel grid
    ref = voxel_budget(scan, 1024, 0.3)  # with intensity: the numpy path
    np.testing.assert_array_equal(fast[:, :3], ref[:, :3])
    assert not fast[:, 3].any()


def test_voxel_budget_density_does_not_follow_the_sensor(rng):
    """Doubling the near-range density (more beams) leaves the budget's range profile alike,
    whereas a random draw follows the density."""
    scan = _dense_scan(rng)
    near = scan[np.linalg.norm(scan[:, :3], axis=1) < 8.0]
    denser = np.concatenate([scan, near + rng.normal(0, 0.02, near.shape).astype(np.float32)])

    def near_share(pts):
        return float(np.mean(np.linalg.norm(pts[:, :3], axis=1) < 8.0))

    v1, v2 = voxel_budget(scan, 1024, 0.3), voxel_budget(denser, 1024, 0.3)
    r1 = prepare_scan(scan, 1024, seed=0)
    r2 = prepare_scan(denser, 1024, seed=0)
    assert abs(near_share(v1) - near_share(v2)) < 0.03
    assert near_share(r2) - near_share(r1) > 0.05


def test_voxel_budget_pads_a_sparse_scan_by_repeating_it():
    pts = np.array([[0.01, 0, 0, 0.5], [1.0, 0, 0, 0.5], [0.05, 0.05, 0, 0.7]], dtype=np.float32)
    out = voxel_budget(pts, 5, 0.3)
    assert out.shape == (5, 4)
    np.testing.assert_array_equal(out, pts[[0, 1, 0, 1, 0]])  # two cubes, first points, repeated


def test_prepare_scan_voxel_budget_has_no_seed(rng):
    scan = _dense_scan(rng)
    a = prepare_scan(scan, 512, seed=1, max_range=20.0, budget="voxel", voxel_size=0.3)
    b = prepare_scan(scan, 512, seed=2, max_range=20.0, budget="voxel", voxel_size=0.3)
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(a[:, :3], axis=1).max() <= 20.0
    with pytest.raises(EliotError, match="point budget"):
        prepare_scan(scan, 512, budget="grid")


def test_voxel_budget_drops_the_no_return_marker(rng):
    scan = street_cloud(rng, 3000)
    zeros = np.zeros((500, 4), dtype=np.float32)  # an organised cloud's missing returns
    a = prepare_scan(scan, 512, budget="voxel", voxel_size=0.3)
    b = prepare_scan(np.concatenate([zeros, scan]), 512, budget="voxel", voxel_size=0.3)
    np.testing.assert_array_equal(a, b)


def test_network_parameter_order_is_the_one_of_training_checkpoints():
    """Optimizer states in checkpoints are stored by parameter position: the modules of each
    network keep the order they were trained in."""

    def order(name):
        seen = []
        for key, _ in build_model(load_model_config(name)).named_parameters():
            if key.split(".")[0] not in seen:
                seen.append(key.split(".")[0])
        return seen

    assert order("small_c2f") == ["sa", "flow", "refine", "coarse", "irfe_proj", "encoder", "head"]
    assert order("kitti") == ["sa", "irfe_proj", "encoder", "query_proj", "decoder", "head"]


def test_auto_intensity_scale_and_unit_intensity():
    assert auto_intensity_scale(np.array([0.0, 0.3, 1.0], dtype=np.float32)) == 1.0
    with pytest.warns(UserWarning, match="divided by 255"):
        assert auto_intensity_scale(np.array([3.0, 200.0, np.nan], dtype=np.float32)) == 255.0
    with pytest.warns(UserWarning, match="65535"):
        assert auto_intensity_scale(np.array([3000.0], dtype=np.float32)) == 65535.0
    with pytest.raises(EliotError, match="no known scale"):
        auto_intensity_scale(np.array([1e6], dtype=np.float32))
    pts = np.array([[1, 2, 3, 51.0], [1, 2, 3, np.nan], [1, 2, 3, -4.0], [1, 2, 3, 300.0]], dtype=np.float32)
    out = unit_intensity(pts, 255.0)
    np.testing.assert_allclose(out[:, 3], [0.2, 0.0, 0.0, 1.0], atol=1e-7)
    np.testing.assert_array_equal(out[:, :3], pts[:, :3])
    assert np.isnan(pts[1, 3])  # the input is untouched


def _weights(tmp_path, name, **over):
    torch.manual_seed(0)
    cfg = load_model_config(name, **over)
    path = tmp_path / f"{name}.safetensors"
    save_weights(build_model(cfg), cfg, path)
    return path


def test_intensity_free_weights_ignore_the_intensity_scale_and_nan(tmp_path, rng):
    path = _weights(tmp_path, "small_c2f", **C2F_TINY)
    scan = street_cloud(rng, 4000)
    odd = scan.copy()
    odd[:, 3] = rng.uniform(0, 255, len(odd))
    odd[::7, 3] = np.nan
    outs = []
    for s in (scan, odd):
        pred = EliotPredictor(EliotConfig(weights=path, device="cpu", precision="fp32"))
        outs.append(pred.prepare(s))
        assert pred.config()["intensity_scale_resolved"] is None
    np.testing.assert_array_equal(outs[0], outs[1])


def test_intensity_weights_get_8bit_intensities_on_their_scale(tmp_path, rng):
    path = _weights(tmp_path, "small_flow", **{**C2F_TINY, "irfe": {"mode": "knn", "k": 16, "mlp": [32, 32], "q_points": 256}})
    scan = street_cloud(rng, 4000)
    scan[:, 3] = rng.uniform(0, 1, len(scan)).round(2)
    eight = scan.copy()
    eight[:, 3] = np.round(scan[:, 3] * 255)
    a = EliotPredictor(EliotConfig(weights=path, device="cpu", precision="fp32")).prepare(scan)
    pred = EliotPredictor(EliotConfig(weights=path, device="cpu", precision="fp32"))
    with pytest.warns(UserWarning, match="divided by 255"):
        b = pred.prepare(eight)
    assert pred.config()["intensity_scale_resolved"] == 255.0
    np.testing.assert_array_equal(a[:, :3], b[:, :3])
    np.testing.assert_allclose(a[:, 3], b[:, 3], atol=0.003)
    assert b[:, 3].max() <= 1.0


def test_the_pipeline_gives_the_datasets_intensity_scale_to_the_network(tmp_path, rng, recwarn):
    from eliot_lo.io.dataset import InMemoryDataset
    from eliot_lo.odometry.learned import EliotEstimator
    from eliot_lo.odometry.pipeline import OdometryPipeline

    path = _weights(tmp_path, "small_flow", **{**C2F_TINY, "irfe": {"mode": "knn", "k": 16, "mlp": [32, 32], "q_points": 256}})
    scans = [street_cloud(rng, 3000) for _ in range(3)]
    for s in scans:
        s[:, 3] = rng.uniform(0, 100, len(s))  # a driver's 0-100 percent scale: no auto rule knows it

    def scale(dataset_scale, setting="auto"):
        est = EliotEstimator(EliotConfig(weights=path, device="cpu", precision="fp32", intensity_scale=setting))
        OdometryPipeline(InMemoryDataset(scans, intensity_scale=dataset_scale), est, progress=False).run()
        return est.config()["intensity_scale_resolved"]

    assert scale(100.0) == 100.0
    assert not [w for w in recwarn if "divided by" in str(w.message)]  # declared, so no guess to warn of
    assert scale(100.0, setting=50.0) == 50.0  # the method's own setting wins
    assert scale(None) == 255.0  # undeclared: the auto rule


def test_weights_of_another_input_contract_are_refused_naming_the_file(tmp_path):
    path = _weights(tmp_path, "small_c2f", **{**C2F_TINY, "input": {"num_points": 512, "in_features": 2}})
    with pytest.raises(EliotError, match="2 point features") as exc:
        EliotPredictor(EliotConfig(weights=path, device="cpu"))
    assert str(path) in str(exc.value)


def test_coarse_pass_outputs_and_gradients(rng):
    torch.manual_seed(0)
    model = build_model(load_model_config("small_c2f", **C2F_TINY)).train()
    p, q, dq_gt, _ = rigid_pairs(rng, 2, 512)
    out = model(p[..., :3].contiguous(), q[..., :3].contiguous())
    assert out["dq_init"].shape == (2, 8) and out["q_hat_init"].shape == (2, 32, 3)
    assert out["keypoints_init"].shape == (2, 32, 3) and out["dq"].shape == (2, 8)
    (out["dq_init"].sum() + out["dq"].sum()).backward()
    grads = [p_.grad for p_ in model.coarse.parameters()]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)


def _street(rng, poles=40):
    """Poles along both sides of a street (horizontal normals), then the road (vertical)."""
    x = rng.uniform(-25, 25, poles)
    y = np.where(rng.random(poles) < 0.5, 6.0, -7.0)
    angle = rng.uniform(0, 2 * np.pi, (poles, 20))
    pole = np.stack([x[:, None] + 0.15 * np.cos(angle), y[:, None] + 0.15 * np.sin(angle),
                     rng.uniform(-1.5, 3.0, (poles, 20))], -1).reshape(-1, 3)  # fmt: skip
    gx, gy = np.meshgrid(np.arange(-25, 25, 0.25), np.arange(-6, 5, 0.25))
    road = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, -1.7)], 1)  # a dense grid
    return torch.from_numpy(np.concatenate([pole, road])[None]).float()


def _shift(x: float) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 0, 3] = x
    return T


def test_consensus_counts_the_masked_points_a_pose_puts_on_the_other_scan(rng):
    from eliot_lo.model.flow import consensus

    p = _street(rng)
    q = p - torch.tensor([1.0, 0.0, 0.0])  # Q is 1 m further along: p_Q = p_P - 1 m
    true, wrong = consensus(p, q, (_shift(1.0), _shift(-2.0)), 0.3)
    assert true > 0.99  # the true T_P_Q
    upright = torch.zeros(p.shape[:2], dtype=torch.bool)
    upright[:, :800] = True
    # a shift along the road keeps road points on the road: only the poles tell
    assert wrong > consensus(p, q, [_shift(-2.0)], 0.3, upright)[0] + 0.1
    assert consensus(p, q, [_shift(-2.0)], 0.3)[0] == wrong  # one query for two poses, the same shares
    assert consensus(p, q, [_shift(1.0)], 0.3, torch.zeros_like(upright))[0] == 0  # nothing masked


def test_coarse_check_sends_the_main_pass_from_no_motion_only_when_that_is_clearly_better(rng, monkeypatch):
    import eliot_lo.model.flow as flow

    model = build_model(load_model_config("small_c2f", **C2F_TINY)).eval()
    stage = model.coarse
    assert stage.check_radius == 0.6  # the default of irfe.coarse_check_radius
    street = _street(rng)
    p = street[:, ::4].contiguous()  # 350 keypoints of P
    normals = torch.zeros(1, p.shape[1], 4)
    normals[..., 0] = 1.0  # poles: horizontal normals
    normals[:, p[0, :, 2] < -1.6, :3] = torch.tensor([0.0, 0.0, 1.0])  # the road
    f = torch.zeros(1, p.shape[1], model.sa.out_dim)

    def start(motion: float, fitted: float) -> float:
        q = street - torch.tensor([motion, 0.0, 0.0])  # Q: `motion` metres further along x
        monkeypatch.setattr(flow, "fit_pose", lambda *a, **k: (None, None, _shift(fitted), None))
        with torch.no_grad():
            _, T, *_ = stage(p, f, q, torch.zeros(1, q.shape[1], f.shape[-1]), normals)
        return float(T[0, 0, 3])

    assert start(0.5, 3.5) == 0.0  # a wrong coarse match 3 m off: the main pass starts at no motion
    assert start(4.0, 3.8) == pytest.approx(3.8)  # a true 4 m motion keeps the coarse pose
    assert start(0.2, 0.3) == pytest.approx(0.3)  # both explain the scans: the coarse pose
    stage.check_radius = None
    assert start(0.5, 3.5) == pytest.approx(3.5)  # the check off: always the coarse pose


def test_refine_passes_start_each_pass_from_the_pose_of_the_one_before(rng, monkeypatch):
    import eliot_lo.model.flow as flow

    cfg = load_model_config("small_c2f", **C2F_TINY)
    one = build_model(cfg).eval()
    three = build_model(load_model_config("small_c2f", **{**C2F_TINY, "irfe": {**C2F_TINY["irfe"], "refine_passes": 3}}))
    assert three.refine.passes == 3 and one.refine.passes == 1
    three.load_state_dict(one.state_dict(), strict=True)  # no new weights: one-pass files load
    looked: list[float] = []
    real_into_q = flow.into_q

    def spy(p, T):
        looked.append(float(T[0, 0, 3]))
        return real_into_q(p, T)

    fits = iter([0.7, 0.8, 0.9])  # the pose of each refine pass

    def fake_fit(head, tokens, p, q_hat, valid, normals):
        T = _shift(next(fits)).to(p.dtype).expand(p.shape[0], 4, 4)
        return matrix_to_dual_quat(T).float(), torch.ones(p.shape[:2]), T, None

    monkeypatch.setattr(flow, "into_q", spy)
    monkeypatch.setattr(flow, "fit_pose", fake_fit)
    stage = three.refine
    p = torch.zeros(1, 8, 3)
    q_points = torch.from_numpy(rng.normal(size=(1, 64, 3))).float()
    with torch.no_grad():
        dq, *_ = stage(torch.zeros(1, 8, 32), p, torch.zeros(1, 8, three.sa.out_dim), q_points,
                       torch.zeros(1, 64, three.sa.out_dim), _shift(0.5).float(), None)
    assert looked == pytest.approx([0.5, 0.7, 0.8])  # pass 1 looks from T1, pass 2 from pass 1's pose, ...
    np.testing.assert_allclose(dq.numpy(), matrix_to_dual_quat(_shift(0.9)).float().numpy(), atol=1e-6)
