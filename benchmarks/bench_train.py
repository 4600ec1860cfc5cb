"""Training throughput of the full pipeline: pairs/s through ``eliot_lo.train``.

What is timed is what ``eliot train`` runs: the pair dataset (disk cache warm, point
budget, augmentation), the DataLoader, and the Lightning loop (forward, dual-quaternion
loss, backward, gradient clipping, AdamW, scheduler), on a few simulated KITTI-layout
scans (``eliot_lo.sim``, HDL-64). Warm-up steps are excluded; a callback timestamps the
start of every optimizer step. Also reported: the data path alone (pairs/s of
``PairDataset`` with a warm cache, one process).

On CUDA the run uses ``bf16-mixed`` and, unless ``--batch`` is given, the largest batch
(powers of two) for which a forward + backward fits in GPU memory. Example::

    python3 benchmarks/bench_train.py --presets tiny kitti --threads 2 --json bench_train.json
    python3 benchmarks/bench_train.py --presets sim_cpu_flow --threads 2 --steps 10 \\
        --variant fp32=trainer.precision=32-true --variant bf16=trainer.precision=bf16-mixed
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from eliot_lo.train.config import load_experiment_config
from eliot_lo.train.data import build_datasets
from eliot_lo.train.module import EliotLightningModule
from eliot_lo.train.trainer import PairDataModule, build_trainer


class StepClock(Callback):
    """Wall time at the start of each training batch."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        self.times.append(time.perf_counter())


def simulate_data(root: Path, frames: int, azimuth_bins: int | None) -> None:
    from eliot_lo.sim import load_trajectory, simulate_sequence

    for sid, seed in (("00", 0), ("01", 1)):
        T, t = load_trajectory("random", frames=f"0:{frames}", seed=seed)
        simulate_sequence(root, sid, T, t, sensor="hdl64", azimuth_bins=azimuth_bins, seed=seed)


def largest_batch(cfg, device: str, limit: int = 256) -> int:
    """Largest power-of-two batch whose forward + backward (bf16 autocast) fits on ``device``."""
    from eliot_lo.model.losses import dual_quat_loss

    module = EliotLightningModule(cfg).to(device).train()
    n = cfg.num_points
    best, b = 0, 2
    while b <= limit:
        try:
            pts = torch.randn(b, n, 4, device=device) * torch.tensor([20.0, 20.0, 1.0, 0.1], device=device)
            with torch.autocast("cuda", dtype=torch.bfloat16):
                out = module.model(pts, pts)
            loss = dual_quat_loss(out["dq_raw"].float(), torch.tensor([[1.0] + [0.0] * 7], device=device).expand(b, 8))
            loss["loss"].backward()
            module.zero_grad(set_to_none=True)
            best = b
            b *= 2
        except torch.cuda.OutOfMemoryError:
            break
        finally:
            torch.cuda.empty_cache()
    del module
    torch.cuda.empty_cache()
    return max(best, 2)


def bench_preset(preset: str, root: Path, work: Path, args, extra: list[str] = ()) -> dict:
    cuda = torch.cuda.is_available() and args.device != "cpu"
    over = [
        "data.train_sequences=[0]", "data.val_sequences=[1]", f"data.cache_dir={work / 'cache'}",
        f"data.num_workers={args.workers}", "trainer.progress_bar=false",
        "trainer.checkpoint_every_n_steps=100000", "val.every_n_steps=100000",
        f"trainer.accelerator={'gpu' if cuda else 'cpu'}", "trainer.devices=1", *extra,
    ]
    cfg = load_experiment_config(preset, over)
    batch = args.batch or (largest_batch(cfg, "cuda") if cuda else (4 if preset == "tiny" else 2))
    steps = args.steps or (20 if preset == "tiny" or cuda else 3)
    warmup = args.warmup if args.warmup is not None else (3 if preset == "tiny" or cuda else 1)
    cfg = load_experiment_config(preset, over + [f"trainer.batch_size={batch}", f"trainer.max_steps={warmup + steps + 1}"])

    train_ds, val_ds = build_datasets(cfg, root)
    for i in range(min(len(train_ds), 8)):  # warm the disk cache
        train_ds[(0, i)]
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < 2.0 or k < 8:
        train_ds[(1, k % len(train_ds))]
        k += 1
    data_rate = k / (time.perf_counter() - t0)

    clock = StepClock()
    trainer = build_trainer(cfg, work / f"run-{preset}", callbacks=[clock], loggers=False)
    module = EliotLightningModule(cfg)
    trainer.fit(module, datamodule=PairDataModule(cfg, train_ds, val_ds))
    t = np.asarray(clock.times)
    timed = t[warmup : warmup + steps + 1]
    elapsed = float(timed[-1] - timed[0])
    return {
        "preset": preset,
        "device": torch.cuda.get_device_name() if cuda else f"cpu ({torch.get_num_threads()} threads)",
        "precision": trainer.precision,
        "num_points": cfg.num_points,
        "batch": batch,
        "steps_timed": steps,
        "train_pairs_per_s": batch * steps / elapsed,
        "s_per_step": elapsed / steps,
        "data_pairs_per_s": data_rate,
        "params": sum(p.numel() for p in module.model.parameters()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "kitti"])
    ap.add_argument("--device", choices=["auto", "cpu"], default="auto")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    ap.add_argument("--batch", type=int, default=None, help="default: 4 (tiny) / 2 (kitti) on CPU, largest on GPU")
    ap.add_argument("--steps", type=int, default=None, help="timed optimizer steps")
    ap.add_argument("--warmup", type=int, default=None)
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    ap.add_argument("--frames", type=int, default=12, help="simulated frames per sequence")
    ap.add_argument("--azimuth-bins", type=int, default=None, help="simulator azimuth bins (default: sensor's)")
    ap.add_argument("--data", type=Path, default=None, help="existing KITTI-layout root with sequences 00, 01")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--variant", action="append", default=None, metavar="NAME=OVERRIDES",
                    help="run every preset once per variant, with comma-separated overrides, e.g. "
                    "'bf16=trainer.precision=bf16-mixed' (repeatable; default: the preset as it is)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        work = Path(tmp)
        root = args.data
        if root is None:
            root = work / "data"
            simulate_data(root, args.frames, args.azimuth_bins)
        variants = [v.split("=", 1) for v in args.variant] if args.variant else [("preset", "")]
        rows = []
        for name, over in variants:
            for p in args.presets:
                rows.append(dict(bench_preset(p, root, work, args, [o for o in over.split(",") if o]), variant=name))

    print(f"{'variant':10} {'preset':12} {'device':28} {'precision':10} {'points':>7} {'batch':>5} {'pairs/s':>9} "
          f"{'s/step':>8} {'data pairs/s':>12}")
    for r in rows:
        print(f"{r['variant'][:10]:10} {r['preset'][:12]:12} {r['device'][:28]:28} {r['precision']:10} {r['num_points']:7d} {r['batch']:5d} "
              f"{r['train_pairs_per_s']:9.2f} {r['s_per_step']:8.3f} {r['data_pairs_per_s']:12.1f}")
    if args.json:
        args.json.write_text(json.dumps({"machine": platform.node(), "torch": torch.__version__, "results": rows},
                                        indent=2) + "\n")


if __name__ == "__main__":
    main()
