"""Typed training configuration: one pydantic section per concern, YAML presets, overrides.

An experiment is :class:`ExperimentConfig` with the sections

* ``model``: the network (:class:`eliot_lo.model.config.ModelConfig`); in YAML either a
  model preset name / path (``model: kitti``) or a mapping ``{preset: tiny, <field>: ...}``
  whose keys override the preset.
* ``data`` (:class:`DataConfig`): sequences, frame skips, preprocessing, cache, loader.
* ``augment`` (:class:`AugmentConfig`): DeepCLR-style augmentation.
* ``optim`` (:class:`OptimConfig`): AdamW, warm-up, cosine decay.
* ``loss`` (:class:`LossConfig`): weights of the dual-quaternion loss.
* ``trainer`` (:class:`TrainConfig`): steps, batch, precision, devices, checkpoints, logs.
* ``val`` (:class:`ValConfig`): validation cadence and the KITTI metric's segment lengths.

Presets live in ``eliot_lo/train/presets/{kitti,sim,tiny}.yaml`` and only state what
differs from the defaults here (as KISS-ICP's YAML files do). A YAML file may start from
another preset with ``extends: NAME`` (or a path). Command-line overrides are dotted
``section.field=value`` pairs whose value is parsed as YAML (``optim.lr=3e-4``,
``data.train_sequences=[00,01]``).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from eliot_lo.errors import EliotError
from eliot_lo.io.config import deep_merge, load_tree, locate, preset_names
from eliot_lo.model.config import ModelConfig, load_model_config

__all__ = [
    "AugmentConfig",
    "DataConfig",
    "ExperimentConfig",
    "LossConfig",
    "OptimConfig",
    "PRESETS",
    "TrainConfig",
    "ValConfig",
    "apply_overrides",
    "fold_data_into_model_input",
    "load_experiment_config",
]

PRESET_DIR = Path(__file__).with_name("presets")
# Every YAML file in eliot_lo/train/presets is a preset, named by its stem.
PRESETS = preset_names(PRESET_DIR)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def _seq_names(values: list[Any]) -> list[str]:
    # YAML reads 00 as the integer 0: sequence ids are names, ``7`` -> ``"07"``.
    from eliot_lo.io.kitti import sequence_name

    return [sequence_name(v) for v in values]


class DataConfig(_Section):
    """Which pairs are trained on and how each scan is prepared.

    Pairs are ``(k, k + s)`` for every frame ``k`` and every skip ``s`` in ``frame_skips``
    (larger skips give larger motions, a common augmentation in learned odometry). The
    label is ``T_k_kps = inv(T_world_k) @ T_world_kps`` in the LiDAR frame.

    Preprocessing, in order: drop non-finite points; keep ``min_range <= |xyz| <=
    max_range``; optional ``subsample`` (``voxel``: the first point of every
    ``voxel_size`` cube, so intensities stay measured values; ``systematic``: every
    ``systematic_stride``-th point in scan order); the result is cached on disk. Each time a
    pair is drawn, ``num_points`` points of each cloud are picked at random without
    replacement (with replacement only when the cloud has fewer points). Intensity is kept
    as the fourth column.
    """

    train_sequences: list[str] = Field(default_factory=lambda: ["00", "01", "02", "03", "04", "05", "06"])
    val_sequences: list[str] = Field(default_factory=lambda: ["07", "08", "09", "10"])
    frame_skips: list[int] = Field(default_factory=lambda: [1])
    num_points: int | None = Field(
        default=None, gt=0, description="points per cloud; None: the model's input.num_points"
    )
    min_range: float | None = Field(default=None, ge=0.0, description="m; None: the model's input.min_range")
    max_range: float | None = Field(default=None, gt=0.0, description="m; None: the model's input.max_range")
    subsample: Literal["none", "voxel", "systematic"] = "none"
    voxel_size: float = Field(default=0.1, gt=0.0)
    systematic_stride: int = Field(default=2, ge=1)
    max_motion: float | None = Field(default=None, gt=0.0, description=(
        "m; pairs whose ground-truth translation is longer are left out (large frame skips on "
        "fast stretches would exceed what the network is built to follow); None: every pair"))
    min_points: int = Field(default=16, ge=1, description="a scan with fewer points after preprocessing is skipped")
    cache: bool = True
    cache_dir: Path | None = Field(default=None, description="None: $XDG_CACHE_HOME/eliot-lo/scans")
    num_workers: int = Field(default=2, ge=0)

    @field_validator("train_sequences", "val_sequences", mode="before")
    @classmethod
    def _sequences(cls, v: Any) -> Any:
        return _seq_names(v) if isinstance(v, list) else v

    @field_validator("frame_skips")
    @classmethod
    def _skips(cls, v: list[int]) -> list[int]:
        if not v or any(s < 1 for s in v):
            raise ValueError("frame_skips must be a non-empty list of integers >= 1")
        return sorted(set(v))

    @model_validator(mode="after")
    def _ranges(self) -> DataConfig:
        if self.max_range is not None and self.max_range <= (self.min_range or 0.0):
            raise ValueError("max_range must be larger than min_range")
        return self


class AugmentConfig(_Section):
    """Augmentation in the lineage of DeepCLR (Horn, Engel, Dietmayer, IROS 2020).

    * Gaussian noise of ``point_noise_std`` metres (clipped at ``point_noise_clip``) on the
      coordinates of both clouds.
    * With probability ``perturb_prob``, a random rigid motion ``T_pert`` (rotation about
      a uniformly random axis by up to ``perturb_max_rotation_deg``, translation uniform in
      ``[-perturb_max_translation, +perturb_max_translation]`` per axis) is applied to the
      points of one cloud (``perturb_cloud``: ``q``, ``p`` or ``either`` at random) and the
      label is updated to match: ``T_P_Q' = T_P_Q @ inv(T_pert)``, ``T_P'_Q = T_pert @ T_P_Q``.
    * With probability ``yaw_prob``, both clouds are rotated by the same yaw ``R`` (uniform
      in ``[-yaw_max_deg, yaw_max_deg]``) and the label conjugated: ``R @ T_P_Q @ inv(R)``.
    * With probability ``mount_prob``, both clouds are moved by the same ``S`` (height offset
      up to ``mount_max_height``, roll and pitch up to ``mount_max_tilt_deg``), the label
      conjugated alike: another sensor mount.
    * With probability ``mirror_prob``, both clouds are mirrored (``y -> -y``) and the label
      conjugated by the mirror: the street of the other traffic side.

    Every draw comes from ``numpy.random.default_rng((seed, epoch, index))``, so a pair is
    augmented the same way after a resume and on any number of workers or GPUs.
    """

    enabled: bool = True
    point_noise_std: float = Field(default=0.01, ge=0.0)
    point_noise_clip: float = Field(default=0.05, ge=0.0)
    perturb_prob: float = Field(default=0.5, ge=0.0, le=1.0)
    perturb_cloud: Literal["q", "p", "either"] = "q"
    perturb_max_rotation_deg: float = Field(default=5.0, ge=0.0)
    perturb_max_translation: float = Field(default=0.5, ge=0.0)
    yaw_prob: float = Field(default=0.0, ge=0.0, le=1.0)
    yaw_max_deg: float = Field(default=180.0, ge=0.0, le=180.0)
    mount_prob: float = Field(default=0.0, ge=0.0, le=1.0, description=(
        "probability of seeing the pair from another sensor mount: both clouds shifted in "
        "height by up to mount_max_height and tilted (roll and pitch) by up to "
        "mount_max_tilt_deg, the label conjugated; keeps a network off the simulator's one "
        "mounting height (1.73 m)"))
    mount_max_height: float = Field(default=0.5, ge=0.0, description="m")
    mount_max_tilt_deg: float = Field(default=3.0, ge=0.0, le=45.0)
    mirror_prob: float = Field(default=0.0, ge=0.0, le=1.0, description=(
        "probability of mirroring the pair (y -> -y, the label conjugated): the street of the "
        "other traffic side, turns and sweep the other way"))


class OptimConfig(_Section):
    """AdamW (Loshchilov & Hutter, ICLR 2019) with linear warm-up and cosine decay.

    The learning rate per optimizer step ``s`` is ``lr * f(s)`` with ``f`` rising linearly
    from ``warmup_start_factor`` to 1 over ``warmup_steps``, then (``schedule: cosine``)
    following half a cosine down to ``min_lr_ratio`` at ``trainer.max_steps``, or staying at
    1 (``constant``). ELiOT does not publish its optimiser schedule; these are settings.
    """

    lr: float = Field(default=1e-4, gt=0.0)
    weight_decay: float = Field(default=0.01, ge=0.0)
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = Field(default=1e-8, gt=0.0)
    warmup_steps: int = Field(default=1000, ge=0)
    warmup_start_factor: float = Field(default=0.01, gt=0.0, le=1.0)
    schedule: Literal["cosine", "constant"] = "cosine"
    min_lr_ratio: float = Field(default=0.01, ge=0.0, le=1.0)


class LossConfig(_Section):
    """The training loss: ``w_d L_d + w_r L_r`` (:func:`eliot_lo.model.losses.dual_quat_loss`)
    plus, for models with soft correspondences (``irfe.mode = "knn"``), ``w_corr L_corr``.

    * ``weighting``: 'fixed' uses ``w_d`` / ``w_r`` as given (DeepCLR weights the real part
      ~200x on KITTI: one degree of yaw is ~0.009 in the real part against ~0.5 in the dual
      part for 1 m). 'learned': homoscedastic uncertainty weighting (Kendall et al. 2018, as
      PWCLO-Net / EfficientLO-Net): ``L_d exp(-s_d) + s_d + L_r exp(-s_r) + s_r`` with
      learned ``s_d``, ``s_r`` starting at ``-log w_d`` / ``-log w_r``.
    * ``L_corr`` (dense supervision, free from the ground truth): the mean over keypoints of
      ``min(|q_hat_i - T_gt^-1 p_i|, corr_cap)``, the distance of each soft correspondence to
      where P's keypoint truly lies in Q's frame (metres, capped so that keypoints with no
      counterpart in Q, occluded or out of range, stop pulling).
    * A refining model (``irfe.refine_radius``) is supervised on both passes: the first
      pass's losses are added with weight ``w_coarse``; a coarse pass
      (``irfe.coarse_radius``) is supervised alike with weight ``w_init``.
    """

    w_d: float = Field(default=1.0, ge=0.0)
    w_r: float = Field(default=1.0, ge=0.0)
    weighting: Literal["fixed", "learned"] = "fixed"
    w_corr: float = Field(default=0.0, ge=0.0)
    corr_cap: float = Field(default=1.0, gt=0.0)
    w_coarse: float = Field(default=0.5, ge=0.0, description=(
        "weight of the first pass's pose and correspondence losses in a refining model "
        "(irfe.refine_radius)"))
    w_init: float = Field(default=0.5, ge=0.0, description=(
        "weight of the coarse pass's pose and correspondence losses (irfe.coarse_radius)"))


class TrainConfig(_Section):
    """The Lightning trainer: steps, batches, precision, devices, checkpoints, logs.

    ``precision: auto`` means ``bf16-mixed`` on CUDA and ``32-true`` on CPU.
    ``batch_size`` is per device; the effective batch is ``batch_size * devices * num_nodes
    * accumulate_grad_batches``. ``strategy: auto`` picks DDP when more than one device or
    node is used (Lightning's launcher, torchrun and SLURM are all detected by Lightning).
    """

    max_steps: int = Field(default=200_000, gt=0)
    batch_size: int = Field(default=8, gt=0)
    accumulate_grad_batches: int = Field(default=1, ge=1)
    gradient_clip_val: float | None = Field(default=1.0, gt=0.0)
    gradient_clip_algorithm: Literal["norm", "value"] = "norm"
    precision: str = "auto"
    accelerator: str = "auto"
    devices: int | str | list[int] = "auto"
    num_nodes: int = Field(default=1, ge=1)
    strategy: str = "auto"
    checkpoint_every_n_steps: int = Field(default=1000, gt=0)
    log_every_n_steps: int = Field(default=50, gt=0)
    seed: int = 0
    progress_bar: bool = True
    matmul_precision: Literal["highest", "high", "medium"] = "high"
    init_weights: Path | None = Field(default=None, description=(
        "start from these ELiOT weights (a .safetensors file of the same model config) "
        "instead of a random initialisation: fine-tuning. Ignored on --resume, where the "
        "checkpoint holds the weights."))
    threads: int | None = Field(default=None, ge=1, description=(
        "torch intra-op threads of the training process (None: torch's default, one per "
        "core). On a shared CPU, fewer threads than cores avoid the stalls of a thread pool "
        "whose workers wait for each other while another process holds a core."))


class ValConfig(_Section):
    """Validation: every ``every_n_steps`` optimizer steps the network's frame-to-frame
    predictions on ``data.val_sequences`` are chained into trajectories and scored with the
    KITTI devkit metric (t_rel %, r_rel deg/100 m; camera frame when calib.txt is present).

    ``segment_lengths`` default to the devkit's 100..800 m; short (e.g. simulated test)
    sequences need shorter segments. ``max_pairs_per_sequence`` truncates each validation
    sequence to its first pairs (None: all).
    """

    every_n_steps: int = Field(default=2000, gt=0)
    batch_size: int | None = Field(default=None, gt=0, description="None: trainer.batch_size")
    segment_lengths: list[float] = Field(default_factory=lambda: [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0])
    step_size: int = Field(default=10, ge=1)
    max_pairs_per_sequence: int | None = Field(default=None, gt=0)
    sanity_steps: int = Field(default=0, ge=0)


class ExperimentConfig(_Section):
    """A complete training run; see the module docstring."""

    name: str = "eliot"
    model: ModelConfig = Field(default_factory=lambda: load_model_config("kitti"))
    data: DataConfig = Field(default_factory=DataConfig)
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    loss: LossConfig = Field(default_factory=LossConfig)
    trainer: TrainConfig = Field(default_factory=TrainConfig)
    val: ValConfig = Field(default_factory=ValConfig)

    @field_validator("model", mode="before")
    @classmethod
    def _model(cls, v: Any) -> Any:
        if isinstance(v, ModelConfig):
            return v
        if isinstance(v, (str, Path)):
            return load_model_config(str(v))
        if isinstance(v, dict):
            v = dict(v)
            preset = v.pop("preset", None)
            if preset is None:
                return ModelConfig.model_validate(v)
            base = load_model_config(str(preset)).model_dump(mode="json")
            return ModelConfig.model_validate(_deep_merge(base, v))
        raise ValueError(f"model must be a preset name, a path or a mapping, got {type(v).__name__}")

    @property
    def num_points(self) -> int:
        """Points per cloud: ``data.num_points`` or the model's ``input.num_points`` (resolved
        by :func:`fold_data_into_model_input`, the one place)."""
        return int(self.inference_model_config().input.num_points)

    @property
    def range_limits(self) -> tuple[float, float | None]:
        """``(min_range, max_range)`` of the crop: the data section's, else the model's
        ``input`` section's (what inference uses; :func:`fold_data_into_model_input`), else
        no crop."""
        inp = self.inference_model_config().input
        return float(inp.min_range or 0.0), (None if inp.max_range is None else float(inp.max_range))

    def inference_model_config(self) -> ModelConfig:
        """``model`` with the data section's point budget and range limits folded into
        ``input`` (see :func:`fold_data_into_model_input`): the config the trained network is
        built with and exported with."""
        return fold_data_into_model_input(self.model, self.data)

    def to_dict(self) -> dict[str, Any]:
        """Plain, YAML-safe dictionary (the model section fully resolved)."""
        return self.model_dump(mode="json")

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def fold_data_into_model_input(model: ModelConfig, data: DataConfig) -> ModelConfig:
    """``model`` whose ``input.num_points`` / ``min_range`` / ``max_range`` are the training
    input's: ``data.num_points`` / ``data.min_range`` / ``data.max_range`` where set, else
    the model's own. Inference (:mod:`eliot_lo.odometry.learned`) prepares scans from
    ``model.input``, so exported weights must carry how the network was trained.
    ``data.subsample`` has no counterpart in ``model.input`` and is not folded."""
    update: dict[str, Any] = {}
    if data.num_points is not None:
        update["num_points"] = data.num_points
    if data.min_range is not None:
        update["min_range"] = data.min_range
    if data.max_range is not None:
        update["max_range"] = data.max_range
    if not update:
        return model
    inp = model.input.model_dump(mode="json") | update
    return ModelConfig.model_validate(model.model_dump(mode="json") | {"input": inp})


# --------------------------------------------------------------------------- loading


def _deep_merge(base: dict, update: dict) -> dict:
    """:func:`eliot_lo.io.config.deep_merge` where a ``model`` mapping naming a ``preset``
    starts over from it, and ``model: tiny`` extended by ``model: {field: ...}`` is
    ``{preset: tiny, field: ...}``."""
    old, new = base.get("model"), update.get("model")
    if isinstance(old, str) and isinstance(new, dict) and "preset" not in new:
        base = {**base, "model": {"preset": old}}
    return deep_merge(base, update, restart="preset")


def _resolve_raw(name_or_path: str | Path) -> tuple[dict, Path]:
    path = locate(name_or_path, PRESET_DIR)
    if not path.is_file():
        raise EliotError(
            f"training config not found (presets: {', '.join(PRESETS)})", path=path
        )
    path = path.resolve()
    return load_tree(path, "training config", PRESET_DIR, _deep_merge), path


def apply_overrides(raw: dict, overrides: list[str] | tuple[str, ...]) -> dict:
    """Apply ``section.field=value`` overrides (value parsed as YAML) to a raw config dict."""
    out = copy.deepcopy(raw)
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip().lstrip("-")
        if not sep or not key:
            raise EliotError(f"override {item!r} is not of the form section.field=value")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError:
            raise EliotError(f"override {item!r}: value is not valid YAML") from None
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if isinstance(child, str) and part == "model":  # model: tiny  + model.x=...
                child = {"preset": child}
            if child is None:
                child = {}
            if not isinstance(child, dict):
                raise EliotError(f"override {item!r}: {part!r} is not a section")
            node[part] = child
            node = child
        node[parts[-1]] = value
    return out


def _override_matches(key: str, where: str) -> bool:
    """Whether the override of ``key`` explains a validation error at ``where``: the same
    field, a field inside it (``model.input=...`` -> ``model.input.num_points``), or a
    section it created (``foo.bar=1`` -> ``foo`` is not a section)."""
    return key == where or key.startswith(where + ".") or where.startswith(key + ".")


def load_experiment_config(
    name_or_path: str | Path | dict = "tiny", overrides: list[str] | tuple[str, ...] = ()
) -> ExperimentConfig:
    """Load a preset (``kitti``, ``sim``, ``tiny``), a YAML file or a dict, then apply overrides.

    Raises :class:`EliotError` naming the file (and line for YAML syntax errors) on bad input.
    """
    if isinstance(name_or_path, dict):
        raw, path = copy.deepcopy(name_or_path), None
    else:
        raw, path = _resolve_raw(name_or_path)
    raw = apply_overrides(raw, overrides)
    try:
        return ExperimentConfig.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        culprit = [o for o in overrides if _override_matches(o.partition("=")[0].strip().lstrip("-"), where)]
        if culprit:  # the bad value came from the command line, not from the file
            raise EliotError(f"invalid override {culprit[-1]!r}: {err['msg']}") from None
        raise EliotError(f"invalid training config: {where}: {err['msg']}", path=path) from None
    except EliotError:
        raise
