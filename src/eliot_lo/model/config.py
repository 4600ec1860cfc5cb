"""Typed configuration of the ELiOT network, and its YAML presets.

``kitti`` is Table I of Lee, Nam & Shim, "ELiOT: End-to-end LiDAR Odometry using
Transformer Framework" exactly; ``tiny`` is a few-thousand-parameter cousin for CPU tests
and demos. A YAML file only lists what differs from the defaults (which are Table I), e.g.::

    name: my-model
    set_abstraction: {n_key: 512}
    transformer: {dec_n_query: 512}

Choices the paper leaves open are settings, documented on the field:

* ``set_abstraction.nsample`` is Table I's "L = 64": read as the number of neighbours per
  ball query (``nsample`` in PointNet++ / 3DETR), one per radius.
* ``input.point_order``: how the input points are ordered before FPS / ball query, which
  both depend on index order (see :class:`InputConfig`).
* ``input.num_points``: the point budget per scan before FPS (a speed setting).
* ``set_abstraction.q_centres``: Q's IRFE features around Q's own keypoints (paired with
  P's by FPS order, the paper) or around P's keypoints (FlowNet3D-style, same places).
* ``pos_encoding.bounds``: what "normalized" Fourier features are normalised against.
* ``transformer.dec_n_query`` / ``dec_init`` / ``memory_pos``: how the decoder queries are
  formed from Q's keypoints (3DETR's query projection) and what they start from.
* ``head.pn_norm`` / ``head.fc_norm``: batch norm as in the PointNet lineage, or layer norm.
* ``irfe.mode`` / ``head.kind``: the paper's FPS-order pairing and regression head, or a
  kNN flow embedding with soft correspondences and a weighted-Kabsch head (FlowNet3D /
  DeepCLR / DCP lineage; what the CPU-trained ``small_flow`` preset uses).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from eliot_lo.errors import EliotError
from eliot_lo.io.config import deep_merge, load_tree, locate, preset_names

__all__ = [
    "InputConfig",
    "SetAbstractionConfig",
    "IRFEConfig",
    "PositionalEncodingConfig",
    "TransformerConfig",
    "HeadConfig",
    "ModelConfig",
    "load_model_config",
    "list_presets",
    "PRESETS",
]

PRESET_DIR = Path(__file__).with_name("presets")
# Every YAML file in eliot_lo/model/presets is a preset, named by its stem.
PRESETS = preset_names(PRESET_DIR)

Norm = Literal["bn", "ln", "none"]
Activation = Literal["relu", "gelu"]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class InputConfig(_Section):
    """What the network is fed and how the points are ordered."""

    num_points: int = Field(8192, ge=1, description=(
        "Point budget per scan after preprocessing (prepare_scan): the network sees this many "
        "points; FPS picks the keypoints among them. Not in the paper: a speed setting (FPS "
        "costs O(num_points * n_key); 8192 of a 120k-point scan keeps the kitti preset "
        "near 10 Hz on 2 CPU cores)."))
    min_range: float | None = Field(None, ge=0.0, description="drop points closer than this (m)")
    max_range: float | None = Field(None, gt=0.0, description="drop points farther than this (m)")
    in_features: int = Field(1, ge=0, description=(
        "Point features after x, y, z fed to the set abstraction: 1 = intensity, on [0, 1] "
        "(the eliot method maps stored intensities onto it, EliotConfig.intensity_scale); "
        "0 = geometry only (intensity scales differ by sensor and driver)."))
    ground_share: float | None = Field(None, gt=0.0, le=1.0, description=(
        "Ground-aware point budget (not in the paper): at most "
        "this share of num_points is drawn from points below ground_z, the rest from the points "
        "above it (all of them when there are fewer; ground fills any remainder). A random "
        "budget over a LiDAR scan is mostly the dense near-range ground rings, which look alike "
        "whatever the motion. None: one uniform draw (the shipped weights)."))
    ground_z: float = Field(-1.2, description=(
        "Height (m, sensor frame) below which a point counts as ground for ground_share "
        "(KITTI's HDL-64 sits 1.73 m above the road)."))
    budget: Literal["random", "voxel"] = Field("random", description=(
        "How the num_points are chosen (eliot_lo.model.preprocess). 'random': a seeded random "
        "draw of the scan's points, so the budget follows the sensor's density (mostly near "
        "ground rings) and the seed moves the result. 'voxel': voxel centroids of voxel_size "
        "cubes, a hash-chosen subset of the cubes when there are more: density per surface "
        "area whatever the sensor, the same points on every run. Not in the paper (which "
        "feeds KITTI's HDL-64 only); the voxel grid is KISS-ICP's and small_gicp's."))
    voxel_size: float = Field(0.3, gt=0.0, description="cube edge of the 'voxel' budget (m)")
    point_order: Literal["hash", "as_given"] = Field("hash", description=(
        "FPS (start at index 0, as the pointnet2 CUDA op) and ball query (first nsample "
        "points in index order) depend on the order of the points. 'hash': points are first "
        "sorted by a hash of their values (a pseudo-random order that is a function of the "
        "set only), so the network is exactly invariant to the order of its input and the "
        "ball-query neighbours are an unbiased subset. 'as_given': the pointnet2 behaviour "
        "on the given order."))


class SetAbstractionConfig(_Section):
    """PointNet++ multi-scale-grouping set abstraction (Table I: n_key, MLP_raw, radii, L)."""

    n_key: int = Field(1024, ge=1, description="keypoints per scan (farthest point sampling)")
    radii: list[float] = Field([0.5, 1.0], min_length=1, description="ball radii (m)")
    nsample: list[int] = Field([64, 64], min_length=1, description=(
        "Neighbours per ball query, one per radius: Table I's 'L = 64' read as PointNet++'s "
        "nsample."))
    mlp: list[list[int]] = Field([[16, 16, 32], [16, 16, 32]], min_length=1, description=(
        "MLP_raw: shared-MLP widths per scale (after the 3 + in_features input channels)."))
    normalize_xyz: bool = Field(False, description=(
        "divide grouped offsets by the radius (PointNet++ normalize_xyz, default off)"))
    backend: Literal["auto", "reference"] = Field("auto", description=(
        "'auto': fast FPS / ball query for the tensor's device (fpsample + k-d tree on CPU, "
        "chunked tensor ops on GPU), all exactly equal to 'reference' (brute force torch)."))
    fps: Literal["exact", "bucket"] = Field("exact", description=(
        "Keypoint sampler. 'exact': farthest point sampling as PointNet++ defines it (the "
        "paper's; keypoint i is the i-th FPS pick, which the paper's FPS-order pairing relies "
        "on). 'bucket': the QuickFPS bucket algorithm (fpsample.bucket_fps_kdline_sampling, "
        "height 5) on CPU, a farthest-point sample of the same coverage (largest distance of a "
        "point to its nearest keypoint 0.83 m against 0.82 m on a simulated 4096-point scan, "
        "512 keypoints) in ~1.6 ms instead of ~5.5 ms, but other indices in another order: "
        "for irfe.mode 'knn', whose tokens do not depend on the keypoint order; exact FPS on "
        "GPUs and without fpsample."))
    q_centres: Literal["own", "p_keypoints"] = Field("own", description=(
        "Where Q's raw features g_i of the IRFE token S_i = [gamma(p_i), gamma(q_i), f_i, g_i] "
        "are taken. 'own' (the paper): around Q's own FPS keypoints q_i, so token i pairs "
        "keypoint i of P with keypoint i of Q by FPS order, two unrelated places. "
        "'p_keypoints' (FlowNet3D / PointPWC-style grouping, not in the paper): the same set "
        "abstraction (shared weights) groups Q's points in balls around P's keypoints p_i, so "
        "f_i and g_i describe the same place in both scans and their difference encodes the "
        "motion; the centres are shared, so the gamma(q_i) slot holds gamma(p_i) (the token "
        "keeps its width 4c' and the weights their shapes). The decoder queries stay Q's own "
        "first FPS keypoints (as in 'own'), so Q is still sampled and encoded on its own "
        "(which the sequential path reuses when Q becomes the next P)."))

    @model_validator(mode="after")
    def _check(self) -> SetAbstractionConfig:
        if not (len(self.radii) == len(self.nsample) == len(self.mlp)):
            raise ValueError("radii, nsample and mlp need one entry per scale")
        if any(r <= 0 for r in self.radii) or any(k < 1 for k in self.nsample):
            raise ValueError("radii must be > 0 and nsample >= 1")
        if any(len(m) == 0 or min(m) < 1 for m in self.mlp):
            raise ValueError("every mlp scale needs at least one positive width")
        return self

    @property
    def out_dim(self) -> int:
        """c': width of the concatenated per-keypoint features."""
        return sum(m[-1] for m in self.mlp)


