"""What both ELiOT networks share: per-scan features, input checks, the token encoder.

:class:`PairNetwork` is the base of the paper's network (:class:`eliot_lo.model.eliot.ELiOT`)
and of the correspondence network (:class:`eliot_lo.model.correspondence.CorrespondenceELiOT`).
It holds the shared encoder: the PointNet++ set abstraction run on each scan (``sa``), the
IRFE positional code gamma(.) (``irfe_pos``), the projection of the IRFE tokens to the
transformer width (``irfe_proj``; its input width is the subclass's token) and the
transformer encoder over P's tokens (``encoder``); optionally the 3DETR decoder and the
regression head (:meth:`PairNetwork._init_decoder`, :meth:`PairNetwork._decode`). A subclass
implements ``encode(points) -> ScanFeatures`` (the cacheable per-scan part) and
``forward_features(feat_p, feat_q)`` (the pair stage); :meth:`PairNetwork.forward` runs both.

Input handling (:meth:`PairNetwork._check_points`): tensors ``[B, N, 3 + C]`` (or ``[N, 3 + C]``
for one scan), any float dtype (cast to float32). Empty clouds or NaN / Inf coordinates raise
:class:`EliotError` (``prepare_scan`` filters them). With ``input.point_order = "hash"`` the
points are first put in an order that depends on their values only (:func:`hash_order`), so
the output is invariant to any permutation of the input.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor, nn

from eliot_lo.errors import EliotError
from eliot_lo.model.config import ModelConfig
from eliot_lo.model.encoding import PositionalEncoding
from eliot_lo.model.head import PoseHead
from eliot_lo.model.pointnet2 import SetAbstractionMSG
from eliot_lo.model.sampling import gather_points
from eliot_lo.model.transformer import TransformerDecoder, TransformerEncoder

__all__ = ["PairNetwork", "ScanFeatures", "hash_order"]

# odd 64-bit mixing constants (as signed int64) for the point-order hash
_MIX = (-7046029254386353131, -4658895280553007687, 7640891576956012809, -2685821657736338717)


@dataclass
class ScanFeatures:
    """Per-scan output of a network's ``encode``, reusable as P or Q of any pair.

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


class PairNetwork(nn.Module):
    """The shared encoder of both ELiOT networks (see the module docstring).

    ``irfe_proj`` maps the subclass's IRFE token to the encoder width ``d``; ``stages``: the
    subclass's modules that make the token (registered after ``irfe_pos``); ``config`` is
    the :class:`ModelConfig` the network was built from (kept for export).
    """

    def __init__(
        self,
        sa: SetAbstractionMSG,
        irfe_pos: PositionalEncoding,
        irfe_proj: nn.Linear,
        encoder: TransformerEncoder,
        *,
        stages: dict[str, nn.Module | None] | None = None,
        point_order: str = "hash",
        config: ModelConfig | None = None,
    ):
        super().__init__()
        self.sa = sa
        self.irfe_pos = irfe_pos
        # a subclass's own modules come before the token projection: the registration order
        # is the parameter order, which optimizer states in training checkpoints rely on
        for name, module in (stages or {}).items():
            setattr(self, name, module)
        self.irfe_proj = irfe_proj
        self.encoder = encoder
        self.point_order = point_order
        self.config = config

    def _init_decoder(
        self, decoder: TransformerDecoder, dec_pos: PositionalEncoding, head: PoseHead, *,
        enc_dim: int, dec_dim: int, n_query: int, memory_pos: bool, dec_init: str,
    ) -> None:  # fmt: skip
        """The 3DETR decoder and the paper's regression head: ``n_query`` queries from Q's
        first keypoints, ``query_pos = query_proj(dec_pos(q))`` (3DETR's query projection:
        Linear-ReLU-Linear-ReLU), initial content ``tgt = query_pos`` (``dec_init = "query"``;
        3DETR: zeros), cross-attention to the encoder memory with keys ``memory + dec_pos(p)``
        (``memory_pos``)."""
        self.enc_to_dec = nn.Identity() if enc_dim == dec_dim else nn.Linear(enc_dim, dec_dim)
        self.dec_pos = dec_pos
        self.query_proj = nn.Sequential(
            nn.Linear(dec_dim, dec_dim), nn.ReLU(), nn.Linear(dec_dim, dec_dim), nn.ReLU()
        )
        self.decoder = decoder
        self.head = head
        self.n_query = n_query
        self.memory_pos = memory_pos
        self.dec_init = dec_init

    def _decode(
        self, memory: Tensor, p_xyz: Tensor, q_xyz: Tensor, return_attention: bool
    ) -> dict[str, Tensor]:
        """Encoder memory ``[B, M, d]`` of P's keypoints ``p_xyz`` and Q's keypoints ``q_xyz``
        -> ``{"dq", "dq_raw"[, "attention", "keypoints_q"]}`` through the decoder and head."""
        memory = self.enc_to_dec(memory)
        q_xyz = q_xyz[:, : self.n_query]
        query_pos = self.query_proj(self.dec_pos(q_xyz))  # B x n_query x d
        memory_pos = self.dec_pos(p_xyz) if self.memory_pos else None
        tgt = query_pos if self.dec_init == "query" else torch.zeros_like(query_pos)
        out, attn = self.decoder(tgt, memory, query_pos, memory_pos, need_weights=return_attention)
        dq, raw = self.head(out)
        result = {"dq": dq, "dq_raw": raw}
        if return_attention:
            result.update(attention=attn, keypoints_q=q_xyz)
        return result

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

    def _ordered(self, points: Tensor) -> tuple[Tensor, Tensor | None, Tensor, Tensor | None]:
        """Checked points in the network's order -> ``(points, order or None, xyz, features or None)``."""
        points = self._check_points(points)
        order = None
        if self.point_order == "hash":
            order = hash_order(points)
            points = gather_points(points, order)
        xyz = points[..., :3].contiguous()
        feats = points[..., 3:].contiguous() if self.sa.in_features else None
        return points, order, xyz, feats

    @staticmethod
    def _check_batch(feat_p: ScanFeatures, feat_q: ScanFeatures) -> None:
        if feat_p.batch_size != feat_q.batch_size:
            raise EliotError(
                f"P and Q batch sizes differ ({feat_p.batch_size} vs {feat_q.batch_size})"
            )

    def upgrade_state(self, state: dict, prefix: str = "") -> dict:
        """A state dict of an older layout of this network in the current one (in place;
        keys under ``prefix``). Used by :func:`eliot_lo.model.serialization.load_weights`
        and by every ``load_state_dict`` (training checkpoints). The base has nothing to do."""
        return state

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        self.upgrade_state(state_dict, prefix)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def encode(self, points: Tensor) -> ScanFeatures:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward_features(
        self, feat_p: ScanFeatures, feat_q: ScanFeatures, return_attention: bool = False
    ) -> dict[str, Tensor]:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(
        self, points_p: Tensor, points_q: Tensor, return_attention: bool = False
    ) -> dict[str, Tensor]:
        """``T_P_Q`` for pairs of scans ``[B, N, 3 + C]``; see ``forward_features``."""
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
