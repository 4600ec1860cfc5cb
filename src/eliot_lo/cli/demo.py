"""``eliot demo``: the whole pipeline on built-in data, in a few minutes on a laptop CPU.

1. simulate a KITTI-like 64-beam sequence along KITTI 07's real trajectory (the ground
   truth shipped with the package; ``--trajectory`` picks another), frames ``--frames A:B``
   of it (the same meaning as in ``eliot simulate``);
2. run every selected odometry method over it, frame by frame, with the same pipeline as
   ``eliot odometry``, plus ELiOT (``eliot``, ``eliot_gicp``, ``eliot_kiss``) with ``--weights`` or the
   weights shipped with the package, unless ``--no-learned``;
3. score each with the KITTI devkit metric and print the paper's Table II layout.

The simulated sequence keeps the id of the trajectory it follows (``07``; ``00`` for a
random drive or a poses file). Everything lands in ``--out``: ``data/`` (the KITTI layout),
``results/METHOD/SEQ/`` (poses, timings, metrics, plots), ``plots/`` (every method over the
sequence: the overlay of ``eliot evaluate``) and ``table.json`` / ``table.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from eliot_lo.cli._options import RERUN_HELP, THREADS_HELP, VISUALIZE_HELP

DEFAULT_METHODS = "gicp,icp_pt2pl,icp_pt2pt,kiss_icp"


def demo(
    out: Annotated[Path, typer.Option(help="Folder for the simulated data and all results.")] = Path("eliot_demo"),
    trajectory: Annotated[
        str, typer.Option(help="KITTI ground-truth id 00-10, a poses file, or 'random'.")
    ] = "07",
    frames: Annotated[
        str, typer.Option(help="Frame range A:B of the trajectory to simulate, as in eliot simulate (~160 frames for 100 m segments).")
    ] = "0:250",
    methods: Annotated[str, typer.Option(help="Comma-separated odometry methods.")] = DEFAULT_METHODS,
    weights: Annotated[
        Path | None,
        typer.Option(help="ELiOT weights (.safetensors) for 'eliot', 'eliot_gicp' and 'eliot_kiss' (default: the shipped CPU demo weights)."),
    ] = None,
    learned: Annotated[
        bool | None,
        typer.Option(
            "--learned/--no-learned",
            help="Also run 'eliot', 'eliot_gicp' and 'eliot_kiss' (default: yes when --weights is given or weights are shipped).",
        ),
    ] = None,
    azimuth_bins: Annotated[int, typer.Option(min=64, help="Azimuth steps per revolution of the simulated 64-beam LiDAR.")] = 1024,
    seed: Annotated[int, typer.Option(help="World and sensor-noise seed.")] = 0,
    threads: Annotated[int | None, typer.Option("--threads", min=0, help=THREADS_HELP)] = None,
    rerun: Annotated[Path | None, typer.Option("--rerun", help=RERUN_HELP)] = None,
    visualize: Annotated[bool, typer.Option("--visualize", help=VISUALIZE_HELP)] = False,
) -> None:
    """Simulate a KITTI-like sequence, run odometry methods on it and print the comparison table."""
    from rich.console import Console

    from eliot_lo.cli._options import check_frames
    from eliot_lo.io.paths import check_output_dir
    from eliot_lo.errors import EliotError
    from eliot_lo.odometry.benchmark import parse_list, run_benchmark
    from eliot_lo.odometry.recording import check_recording
    from eliot_lo.odometry.registry import LEARNED_METHODS, RunFlags, method_name
    from eliot_lo.sim import load_trajectory, simulate_sequence
    from eliot_lo.sim.trajectory import simulated_sequence_id
    from eliot_lo.threads import restoring_torch_threads

    check_output_dir(out, "--out")  # the demo replaces its own data/ and results/ in it
    check_recording(rerun, visualize, inputs=[out / "data", out / "results"])
    method_list = parse_list([method_name(m) for m in parse_list(methods)])  # the table's names, once each
    if learned is False:
        if weights is not None:
            raise EliotError("--weights is for the learned methods, which --no-learned leaves out")
    else:
        from eliot_lo.odometry.learned import shipped_weights

        weights = weights if weights is not None else shipped_weights()
        if weights is None and learned:
            raise EliotError("no ELiOT weights shipped with this install: pass --weights, or --no-learned")
    learned = weights is not None
    if learned:
        if not Path(weights).is_file():
            raise EliotError("weights file not found", path=weights)
        method_list += [m for m in LEARNED_METHODS if m not in method_list]
    console = Console()
    spec = trajectory
    T_world_lidar, times = load_trajectory(spec, frames=check_frames(frames), seed=seed)
    seq = simulated_sequence_id(spec)

    data_root = out / "data"
    console.print(
        f"[bold]1/3[/] simulating frames {frames} of trajectory {spec} ({len(T_world_lidar)} frames) "
        f"-> {data_root}/sequences/{seq}"
    )
    simulate_sequence(
        data_root, seq, T_world_lidar, times, azimuth_bins=azimuth_bins, seed=seed, overwrite=True, progress=True
    )

    console.print(f"[bold]2/3[/] running {', '.join(method_list)}" + (f" (ELiOT weights: {weights})" if learned else ""))
    with restoring_torch_threads():
        report = run_benchmark(
            data_root, [seq], method_list, out_dir=out / "results",
            flags=RunFlags(weights=weights, threads=threads, rerun=rerun, visualize=visualize),
            overwrite=True, progress=True, console=console,
        )

    console.print("[bold]3/3[/] KITTI devkit metric (t_rel %, r_rel deg/100 m), speed on this machine")
    console.print(report.table(title=f"eliot demo: simulated 64-beam sequence {seq} along trajectory {spec}"))
    report.save_json(out / "table.json")
    from eliot_lo.io.atomic import atomic_write_text

    atomic_write_text(out / "table.md", report.to_markdown())
    _replace_plots(report, out / "plots")
    console.print(f"results in {out}/ (table.json, table.md, plots/, results/METHOD/{seq}/)")


def _replace_plots(report, dest: Path) -> None:
    """The overlay figures of ``report`` as the folder ``dest``, replacing an earlier one whole."""
    import shutil

    from eliot_lo.io.atomic import make_temp_dir, remove_stale, replace_dir

    remove_stale(dest)
    tmp = make_temp_dir(dest.parent, f".{dest.name}.tmp-", dest=dest)
    try:
        report.plot(tmp)
        replace_dir(tmp, dest, overwrite=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