class IRFEConfig(_Section):
    """How the tokens of P and Q are related before the transformer (the IRFE stage).

    ``mode``: 'fps_pairing' (the paper): token i is ``[gamma(p_i), gamma(q_i), f_i, g_i]``,
    keypoint i of P next to keypoint i of Q by FPS order, no matching. 'knn' (not in the
    paper; the flow embedding of its lineage, FlowNet3D / DeepCLR, see
    :mod:`eliot_lo.model.flow`): for each keypoint p_i of P, ``k`` candidate points of Q
    inside ``radius`` metres (a random subset of the ball, so that no motion is preferred),
    an MLP (``mlp`` widths) over ``[q_j - p_i, f_i, g_j]``, max pooled, plus a learned soft
    correspondence ``q_hat_i``; token i is ``[gamma(p_i), e_i, f_i, q_hat_i - p_i]``. Q's set
    abstraction then runs at every prepared point (dense features), not only at its
    keypoints. ``radius`` bounds the motion a keypoint can follow: 3 m covers 25 m/s at
    10 Hz plus a few degrees of yaw at 30 m.
    """

    mode: Literal["fps_pairing", "knn"] = "fps_pairing"
    k: int = Field(64, ge=1, description="candidates of Q per keypoint of P ('knn')")
    radius: float = Field(3.0, gt=0.0, description="candidate ball radius in metres ('knn')")
    mlp: list[int] = Field([64, 64], min_length=1, description="flow-embedding MLP widths ('knn')")
    q_points: int = Field(2048, ge=1, description=(
        "Q's candidate points ('knn'): an evenly strided subset of the prepared points (in "
        "the hash order a random one), each with set-abstraction features from its nearest "
        "neighbours; the candidates of a keypoint are a random subset of those in its ball."))

    refine_radius: float | None = Field(None, gt=0.0, description=(
        "'knn' with head.kind 'kabsch': a second correspondence pass in a ball of this radius "
        "around where the first pose puts P's keypoints in Q (coarse to fine, PWCLO-Net's "
        "warping); its pose is the output. None: one pass."))
    refine_k: int | None = Field(None, ge=1, description="candidates of the second pass (None: k)")
    refine_passes: int = Field(1, ge=1, description=(
        "times the refine pass runs, each from the pose of the one before (the same weights; "
        "no new parameters, so weights trained with one pass load with more)"))
    coarse_radius: float | None = Field(None, gt=0.0, description=(
        "'knn' with head.kind 'plane' or 'kabsch': a first, coarse correspondence pass with "
        "candidates up to this radius (m) for every coarse_stride-th keypoint of P, with a pose "
        "fit of its own; the main pass then searches its radius around where that pose puts "
        "P's keypoints (coarse to fine: PWCLO-Net's warped pyramid, DeepCLR's larger first "
        "radius). It lets a keypoint follow motions beyond the main radius (dropped scans, "
        "every n-th scan, 5 Hz sensors). None: no coarse pass."))
    coarse_check_radius: float | None = Field(0.6, gt=0.0, description=(
        "the main pass looks around P's keypoints themselves (as without a coarse pass) "
        "instead of where the coarse pose puts them when no motion puts clearly more of P's "
        "upright keypoints within this distance (m) of a candidate point of Q than the coarse "
        "pose does (a consensus score, as RANSAC scores its hypotheses; model.flow.CoarseStage). "
        "It keeps a wrong coarse match (a repeated structure along the road) from sending the "
        "main pass astray. None: always the coarse pose."))
    coarse_rerun_band: float | None = Field(0.0, ge=0.0, le=1.0, description=(
        "at inference, where the coarse check is close (no motion puts at least as many of "
        "P's upright keypoints near Q as the coarse pose, less this share, but not clearly "
        "more), the main and refine passes run again from no motion and the final pose that "
        "explains clearly more upright keypoints (within coarse_rerun_radius) is kept "
        "(model.correspondence). None: the coarse pose's result always."))
    coarse_rerun_radius: float = Field(0.3, gt=0.0, description=(
        "distance (m) within which a point of Q explains a keypoint when the two final poses "
        "of coarse_rerun_band are compared"))
    coarse_k: int = Field(32, ge=1, description="candidates per keypoint of the coarse pass")
    coarse_stride: int = Field(2, ge=1, description=(
        "the coarse pass uses every coarse_stride-th keypoint of P (a uniform subset: the "
        "keypoints of a FPS sample are spread alike in any order)"))

    @model_validator(mode="after")
    def _check(self) -> IRFEConfig:
        if min(self.mlp) < 1:
            raise ValueError("irfe.mlp widths must be positive")
        return self


