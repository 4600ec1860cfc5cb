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

The shared parts (set abstraction, gamma(.), token projection, transformer encoder, the
decoder and regression head, the input checks) live in :class:`~eliot_lo.model.network.PairNetwork`;
the correspondence network (``irfe.mode = "knn"``, not in the paper) is
:class:`~eliot_lo.model.correspondence.CorrespondenceELiOT`. :func:`build_model` builds
either from a :class:`ModelConfig`. Clouds with fewer than n_key distinct points (e.g.
scans padded by ``prepare_scan``) repeat the FPS order cyclically; balls with fewer than
nsample points repeat their first neighbour (see :mod:`eliot_lo.model.sampling`).
"""

from __future__ import annotations

import contextlib

import torch
from torch import Tensor, nn

from eliot_lo.errors import EliotError
from eliot_lo.model.config import ModelConfig
from eliot_lo.model.correspondence import CorrespondenceELiOT
from eliot_lo.model.encoding import PositionalEncoding
from eliot_lo.model.flow import CoarseStage, FlowEmbedding, KabschHead, PlaneHead, RefineStage
from eliot_lo.model.head import PoseHead
from eliot_lo.model.network import PairNetwork, ScanFeatures, hash_order
from eliot_lo.model.pointnet2 import SetAbstractionMSG
from eliot_lo.model.transformer import TransformerDecoder, TransformerEncoder

__all__ = ["CorrespondenceELiOT", "ELiOT", "PairNetwork", "ScanFeatures", "build_model", "hash_order",
           "pair_autocast", "with_keypoints"]


class ELiOT(PairNetwork):
    """The paper's ELiOT network (see the module docstring). Build it with :func:`build_model`."""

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
        config: ModelConfig | None = None,
    ):
        if q_centres not in ("own", "p_keypoints"):
            raise EliotError(f"unknown q_centres {q_centres!r} ('own' or 'p_keypoints')")
        super().__init__(sa, irfe_pos, nn.Linear(4 * sa.out_dim, enc_dim), encoder,
                         point_order=point_order, config=config)  # fmt: skip
        self._init_decoder(decoder, dec_pos, head, enc_dim=enc_dim, dec_dim=dec_dim, n_query=n_query,
                           memory_pos=memory_pos, dec_init=dec_init)  # fmt: skip
        self.q_centres = q_centres

    def encode(self, points: Tensor) -> ScanFeatures:
        """Keypoints and raw features of scans ``[B, N, 3 + C]`` (the cacheable part)."""
        points, order, xyz, feats = self._ordered(points)
        new_xyz, new_feats, fps_idx = self.sa(xyz, feats)
        index = fps_idx if order is None else order.gather(1, fps_idx)
        kept = points if self.q_centres == "p_keypoints" else None
        return ScanFeatures(xyz=new_xyz, features=new_feats, pos=self.irfe_pos(new_xyz), index=index, points=kept)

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
        self._check_batch(feat_p, feat_q)
        if self.training and self.head.uses_batchnorm_fc and feat_p.batch_size == 1:
            raise EliotError(
                "training with batch size 1 is impossible with batch norm in MLP_fc; "
                "use a batch of at least 2 or set head.fc_norm to 'ln' or 'none'"
            )
        q_pos, g = self._q_features(feat_p, feat_q)
        s = torch.cat([feat_p.pos, q_pos, feat_p.features, g], dim=-1)
        memory = self.encoder(self.irfe_proj(s))  # B x M x d
        result = self._decode(memory, feat_p.xyz, feat_q.xyz, return_attention)
        if return_attention:
            result["keypoints_p"] = feat_p.xyz
        return result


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


def build_model(cfg: ModelConfig | str) -> ELiOT | CorrespondenceELiOT:
    """Build the network of a config (or a preset name / YAML path): :class:`ELiOT` for
    ``irfe.mode = "fps_pairing"`` (the paper), :class:`CorrespondenceELiOT` for ``"knn"``."""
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
                passes=cfg.irfe.refine_passes,
            )  # fmt: skip
        if cfg.irfe.coarse_radius is not None and cfg.irfe.mode == "knn":
            coarse = CoarseStage(
                sa.out_dim, cfg.irfe.mlp, cfg.irfe.coarse_k, cfg.irfe.coarse_radius, hd.weight_hidden,
                stride=cfg.irfe.coarse_stride, backend=sa_cfg.backend, plane=plane,
                check_radius=cfg.irfe.coarse_check_radius, close_band=cfg.irfe.coarse_rerun_band,
            )  # fmt: skip
    else:
        decoder = TransformerDecoder(
            tr.dec_layers, tr.dec_dim, tr.dec_heads, tr.dec_ffn, tr.dec_dropout, tr.dec_activation
        )
        head = PoseHead(hd.pn, hd.fc, pn_norm=hd.pn_norm, fc_norm=hd.fc_norm, dropout=hd.dropout)
    dec = dict(enc_dim=tr.enc_dim, dec_dim=tr.dec_dim, n_query=tr.dec_n_query, memory_pos=tr.memory_pos,
               dec_init=tr.dec_init)  # fmt: skip
    if flow is None:
        return ELiOT(sa, irfe_pos, dec_pos, encoder, decoder, head, **dec, point_order=cfg.input.point_order,
                     q_centres=sa_cfg.q_centres, config=cfg)  # fmt: skip
    decoding = {} if decoder is None else dict(decoder=decoder, dec_pos=dec_pos, **dec)
    return CorrespondenceELiOT(
        sa, irfe_pos, encoder, flow, head, enc_dim=tr.enc_dim, flow_points=cfg.irfe.q_points, refine=refine,
        coarse=coarse, rerun_radius=cfg.irfe.coarse_rerun_radius, point_order=cfg.input.point_order, config=cfg,
        **decoding,
    )  # fmt: skip


def with_keypoints(model: ELiOT | CorrespondenceELiOT, keypoints: int | None, path=None):
    """``model`` run with ``keypoints`` per scan (``set_abstraction.n_key``): its tensors in
    the network built from the config with that count (no parameter depends on it); ``None``
    or the model's own count: ``model`` itself. A count the config refuses (below the
    decoder's queries) is an :class:`EliotError` naming ``path`` (the weights file)."""
    from pydantic import ValidationError

    cfg = model.config
    if keypoints is None or int(keypoints) == cfg.set_abstraction.n_key:
        return model
    data = cfg.model_dump(mode="json")
    data["set_abstraction"]["n_key"] = int(keypoints)
    try:
        changed = ModelConfig.model_validate(data)
    except ValidationError as exc:
        reason = "; ".join(e["msg"] for e in exc.errors())
        raise EliotError(f"keypoints {keypoints}: {reason}", path=path) from None
    out = build_model(changed)
    out.load_state_dict(model.state_dict(), strict=True)
    return out.to(next(model.parameters()).device).train(model.training)
