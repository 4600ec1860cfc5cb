"""The correspondence network: ELiOT's encoder with learned soft correspondences and a pose fit.

Not in the paper, whose IRFE pairs keypoint i of P with keypoint i of Q by FPS order and
regresses the dual quaternion (:class:`~eliot_lo.model.eliot.ELiOT`): on a CPU training
budget that network only learns the mean training motion. This one keeps the paper's
encoder (set abstraction, Fourier IRFE token, transformer encoder over P's keypoints; the
shared :class:`~eliot_lo.model.network.PairNetwork`) and adds what its lineage (FlowNet3D,
DeepCLR, DCP, PWCLO-Net) does where the paper is silent about correspondence (modules in
:mod:`eliot_lo.model.flow`). Shapes: B pairs, M keypoints of P, N_c candidate points of Q,
c' the set-abstraction width, d the encoder width.

* ``encode``: the keypoints of a scan (FPS) and, as the scan may be Q of the next pair,
  ``flow_points`` candidate points (an evenly strided subset of the ordered points), with
  set-abstraction features at both from one shared k-nearest-neighbour query, and the
  surface normal and planarity at each keypoint (PCA of its 16 nearest points).
* ``coarse`` (optional, ``irfe.coarse_radius``, :class:`~eliot_lo.model.flow.CoarseStage`):
  a first pose from every few keypoints' matches in a large ball; the main pass then looks
  for P's keypoints where that pose puts them in Q.
* ``flow`` (:class:`~eliot_lo.model.flow.FlowEmbedding`): for each keypoint, candidates of Q
  in a ball, an MLP over ``[q_j - p_i, f_i, g_j]`` max pooled into ``e_i``, and the soft
  correspondence ``q_hat_i``. The IRFE token is ``[gamma(p_i), e_i, f_i, q_hat_i - p_i,
  |n_i|, planarity_i]`` ``[B, M, 2c' + H + 7]``, projected to ``d`` and encoded.
* ``head``: a weighted Kabsch / point-to-plane fit of ``q_hat_i -> p_i`` with per-token
  weights (``head.kind`` 'kabsch' / 'plane'), or the paper's decoder and regression head
  ('regression'); ``refine`` (optional, ``irfe.refine_radius``): a second, finer pass around
  where the first pose puts the keypoints, whose pose is the output.
* the still start (``irfe.coarse_rerun_band`` / ``coarse_rerun_radius``; in eval mode only,
  so training is unchanged): where the coarse pass's check is close (no motion explains
  P's upright keypoints about as well as the coarse pose; :class:`~eliot_lo.model.flow.CoarseStage`),
  the main pass, the encoder, the head and the refine pass run a second time, looking
  around P's keypoints themselves, and the final pose that puts clearly more of P's upright
  keypoints within ``coarse_rerun_radius`` of Q's candidate points (by
  :data:`~eliot_lo.model.flow.RERUN_MARGIN`) is the output, with that run's matches. The
  hypotheses are scored as RANSAC scores its hypotheses, but on final poses: a coarse match
  along a repeated structure (a row of poles or trees) can send the main pass metres away
  while no motion explains about as much as it does, and only after both passes is the
  difference clear. It costs a second pair stage on the close pairs only (0-5 % of the
  pairs of the drives measured; ``benchmarks/bench_still_start.py``).

``forward_features`` returns ``dq`` (``T_P_Q``), the matches ``q_hat`` / ``valid`` /
``weights`` / ``keypoints_p`` of the final pass, and those of the earlier passes
(``dq_coarse`` / ``q_hat_coarse`` / ``valid_coarse``: the main pass when a refine pass
follows; ``dq_init`` / ``q_hat_init`` / ``valid_init`` / ``keypoints_init``: the coarse
pass), which training supervises too. With a coarse pass, ``coarse_close`` ``[B]`` says
where its check was close (where the still start may run) and ``still_start`` ``[B]``
where the still start's pose is the output.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from eliot_lo.errors import EliotError
from eliot_lo.model.config import ModelConfig
from eliot_lo.model.encoding import PositionalEncoding
from eliot_lo.model.flow import (
    CHECK_MAX_NZ, RERUN_MARGIN, CoarseStage, FlowEmbedding, KabschHead, PlaneHead, RefineStage, consensus, fit_pose,
    into_q, local_normals,
)  # fmt: skip
from eliot_lo.model.geometry_torch import dual_quat_to_matrix
from eliot_lo.model.head import PoseHead
from eliot_lo.model.network import PairNetwork, ScanFeatures
from eliot_lo.model.pointnet2 import SetAbstractionMSG
from eliot_lo.model.sampling import gather_points, knn_query
from eliot_lo.model.transformer import TransformerDecoder, TransformerEncoder

__all__ = ["CorrespondenceELiOT", "NORMAL_K"]

NORMAL_K = 16  # neighbours of a keypoint's PCA normal


class CorrespondenceELiOT(PairNetwork):
    """The correspondence network (see the module docstring). Build it with
    :func:`eliot_lo.model.build_model` from a config with ``irfe.mode = "knn"``."""

    def __init__(
        self,
        sa: SetAbstractionMSG,
        irfe_pos: PositionalEncoding,
        encoder: TransformerEncoder,
        flow: FlowEmbedding,
        head: KabschHead | PlaneHead | PoseHead,
        *,
        enc_dim: int,
        flow_points: int = 2048,
        refine: RefineStage | None = None,
        coarse: CoarseStage | None = None,
        rerun_radius: float | None = None,
        point_order: str = "hash",
        decoder: TransformerDecoder | None = None,
        dec_pos: PositionalEncoding | None = None,
        dec_dim: int | None = None,
        n_query: int | None = None,
        memory_pos: bool = True,
        dec_init: str = "query",
        config: ModelConfig | None = None,
    ):
        width = 2 * sa.out_dim + flow.out_dim + 3 + 4
        super().__init__(sa, irfe_pos, nn.Linear(width, enc_dim), encoder, point_order=point_order, config=config,
                         stages={"flow": flow, "refine": refine, "coarse": coarse})  # fmt: skip
        self.flow_points = int(flow_points)
        self.rerun_radius = None if rerun_radius is None else float(rerun_radius)
        if isinstance(head, PoseHead):
            if decoder is None or dec_pos is None or dec_dim is None or n_query is None:
                raise EliotError("the regression head reads the decoder: give decoder, dec_pos, dec_dim, n_query")
            self._init_decoder(decoder, dec_pos, head, enc_dim=enc_dim, dec_dim=dec_dim, n_query=n_query,
                               memory_pos=memory_pos, dec_init=dec_init)  # fmt: skip
        else:
            self.decoder = None
            self.head = head

    def upgrade_state(self, state: dict, prefix: str = "") -> dict:
        """Files written before the two networks were separate classes carry an unused
        decoder position code (``dec_pos``: fixed buffers, no weights) with a Kabsch / plane
        head; it is dropped (in place)."""
        if self.decoder is None:
            for key in [k for k in state if k.startswith(prefix + "dec_pos.")]:
                del state[key]
        return state

    def encode(self, points: Tensor) -> ScanFeatures:
        """Keypoints, candidate points, their features and the keypoints' normals of scans
        ``[B, N, 3 + C]`` (the cacheable part; see the module docstring)."""
        points, order, xyz, feats = self._ordered(points)
        fps_idx = self.sa.sample(xyz)
        new_xyz = gather_points(xyz, fps_idx)
        stride = max(1, xyz.shape[1] // self.flow_points)
        cand = xyz[:, ::stride][:, : self.flow_points].contiguous()  # B x N_c x 3
        centres = torch.cat([new_xyz, cand], dim=1)
        m = new_xyz.shape[1]
        # one k-d tree query serves both grouping scales and the normals' 16 neighbours
        nb = knn_query(xyz, centres, max(max(self.sa.nsamples), NORMAL_K))
        both = self.sa.features_knn(xyz, feats, centres, nb)
        normals = local_normals(xyz, new_xyz, NORMAL_K, nb[:, :m])
        index = fps_idx if order is None else order.gather(1, fps_idx)
        return ScanFeatures(
            xyz=new_xyz, features=both[:, :m], pos=self.irfe_pos(new_xyz), index=index, points=cand,
            point_features=both[:, m:], normals=normals,
        )  # fmt: skip

    def forward_features(
        self, feat_p: ScanFeatures, feat_q: ScanFeatures, return_attention: bool = False
    ) -> dict[str, Tensor]:
        """The pair stage -> ``{"dq", "q_hat", "valid", "keypoints_p", ...}`` (see the module
        docstring); ``return_attention`` adds the decoder's attention (regression head only)."""
        self._check_batch(feat_p, feat_q)
        if feat_q.points is None or feat_q.point_features is None:
            raise EliotError(
                "this model matches P's keypoints to Q's points (irfe.mode = 'knn') and needs "
                "Q's points and per-point features: encode Q with this model"
            )
        q_xyz_all = feat_q.points[..., :3].contiguous()
        look = feat_p.xyz  # where the main pass looks for P's keypoints in Q
        init: dict[str, Tensor] = {}
        close = None
        if self.coarse is not None:
            dq0, T0, q_hat0, valid0, p0, close = self.coarse(
                feat_p.xyz, feat_p.features, q_xyz_all, feat_q.point_features, feat_p.normals
            )
            look = into_q(feat_p.xyz, T0)
            init = {"dq_init": dq0, "q_hat_init": q_hat0, "valid_init": valid0, "keypoints_init": p0,
                    "coarse_close": close}  # fmt: skip
        result = self._main(feat_p, feat_q, look, return_attention)
        if close is not None and self.rerun_radius is not None and not self.training and bool(close.any()):
            result = self._rerun(feat_p, feat_q, q_xyz_all, result, close)
        if close is not None:
            result.setdefault("still_start", torch.zeros_like(close))
        result.update(init)
        return result

    def _main(self, feat_p: ScanFeatures, feat_q: ScanFeatures, look: Tensor,
              return_attention: bool) -> dict[str, Tensor]:  # fmt: skip
        """The main pass (looking for P's keypoints at ``look``, in Q's frame), the encoder,
        the head and the refine pass -> the result dict without the coarse pass's keys."""
        q_xyz_all = feat_q.points[..., :3].contiguous()
        normals = feat_p.normals
        e, q_hat, valid = self.flow(look, feat_p.features, q_xyz_all, feat_q.point_features)
        flow = (q_hat - feat_p.xyz).to(e.dtype)
        n_feat = torch.cat([normals[..., :3].abs(), normals[..., 3:]], dim=-1).to(e.dtype)
        s = torch.cat([feat_p.pos, e, feat_p.features, flow, n_feat], dim=-1)
        memory = self.encoder(self.irfe_proj(s))  # B x M x d
        if self.decoder is not None:  # the paper's decoder and regression head
            result = self._decode(memory, feat_p.xyz, feat_q.xyz, return_attention)
            result.update(q_hat=q_hat, valid=valid, keypoints_p=feat_p.xyz)
            return result
        n_p = normals[..., :3]
        dq, weights, T1, dq_k = fit_pose(self.head, memory, feat_p.xyz, q_hat, valid, n_p)
        result = {"dq": dq, "q_hat": q_hat, "weights": weights, "valid": valid, "keypoints_p": feat_p.xyz}
        if dq_k is not None:  # the plane head's Kabsch start
            result["dq_coarse"] = dq_k
        if self.refine is not None:  # the refined pose is the output; the first one is kept
            dq2, q_hat2, valid2, w2 = self.refine(
                memory, feat_p.xyz, feat_p.features, q_xyz_all, feat_q.point_features, T1, n_p
            )
            result.update(dq=dq2, q_hat=q_hat2, valid=valid2, weights=w2, dq_coarse=dq,
                          q_hat_coarse=q_hat, valid_coarse=valid)  # fmt: skip
        return result

    @torch.no_grad()
    def _rerun(self, feat_p: ScanFeatures, feat_q: ScanFeatures, q_xyz_all: Tensor,
               result: dict[str, Tensor], close: Tensor) -> dict[str, Tensor]:  # fmt: skip
        """The still start (``irfe.coarse_rerun_band``, see the module docstring) for the pairs
        whose coarse check was close; ``result["still_start"]`` ``[B]`` says where it won."""
        idx = close.nonzero()[:, 0]
        fp, fq = feat_p[idx], feat_q[idx]
        other = self._main(fp, fq, fp.xyz, False)
        upright = fp.normals[..., 2].abs() < CHECK_MAX_NZ
        kept, still = consensus(fp.xyz, q_xyz_all[idx], (dual_quat_to_matrix(result["dq"][idx].double()),
                                                         dual_quat_to_matrix(other["dq"].double())),
                                self.rerun_radius, upright)  # fmt: skip
        win = still > kept + RERUN_MARGIN
        wins = torch.zeros_like(close)
        wins[idx[win]] = True
        out = dict(result)
        for key, value in other.items():
            if key in out and out[key].shape[0] == close.shape[0]:
                merged = out[key].clone()
                merged[idx[win]] = value[win].to(merged.dtype)
                out[key] = merged
        out["still_start"] = wins
        return out
