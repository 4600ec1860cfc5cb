"""Pair datasets over KITTI-layout roots, scan preprocessing, the on-disk scan cache, and
samplers / loaders whose data order survives a kill.

* :class:`ScanPreprocessor`: the deterministic part of preparing a scan (finite points,
  range crop, optional voxel / systematic subsampling), see
  :class:`~eliot_lo.train.config.DataConfig`.
* :class:`ScanCache`: decoded and preprocessed scans as ``.npy`` files under a cache folder,
  keyed by a hash of what produced them (scan path, size, mtime, preprocessing settings),
  as MapMOS caches its expensive preprocessing. Writes are atomic.
* :class:`PairDataset`: pairs ``(k, k + s)`` of one or more sequences with the LiDAR-frame
  label ``T_k_kps = inv(T_world_k) @ T_world_kps`` (network pair ``P = k``, ``Q = k + s``,
  target ``T_P_Q``), a fixed point budget per cloud drawn at random without replacement
  (:func:`eliot_lo.model.preprocess.prepare_scan`, as at inference), and augmentation.
  Keys are ``index`` or ``(epoch, index)``; all randomness comes from the key, so a pair is
  the same on any worker, rank or resume. A scan that cannot be read is logged with its path.
  In training (``substitute=True``) the pair is replaced by the next readable one, so every
  batch keeps its size (which DDP needs) and the epoch goes on. In validation
  (``substitute=False``) the pair keeps its index and comes back marked ``valid = False``
  (zero points): the validation chains a documented fallback motion in its place (see
  :func:`eliot_lo.train.module.evaluate_relative_motions`), so every pair is still covered.
* :class:`EpochSampler` (shuffled, sharded across DDP ranks, seeded by epoch, able to start
  mid-epoch) and :class:`ResumableDataLoader` (Lightning's stateful-loader interface:
  ``state_dict`` / ``load_state_dict`` record the epoch and the batches consumed, so a
  resumed run sees exactly the batches the uninterrupted run would have seen).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler
from torch.utils.data import Dataset as TorchDataset

from eliot_lo.core.geometry import matrix_to_dual_quat, range_mask, relative
from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import atomic_write_bytes
from eliot_lo.io.dataset import Dataset, location
from eliot_lo.io.factory import open_sequences
from eliot_lo.model.preprocess import budget_options, prepare_scan, voxel_budget
from eliot_lo.train.augment import PairAugmenter
from eliot_lo.train.config import ExperimentConfig

__all__ = [
    "EpochSampler",
    "PairDataset",
    "ResumableDataLoader",
    "ScanCache",
    "ScanPreprocessor",
    "ShardSampler",
    "build_datasets",
    "collate_pairs",
    "default_cache_dir",
]

log = logging.getLogger("eliot_lo.train")

CACHE_VERSION = 2  # bump when the preprocessing code changes what it produces


# --------------------------------------------------------------------------- preprocessing


class ScanPreprocessor:
    """The deterministic, cacheable part of scan preparation (see :class:`DataConfig`):
    finite points, ``min_range <= |xyz| <= max_range``, then ``subsample`` (``none``,
    ``voxel`` with ``voxel_size``, ``systematic`` with ``systematic_stride``), then, for a
    model with the voxel budget (``budget = (num_points, voxel_size)``), the budget itself
    (:func:`~eliot_lo.model.preprocess.voxel_budget`: deterministic, and the same points
    again when the pair is drawn)."""

    def __init__(
        self,
        min_range: float = 0.0,
        max_range: float | None = None,
        subsample: str = "none",
        voxel_size: float = 0.1,
        systematic_stride: int = 2,
        budget: tuple[int, float] | None = None,
    ):
        if subsample not in ("none", "voxel", "systematic"):
            raise EliotError(f"unknown subsampling {subsample!r} (none, voxel, systematic)")
        self.min_range = float(min_range)
        self.max_range = None if max_range is None else float(max_range)
        self.subsample = subsample
        self.voxel_size = float(voxel_size)
        self.systematic_stride = int(systematic_stride)
        self.budget = None if budget is None else (int(budget[0]), float(budget[1]))

    @classmethod
    def from_config(cls, cfg: ExperimentConfig) -> ScanPreprocessor:
        lo, hi = cfg.range_limits
        d, inp = cfg.data, cfg.model.input
        # the voxel budget is deterministic and idempotent: cached instead of the full scan
        budget = (cfg.num_points, inp.voxel_size) if inp.budget == "voxel" else None
        return cls(lo, hi, d.subsample, d.voxel_size, d.systematic_stride, budget)

    def settings(self) -> dict[str, Any]:
        """Everything that changes the output (part of the cache key)."""
        s: dict[str, Any] = {"v": CACHE_VERSION, "min_range": self.min_range, "max_range": self.max_range,
                             "subsample": self.subsample}
        if self.subsample == "voxel":
            s["voxel_size"] = self.voxel_size
        elif self.subsample == "systematic":
            s["systematic_stride"] = self.systematic_stride
        if self.budget is not None:
            s["voxel_budget"] = list(self.budget)
        return s

    def __call__(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float32)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        pts = pts[range_mask(pts[:, :3], self.min_range, self.max_range)]
        if self.subsample == "voxel" and len(pts):
            # first point of every voxel (in scan order): intensities stay measured values
            keys = np.floor(pts[:, :3] / self.voxel_size).astype(np.int64)
            _, first = np.unique(keys, axis=0, return_index=True)
            pts = pts[np.sort(first)]
        elif self.subsample == "systematic":
            pts = pts[:: self.systematic_stride]
        if self.budget is not None and len(pts):
            pts = voxel_budget(pts, *self.budget)
        return np.ascontiguousarray(pts, dtype=np.float32)


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/eliot-lo/scans`` (``~/.cache/eliot-lo/scans``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "eliot-lo" / "scans"


class ScanCache:
    """Read a scan, preprocess it, and keep the result as ``.npy`` keyed by what produced it.

    The key hashes the scan's absolute path, size, modification and status-change times
    (ns) and :meth:`ScanPreprocessor.settings`; a changed (or replaced) file or setting is a
    cache miss, never a stale hit. ``cache_dir=None`` disables the disk cache.

    The cache is an optimisation, never a reason to lose a scan: an entry that cannot be
    read back (truncated, empty, foreign, of the wrong shape or dtype) is a miss (recomputed
    and rewritten), and a failed write (disk full, read-only or unwritable ``cache_dir``) is
    logged once per cache and the points are returned all the same.
    """

    def __init__(self, preprocessor: ScanPreprocessor, cache_dir: str | Path | None):
        self.preprocessor = preprocessor
        self.cache_dir = None if cache_dir is None else Path(cache_dir).expanduser()
        self._settings = json.dumps(preprocessor.settings(), sort_keys=True)
        self._write_failed = False

    def key(self, path: Path) -> str:
        st = path.stat()
        ident = json.dumps([str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ctime_ns, self._settings])
        return hashlib.sha256(ident.encode()).hexdigest()[:32]

    def entry(self, path: Path) -> Path | None:
        """Where the cached scan of ``path`` lives (``None`` when caching is off)."""
        if self.cache_dir is None:
            return None
        k = self.key(path)
        return self.cache_dir / k[:2] / f"{k}.npy"

    def load(self, dataset: Dataset, index: int) -> np.ndarray:
        """Preprocessed ``(M, 4)`` float32 points of scan ``index`` of ``dataset``, read
        through the dataset contract; cached on disk under the scan's own file
        (``dataset.scan_path``), not cached for a scan without one (a bag message)."""
        path = dataset.scan_path(index)
        entry = self.entry(Path(path)) if path is not None and Path(path).is_file() else None
        if entry is not None and entry.is_file():
            cached = self._read_entry(entry)
            if cached is not None:
                return cached
        points = self.preprocessor(dataset[index])
        if entry is not None:
            self._write_entry(entry, points)
        return points

    @staticmethod
    def _read_entry(entry: Path) -> np.ndarray | None:
        """The cached points, or ``None`` (a miss) when the entry is damaged."""
        try:
            points = np.load(entry, allow_pickle=False)
        except (OSError, EOFError, ValueError) as exc:  # truncated, empty or foreign file
            log.warning("damaged cache entry %s (%s): recomputing it", entry, exc)
            return None
        if points.dtype != np.float32 or points.ndim != 2 or points.shape[1] != 4:
            log.warning("cache entry %s holds %s %s, not (M, 4) float32: recomputing it",
                        entry, points.dtype, points.shape)
            return None
        return points

    def _write_entry(self, entry: Path, points: np.ndarray) -> None:
        buf = io.BytesIO()
        np.save(buf, points, allow_pickle=False)
        try:
            atomic_write_bytes(entry, buf.getvalue())
        except OSError as exc:  # disk full, read-only or unwritable cache folder
            if not self._write_failed:
                log.warning("cannot write the scan cache under %s (%s): going on without caching",
                            self.cache_dir, exc.strerror or exc)
                self._write_failed = True


# --------------------------------------------------------------------------- datasets


class PairDataset(TorchDataset):
    """Scan pairs of sequences with ground truth (datasets of :mod:`eliot_lo.io.dataset`,
    read through its contract: ``len``, ``ds[k]``, ``gt_poses``, ``scan_path``) and their
    ground-truth motion.

    Items are dicts: ``points_p``, ``points_q`` ``(num_points, 4)`` float32; ``T_p_q``
    ``(4, 4)`` float64 (after augmentation); ``dq_gt`` ``(8,)`` float32 canonical dual
    quaternion of ``T_p_q``; ``index`` (the pair actually returned), ``sequence`` (position
    in ``sequences``), ``frame_p``, ``frame_q``, ``valid`` (``False`` only for an unreadable
    pair when ``substitute=False``: zero points, identity label).

    ``max_motion`` (metres) leaves out pairs whose ground-truth translation is longer.

    ``substitute=True`` (training) replaces an unreadable pair by the next readable one;
    ``substitute=False`` (validation) returns it, marked invalid, under its own index.

    The point budget and the augmentation draw from ``default_rng((seed, epoch, index))``;
    an integer key means epoch 0, so validation (``augmenter=None``, integer keys) sees the
    same points every time.
    """

    def __init__(
        self,
        sequences: Sequence[Dataset],
        num_points: int,
        preprocessor: ScanPreprocessor | None = None,
        *,
        min_points: int = 16,
        frame_skips: Sequence[int] = (1,),
        augmenter: PairAugmenter | None = None,
        seed: int = 0,
        cache_dir: str | Path | None = None,
        max_pairs_per_sequence: int | None = None,
        substitute: bool = True,
        budget: dict[str, Any] | None = None,
        max_motion: float | None = None,
    ):
        self.sequences = list(sequences)
        self.num_points = int(num_points)
        self.budget = dict(budget or {})  # prepare_scan's ground_share / ground_z
        self.min_points = int(min_points)
        self.augmenter = augmenter
        self.seed = int(seed)
        self.substitute = bool(substitute)
        self.cache = ScanCache(preprocessor or ScanPreprocessor(), cache_dir)
        pairs = []
        for si, seq in enumerate(self.sequences):
            if seq.gt_poses is None:
                raise EliotError("a pair dataset needs ground-truth poses", path=location(seq))
            n = len(seq)
            seq_pairs = [(si, k, k + s) for s in frame_skips for k in range(n - s)]
            if max_motion is not None:
                T = np.asarray(seq.gt_poses)
                seq_pairs = [t for t in seq_pairs
                             if np.linalg.norm(T[t[2], :3, 3] - T[t[1], :3, 3]) <= max_motion]  # fmt: skip
            seq_pairs.sort(key=lambda t: (t[1], t[2]))
            if max_pairs_per_sequence is not None:
                seq_pairs = seq_pairs[:max_pairs_per_sequence]
            pairs.extend(seq_pairs)
        if not pairs:
            raise EliotError(f"no scan pairs with frame skips {list(frame_skips)} in the configured sequences")
        self.pairs = np.asarray(pairs, dtype=np.int64)  # (M, 3): sequence, frame_p, frame_q
        self._bad: set[tuple[int, int]] = set()  # (sequence, frame) of scans that failed

    def __len__(self) -> int:
        return len(self.pairs)

    def label(self, index: int) -> np.ndarray:
        """Ground-truth ``T_P_Q = inv(T_world_p) @ T_world_q`` of pair ``index`` (no augmentation)."""
        si, kp, kq = self.pairs[index]
        poses = self.sequences[si].gt_poses
        return relative(poses[kp], poses[kq])

    def _scan(self, si: int, k: int) -> np.ndarray | None:
        if (si, k) in self._bad:
            return None
        seq = self.sequences[si]
        try:
            points = self.cache.load(seq, k)
        except (EliotError, OSError, ValueError) as exc:
            reason = exc.reason if isinstance(exc, EliotError) else str(exc)
            log.warning("skipping unreadable scan %s: %s", location(seq, k), reason)
            self._bad.add((si, k))
            return None
        if len(points) < self.min_points:
            log.warning("skipping scan %s: %d points after preprocessing (< %d)", location(seq, k), len(points),
                        self.min_points)
            self._bad.add((si, k))
            return None
        return points

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        epoch, index = (0, key) if isinstance(key, (int, np.integer)) else (int(key[0]), int(key[1]))
        n = len(self.pairs)
        for attempt in range(n):
            i = (index + attempt) % n
            si, kp, kq = (int(v) for v in self.pairs[i])
            p = self._scan(si, kp)
            q = self._scan(si, kq) if p is not None else None
            if p is None or q is None:
                if not self.substitute:
                    return self._invalid_item(i)
                continue
            # one generator per (seed, epoch, pair): the same draws on any worker, rank or resume
            rng = np.random.default_rng((self.seed, epoch, i))
            # the point budget exactly as inference draws it (model.preprocess.prepare_scan)
            p = prepare_scan(p, self.num_points, generator=rng, **self.budget)
            q = prepare_scan(q, self.num_points, generator=rng, **self.budget)
            T = self.label(i)
            if self.augmenter is not None:
                p, q, T = self.augmenter(p, q, T, rng)
            return {
                "points_p": np.ascontiguousarray(p, dtype=np.float32),
                "points_q": np.ascontiguousarray(q, dtype=np.float32),
                "T_p_q": T,
                "dq_gt": matrix_to_dual_quat(T).astype(np.float32),
                "index": i,
                "sequence": si,
                "frame_p": kp,
                "frame_q": kq,
                "valid": True,
            }
        raise EliotError("no readable scan pair left in the dataset (every scan failed to load)")


    def _invalid_item(self, i: int) -> dict[str, Any]:
        si, kp, kq = (int(v) for v in self.pairs[i])
        zeros = np.zeros((self.num_points, 4), dtype=np.float32)
        T = np.eye(4)
        return {"points_p": zeros, "points_q": zeros.copy(), "T_p_q": T,
                "dq_gt": matrix_to_dual_quat(T).astype(np.float32), "index": i, "sequence": si,
                "frame_p": kp, "frame_q": kq, "valid": False}

    def pair_paths(self, index: int) -> tuple[Path | None, Path | None]:
        """The scan files of pair ``index`` (:func:`eliot_lo.io.dataset.location`)."""
        si, kp, kq = (int(v) for v in self.pairs[index])
        seq = self.sequences[si]
        return location(seq, kp), location(seq, kq)


def build_datasets(cfg: ExperimentConfig, root: str | Path) -> tuple[PairDataset, PairDataset]:
    """The training and validation :class:`PairDataset` of an experiment over ``root``.

    Checks the root and every sequence first (:func:`open_sequences`), so bad input fails
    before any model is built. Validation pairs are consecutive scans without augmentation.
    """
    train_seqs = open_sequences(root, cfg.data.train_sequences, what="training")
    val_seqs = open_sequences(root, cfg.data.val_sequences, what="validation")
    pre = ScanPreprocessor.from_config(cfg)
    cache_dir = None if not cfg.data.cache else (cfg.data.cache_dir or default_cache_dir())
    inp = cfg.model.input
    common = dict(min_points=cfg.data.min_points, seed=cfg.trainer.seed, cache_dir=cache_dir,
                  budget=budget_options(inp))
    train = PairDataset(
        train_seqs, cfg.num_points, pre, frame_skips=cfg.data.frame_skips, max_motion=cfg.data.max_motion,
        augmenter=PairAugmenter(cfg.augment) if cfg.augment.enabled else None,
        **common,
    )
    # validation keeps every index (an unreadable pair is marked, not replaced) so that the
    # chained trajectories stay aligned with the ground truth
    val = PairDataset(val_seqs, cfg.num_points, pre, frame_skips=(1,),
                      max_pairs_per_sequence=cfg.val.max_pairs_per_sequence, substitute=False, **common)
    return train, val


def collate_pairs(items: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """Stack dataset items into a batch of tensors (``T_p_q`` stays float64)."""
    out: dict[str, torch.Tensor] = {}
    for k in items[0]:
        values = [it[k] for it in items]
        if isinstance(values[0], np.ndarray):
            out[k] = torch.from_numpy(np.stack(values))
        elif isinstance(values[0], (bool, np.bool_)):
            out[k] = torch.as_tensor(values, dtype=torch.bool)
        else:
            out[k] = torch.as_tensor(values, dtype=torch.int64)
    return out


# --------------------------------------------------------------------------- samplers and loaders


class EpochSampler(Sampler):
    """Shuffled indices seeded by ``(seed, epoch)``, sharded across ranks, resumable.

    Like ``torch.utils.data.DistributedSampler``: the permutation is padded (repeating its
    start) to a multiple of ``world_size`` and rank ``r`` takes positions ``r::world_size``,
    so every rank has the same number of samples. It yields ``(epoch, index)`` keys so that
    the dataset's augmentation is seeded by the epoch as well. :meth:`resume` makes the
    next pass over ``epoch`` start at a position (used by :class:`ResumableDataLoader`); the
    check happens lazily, when iteration starts, because Lightning calls ``set_epoch`` after
    it has created the loader's iterator.
    """

    def __init__(self, num_samples: int, *, seed: int = 0, shuffle: bool = True, rank: int = 0, world_size: int = 1):
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} out of range for world size {world_size}")
        self.n = int(num_samples)
        self.seed = int(seed)
        self.shuffle = shuffle
        self.rank = int(rank)
        self.world_size = int(world_size)
        self.epoch = 0
        self._resume: tuple[int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume(self, epoch: int, start: int) -> None:
        """Start the next pass at position ``start`` if it is a pass over ``epoch``."""
        self._resume = (int(epoch), int(start))

    def __len__(self) -> int:
        return math.ceil(self.n / self.world_size)

    def indices(self, epoch: int) -> np.ndarray:
        """This rank's full index order of ``epoch``."""
        if self.shuffle:
            order = np.random.default_rng((self.seed, 0x5A3, int(epoch))).permutation(self.n)
        else:
            order = np.arange(self.n)
        total = len(self) * self.world_size
        if total > self.n:
            order = np.concatenate([order, order[: total - self.n]])
        return order[self.rank :: self.world_size]

    def __iter__(self) -> Iterator[tuple[int, int]]:
        epoch, start = self.epoch, 0
        if self._resume is not None:
            if self._resume[0] == epoch:
                start = self._resume[1]
            self._resume = None  # applies to one pass only
        for i in self.indices(epoch)[start:]:
            yield (epoch, int(i))


