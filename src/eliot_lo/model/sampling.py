"""Farthest point sampling and ball query, as the PointNet++ CUDA ops define them.

Definitions (Qi et al., "PointNet++", NeurIPS 2017; the ``pointnet2`` ops used by 3DETR):

* **FPS** starts at index 0, then repeatedly takes the point whose squared distance to the
  picked set is largest, the *lowest index* on ties (so of several copies of one point the
  first is taken). Unlike the CUDA op, points near the origin are *not* skipped
  (``prepare_scan`` crops such points when asked).
* **Exhausted clouds.** Once every distinct point is picked (the largest remaining distance
  is 0: the cloud has fewer distinct points ``D`` than requested ``M``, e.g. a sparse or
  cropped scan that ``prepare_scan`` padded with repeats), the picked order is repeated
  cyclically: ``idx[i] = order[i % D]``. This covers ``N < M`` as well, and gives every
  distinct point the same multiplicity (+-1) among the keypoints instead of piling all the
  surplus keypoints onto point 0 (what a bare ``argmax`` of all-zero distances repeats).
  The rule is part of the definition, identical on every backend. It costs nothing to
  detect: after the first pick, index 0 (distance 0 to the picked set) can only come out
  of the ``argmax`` when all remaining distances are 0, so ``D`` is the position of the
  first later 0 (:func:`_repeat_exhausted`).
* **Ball query** returns, for every centre, the first ``nsample`` point indices in index
  order whose squared distance is strictly below ``radius**2``; rows with fewer hits are
  padded with their first hit. A centre with no hit at all (impossible when the centres
  are points of the cloud, as in the model) gets index 0, as the CUDA op leaves it.

Squared distances are computed everywhere with the same float32 expression
``(dx*dx + dy*dy) + dz*dz`` (:func:`squared_distance`), so the fast paths below return
*exactly* the reference indices, not merely close ones.

Backends (``backend="auto"`` picks by device, ``"reference"`` forces the brute force):

* reference: all-pairs torch tensors (``fps_reference``, ``ball_query_reference``).
* CPU: FPS by ``fpsample.fps_sampling`` (the vanilla algorithm in C++) run on the
  *reversed* cloud from its last point (see below), ball query by a compiled scan of the
  points in index order (:mod:`eliot_lo.model.kernels`, with numba; clouds of up to
  :data:`JIT_MAX_POINTS`), else by a ``scipy.spatial.cKDTree`` superset search re-filtered
  with the float32 expression.
* GPU: FPS as the batched reference loop (one vector update per keypoint, ~10 small
  kernels each), ball query chunked over centres with ``topk`` on candidate indices. The
  distances use the difference form, not ``torch.cdist`` (whose ``|a|^2 + |b|^2 - 2ab``
  expansion is not bit-equal to it and loses precision at 80 m ranges).

fpsample (1.0) was checked against the reference: ``fps_sampling`` computes the same float32
distance and the same sequence of maxima, but resolves ties to the *last* index
(``dist >= max`` in its scan), which matters as soon as points repeat (the copies tie at a
positive distance) or the cloud is exhausted. Running it on ``xyz[::-1]`` from
``start_idx=N-1`` and mapping back with ``N - 1 - i`` turns "last" into "lowest original
index" at the cost of one copy, so the fast path returns exactly the reference indices,
ties included. ``fps_npdu_sampling`` / ``fps_npdu_kdtree_sampling`` (windowed
approximations, differing from the third point on) and ``bucket_fps_kdtree_sampling`` /
``bucket_fps_kdline_sampling`` (a different sample, not even starting at ``start_idx``) do
not match, so they are not used.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from eliot_lo.model import kernels

__all__ = [
    "squared_distance",
    "squared_norm",
    "fps_reference",
    "farthest_point_sample",
    "bucket_fps",
    "ball_query_reference",
    "ball_query",
    "ball_query_multi",
    "gather_points",
    "knn_query",
    "knn_within",
]

try:  # optional fast FPS on CPU (eliot-lo[fast])
    import fpsample as _fpsample
except ImportError:  # pragma: no cover - exercised only without the extra
    _fpsample = None

try:  # optional faster k-d tree on CPU (eliot-lo[baselines])
    import small_gicp as _small_gicp
except ImportError:  # pragma: no cover - exercised only without the extra
    _small_gicp = None


def squared_distance(a: Tensor, b: Tensor) -> Tensor:
    """``|a - b|^2`` over the last axis (size 3) as ``(dx*dx + dy*dy) + dz*dz`` (broadcasts)."""
    return squared_norm(a - b)


def squared_norm(d: Tensor) -> Tensor:
    """``|d|^2`` over the last axis (size 3) in :func:`squared_distance`'s exact expression."""
    return (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]


