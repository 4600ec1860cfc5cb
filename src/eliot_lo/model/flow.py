"""Correspondence stage for ELiOT: a kNN flow embedding and a weighted-Kabsch pose head.

Not in the ELiOT paper, whose IRFE pairs keypoint i of P with keypoint i of Q by FPS order
and whose head regresses the dual quaternion from a max-pooled feature. On the 2-core CPU
budget of this project that network only learns the mean training motion (see
``eliot_lo/weights/README.md``). These modules add what the paper's lineage does where the
paper is silent about correspondence:

* :class:`FlowEmbedding` (``irfe.mode = "knn"``; FlowNet3D, Liu et al. CVPR 2019 / DeepCLR,
  Horn et al. IROS 2020): for every keypoint ``p_i`` of P, ``k`` candidate points ``q_j``
  of Q drawn inside a ball of ``radius`` metres around ``p_i`` (Q's *prepared points*, not
  its keypoints, so a match can be as precise as the point spacing; the ball query takes the
  first ``k`` hits in the hash order, i.e. an unbiased random subset of the ball, not the
  ``k`` nearest, which would bias every match towards zero motion). A shared MLP over
  ``[q_j - p_i, f_i, g_j]`` (``f`` / ``g``: the set-abstraction features of P at ``p_i``
  and of Q at ``q_j``), max pooled over ``j``, is the flow embedding ``e_i``. A second MLP
  over ``[h_ij, e_i]`` scores every candidate; the softmax over the candidates gives the
  soft correspondence ``q_hat_i = sum_j a_ij q_j`` (in Q's frame).
* :class:`PlaneHead` (``head.kind = "plane"``): the Kabsch fit, then ``plane_iters``
  Gauss-Newton steps of a weighted point-to-plane objective over the *same* learned
  correspondences, ``sum_i w_i [(n_i . (T q_hat_i - p_i))^2 + lambda |T q_hat_i - p_i|^2]``
  with ``n_i`` the normal of P's surface at ``p_i`` (PCA of its nearest points). A soft
  correspondence on a flat surface is only known across it (any point of the wall looks
  alike along it, the aperture problem): the point-to-point fit pulls such matches towards
  zero motion along the surface, the point-to-plane residual ignores that component. The
  correspondences are the network's (no nearest-neighbour search, no iteration of the
  matching): this is the pose solver of one ICP step, not ICP. ``lambda``
  (``plane_point_weight``) keeps directions no plane constrains (a straight corridor) at
  the point-to-point solution.
* :class:`KabschHead` (``head.kind = "kabsch"``; DCP, Wang & Solomon ICCV 2019; weighted
  Procrustes as in DeepVCP / 3DRegNet): the transformer tokens give a non-negative weight
  ``w_i`` per keypoint, and ``T_P_Q`` is the closed-form weighted least-squares rigid fit of
  ``q_hat_i -> p_i`` (Horn's quaternion method, Horn 1987: the eigenvector of the largest
  eigenvalue of a symmetric 4x4 matrix; its gradient is conditioned by the fit's eigengap,
  unlike an SVD whose gradient explodes when two singular values of the covariance are
  close, as they are in any scene with similar x and y extents).

Shapes: B pairs, M keypoints of P, N prepared points of Q, K = ``k`` candidates, c' the
set-abstraction width, H the flow-MLP width.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from eliot_lo.core import fit as np_fit
from eliot_lo.model import kernels
from eliot_lo.model.geometry_torch import (
    matrix_to_dual_quat, on_numpy_twin, quat_to_matrix, quat_translation_to_dual_quat, to_numpy64,
)  # fmt: skip
from eliot_lo.model.sampling import JIT_MAX_POINTS, ball_query_multi, gather_points, knn_query, squared_norm

__all__ = [
    "CHECK_MAX_NZ",
    "CoarseStage",
    "FlowEmbedding",
    "KabschHead",
    "PlaneHead",
    "RERUN_MARGIN",
    "RERUN_MIN_SHIFT",
    "RefineStage",
    "fit_pose",
    "into_q",
    "local_normals",
    "point_to_plane_step",
    "weighted_horn",
]


#: keypoints a :class:`FlowEmbedding` processes at a time in inference. The MLP runs on the
#: real candidates only (about 20 a keypoint in the main pass, 6 in the refine pass: a few
#: MiB for 1024 keypoints), so one chunk holds a streamed pair's keypoints, and each of the
#: pass's two dozen operations runs once: 1024 was 1.2-1.4x faster than 256 over the three
#: passes on a 2-core AVX2 EPYC. Chunks bound the memory of batched inference
CHUNK = 1024


class FlowEmbedding(nn.Module):
    """forward(p ``[B, M, 3]``, f ``[B, M, c']``, q_points ``[B, N, 3]``, g ``[B, N, c']``) ->
    ``(e [B, M, H], q_hat [B, M, 3], valid [B, M])``.

    ``valid`` is False for keypoints with no candidate inside the ball (their ``q_hat`` is
    ``p`` itself and the pose head gives them weight 0). Padding repeats of the ball query
    (fewer hits than ``k``) are masked out of the max pool and the softmax.
    """

    def __init__(self, c: int, widths: Sequence[int], k: int, radius: float, backend: str = "auto"):
        super().__init__()
        widths = [int(w) for w in widths]
        h = widths[0]
        self.k, self.radius, self.backend = int(k), float(radius), backend
        # first layer of the MLP over [q_j - p_i, f_i, g_j], split by input so that f and g
        # are projected once per point instead of once per (i, j) pair (the same linear map)
        self.proj_f = nn.Linear(c, h)
        self.proj_g = nn.Linear(c, h, bias=False)
        self.proj_x = nn.Linear(3, h, bias=False)
        # in place: each ReLU's input is a fresh sum or Linear output that no backward needs
        layers: list[nn.Module] = [nn.ReLU(inplace=True)]
        for c_in, c_out in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(c_in, c_out), nn.ReLU(inplace=True)]
        self.mlp = nn.Sequential(*layers)
        self.out_dim = widths[-1]
        self.score_e = nn.Linear(widths[-1], widths[-1], bias=False)
        self.score = nn.Linear(widths[-1], 1)
        #: keypoints per chunk without autograd (0: all at once); see :meth:`forward`
        self.chunk = CHUNK

    def candidates(self, p: Tensor, q_points: Tensor) -> tuple[Tensor, Tensor]:
        """Candidate indices ``[B, M, K]`` into Q's points and their mask ``[B, M, K]``."""
        idx, mask, _ = self._candidates(p, q_points)
        return idx, mask

    def _candidates(self, p: Tensor, q_points: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`candidates` and the candidates' offsets ``q_j - p_i`` ``[B, M, K, 3]``."""
        idx = ball_query_multi(q_points, p, [self.radius], [self.k], self.backend)[0]
        idx = idx.to(p.device)
        offset = gather_points(q_points, idx) - p[:, :, None, :]  # B x M x K x 3
        inside = squared_norm(offset) < self.radius * self.radius  # = squared_distance(q_j, p_i)
        first = torch.zeros_like(inside)
        first[..., 0] = True
        not_pad = (idx != idx[..., :1]) | first  # the ball query pads with its first hit
        return idx, inside & not_pad, offset

    def forward(
        self, p: Tensor, f: Tensor, q_points: Tensor, g: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``p``: where to look in Q's frame (P's keypoints, or where a first pose estimate
        puts them); ``q_hat`` and the offsets are relative to it.

        Without autograd the compiled kernels run it where they can (:meth:`_embed_compiled`),
        else :meth:`_embed_inference` processes the keypoints in chunks of :attr:`chunk`
        rows (:data:`CHUNK`): every keypoint's embedding depends on its own candidates only,
        so the chunks give the result of one pass.
        """
        compiled = not torch.is_grad_enabled() and self._compiled_path(p, q_points)
        if not compiled:
            idx, mask, offset = self._candidates(p, q_points)
        gp = self.proj_g(g)  # B x N x H: projected once per candidate point
        fp = self.proj_f(f)  # B x M x H
        if torch.is_grad_enabled():
            return self._embed(p, fp, idx, mask, offset, gp)
        # proj_x(q_j - p_i) = proj_x(q_j) - proj_x(p_i): the first layer's offset term split
        # into a per-candidate-point and a per-keypoint part, so no [M, K, H] product is
        # formed; in float32 under any autocast (coordinates of 30 m in bf16 are 0.1 m apart)
        with torch.autocast(p.device.type, enabled=False):
            wx = self.proj_x.weight.t().float()
            gp = gp.float() + q_points.float() @ wx
            fp = fp.float() - p.float() @ wx
        if compiled:
            return self._embed_compiled(p, fp, q_points, gp)
        M = p.shape[1]
        c = M if self.chunk <= 0 else self.chunk
        parts = [
            self._embed_inference(p[:, a:a + c], fp[:, a:a + c], idx[:, a:a + c], mask[:, a:a + c],
                                  offset[:, a:a + c], gp)
            for a in range(0, M, c)
        ]  # fmt: skip
        return parts[0] if len(parts) == 1 else tuple(torch.cat(t, dim=1) for t in zip(*parts))

    def _compiled_path(self, p: Tensor, q_points: Tensor) -> bool:
        """Whether inference takes :meth:`_embed_compiled`: the compiled kernels are there
        (:func:`eliot_lo.model.kernels.enabled`), the tensors are float32 on the CPU, the
        ball query is the default one and Q's points are within its compiled size."""
        return (
            self.backend == "auto" and p.device.type == "cpu" and q_points.dtype == torch.float32
            and q_points.shape[1] <= JIT_MAX_POINTS and kernels.enabled()
        )  # fmt: skip

    def _embed_compiled(self, p: Tensor, fpx: Tensor, q_points: Tensor, gpx: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Inference by :func:`eliot_lo.model.kernels.flow_match`, one scan pair at a time:
        the ball query, the gathers, the max pool and the soft match as compiled loops over
        the packed hits, the MLP's further layers and ``score_e`` as torch matmuls (the
        values of :meth:`_embed_inference` up to float rounding)."""
        linears = [layer for layer in self.mlp if isinstance(layer, nn.Linear)]

        def mlp(x):
            h = torch.from_numpy(x)
            for layer in linears:
                h = torch.addmm(layer.bias, h, layer.weight.t()).relu_()
            return h.float().numpy()

        def score_e(e):
            return self.score_e(torch.from_numpy(e)).float().numpy()

        w, bias = self.score.weight[0].float().numpy(), float(self.score.bias)
        outs = [kernels.flow_match(q.numpy(), c.float().numpy(), self.radius, self.k, gq.numpy(), fc.numpy(),
                                   mlp, score_e, w, bias)
                for q, c, gq, fc in zip(q_points, p, gpx, fpx)]  # fmt: skip
        return tuple(torch.stack([torch.from_numpy(o[i]) for o in outs]) for i in range(3))

    def _embed(
        self, p: Tensor, fp: Tensor, idx: Tensor, mask: Tensor, offset: Tensor, gp: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The MLP, max pool and soft match of keypoints ``p`` given their candidates."""
        gq = gather_points(gp, idx)  # B x M x K x H
        # first layer: proj_g(g_j) + proj_x(q_j - p_i) in one addmm, + proj_f(f_i) broadcast
        H = gq.shape[-1]
        x0 = torch.addmm(
            gq.reshape(-1, H), offset.reshape(-1, 3).to(gq.dtype), self.proj_x.weight.t().to(gq.dtype)
        ).view(gq.shape)
        h = self.mlp(x0 + fp[:, :, None, :])  # B x M x K x H
        # the max pool needs no mask: the ball query pads a row with its first hit (the same
        # h), and rows with no hit at all (valid False) are zeroed below
        e = h.amax(dim=2)  # B x M x H
        valid = mask.any(dim=-1)  # B x M
        e = torch.where(valid[..., None], e, torch.zeros_like(e))
        s = self.score((h + self.score_e(e)[:, :, None, :]).relu_())[..., 0]
        return e, self._soft_match(s, mask, valid, offset, p), valid

    @staticmethod
    def _soft_match(s: Tensor, mask: Tensor, valid: Tensor, offset: Tensor, p: Tensor) -> Tensor:
        """Scores ``s [B, M, K]`` -> the soft correspondences ``q_hat [B, M, 3]`` (float32)."""
        a = s.float().masked_fill(~mask, float("-inf"))
        a = torch.where(valid[..., None], a, torch.zeros_like(a)).softmax(dim=-1)  # B x M x K
        q_hat = (a[..., None] * offset.float()).sum(dim=2) + p.float()
        return torch.where(valid[..., None], q_hat, p.float())

    def _embed_inference(
        self, p: Tensor, fpx: Tensor, idx: Tensor, mask: Tensor, offset: Tensor, gpx: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`_embed` without autograd, from the first layer's split parts (``gpx``:
        ``proj_g(g_j) + proj_x(q_j)`` per candidate point, ``fpx``: ``proj_f(f_i) -
        proj_x(p_i)`` per keypoint; equal to :meth:`_embed`'s sum up to float rounding), on
        the real candidates only, every layer in place on one ``[R, H]`` buffer.

        The ball query pads a row with repeats of its first hit, and the model only needs
        the real candidates (``mask``): the max pool of a row of repeats is that of its
        hits, and the softmax leaves padding out. On the shipped drives 45-63 % of the main
        pass's 32 slots and 15-26 % of the refine pass's 24 are hits, so the MLP runs on the
        ``R`` real (keypoint, candidate) pairs, packed by keypoint, instead of ``B M K`` rows.
        Every layer ends in a ReLU, so the max pool is a scatter-max into zeros: the pool of
        a keypoint's hits, and 0 for a keypoint with none (as :meth:`_embed` zeroes it).
        """
        B, M, K = idx.shape
        N, H = gpx.shape[1], gpx.shape[2]
        pos = mask.reshape(-1).nonzero()[:, 0]  # R real candidates, by keypoint, then slot
        row = pos // K  # their keypoint in [0, B M)
        cand = idx.reshape(-1)[pos]
        if B > 1:
            cand = cand + (row // M) * N
        x = gpx.reshape(B * N, H).index_select(0, cand)  # R x H
        x.add_(fpx.reshape(B * M, H).index_select(0, row)).relu_()
        for layer in self.mlp:
            if isinstance(layer, nn.Linear):
                x = torch.addmm(layer.bias, x, layer.weight.t()).relu_()
        e = x.new_zeros(B * M, x.shape[1]).scatter_reduce_(0, row[:, None].expand_as(x), x, "amax")
        x.add_(self.score_e(e).index_select(0, row)).relu_()
        s = x.new_zeros(B * M * K).index_copy_(0, pos, x @ self.score.weight[0] + self.score.bias)
        valid = mask.any(dim=-1)  # B x M
        e = e.view(B, M, -1)
        return e, self._soft_match(s.view(B, M, K), mask, valid, offset, p), valid


def weighted_horn(src: Tensor, dst: Tensor, w: Tensor, eps: float = 1e-9) -> Tensor:
    """``T [B, 4, 4]`` minimising ``sum_i w_i |R src_i + t - dst_i|^2`` (``src``, ``dst``
    ``[B, M, 3]``, ``w [B, M] >= 0``), by Horn's closed form (J. Opt. Soc. Am. A, 1987).

    Computed in float64: the 4x4 eigenproblem is tiny, and float32 loses the last
    milliradians of a fit over points 30 m away.
    """
    return horn_fit(src, dst, w, eps)[0]


#: :data:`eliot_lo.core.fit.HORN_MAP` as a tensor
HORN_MAP = torch.from_numpy(np_fit.HORN_MAP)
#: :data:`eliot_lo.core.fit.SKEW_MAP` as a tensor
SKEW_MAP = torch.from_numpy(np_fit.SKEW_MAP)


def skew(v: Tensor) -> Tensor:
    """Cross-product matrices ``[..., 3, 3]`` of vectors ``v [..., 3]`` (``skew(v) x = v x x``)."""
    return (v @ SKEW_MAP.to(v)).view(v.shape[:-1] + (3, 3))


def horn_fit(src: Tensor, dst: Tensor, w: Tensor, eps: float = 1e-9) -> tuple[Tensor, Tensor]:
    """:func:`weighted_horn` -> ``(T [B, 4, 4], dq [B, 8])``, the dual quaternion from the
    fit's own rotation quaternion (no conversion back from ``R``). Without autograd on the
    CPU: its numpy twin, :func:`eliot_lo.core.fit.weighted_horn`, compiled where
    :func:`eliot_lo.model.kernels.enabled`."""
    if on_numpy_twin(src, dst, w):
        twin = kernels.weighted_horn if kernels.enabled() else np_fit.weighted_horn
        T, dq = twin(to_numpy64(src), to_numpy64(dst), to_numpy64(w), eps)
        return torch.from_numpy(T), torch.from_numpy(dq)
    src, dst, w = src.double(), dst.double(), w.double()
    wn = (w / w.sum(dim=1, keepdim=True).clamp_min(eps))[..., None]  # B x M x 1
    cs = (wn * src).sum(dim=1)  # B x 3
    cd = (wn * dst).sum(dim=1)
    S = ((src - cs[:, None]) * wn).transpose(1, 2) @ (dst - cd[:, None])  # S_ij = sum w a_i b_j
    N = (S.reshape(-1, 9) @ HORN_MAP.to(S)).view(-1, 4, 4)
    _, vecs = torch.linalg.eigh(N)
    q = vecs[..., -1]  # (w, x, y, z) of the rotation src -> dst
    q = torch.where(q[:, :1] < 0, -q, q)
    R = quat_to_matrix(q)
    t = cd - (R @ cs[..., None])[..., 0]
    T = torch.eye(4, dtype=src.dtype, device=src.device).repeat(src.shape[0], 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    return T, quat_translation_to_dual_quat(q, t)


class KabschHead(nn.Module):
    """tokens ``[B, M, d]``, p ``[B, M, 3]``, q_hat ``[B, M, 3]``, valid ``[B, M]`` ->
    ``(dq [B, 8], weights [B, M], T [B, 4, 4] float64)``: ``T_P_Q`` fitted to
    ``q_hat_i -> p_i`` with learned weights ``w_i = softplus(MLP(token_i))`` (0 where
    ``valid`` is False)."""

    def __init__(self, d: int, hidden: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(d, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        with torch.no_grad():  # start near uniform weights
            self.mlp[-1].weight.mul_(0.01)
            self.mlp[-1].bias.fill_(0.5413)  # softplus(0.5413) = 1

    def forward(self, tokens: Tensor, p: Tensor, q_hat: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        with torch.autocast(tokens.device.type, enabled=False):
            w = nn.functional.softplus(self.mlp(tokens.float())[..., 0]) * valid.float()
            w = w + 1e-6 * valid.float()  # never all-zero while one keypoint is valid
            T, dq = horn_fit(q_hat, p, w)
            dq = dq.float()
        return dq, w, T


def into_q(p: Tensor, T_p_q: Tensor) -> Tensor:
    """Points ``p [B, M, 3]`` of P's frame in Q's frame by a pose estimate ``T_P_Q [B, 4, 4]``
    (``T_P_Q^-1 p``), without gradient through the estimate: where to look for them in Q."""
    T_q_p = torch.linalg.inv(T_p_q.detach()).to(p.dtype)
    return p @ T_q_p[:, :3, :3].transpose(1, 2) + T_q_p[:, None, :3, 3]


#: the coarse pose check (:class:`CoarseStage`) counts the keypoints whose surface normal is
#: more than 45 degrees from vertical (|n_z| below this): on the ground, a shift along the
#: road keeps every point on a surface, so ground points cannot tell two poses apart
CHECK_MAX_NZ = 0.7
#: ... and prefers no motion only when it explains this share of them more than the coarse
#: pose does (measured on held-out drives with motions of 0.2-6 m: a smaller margin sends
#: true motions beyond the main radius back to zero)
CHECK_MARGIN = 0.1


#: the final poses from the coarse and the still start (``irfe.coarse_rerun_band``): the
#: still start's is kept only where it puts more of P's upright keypoints near Q by this
#: share (on the held-out and fresh drives measured, ``benchmarks/bench_still_start.py``,
#: it mended the coarse start's gross errors by 0.063-0.170, and where it won by 0.02-0.04
#: it was as often worse as better)
RERUN_MARGIN = 0.05
#: ... and the check counts as close only where the coarse pose moves some keypoint of P by
#: more than this (m) from where no motion leaves it: two starts closer than that search
#: overlapping balls (main radius 3 m, refine 1.5 m) and end alike, and at a standstill the
#: coarse pose and no motion always tie
RERUN_MIN_SHIFT = 0.5


class CoarseStage(nn.Module):
    """A first, coarse correspondence pass (``irfe.coarse_radius``): motions beyond the main
    pass's radius.

    Every ``stride``-th keypoint of P gets ``k`` candidates of Q in a ball of ``radius``
    (:class:`FlowEmbedding` with weights of its own: at this radius the candidates are
    further apart and the soft match is blurred, so it learns its own scoring), and a head
    of the main pass's kind whose weights read ``[e_i, |n_i|, planarity_i]`` fits ``T_P_Q``
    to those matches. The transformer does not run here: the coarse pose only says where the
    main pass looks (PWCLO-Net's warping between pyramid levels; DeepCLR's larger first
    radius).

    ``check_radius`` (``irfe.coarse_check_radius``): the pose handed to the main pass is the
    identity where that puts more of P's upright keypoints (:data:`CHECK_MAX_NZ`) within
    ``check_radius`` of a point of Q than the fitted pose does, by :data:`CHECK_MARGIN` of
    them (:func:`consensus`), else the fitted pose; ``dq`` is the fit either way (what
    training supervises).

    ``close_band`` (``irfe.coarse_rerun_band``): the check is *close* where no motion puts
    at least as many of those keypoints near Q as the fitted pose, less this share, but not
    clearly more (``moved - close_band <= still <= moved + CHECK_MARGIN``: a tie is close), and the fitted
    pose moves some keypoint by more than :data:`RERUN_MIN_SHIFT` (a standstill is never
    close): the fitted pose is handed on, and the network may run its main pass from no
    motion as well and keep the better final pose
    (:class:`~eliot_lo.model.correspondence.CorrespondenceELiOT`).

    forward(p ``[B, M, 3]``, f ``[B, M, c']``, q_points, g, normals ``[B, M, 4]``) ->
    ``(dq, T [B, 4, 4] float64, q_hat [B, M', 3], valid [B, M'], p' [B, M', 3], close [B])``
    with ``T`` the start of the main pass, ``M' = ceil(M / stride)``, ``p'`` the keypoints
    it used and ``close`` the close checks (all False without ``check_radius`` or
    ``close_band``).
    """

    def __init__(self, c: int, widths: Sequence[int], k: int, radius: float, hidden: int,
                 stride: int = 2, backend: str = "auto", plane: tuple[int, float] | None = None,
                 check_radius: float | None = None, close_band: float | None = None):  # fmt: skip
        super().__init__()
        self.stride = int(stride)
        self.check_radius = None if check_radius is None else float(check_radius)
        self.close_band = None if close_band is None else float(close_band)
        self.flow = FlowEmbedding(c, widths, k, radius, backend)
        width = self.flow.out_dim + 4
        self.head = KabschHead(width, hidden) if plane is None else PlaneHead(width, hidden, *plane)

    def forward(self, p: Tensor, f: Tensor, q_points: Tensor, g: Tensor,
                normals: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:  # fmt: skip
        s = self.stride
        keypoints, keypoint_normals = p, normals
        p, f, normals = p[:, ::s], f[:, ::s], normals[:, ::s]
        e, q_hat, valid = self.flow(p, f, q_points, g)
        n_feat = torch.cat([normals[..., :3].abs(), normals[..., 3:]], dim=-1).to(e.dtype)
        dq, _, T, _ = fit_pose(self.head, torch.cat([e, n_feat], dim=-1), p, q_hat, valid, normals[..., :3])
        close = torch.zeros(T.shape[0], dtype=torch.bool, device=T.device)
        if self.check_radius is not None:
            eye = torch.eye(4, dtype=T.dtype, device=T.device).expand_as(T)
            upright = keypoint_normals[..., 2].abs() < CHECK_MAX_NZ  # walls, poles, cars
            moved, still = consensus(keypoints, q_points, (T, eye), self.check_radius, upright)
            still_wins = still > moved + CHECK_MARGIN
            T = torch.where(still_wins[:, None, None], eye, T)
            if self.close_band is not None:
                shift = (into_q(keypoints, T) - keypoints).norm(dim=-1).amax(dim=-1)  # B
                close = (still >= moved - self.close_band) & ~still_wins & (shift > RERUN_MIN_SHIFT)
        return dq, T, q_hat, valid, p, close


@torch.no_grad()
def consensus(p: Tensor, q_points: Tensor, poses: Sequence[Tensor], radius: float,
              mask: Tensor | None = None) -> list[Tensor]:  # fmt: skip
    """For each pose ``T_p_q [B, 4, 4]`` of ``poses``, the share of points ``p [B, M, 3]``
    (in P's frame; those of ``mask [B, M]`` when given) that it puts within ``radius`` of a
    point of ``q_points [B, N, 3]`` -> one ``[B]`` per pose (0 where no point is masked).
    One nearest-neighbour query serves every pose."""
    x = torch.cat([into_q(p, T).to(q_points.dtype) for T in poses], dim=1)  # B x (P M) x 3
    nearest = gather_points(q_points, knn_query(q_points, x, 1))[:, :, 0]
    hit = ((nearest - x).norm(dim=-1) < radius).view(p.shape[0], len(poses), p.shape[1])
    m = (torch.ones_like(hit[:, 0]) if mask is None else mask)[:, None]
    return list(((hit & m).sum(dim=2).float() / m.sum(dim=2).clamp_min(1).float()).unbind(1))


class RefineStage(nn.Module):
    """A second, finer correspondence pass (``irfe.refine_radius``; the coarse-to-fine
    warping of PWCLO-Net, Wang et al. CVPR 2021, with one level).

    P's keypoints are moved into Q's frame by the first estimate (``T1^-1 p_i``, with no
    gradient through ``T1``), a :class:`FlowEmbedding` of its own searches a smaller ball
    around them (so the soft matches shrink towards the first estimate rather than towards
    zero motion), and a head of the first pass's kind (:class:`KabschHead` or
    :class:`PlaneHead`) whose weights read ``[token_i, e2_i]`` fits the new soft
    correspondences to ``p_i``: the result is the full ``T_P_Q``, not an increment.

    ``passes`` (``irfe.refine_passes``): the pass is run that many times, each from the pose
    of the one before (the same weights; a fixed-point iteration of the warping). The soft
    matches of one pass lean towards where it looked, so one pass gives back part of the
    distance between the first estimate and the truth; a further pass gives back part of
    what is left.

    forward(tokens ``[B, M, d]``, p, f, q_points, g, T1 ``[B, 4, 4]``, normals or None) ->
    ``(dq, q_hat, valid, weights)`` of the last pass.
    """

    def __init__(self, c: int, d: int, widths: Sequence[int], k: int, radius: float,
                 hidden: int, backend: str = "auto", plane: tuple[int, float] | None = None,
                 passes: int = 1):  # fmt: skip
        super().__init__()
        self.passes = int(passes)
        self.flow = FlowEmbedding(c, widths, k, radius, backend)
        width = d + self.flow.out_dim
        self.head = KabschHead(width, hidden) if plane is None else PlaneHead(width, hidden, *plane)

    def forward(self, tokens: Tensor, p: Tensor, f: Tensor, q_points: Tensor, g: Tensor,
                T1: Tensor, normals: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:  # fmt: skip
        T = T1
        for _ in range(self.passes):
            e, q_hat, valid = self.flow(into_q(p, T), f, q_points, g)
            tok = torch.cat([tokens, e.to(tokens.dtype)], dim=-1)
            dq, w, T, _ = fit_pose(self.head, tok, p, q_hat, valid, normals)
        return dq, q_hat, valid, w


@torch.no_grad()
def local_normals(xyz: Tensor, centers: Tensor, k: int = 16, neighbours: Tensor | None = None) -> Tensor:
    """Surface normals at ``centers [B, M, 3]`` from the PCA of their ``k`` nearest points of
    ``xyz [B, N, 3]`` -> ``[B, M, 4]``: the unit normal (the smallest eigenvector, sign
    arbitrary) and the planarity ``(l2 - l1) / l3`` of the eigenvalues ``l1 <= l2 <= l3``
    (1 for a plane, 0 for a line or an isotropic blob). ``neighbours``: the centres'
    nearest-first neighbour list ``[B, M, K >= k]`` when the caller has one. On the CPU the
    compiled kernel computes the same PCA where :func:`eliot_lo.model.kernels.enabled`."""
    idx = knn_query(xyz, centers, k) if neighbours is None else neighbours[..., :k]
    if xyz.device.type == "cpu" and kernels.enabled():  # the same PCA as a compiled loop
        out = [kernels.pca_normals(x.numpy(), i.numpy()) for x, i in zip(xyz, idx)]
        return torch.from_numpy(np.stack(out)).to(xyz.dtype)
    nb = gather_points(xyz, idx).double()  # B x M x k x 3
    c = nb - nb.mean(dim=2, keepdim=True)
    cov = c.transpose(-1, -2) @ c / k
    evals, evecs = torch.linalg.eigh(cov)
    planarity = (evals[..., 1] - evals[..., 0]) / evals[..., 2].clamp_min(1e-12)
    return torch.cat([evecs[..., 0], planarity[..., None]], dim=-1).to(xyz.dtype)


def point_to_plane_step(
    T: Tensor, src: Tensor, dst: Tensor, normals: Tensor, w: Tensor, point_weight: float
) -> Tensor:
    """One Gauss-Newton step on ``sum_i w_i [(n_i . r_i)^2 + point_weight |r_i|^2]``,
    ``r_i = T src_i - dst_i`` (all float64; ``T [B, 4, 4]``, ``src`` / ``dst`` / ``normals``
    ``[B, M, 3]``, ``w [B, M]``), with a left update ``T <- exp(xi) T``: ``R <- exp(omega) R``,
    ``t <- exp(omega) t + v`` for ``xi = (omega, v)``. The formulas of its numpy twin,
    :func:`eliot_lo.core.fit.point_to_plane_step`, which it calls without autograd on the CPU
    (compiled where :func:`eliot_lo.model.kernels.enabled`).
    """
    if on_numpy_twin(T, src, dst, normals, w):
        arrays = (to_numpy64(a) for a in (T, src, dst, normals, w))
        twin = kernels.point_to_plane_step if kernels.enabled() else np_fit.point_to_plane_step
        return torch.from_numpy(twin(*arrays, point_weight))
    R, t = T[:, :3, :3], T[:, :3, 3]
    y = torch.baddbmm(t[:, None, :], src, R.transpose(1, 2))  # B x M x 3
    r = y - dst
    n = normals
    wn = (w / w.sum(dim=1, keepdim=True).clamp_min(1e-12))[..., None]  # B x M x 1
    J = torch.cat([torch.cross(y, n, dim=-1), n], dim=-1)  # B x M x 6: d(n.r)/d(omega, v)
    Jw = (J * wn).transpose(1, 2)  # B x 6 x M
    A = Jw @ J
    g = (Jw @ (n * r).sum(-1, keepdim=True))[..., 0]  # B x 6
    eye3 = torch.eye(3, dtype=y.dtype, device=y.device)
    if point_weight > 0:
        # point-to-point term, d r / d(omega, v) = [-[y]x, I]: its normal equations in closed
        # form from weighted moments (sum_m of the 3x6 Jacobians' products, without them)
        wy = (wn * y).sum(1)  # B x 3
        yy = (wn * y).transpose(1, 2) @ y  # B x 3 x 3
        s2 = yy.diagonal(dim1=-2, dim2=-1).sum(-1)[:, None, None]
        Sy = skew(wy)
        top = torch.cat([s2 * eye3 - yy, Sy], dim=-1)
        bottom = torch.cat([-Sy, wn.sum(1)[:, :, None] * eye3], dim=-1)
        A = A + point_weight * torch.cat([top, bottom], dim=-2)
        g = g + point_weight * torch.cat([(wn * torch.cross(y, r, dim=-1)).sum(1), (wn * r).sum(1)], dim=-1)
    damp = 1e-9 * A.diagonal(dim1=-2, dim2=-1).sum(-1).clamp_min(1e-12)[:, None, None]
    A = A + damp * torch.eye(6, dtype=A.dtype, device=A.device)
    xi = -torch.linalg.solve(A, g[..., None])[..., 0]  # B x 6
    Rd = torch.linalg.matrix_exp(skew(xi[:, :3]))
    out = T.clone()
    out[:, :3, :3] = Rd @ R
    out[:, :3, 3] = (Rd @ t[..., None])[..., 0] + xi[:, 3:]
    return out


class PlaneHead(nn.Module):
    """As :class:`KabschHead`, then ``iters`` point-to-plane Gauss-Newton steps over the
    same correspondences with a second learned weight per keypoint (see the module
    docstring). forward(tokens, p, q_hat, valid, normals ``[B, M, 3]``) ->
    ``(dq, weights_plane, T, dq_kabsch)``."""

    def __init__(self, d: int, hidden: int, iters: int = 2, point_weight: float = 0.05):
        super().__init__()
        self.iters, self.point_weight = int(iters), float(point_weight)
        self.mlp = nn.Sequential(nn.Linear(d, hidden), nn.ReLU(), nn.Linear(hidden, 2))
        with torch.no_grad():
            self.mlp[-1].weight.mul_(0.01)
            self.mlp[-1].bias.fill_(0.5413)

    def forward(self, tokens: Tensor, p: Tensor, q_hat: Tensor, valid: Tensor,
                normals: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:  # fmt: skip
        with torch.autocast(tokens.device.type, enabled=False):
            v = valid.double()
            w = (nn.functional.softplus(self.mlp(tokens.float())).double() + 1e-6) * v[..., None]
            T, dq_kabsch = horn_fit(q_hat, p, w[..., 0])
            dq_kabsch = dq_kabsch.float()
            src, dst, n = q_hat.double(), p.double(), normals.double()
            for _ in range(self.iters):
                T = point_to_plane_step(T, src, dst, n, w[..., 1], self.point_weight)
            dq = matrix_to_dual_quat(T).float()
        return dq, w[..., 1].float(), T, dq_kabsch


def fit_pose(
    head: KabschHead | PlaneHead, tokens: Tensor, p: Tensor, q_hat: Tensor, valid: Tensor,
    normals: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:  # fmt: skip
    """Either head's pose fit -> ``(dq, weights, T, dq_kabsch)``; ``dq_kabsch`` is the
    :class:`PlaneHead`'s Kabsch start (None for a :class:`KabschHead`, whose ``dq`` it is)."""
    if isinstance(head, PlaneHead):
        return head(tokens, p, q_hat, valid, normals)
    dq, w, T = head(tokens, p, q_hat, valid)
    return dq, w, T, None