class ShardSampler(Sampler):
    """Indices ``rank, rank + world_size, ...`` in order (validation: no padding, no shuffle)."""

    def __init__(self, num_samples: int, *, rank: int = 0, world_size: int = 1):
        self.n, self.rank, self.world_size = int(num_samples), int(rank), int(world_size)

    def __len__(self) -> int:
        return len(range(self.rank, self.n, self.world_size))

    def __iter__(self) -> Iterator[int]:
        return iter(range(self.rank, self.n, self.world_size))


class ResumableDataLoader(DataLoader):
    """A ``DataLoader`` over an :class:`EpochSampler` that Lightning checkpoints.

    Lightning saves ``state_dict()`` of stateful training loaders in the checkpoint and calls
    ``load_state_dict()`` before iterating again on resume. The state is the sampler's epoch
    and :attr:`consumed_batches`, the number of batches of that epoch the training loop has
    taken (set from the loop's batch index by :class:`~eliot_lo.train.module.EliotLightningModule`,
    because the loader's own iterator runs ahead: workers prefetch). On resume the sampler
    skips ``consumed_batches * batch_size`` samples of that epoch.
    """

    def __init__(
        self, dataset: TorchDataset, sampler: EpochSampler, batch_size: int, *, drop_last: bool = True, **kwargs: Any
    ):
        super().__init__(dataset, batch_size=batch_size, sampler=sampler, drop_last=drop_last, **kwargs)
        self.consumed_batches = 0

    def state_dict(self) -> dict[str, int]:
        return {"epoch": int(self.sampler.epoch), "consumed_batches": int(self.consumed_batches),
                "seed": int(self.sampler.seed), "num_samples": int(self.sampler.n),
                "batch_size": int(self.batch_size)}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Resume mid-epoch, unless the training set or the batch size changed since the
        checkpoint: ``consumed_batches`` then no longer names a position in this epoch's
        order, so (with a warning) the data order restarts with the epoch."""
        if state.get("num_samples", self.sampler.n) != self.sampler.n:
            log.warning("the training set changed since the checkpoint (%s -> %s pairs): data order "
                        "restarts with the epoch", state.get("num_samples"), self.sampler.n)
            return
        if state.get("batch_size", self.batch_size) != self.batch_size:
            log.warning("trainer.batch_size changed since the checkpoint (%s -> %s): data order "
                        "restarts with the epoch", state.get("batch_size"), self.batch_size)
            return
        consumed = int(state["consumed_batches"])
        self.sampler.resume(int(state["epoch"]), consumed * self.batch_size)
        self.consumed_batches = consumed
