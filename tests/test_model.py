"""The ELiOT network: config, geometry twins, shapes, gradients, invariances, bad input,
preprocessing, losses, serialization and a tiny overfitting run."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from _helpers_model import rigid_pairs
from _helpers_street import street_cloud
from eliot_lo.core import geometry as G
from eliot_lo.errors import EliotError
from eliot_lo.model import (
    ELiOT, ModelConfig, ScanFeatures, build_model, load_model_config, pair_autocast,
)  # fmt: skip
from eliot_lo.model import geometry_torch as GT
from eliot_lo.model.losses import dual_quat_loss
from eliot_lo.model.preprocess import prepare_scan
from eliot_lo.model.serialization import load_weights, save_weights


# a very small network for fast tests (the `tiny` preset, smaller still)
SMALL = dict(
    input={"num_points": 256},
    set_abstraction={"n_key": 32, "nsample": [8, 8]},
    transformer={"dec_n_query": 32},
)


def small_cfg(**over) -> ModelConfig:
    merged = {k: dict(v) for k, v in SMALL.items()}
    for k, v in over.items():
        merged.setdefault(k, {}).update(v)
    return load_model_config("tiny", **merged)


@pytest.fixture
def small_model() -> ELiOT:
    torch.manual_seed(0)
    return build_model(small_cfg()).eval()


def _clouds(rng, b=2, n=256) -> tuple[torch.Tensor, torch.Tensor]:
    p = torch.from_numpy(np.stack([street_cloud(rng, n) for _ in range(b)]))
    q = torch.from_numpy(np.stack([street_cloud(rng, n) for _ in range(b)]))
    return p, q


# --------------------------------------------------------------------------- config


def test_kitti_preset_is_table_one():
    cfg = load_model_config("kitti")
    sa, pe, tr, hd = cfg.set_abstraction, cfg.pos_encoding, cfg.transformer, cfg.head
    assert sa.n_key == 1024 and sa.radii == [0.5, 1.0] and sa.nsample == [64, 64]
    assert sa.mlp == [[16, 16, 32], [16, 16, 32]] and cfg.feature_dim == 64
    assert pe.kind == "fourier" and pe.normalize and pe.gauss_scale == 1.0
    enc = (tr.enc_layers, tr.enc_dim, tr.enc_heads, tr.enc_ffn, tr.enc_dropout)
    dec = (tr.dec_layers, tr.dec_dim, tr.dec_heads, tr.dec_ffn, tr.dec_dropout)
    assert enc == (3, 256, 4, 16, 0.1) and dec == (3, 256, 2, 16, 0.1)
    assert tr.enc_activation == tr.dec_activation == "relu" and tr.dec_n_query == 1024
    assert hd.pn == [256, 512, 1024] and hd.fc == [1024, 512, 256, 8]
    assert cfg == ModelConfig(name="kitti")  # the defaults are Table I too


def test_config_errors_name_file_and_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nset_abstraction: {n_key: [\n")
    with pytest.raises(EliotError, match=r"bad\.yaml:\d+:"):
        load_model_config(bad)
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("set_abstraction:\n  radii: [0.5]\n")
    with pytest.raises(EliotError, match=r"wrong\.yaml.*set_abstraction"):
        load_model_config(wrong)
    with pytest.raises(EliotError, match="no model preset"):
        load_model_config("nope")
    cfg = load_model_config("tiny", head={"fc_norm": "ln"})
    assert cfg.head.fc_norm == "ln" and cfg.head.pn == [64, 128, 256]


# --------------------------------------------------------------------------- geometry twins


def test_geometry_torch_equals_numpy_core(rng):
    R = np.stack([G.axis_angle_to_matrix(v) for v in rng.normal(0, 1.5, (64, 3))])
    R[0] = G.rot_x(np.pi)  # 180 degrees: the hard case of matrix -> quaternion
    T = G.make_se3(R, rng.normal(0, 5, (64, 3)))
    Tt = torch.from_numpy(T)
    dq = G.matrix_to_dual_quat(T)
    np.testing.assert_allclose(GT.matrix_to_dual_quat(Tt).numpy(), dq, atol=1e-12)
    np.testing.assert_allclose(GT.dual_quat_to_matrix(torch.from_numpy(dq)).numpy(), T, atol=1e-12)
    raw = rng.normal(0, 1, (64, 8))
    got = GT.dual_quat_normalize(torch.from_numpy(raw)).numpy()
    np.testing.assert_allclose(got, G.dual_quat_normalize(raw), atol=1e-12)
    a, b = rng.normal(size=(2, 64, 8))
    np.testing.assert_allclose(
        GT.dual_quat_multiply(torch.from_numpy(a), torch.from_numpy(b)).numpy(),
        G.dual_quat_multiply(a, b), atol=1e-12,
    )  # fmt: skip
    got = GT.quat_to_matrix(torch.from_numpy(a[:, :4])).numpy()
    np.testing.assert_allclose(got, G.quat_to_matrix(a[:, :4]), atol=1e-12)
    np.testing.assert_allclose(
        GT.dual_quat_translation(torch.from_numpy(dq)).numpy(), T[:, :3, 3], atol=1e-12
    )


def test_geometry_torch_conversions_without_autograd_equal_the_torch_formulas(rng):
    """Inference on the CPU takes the numpy twins of the conversions; with autograd the torch
    formulas run: both give the same values, in the input's dtype."""
    R = np.stack([G.axis_angle_to_matrix(v) for v in rng.normal(0, 1.5, (16, 3))])
    R[0] = G.rot_z(np.pi)
    T = torch.from_numpy(G.make_se3(R, rng.normal(0, 5, (16, 3))))
    q = torch.from_numpy(rng.normal(size=(16, 4)))
    t = torch.from_numpy(rng.normal(size=(16, 3)))
    calls = [
        lambda: GT.quat_to_matrix(q), lambda: GT.matrix_to_quat(T), lambda: GT.matrix_to_dual_quat(T),
        lambda: GT.dual_quat_to_matrix(GT.matrix_to_dual_quat(T)),
        lambda: GT.quat_translation_to_dual_quat(GT.quat_normalize(q), t),
    ]  # fmt: skip
    for call in calls:
        with torch.enable_grad():
            formula = call()
        with torch.inference_mode():
            twin = call()
        assert twin.dtype == formula.dtype
        torch.testing.assert_close(twin, formula, atol=1e-12, rtol=0)
    with torch.inference_mode():
        assert GT.quat_to_matrix(q.float()).dtype == torch.float32