class PositionalEncodingConfig(_Section):
    """gamma(.) of the IRFE and of the decoder queries (3DETR's PositionEmbeddingCoordsSine)."""

    kind: Literal["fourier", "nerf"] = Field("fourier", description=(
        "'fourier': random Gaussian Fourier features sin/cos(2 pi B p), B ~ N(0, gauss_scale^2) "
        "(Tancik et al. 2020, as 3DETR); 'nerf': sin/cos(2^k pi p), k = 0..K-1 per axis."))
    gauss_scale: float = Field(1.0, gt=0.0)
    normalize: bool = Field(True, description="map coordinates to [0, 1] with the bounds first")
    bounds: Literal["fixed", "scan"] = Field("fixed", description=(
        "'fixed': normalise with bounds_min / bounds_max (the same map for P and Q, so equal "
        "coordinates get equal codes in both scans); 'scan': each scan's keypoint min / max, "
        "as 3DETR does per scene."))
    bounds_min: tuple[float, float, float] = (-80.0, -80.0, -10.0)
    bounds_max: tuple[float, float, float] = (80.0, 80.0, 10.0)

    @model_validator(mode="after")
    def _check(self) -> PositionalEncodingConfig:
        if any(hi <= lo for lo, hi in zip(self.bounds_min, self.bounds_max)):
            raise ValueError("bounds_max must exceed bounds_min on every axis")
        return self


