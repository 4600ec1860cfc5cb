"""``eliot attention DATA --weights W [--sequence XX] --frame K --out fig.png``.

Renders ELiOT's flow attention for the pair (scan K, scan K+1): P's keypoints coloured by
the decoder's attention, the attention flow of Q's queries, and one query's attention row
(see :mod:`eliot_lo.odometry.attention`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def attention(
    data: Annotated[Path, typer.Argument(help="KITTI root, sequence folder, scan folder or bag.")],
    weights: Annotated[Path, typer.Option("--weights", "-w", help="ELiOT weights (.safetensors).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write.")] = Path("attention.png"),
    sequence: Annotated[str | None, typer.Option("--sequence", "-s", help="Sequence id of a KITTI root.")] = None,
    frame: Annotated[int, typer.Option("--frame", "-k", help="P = scan K, Q = scan K+1.")] = 0,
    query: Annotated[int | None, typer.Option("--query", "-q", help="Query shown in the third panel (default: most peaked).")] = None,
    topic: Annotated[str | None, typer.Option("--topic", "-t", help="PointCloud2 topic of a bag.")] = None,
    device: Annotated[str, typer.Option("--device", help="auto, cpu, cuda ...")] = "auto",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the point subsampling.")] = 0,
) -> int:
    """Render ELiOT's decoder attention for a pair of scans as a PNG (top view)."""
    from eliot_lo.io.paths import check_output_file
    from eliot_lo.errors import EliotError
    from eliot_lo.io.dataset import location
    from eliot_lo.io.factory import open_dataset
    from eliot_lo.model.preprocess import prepare_scan
    from eliot_lo.model.serialization import load_weights
    from eliot_lo.odometry.attention import render_attention
    from eliot_lo.odometry.learned import EliotPredictor

    from eliot_lo.io.paths import check_not_input, dataset_inputs

    check_output_file(out, "--out", inputs=[data, weights])
    if not Path(weights).is_file():
        raise EliotError("weights not found", path=weights)
    with open_dataset(data, sequence=sequence, topic=topic) as dataset:
        check_not_input(out, "--out", dataset_inputs(data, dataset), folder=False)
        n = len(dataset)
        if not 0 <= frame < n - 1:
            raise EliotError(f"--frame must be in 0..{n - 2} (the pair K, K+1 of {n} scans), got {frame}")
        model = load_weights(weights, map_location=EliotPredictor._device(device))
        seq = dataset.sequence_id
        cfg = model.config.input
        scans = []
        for k in (frame, frame + 1):
            scan = dataset[k]
            try:  # the model's own preprocessing, here only to name the scan it rejects
                prepare_scan(scan, 1, min_range=cfg.min_range, max_range=cfg.max_range)
            except EliotError as exc:
                raise EliotError(f"scan {k}: {exc.reason}", path=location(dataset, k)) from None
            scans.append(scan)
    _, res = render_attention(
        model, scans[0], scans[1], out, query=query, seed=seed,
        title=f"ELiOT flow attention: {seq} scans {frame} -> {frame + 1} ({Path(weights).name})",
    )
    A = res["attention"]
    print(f"attention {A.shape[0]} queries x {A.shape[1]} keys, query {int(res['query'])}; wrote {out}")
    return 0

