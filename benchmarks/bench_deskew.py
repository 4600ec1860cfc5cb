"""Deskew on a ``--motion-distortion`` drive: every method without and with ``--deskew``,
and on the same drive simulated without distortion (the code of ``eliot benchmark``).

Simulates (once; kept in ``--data``) KITTI 00's first ``--frames`` frames twice with the
same world and seed: ``DATA/clean`` and ``DATA/distorted`` (``--motion-distortion``), then
runs :func:`eliot_lo.odometry.benchmark.run_benchmark` three times (clean; distorted;
distorted with ``RunFlags(deskew=True)``; ``--jobs`` of them at once) and writes one Markdown table of t_rel / r_rel
per method and run, with the ratios the deskew must reach::

    PYTHONPATH=src python3 benchmarks/bench_deskew.py --data /tmp/deskew_data/bench \\
        --methods gicp,kiss_icp,eliot --frames 300 --jobs 3 --markdown benchmarks/results/DAY/deskew.md
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def ensure(root: Path, frames: int, distorted: bool) -> None:
    from eliot_lo.sim import load_trajectory, simulate_sequence

    velo = root / "sequences" / "00" / "velodyne"
    if velo.is_dir() and len(list(velo.glob("*.bin"))) >= frames:
        return
    T, t = load_trajectory("00", frames=range(frames), seed=0)
    simulate_sequence(root, "00", T, t, seed=0, overwrite=True, progress=False, motion_distortion=distorted,
                      threads=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--methods", default="gicp,kiss_icp,eliot")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (processes; each method has one thread)")
    args = ap.parse_args()
    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    ensure(args.data / "clean", args.frames, False)
    ensure(args.data / "distorted", args.frames, True)
    runs = {"clean": ("clean", False), "distorted": ("distorted", False), "distorted + deskew": ("distorted", True)}
    rows: dict[str, dict[str, tuple[float, float]]] = {}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:  # each run on its own, 1 thread per method
        futures = {label: pool.submit(run_benchmark, args.data / root, ["00"], args.methods,
                                      flags=RunFlags(deskew=deskew, threads=1), progress=False)
                   for label, (root, deskew) in runs.items()}
        for label, future in futures.items():
            report = future.result()
            for m in report.methods:
                rows.setdefault(m, {})[label] = (report.summary[m]["t_rel"], report.summary[m]["r_rel"])
    lines = ["| method | clean t_rel / r_rel | distorted | distorted + deskew | distorted / deskewed t_rel "
             "(>= 1.5) | deskewed / clean t_rel (<= 1.2) |", "|---|---|---|---|---:|---:|"]
    for m, r in rows.items():
        c, d, k = r["clean"], r["distorted"], r["distorted + deskew"]
        lines.append(f"| {m} | {c[0]:.2f} / {c[1]:.2f} | {d[0]:.2f} / {d[1]:.2f} | {k[0]:.2f} / {k[1]:.2f} | "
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