class TransformerConfig(_Section):
    """3DETR-style pre-norm encoder over P's IRFE tokens and decoder with Q's queries."""

    enc_layers: int = Field(3, ge=1)
    enc_dim: int = Field(256, ge=1)
    enc_heads: int = Field(4, ge=1)
    enc_ffn: int = Field(16, ge=1, description="feed-forward width (Table I: 16)")
    enc_dropout: float = Field(0.1, ge=0.0, lt=1.0)
    enc_activation: Activation = "relu"
    dec_layers: int = Field(3, ge=1)
    dec_dim: int = Field(256, ge=1)
    dec_heads: int = Field(2, ge=1)
    dec_ffn: int = Field(16, ge=1)
    dec_dropout: float = Field(0.1, ge=0.0, lt=1.0)
    dec_activation: Activation = "relu"
    dec_n_query: int = Field(1024, ge=1, description=(
        "Decoder queries: the first n_query keypoints of Q in FPS order (itself an FPS "
        "subsample), each embedded as query_projection(gamma(q)) as in 3DETR."))
    dec_init: Literal["query", "zeros"] = Field("query", description=(
        "Initial decoder content: 'query' = the query embedding itself; 'zeros' = 3DETR's "
        "tgt = 0 (which makes the first layer's self-attention a constant and leaves its "
        "first LayerNorm weight without gradient)."))
    memory_pos: bool = Field(True, description=(
        "add gamma(p) of P's keypoints to the keys of the cross-attention (3DETR's enc_pos)"))

    @model_validator(mode="after")
    def _check(self) -> TransformerConfig:
        if self.enc_dim % self.enc_heads or self.dec_dim % self.dec_heads:
            raise ValueError("enc_dim / dec_dim must be divisible by enc_heads / dec_heads")
        if self.dec_dim % 2:
            raise ValueError("dec_dim must be even (sin / cos pairs of the query encoding)")
        return self