# --------------------------------------------------------------------------- network


def test_output_shapes_and_unit_dual_quaternion(small_model, rng):
    p, q = _clouds(rng, b=3)
    with torch.no_grad():
        out = small_model(p, q, return_attention=True)
    assert out["dq"].shape == (3, 8) and out["dq_raw"].shape == (3, 8)
    assert out["attention"].shape == (3, 32, 32)
    assert out["keypoints_p"].shape == (3, 32, 3) and out["keypoints_q"].shape == (3, 32, 3)
    torch.testing.assert_close(out["attention"].sum(-1), torch.ones(3, 32))
    dq = out["dq"]
    assert (dq[:, 0] >= 0).all()
    torch.testing.assert_close(dq[:, :4].norm(dim=-1), torch.ones(3))
    torch.testing.assert_close((dq[:, :4] * dq[:, 4:]).sum(-1), torch.zeros(3), atol=1e-6, rtol=0)
    # a negative real part of the raw head output is flipped to the canonical sign
    with torch.no_grad():
        small_model.head.mlp_fc[-1].bias[0] = -5.0
        dq2 = small_model(p, q)["dq"]
    assert (dq2[:, 0] >= 0).all()


def test_kitti_preset_builds_with_paper_shapes(rng):
    torch.manual_seed(0)
    model = build_model("kitti").eval()
    assert model.sa.out_dim == 64 and model.irfe_proj.in_features == 256
    assert len(model.encoder.layers) == 3 and len(model.decoder.layers) == 3
    assert model.encoder.layers[0].attn.heads == 4 and model.decoder.layers[0].cross_attn.heads == 2
    assert model.encoder.layers[0].ffn[0].out_features == 16
    assert 3.5e6 < sum(p.numel() for p in model.parameters()) < 4.5e6
    cloud = torch.from_numpy(street_cloud(rng, 1500))[None]
    with torch.no_grad():
        out = model(cloud, cloud, return_attention=True)
    assert out["dq"].shape == (1, 8) and out["attention"].shape == (1, 1024, 1024)
    assert torch.isfinite(out["dq"]).all()


