"""ELiOT as an odometry estimator, and the ELiOT + GICP hybrid.

ELiOT (Lee, Nam, Shim, "ELiOT: End-to-end LiDAR Odometry using Transformer Framework")
predicts, for a pair of scans ``P = k-1`` and ``Q = k``, the motion ``T_P_Q = T_{k-1}_k`` as
a dual quaternion; poses are chained ``T_world_k = T_world_{k-1} @ T_{k-1}_k``.

Sequential mode (:class:`EliotEstimator`). Each scan is prepared once
(:func:`eliot_lo.model.preprocess.prepare_scan`: crop, non-finite filter, the model's fixed
point budget) and encoded once (``ELiOT.encode``): Q's features of pair ``k`` are reused as P's
of pair ``k+1`` (``ELiOT.forward_features``), so a frame costs one encoder pass plus the
transformer and head. The network runs in eval mode under ``torch.inference_mode``.

Offline batched mode (:meth:`~eliot_lo.odometry.base.Estimator.register_many` of several
frames, what the pipeline uses with ``batch_size > 1``, meant for GPUs): the scans of one
call are encoded in one batch and all their consecutive pairs go through the transformer in
one batch (:meth:`EliotPredictor.motions`); the result equals the sequential mode (same
features, same pairs), and a frame is skipped in either mode by the same rules (the
estimator base's skip and error policy: e.g. a scan that the range crop empties).

Choices the paper leaves open, all settings of :class:`EliotConfig`: the device, the point
budget (default: the model's ``input.num_points``), the keypoints per scan (``keypoints``,
default: the weights' ``set_abstraction.n_key``; :func:`eliot_lo.model.with_keypoints`),
the seed of a random point budget, the scale of stored intensities for weights that take
intensity (``intensity_scale``), and what happens after an unreadable frame (the network is
given the last registered scan and the next one, i.e. it predicts the motion over the gap
directly).

Hybrid (:class:`EliotGicpEstimator`): ELiOT's ``T_{k-1}_k`` is the initial guess of a GICP
refinement of scan ``k`` against scan ``k-1`` (small_gicp, the previous scan's preprocessed
cloud and tree reused); the learned model removes the need for a motion model, GICP adds
registration accuracy.

Two starts (``constant_velocity_start``, default on). GICP also runs from the
constant-velocity guess that plain ``gicp`` uses; each start fails where the other is good
(the network's guess on motions beyond its training range, ~9 m between scans; the
constant-velocity guess after a dropped scan or a hard stop), and GICP from a poor start
lands in another minimum. The rule:

* both results in one minimum (within :data:`SAME_MINIMUM`; they differ only by where GICP
  stopped): the constant-velocity start's, i.e. plain GICP's own result;
* two minima: the network's, unless the other aligns the scans clearly better, its trimmed
  chamfer residual (:meth:`PairRegistration.residual`) lower by more than ``switch_margin``
  (10 %): where one start is wrong the residuals differ clearly, where the scans hardly
  overlap both minima are poor and their residuals tie, and the network's is kept;
* one plausible result: that one; none: the network's guess.

So the hybrid is GICP wherever both starts agree, and the network decides where they do not
(the per-frame evidence: ``benchmarks/bench_eliot_register.py`` and its results).
``constant_velocity_start: false`` is the single-start hybrid (GICP from the network's guess).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from eliot_lo.allocator import keep_freed_memory
from eliot_lo.core.geometry import dual_quat_to_matrix, inverse, rotation_angle
from eliot_lo.errors import EliotError
from eliot_lo.odometry.base import FrameToFrameEstimator
from eliot_lo.odometry.classic import ClassicConfig, PairRegistration
from eliot_lo.odometry.deskew import DESKEW_HELP
from eliot_lo.threads import set_torch_threads

__all__ = [
    "EliotConfig",
    "EliotEstimator",
    "EliotGicpConfig",
    "EliotGicpEstimator",
    "EliotPredictor",
    "HYBRID_KEYPOINTS",
    "ReadsIntensity",
    "hybrid_keypoints_field",
    "own_deskew",
    "SHIPPED_WEIGHTS",
    "auto_intensity_scale",
    "shipped_weights",
]

#: the package's default ELiOT weights (``eliot_lo/weights/README.md``)
SHIPPED_WEIGHTS = "eliot_small_c2f_sim_any.safetensors"


def shipped_weights() -> Path | None:
    """The default weights shipped with the package (:data:`SHIPPED_WEIGHTS`), or None when
    this install has none; what ``eliot odometry`` / ``benchmark`` / ``demo`` use without
    ``--weights``."""
    path = Path(__file__).resolve().parents[1] / "weights" / SHIPPED_WEIGHTS
    return path if path.is_file() else None


def auto_intensity_scale(intensity: np.ndarray) -> float:
    """The full-reflectance value of a scan's intensities by the readers' rule
    (:func:`eliot_lo.io.dataset.scale_of_values`: 1 for KITTI's reflectance, 255 for 8-bit
    drivers, 65535); :class:`EliotError` beyond. A scale other than 1 is said in a
    ``UserWarning``."""
    from eliot_lo.io.dataset import scale_of_values

    scale = scale_of_values(intensity)
    finite = intensity[np.isfinite(intensity)]
    top = float(finite.max()) if len(finite) else 0.0
    if scale is None:
        raise EliotError(f"intensities up to {top:g} have no known scale: set the eliot method's "
                         "intensity_scale (the stored value of full reflectance)")
    if scale != 1.0:
        warnings.warn(f"intensities up to {top:g}: read as a 0-{scale:g} scale and divided by "
                      f"{scale:g} (set intensity_scale to override)", stacklevel=3)
    return scale


class EliotConfig(BaseModel):
    """Settings of the ELiOT estimator."""

    model_config = ConfigDict(extra="forbid")

    weights: Path = Field(..., description="exported weights (eliot export / save_weights)")
    device: str = Field("auto", description="'auto' (cuda when available), 'cpu', 'cuda', 'cuda:1', ...")
    num_points: int | None = Field(None, ge=1, description="point budget per scan; None: the model's")
    keypoints: int | None = Field(None, ge=1, description=(
        "keypoints per scan (the model's set_abstraction.n_key; no parameter depends on it, so "
        "weights run with any count); None: the weights' own (the shipped: 1024). Fewer are faster and "
        "less precise per pair: 512 is the count the shipped weights were trained with"))
    batch_size: int = Field(1, ge=1, description="scans per batch in the offline batched mode")
    seed: int = Field(0, description=(
        "seed of the point subsampling of weights with the random budget (frame k uses seed + k); "
        "the voxel budget (model input.budget 'voxel', the shipped weights) has no seed"))
    num_threads: int | None = Field(None, ge=1, description="torch CPU threads; None: torch's default")
    keep_freed_memory: bool = Field(True, description=(
        "on glibc, keep freed buffers of up to 32 MiB in the process for reuse (eliot_lo.allocator): "
        "otherwise each of the network's operations may map its buffers again and fault every page in "
        "(twice the CPU time per pair, depending on what the process did before); false: the process's "
        "allocator settings are left as they are"))
    intensity_scale: float | Literal["auto"] = Field("auto", description=(
        "for weights that take intensity (model input.in_features 1, in [0, 1]): the stored "
        "value that means full reflectance. 'auto': from the first scan, 1 when its largest "
        "intensity is <= 1 (KITTI), 255 when <= 255 (8-bit drivers), 65535 when <= 65535, "
        "else an error. Intensities are divided by it; NaN or negative ones become 0 and "
        "larger ones 1. Weights without intensity (in_features 0) ignore the column."))
    precision: Literal["fp32", "bf16", "auto"] = Field(
        "auto",
        description="pair stage precision (eliot_lo.model.pair_autocast): 'auto' is bf16 where bf16 "
        "matmuls are fast (AMX CPUs, bf16 GPUs; the shipped weights were trained with bf16 autocast, "
        "and their held-out t_rel / r_rel moved by < 0.05 between fp32 and bf16), else fp32",
    )
    deskew: bool = Field(False, description=DESKEW_HELP + " (with it, frames are registered one at a time)")


class EliotPredictor:
    """The network side: load weights, prepare and encode scans, predict ``T_P_Q``.

    Shared by :class:`EliotEstimator` and :class:`EliotGicpEstimator`. Holds the features of
    the reference scan (the last one given to :meth:`first` / :meth:`next`).
    """

    def __init__(self, cfg: EliotConfig):
        self.cfg = cfg
        path = Path(cfg.weights)
        if not path.exists():
            raise EliotError("weights not found", path=path)
        from eliot_lo.model import with_keypoints
        from eliot_lo.model.serialization import load_weights

        self.kept_freed_memory = keep_freed_memory() if cfg.keep_freed_memory else False
        set_torch_threads(cfg.num_threads)
        self.device = self._device(cfg.device)
        self.model = with_keypoints(load_weights(path), cfg.keypoints, path)  # EliotError on a bad config
        self.model.to(self.device).eval()
        if self.device.type == "cpu":
            from eliot_lo.model import kernels

            kernels.warm_up()  # numba's loading now, not in the first frame
        self.model_cfg = self.model.config  # the ModelConfig it was built from
        self.num_points = int(cfg.num_points or self.model_cfg.input.num_points)
        self.in_features = int(self.model_cfg.input.in_features)
        if self.in_features > 1:
            raise EliotError(
                f"these weights take {self.in_features} point features after x, y, z; the readers "
                "give one (intensity)", path=path)  # fmt: skip
        self.intensity_scale: float | None = None if cfg.intensity_scale == "auto" else float(cfg.intensity_scale)
        self._ref: Any = None
        self._frame = 0

    @staticmethod
    def _device(spec: str):
        import torch

        if spec == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        try:
            dev = torch.device(spec)
        except RuntimeError as exc:
            raise EliotError(f"bad device {spec!r}: {exc}") from None
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise EliotError(f"device {spec!r} requested but CUDA is not available")
        return dev

    def reset(self) -> None:
        self._ref = None
        self._frame = 0

    def prepare(self, points: np.ndarray) -> np.ndarray:
        """``(num_points, 4)`` float32 network input of a validated scan."""
        from eliot_lo.model.preprocess import budget_options, prepare_scan

        inp = self.model_cfg.input
        seed = self.cfg.seed + self._frame
        self._frame += 1
        points = self._intensity(points)
        out = prepare_scan(points, self.num_points, seed=seed, min_range=inp.min_range, max_range=inp.max_range,
                           finite=True, **budget_options(inp))  # fmt: skip
        return np.ascontiguousarray(out, dtype=np.float32)

    def expect_intensity_scale(self, scale: float | None) -> None:
        """A dataset's declared intensity scale replaces the ``auto`` rule (an explicit
        ``intensity_scale`` setting wins over both; None: the rule decides)."""
        if self.cfg.intensity_scale == "auto" and scale is not None and self.in_features > 0:
            self.intensity_scale = float(scale)

    def _intensity(self, points: np.ndarray) -> np.ndarray:
        """The scan with its intensity on the model's input scale (see ``intensity_scale``):
        dropped (x, y, z only) for weights without intensity."""
        if self.in_features == 0:
            return points[:, :3]
        if self.intensity_scale is None:
            self.intensity_scale = auto_intensity_scale(points[:, 3])
        from eliot_lo.io.dataset import unit_intensity

        return unit_intensity(points, self.intensity_scale)

    def encode(self, prepared: Sequence[np.ndarray]) -> Any:
        """Encode a batch of prepared scans -> the model's ``ScanFeatures`` (batch ``B``)."""
        import torch

        x = torch.from_numpy(np.stack(prepared)).to(self.device)  # B x N x 4
        with torch.inference_mode():
            return self.model.encode(x)

    def motion(self, feat_p: Any, feat_q: Any) -> np.ndarray:
        """``T_P_Q`` ``(B, 4, 4)`` from batched features."""
        import torch

        from eliot_lo.model import pair_autocast

        with torch.inference_mode(), pair_autocast(self.device, self.cfg.precision):
            dq = self.model.forward_features(feat_p, feat_q)["dq"].float()  # B x 8
        return dual_quat_to_matrix(dq.detach().double().cpu().numpy())

    def motions(self, prepared: Sequence[np.ndarray]) -> list[np.ndarray | None]:
        """Consecutive prepared scans -> ``T_ref_current`` of each against the scan before it
        (the reference for the first of them; ``None`` while there is no reference, for the
        very first scan); the last scan becomes the reference. One encoder batch and one
        pair batch however many scans."""
        if not prepared:
            return []
        feats = self.encode(prepared)
        n = len(prepared)
        out: list[np.ndarray | None] = []
        if self._ref is None:  # the first scan only starts the chain
            out.append(None)
            feat_p, feat_q = feats[0 : n - 1], feats[1:n]
        else:  # the cached reference features continue the chain
            feat_p = self._ref if n == 1 else type(feats).cat([self._ref, feats[0 : n - 1]])
            feat_q = feats
        if len(out) < n:
            out.extend(self.motion(feat_p, feat_q))
        self._ref = feats[n - 1 : n]
        return out

    def first(self, points: np.ndarray) -> None:
        self.motions([self.prepare(points)])

    def next(self, points: np.ndarray) -> np.ndarray:
        """``T_ref_current`` of a new scan; the scan becomes the reference."""
        return self.motions([self.prepare(points)])[0]

    def config(self) -> dict[str, Any]:
        out = self.cfg.model_dump(mode="json")
        out["device_resolved"] = str(self.device)
        out["num_points_resolved"] = self.num_points
        out["intensity_scale_resolved"] = None if self.in_features == 0 else self.intensity_scale
        out["keep_freed_memory_resolved"] = self.kept_freed_memory  # whether glibc's thresholds are fixed
        out["model"] = self.model_cfg.model_dump(mode="json")
        return out


