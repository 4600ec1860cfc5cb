"""Speed of the LiDAR simulator: frames/s, CPU time per frame and MB per frame.

Simulates ``--frames`` frames of a trajectory (KITTI 07 by default, or ``random``) with the
``--sensor`` preset at ``--azimuth-bins`` columns, writing the KITTI layout into a temporary
folder exactly as ``eliot simulate`` does (with ``--labels``, SemanticKITTI label files
too). Reports wall-clock frames/s (the whole ``simulate_sequence`` call, world construction
included, and the per-frame loop alone), user CPU seconds per frame and frames per CPU
second (meaningful when the machine is shared: what one free core would do), points and
MB per frame, the peak resident memory. ``--threads``: ray-casting threads (default every
core, at most 8; the scans are the same bytes for any number). Output: a table, and JSON
with ``--json``.

    python benchmarks/bench_simulator.py                      # 64 x 1024, 200 frames of 07
    python benchmarks/bench_simulator.py --azimuth-bins 2048 --frames 100
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path


def _cpu() -> tuple[float, float]:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime, r.ru_stime


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectory", default="07")
    ap.add_argument("--start", type=int, default=0, help="first frame of the trajectory")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--sensor", default="hdl64")
    ap.add_argument("--azimuth-bins", type=int, default=1024)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--moving-vehicles", action="store_true")
    ap.add_argument("--motion-distortion", action="store_true")
    ap.add_argument("--labels", action="store_true", help="also write labels/NNNNNN.label")
    ap.add_argument("--threads", type=int, default=None,
                    help="ray-casting threads (default: every core, at most 8)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    from eliot_lo.io.kitti import write_velodyne_bin
    from eliot_lo.sim import SequenceSimulator, load_trajectory, simulate_sequence

    frames = range(args.start, args.start + args.frames)
    T, times = load_trajectory(args.trajectory, frames=frames, seed=args.seed)
    common = dict(sensor=args.sensor, azimuth_bins=args.azimuth_bins, seed=args.seed,
                  moving_vehicles=args.moving_vehicles, motion_distortion=args.motion_distortion or None,
                  threads=args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        # 1) the public call, end to end
        u0, s0 = _cpu()
        t0 = time.perf_counter()
        seq = simulate_sequence(tmp, "00", T, times, labels=args.labels, **common)
        wall = time.perf_counter() - t0
        u1, s1 = _cpu()
        files = sorted((seq / "velodyne").glob("*.bin"))
        total_bytes = sum(p.stat().st_size for p in files)

        # 2) phases: world construction, ray casting + sensor model, writing
        t0 = time.perf_counter()
        sim = SequenceSimulator(T, times, **common)
        t_world = time.perf_counter() - t0
        t_scan = t_write = 0.0
        out = Path(tmp) / "phase"
        out.mkdir()
        for k in range(len(sim)):
            a = time.perf_counter()
            pts = sim.scan(k).points
            b = time.perf_counter()
            write_velodyne_bin(out / f"{k:06d}.bin", pts)
            t_write += time.perf_counter() - b
            t_scan += b - a

    n = len(T)
    res = {
        "trajectory": args.trajectory,
        "frames": n,
        "sensor": args.sensor,
        "rays_per_frame": sim.sensor.num_rays,
        "threads": sim.world.threads,
        "frames_per_s": n / wall,
        "frames_per_s_loop": n / (t_scan + t_write),
        "user_cpu_s_per_frame": (u1 - u0) / n,
        "frames_per_cpu_s": n / max(u1 - u0 + s1 - s0, 1e-9),
        "sys_cpu_s_per_frame": (s1 - s0) / n,
        "world_build_s": t_world,
        "scan_ms_per_frame": 1e3 * t_scan / n,
        "write_ms_per_frame": 1e3 * t_write / n,
        "points_per_frame": total_bytes / 16 / n,
        "mb_per_frame": total_bytes / n / 2**20,
        "num_objects": sim.world.num_objects,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    width = max(len(k) for k in res)
    for k, v in res.items():
        print(f"{k:<{width}}  {v:.4g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