def _squared_distance_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = a - b
    return (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]


def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """``x [B, N, C]``, ``idx [B, ...]`` (int64) -> ``[B, ..., C]``.

    One ``index_select`` of rows of the flattened ``[B * N, C]`` table: on CPU about 2.7x
    faster than ``gather`` along dim 1 with an index expanded over ``C`` (measured on a
    ``[1, 1024, 64]`` table with ``[1, 512, 32]`` indices), the same values and gradient.
    """
    B, N, C = x.shape
    flat = idx.reshape(B, -1)
    if B > 1:
        flat = flat + (torch.arange(B, device=idx.device) * N)[:, None]
    rows = x.reshape(B * N, C).index_select(0, flat.reshape(-1))
    return rows.reshape(idx.shape + (C,))


def _repeat_exhausted(order: Tensor, m: int) -> Tensor:
    """FPS picks ``order [B, k]`` (reference tie rule) -> ``[B, m]`` by the exhaustion rule.

    ``D`` (distinct points picked) is the position of the first 0 after position 0, else
    ``k``; the first ``D`` picks are repeated cyclically to length ``m``. No host sync.
    """
    k = order.shape[-1]
    if k == 1:
        return order.expand(-1, m).contiguous()
    zero = order[:, 1:] == 0
    first_zero = zero.to(torch.int32).argmax(dim=-1).to(torch.long) + 1  # first 0, else 1
    d = torch.where(zero.any(dim=-1), first_zero, torch.full_like(first_zero, k))
    src = torch.arange(m, device=order.device)[None, :] % d[:, None]
    return order.gather(1, src)


# --------------------------------------------------------------------------- FPS


