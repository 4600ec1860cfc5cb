"""Deskew on a ``--motion-distortion`` drive: every method without and with ``--deskew``,
and on the same drive simulated without distortion (the code of ``eliot benchmark``).

Simulates (once; kept in ``--data``) the first ``--frames`` frames of ``--trajectory``
(KITTI 00 by default, or ``random`` with ``--seed``) twice with the same world and seed:
``DATA/clean`` and ``DATA/distorted`` (``--motion-distortion``), then runs
:func:`eliot_lo.odometry.benchmark.run_benchmark` three times (clean; distorted; distorted
with ``RunFlags(deskew=True)``; ``--jobs`` of them at once) and writes one Markdown table of
t_rel / r_rel per method and run, with the ratios the deskew must reach.

``--oracle`` adds a fourth run: the distorted scans deskewed beforehand with the simulator's
own motion (its constant-velocity rates of the ground truth, :func:`eliot_lo.sim.sensor.constant_velocity`,
and the azimuth rule), written to ``DATA/oracle``. It is the best any deskew can do on
that drive, and its ratio to the clean run is the floor of the second ratio: the deskewed
scan holds the same surfaces sampled from other ray origins, so what is left is the
sampling's own effect on the metric::

    PYTHONPATH=src python3 benchmarks/bench_deskew.py --data /tmp/deskew_data/bench \\
        --methods gicp,kiss_icp,eliot --frames 300 --jobs 3 --markdown benchmarks/results/DAY/deskew.md
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def ensure(root: Path, frames: int, distorted: bool, trajectory: str = "00", seed: int = 0) -> None:
    from eliot_lo.sim import load_trajectory, simulate_sequence

    velo = root / "sequences" / "00" / "velodyne"
    made = root / "sequences" / "00" / "drive.json"
    spec = json.dumps({"trajectory": trajectory, "seed": seed, "frames": frames, "distorted": distorted})
    if velo.is_dir() and len(list(velo.glob("*.bin"))) >= frames and (not made.is_file() or made.read_text() == spec):
        return
    T, t = load_trajectory(trajectory, frames=range(frames), seed=seed)
    simulate_sequence(root, "00", T, t, seed=seed, overwrite=True, progress=False, motion_distortion=distorted,
                      threads=1)
    made.write_text(spec)


def ensure_oracle(distorted: Path, root: Path, frames: int) -> None:
    """``root``: the scans of ``distorted`` deskewed with the simulator's own motion."""
    import shutil

    import numpy as np

    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry.deskew import azimuth_times, deskew_at_rate
    from eliot_lo.sim.sensor import constant_velocity

    velo = root / "sequences" / "00" / "velodyne"
    if velo.is_dir() and len(list(velo.glob("*.bin"))) >= frames:
        return
    seq = KittiSequence(distorted, "00")
    T_world_lidar, times = seq.gt_poses[:frames], np.asarray(seq.timestamps[:frames], dtype=np.float64)
    velo.mkdir(parents=True, exist_ok=True)
    (root / "poses").mkdir(exist_ok=True)
    src = distorted / "sequences" / "00"
    shutil.copy(src / "calib.txt", root / "sequences" / "00" / "calib.txt")
    (root / "sequences" / "00" / "times.txt").write_text("".join(f"{t:.6e}\n" for t in times))
    lines = (distorted / "poses" / "00.txt").read_text().splitlines()[:frames]
    (root / "poses" / "00.txt").write_text("\n".join(lines) + "\n")
    period = float(np.median(np.diff(times))) if frames > 1 else 0.1
    for k in range(frames):
        x = np.fromfile(src / "velodyne" / f"{k:06d}.bin", dtype=np.float32).reshape(-1, 4)
        w, v = constant_velocity(T_world_lidar, times, k)
        out = deskew_at_rate(x, azimuth_times(x) * period, np.concatenate([w, v]), period)
        out.astype(np.float32).tofile(velo / f"{k:06d}.bin")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--methods", default="gicp,kiss_icp,eliot")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--trajectory", default="00", help="KITTI id or 'random' (eliot simulate -t)")
    ap.add_argument("--seed", type=int, default=0, help="world (and random route) seed")
    ap.add_argument("--oracle", action="store_true", help="add the run deskewed with the true motion")
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (processes; each method has one thread)")
    args = ap.parse_args()
    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    ensure(args.data / "clean", args.frames, False, args.trajectory, args.seed)
    ensure(args.data / "distorted", args.frames, True, args.trajectory, args.seed)
    runs = {"clean": ("clean", False), "distorted": ("distorted", False), "distorted + deskew": ("distorted", True)}
    if args.oracle:
        ensure_oracle(args.data / "distorted", args.data / "oracle", args.frames)
        runs["true-motion deskew"] = ("oracle", False)
    rows: dict[str, dict[str, tuple[float, float]]] = {}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:  # each run on its own, 1 thread per method
        futures = {label: pool.submit(run_benchmark, args.data / root, ["00"], args.methods,
                                      flags=RunFlags(deskew=deskew, threads=1), progress=False)
                   for label, (root, deskew) in runs.items()}
        for label, future in futures.items():
            report = future.result()
            for m in report.methods:
                rows.setdefault(m, {})[label] = (report.summary[m]["t_rel"], report.summary[m]["r_rel"])
    o_head = " true-motion deskew | true-motion / clean t_rel |" if args.oracle else ""
    lines = [f"| method | clean t_rel / r_rel | distorted | distorted + deskew |{o_head} distorted / deskewed t_rel "
             "(>= 1.5) | deskewed / clean t_rel (<= 1.2) |", "|---|---|---|---|" + ("---|---:|" if args.oracle else "")
             + "---:|---:|"]
    for m, r in rows.items():
        c, d, k = r["clean"], r["distorted"], r["distorted + deskew"]
        o = r.get("true-motion deskew")
        o_cell = f" {o[0]:.2f} / {o[1]:.2f} | {o[0] / c[0]:.2f} |" if o else ""
        lines.append(f"| {m} | {c[0]:.2f} / {c[1]:.2f} | {d[0]:.2f} / {d[1]:.2f} | {k[0]:.2f} / {k[1]:.2f} |{o_cell} "
                     f"{d[0] / k[0]:.2f} | {k[0] / c[0]:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
