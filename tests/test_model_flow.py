"""The correspondence variant of ELiOT: kNN flow embedding + weighted-Kabsch head."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from _helpers_model import rigid_pairs
from eliot_lo.core import geometry as G
from eliot_lo.errors import EliotError
from eliot_lo.model import build_model, load_model_config
from eliot_lo.model.flow import weighted_horn
from eliot_lo.model.geometry_torch import dual_quat_to_matrix, quat_to_matrix

FLOW_TINY = dict(
    input={"num_points": 512, "max_range": None},
    set_abstraction={"n_key": 64, "radii": [1.0, 2.0], "nsample": [8, 8]},
    irfe={"mode": "knn", "k": 16, "radius": 3.0, "mlp": [32, 32], "q_points": 256},
    transformer={"enc_layers": 1, "enc_dim": 32, "enc_heads": 2, "enc_ffn": 64,
                 "enc_dropout": 0.0, "dec_dim": 32, "dec_n_query": 32},
)  # fmt: skip


@pytest.fixture(scope="module")
def flow_model():
    torch.manual_seed(0)
    cfg = load_model_config("small_flow", **FLOW_TINY)
    return build_model(cfg)


def test_weighted_horn_recovers_a_motion_and_ignores_zero_weights(rng):
    src = torch.from_numpy(rng.normal(0, 10, (3, 200, 3)))
    q = torch.from_numpy(rng.normal(size=(3, 4)))
    q = q / q.norm(dim=-1, keepdim=True)
    R, t = quat_to_matrix(q), torch.from_numpy(rng.normal(size=(3, 3)))
    dst = src @ R.transpose(1, 2) + t[:, None]
    w = torch.from_numpy(rng.uniform(0.1, 1.0, (3, 200)))
    dst[:, :50] += 5.0  # outliers, given weight 0
    w[:, :50] = 0.0
    T = weighted_horn(src, dst, w)
    assert torch.allclose(T[:, :3, :3], R, atol=1e-9) and torch.allclose(T[:, :3, 3], t, atol=1e-9)


def test_flow_model_output_and_gradients(flow_model, rng):
    p, q, dq_gt, _ = rigid_pairs(rng, 2, 512)
    model = flow_model.train()
    out = model(p, q)
    assert out["dq"].shape == (2, 8) and out["q_hat"].shape == (2, 64, 3)
    assert torch.allclose(out["dq"][:, :4].norm(dim=-1), torch.ones(2), atol=1e-5)
    assert model.decoder is None and not hasattr(model, "query_proj")  # the Kabsch head reads the encoder
    loss = (out["dq"] - dq_gt).norm(dim=-1).mean() + (out["q_hat"] - p[..., :64, :3]).norm(dim=-1).mean()
    loss = loss + (out["dq_coarse"] - dq_gt).norm(dim=-1).mean()  # the first pass, supervised alike
    model.zero_grad()
    loss.backward()
    dead = [n for n, prm in model.named_parameters() if prm.grad is None or not torch.isfinite(prm.grad).all()
            or prm.grad.abs().sum() == 0]
    assert not dead, dead


def test_flow_cached_sequential_path_equals_uncached(flow_model, rng):
    p, q, _, _ = rigid_pairs(rng, 1, 512)
    model = flow_model.eval()
    with torch.no_grad():
        full = model(p, q)["dq"]
        cached = model.forward_features(model.encode(p), model.encode(q))["dq"]
    assert torch.allclose(full, cached, atol=1e-6)


def test_chunked_inference_equals_one_pass(flow_model, rng, monkeypatch):
    """Inference groups centres and flow keypoints a chunk at a time (for the cache; the
    array paths, without the compiled kernels): the result must be exactly that of one pass
    over all of them."""
    from eliot_lo.model import kernels

    monkeypatch.setattr(kernels, "enabled", lambda: False)
    p, q, _, _ = rigid_pairs(rng, 2, 512)
    model = flow_model.eval()
    flows = [m for m in model.modules() if type(m).__name__ == "FlowEmbedding"]
    assert len(flows) == 2 and all(m.chunk > 0 for m in flows) and model.sa.pool_chunk > 0
    with torch.no_grad():
        monkeypatch.setattr(model.sa, "pool_chunk", 0)
        for m in flows:
            monkeypatch.setattr(m, "chunk", 0)
        one = model(p, q)
        monkeypatch.setattr(model.sa, "pool_chunk", 40)  # 64 keypoints + 256 candidates: 8 chunks
        for m in flows:
            monkeypatch.setattr(m, "chunk", 24)  # 64 keypoints: chunks of 24, 24, 16
        chunked = model(p, q)
    for key in ("dq", "q_hat", "weights", "dq_coarse"):
        assert torch.equal(one[key], chunked[key]), key


@pytest.mark.parametrize("compiled", [True, False])
def test_inference_equals_the_training_computation(flow_model, rng, monkeypatch, compiled):
    """Without autograd the flow embedding splits its first layer, the pose fits run on their
    numpy twins (or the compiled kernels) and every layer works in place: the same pose as
    the differentiable path up to float rounding."""
    from eliot_lo.model import kernels

    if compiled and not kernels.enabled():
        pytest.skip("needs numba (eliot-lo[fast])")
    if not compiled:
        monkeypatch.setattr(kernels, "enabled", lambda: False)
    p, q, _, _ = rigid_pairs(rng, 2, 512)
    model = flow_model.eval()
    with torch.inference_mode():
        fast = model(p, q)
    with torch.enable_grad():
        slow = model(p, q)
    torch.testing.assert_close(fast["dq"], slow["dq"].detach(), atol=1e-5, rtol=0)
    torch.testing.assert_close(fast["q_hat"], slow["q_hat"].detach(), atol=1e-4, rtol=0)


def test_pose_fits_equal_their_numpy_twins(rng):
    from eliot_lo.core import fit
    from eliot_lo.model.flow import horn_fit, point_to_plane_step

    src = rng.normal(0, 10, (2, 300, 3))
    R = np.stack([G.axis_angle_to_matrix(v) for v in rng.normal(0, 0.1, (2, 3))])
    dst = src @ np.swapaxes(R, 1, 2) + rng.normal(0, 1, (2, 1, 3)) + rng.normal(0, 0.05, (2, 300, 3))
    w = rng.uniform(0, 1, (2, 300))
    n = rng.normal(size=(2, 300, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    args = [torch.from_numpy(a).requires_grad_() for a in (src, dst, w)]
    T, dq = horn_fit(*args)
    T_np, dq_np = fit.weighted_horn(src, dst, w)
    np.testing.assert_allclose(T.detach().numpy(), T_np, atol=1e-12)
    np.testing.assert_allclose(dq.detach().numpy(), dq_np, atol=1e-12)
    for point_weight in (0.0, 0.05):
        step = point_to_plane_step(T, args[0], args[1], torch.from_numpy(n), args[2], point_weight)
        np.testing.assert_allclose(step.detach().numpy(), fit.point_to_plane_step(T_np, src, dst, n, w, point_weight),
                                   atol=1e-12)  # fmt: skip
        grads = torch.autograd.grad(step.sum(), args, retain_graph=True)  # the torch formulas carry it
        assert all(torch.isfinite(g).all() and g.abs().sum() > 0 for g in grads)


def test_point_to_plane_steps_converge_to_the_motion(rng):
    from eliot_lo.core import fit

    src = rng.normal(0, 10, (1, 400, 3))
    T_true = G.make_se3(G.axis_angle_to_matrix(np.array([0.01, -0.02, 0.05])), np.array([1.0, -0.3, 0.1]))
    dst = src @ T_true[:3, :3].T + T_true[:3, 3]
    n = rng.normal(size=(1, 400, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    T = np.eye(4)[None]
    for _ in range(4):
        T = fit.point_to_plane_step(T, src, dst, n, np.ones((1, 400)), 0.05)
    np.testing.assert_allclose(T[0], T_true, atol=1e-9)
    np.testing.assert_allclose(fit.cross(src[0], n[0]), np.cross(src[0], n[0]), atol=1e-12)


def test_flow_model_fits_rigid_pairs(rng):
    """100 steps on 4 rigid pairs: the Kabsch pose comes within 2 cm (untrained: 18-35 cm)."""
    from eliot_lo.train.module import correspondence_loss
    from eliot_lo.model.losses import dual_quat_loss

    torch.manual_seed(0)
    model = build_model(load_model_config("small_flow", **FLOW_TINY)).train()
    p, q, dq_gt, T = rigid_pairs(rng, 4, 512)
    T_t = torch.from_numpy(T).float()
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    for _ in range(100):
        out = model(p, q)
        loss = dual_quat_loss(out["dq"], dq_gt, w_r=10.0)["loss"]
        loss = loss + correspondence_loss(out["q_hat"], out["keypoints_p"], out["valid"], T_t, 1.0)
        loss = loss + 0.5 * dual_quat_loss(out["dq_coarse"], dq_gt, w_r=10.0)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        T_pred = dual_quat_to_matrix(model(p, q)["dq"]).double().numpy()
    err = np.linalg.norm(T_pred[:, :3, 3] - T[:, :3, 3], axis=1)
    assert err.max() < 0.02, err


@pytest.mark.parametrize(
    ("over", "field"),
    [({"irfe": {"mode": "nearest"}}, "irfe.mode"), ({"head": {"kind": "svd"}}, "head.kind")],
)
def test_unknown_modes_name_the_field(over, field):
    with pytest.raises(EliotError, match=field):
        load_model_config("small", **over)


def test_kabsch_head_needs_the_knn_embedding():
    with pytest.raises(EliotError, match="kabsch.*knn"):
        load_model_config("small", head={"kind": "kabsch"})


def test_weights_of_another_irfe_mode_are_refused(tmp_path, flow_model):
    from eliot_lo.model.serialization import load_weights, save_weights

    other = load_model_config("small_flow", **{**FLOW_TINY, "irfe": {"mode": "fps_pairing"},
                                              "head": {"kind": "regression", "pn": [32, 64],
                                                       "fc": [64, 8]}})  # fmt: skip
    path = save_weights(flow_model, other, tmp_path / "w.safetensors")  # config lies about the mode
    with pytest.raises(EliotError, match="do not match the model config") as err:
        load_weights(path)
    assert "w.safetensors" in str(err.value)


def test_simulated_labels_register_the_scans(tmp_path):
    """The training labels are right: T_P_Q applied to Q's above-ground points brings them
    closer to P's points; its inverse moves them away."""
    from scipy.spatial import cKDTree

    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.sim import simulate_sequence
    from eliot_lo.sim.trajectory import load_trajectory

    try:
        traj = load_trajectory("07", frames=range(20, 23))
    except EliotError as exc:  # pragma: no cover - without the KITTI ground truth
        pytest.skip(str(exc))
    simulate_sequence(tmp_path, "07", *traj)
    seq = KittiSequence(tmp_path, "07")
    P, Q = seq[0][:, :3], seq[2][:, :3]
    T = G.relative(seq.gt_poses[0], seq.gt_poses[2])  # T_P_Q
    q = Q[Q[:, 2] > -1.2]
    tree = cKDTree(P)

    def mean_nn(T_a):
        return float(tree.query(G.transform_points(T_a, q))[0].mean())

    assert mean_nn(T) < 0.8 * mean_nn(np.eye(4)) and mean_nn(G.inverse(T)) > mean_nn(np.eye(4))