@torch.no_grad()
def fps_reference(xyz: Tensor, m: int) -> Tensor:
    """Farthest point sampling, brute force: ``xyz [B, N, 3]`` -> indices ``[B, m]`` int64."""
    B, N, _ = xyz.shape
    k = min(m, N)
    idx = torch.zeros(B, k, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    for i in range(k):
        idx[:, i] = far
        centre = xyz[rows, far]  # B x 3
        dist = torch.minimum(dist, squared_distance(xyz, centre[:, None, :]))
        far = dist.argmax(dim=-1)  # first index on ties; 0 once the cloud is exhausted
    return _repeat_exhausted(idx, m)


def _fps_cpu(xyz: Tensor, m: int) -> Tensor:
    """fpsample on the reversed cloud (its ties go to the last index, ours to the first)."""
    pts = xyz.detach().to(torch.float32).numpy()
    B, N, _ = pts.shape
    k = min(m, N)
    out = np.zeros((B, k), dtype=np.int64)
    if k > 1:
        for b in range(B):
            rev = np.ascontiguousarray(pts[b, ::-1])
            out[b] = (N - 1) - _fpsample.fps_sampling(rev, k, start_idx=N - 1).astype(np.int64)
    return _repeat_exhausted(torch.from_numpy(out), m)


def farthest_point_sample(xyz: Tensor, m: int, backend: str = "auto") -> Tensor:
    """FPS indices ``[B, m]`` (see the module docstring); ``backend`` 'auto' or 'reference'."""
    if xyz.shape[1] == 0:
        raise ValueError("farthest_point_sample: empty point cloud")
    if (
        backend == "auto"
        and xyz.device.type == "cpu"
        and _fpsample is not None
        and xyz.dtype == torch.float32
    ):
        return _fps_cpu(xyz, m)
    return fps_reference(xyz, m)


def bucket_fps(xyz: Tensor, m: int) -> Tensor:
    """A farthest-point sample ``[B, m]`` by the QuickFPS bucket algorithm on CPU
    (``fpsample.bucket_fps_kdline_sampling``, kd-tree height 5), else exact FPS.

    Not the indices of :func:`farthest_point_sample` and not in its order: the same spread
    (see ``SetAbstractionConfig.fps``) at about a third of the time for 512 of 4096 points.
    A cloud with fewer distinct points than ``m`` gets repeated indices, as fpsample returns
    them.
    """
    if xyz.shape[1] == 0:
        raise ValueError("bucket_fps: empty point cloud")
    if xyz.device.type != "cpu" or _fpsample is None or xyz.shape[1] <= m:
        return farthest_point_sample(xyz, m)
    pts = xyz.detach().to(torch.float32).numpy()
    out = np.stack([
        _fpsample.bucket_fps_kdline_sampling(np.ascontiguousarray(pts[b]), m, h=5, start_idx=0)
        for b in range(pts.shape[0])
    ]).astype(np.int64)  # fmt: skip
    return torch.from_numpy(out)


# --------------------------------------------------------------------------- ball query


def _r2(radius: float) -> np.float32:
    return np.float32(radius) * np.float32(radius)


def _pad_first(first: Tensor, n: int, nsample: int) -> Tensor:
    """``first [.., k]`` sorted candidate indices (``n`` = no hit) -> padded ``[.., nsample]``."""
    if first.shape[-1] < nsample:
        pad = first.new_full(first.shape[:-1] + (nsample - first.shape[-1],), n)
        first = torch.cat([first, pad], dim=-1)
    hit0 = first[..., :1]
    hit0 = torch.where(hit0 == n, torch.zeros_like(hit0), hit0)
    return torch.where(first == n, hit0, first)


@torch.no_grad()
def ball_query_reference(xyz: Tensor, centers: Tensor, radius: float, nsample: int) -> Tensor:
    """Brute-force ball query: ``xyz [B, N, 3]``, ``centers [B, M, 3]`` -> ``[B, M, nsample]``."""
    N = xyz.shape[1]
    d2 = squared_distance(xyz[:, None, :, :], centers[:, :, None, :])  # B x M x N
    inside = d2 < torch.tensor(_r2(radius), dtype=d2.dtype, device=d2.device)
    ar = torch.arange(N, device=xyz.device)
    cand = torch.where(inside, ar, N)
    first = cand.sort(dim=-1).values[..., : min(nsample, N)]
    return _pad_first(first, N, nsample)


def _ball_query_chunked(
    xyz: Tensor, centers: Tensor, radii: Sequence[float], nsamples: Sequence[int], chunk: int
) -> list[Tensor]:
    """All radii from one distance computation per chunk of centres (``topk`` selection)."""
    B, N, _ = xyz.shape
    M = centers.shape[1]
    ar = torch.arange(N, device=xyz.device)
    outs: list[list[Tensor]] = [[] for _ in radii]
    for s in range(0, M, chunk):
        d2 = squared_distance(xyz[:, None, :, :], centers[:, s : s + chunk, None, :])
        for j, (r, k) in enumerate(zip(radii, nsamples)):
            inside = d2 < torch.tensor(_r2(r), dtype=d2.dtype, device=d2.device)
            cand = torch.where(inside, ar, N)
            first = cand.topk(min(k, N), dim=-1, largest=False, sorted=True).values
            outs[j].append(_pad_first(first, N, k))
    return [torch.cat(o, dim=1) for o in outs]


#: the compiled scan (:mod:`eliot_lo.model.kernels`) serves CPU ball queries in clouds of up
#: to this many points: it was faster than the k-d tree path at every size measured (1024-16384
#: points, 1024 centres, radii 0.5-6 m; 1.1-1.7x at 0.5-1 m, 4-70x at 3-6 m;
#: ``benchmarks/bench_kernels.py``), and its cost grows with the points times the centres
JIT_MAX_POINTS = 16384


def _ball_query_jit(xyz: Tensor, centers: Tensor, radii: Sequence[float], nsamples: Sequence[int]) -> list[Tensor]:
    """The compiled first-hits scan (:func:`eliot_lo.model.kernels.ball_query_first`), per
    scan of the batch and radius."""
    pts_all = xyz.detach().numpy()
    ctr_all = centers.detach().to(torch.float32).numpy()
    return [
        torch.from_numpy(np.stack([kernels.ball_query_first(p, c, r, k) for p, c in zip(pts_all, ctr_all)]))
        for r, k in zip(radii, nsamples)
    ]


def _ball_query_kdtree(
    xyz: Tensor, centers: Tensor, radii: Sequence[float], nsamples: Sequence[int]
) -> list[Tensor]:
    """k-d tree superset search at the largest radius, then the exact float32 filter."""
    from scipy.spatial import cKDTree

    pts_all = xyz.detach().to(torch.float32).numpy()
    ctr_all = centers.detach().to(torch.float32).numpy()
    # float32 rounding of a distance: ~1e-7 of it, plus that of the coordinate differences
    # (an ulp of the largest coordinate, ~1.2e-7 of it); the tolerances of _ball_rows are 8x that
    scale = max(1.0, float(np.abs(pts_all).max(initial=0.0)), float(np.abs(ctr_all).max(initial=0.0)))
    rows = [_ball_rows(cKDTree(pts), pts, ctr, radii, nsamples, scale) for pts, ctr in zip(pts_all, ctr_all)]
    return [torch.from_numpy(np.stack(per_radius)) for per_radius in zip(*rows)]


def _ball_rows(tree, pts: np.ndarray, ctr: np.ndarray, radii: Sequence[float], nsamples: Sequence[int],
               scale: float) -> list[np.ndarray]:  # fmt: skip
    """The ball query of centres ``ctr (M, 3)`` in the points ``pts (N, 3)`` of the k-d tree
    ``tree`` -> one ``(M, nsample_j)`` array per radius (coordinates up to ``scale``)."""
    from scipy.spatial import cKDTree

    N, M = len(pts), len(ctr)
    r_search = max(radii) * (1.0 + 1e-4) + 2e-6 * scale  # float64 search, superset of the float32 test
    # all (centre, point) pairs within r_search as flat arrays (no per-centre Python lists:
    # ~40 % faster than query_ball_point for 512 centres) with their float64 distances
    pairs = cKDTree(ctr).sparse_distance_matrix(tree, r_search, output_type="ndarray")
    i_all, j_all, dist = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64), pairs["v"]
    outs = []
    for r, k in zip(radii, nsamples):
        # the float32 test decides only near the radius, within its rounding (x8): inside or
        # outside is certain from the float64 distance everywhere else
        tol = 1e-6 * r + 1e-6 * scale
        keep = dist < r - tol
        band = np.flatnonzero(~keep & (dist < r + tol))
        if len(band):
            keep[band] = _squared_distance_np(pts[j_all[band]], ctr[i_all[band]]) < _r2(r)
        key = np.sort(i_all[keep] * N + j_all[keep])  # by centre, then by point index
        rw = key // N
        f = key - rw * N
        n_in = np.bincount(rw, minlength=M)
        start = np.concatenate([[0], np.cumsum(n_in)[:-1]])
        rank = np.arange(len(f)) - start[rw]
        sel = rank < k
        out = np.full((M, k), -1, dtype=np.int64)
        out[rw[sel], rank[sel]] = f[sel]
        first = np.where(out[:, :1] < 0, 0, out[:, :1])
        outs.append(np.where(out < 0, first, out))
    return outs


