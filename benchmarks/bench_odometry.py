"""Table II on simulated 64-beam stretches of KITTI 07-10: accuracy and speed of every method.

Simulates (once; kept in ``--data``) the first ``--frames`` frames of each sequence's real
KITTI trajectory with the HDL-64 model of ``eliot_lo.sim``, then runs every method on them
with :func:`eliot_lo.odometry.benchmark.run_benchmark` (the same code as ``eliot
benchmark``) and prints / saves the table with ms/frame and Hz measured in this run.

Examples::

    # everything (classic methods, plus ELiOT and the hybrid when weights are given)
    python3 benchmarks/bench_odometry.py --data /tmp/sim_kitti --weights eliot.safetensors \\
        --json bench_odometry.json
    # reduced: 07 only, 300 frames, classic methods
    python3 benchmarks/bench_odometry.py --data /tmp/sim_kitti --sequences 07 --frames 300

Timings depend on the CPU and on what else runs on it; the script prints the CPU count,
torch's thread count and the CUDA device (if any) next to the table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

CLASSIC = "icp_pt2pt,icp_pt2pl,gicp,kiss_icp"


def simulator_digest() -> str:
    """SHA-256 of the simulator's source: data simulated by another version is re-simulated."""
    import hashlib

    import eliot_lo.sim

    h = hashlib.sha256()
    for f in sorted(Path(eliot_lo.sim.__file__).parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def ensure_simulated(root: Path, sequences: list[str], frames: int, start: int, azimuth_bins: int | None, seed: int) -> None:
    """Simulate ``ROOT/sequences/XX`` unless it already holds these frames from this simulator."""
    from eliot_lo.sim import load_trajectory, simulate_sequence

    for seq in sequences:
        velo = root / "sequences" / seq / "velodyne"
        stamp = root / "sequences" / seq / ".bench_odometry.json"
        want = {"frames": frames, "start": start, "azimuth_bins": azimuth_bins, "seed": seed,
                "simulator": simulator_digest()}
        if velo.is_dir() and stamp.is_file() and json.loads(stamp.read_text()) == want:
            print(f"[sim] {seq}: present ({frames} frames)", file=sys.stderr)
            continue
        T, t = load_trajectory(seq, frames=f"{start}:{start + frames}")
        t0 = time.perf_counter()
        simulate_sequence(root, seq, T, t, sensor="hdl64", azimuth_bins=azimuth_bins, seed=seed,
                          overwrite=True, progress=True)
        stamp.write_text(json.dumps(want))
        print(f"[sim] {seq}: {len(T)} frames in {time.perf_counter() - t0:.1f} s", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="simulated KITTI root (created / filled if missing)")
    ap.add_argument("--sequences", default="07,08,09,10")
    ap.add_argument("--frames", type=int, default=300, help="frames per sequence")
    ap.add_argument("--start", type=int, default=0, help="first KITTI frame of each stretch")
    ap.add_argument("--azimuth-bins", type=int, default=None, help="columns per revolution (default: the HDL-64 preset's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", default=None, help=f"default: {CLASSIC} (+ eliot,eliot_gicp with --weights)")
    ap.add_argument("--weights", type=Path, default=None, help="ELiOT weights for eliot / eliot_gicp")
    ap.add_argument("--device", default=None, help="device of the learned methods (auto, cpu, cuda)")
    ap.add_argument("--batch-size", type=int, default=1, help="eliot's offline batched mode (GPU)")
    ap.add_argument("--json", type=Path, default=None, help="write all numbers here")
    ap.add_argument("--markdown", type=Path, default=None, help="write the table as Markdown here")
    ap.add_argument("--out", type=Path, default=None, help="also keep every run's results folder here")
    args = ap.parse_args(argv)

    from rich.console import Console

    from eliot_lo.errors import EliotError
    from eliot_lo.odometry.benchmark import parse_list, run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    sequences = [f"{int(s):02d}" for s in parse_list(args.sequences)]
    methods = args.methods or (CLASSIC + (",eliot,eliot_gicp" if args.weights else ""))
    flags = RunFlags(weights=args.weights, device=args.device, batch_size=args.batch_size if args.batch_size > 1 else None)
    try:
        ensure_simulated(args.data, sequences, args.frames, args.start, args.azimuth_bins, args.seed)
        t0 = time.perf_counter()
        report = run_benchmark(args.data, sequences, methods, flags=flags, out_dir=args.out, progress=True)
    except EliotError as exc:
        print(f"bench_odometry: error: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    console = Console(width=200)
    console.print(report.table(
        title=f"Simulated HDL-64 stretches of KITTI {', '.join(sequences)} ({args.frames} frames each)"
    ))
    try:
        import torch

        threads, cuda = torch.get_num_threads(), (torch.cuda.get_device_name(0) if torch.cuda.is_available() else None)
    except ImportError:  # pragma: no cover
        threads, cuda = None, None
    console.print(
        f"cpus: {os.cpu_count()}, torch threads: {threads}, cuda: {cuda or 'none'}, "
        f"weights: {args.weights or 'none'}, wall {wall:.0f} s", highlight=False,
    )
    data = report.to_dict()
    data["bench"] = {"frames": args.frames, "start": args.start, "azimuth_bins": args.azimuth_bins,
                     "seed": args.seed, "weights": str(args.weights) if args.weights else None,
                     "cpus": os.cpu_count(), "torch_threads": threads, "cuda": cuda, "wall_s": wall}
    if args.json:
        from eliot_lo.io.kitti import atomic_write_text
        from eliot_lo.odometry.results import jsonable as _jsonable

        atomic_write_text(args.json, json.dumps(_jsonable(data), indent=2) + "\n")
    if args.markdown:
        args.markdown.write_text(report.to_markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
