"""Building and running the Lightning trainer: data module, callbacks, atomic checkpoints,
resume, export.

Output folder (``--out``)::

    OUT/config.yaml                 the resolved experiment config (what ran)
    OUT/checkpoints/last.ckpt       every trainer.checkpoint_every_n_steps and at the end
    OUT/checkpoints/best.ckpt       lowest validation t_rel so far
    OUT/logs/tensorboard/runN/      TensorBoard events (one runN per start or resume)
    OUT/logs/csv/runN/metrics.csv   the same scalars as CSV
    OUT/model.safetensors           exported weights of best (else last), config in metadata
    OUT/model.json                  the model config and the checkpoint's step / metrics

Checkpoints are written to a temporary file in the same folder, fsync'ed and renamed
(:class:`AtomicCheckpointIO`), so a kill never leaves a truncated ``last.ckpt``; one whose
weights are not finite is never written. ``resume=True`` continues from ``last.ckpt`` at
the same global step, learning rate, optimizer state and data order (the training loader
is stateful, see :class:`~eliot_lo.train.data.ResumableDataLoader`; augmentation and
dropout are seeded by epoch / step, not by a process-global RNG).

Multi-GPU / multi-node: ``trainer.devices`` / ``trainer.num_nodes`` > 1 give DDP (via
``strategy: auto``). Lightning's launcher re-runs the same command per device; under
``torchrun`` or SLURM (``srun``) Lightning detects the environment and each process runs
this code with its rank. Samplers shard the data by rank themselves
(``use_distributed_sampler=False``).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO
from torch.utils.data import DataLoader

from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import atomic_open
from eliot_lo.threads import set_torch_threads
from eliot_lo.train.config import DataConfig, ExperimentConfig, fold_data_into_model_input
from eliot_lo.train.data import (
    EpochSampler,
    PairDataset,
    ResumableDataLoader,
    ShardSampler,
    build_datasets,
    collate_pairs,
)
from eliot_lo.train.module import EliotLightningModule, check_validation_lengths

__all__ = [
    "AtomicCheckpointIO",
    "PairDataModule",
    "TrainResult",
    "build_trainer",
    "export_checkpoint",
    "resolve_precision",
    "train",
]

log = logging.getLogger("eliot_lo.train")

CHECKPOINT_DIR = "checkpoints"
LAST = "last.ckpt"
BEST = "best.ckpt"


# --------------------------------------------------------------------------- checkpoint IO


def _state_is_finite(checkpoint: dict[str, Any]) -> bool:
    for v in checkpoint.get("state_dict", {}).values():
        if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all()):
            return False
    return True


class AtomicCheckpointIO(TorchCheckpointIO):
    """``torch.save`` to a temporary file beside the target, ``fsync``, ``os.replace``.

    A checkpoint with NaN / Inf weights is refused (logged, :attr:`refused` set) and the
    previous file stays as it was. Non-local URLs (``s3://`` ...) go through Lightning's
    fsspec writer.
    """

    def __init__(self) -> None:
        super().__init__()
        self.refused: list[str] = []

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any = None) -> None:
        if not _state_is_finite(checkpoint):
            log.error("not writing checkpoint %s: the weights contain NaN/Inf", path)
            self.refused.append(str(path))
            return
        if "://" in str(path) and not str(path).startswith("file://"):
            return super().save_checkpoint(checkpoint, path, storage_options)
        path = Path(str(path).removeprefix("file://"))
        with atomic_open(path, fsync=True) as fh:
            torch.save(checkpoint, fh)


def _stopped(pl_module: pl.LightningModule) -> bool:
    return getattr(pl_module, "stop_reason", None) is not None


class StopAwareCheckpoint(ModelCheckpoint):
    """A :class:`ModelCheckpoint` that writes nothing once the module has a ``stop_reason``
    (non-finite loss or gradients).

    Lightning still runs the optimizer step of the batch that went non-finite (its gradients
    were dropped, so the weights stay) and advances the global step, the scheduler and the
    loader position; a checkpoint due at that step would record that step as good and
    replace the last good ``last.ckpt`` / ``best.ckpt``. So every saving hook is skipped
    from the moment the stop reason is set.
    """

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, *args: Any, **kwargs: Any) -> None:
        if not _stopped(pl_module):
            super().on_train_batch_end(trainer, pl_module, *args, **kwargs)

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not _stopped(pl_module):
            super().on_train_epoch_end(trainer, pl_module)

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not _stopped(pl_module):
            super().on_validation_end(trainer, pl_module)


class LastCheckpoint(StopAwareCheckpoint):
    """``last.ckpt`` every ``n`` optimizer steps and once more when training ends (unless it
    stopped on a non-finite loss or gradient: then the last good file is kept).

    A step that also validates writes it again after the validation (and after the best
    checkpoint's callback, listed before this one, has taken its score): the file written
    before it would resume with the best score of the step before, and a worse later
    validation would then replace ``best.ckpt``."""

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        super().on_validation_end(trainer, pl_module)
        if (not _stopped(pl_module) and not trainer.sanity_checking
                and self._last_global_step_saved == trainer.global_step and trainer.global_step > 0):
            trainer.save_checkpoint(Path(self.dirpath) / LAST)

    def __init__(self, dirpath: Path, every_n_train_steps: int):
        super().__init__(dirpath=dirpath, filename=Path(LAST).stem, monitor=None, save_top_k=1,
                         every_n_train_steps=every_n_train_steps, save_last=False,
                         enable_version_counter=False, auto_insert_metric_name=False)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        super().on_train_end(trainer, pl_module)
        if not _stopped(pl_module) and self._last_global_step_saved != trainer.global_step:
            trainer.save_checkpoint(Path(self.dirpath) / LAST)
            self._last_global_step_saved = trainer.global_step


class _RunFiles(Callback):
    """Writes ``config.yaml`` on global rank zero when fitting starts."""

    def __init__(self, cfg: ExperimentConfig, out_dir: Path):
        self.cfg, self.out_dir = cfg, out_dir

    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.is_global_zero:
            from eliot_lo.io.atomic import atomic_write_text

            atomic_write_text(self.out_dir / "config.yaml", self.cfg.to_yaml())


def _step_progress_bar() -> Callback:
    """Lightning's rich bar counting the run's optimizer steps (``steps 9/500``): a run is
    limited by ``trainer.max_steps`` (its epochs are unbounded: Lightning would show
    ``Epoch 3/-2``, and a resumed epoch ``9/5``)."""
    from lightning.pytorch.callbacks import RichProgressBar

    class StepProgressBar(RichProgressBar):
        @property
        def total_train_batches(self) -> int:
            return int(self.trainer.max_steps)

        def _get_train_description(self, current_epoch: int) -> str:
            return f"{'steps':{len(self.validation_description)}}"

        def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
            super().on_train_epoch_start(trainer, pl_module)
            self._update(self.train_progress_bar_id, trainer.global_step)

        def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, *args: Any, **kwargs: Any) -> None:
            super().on_train_batch_end(trainer, pl_module, *args, **kwargs)
            self._update(self.train_progress_bar_id, trainer.global_step)

    return StepProgressBar()


# --------------------------------------------------------------------------- data


class PairDataModule(pl.LightningDataModule):
    """Training / validation loaders over prebuilt datasets, sharded by the trainer's rank."""

    def __init__(self, cfg: ExperimentConfig, train_dataset: PairDataset, val_dataset: PairDataset):
        super().__init__()
        self.cfg = cfg
        self.train_dataset = train_dataset
        self.val_dataset = val_dataset

    def _loader_kwargs(self) -> dict[str, Any]:
        w = self.cfg.data.num_workers
        cuda = self.trainer is not None and self.trainer.strategy.root_device.type == "cuda"
        return dict(num_workers=w, collate_fn=collate_pairs, pin_memory=cuda, persistent_workers=w > 0)

    def on_before_batch_transfer(self, batch: Any, dataloader_idx: int) -> Any:
        # the float64 label T_p_q travels as float32 (devices such as MPS have no float64);
        # the correspondence loss of irfe.mode 'knn' models reads it
        if isinstance(batch, dict) and "T_p_q" in batch:
            batch = {**batch, "T_p_q": batch["T_p_q"].to(torch.float32)}
        return batch

    def train_dataloader(self) -> ResumableDataLoader:
        t = self.trainer
        rank, world = (t.global_rank, t.world_size) if t is not None else (0, 1)
        sampler = EpochSampler(len(self.train_dataset), seed=self.cfg.trainer.seed, shuffle=True,
                               rank=rank, world_size=world)
        bs = self.cfg.trainer.batch_size
        if len(sampler) < bs:
            raise EliotError(
                f"{len(sampler)} training pairs per device is fewer than trainer.batch_size={bs}"
            )
        return ResumableDataLoader(self.train_dataset, sampler, bs, drop_last=True, **self._loader_kwargs())

    def val_dataloader(self) -> DataLoader:
        t = self.trainer
        rank, world = (t.global_rank, t.world_size) if t is not None else (0, 1)
        bs = self.cfg.val.batch_size or self.cfg.trainer.batch_size
        sampler = ShardSampler(len(self.val_dataset), rank=rank, world_size=world)
        return DataLoader(self.val_dataset, batch_size=bs, sampler=sampler, **self._loader_kwargs())


# --------------------------------------------------------------------------- trainer


def _cuda_requested(accelerator: str) -> bool:
    return accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()


def resolve_precision(cfg: ExperimentConfig) -> str:
    """``auto``: ``bf16-mixed`` on CUDA (autocast; weights stay float32), else ``32-true``."""
    p = cfg.trainer.precision
    if p != "auto":
        return p
    return "bf16-mixed" if _cuda_requested(cfg.trainer.accelerator) else "32-true"


def _next_run_name(log_dir: Path) -> str:
    k = 0
    while (log_dir / "csv" / f"run{k}").exists() or (log_dir / "tensorboard" / f"run{k}").exists():
        k += 1
    return f"run{k}"


def build_trainer(
    cfg: ExperimentConfig, out_dir: str | Path, *, callbacks: list[Callback] | tuple = (), loggers: bool = True
) -> pl.Trainer:
    """A :class:`lightning.pytorch.Trainer` configured from ``cfg.trainer`` / ``cfg.val``."""
    t = cfg.trainer
    out_dir = Path(out_dir)
    ckpt_dir = out_dir / CHECKPOINT_DIR
    cbs: list[Callback] = [  # best before last: see LastCheckpoint
        _RunFiles(cfg, out_dir),
        StopAwareCheckpoint(dirpath=ckpt_dir, filename=Path(BEST).stem, monitor="val/t_rel", mode="min",
                            save_top_k=1, enable_version_counter=False, auto_insert_metric_name=False),
        LastCheckpoint(ckpt_dir, t.checkpoint_every_n_steps),
    ]
    if t.progress_bar:
        cbs.append(_step_progress_bar())
    cbs.extend(callbacks)
    logger: Any = False
    if loggers:
        from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

        log_dir = out_dir / "logs"
        run = _next_run_name(log_dir)
        logger = [TensorBoardLogger(log_dir, name="tensorboard", version=run, default_hp_metric=False),
                  CSVLogger(log_dir, name="csv", version=run)]
    return pl.Trainer(
        accelerator=t.accelerator,
        devices=t.devices,
        num_nodes=t.num_nodes,
        strategy=t.strategy,
        precision=resolve_precision(cfg),
        max_steps=t.max_steps,
        max_epochs=-1,
        accumulate_grad_batches=t.accumulate_grad_batches,
        gradient_clip_val=t.gradient_clip_val,
        gradient_clip_algorithm=t.gradient_clip_algorithm,
        val_check_interval=cfg.val.every_n_steps * t.accumulate_grad_batches,
        check_val_every_n_epoch=None,
        num_sanity_val_steps=cfg.val.sanity_steps,
        log_every_n_steps=t.log_every_n_steps,
        use_distributed_sampler=False,
        plugins=[AtomicCheckpointIO()],
        callbacks=cbs,
        logger=logger,
        enable_progress_bar=t.progress_bar,
        enable_model_summary=t.progress_bar,
        default_root_dir=out_dir,
    )


@dataclass
class TrainResult:
    """What a finished :func:`train` produced."""

    out_dir: Path
    global_step: int
    last_checkpoint: Path | None
    best_checkpoint: Path | None
    weights: Path | None
    metrics: dict[str, float] = field(default_factory=dict)


def train(
    cfg: ExperimentConfig,
    data_root: str | Path,
    out_dir: str | Path,
    *,
    resume: bool = False,
    callbacks: list[Callback] | tuple = (),
    export: bool = True,
) -> TrainResult:
    """Train ``cfg`` on the KITTI-layout ``data_root``; write everything under ``out_dir``.

    Bad input (missing root, sequence, poses, sequences too short for the validation
    segments, an existing run without ``resume``) raises :class:`EliotError` before any
    process or model is started. A non-finite loss stops training with an
    :class:`EliotError` naming the step; ``last.ckpt`` then still holds the last good state.
    """
    out_dir = Path(out_dir).expanduser()
    init = None if cfg.trainer.init_weights is None else _initial_weights(cfg, cfg.trainer.init_weights)
    train_ds, val_ds = build_datasets(cfg, data_root)
    check_validation_lengths(val_ds, cfg.val.segment_lengths)
    last = out_dir / CHECKPOINT_DIR / LAST
    ckpt_path = None
    if resume:
        if last.is_file():
            _check_resume_compatible(cfg, last)
            ckpt_path = str(last)
        else:
            log.warning("nothing to resume in %s (no %s): starting a new run", out_dir, last)
    elif last.is_file():
        raise EliotError("a run exists here already; pass --resume to continue it or choose another --out",
                         path=out_dir)
    torch.set_float32_matmul_precision(cfg.trainer.matmul_precision)
    set_torch_threads(cfg.trainer.threads)
    pl.seed_everything(cfg.trainer.seed, workers=True, verbose=False)
    module = EliotLightningModule(cfg)
    if init is not None and ckpt_path is None:
        module.model.load_state_dict(init.state_dict(), strict=True)
    data = PairDataModule(cfg, train_ds, val_ds)
    trainer = build_trainer(cfg, out_dir, callbacks=callbacks)
    trainer.fit(module, datamodule=data, ckpt_path=ckpt_path)

    io_plugin = trainer.strategy.checkpoint_io
    refused = getattr(io_plugin, "refused", [])
    if module.stop_reason is not None or refused:
        reason = module.stop_reason or f"non-finite weights (checkpoint {refused[0]} not written)"
        good = f"the last good checkpoint is {last}" if last.is_file() else "no checkpoint was written"
        raise EliotError(f"training stopped: {reason}; {good}")

    best = out_dir / CHECKPOINT_DIR / BEST
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    weights = None
    if export and trainer.is_global_zero:
        source = best if best.is_file() else last
        if source.is_file():
            weights = export_checkpoint(source, out_dir / "model.safetensors")
    return TrainResult(out_dir, int(trainer.global_step), last if last.is_file() else None,
                       best if best.is_file() else None, weights, metrics)


# --------------------------------------------------------------------------- export


def _load_checkpoint(path: Path) -> dict[str, Any]:
    """A training checkpoint, read with ``weights_only=True`` (tensors and plain containers
    only: no arbitrary objects are unpickled) and memory-mapped."""
    if not path.is_file():
        raise EliotError("checkpoint not found", path=path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:  # torch raises many types for a damaged or foreign file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise EliotError(f"cannot read checkpoint ({type(exc).__name__}: {first})", path=path) from None


def _initial_weights(cfg: ExperimentConfig, path: Path) -> torch.nn.Module:
    """The network of ``trainer.init_weights``, which must be of the configured model (the
    exported config, the input section included)."""
    from eliot_lo.model.serialization import load_weights, read_config

    path = Path(path).expanduser()
    if read_config(path) != cfg.inference_model_config():
        raise EliotError("trainer.init_weights: the weights are of another model than the configured one "
                         "(compare the file's config with `model:` and the data section's input settings)",
                         path=path)  # fmt: skip
    return load_weights(path)


def _check_resume_compatible(cfg: ExperimentConfig, ckpt_path: Path) -> None:
    """The model of the run being resumed must be the configured one (else the weights
    cannot load); other sections (steps, lr, data) may change on resume."""
    ckpt = _load_checkpoint(ckpt_path)
    try:
        saved = ckpt["hyper_parameters"]["config"]["model"]
    except (KeyError, TypeError):
        raise EliotError("not an eliot training checkpoint (no config)", path=ckpt_path) from None
    if saved != cfg.model.model_dump(mode="json"):
        raise EliotError("cannot resume: the configured model differs from the checkpoint's "
                         "(see the run's config.yaml)", path=ckpt_path)


def export_checkpoint(checkpoint: str | Path, out: str | Path, *, keypoints: int | None = None) -> Path:
    """Write the network of a training checkpoint as ``.safetensors`` (model config in the
    metadata, via :func:`eliot_lo.model.serialization.save_weights`) plus a ``.json`` beside it
    with the model config, the step and the checkpoint's validation metrics. Loading it back
    (:func:`eliot_lo.model.serialization.load_weights`) never unpickles.

    The exported model config describes the input the network was trained on: the data
    section's ``num_points`` / ``min_range`` / ``max_range`` are folded into ``input``
    (:meth:`~eliot_lo.train.config.ExperimentConfig.inference_model_config`), because
    inference prepares scans from ``model.input``. Inference does not reproduce
    ``data.subsample`` (voxel / systematic); when it was used, a warning says so and the
    ``.json`` records it under ``training_preprocessing``.

    ``keypoints``: the exported network runs with this many keypoints per scan
    (:func:`eliot_lo.model.with_keypoints`; the ``.json`` records the trained count under
    ``trained_keypoints``); ``None``: the training run's."""
    from eliot_lo.io.atomic import atomic_write_text
    from eliot_lo.model import build_model, with_keypoints
    from eliot_lo.model.config import ModelConfig
    from eliot_lo.model.serialization import save_weights

    checkpoint, out = Path(checkpoint), Path(out)
    ckpt = _load_checkpoint(checkpoint)
    try:
        cfg_dict = ckpt["hyper_parameters"]["config"]
        model_cfg = ModelConfig.model_validate(cfg_dict["model"])
        data_cfg = DataConfig.model_validate(cfg_dict.get("data", {}))
        model_cfg = fold_data_into_model_input(model_cfg, data_cfg)
        state = {k.removeprefix("model."): v for k, v in ckpt["state_dict"].items() if k.startswith("model.")}
    except (KeyError, TypeError, ValueError) as exc:
        raise EliotError(f"not an eliot training checkpoint ({exc})", path=checkpoint) from None
    if not _state_is_finite({"state_dict": state}):
        raise EliotError("checkpoint weights contain NaN/Inf; not exporting", path=checkpoint)
    model = build_model(model_cfg)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise EliotError(f"checkpoint does not match its model config: {str(exc).splitlines()[0]}",
                         path=checkpoint) from None
    if data_cfg.subsample != "none":
        log.warning("%s was trained on %s-subsampled scans (data.subsample); inference does not "
                    "subsample, so its input differs from the training input", checkpoint, data_cfg.subsample)
    trained_keypoints = model_cfg.set_abstraction.n_key
    model = with_keypoints(model, keypoints, checkpoint)
    model_cfg = model.config
    path = save_weights(model, model_cfg, out)
    metrics = {}
    for cb_state in ckpt.get("callbacks", {}).values():
        if isinstance(cb_state, dict) and cb_state.get("monitor") == "val/t_rel" and cb_state.get("best_model_score") is not None:
            metrics["val/t_rel"] = float(cb_state["best_model_score"])
    info = {"model": model_cfg.model_dump(mode="json"), "checkpoint": str(checkpoint),
            "global_step": int(ckpt.get("global_step", 0)), "epoch": int(ckpt.get("epoch", 0)),
            "metrics": metrics, "experiment": cfg_dict.get("name"), "trained_keypoints": trained_keypoints,
            "training_preprocessing": data_cfg.model_dump(
                mode="json", include={"num_points", "min_range", "max_range", "subsample", "voxel_size",
                                      "systematic_stride"})}
    atomic_write_text(path.with_suffix(".json"), json.dumps(info, indent=2) + "\n")
    return path