@torch.no_grad()
def ball_query_multi(
    xyz: Tensor,
    centers: Tensor,
    radii: Sequence[float],
    nsamples: Sequence[int],
    backend: str = "auto",
    chunk: int | None = None,
) -> list[Tensor]:
    """Ball query for several radii at once -> one ``[B, M, nsample_j]`` int64 per radius.

    ``chunk``: centres per step of the tensor path (default: about 2^26 distance-tensor
    elements, ~256 MiB of float32 temporaries).
    """
    if backend == "reference":
        return [ball_query_reference(xyz, centers, r, k) for r, k in zip(radii, nsamples)]
    if xyz.device.type == "cpu" and xyz.dtype == torch.float32:
        if xyz.shape[1] <= JIT_MAX_POINTS and kernels.enabled():
            return _ball_query_jit(xyz, centers, radii, nsamples)
        return _ball_query_kdtree(xyz, centers, radii, nsamples)
    if chunk is None:
        chunk = max(1, 2**26 // (4 * xyz.shape[0] * max(xyz.shape[1], 1)))
    return _ball_query_chunked(xyz, centers, radii, nsamples, chunk)


def ball_query(
    xyz: Tensor, centers: Tensor, radius: float, nsample: int, backend: str = "auto"
) -> Tensor:
    """Ball query for one radius -> ``[B, M, nsample]`` int64 (see the module docstring)."""
    return ball_query_multi(xyz, centers, [radius], [nsample], backend)[0]


@torch.no_grad()
def knn_query(xyz: Tensor, centers: Tensor, k: int, radius: float | None = None) -> Tensor:
    """The ``k`` nearest points of ``xyz [B, N, 3]`` to each centre ``[B, M, 3]`` ->
    ``[B, M, k]`` int64, nearest first; neighbours farther than ``radius`` (when given) are
    replaced by the nearest one (as the ball query pads). A k-d tree on CPU (one vectorised
    query, much faster than a ball query's hit lists for thousands of centres), all pairs
    with ``topk`` elsewhere. Ties between equidistant points are not specified.
    """
    B, N, _ = xyz.shape
    k_eff = min(int(k), N)
    if xyz.device.type == "cpu" and _small_gicp is not None:
        res = _knn_small_gicp(xyz, centers, k_eff, radius)
    elif xyz.device.type == "cpu":
        from scipy.spatial import cKDTree

        pts_all = xyz.detach().to(torch.float32).numpy()
        ctr_all = centers.detach().to(torch.float32).numpy()
        out = np.empty(ctr_all.shape[:2] + (k_eff,), dtype=np.int64)
        ub = np.inf if radius is None else float(radius)
        workers = max(1, torch.get_num_threads())  # the query runs in threads, like torch
        for b in range(B):
            _, idx = cKDTree(pts_all[b]).query(
                ctr_all[b], k=k_eff, distance_upper_bound=ub, workers=workers
            )
            idx = idx.reshape(len(ctr_all[b]), k_eff)
            first = np.where(idx[:, :1] >= N, 0, idx[:, :1])
            out[b] = np.where(idx >= N, first, idx)
        res = torch.from_numpy(out)
    else:
        d2 = squared_distance(xyz[:, None, :, :], centers[:, :, None, :])  # B x M x N
        d2v, res = d2.topk(k_eff, dim=-1, largest=False)
        if radius is not None:
            res = torch.where(d2v < radius * radius, res, res[..., :1])
    if k_eff < k:  # fewer points than k: repeat the nearest
        res = torch.cat([res, res[..., :1].expand(-1, -1, k - k_eff)], dim=-1)
    return res.to(xyz.device)


def _knn_small_gicp(xyz: Tensor, centers: Tensor, k: int, radius: float | None) -> Tensor:
    """:func:`knn_query` on CPU by small_gicp's k-d tree (nanoflann): the same neighbours as
    scipy's ``cKDTree`` at about half its time for 1536 centres in 4096 points."""
    pts_all = xyz.detach().to(torch.float64).numpy()
    ctr_all = centers.detach().to(torch.float64).numpy()
    threads = max(1, torch.get_num_threads())
    out = np.empty(ctr_all.shape[:2] + (k,), dtype=np.int64)
    for b in range(pts_all.shape[0]):
        tree = _small_gicp.KdTree(np.ascontiguousarray(pts_all[b]), num_threads=threads)
        idx, d2 = tree.batch_knn_search(np.ascontiguousarray(ctr_all[b]), k, num_threads=threads)
        idx = np.asarray(idx, dtype=np.int64).reshape(-1, k)
        if radius is not None:
            far = np.asarray(d2).reshape(-1, k) >= float(radius) ** 2
            first = np.where(far[:, :1], 0, idx[:, :1])  # as the cKDTree path: 0 if none
            idx = np.where(far, first, idx)
        out[b] = idx
    return torch.from_numpy(out)


def knn_within(xyz: Tensor, centers: Tensor, idx: Tensor, k: int, radius: float) -> Tensor:
    """The first ``k`` columns of a nearest-first neighbour list ``idx [B, M, K >= k]`` (from
    :func:`knn_query` without a radius) with neighbours at or beyond ``radius`` replaced by
    the nearest one: :func:`knn_query` ``(xyz, centers, k, radius)`` from one shared query,
    so that several scales (and the normals) need one k-d tree search, not one each."""
    sub = idx[..., :k]
    d2 = squared_distance(gather_points(xyz, sub), centers[:, :, None, :])
    return torch.where(d2 < float(radius) * float(radius), sub, sub[..., :1])
