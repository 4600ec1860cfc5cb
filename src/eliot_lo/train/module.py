"""The Lightning training wrapper around the ELiOT network (kept apart from the
``nn.Module``, as MapMOS does), and the validation metric on chained predictions.

:class:`EliotLightningModule` owns an :class:`~eliot_lo.model.eliot.ELiOT` (``.model``) and
adds what training needs: the dual-quaternion loss, AdamW with warm-up + cosine decay,
a guard against non-finite losses / gradients, per-step seeding of torch's RNG (dropout)
so that a resumed run repeats the uninterrupted one exactly, and the KITTI metric on
validation sequences.

Validation (every ``val.every_n_steps`` optimizer steps) predicts ``T_k_kp1`` for every
consecutive pair of the validation sequences (each DDP rank a shard, gathered on all
ranks), chains them from the first ground-truth pose (``T_world_kp1 = T_world_k @
T_k_kp1``), and scores the trajectories with :func:`eliot_lo.io.kitti.kitti_evaluate_lidar`
(the devkit metric in the camera frame when the sequence has ``calib.txt``, as the devkit
reads poses files, else in the LiDAR frame). Logged: ``val/t_rel`` (%), ``val/r_rel`` (deg/100 m), pooled over
sequences like the devkit's stats, per sequence ``val/<id>/t_rel`` / ``r_rel``, and the
validation losses ``val/loss``, ``val/l_d``, ``val/l_r`` (over the readable pairs).

A validation pair whose scan cannot be read (the dataset marks it ``valid = False``, see
:class:`~eliot_lo.train.data.PairDataset`) is logged with its scan paths and gets the
constant-velocity fallback of :func:`fill_missing_motions` (the previous pair's predicted
motion; identity for a sequence's first pair), as an odometry pipeline would bridge a dropped
scan; the run goes on and ``val/missing_pairs`` counts such pairs.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch

from eliot_lo.core.geometry import accumulate, dual_quat_to_matrix
from eliot_lo.core.metrics import KittiReport, trajectory_distances
from eliot_lo.errors import EliotError
from eliot_lo.io.dataset import Dataset
from eliot_lo.io.kitti import kitti_evaluate_lidar
from eliot_lo.train.config import ExperimentConfig, OptimConfig
from eliot_lo.train.data import PairDataset, ResumableDataLoader

__all__ = [
    "EliotLightningModule",
    "correspondence_loss",
    "check_validation_lengths",
    "evaluate_relative_motions",
    "fill_missing_motions",
    "lr_factor",
]

log = logging.getLogger("eliot_lo.train")


def _yaw(T: np.ndarray) -> np.ndarray:
    """Yaw (rad, about LiDAR z) of rigid transforms ``(M, 4, 4)``."""
    return np.arctan2(T[:, 1, 0], T[:, 0, 0])


def correspondence_loss(
    q_hat: torch.Tensor, p: torch.Tensor, valid: torch.Tensor, T_p_q: torch.Tensor, cap: float
) -> torch.Tensor:
    """Mean over valid keypoints of ``min(|q_hat_i - T_p_q^-1 p_i|, cap)`` (see
    :class:`~eliot_lo.train.config.LossConfig`): ``q_hat``, ``p`` ``[B, M, 3]``, ``valid``
    ``[B, M]``, ``T_p_q`` ``[B, 4, 4]`` (the label, after augmentation)."""
    T = torch.linalg.inv(T_p_q.double()).to(q_hat.dtype)  # T_Q_P
    target = p.to(q_hat.dtype) @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    err = (q_hat - target).norm(dim=-1).clamp(max=cap)
    v = valid.to(err.dtype)
    return (err * v).sum() / v.sum().clamp_min(1.0)


def lr_factor(step: int, optim: OptimConfig, max_steps: int) -> float:
    """Multiplier of ``optim.lr`` after ``step`` optimizer steps (see :class:`OptimConfig`)."""
    w = optim.warmup_steps
    if w > 0 and step < w:
        return optim.warmup_start_factor + (1.0 - optim.warmup_start_factor) * step / w
    if optim.schedule == "constant":
        return 1.0
    span = max(max_steps - w, 1)
    progress = min(max(step - w, 0) / span, 1.0)
    return optim.min_lr_ratio + (1.0 - optim.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _sequence_poses(seq: Dataset, num_pairs: int, T_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
    """Ground truth and chained estimate (the first ``num_pairs + 1`` poses, LiDAR frame) and
    the sequence's map to the devkit's frame (``T_cam0_lidar``, or None), as
    :func:`eliot_lo.io.kitti.kitti_evaluate_lidar` scores them."""
    gt = np.asarray(seq.gt_poses, dtype=np.float64)[: num_pairs + 1]
    return gt, accumulate(T_rel, T_world_first=gt[0]), seq.T_cam0_lidar


def _sequence_order(dataset: PairDataset, si: int) -> np.ndarray:
    """Rows of sequence ``si``'s pairs in frame order."""
    pairs = dataset.pairs
    rows = np.flatnonzero(pairs[:, 0] == si)
    return rows[np.argsort(pairs[rows, 1], kind="stable")]