@pytest.mark.parametrize("compiled", [True, False])
def test_packed_flow_embedding_equals_the_padded_one(rng, monkeypatch, compiled):
    """Without autograd the flow MLP runs on the real candidates only (compiled kernels, or
    torch without them): keypoints with a full ball, a few hits (the rest padding) or none
    at all get the embedding, the soft match and the validity of the padded computation
    that training runs."""
    from eliot_lo.model import kernels
    from eliot_lo.model.flow import FlowEmbedding

    if compiled and not kernels.enabled():
        pytest.skip("needs numba (eliot-lo[fast])")
    if not compiled:
        monkeypatch.setattr(kernels, "enabled", lambda: False)

    torch.manual_seed(0)
    fe = FlowEmbedding(c=8, widths=[16, 16], k=8, radius=1.0).eval()
    q = torch.from_numpy(rng.uniform(-3, 3, (2, 200, 3)).astype(np.float32))
    p = q[:, :30] + torch.from_numpy(rng.normal(0, 0.3, (2, 30, 3)).astype(np.float32))
    p[:, 20:] += 50.0  # no candidate within the radius: not valid
    f, g = torch.randn(2, 30, 8), torch.randn(2, 200, 8)
    with torch.no_grad():
        e, q_hat, valid = fe(p, f, q, g)
    with torch.enable_grad():
        e_ref, q_hat_ref, valid_ref = fe(p, f, q, g)
    _, mask = fe.candidates(p, q)
    hits = mask.sum(-1)
    assert (hits == 8).any() and ((hits > 0) & (hits < 8)).any() and (hits == 0).any()
    assert torch.equal(valid, valid_ref) and torch.equal(valid, hits > 0)
    torch.testing.assert_close(e, e_ref.detach(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(q_hat, q_hat_ref.detach(), atol=1e-5, rtol=0)
    assert torch.equal(e[~valid], torch.zeros_like(e[~valid])) and torch.equal(q_hat[~valid], p[~valid])
