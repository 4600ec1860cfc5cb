"""``eliot odometry DATA --method M --out DIR``: run one method, write a results folder.

DATA is a KITTI odometry root (with ``--sequence``), a KITTI sequence folder or its
``velodyne/`` folder, a folder of ``.bin`` / ``.pcd`` / ``.ply`` scans, or a ROS 1 ``.bag`` /
ROS 2 bag folder with PointCloud2 scans (``--topic``). The results folder is described in
:mod:`eliot_lo.odometry.results`. ``-c`` gives the method's settings, or replays a results
folder's ``config.yaml``; the method's settings come from
:func:`eliot_lo.odometry.registry.resolve` (a flag overrides a setting only when it is
given: ``--weights``, ``--device``, ``--batch-size``, ``--threads``, ``--deskew``). ``--threads``,
``--frames``, ``--rerun`` and ``--visualize`` are described in :mod:`eliot_lo.cli._options`.
``--save-map`` adds ``map.ply`` to the results folder (:mod:`eliot_lo.mapping`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from eliot_lo.cli._options import DESKEW_HELP, FRAMES_HELP, RERUN_HELP, THREADS_HELP, VISUALIZE_HELP


def odometry(
    data: Annotated[Path, typer.Argument(help="KITTI root, sequence folder, scan folder, .bag or ROS 2 bag folder.")],
    method: Annotated[
        str | None,
        typer.Option("--method", "-m", help="eliot, icp_pt2pt, icp_pt2pl, gicp, kiss_icp, eliot_gicp or eliot_kiss (default: gicp, or the -c run's)."),
    ] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Results folder (created; replaced with --overwrite).")] = Path("results"),
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a non-empty results folder.")] = False,
    weights: Annotated[Path | None, typer.Option("--weights", "-w", help="ELiOT weights (.safetensors) for eliot / eliot_gicp / eliot_kiss (default: the shipped ones).")] = None,
    sequence: Annotated[str | None, typer.Option("--sequence", "-s", help="Sequence id of a KITTI root, e.g. 07.")] = None,
    topic: Annotated[str | None, typer.Option("--topic", "-t", help="PointCloud2 topic of a bag (default: the only one).")] = None,
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="YAML/JSON file with the method's settings, or a results folder's config.yaml.")
    ] = None,
    frames: Annotated[str | None, typer.Option("--frames", "-f", help=FRAMES_HELP)] = None,
    max_frames: Annotated[int | None, typer.Option("--max-frames", min=1, help="Only the first N frames (of --frames).")] = None,
    max_skipped: Annotated[
        float, typer.Option("--max-skipped", min=0.0, max=1.0, help="Give up when more than this share of frames is unusable.")
    ] = 0.5,
    threads: Annotated[int | None, typer.Option("--threads", min=0, help=THREADS_HELP)] = None,
    device: Annotated[str | None, typer.Option("--device", help="eliot: auto, cpu, cuda, cuda:1 ...")] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", help="eliot: scans per batch (offline batched mode; default 1).")
    ] = None,
    deskew: Annotated[bool | None, typer.Option("--deskew/--no-deskew", help=DESKEW_HELP)] = None,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Write PNG figures when ground truth exists.")] = True,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show the progress bar.")] = True,
    save_map: Annotated[
        bool, typer.Option("--save-map", help="Write map.ply: the scans placed by the estimated poses, voxel-downsampled.")
    ] = False,
    map_voxel: Annotated[  # the defaults are MapSettings' (eliot_lo.mapping: numpy, not imported for --help)
        float | None, typer.Option("--map-voxel", min=0.001, help="Voxel size of the map in m, one point per cube (default 0.2).")
    ] = None,
    map_max_points: Annotated[
        int | None,
        typer.Option("--map-max-points", min=1, help="Most points of the map; beyond, the voxel size grows, warned (default 4000000)."),
    ] = None,
    rerun: Annotated[Path | None, typer.Option("--rerun", help=RERUN_HELP)] = None,
    visualize: Annotated[bool, typer.Option("--visualize", help=VISUALIZE_HELP)] = False,
) -> int:
    """Run LiDAR odometry with one method and write poses, config, timings, metrics and plots."""
    from contextlib import nullcontext

    from rich.console import Console

    from eliot_lo.cli._options import frame_range
    from eliot_lo.mapping import MapSettings
    from eliot_lo.odometry.recording import check_recording
    from eliot_lo.io.paths import check_not_input, check_output_dir, dataset_inputs
    from eliot_lo.io.factory import open_dataset
    from eliot_lo.odometry.pipeline import OdometryPipeline
    from eliot_lo.odometry.registry import RunFlags, make_estimator, resolve
    from eliot_lo.threads import ODOMETRY_THREADS, restoring_torch_threads
    from eliot_lo.threads import resolve as resolve_threads

    check_output_dir(out, "--out", overwrite=overwrite)
    if not save_map and (map_voxel is not None or map_max_points is not None):
        from eliot_lo.errors import EliotError

        raise EliotError("--map-voxel and --map-max-points are settings of --save-map, which is not given")
    check_recording(rerun, visualize, inputs=[data, config, weights])
    flags = RunFlags(
        weights=weights, device=device, batch_size=batch_size, threads=threads, deskew=deskew,
        map=MapSettings(**{k: v for k, v in (("voxel_size", map_voxel), ("max_points", map_max_points)) if v is not None})
        if save_map else None,
        rerun=rerun, visualize=visualize,
    )
    key, settings = resolve(method, config, flags)
    dataset = open_dataset(data, sequence=sequence, topic=topic)
    try:
        inputs = [config, weights, *dataset_inputs(data, dataset)]
        check_not_input(out, "--out", inputs, folder=True)
        check_recording(rerun, visualize, inputs=inputs)
        selection = frame_range(frames, len(dataset))
        with restoring_torch_threads(), flags.recording() or nullcontext() as recording:
            estimator = make_estimator(key, settings)
            pipe = OdometryPipeline(
                dataset, estimator, out, frames=selection, max_frames=max_frames, max_skipped=max_skipped,
                overwrite=overwrite, progress=progress, plots=plots, console=Console(stderr=True),
                map=flags.map, recording=recording,
                run_config={"command": {
                    "data": str(data), "method": key, "sequence": sequence, "topic": topic,
                    "frames": frames, "max_frames": max_frames, "threads": resolve_threads(threads, ODOMETRY_THREADS),
                }},
            )
            res = pipe.run()
    finally:
        dataset.close()
    out_console = Console(soft_wrap=True)  # one summary line, also in a pipe or a log file
    line = f"{estimator.name}: {len(res.poses)} frames, {res.ms_per_frame:.1f} ms/frame ({res.hz:.1f} Hz)"
    if res.skipped.any():
        line += f", {int(res.skipped.sum())} skipped"
    if res.failed is not None and res.failed.any():
        line += f", {int(res.failed.sum())} failed"
    summary = res.metrics.get("summary")
    if summary:
        def f(x, unit):
            return "-" if x is None else f"{x:.3f}{unit}"

        line += (
            f"; t_rel {f(summary['t_rel'], ' %')}, r_rel {f(summary['r_rel'], ' deg/100m')}, "
            f"ATE after SE(3) alignment {f(summary['ate_rmse'], ' m')} ({summary['segments']} segments)"
        )
    out_console.print(line, highlight=False)
    if res.map_summary is not None:
        m = res.map_summary
        out_console.print(f"map: {m['points']} points at voxel size {m['voxel_size']:.3g} m", highlight=False)
    out_console.print(f"results: {out}" + (f", recording: {rerun}" if rerun is not None else ""), highlight=False)
    return 0