def fill_missing_motions(dataset: PairDataset, T_rel: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``T_rel`` with every pair where ``valid`` is ``False`` replaced by the constant-velocity
    fallback: the motion of the previous pair of the same sequence (itself possibly a
    fallback), identity for a sequence's first pair. Returns a new array."""
    T_rel = np.array(T_rel, dtype=np.float64, copy=True)
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != (len(T_rel),):
        raise EliotError(f"{valid.shape} validity flags for {len(T_rel)} motions")
    for si in range(len(dataset.sequences)):
        previous = np.eye(4)
        for row in _sequence_order(dataset, si):
            if not valid[row]:
                T_rel[row] = previous
            previous = T_rel[row]
    return T_rel


def evaluate_relative_motions(
    dataset: PairDataset,
    T_rel: np.ndarray,
    *,
    lengths: Sequence[float],
    step_size: int = 10,
    valid: np.ndarray | None = None,
) -> KittiReport:
    """KITTI metric of per-pair motions ``T_rel`` ``(len(dataset), 4, 4)`` over a consecutive
    pair dataset (a validation set): chained per sequence from the first ground-truth pose.

    ``valid`` (bool per pair, default all) marks pairs without a prediction (an unreadable
    scan); they get :func:`fill_missing_motions`'s constant-velocity fallback.
    ``T_rel = identity`` gives the identity-motion (standing still) baseline.
    """
    T_rel = np.asarray(T_rel, dtype=np.float64)
    if len(T_rel) != len(dataset):
        raise EliotError(f"{len(T_rel)} motions for {len(dataset)} pairs")
    if valid is not None:
        T_rel = fill_missing_motions(dataset, T_rel, valid)
    pairs = dataset.pairs
    out = {}
    for si, seq in enumerate(dataset.sequences):
        order = _sequence_order(dataset, si)
        if len(order) == 0:
            continue
        if not np.array_equal(pairs[order, 2] - pairs[order, 1], np.ones(len(order), dtype=np.int64)) or not \
                np.array_equal(pairs[order, 1], np.arange(len(order))):
            raise EliotError(f"sequence {seq.sequence_id}: validation pairs must be consecutive scans from 0")
        out[seq.sequence_id] = _sequence_poses(seq, len(order), T_rel[order])
    return kitti_evaluate_lidar(out, step_size=step_size, lengths=lengths)


def check_validation_lengths(dataset: PairDataset, lengths: Sequence[float]) -> None:
    """Raise :class:`EliotError` when a validation sequence is shorter than the shortest
    segment length (the KITTI metric would have no segment to score)."""
    shortest = min(lengths)
    for si, seq in enumerate(dataset.sequences):
        n = int(np.sum(dataset.pairs[:, 0] == si))
        dist = trajectory_distances(np.asarray(seq.gt_poses)[: n + 1])
        if len(dist) == 0 or dist[-1] < shortest:
            raise EliotError(
                f"validation sequence {seq.sequence_id} is {float(dist[-1]) if len(dist) else 0.0:.2f} m long, "
                f"shorter than the shortest segment ({shortest:g} m); set val.segment_lengths"
            )


class EliotLightningModule(pl.LightningModule):
    """Training wrapper: ``.model`` is the ELiOT network, ``.cfg`` the experiment config.

    Batches are dicts from :func:`eliot_lo.train.data.collate_pairs`: ``points_p``,
    ``points_q`` ``[B, N, 4]``, ``dq_gt`` ``[B, 8]``, ``index`` ``[B]``.
    """

    def __init__(self, config: ExperimentConfig | dict[str, Any]):
        super().__init__()
        from eliot_lo.model import build_model

        cfg = config if isinstance(config, ExperimentConfig) else ExperimentConfig.model_validate(config)
        self.cfg = cfg
        self.save_hyperparameters({"config": cfg.to_dict()})
        # built as exported: model.input carries the training input (data.num_points, ranges)
        self.model = build_model(cfg.inference_model_config())
        self.log_var = None
        if cfg.loss.weighting == "learned":
            init = [-math.log(max(cfg.loss.w_d, 1e-6)), -math.log(max(cfg.loss.w_r, 1e-6))]
            self.log_var = torch.nn.Parameter(torch.tensor(init, dtype=torch.float32))
        self.stop_reason: str | None = None
        self._val_index: list[torch.Tensor] = []
        self._val_dq: list[torch.Tensor] = []
        self._val_valid: list[torch.Tensor] = []
        self._baselines: dict[str, float] | None = None

    # ------------------------------------------------------------------ steps

    def forward(self, points_p: torch.Tensor, points_q: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.model(points_p, points_q)

    def _losses(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        from eliot_lo.model.losses import dual_quat_loss

        lc = self.cfg.loss
        out = self.model(batch["points_p"], batch["points_q"])
        # the raw head output: the loss projects it onto unit dual quaternions itself
        pred = out.get("dq_raw", out["dq"])
        losses = dual_quat_loss(pred.float(), batch["dq_gt"].float(), w_d=lc.w_d, w_r=lc.w_r)
        if self.log_var is not None:  # homoscedastic uncertainty weighting
            s_d, s_r = self.log_var[0], self.log_var[1]
            losses["loss"] = (losses["l_d"] * torch.exp(-s_d) + s_d
                              + losses["l_r"] * torch.exp(-s_r) + s_r)  # fmt: skip
        if "q_hat" in out and "T_p_q" in batch:
            losses["l_corr"] = correspondence_loss(
                out["q_hat"], out["keypoints_p"], out["valid"], batch["T_p_q"], lc.corr_cap
            )
            if lc.w_corr > 0:
                losses["loss"] = losses["loss"] + lc.w_corr * losses["l_corr"]
        if "dq_coarse" in out:  # the first pass of a refining model: supervised alike
            coarse = dual_quat_loss(out["dq_coarse"].float(), batch["dq_gt"].float(), w_d=lc.w_d, w_r=lc.w_r)
            losses["l_d_coarse"], extra = coarse["l_d"], coarse["loss"]
            if "T_p_q" in batch and "q_hat_coarse" in out:
                losses["l_corr_coarse"] = correspondence_loss(
                    out["q_hat_coarse"], out["keypoints_p"], out["valid_coarse"], batch["T_p_q"], lc.corr_cap
                )
                extra = extra + lc.w_corr * losses["l_corr_coarse"]
            losses["loss"] = losses["loss"] + lc.w_coarse * extra
        if "dq_init" in out:  # the coarse pass (irfe.coarse_radius): supervised alike
            init = dual_quat_loss(out["dq_init"].float(), batch["dq_gt"].float(), w_d=lc.w_d, w_r=lc.w_r)
            losses["l_d_init"], extra = init["l_d"], init["loss"]
            if "T_p_q" in batch:
                losses["l_corr_init"] = correspondence_loss(
                    out["q_hat_init"], out["keypoints_init"], out["valid_init"], batch["T_p_q"], lc.corr_cap
                )
                extra = extra + lc.w_corr * losses["l_corr_init"]
            losses["loss"] = losses["loss"] + lc.w_init * extra
        return losses, out["dq"]

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        # Data order: the loader records how many batches of the epoch the loop has taken
        # (its own iterator runs ahead), so a checkpoint written after this batch resumes
        # with the next one.
        loader = self.trainer.train_dataloader
        if isinstance(loader, ResumableDataLoader):
            loader.consumed_batches = batch_idx + 1
        # torch RNG (dropout) as a function of (seed, step, rank): a resumed run draws the same.
        state = np.random.SeedSequence(
            (self.cfg.trainer.seed, self.global_step, self.global_rank, batch_idx)
        ).generate_state(1, dtype=np.uint64)[0]
        torch.manual_seed(int(state) & 0x7FFF_FFFF_FFFF_FFFF)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        losses, _ = self._losses(batch)
        loss = losses["loss"]
        if not torch.isfinite(loss.detach()):
            self.stop_reason = (
                f"non-finite training loss ({loss.item()}) at step {self.global_step} "
                f"(pairs {batch['index'].tolist()})"
            )
        bs = batch["points_p"].shape[0]
        self.log("train/loss", loss.detach(), prog_bar=True, batch_size=bs)
        self.log("train/l_d", losses["l_d"].detach(), batch_size=bs)
        self.log("train/l_r", losses["l_r"].detach(), batch_size=bs)
        for key in ("l_corr", "l_d_coarse", "l_corr_coarse", "l_d_init", "l_corr_init"):
            if key in losses:
                self.log(f"train/{key}", losses[key].detach(), batch_size=bs)
        self.log("train/lr", self.optimizers().param_groups[0]["lr"], batch_size=bs)
        return loss

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        # After backward (and the DDP all-reduce, so every rank sees the same gradients),
        # before clipping and the step. A non-finite gradient drops every gradient (AdamW
        # then leaves the weights as they are) and stops training: the weights, and so every
        # checkpoint written afterwards, stay the last good ones.
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if not grads:
            return
        norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g.float()) for g in grads]))
        finite = bool(torch.isfinite(norm))
        if not finite and self.stop_reason is None:
            self.stop_reason = f"non-finite gradients at step {self.global_step}"
        # one decision for all ranks (a rank that stopped alone would hang the others)
        stop = self.trainer.strategy.reduce_boolean_decision(not finite or self.stop_reason is not None, all=False)
        if stop:
            for p in self.parameters():
                p.grad = None
            if self.stop_reason is None:
                self.stop_reason = f"non-finite loss or gradients on another rank at step {self.global_step}"
            self.trainer.should_stop = True
            return
        self.log("train/grad_norm", norm, batch_size=1)

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        valid = batch.get("valid")
        if valid is None:
            valid = torch.ones_like(batch["index"], dtype=torch.bool)
        valid = valid.to(torch.bool)
        if bool(valid.any()):
            good = {k: v[valid] for k, v in batch.items() if k in ("points_p", "points_q", "dq_gt", "T_p_q")}
            losses, dq_good = self._losses(good)
            bs = int(valid.sum())
            self.log("val/loss", losses["loss"], sync_dist=True, batch_size=bs)
            self.log("val/l_d", losses["l_d"], sync_dist=True, batch_size=bs)
            self.log("val/l_r", losses["l_r"], sync_dist=True, batch_size=bs)
            for key in ("l_corr", "l_d_coarse", "l_corr_coarse", "l_d_init", "l_corr_init"):
                if key in losses:
                    self.log(f"val/{key}", losses[key], sync_dist=True, batch_size=bs)
            dq = torch.zeros((len(valid), 8), dtype=torch.float32, device=dq_good.device)
            dq[valid] = dq_good.detach().float()
        else:  # nothing readable in this batch: every pair gets the fallback
            dq = torch.zeros((len(valid), 8), dtype=torch.float32, device=batch["index"].device)
        dq[~valid, 0] = 1.0  # identity placeholder; replaced by the fallback at the epoch end
        self._val_index.append(batch["index"].detach())
        self._val_dq.append(dq)
        self._val_valid.append(valid.detach())

    def on_validation_epoch_start(self) -> None:
        self._val_index.clear()
        self._val_dq.clear()
        self._val_valid.clear()

    def on_validation_epoch_end(self) -> None:
        dataset: PairDataset = self.trainer.datamodule.val_dataset
        n = len(dataset)
        per_rank = math.ceil(n / self.trainer.world_size)
        index = torch.full((per_rank,), -1, dtype=torch.int64, device=self.device)
        dq = torch.zeros((per_rank, 8), dtype=torch.float32, device=self.device)
        dq[:, 0] = 1.0
        valid = torch.zeros((per_rank,), dtype=torch.int64, device=self.device)
        if self._val_index:
            mine_i = torch.cat(self._val_index)
            index[: len(mine_i)] = mine_i
            dq[: len(mine_i)] = torch.cat(self._val_dq)
            valid[: len(mine_i)] = torch.cat(self._val_valid).to(torch.int64)
        if self.trainer.world_size > 1:
            index = self.all_gather(index).reshape(-1)
            dq = self.all_gather(dq).reshape(-1, 8)
            valid = self.all_gather(valid).reshape(-1)
        keep = index >= 0
        index, dq = index[keep].cpu().numpy(), dq[keep].cpu().double().numpy()
        valid = valid[keep].cpu().numpy().astype(bool)
        if self.trainer.sanity_checking and len(np.unique(index)) < n:
            return  # a sanity check sees only a few batches: no trajectory to score
        if len(np.unique(index)) != n or len(index) != n:
            raise EliotError(f"validation covered {len(np.unique(index))} of {n} pairs "
                             f"({len(index)} predictions)")
        T_rel = np.empty((n, 4, 4))
        T_rel[index] = dual_quat_to_matrix(dq)
        is_valid = np.zeros(n, dtype=bool)
        is_valid[index] = valid
        for i in np.flatnonzero(~is_valid):
            p, q = dataset.pair_paths(int(i))
            log.warning("validation pair %d (%s, %s) has an unreadable scan: using the "
                        "constant-velocity fallback motion", int(i), p, q)
        report = evaluate_relative_motions(
            dataset, T_rel, lengths=self.cfg.val.segment_lengths, step_size=self.cfg.val.step_size,
            valid=is_valid,
        )
        diag = self._collapse_diagnostics(dataset, T_rel, is_valid)
        for key, value in diag.items():
            self.log(f"val/{key}", value, sync_dist=True)
        self.log("val/missing_pairs", float(n - is_valid.sum()), sync_dist=True)
        # identical on every rank (computed from the gathered predictions); the sync is a
        # no-op mean that keeps Lightning's bookkeeping uniform across ranks
        self.log("val/t_rel", float(report.pooled.t_rel), prog_bar=True, sync_dist=True)
        self.log("val/r_rel", float(report.pooled.r_rel), sync_dist=True)
        for sid, rep in report.sequences.items():
            self.log(f"val/{sid}/t_rel", float(rep.t_rel), sync_dist=True)
            self.log(f"val/{sid}/r_rel", float(rep.r_rel), sync_dist=True)
        self.last_val_report = report

    def _collapse_diagnostics(
        self, dataset: PairDataset, T_rel: np.ndarray, valid: np.ndarray
    ) -> dict[str, float]:
        """What makes a collapse visible next to ``val/t_rel``: the KITTI metric and losses
        of the two constant predictors on the same validation pairs (``identity``: standing
        still; ``mean``: the mean motion of the consecutive training pairs), and the correlation of the predicted
        forward translation (``corr_tx``, LiDAR x) and yaw (``corr_yaw``) with the truth
        over the readable pairs. A model that predicts one motion for every pair has
        correlations near 0 and a t_rel near the ``mean`` baseline's."""
        from eliot_lo.core.geometry import matrix_to_dual_quat, mean_motion

        n = len(dataset)
        gt = np.stack([dataset.label(i) for i in range(n)])
        out: dict[str, float] = {}
        v = valid.astype(bool)
        if v.sum() >= 3:
            for key, f in (("corr_tx", lambda T: T[:, 0, 3]), ("corr_yaw", _yaw)):
                a, b = f(T_rel[v]), f(gt[v])
                ok = a.std() > 0 and b.std() > 0
                out[key] = float(np.corrcoef(a, b)[0, 1]) if ok else 0.0
        if self._baselines is None:
            train: PairDataset = self.trainer.datamodule.train_dataset
            # consecutive pairs only: the validation pairs are (k, k + 1)
            rows = np.flatnonzero(train.pairs[:, 2] - train.pairs[:, 1] == 1)
            labels = np.stack([train.label(int(i)) for i in rows])
            mean = mean_motion(labels)
            lc = self.cfg.val
            base: dict[str, float] = {}
            dq_gt = matrix_to_dual_quat(gt)
            for name, T in (("identity", np.eye(4)), ("mean", mean)):
                rep = evaluate_relative_motions(
                    dataset, np.broadcast_to(T, (n, 4, 4)).copy(), lengths=lc.segment_lengths,
                    step_size=lc.step_size,
                )
                dq = np.broadcast_to(matrix_to_dual_quat(T), dq_gt.shape)
                flip = np.where(dq_gt[:, :1] < 0, -1.0, 1.0)
                base[f"baseline_{name}_t_rel"] = float(rep.pooled.t_rel)
                base[f"baseline_{name}_r_rel"] = float(rep.pooled.r_rel)
                base[f"baseline_{name}_l_d"] = float(np.linalg.norm(dq[:, 4:] - flip * dq_gt[:, 4:], axis=1).mean())
                base[f"baseline_{name}_l_r"] = float(np.linalg.norm(dq[:, :4] - flip * dq_gt[:, :4], axis=1).mean())
            self._baselines = base
        out.update(self._baselines)
        return out

    # ------------------------------------------------------------------ optimisation

    def configure_optimizers(self) -> dict[str, Any]:
        """AdamW; weight decay on weight matrices / kernels only (``ndim >= 2``), not on
        biases, norms or embeddings of one dimension (the usual transformer practice)."""
        o = self.cfg.optim
        decay, no_decay = [], []
        for p in self.model.parameters():
            if p.requires_grad:
                (decay if p.ndim >= 2 else no_decay).append(p)
        if self.log_var is not None:
            no_decay.append(self.log_var)
        groups = [{"params": decay, "weight_decay": o.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
        opt = torch.optim.AdamW([g for g in groups if g["params"]], lr=o.lr, betas=tuple(o.betas), eps=o.eps)
        max_steps = self.cfg.trainer.max_steps
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, o, max_steps))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}