def test_gradients_reach_every_parameter(rng):
    torch.manual_seed(0)
    model = build_model(small_cfg()).train()
    p, q, dq, _ = rigid_pairs(rng, 2, 256)
    loss = dual_quat_loss(model(p, q)["dq_raw"], dq)["loss"]
    loss.backward()
    missing = [
        n for n, w in model.named_parameters() if w.grad is None or not w.grad.abs().sum() > 0
    ]
    assert not missing, f"no gradient for {missing}"


def test_invariant_to_point_order(small_model, rng):
    """'hash' order: any permutation; 'as_given': permutations that keep point 0 first, on a
    cloud sparse enough that no ball holds more than nsample points."""
    p, q = _clouds(rng, b=2)
    perm = torch.from_numpy(rng.permutation(256))
    with torch.no_grad():
        a = small_model(p, q)["dq"]
        b = small_model(p[:, perm], q[:, torch.from_numpy(rng.permutation(256))])["dq"]
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    cfg = small_cfg(input={"point_order": "as_given"}, set_abstraction={"nsample": [256, 256]})
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    rest = 1 + torch.from_numpy(rng.permutation(255))
    keep0 = torch.cat([torch.zeros(1, dtype=torch.long), rest])
    with torch.no_grad():
        a = model(p, q)["dq"]
        b = model(p[:, keep0], q[:, keep0])["dq"]
        c = model(p[:, perm], q)["dq"]
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    assert not torch.allclose(a, c, atol=1e-6)  # FPS starting at index 0 sees the order


def test_reference_backend_gives_the_same_network_output(small_model, rng):
    p, q = _clouds(rng, b=2)
    # sparse scans padded by prepare_scan: repeated points (20 < n_key: exhausted; 100: ties)
    padded = torch.from_numpy(
        np.stack([prepare_scan(street_cloud(rng, n), 256, seed=n) for n in (20, 100)])
    )
    ref = build_model(small_cfg(set_abstraction={"backend": "reference"})).eval()
    ref.load_state_dict(small_model.state_dict())
    with torch.no_grad():
        for cloud in (p, padded):
            a, b = small_model.encode(cloud), ref.encode(cloud)
            assert torch.equal(a.index, b.index)
            torch.testing.assert_close(a.features, b.features, atol=0, rtol=0)


def test_cached_sequential_path_equals_uncached(small_model, rng):
    scans = torch.from_numpy(np.stack([street_cloud(rng, 256) for _ in range(4)]))
    with torch.no_grad():
        uncached = [small_model(scans[k : k + 1], scans[k + 1 : k + 2])["dq"] for k in range(3)]
        feats = [small_model.encode(scans[k]) for k in range(4)]  # one encode per frame
        cached = [small_model.forward_features(feats[k], feats[k + 1])["dq"] for k in range(3)]
    for a, b in zip(uncached, cached):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    assert feats[0].xyz.shape == (1, 32, 3) and feats[0].features.shape == (1, 32, 32)
    # keypoint index points back into the input scan
    torch.testing.assert_close(scans[0][feats[0].index[0], :3], feats[0].xyz[0])


# ------------------------------------------------- q_centres = "p_keypoints" (FlowNet3D)


@pytest.fixture
def pc_model() -> ELiOT:
    torch.manual_seed(0)
    return build_model(small_cfg(set_abstraction={"q_centres": "p_keypoints"})).eval()