def own_deskew(method: str, deskew: bool, inner: str, inner_deskew: bool, inner_name: str) -> bool:
    """A learned method's ``deskew`` setting, after refusing the deskew of the registration
    inside it (section ``inner``): the estimator deskews each scan before both the network
    and the registration see it."""
    if inner_deskew:
        raise EliotError(f"{method}: set the method's own deskew, not {inner}.deskew (the estimator deskews the "
                         f"scans before both the network and {inner_name} see them)")
    return deskew


class ReadsIntensity:
    """For estimators whose network is ``self.net`` (an :class:`EliotPredictor`): the
    dataset's intensity scale goes to it (:meth:`Estimator.expect_intensity_scale`)."""

    net: EliotPredictor

    def expect_intensity_scale(self, scale: float | None) -> None:
        self.net.expect_intensity_scale(scale)


class EliotEstimator(ReadsIntensity, FrameToFrameEstimator):
    """ELiOT frame to frame with cached features; see the module docs."""

    name = "eliot"
    min_points = 1
    batched = True

    def __init__(self, cfg: EliotConfig):
        super().__init__()
        self.cfg = cfg
        self.deskew = cfg.deskew
        self.net = EliotPredictor(cfg)

    @property
    def batch_size(self) -> int:
        return self.cfg.batch_size

    def _prepare(self, scan):
        return self.net.prepare(scan)  # crop, point budget: an emptied scan is skipped

    def _batch(self, prepared):
        return self.net.motions(prepared)  # T_ref_current per frame; None for the first

    def _first(self, motion, timestamp):
        pass  # the predictor holds the reference features

    def _pair(self, motion, timestamp, T_ref_guess):
        return motion

    def _reset(self):
        super()._reset()
        self.net.reset()

    def config(self) -> dict[str, Any]:
        return {"method": self.name, **self.net.config()}


