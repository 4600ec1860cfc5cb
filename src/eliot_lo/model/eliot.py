"""ELiOT: End-to-end LiDAR Odometry using a Transformer (Lee, Nam & Shim, KAIST).

The network maps a pair of scans (P = scan k, Q = scan k+1) to ``T_P_Q`` as a unit dual
quaternion (see ``docs/architecture.md``). Submodules and shapes (B pairs, N points,
M = n_key keypoints, c' = sum of the last MLP_raw widths, d = transformer width):

* ``sa`` (:class:`~eliot_lo.model.pointnet2.SetAbstractionMSG`): points ``[B, N, 3 + C]``
  -> keypoints ``[B, M, 3]`` (FPS) and raw features ``[B, M, c']``. Run once per scan
  (:meth:`ELiOT.encode`), cached by the odometry loop when Q becomes the next P.
* ``irfe_pos`` (:class:`~eliot_lo.model.encoding.PositionalEncoding`, width c'): gamma(.).
* IRFE (inter-relation feature embedding): ``S = concat(gamma(p_i), gamma(q_i), f_i, g_i)``
  ``[B, M, 4c']`` -> ``irfe_proj`` (Linear) -> ``[B, M, d]``. Keypoint i of P is paired with
  keypoint i of Q *by FPS order* (the paper concatenates the two sets row by row; no
  nearest-neighbour matching is done), so the encoder must learn the association.
  With ``set_abstraction.q_centres = "p_keypoints"`` (not in the paper) g_i is instead
  ``sa.features_at(Q's points, centres p_i)`` and the gamma(q_i) slot holds gamma(p_i):
  f_i and g_i then describe the same place (FlowNet3D / PointPWC-style grouping). The
  ``ScanFeatures`` then also carry the scan's prepared points, so the cached path can
  group a cached Q around any P's keypoints; the decoder queries stay Q's own keypoints.
* ``encoder`` (:class:`~eliot_lo.model.transformer.TransformerEncoder`): the M tokens.
* ``decoder``: ``n_query`` queries from Q's first keypoints in FPS order:
  ``query_pos = query_proj(dec_pos(q))`` (3DETR's query_projection: Linear-ReLU-Linear-ReLU),
  initial content ``tgt = query_pos`` (``dec_init``; 3DETR: 0); cross-attention to the
  encoder memory with keys ``memory + dec_pos(p)``.
* ``head`` (:class:`~eliot_lo.model.head.PoseHead`): ``[B, n_query, d]`` -> dq ``[B, 8]``.

Input handling (:meth:`ELiOT.encode`): tensors ``[B, N, 3 + C]`` (or ``[N, 3 + C]`` for one
scan), any float dtype (cast to float32). Empty clouds or NaN / Inf coordinates raise
:class:`EliotError` (``prepare_scan`` filters them). Clouds with fewer than n_key distinct
points (e.g. scans padded by ``prepare_scan``) repeat the FPS order cyclically; balls with fewer than nsample points repeat their first
neighbour (see :mod:`eliot_lo.model.sampling`). With ``input.point_order = "hash"`` the
points are first put in an order that depends on their values only, so the output is
invariant to any permutation of the input.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import contextlib

import torch
from torch import Tensor, nn

from eliot_lo.errors import EliotError
from eliot_lo.model.config import ModelConfig
from eliot_lo.model.encoding import PositionalEncoding
from eliot_lo.model.head import PoseHead
from eliot_lo.model.pointnet2 import SetAbstractionMSG
from eliot_lo.model.flow import (
    CoarseStage, FlowEmbedding, KabschHead, PlaneHead, RefineStage, fit_pose, into_q, local_normals,
)
from eliot_lo.model.sampling import gather_points, knn_query
from eliot_lo.model.transformer import TransformerDecoder, TransformerEncoder

__all__ = ["ELiOT", "ScanFeatures", "build_model", "hash_order", "pair_autocast"]

NORMAL_K = 16  # neighbours of a keypoint's PCA normal (irfe.mode "knn")
# odd 64-bit mixing constants (as signed int64) for the point-order hash
_MIX = (-7046029254386353131, -4658895280553007687, 7640891576956012809, -2685821657736338717)


@dataclass
class ScanFeatures:
    """Per-scan output of :meth:`ELiOT.encode`, reusable as P or Q of any pair.

    xyz: keypoints ``[B, M, 3]`` in FPS order; features: raw features ``[B, M, c']``;
    pos: gamma(xyz) ``[B, M, c']``; index: position of each keypoint in the input ``[B, M]``;
    points: the checked, ordered input points ``[B, N, 3 + C]``, kept only by models that
    group Q around P's keypoints (``set_abstraction.q_centres = "p_keypoints"``) or match
    P's keypoints to Q's points (``irfe.mode = "knn"``), else None; point_features: the
    set-abstraction features at Q's candidate points ``[B, N_c, c']``, normals: the unit
    surface normal and planarity at each keypoint ``[B, M, 4]`` (both ``irfe.mode = "knn"``
    only).
    """

    xyz: Tensor
    features: Tensor
    pos: Tensor
    index: Tensor
    points: Tensor | None = None
    point_features: Tensor | None = None
    normals: Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.xyz.shape[0]

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> ScanFeatures:
        """Move to ``device``; cast floating tensors to ``dtype`` (indices stay int64)."""
        out = {}
        for f in fields(self):
            t = getattr(self, f.name)
            if t is not None:
                t = t.to(device=device, dtype=dtype if t.is_floating_point() else None)
            out[f.name] = t
        return ScanFeatures(**out)

    def detach(self) -> ScanFeatures:
        return ScanFeatures(
            **{f.name: _opt(getattr(self, f.name), Tensor.detach) for f in fields(self)}
        )

    def __getitem__(self, item) -> ScanFeatures:
        """Select batch elements (``feat[i]`` keeps a batch axis of 1 for an int)."""
        if isinstance(item, int):
            item = slice(item, item + 1 if item != -1 else None)
        return ScanFeatures(
            **{f.name: _opt(getattr(self, f.name), lambda t: t[item]) for f in fields(self)}
        )

    @staticmethod
    def cat(items: list[ScanFeatures]) -> ScanFeatures:
        """Concatenate along the batch axis (``points`` too when every item has them)."""
        out = {}
        for f in fields(ScanFeatures):
            ts = [getattr(x, f.name) for x in items]
            if any(t is None for t in ts):
                if not all(t is None for t in ts):
                    raise EliotError(f"cannot concatenate ScanFeatures with and without {f.name}")
                out[f.name] = None
            else:
                out[f.name] = torch.cat(ts)
        return ScanFeatures(**out)


def _opt(t: Tensor | None, fn) -> Tensor | None:
    return None if t is None else fn(t)


def hash_order(points: Tensor) -> Tensor:
    """A permutation ``[B, N]`` of each cloud that depends only on the point values.

    The float32 bit patterns of the (up to 4) columns are mixed into one int64 key per point
    (multiply by odd constants, xor, xorshift-multiply finaliser), and the points are sorted
    by it (stable). Equal points get equal keys, so any permutation of the input gives the
    same ordered cloud; different points collide with probability ~N^2 / 2^64.
    """
    bits = points[..., :4].to(torch.float32).contiguous().view(torch.int32).to(torch.int64)
    key = torch.zeros(points.shape[:-1], dtype=torch.int64, device=points.device)
    for j in range(bits.shape[-1]):
        key = (key ^ (bits[..., j] + j)) * _MIX[j]
        key = key ^ (key >> 29)
    key = (key ^ (key >> 32)) * _MIX[0]
    key = key ^ (key >> 29)
    return key.argsort(dim=-1, stable=True)


class ELiOT(nn.Module):
    """The ELiOT network (see the module docstring). Build it with :func:`build_model`."""

    def __init__(
        self,
        sa: SetAbstractionMSG,
        irfe_pos: PositionalEncoding,
        dec_pos: PositionalEncoding,
        encoder: TransformerEncoder,
        decoder: TransformerDecoder,
        head: PoseHead,
        *,
        enc_dim: int,
        dec_dim: int,
        n_query: int,
        point_order: str = "hash",
        memory_pos: bool = True,
        dec_init: str = "query",
        q_centres: str = "own",
        flow: FlowEmbedding | None = None,
        flow_points: int = 2048,
        refine: RefineStage | None = None,
        coarse: CoarseStage | None = None,
        config: ModelConfig | None = None,
    ):
        super().__init__()
        c = sa.out_dim
        self.sa = sa
        self.irfe_pos = irfe_pos
        self.flow = flow
        self.flow_points = int(flow_points)
        self.refine = refine
        self.coarse = coarse
        width = 4 * c if flow is None else 2 * c + flow.out_dim + 3 + 4
        self.irfe_proj = nn.Linear(width, enc_dim)
        self.encoder = encoder
        self.enc_to_dec = (
            nn.Identity() if enc_dim == dec_dim or decoder is None else nn.Linear(enc_dim, dec_dim)
        )
        self.dec_pos = dec_pos
        self.query_proj = None if decoder is None else nn.Sequential(
            nn.Linear(dec_dim, dec_dim), nn.ReLU(), nn.Linear(dec_dim, dec_dim), nn.ReLU()
        )
        self.decoder = decoder  # None with a KabschHead (it reads the encoder tokens)
        self.head = head
        self.n_query = n_query
        self.point_order = point_order
        self.memory_pos = memory_pos
        self.dec_init = dec_init
        if q_centres not in ("own", "p_keypoints"):
            raise EliotError(f"unknown q_centres {q_centres!r} ('own' or 'p_keypoints')")
        self.q_centres = q_centres
        self.config = config

    # ----------------------------------------------------------------- inputs

    def _check_points(self, points: Tensor) -> Tensor:
        if not isinstance(points, Tensor):
            raise EliotError(f"ELiOT expects torch tensors, got {type(points).__name__}")
        if points.dim() == 2:
            points = points[None]
        need = 3 + self.sa.in_features
        if points.dim() != 3 or points.shape[-1] < need:
            raise EliotError(
                f"ELiOT expects points [B, N, {need}] (x, y, z + {self.sa.in_features} "
                f"feature(s)), got shape {list(points.shape)}"
            )
        if points.shape[0] == 0 or points.shape[1] == 0:
            raise EliotError(f"ELiOT got an empty point cloud (shape {list(points.shape)})")
        points = points[..., :need]
        if not points.is_floating_point():
            raise EliotError(f"ELiOT expects float points, got {points.dtype}")
        points = points.to(torch.float32)
        if not torch.isfinite(points).all():
            raise EliotError(
                "point cloud contains NaN or Inf values; filter it first "
                "(eliot_lo.model.preprocess.prepare_scan drops such rows)"
            )
        return points

    # ----------------------------------------------------------------- stages

    def encode(self, points: Tensor) -> ScanFeatures:
        """Keypoints and raw features of scans ``[B, N, 3 + C]`` (the cacheable part)."""
        points = self._check_points(points)
        if self.point_order == "hash":
            order = hash_order(points)
            points = gather_points(points, order)
        else:
            order = None
        xyz = points[..., :3].contiguous()
        feats = points[..., 3:].contiguous() if self.sa.in_features else None
        cand = cand_feats = normals = None
        if self.flow is not None:
            # keypoints (P's role) and candidate points (Q's role), both with kNN grouping
            fps_idx = self.sa.sample(xyz)
            new_xyz = gather_points(xyz, fps_idx)
            stride = max(1, xyz.shape[1] // self.flow_points)
            cand = xyz[:, ::stride][:, : self.flow_points].contiguous()  # B x N_c x 3
            centres = torch.cat([new_xyz, cand], dim=1)
            m = new_xyz.shape[1]
            # one k-d tree query serves both grouping scales and the normals' 16 neighbours
            nb = knn_query(xyz, centres, max(max(self.sa.nsamples), NORMAL_K))
            both = self.sa.features_knn(xyz, feats, centres, nb)
            new_feats, cand_feats = both[:, :m], both[:, m:]
            normals = local_normals(xyz, new_xyz, NORMAL_K, nb[:, :m])
        else:
            new_xyz, new_feats, fps_idx = self.sa(xyz, feats)
        index = fps_idx if order is None else order.gather(1, fps_idx)
        pos = self.irfe_pos(new_xyz)
        kept = points if self.q_centres == "p_keypoints" else cand
        return ScanFeatures(
            xyz=new_xyz, features=new_feats, pos=pos, index=index, points=kept,
            point_features=cand_feats, normals=normals,
        )  # fmt: skip

    def _q_features(self, feat_p: ScanFeatures, feat_q: ScanFeatures) -> tuple[Tensor, Tensor]:
        """(gamma slot, raw features) of Q's half of the IRFE tokens (see ``q_centres``)."""
        if self.q_centres == "own":
            return feat_q.pos, feat_q.features
        if feat_q.points is None:
            raise EliotError(
                "this model groups Q around P's keypoints (set_abstraction.q_centres = "
                "'p_keypoints') and needs Q's points: encode Q with this model"
            )
        pts = feat_q.points
        xyz = pts[..., :3].contiguous()
        feats = pts[..., 3:].contiguous() if self.sa.in_features else None
        return feat_p.pos, self.sa.features_at(xyz, feats, feat_p.xyz)

    def forward_features(
        self, feat_p: ScanFeatures, feat_q: ScanFeatures, return_attention: bool = False
    ) -> dict[str, Tensor]:
        """The pair stage: IRFE, transformer and head -> ``{"dq", "dq_raw"[, "attention", ...]}``.

        ``dq`` ``[B, 8]``: canonical unit dual quaternion of ``T_P_Q``; ``dq_raw``: the 8
        head outputs before the projection (for the losses). With ``return_attention``:
        ``attention`` ``[B, n_query, n_key]`` (last decoder layer's cross-attention, mean
        over heads; row j = query keypoint j of Q, column i = keypoint i of P),
        ``keypoints_p`` ``[B, n_key, 3]`` and ``keypoints_q`` ``[B, n_query, 3]``.
        """
        if feat_p.batch_size != feat_q.batch_size:
            raise EliotError(
                f"P and Q batch sizes differ ({feat_p.batch_size} vs {feat_q.batch_size})"
            )
        if self.flow is not None:
            return self._forward_flow(feat_p, feat_q, return_attention)
        if self.training and self.head.uses_batchnorm_fc and feat_p.batch_size == 1:
            raise EliotError(
                "training with batch size 1 is impossible with batch norm in MLP_fc; "
                "use a batch of at least 2 or set head.fc_norm to 'ln' or 'none'"
            )
        q_pos, g = self._q_features(feat_p, feat_q)
        s = torch.cat([feat_p.pos, q_pos, feat_p.features, g], dim=-1)
        memory = self.enc_to_dec(self.encoder(self.irfe_proj(s)))  # B x M x d
        q_xyz = feat_q.xyz[:, : self.n_query]
        query_pos = self.query_proj(self.dec_pos(q_xyz))  # B x n_query x d
        memory_pos = self.dec_pos(feat_p.xyz) if self.memory_pos else None
        tgt = query_pos if self.dec_init == "query" else torch.zeros_like(query_pos)
        out, attn = self.decoder(tgt, memory, query_pos, memory_pos, need_weights=return_attention)
        dq, raw = self.head(out)
        result = {"dq": dq, "dq_raw": raw}
        if return_attention:
            result.update(attention=attn, keypoints_p=feat_p.xyz, keypoints_q=q_xyz)
        return result

    def _forward_flow(
        self, feat_p: ScanFeatures, feat_q: ScanFeatures, return_attention: bool
    ) -> dict[str, Tensor]:
        """``irfe.mode = "knn"``: flow embedding, encoder, then the regression or Kabsch head."""
        if feat_q.points is None or feat_q.point_features is None:
            raise EliotError(
                "this model matches P's keypoints to Q's points (irfe.mode = 'knn') and needs "
                "Q's points and per-point features: encode Q with this model"
            )
        q_xyz_all = feat_q.points[..., :3].contiguous()
        normals = feat_p.normals
        look = feat_p.xyz  # where the main pass looks for P's keypoints in Q
        init = None
        if self.coarse is not None:
            dq0, T0, q_hat0, valid0, p0 = self.coarse(
                feat_p.xyz, feat_p.features, q_xyz_all, feat_q.point_features, normals
            )
            look = into_q(feat_p.xyz, T0)
            init = {"dq_init": dq0, "q_hat_init": q_hat0, "valid_init": valid0, "keypoints_init": p0}
        e, q_hat, valid = self.flow(look, feat_p.features, q_xyz_all, feat_q.point_features)
        flow = (q_hat - feat_p.xyz).to(e.dtype)
        n_feat = torch.cat([normals[..., :3].abs(), normals[..., 3:]], dim=-1).to(e.dtype)
        s = torch.cat([feat_p.pos, e, feat_p.features, flow, n_feat], dim=-1)
        memory = self.encoder(self.irfe_proj(s))  # B x M x d
        if isinstance(self.head, (KabschHead, PlaneHead)):
            n_p = normals[..., :3]
            dq, weights, T1, dq_k = fit_pose(self.head, memory, feat_p.xyz, q_hat, valid, n_p)
            result = {"dq": dq, "q_hat": q_hat, "weights": weights, "valid": valid,
                      "keypoints_p": feat_p.xyz}  # fmt: skip
            if dq_k is not None:  # the plane head's Kabsch start
                result["dq_coarse"] = dq_k
            if self.refine is not None:  # the refined pose is the output; the first one is kept
                dq2, q_hat2, valid2, w2 = self.refine(
                    memory, feat_p.xyz, feat_p.features, q_xyz_all, feat_q.point_features, T1, n_p
                )
                result.update(dq=dq2, q_hat=q_hat2, valid=valid2, weights=w2, dq_coarse=dq,
                              q_hat_coarse=q_hat, valid_coarse=valid)  # fmt: skip
            if init is not None:
                result.update(init)
            return result
        memory = self.enc_to_dec(memory)
        q_xyz = feat_q.xyz[:, : self.n_query]
        query_pos = self.query_proj(self.dec_pos(q_xyz))
        memory_pos = self.dec_pos(feat_p.xyz) if self.memory_pos else None
        tgt = query_pos if self.dec_init == "query" else torch.zeros_like(query_pos)
        out, attn = self.decoder(tgt, memory, query_pos, memory_pos, need_weights=return_attention)
        dq, raw = self.head(out)
        result = {"dq": dq, "dq_raw": raw, "q_hat": q_hat, "valid": valid, "keypoints_p": feat_p.xyz}
        if return_attention:
            result.update(attention=attn, keypoints_q=q_xyz)
        return result

    def forward(
        self, points_p: Tensor, points_q: Tensor, return_attention: bool = False
    ) -> dict[str, Tensor]:
        """``T_P_Q`` for pairs of scans ``[B, N, 3 + C]``; see :meth:`forward_features`."""
        points_p, points_q = self._check_points(points_p), self._check_points(points_q)
        if points_p.shape[0] != points_q.shape[0]:
            raise EliotError(
                f"P and Q batch sizes differ ({points_p.shape[0]} vs {points_q.shape[0]})"
            )
        if points_p.shape == points_q.shape:  # one set-abstraction pass for both scans
            both = self.encode(torch.cat([points_p, points_q]))
            B = points_p.shape[0]
            feat_p, feat_q = both[:B], both[B:]
        else:
            feat_p, feat_q = self.encode(points_p), self.encode(points_q)
        return self.forward_features(feat_p, feat_q, return_attention=return_attention)


def pair_autocast(device: torch.device | str, precision: str = "auto"):
    """Autocast context for inference of the pair stage (``forward_features``).

    'fp32': no autocast; 'bf16': bfloat16 autocast (matmuls and attention; the pose MLP stays
    float32); 'auto': bf16 on CUDA GPUs that support it and on CPUs with AMX tiles (where
    bf16 matmuls run ~7x faster than float32), else fp32.

    Accuracy: on a tiny model overfitted to 8 rigid pairs (0.5 mm translation error in
    fp32), bf16 moved the predicted translations by up to 3.7 mm. Use fp32 where the last
    millimetres matter and bf16 where the frame rate does.
    """
    device = torch.device(device)
    if precision == "auto":
        if device.type == "cuda":
            use = torch.cuda.is_bf16_supported()
        else:
            amx = getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
            use = device.type == "cpu" and bool(amx())
        precision = "bf16" if use else "fp32"
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    if precision == "fp32":
        return contextlib.nullcontext()
    raise EliotError(f"unknown precision {precision!r} (fp32, bf16 or auto)")


def build_model(cfg: ModelConfig | str) -> ELiOT:
    """Build an :class:`ELiOT` from a config (or a preset name / YAML path)."""
    if not isinstance(cfg, ModelConfig):
        from eliot_lo.model.config import load_model_config

        cfg = load_model_config(cfg)
    sa_cfg, pe, tr, hd = cfg.set_abstraction, cfg.pos_encoding, cfg.transformer, cfg.head
    sa = SetAbstractionMSG(
        n_key=sa_cfg.n_key,
        radii=sa_cfg.radii,
        nsamples=sa_cfg.nsample,
        mlps=sa_cfg.mlp,
        in_features=cfg.input.in_features,
        normalize_xyz=sa_cfg.normalize_xyz,
        backend=sa_cfg.backend,
        fps=sa_cfg.fps,
    )
    pe_args = dict(
        kind=pe.kind, gauss_scale=pe.gauss_scale, normalize=pe.normalize, bounds=pe.bounds,
        bounds_min=pe.bounds_min, bounds_max=pe.bounds_max,
    )  # fmt: skip
    irfe_pos = PositionalEncoding(sa.out_dim, seed=cfg.seed, **pe_args)
    dec_pos = PositionalEncoding(tr.dec_dim, seed=cfg.seed + 1, **pe_args)
    encoder = TransformerEncoder(
        tr.enc_layers, tr.enc_dim, tr.enc_heads, tr.enc_ffn, tr.enc_dropout, tr.enc_activation
    )
    flow = None
    if cfg.irfe.mode == "knn":
        flow = FlowEmbedding(
            sa.out_dim, cfg.irfe.mlp, cfg.irfe.k, cfg.irfe.radius, backend=sa_cfg.backend
        )
    refine = coarse = None
    if hd.kind in ("kabsch", "plane"):  # read the encoder tokens: no decoder, no MLP_pn / MLP_fc
        decoder = None
        plane = (hd.plane_iters, hd.plane_point_weight) if hd.kind == "plane" else None
        if plane is None:
            head = KabschHead(tr.enc_dim, hd.weight_hidden)
        else:
            head = PlaneHead(tr.enc_dim, hd.weight_hidden, *plane)
        if cfg.irfe.refine_radius is not None:
            refine = RefineStage(
                sa.out_dim, tr.enc_dim, cfg.irfe.mlp, cfg.irfe.refine_k or cfg.irfe.k,
                cfg.irfe.refine_radius, hd.weight_hidden, backend=sa_cfg.backend, plane=plane,
            )  # fmt: skip
        if cfg.irfe.coarse_radius is not None and cfg.irfe.mode == "knn":
            coarse = CoarseStage(
                sa.out_dim, cfg.irfe.mlp, cfg.irfe.coarse_k, cfg.irfe.coarse_radius, hd.weight_hidden,
                stride=cfg.irfe.coarse_stride, backend=sa_cfg.backend, plane=plane,
            )  # fmt: skip
    else:
        decoder = TransformerDecoder(
            tr.dec_layers, tr.dec_dim, tr.dec_heads, tr.dec_ffn, tr.dec_dropout, tr.dec_activation
        )
        head = PoseHead(hd.pn, hd.fc, pn_norm=hd.pn_norm, fc_norm=hd.fc_norm, dropout=hd.dropout)
    return ELiOT(
        sa, irfe_pos, dec_pos, encoder, decoder, head,
        enc_dim=tr.enc_dim, dec_dim=tr.dec_dim, n_query=tr.dec_n_query,
        point_order=cfg.input.point_order, memory_pos=tr.memory_pos, dec_init=tr.dec_init,
        q_centres=sa_cfg.q_centres, flow=flow, flow_points=cfg.irfe.q_points, refine=refine, coarse=coarse, config=cfg,
    )  # fmt: skip
