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
        str | None, typer.Option("--frames", "-f", help="Frame range A:B of the trajectory (B exclusive).")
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    threads: Annotated[
        int | None,
        typer.Option("--threads", min=0, help="Ray-casting threads; 0: all cores (default: every core, at most 8; same files for any)."),
    ] = None,
) -> int:
    """Simulate a KITTI-like LiDAR sequence along a trajectory."""
    import time

    from eliot_lo.cli._paths import check_output_dir
    from eliot_lo.errors import EliotError
    from eliot_lo.sim import load_trajectory, simulate_sequence

    check_output_dir(out, "--out")
    if frames is not None and ":" not in frames:
        raise EliotError(f"--frames {frames!r} must look like A:B")
    T, times = load_trajectory(trajectory, frames=frames, seed=seed)
    spec = trajectory.strip()
    if sequence is None:
        sequence = f"{int(spec):02d}" if spec.isdigit() and len(spec) <= 2 else "00"
    start = time.perf_counter()
    path = simulate_sequence(
        out, sequence, T, times, sensor=sensor, azimuth_bins=azimuth_bins, seed=seed,
        overwrite=overwrite, progress=not quiet, motion_distortion=motion_distortion or None,
        moving_vehicles=moving_vehicles, labels=labels, threads=threads,
    )
    elapsed = time.perf_counter() - start
    size = sum(p.stat().st_size for p in (path / "velodyne").glob("*.bin"))
    typer.echo(
        f"wrote {len(T)} scans ({size / len(T) / 2**20:.2f} MB/scan, {len(T) / elapsed:.1f} frames/s) "
        f"to {path} and {Path(out) / 'poses' / (path.name + '.txt')}"
    )
    return 0