#: keypoints of the network inside the hybrids (``eliot_gicp``, ``eliot_kiss``): its motion is
#: only their registration's start, and the registration gives the precision; the count the
#: shipped tensors were trained with, at 0.7x the pair time of their own 1024
HYBRID_KEYPOINTS = 512


def hybrid_keypoints_field():
    """The hybrids' ``keypoints`` setting (:data:`HYBRID_KEYPOINTS` by default)."""
    return Field(HYBRID_KEYPOINTS, ge=1, description=(
        "keypoints per scan of the network, whose motion starts the registration (None: the weights' own; "
        "the hybrids' measured figures are at 512, the count the shipped weights were trained with)"))


class EliotGicpConfig(EliotConfig):
    """ELiOT settings plus the GICP refinement's (:class:`ClassicConfig`, registration GICP)."""

    keypoints: int | None = hybrid_keypoints_field()
    gicp: ClassicConfig = Field(default_factory=lambda: ClassicConfig(registration="GICP"))
    constant_velocity_start: bool = Field(
        True, description="also run GICP from the constant-velocity guess (see the module docstring)"
    )
    switch_margin: float = Field(
        0.1, ge=0, lt=1,
        description="where the two starts reach different minima, the constant-velocity start's "
        "result replaces the network's only when its residual is lower by more than this fraction",
    )