class HeadConfig(_Section):
    """The pose head.

    ``kind``: 'regression' (the paper): MLP_pn (Conv1d per decoder query), max pool, MLP_fc
    -> 8 numbers (a dual quaternion). 'kabsch' (not in the paper; DCP / DeepVCP lineage, see
    :mod:`eliot_lo.model.flow`, needs ``irfe.mode = 'knn'``): per encoder token a weight
    (MLP of ``weight_hidden`` units, softplus), and ``T_P_Q`` as the weighted rigid fit of
    the IRFE's soft correspondences; the decoder and MLP_pn / MLP_fc are then not built.
    'plane': the Kabsch fit refined by point-to-plane Gauss-Newton steps over the same
    correspondences, with P's surface normals (the aperture problem of flat surfaces; see
    :mod:`eliot_lo.model.flow`).
    """

    kind: Literal["regression", "kabsch", "plane"] = "regression"
    weight_hidden: int = Field(64, ge=1, description="hidden units of the 'kabsch' weight MLP")
    plane_iters: int = Field(2, ge=1, description="'plane': point-to-plane Gauss-Newton steps")
    plane_point_weight: float = Field(0.05, ge=0.0, description=(
        "'plane': weight of the point-to-point residual next to the point-to-plane one"))

    pn: list[int] = Field([256, 512, 1024], min_length=2, description="MLP_pn widths")
    fc: list[int] = Field([1024, 512, 256, 8], min_length=2, description="MLP_fc widths")
    pn_norm: Norm = Field("bn", description="norm after each MLP_pn conv (PointNet: bn)")
    fc_norm: Norm = Field("ln", description=(
        "norm after each hidden MLP_fc layer. PointNet uses bn; 'ln' is the default because "
        "bn's running statistics over a few pairs per batch make eval-mode poses lag the "
        "training ones (see head.py), and bn cannot train with batch size 1."))
    dropout: float = Field(0.0, ge=0.0, lt=1.0, description="dropout before hidden MLP_fc layers")

    @model_validator(mode="after")
    def _check(self) -> HeadConfig:
        if self.fc[0] != self.pn[-1]:
            raise ValueError("head.fc[0] must equal head.pn[-1] (the max-pooled width)")
        if self.fc[-1] != 8:
            raise ValueError("head.fc must end with 8 (a dual quaternion)")
        return self


class ModelConfig(_Section):
    """Everything needed to build an :class:`~eliot_lo.model.eliot.ELiOT`."""

    name: str = "custom"
    seed: int = Field(0, description="seed of the random Fourier matrices (stored as buffers)")
    input: InputConfig = InputConfig()
    set_abstraction: SetAbstractionConfig = SetAbstractionConfig()
    irfe: IRFEConfig = IRFEConfig()
    pos_encoding: PositionalEncodingConfig = PositionalEncodingConfig()
    transformer: TransformerConfig = TransformerConfig()
    head: HeadConfig = HeadConfig()

    @model_validator(mode="after")
    def _check(self) -> ModelConfig:
        c = self.set_abstraction.out_dim
        if self.pos_encoding.kind == "fourier" and c % 2:
            raise ValueError(f"Fourier features need an even width; c' = {c}")
        if self.transformer.dec_n_query > self.set_abstraction.n_key:
            raise ValueError("transformer.dec_n_query cannot exceed set_abstraction.n_key")
        if self.head.kind == "regression" and self.head.pn[0] != self.transformer.dec_dim:
            raise ValueError("head.pn[0] must equal transformer.dec_dim")
        if self.head.kind in ("kabsch", "plane") and self.irfe.mode != "knn":
            raise ValueError(
                f"head.kind '{self.head.kind}' needs irfe.mode 'knn' (its soft correspondences)"
            )
        if self.irfe.mode == "knn" and self.set_abstraction.q_centres != "own":
            raise ValueError("irfe.mode 'knn' groups Q itself; set_abstraction.q_centres must be 'own'")
        return self

    @property
    def feature_dim(self) -> int:
        """c' = sum of the last MLP_raw widths."""
        return self.set_abstraction.out_dim


def list_presets() -> list[str]:
    """Names of the YAML presets shipped with the package."""
    return list(PRESETS)


def load_model_config(name_or_path: str | Path | ModelConfig, **overrides) -> ModelConfig:
    """A preset name (``kitti``, ``tiny``), a YAML file, or a config; ``overrides`` are top-level
    sections / fields merged on top (``load_model_config("tiny", input={"num_points": 512})``).
    A file (a preset too) may start from another with ``extends: NAME_OR_PATH``
    (:func:`eliot_lo.io.config.load_tree`).

    Raises :class:`EliotError` naming the file (and line) for unreadable YAML or bad values.
    """
    path: Path | None = None
    if isinstance(name_or_path, ModelConfig):
        data = name_or_path.model_dump()
    else:
        file = locate(name_or_path, PRESET_DIR)
        if not file.is_file():
            raise EliotError(
                f"no model preset or file named {str(name_or_path)!r} "
                f"(presets: {', '.join(PRESETS)})"
            )
        data = load_tree(file, "model config", PRESET_DIR)
        path = None if str(name_or_path) in PRESETS else file  # a preset's errors are the caller's
    data = deep_merge(data, overrides)
    try:
        return ModelConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "config"
        raise EliotError(f"bad model setting {where}: {err['msg']}", path=path) from None