def test_p_keypoints_cached_sequential_path_equals_uncached(pc_model, small_model, rng):
    scans = torch.from_numpy(np.stack([street_cloud(rng, 256) for _ in range(4)]))
    with torch.no_grad():
        uncached = [pc_model(scans[k : k + 1], scans[k + 1 : k + 2])["dq"] for k in range(3)]
        feats = [pc_model.encode(scans[k]) for k in range(4)]
        cached = [pc_model.forward_features(feats[k], feats[k + 1])["dq"] for k in range(3)]
        batched = pc_model.forward_features(
            ScanFeatures.cat(feats[:3]), ScanFeatures.cat(feats[1:]).detach().to("cpu")
        )["dq"]
        paper = [small_model.forward_features(*map(small_model.encode, scans[k : k + 2]))["dq"]
                 for k in range(3)]  # fmt: skip
    for a, b in zip(uncached, cached):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    torch.testing.assert_close(batched, torch.cat(cached), atol=1e-5, rtol=0)
    assert feats[0].points.shape == (1, 256, 4) and feats[0][0].points.shape == (1, 256, 4)
    assert small_model.encode(scans[0]).points is None  # the paper mode keeps no points
    # same weights (shapes and seeds), different pairing -> a different network output
    assert pc_model.state_dict().keys() == small_model.state_dict().keys()
    assert not torch.allclose(torch.cat(paper), torch.cat(cached), atol=1e-4)


def test_p_keypoints_groups_q_around_p_keypoints(pc_model, rng):
    """Q = P reordered plus far points (which change Q's own FPS keypoints but no ball around
    a p_i): g_i = f_i exactly; Q = P moved: the balls around p_i see other points."""
    cloud = torch.from_numpy(street_cloud(rng, 256))[None]
    far = torch.from_numpy(street_cloud(rng, 64))[None] + torch.tensor([100.0, 0, 0, 0])
    moved = cloud.clone()
    moved[..., 0] += 1.5
    with torch.no_grad():
        feat_p = pc_model.encode(cloud)
        q = torch.cat([far, cloud], dim=1)[:, torch.from_numpy(rng.permutation(320))]
        feat_q = pc_model.encode(q)
        pos, g = pc_model._q_features(feat_p, feat_q)
        _, g_moved = pc_model._q_features(feat_p, pc_model.encode(moved))
        shared = pc_model.sa.features_at(cloud[..., :3], cloud[..., 3:], feat_p.xyz)
    torch.testing.assert_close(g, feat_p.features, atol=1e-6, rtol=0)
    torch.testing.assert_close(shared, feat_p.features, atol=1e-6, rtol=0)
    assert torch.equal(pos, feat_p.pos)  # the gamma(q_i) slot holds gamma(p_i)
    assert not torch.allclose(feat_q.features, feat_p.features, atol=1e-3)  # Q's own differ
    assert not torch.allclose(g_moved, feat_p.features, atol=1e-3)


def test_p_keypoints_needs_q_points_and_trains(pc_model, small_model, rng):
    p, q = _clouds(rng, b=2)
    with torch.no_grad(), pytest.raises(EliotError, match="q_centres"):
        pc_model.forward_features(pc_model.encode(p), small_model.encode(q))
    with pytest.raises(EliotError, match="points"):
        ScanFeatures.cat([pc_model.encode(p), small_model.encode(q)])
    torch.manual_seed(0)
    model = build_model(small_cfg(set_abstraction={"q_centres": "p_keypoints"})).train()
    p, q, dq, _ = rigid_pairs(rng, 2, 256)
    dual_quat_loss(model(p, q)["dq_raw"], dq)["loss"].backward()
    missing = [
        n for n, w in model.named_parameters() if w.grad is None or not w.grad.abs().sum() > 0
    ]
    assert not missing, f"no gradient for {missing}"


