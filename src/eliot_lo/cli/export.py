"""``eliot export``: a training checkpoint -> ``.safetensors`` weights (+ ``.json`` config)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def export(
    checkpoint: Annotated[Path, typer.Argument(help="Training checkpoint (.ckpt) written by eliot train.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Weights file to write (.safetensors).")] = Path(
        "model.safetensors"
    ),
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing weights (and their .json).")] = False,
    keypoints: Annotated[int | None, typer.Option(
        "--keypoints", min=1, help="Keypoints per scan the exported file runs with (its set_abstraction.n_key; "
        "no parameter depends on it). Default: the training run's.")] = None,
) -> None:
    """Export the network of a checkpoint; load it with eliot_lo.model.serialization.load_weights."""
    from eliot_lo.io.paths import check_output_file
    from eliot_lo.train.trainer import export_checkpoint

    for path in (out, out.with_suffix(".json")):  # before the checkpoint is read
        check_output_file(path, "--out", inputs=[checkpoint], overwrite=overwrite)
    path = export_checkpoint(checkpoint, out, keypoints=keypoints)
    typer.echo(f"wrote {path} and {path.with_suffix('.json')}")
