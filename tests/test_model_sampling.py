"""FPS and ball query: reference against the definition, fast paths against the reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from eliot_lo.model import sampling as S


def _fps_definition(pts: np.ndarray, m: int) -> list[int]:
    """FPS written from its definition, in float64: start at 0, farthest next, first on ties;
    once no point is left at a positive distance, the picked order repeats cyclically."""
    n = len(pts)
    picked = [0]
    dist = np.full(n, np.inf)
    while len(picked) < min(m, n):
        dist = np.minimum(dist, ((pts - pts[picked[-1]]) ** 2).sum(1))
        if dist.max() == 0:
            break
        picked.append(int(np.argmax(dist)))
    return [picked[i % len(picked)] for i in range(m)]


def _padded(rng, n_distinct: int, n: int, batch: int = 1, first_copies: bool = False):
    """Clouds of ``n`` points with only ``n_distinct`` distinct ones (``prepare_scan``-like
    padding by random repeats); ``first_copies``: shuffled, so copies precede originals."""
    out = []
    for _ in range(batch):
        base = rng.normal(0, 10, (n_distinct, 3)).astype(np.float32)
        idx = np.concatenate([np.arange(n_distinct), rng.integers(0, n_distinct, n - n_distinct)])
        if first_copies:
            rng.shuffle(idx)
        out.append(base[idx])
    return torch.from_numpy(np.stack(out))


def _ball_definition(pts: np.ndarray, ctr: np.ndarray, r: float, k: int) -> np.ndarray:
    out = np.zeros((len(ctr), k), dtype=np.int64)
    for i, c in enumerate(ctr):
        hits = [j for j in range(len(pts)) if ((pts[j] - c) ** 2).sum() < r * r][:k]
        if hits:
            out[i] = hits + [hits[0]] * (k - len(hits))
    return out


@pytest.mark.parametrize("n,m", [(300, 32), (50, 50), (20, 64), (1, 4)])
def test_fps_reference_matches_definition(rng, n, m):
    pts = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    got = S.fps_reference(torch.from_numpy(pts)[None], m)[0].tolist()
    assert got == _fps_definition(pts.astype(np.float64), m)


@pytest.mark.parametrize("n,m", [(4000, 256), (700, 700), (100, 300)])
def test_fps_fast_equals_reference(rng, n, m):
    xyz = torch.from_numpy(rng.normal(0, 10, (3, n, 3)).astype(np.float32))
    ref = S.fps_reference(xyz, m)
    fast = S.farthest_point_sample(xyz, m, backend="auto")
    assert fast.shape == (3, m) and fast.dtype == torch.int64
    assert torch.equal(fast, ref)


@pytest.mark.parametrize(
    "n_distinct,n,m,shuffle", [(50, 2048, 128, False), (5, 64, 32, True), (300, 600, 256, True)]
)
def test_fps_duplicates_follow_one_rule_on_every_path(rng, n_distinct, n, m, shuffle):
    """Repeated points (ties at a positive distance, then an exhausted cloud): the
    definition, the reference (= the GPU path, device-agnostic) and fpsample agree."""
    xyz = _padded(rng, n_distinct, n, batch=2, first_copies=shuffle)
    ref = S.fps_reference(xyz, m)
    fast = S.farthest_point_sample(xyz, m, backend="auto")
    assert torch.equal(fast, ref)
    for b in range(2):
        assert ref[b].tolist() == _fps_definition(xyz[b].numpy().astype(np.float64), m)


def test_fps_exhausted_cloud_repeats_the_distinct_points_cyclically(rng):
    xyz = _padded(rng, 7, 100, first_copies=True)
    idx = S.farthest_point_sample(xyz, 30)[0]
    order = idx[:7].tolist()
    assert len({tuple(p) for p in xyz[0, order].tolist()}) == 7  # all distinct points first
    assert idx.tolist() == [order[i % 7] for i in range(30)]
    assert all(i == min(np.flatnonzero((xyz[0] == xyz[0, i]).all(1).numpy())) for i in order)


def test_fps_fast_resolves_exact_ties_to_the_lowest_index():
    """Distinct points at equal distances (fpsample alone would take the last one)."""
    pts = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]]
    xyz = torch.tensor(pts, dtype=torch.float32)[None]
    fast = S.farthest_point_sample(xyz, 4, backend="auto")
    assert torch.equal(fast, S.fps_reference(xyz, 4))
    assert fast[0].tolist() == _fps_definition(np.array(pts, dtype=np.float64), 4)


def test_fps_rows_exhausted_at_different_counts():
    """Batched reference: each row switches to its own cycle (no cross-row leakage)."""
    a = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 0, 0], [1, 0, 0], [0, 3, 0], [0, 3, 0]])
    b = torch.tensor([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 2], [0, 0, 2], [2, 0, 0]])
    xyz = torch.stack([a, b])
    ref = S.fps_reference(xyz, 9)
    assert ref[0].tolist() == [0, 4, 1] * 3
    assert ref[1].tolist() == [0, 1, 2, 3] * 2 + [0]
    assert torch.equal(S.farthest_point_sample(xyz, 9), ref)


def test_ball_query_reference_matches_definition(rng):
    pts = rng.uniform(-1, 1, (200, 3)).astype(np.float32)
    ctr = np.concatenate([pts[:10], [[5.0, 5.0, 5.0]]]).astype(np.float32)  # last: no hit
    got = S.ball_query_reference(torch.from_numpy(pts)[None], torch.from_numpy(ctr)[None], 0.4, 8)
    np.testing.assert_array_equal(got[0].numpy(), _ball_definition(pts, ctr, 0.4, 8))
    assert got[0, -1].tolist() == [0] * 8  # no hit -> index 0, as the CUDA op


#: the CPU ball query's paths: the compiled scan (numba) and the k-d tree
CPU_PATHS = ["jit", "kdtree"]


def _cpu_path(monkeypatch, path: str) -> None:
    """Make ``ball_query_multi`` take ``path`` on the CPU (skip where it is not available)."""
    if path == "jit" and not S.kernels.enabled():
        pytest.skip("needs numba (eliot-lo[fast])")
    if path == "kdtree":
        monkeypatch.setattr(S, "JIT_MAX_POINTS", -1)


@pytest.mark.parametrize("path", CPU_PATHS)
@pytest.mark.parametrize("n,m", [(5000, 128), (60, 60)])
def test_ball_query_fast_paths_equal_reference(rng, monkeypatch, path, n, m):
    _cpu_path(monkeypatch, path)
    xyz = torch.from_numpy(rng.uniform(-4, 4, (2, n, 3)).astype(np.float32))
    centers = S.gather_points(xyz, S.fps_reference(xyz, m))
    centers[1, :5] += 100.0  # no hit: index 0
    radii, ks = [0.5, 1.0, 2.0], [8, 32, 128]
    ref = [S.ball_query_reference(xyz, centers, r, k) for r, k in zip(radii, ks)]
    fast = S.ball_query_multi(xyz, centers, radii, ks, backend="auto")
    chunked = S._ball_query_chunked(xyz, centers, radii, ks, chunk=16)
    for a, b, c in zip(ref, fast, chunked):
        assert torch.equal(a, b)
        assert torch.equal(a, c)
    assert (ref[0][1, :5] == 0).all()


def test_ball_query_takes_the_compiled_path_within_its_size(monkeypatch):
    """The compiled scan serves clouds of up to JIT_MAX_POINTS points, the k-d tree larger ones."""
    if not S.kernels.enabled():
        pytest.skip("needs numba (eliot-lo[fast])")
    calls = []
    monkeypatch.setattr(S, "_ball_query_kdtree", lambda *a: calls.append("kdtree") or [])
    monkeypatch.setattr(S, "_ball_query_jit", lambda *a: calls.append("jit") or [])
    for n in (S.JIT_MAX_POINTS, S.JIT_MAX_POINTS + 1):
        S.ball_query_multi(torch.zeros(1, n, 3), torch.zeros(1, 4, 3), [1.0], [4])
    assert calls == ["jit", "kdtree"]


@pytest.mark.parametrize("path", CPU_PATHS)
@pytest.mark.parametrize("scale", [1.0, 80.0, 1000.0])
@pytest.mark.parametrize("radius", [0.05, 0.75, 3.0])
def test_ball_query_on_the_radius_equals_reference(rng, monkeypatch, path, scale, radius):
    """Points on the sphere of the radius (and one float step inside or outside), far from
    the origin: both CPU paths decide them by the reference's float32 test."""
    _cpu_path(monkeypatch, path)
    ctr = rng.uniform(-0.5, 0.5, (1, 100, 3)).astype(np.float32) * scale
    d = rng.normal(size=(1, 100, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    near = [ctr + (d * radius * f).astype(np.float32) for f in (1.0, 1.0 + 1e-7, 1.0 - 1e-7)]
    pts = np.concatenate(near + [rng.uniform(-0.5, 0.5, (1, 300, 3)).astype(np.float32) * scale], axis=1)
    pts = torch.from_numpy(pts[:, rng.permutation(pts.shape[1])])
    ctr = torch.from_numpy(ctr)
    for k in (2, 16):
        assert torch.equal(S.ball_query(pts, ctr, radius, k), S.ball_query_reference(pts, ctr, radius, k))


def test_ball_query_pads_with_first_hit(rng):
    xyz = torch.from_numpy(rng.uniform(-10, 10, (1, 40, 3)).astype(np.float32))
    idx = S.ball_query(xyz, xyz[:, :5], 0.01, 6)  # each ball holds only its centre
    assert idx[0].tolist() == [[i] * 6 for i in range(5)]


def test_knn_within_equals_a_knn_query_with_that_radius(rng):
    xyz = torch.from_numpy(rng.normal(0, 3, (2, 700, 3)).astype(np.float32))
    ctr = xyz[:, ::7].contiguous()
    shared = S.knn_query(xyz, ctr, 16)
    for k, r in [(8, 0.75), (16, 1.5), (4, 0.3)]:
        assert torch.equal(S.knn_within(xyz, ctr, shared, k, r), S.knn_query(xyz, ctr, k, r))


@pytest.mark.parametrize("tree", ["small_gicp", "scipy"])
def test_knn_query_matches_brute_force(rng, monkeypatch, tree):
    if tree == "small_gicp" and S._small_gicp is None:
        pytest.skip("needs small_gicp (eliot-lo[baselines])")
    if tree == "scipy":
        monkeypatch.setattr(S, "_small_gicp", None)
    xyz = torch.from_numpy(rng.normal(0, 3, (2, 900, 3)).astype(np.float32))
    ctr = torch.cat([xyz[:, ::9], xyz[:, :5] + 100.0], dim=1)  # the last 5: nothing within 1 m
    d2 = S.squared_distance(xyz[:, None], ctr[:, :, None])  # B x M x N
    d2v, want = d2.double().topk(12, dim=-1, largest=False)
    assert torch.equal(S.knn_query(xyz, ctr, 12), want)
    got = S.knn_query(xyz, ctr, 12, radius=1.0)
    near = torch.where(d2v < 1.0, want, want[..., :1])
    near[:, -5:] = 0  # no neighbour at all within the radius: index 0, as the ball query
    assert torch.equal(got, near)


@pytest.mark.skipif(S._fpsample is None, reason="needs fpsample (eliot-lo[fast])")
def test_bucket_fps_spreads_keypoints_like_exact_fps(rng):
    from scipy.spatial import cKDTree

    xyz = torch.from_numpy(rng.normal(0, 10, (2, 4096, 3)).astype(np.float32) * [1, 1, 0.1])
    idx = S.bucket_fps(xyz, 512)
    exact = S.farthest_point_sample(xyz, 512)
    assert idx.shape == (2, 512) and idx.dtype == torch.long
    for b in range(2):
        assert len(set(idx[b].tolist())) == 512 and int(idx[b].max()) < 4096
        pts = xyz[b].numpy()
        cover = cKDTree(pts[idx[b].numpy()]).query(pts)[0].max()
        cover_exact = cKDTree(pts[exact[b].numpy()]).query(pts)[0].max()
        assert cover < 1.15 * cover_exact  # a farthest-point sample, not a random one
        rand = cKDTree(pts[rng.choice(4096, 512, replace=False)]).query(pts)[0].max()
        assert cover < 0.8 * rand


def test_fps_sampler_setting_reaches_the_set_abstraction():
    from eliot_lo.model.config import SetAbstractionConfig
    from eliot_lo.model.pointnet2 import SetAbstractionMSG

    with pytest.raises(ValueError, match="fps"):
        SetAbstractionConfig(fps="quick")
    with pytest.raises(ValueError, match="fps sampler"):
        SetAbstractionMSG(8, [1.0], [4], [[8]], 0, fps="quick")
    xyz = torch.randn(1, 300, 3)
    sa = SetAbstractionMSG(64, [1.0], [4], [[8]], 0, fps="bucket")
    if S._fpsample is not None:
        assert torch.equal(sa.sample(xyz), S.bucket_fps(xyz, 64))
    sa_ref = SetAbstractionMSG(64, [1.0], [4], [[8]], 0, backend="reference", fps="bucket")
    assert torch.equal(sa_ref.sample(xyz), S.fps_reference(xyz, 64))  # reference: exact FPS