def test_bad_input_is_defined(small_model, rng):
    tiny = torch.from_numpy(street_cloud(rng, 5))[None]  # fewer points than n_key and nsample
    with torch.no_grad():
        out = small_model(tiny, tiny)
    assert torch.isfinite(out["dq"]).all()
    one = torch.tensor([[[1.0, 2.0, 3.0, 0.5]]])
    with torch.no_grad():
        assert torch.isfinite(small_model(one, one)["dq"]).all()
    p, _ = _clouds(rng, b=1)
    nan = p.clone()
    nan[0, 7, 1] = float("nan")
    with pytest.raises(EliotError, match="NaN or Inf"):
        small_model(nan, p)
    inf = p.clone()
    inf[0, 3, 0] = float("inf")
    with pytest.raises(EliotError, match="NaN or Inf"):
        small_model.encode(inf)
    with pytest.raises(EliotError, match="empty"):
        small_model(torch.zeros(1, 0, 4), p)
    with pytest.raises(EliotError, match=r"\[B, N, 4\]"):
        small_model(p[..., :3], p)
    with pytest.raises(EliotError, match="batch sizes differ"):
        small_model(torch.cat([p, p]), p)
    build_model(small_cfg()).train()(p, p)  # layer norm in MLP_fc: batch size 1 trains
    train_bn = build_model(small_cfg(head={"fc_norm": "bn"})).train()
    with pytest.raises(EliotError, match="batch size 1"):
        train_bn(p, p)


def test_eval_batch_norm_folding_matches_module_stack(rng):
    torch.manual_seed(0)
    model = build_model(small_cfg()).train()
    p, q = _clouds(rng, b=2)
    for _ in range(3):  # move the running statistics away from their initial values
        model(p, q)
    model.eval()
    for mlp, c in [(model.sa.mlps[0], 4), (model.head.mlp_pn, 64)]:
        x = torch.randn(2, 7, 5, c)
        with torch.no_grad():
            torch.testing.assert_close(mlp(x), torch.nn.Sequential.forward(mlp, x))


@pytest.mark.parametrize(
    "over",
    [
        {"pos_encoding": {"kind": "nerf", "bounds": "scan"}},
        {"set_abstraction": {"q_centres": "p_keypoints"}, "input": {"point_order": "as_given"}},
        {"set_abstraction": {"normalize_xyz": True}, "head": {"fc_norm": "none", "pn_norm": "ln"}},
        {"transformer": {"dec_init": "zeros", "memory_pos": False, "enc_dim": 32,
                         "dec_n_query": 16}},  # fmt: skip
    ],
)
def test_documented_options_build_and_run(rng, over):
    model = build_model(small_cfg(**over)).eval()
    p, q = _clouds(rng, b=2)
    with torch.no_grad():
        out = model(p, q, return_attention=True)
    assert torch.isfinite(out["dq"]).all()
    assert out["attention"].shape == (2, model.n_query, 32)


def test_bf16_pair_autocast_is_close_to_fp32(small_model, rng):
    p, q = _clouds(rng, b=2)
    with torch.no_grad():
        ref = small_model(p, q)["dq"]
        feat_p, feat_q = small_model.encode(p), small_model.encode(q)
        with pair_autocast("cpu", "bf16"):
            out = small_model.forward_features(feat_p, feat_q)["dq"]
    assert out.dtype == torch.float32
    torch.testing.assert_close(out[:, :4].norm(dim=-1), torch.ones(2))
    torch.testing.assert_close(out, ref, atol=2e-3, rtol=0)
    with pytest.raises(EliotError, match="precision"):
        pair_autocast("cpu", "fp8")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_gpu_path_equals_cpu(small_model, rng):
    from eliot_lo.model import sampling as S

    xyz = torch.from_numpy(rng.uniform(-4, 4, (2, 3000, 3)).astype(np.float32))
    idx = S.farthest_point_sample(xyz, 128)
    assert torch.equal(S.farthest_point_sample(xyz.cuda(), 128).cpu(), idx)
    centers = S.gather_points(xyz, idx)
    for a, b in zip(
        S.ball_query_multi(xyz, centers, [0.5, 1.0], [16, 64]),
        S.ball_query_multi(xyz.cuda(), centers.cuda(), [0.5, 1.0], [16, 64]),
    ):
        assert torch.equal(a, b.cpu())
    base = torch.from_numpy(rng.uniform(-4, 4, (2, 60, 3)).astype(np.float32))
    dup = base[:, torch.from_numpy(rng.integers(0, 60, 3000))]  # repeats, exhausted at 128
    idx = S.farthest_point_sample(dup, 128)
    assert torch.equal(S.farthest_point_sample(dup.cuda(), 128).cpu(), idx)
    p, q = _clouds(rng, b=2)
    with torch.no_grad():
        ref = small_model(p, q)["dq"]
        gpu = small_model.cuda()(p.cuda(), q.cuda())["dq"].cpu()
    torch.testing.assert_close(gpu, ref, atol=1e-4, rtol=0)