#: two GICP results closer than this (metres, degrees) are one minimum: they differ only by
#: where the iterations stopped (results from different starts differed by up to 0.08 deg on
#: the held-out drives where they converged alike)
SAME_MINIMUM = (0.05, 0.5)


def _same_minimum(A: np.ndarray, B: np.ndarray) -> bool:
    D = inverse(A) @ B
    return bool(np.linalg.norm(D[:3, 3]) < SAME_MINIMUM[0] and np.degrees(rotation_angle(D)) < SAME_MINIMUM[1])


class EliotGicpEstimator(ReadsIntensity, FrameToFrameEstimator):
    """ELiOT's ``T_{k-1}_k`` refined by GICP (scan ``k`` against scan ``k-1``)."""

    name = "eliot_gicp"

    def __init__(self, cfg: EliotGicpConfig):
        super().__init__()
        self.cfg = cfg
        self.deskew = own_deskew(self.name, cfg.deskew, "gicp", cfg.gicp.deskew, "GICP")
        self.net = EliotPredictor(cfg)
        self.reg = PairRegistration(cfg.gicp)
        self.last_prediction: np.ndarray | None = None

    def _first(self, points, timestamp):
        self.net.first(points)
        self.reg.set_target(points)

    def _pair(self, points, timestamp, T_ref_guess):
        T_eliot = self.net.next(points)
        self.last_prediction = T_eliot
        reg = self.reg
        source = reg.prepare_source(points)
        if self.cfg.constant_velocity_start:
            T_cv, info_cv = reg.refine(source, T_ref_guess)
            if _same_minimum(T_ref_guess, T_eliot):  # one start suffices
                T, info = T_cv, dict(info_cv, start="both")
            else:
                T, info = self._choose(source, reg.refine(source, T_eliot), (T_cv, info_cv))
        else:
            T, info = reg.refine(source, T_eliot)
            info["start"] = "eliot"
        reg.advance(source)
        reg.last_result = info
        return T

    def _choose(self, source, net: tuple, cv: tuple) -> tuple[np.ndarray, dict[str, Any]]:
        """The rule of the module docstring for GICP's results from the two starts."""
        (T_n, i_n), (T_c, i_c) = net, cv
        if i_n["failed"] and i_c["failed"]:
            return T_n, dict(i_n, start="eliot")  # the network's guess itself
        if i_n["failed"] or i_c["failed"]:
            return (T_c, dict(i_c, start="constant_velocity")) if i_n["failed"] else (T_n, dict(i_n, start="eliot"))
        if _same_minimum(T_n, T_c):
            return T_c, dict(i_c, start="both")
        r_n, r_c = self.reg.residual(source, T_n), self.reg.residual(source, T_c)
        if r_c < (1.0 - self.cfg.switch_margin) * r_n:
            return T_c, dict(i_c, start="constant_velocity", residual=r_c, residual_other=r_n)
        return T_n, dict(i_n, start="eliot", residual=r_n, residual_other=r_c)

    @property
    def last_result(self) -> dict[str, Any]:
        """The GICP refinement's last result; ``start``: whose result was kept ('eliot',
        'constant_velocity', or 'both' when they reached one minimum)."""
        return dict(self.reg.last_result)

    def _reset(self):
        super()._reset()
        self.net.reset()
        self.reg.reset()
        self.last_prediction = None

    def config(self) -> dict[str, Any]:
        out = {"method": self.name, **self.net.config()}
        out["gicp"] = self.cfg.gicp.model_dump()
        return out

