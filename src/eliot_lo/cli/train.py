"""``eliot train``: train ELiOT on a KITTI-layout data root (real or simulated)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from eliot_lo.io.config import preset_names

#: the training presets, named in ``--config``'s help
_PRESETS = ", ".join(preset_names(Path(__file__).parents[1] / "train" / "presets"))


def _no_library_notes(record) -> bool:
    """Drop Lightning's tips and its listing of absent accelerators (``GPU available: False``)."""
    text = record.getMessage()
    return not (text.startswith("💡") or " available: " in text)


def train(
    data: Annotated[Path, typer.Option("--data", help="KITTI-layout root (sequences/, poses/).")],
    config: Annotated[str, typer.Option("--config", "-c", help=f"Preset ({_PRESETS}) or YAML file.")] = "kitti",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder (default: runs/NAME).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from OUT/checkpoints/last.ckpt.")] = False,
    overrides: Annotated[
        list[str] | None,
        typer.Argument(help="Config overrides section.field=value (YAML values), e.g. trainer.max_steps=1000."),
    ] = None,
) -> None:
    """Train ELiOT; checkpoints, logs and the exported weights go to OUT.

    Multi-GPU: trainer.devices=4 (Lightning launches the processes); under torchrun or
    SLURM each process runs this same command. After a kill, rerun with --resume.
    """
    import logging
    import warnings

    from eliot_lo.io.paths import check_output_dir

    if out is not None:  # before Lightning and the model are imported or built
        check_output_dir(out, "--out")

    from rich.console import Console

    from eliot_lo.train.config import load_experiment_config
    from eliot_lo.train.trainer import train as run_training

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for name in ("lightning.pytorch", "lightning.fabric"):  # their tips and device listings
        for handler in [*logging.getLogger(name).handlers, *logging.getLogger().handlers]:
            handler.addFilter(_no_library_notes)
    for category in (DeprecationWarning, FutureWarning):  # the libraries' notes to their own users
        warnings.filterwarnings("ignore", category=category)
    warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")  # --resume
    cfg = load_experiment_config(config, overrides or [])
    out_dir = out if out is not None else Path("runs") / cfg.name
    check_output_dir(out_dir, "--out")
    result = run_training(cfg, data, out_dir, resume=resume)
    console = Console(stderr=True)
    if result.weights is not None:  # global rank zero
        t_rel = result.metrics.get("val/t_rel")
        extra = f", val t_rel {t_rel:.3f} %" if t_rel is not None else ""
        console.print(f"trained {result.global_step} steps{extra}; weights: {result.weights}")