# --------------------------------------------------------------------------- preprocessing


def test_prepare_scan(rng):
    pts = street_cloud(rng, 1000)
    pts[:10, 0] = np.nan
    pts[10:20, 2] = np.inf
    out = prepare_scan(pts, 500, seed=0)
    assert out.shape == (500, 4) and out.dtype == np.float32 and np.isfinite(out).all()
    assert len(np.unique(out, axis=0)) == 500  # without replacement
    np.testing.assert_array_equal(out, prepare_scan(pts, 500, seed=0))
    up = prepare_scan(pts, 3000, seed=1)  # with replacement: every finite point kept
    assert up.shape == (3000, 4) and len(np.unique(up, axis=0)) == 980
    r = np.linalg.norm(prepare_scan(pts, 200, min_range=3.0, max_range=8.0, seed=0)[:, :3], axis=1)
    assert (r >= 3.0 - 1e-5).all() and (r <= 8.0 + 1e-5).all()
    t = prepare_scan(torch.from_numpy(pts[:, :3].copy()), 64, seed=0)  # torch, 3 columns
    assert isinstance(t, torch.Tensor) and t.shape == (64, 4) and (t[:, 3] == 0).all()
    with pytest.raises(EliotError, match=r"empty scan after preprocessing \(5 points in, all are"):
        prepare_scan(np.full((5, 4), np.nan, np.float32), 10)
    for empty in (np.zeros((0, 4), np.float32), torch.zeros(0, 3)):
        with pytest.raises(EliotError, match=r"^empty scan \(0 points\)$"):
            prepare_scan(empty, 10)
    with pytest.raises(EliotError, match="range crop"):
        prepare_scan(pts, 10, max_range=1e-3)
    with pytest.raises(EliotError, match=r"\(N, 4\)"):
        prepare_scan(np.zeros(12, np.float32), 10)


def test_ground_aware_budget(rng):
    """ground_share caps the share of points below ground_z; the rest comes from above."""
    pts = street_cloud(rng, 4000)  # half of it ground at z = -1.7
    low = pts[:, 2] < -1.2
    out = prepare_scan(pts, 1000, seed=0, ground_share=0.2)
    assert len(np.unique(out, axis=0)) == 1000
    assert (out[:, 2] < -1.2).sum() == 200  # 800 of the ~2000 points above fill the rest
    scarce = prepare_scan(np.concatenate([pts[low], pts[~low][:100]]), 1000, seed=0, ground_share=0.2)
    assert (scarce[:, 2] >= -1.2).sum() == 100  # every point above, ground fills the budget
    plain = prepare_scan(pts, 1000, seed=0)
    assert 0.4 < (plain[:, 2] < -1.2).mean() < 0.6  # a uniform draw keeps the cloud's share
    np.testing.assert_array_equal(plain, prepare_scan(pts, 1000, seed=0, ground_share=None))


# --------------------------------------------------------------------------- losses


