"""``eliot benchmark ROOT --sequences 07,08,09,10 --methods gicp,icp_pt2pt,...``.

Every method on the same sequences in one run, on this machine, with the KITTI devkit
metric: prints and saves the paper's Table II layout (per-sequence t_rel / r_rel, the pooled
average) with ms/frame and Hz of each method (see :mod:`eliot_lo.odometry.benchmark`);
``--plots`` draws every method over each sequence (the overlay of ``eliot evaluate``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from eliot_lo.cli._options import DESKEW_HELP, RERUN_HELP, THREADS_HELP, VISUALIZE_HELP


def benchmark(
    data: Annotated[Path, typer.Argument(help="KITTI odometry root with ground truth.")],
    sequences: Annotated[str, typer.Option("--sequences", "-s", help="Comma-separated ids.")] = "07,08,09,10",
    methods: Annotated[
        str, typer.Option("--methods", "-m", help="Comma-separated: eliot, icp_pt2pt, icp_pt2pl, gicp, kiss_icp, eliot_gicp, eliot_kiss.")
    ] = "icp_pt2pt,icp_pt2pl,gicp,kiss_icp",
    weights: Annotated[Path | None, typer.Option("--weights", "-w", help="ELiOT weights for eliot / eliot_gicp / eliot_kiss.")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the table and all numbers as JSON here.")] = None,
    markdown: Annotated[Path | None, typer.Option("--markdown", help="Write the table as Markdown here.")] = None,
    plots: Annotated[
        Path | None, typer.Option("--plots", help="Write the overlay PNG plots of all methods into this folder.")
    ] = None,
    max_frames: Annotated[int | None, typer.Option("--max-frames", help="Only the first N frames of each sequence.")] = None,
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML/JSON: {method: {setting: value}}.")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Also write each run's results folder here.")] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace existing results folders OUT/METHOD/SEQ.")
    ] = False,
    device: Annotated[str | None, typer.Option("--device", help="Device of the learned methods.")] = None,
    threads: Annotated[int | None, typer.Option("--threads", min=0, help=THREADS_HELP)] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show progress bars.")] = True,
    rerun: Annotated[Path | None, typer.Option("--rerun", help=RERUN_HELP)] = None,
    visualize: Annotated[bool, typer.Option("--visualize", help=VISUALIZE_HELP)] = False,
    deskew: Annotated[bool | None, typer.Option("--deskew/--no-deskew", help=DESKEW_HELP)] = None,
) -> int:
    """Compare odometry methods on KITTI-layout sequences (the paper's Table II, with speed)."""
    from rich.console import Console

    from eliot_lo.io.paths import check_output_dir, check_output_file
    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.recording import check_recording
    from eliot_lo.odometry.registry import RunFlags
    from eliot_lo.threads import restoring_torch_threads

    check_output_file(json_path, "--json", inputs=[data, config, weights])
    check_output_file(markdown, "--markdown", inputs=[data, config, weights])
    check_output_dir(out, "--out", overwrite=overwrite, inputs=[data, config, weights])
    check_recording(rerun, visualize, inputs=[data, config, weights, json_path, markdown])
    check_output_dir(plots, "--plots", inputs=[data, config, weights])
    if plots is not None:  # every figure's path, before any work
        from eliot_lo.io.kitti import sequence_name
        from eliot_lo.odometry.benchmark import parse_list
        from eliot_lo.plots import comparison_files

        for name in comparison_files(dict.fromkeys(sequence_name(s) for s in parse_list(sequences))):
            check_output_file(plots / name, "--plots")
    console = Console(stderr=True)
    with restoring_torch_threads():
        report = run_benchmark(
            data, sequences, methods, method_options=config,
            flags=RunFlags(weights=weights, device=device, threads=threads, rerun=rerun, visualize=visualize,
                           deskew=deskew),
            max_frames=max_frames, out_dir=out, overwrite=overwrite, progress=progress, console=console,
        )
    out = Console()
    if not out.is_terminal:  # a file or a pipe: do not squeeze the table into 80 columns
        out = Console(width=200)
    out.print(report.table())
    if json_path is not None:
        report.save_json(json_path)
    if markdown is not None:
        from eliot_lo.io.atomic import atomic_write_text

        atomic_write_text(markdown, report.to_markdown())
    if plots is not None:
        from eliot_lo.io.atomic import Staging

        with Staging() as staged:  # the figures appear together, or none of them
            report.plot(staged.folder(plots))
            staged.commit()
    return 0
