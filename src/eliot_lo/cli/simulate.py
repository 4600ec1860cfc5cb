"""``eliot simulate``: write a simulated KITTI odometry sequence (scans, calib, times, poses).

The trajectory is KITTI ground truth (``00``..``10``), a KITTI poses file, or ``random``
(a seeded random drive). Output: ``OUT/sequences/XX/{velodyne,calib.txt,times.txt}`` (and
``labels/`` with ``--labels``: SemanticKITTI per-point labels) and ``OUT/poses/XX.txt``,
written into a temporary folder and renamed at the end.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from eliot_lo.cli._options import FRAMES_HELP


def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="KITTI root to write (sequences/, poses/).")],
    trajectory: Annotated[
        str, typer.Option("--trajectory", "-t", help="KITTI id 00-10, a poses file, or 'random'.")
    ] = "07",
    sequence: Annotated[
        str | None,
        typer.Option("--sequence", "-s", help="Output sequence id (default: the KITTI id, else 00)."),
    ] = None,
    frames: Annotated[
        str | None, typer.Option("--frames", "-f", help=FRAMES_HELP)
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="World and noise seed.")] = 0,
    sensor: Annotated[
        str, typer.Option("--sensor", help="hdl64 (beam table), hdl64_uniform, vlp16, hdl32 or os128.")
    ] = "hdl64",
    azimuth_bins: Annotated[
        int | None,
        typer.Option("--azimuth-bins", help="Columns per revolution (preset default: 2048 for hdl64)."),
    ] = None,
    moving_vehicles: Annotated[
        bool, typer.Option("--moving-vehicles/--no-moving-vehicles", help="Oncoming traffic.")
    ] = False,
    motion_distortion: Annotated[
        bool, typer.Option("--motion-distortion", help="Fire each column from its own pose within the sweep.")
    ] = False,
    labels: Annotated[
        bool, typer.Option("--labels", help="Also write SemanticKITTI labels/NNNNNN.label (class, car instance).")
    ] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing output sequence.")
    ] = False,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show the progress bar.")] = True,
    threads: Annotated[
        int | None,
        typer.Option("--threads", min=0, help="Ray-casting threads; 0: all cores (default: every core, at most 8; same files for any)."),
    ] = None,
) -> int:
    """Simulate a KITTI-like LiDAR sequence along a trajectory."""
    import time

    from eliot_lo.cli._options import check_frames
    from eliot_lo.io.paths import check_output_dir
    from eliot_lo.sim import load_trajectory, simulate_sequence
    from eliot_lo.sim.trajectory import simulated_sequence_id

    check_output_dir(out, "--out")
    T, times = load_trajectory(trajectory, frames=check_frames(frames), seed=seed)
    if sequence is None:
        sequence = simulated_sequence_id(trajectory)
    start = time.perf_counter()
    path = simulate_sequence(
        out, sequence, T, times, sensor=sensor, azimuth_bins=azimuth_bins, seed=seed,
        overwrite=overwrite, progress=progress, motion_distortion=motion_distortion or None,
        moving_vehicles=moving_vehicles, labels=labels, threads=threads,
    )
    elapsed = time.perf_counter() - start
    size = sum(p.stat().st_size for p in (path / "velodyne").glob("*.bin"))
    typer.echo(
        f"wrote {len(T)} scans ({size / len(T) / 2**20:.2f} MB/scan, {len(T) / elapsed:.1f} frames/s) "
        f"to {path} and {Path(out) / 'poses' / (path.name + '.txt')}"
    )
    return 0