def test_dual_quat_normalize_guards_a_zero_real_part(rng):
    """|qr| < eps -> identity in torch as in numpy; finite gradients; a finite loss."""
    raw = rng.normal(0, 1, (5, 8))
    raw[0, :4] = 0.0
    raw[1, :4] = [1e-9, 0.0, -1e-9, 0.0]
    raw[2, :4] = [0.0, 0.0, 3e-6, 0.0]  # above the guard
    x = torch.from_numpy(raw).requires_grad_(True)
    out = GT.dual_quat_normalize(x)
    np.testing.assert_allclose(out.detach().numpy(), G.dual_quat_normalize(raw), atol=1e-12)
    np.testing.assert_allclose(out[:2].detach().numpy(), np.eye(8)[[0, 0]], atol=0)
    torch.testing.assert_close(out[:, :4].norm(dim=-1), torch.ones(5, dtype=torch.float64))
    out.square().sum().backward()
    assert torch.isfinite(x.grad).all() and (x.grad[:2] == 0).all()
    keep = [0, 1, 3, 4]  # the guarded rows and two ordinary ones
    gt = torch.from_numpy(G.matrix_to_dual_quat(np.eye(4)[None].repeat(4, 0))).float()
    pred = torch.from_numpy(raw[keep]).float().requires_grad_(True)
    loss = dual_quat_loss(pred, gt)["loss"]
    loss.backward()
    assert float(loss.detach()) < 10.0 and torch.isfinite(pred.grad).all()


def test_dual_quat_loss(rng):
    T = np.stack([G.make_se3(G.rot_z(a), rng.normal(0, 1, 3)) for a in rng.uniform(-1, 1, 4)])
    dq = torch.from_numpy(G.matrix_to_dual_quat(T))
    zero = dual_quat_loss(dq, dq)
    assert float(zero["loss"]) < 1e-12
    assert float(dual_quat_loss(-dq, dq)["loss"]) < 1e-12  # q and -q are the same motion
    assert float(dual_quat_loss(3.0 * dq, dq)["loss"]) < 1e-12  # the real part is normalised
    shifted = torch.from_numpy(G.matrix_to_dual_quat(T @ G.make_se3(t=[0.2, 0.0, 0.0])))
    out = dual_quat_loss(shifted, dq, w_d=2.0, w_r=0.5)
    assert float(out["l_r"]) < 1e-12
    np.testing.assert_allclose(float(out["l_d"]), 0.1, rtol=1e-9)  # |qd| change = |t| / 2
    np.testing.assert_allclose(float(out["loss"]), 0.2, rtol=1e-9)
    with pytest.raises(EliotError, match="dual_quat_loss"):
        dual_quat_loss(dq[:, :4], dq)


# --------------------------------------------------------------------------- serialization


def test_weights_round_trip(tmp_path, small_model, rng):
    path = save_weights(small_model, small_model.config, tmp_path / "m.safetensors")
    loaded = load_weights(path)
    assert loaded.config == small_model.config and not loaded.training
    p, q = _clouds(rng, b=2)
    with torch.no_grad():
        torch.testing.assert_close(loaded(p, q)["dq"], small_model(p, q)["dq"], atol=0, rtol=0)
    assert [f.name for f in tmp_path.iterdir()] == ["m.safetensors"]
    from eliot_lo.io.atomic import current_umask

    assert path.stat().st_mode & 0o777 == 0o666 & ~current_umask()  # not safetensors' 0600


def test_weights_mismatch_names_the_file(tmp_path, small_model):
    from safetensors.torch import save_file

    other = small_cfg(set_abstraction={"mlp": [[8, 8, 8], [8, 8, 8]]})
    state = {k: v.contiguous() for k, v in small_model.state_dict().items()}
    bad = tmp_path / "bad.safetensors"
    save_file(state, str(bad), metadata={"eliot_config": other.model_dump_json()})
    with pytest.raises(EliotError, match=r"bad\.safetensors.*shape mismatch"):
        load_weights(bad)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file at all")
    with pytest.raises(EliotError, match="junk.safetensors"):
        load_weights(junk)
    plain = tmp_path / "plain.safetensors"
    save_file(state, str(plain))
    with pytest.raises(EliotError, match="plain.safetensors.*no ELiOT model config"):
        load_weights(plain)


