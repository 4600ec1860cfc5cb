"""PointNet++ set abstraction with multi-scale grouping (Qi et al., NeurIPS 2017).

ELiOT's raw-feature extractor (Table I: n_key = 1024, radii 0.5 / 1.0 m, MLP_raw
[[16, 16, 32], [16, 16, 32]], L = 64 neighbours per ball). Per scale: ball query around the
FPS keypoints (:mod:`eliot_lo.model.sampling`), grouped offsets ``p_j - p_i`` (divided by
the radius only when ``normalize_xyz``, PointNet++'s default being off) concatenated with
the neighbours' point features (intensity), a shared MLP (1x1 convolutions, written as
channels-last ``Linear`` layers) with batch norm and ReLU, and a max pool over the
neighbours. The scales are concatenated into c' features per keypoint.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from eliot_lo.model.sampling import (
    ball_query_multi,
    bucket_fps,
    farthest_point_sample,
    gather_points,
    knn_query,
    knn_within,
)

__all__ = ["PointwiseMLP", "SetAbstractionMSG", "last_axis_norm"]


class PointwiseMLP(nn.Sequential):
    """Shared MLP on the last (channel) axis: ``Linear -> norm -> ReLU`` per width.

    Equivalent to PointNet's 1x1 ``Conv`` + ``BatchNorm`` stack (batch norm statistics are
    taken over every leading position, as ``BatchNorm2d`` / ``BatchNorm1d`` do), but on
    channels-last tensors, which avoids permuted copies and slow 1x1-conv kernels on CPU.
    ``norm``: 'bn' (batch norm), 'ln' (layer norm) or 'none'.
    """

    def __init__(self, widths: Sequence[int], norm: str = "bn"):
        layers: list[nn.Module] = []
        for c_in, c_out in zip(widths[:-1], widths[1:]):
            linear = nn.Linear(c_in, c_out, bias=norm == "none")
            layers += [linear, last_axis_norm(norm, c_out), nn.ReLU()]
        super().__init__(*layers)

    def forward(self, x: Tensor) -> Tensor:
        if self.training or not isinstance(self[1], _LastAxisBatchNorm):
            return super().forward(x)
        # eval: batch norm folded into the linear layer, one pass per layer
        for i in range(0, len(self), 3):
            linear, bn = self[i], self[i + 1]
            scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
            bias = bn.bias - bn.running_mean * scale
            x = F.linear(x, linear.weight * scale[:, None], bias).relu_()
        return x


class _LastAxisBatchNorm(nn.BatchNorm1d):
    """``BatchNorm1d`` over the last axis of ``[..., C]`` (statistics over all other axes)."""

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


def last_axis_norm(kind: str, c: int) -> nn.Module:
    """'bn' | 'ln' | 'none' normalisation of the last axis of ``[..., c]``."""
    if kind == "bn":
        return _LastAxisBatchNorm(c)
    if kind == "ln":
        return nn.LayerNorm(c)
    return nn.Identity()


#: centres grouped at a time in inference (see :meth:`SetAbstractionMSG._pool`): 512 x 16
#: neighbours x 32 float32 channels are 1 MiB, the size that measured fastest here
POOL_CHUNK = 512


class SetAbstractionMSG(nn.Module):
    """Multi-scale-grouping set abstraction.

    forward(xyz [B, N, 3], features [B, N, C] or None) ->
        (keypoints [B, n_key, 3], keypoint_features [B, n_key, c'], fps_idx [B, n_key]).
    """

    def __init__(
        self,
        n_key: int,
        radii: Sequence[float],
        nsamples: Sequence[int],
        mlps: Sequence[Sequence[int]],
        in_features: int,
        normalize_xyz: bool = False,
        backend: str = "auto",
        fps: str = "exact",
    ):
        super().__init__()
        self.n_key = n_key
        self.radii = [float(r) for r in radii]
        self.nsamples = [int(k) for k in nsamples]
        self.in_features = in_features
        self.normalize_xyz = normalize_xyz
        self.backend = backend
        if fps not in ("exact", "bucket"):
            raise ValueError(f"unknown fps sampler {fps!r} ('exact' or 'bucket')")
        self.fps = fps
        self.mlps = nn.ModuleList(PointwiseMLP([3 + in_features, *m]) for m in mlps)
        self.out_dim = sum(m[-1] for m in mlps)
        #: centres grouped at a time without autograd (0: all at once); see :meth:`_pool`
        self.pool_chunk = POOL_CHUNK

    def sample(self, xyz: Tensor) -> Tensor:
        """Keypoint indices ``[B, n_key]`` by the configured sampler (``set_abstraction.fps``)."""
        if self.fps == "bucket" and self.backend == "auto":
            return bucket_fps(xyz, self.n_key).to(xyz.device)
        return farthest_point_sample(xyz, self.n_key, self.backend).to(xyz.device)

    def sample_and_group_indices(self, xyz: Tensor) -> tuple[Tensor, list[Tensor]]:
        """FPS indices ``[B, n_key]`` and ball-query indices ``[B, n_key, nsample_j]`` per scale."""
        fps_idx = self.sample(xyz)
        centers = gather_points(xyz, fps_idx)
        groups = ball_query_multi(xyz, centers, self.radii, self.nsamples, self.backend)
        return fps_idx, [g.to(xyz.device) for g in groups]

    def group_features(
        self, xyz: Tensor, features: Tensor | None, fps_idx: Tensor, groups: list[Tensor]
    ) -> tuple[Tensor, Tensor]:
        """Keypoints ``[B, M, 3]`` and their MSG features ``[B, M, c']`` from the indices."""
        new_xyz = gather_points(xyz, fps_idx)  # B x M x 3
        return new_xyz, self._pool(xyz, features, new_xyz, groups)

    def features_at(self, xyz: Tensor, features: Tensor | None, centers: Tensor) -> Tensor:
        """MSG features ``[B, M, c']`` of a cloud ``xyz [B, N, 3]`` around given ``centers``
        ``[B, M, 3]`` (not its own FPS keypoints), with the same weights.

        FlowNet3D / PointPWC-style grouping of one scan around the other's keypoints
        (``set_abstraction.q_centres = "p_keypoints"``): the features of both scans then
        describe the same places.
        """
        groups = ball_query_multi(xyz, centers, self.radii, self.nsamples, self.backend)
        return self._pool(xyz, features, centers, [g.to(xyz.device) for g in groups])

    def features_knn(
        self, xyz: Tensor, features: Tensor | None, centers: Tensor, neighbours: Tensor | None = None
    ) -> Tensor:
        """As :meth:`features_at`, grouping each scale's ``nsample`` *nearest* points within
        its radius (:func:`~eliot_lo.model.sampling.knn_query`) instead of the first ones in
        index order: one vectorised k-d tree query for all scales, for the thousands of
        centres of ``irfe.mode = "knn"`` (Q's candidates). ``neighbours``: a nearest-first
        neighbour list ``[B, M, K >= max(nsample)]`` of the centres, when the caller has one
        (shared with the normals)."""
        if neighbours is None:
            neighbours = knn_query(xyz, centers, max(self.nsamples))
        groups = [
            knn_within(xyz, centers, neighbours, k, r) for r, k in zip(self.radii, self.nsamples)
        ]
        return self._pool(xyz, features, centers, groups)

    def _pool(
        self, xyz: Tensor, features: Tensor | None, new_xyz: Tensor, groups: list[Tensor]
    ) -> Tensor:
        """Grouped offsets (+ features) -> shared MLP -> max over neighbours, per scale.

        Without autograd the centres are taken :attr:`pool_chunk` at a time (each centre's
        feature depends on its own group only; the same values, exactly): the grouped
        ``[chunk, K, C]`` tensors then stay in cache, 2-3x faster than one pass over all
        the candidate centres of ``irfe.mode = "knn"`` on a 2-core CPU.
        """
        M, c = new_xyz.shape[1], self.pool_chunk
        if not torch.is_grad_enabled() and 0 < c < M:
            return torch.cat([
                self._pool(xyz, features, new_xyz[:, a:a + c], [g[:, a:a + c] for g in groups])
                for a in range(0, M, c)
            ], dim=1)  # fmt: skip
        outs = []
        for idx, radius, mlp in zip(groups, self.radii, self.mlps):
            grouped = gather_points(xyz, idx) - new_xyz[:, :, None, :]  # B x M x K x 3
            if self.normalize_xyz:
                grouped = grouped / radius
            if features is not None and self.in_features:
                grouped = torch.cat([grouped, gather_points(features, idx)], dim=-1)
            outs.append(mlp(grouped).amax(dim=2))  # B x M x c_s (max over the K neighbours)
        return torch.cat(outs, dim=-1)

    def forward(self, xyz: Tensor, features: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        fps_idx, groups = self.sample_and_group_indices(xyz)
        fps_idx = fps_idx.to(xyz.device)
        new_xyz, new_feats = self.group_features(xyz, features, fps_idx, groups)
        return new_xyz, new_feats, fps_idx