def test_weights_with_invalid_config_metadata_name_file_and_field(tmp_path, small_model):
    import json

    from safetensors.torch import save_file

    state = {k: v.contiguous() for k, v in small_model.state_dict().items()}
    data = small_model.config.model_dump(mode="json")
    data["set_abstraction"]["n_key"] = "many"
    bad = tmp_path / "badcfg.safetensors"
    save_file(state, str(bad), metadata={"eliot_config": json.dumps(data)})
    with pytest.raises(EliotError) as err:
        load_weights(bad)
    msg = str(err.value)
    assert msg.startswith(f"{bad}: invalid model config in the metadata: set_abstraction.n_key: ")
    assert "\n" not in msg and "validation error" not in msg
    notjson = tmp_path / "notjson.safetensors"
    save_file(state, str(notjson), metadata={"eliot_config": "{n_key: 3"})
    with pytest.raises(EliotError, match=r"notjson\.safetensors: model config .* is not JSON"):
        load_weights(notjson)


def test_weights_that_would_crash_inference_are_refused_at_load(tmp_path, small_model):
    import json

    from safetensors.torch import save_file

    state = {k: v.contiguous() for k, v in small_model.state_dict().items()}
    nan = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in state.items()}
    path = tmp_path / "nan.safetensors"
    save_file(nan, str(path), metadata={"eliot_config": small_model.config.model_dump_json()})
    with pytest.raises(EliotError, match=r"nan\.safetensors: \d+ tensor\(s\) with NaN / Inf values"):
        load_weights(path)
    for section, key, value in (("input", "num_points", 10**12), ("set_abstraction", "n_key", 10**9)):
        data = small_model.config.model_dump(mode="json")
        data[section][key] = value
        path = tmp_path / f"{key}.safetensors"
        save_file(state, str(path), metadata={"eliot_config": json.dumps(data)})
        with pytest.raises(EliotError, match=rf"{section}\.{key} = {value} is above 1048576"):
            load_weights(path)


# --------------------------------------------------------------------------- learning


def _overfit(rng, pairs: int, num_points: int, n_key: int, steps: int) -> tuple[float, ...]:
    """Train ``tiny`` on rigid pairs; (initial loss, final loss, max translation error in m)."""
    torch.manual_seed(0)
    cfg = load_model_config(
        "tiny",
        input={"num_points": num_points},
        set_abstraction={"n_key": n_key},
        transformer={"dec_n_query": n_key},
    )
    model = build_model(cfg)
    p, q, dq, T = rigid_pairs(rng, pairs, num_points)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps, pct_start=0.1)
    model.eval()
    with torch.no_grad():
        loss0 = float(dual_quat_loss(model(p, q)["dq"], dq)["loss"])
    model.train()
    for _ in range(steps):
        loss = dual_quat_loss(model(p, q)["dq_raw"], dq)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    model.eval()
    with torch.no_grad():
        out = model(p, q)["dq"]
    t_err = (GT.dual_quat_translation(out.double()) - torch.from_numpy(T[:, :3, 3])).norm(dim=-1)
    return loss0, float(dual_quat_loss(out, dq)["loss"]), float(t_err.max())


def test_tiny_model_overfits_eight_pairs(rng):
    """8 pairs of one cloud moved rigidly (up to 1 m, 0.1 rad): loss down >= 10x, < 5 cm."""
    loss0, loss, t_err = _overfit(rng, pairs=8, num_points=256, n_key=32, steps=100)
    assert loss < loss0 / 10
    assert t_err < 0.05


@pytest.mark.slow  # ~17 s: the test above holds the same overfit at 256 points in ~3 s
def test_tiny_preset_overfits_eight_pairs_at_1024_points(rng):
    loss0, loss, t_err = _overfit(rng, pairs=8, num_points=1024, n_key=64, steps=300)
    assert loss < loss0 / 10
    assert t_err < 0.05
