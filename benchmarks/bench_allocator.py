"""The network's CPU time per pair with and without ``keep_freed_memory`` (glibc's thresholds).

Each case runs in a fresh interpreter, as ``eliot_kiss``'s worker process does, so that
nothing a previous case allocated moves glibc's adaptive thresholds
(:mod:`eliot_lo.allocator`): it prepares ``--frames`` scans of a KITTI-layout sequence,
then times ``EliotPredictor.motions`` one scan at a time (encode + the pair stage against the
cached reference) for two passes over them, and reports the second pass's milliseconds per
pair, and for both passes the minor page faults and the kernel and user CPU seconds
of the process that ran the network (``/proc``). Cases: ``keep_freed_memory`` on (the
default) and off, and with ``--worker`` the same two through
:class:`~eliot_lo.odometry.worker.NetworkWorker`. Example::

    python3 benchmarks/bench_allocator.py --data /work/data/heldout_kiss --sequence 52 \\
        --frames 100 --threads 1 --worker --json out.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

def _proc_usage(pid: int) -> tuple[int, float, float]:
    """Minor page faults, kernel and user CPU seconds of process ``pid`` (Linux ``/proc``)."""
    import os

    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(stat[7]), int(stat[12]) / tck, int(stat[11]) / tck


def child(data: Path, seq: str, frames: int, threads: int, keep: bool, worker: bool, weights: Path | None) -> dict:
    """One case, in this (fresh) interpreter: the figures of the module docstring."""
    import os
    import time

    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry.base import as_scan
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

    ds = KittiSequence(data, seq)
    scans = [as_scan(ds[k]) for k in range(min(frames, len(ds)))]
    cfg = EliotConfig(weights=weights or shipped_weights(), num_threads=threads, keep_freed_memory=keep,
                      precision="fp32")  # fmt: skip
    if worker:  # the scans prepared by a predictor that never runs the network
        from eliot_lo.odometry.worker import NetworkWorker

        preparer = EliotPredictor(cfg.model_copy(update={"keep_freed_memory": False}))
        prepared = [preparer.prepare(s) for s in scans]
        net = NetworkWorker(cfg, threads=threads)
        pid = net._process.pid

        def run(p):
            return net.submit([p]).result()
    else:
        net = EliotPredictor(cfg)
        prepared = [net.prepare(s) for s in scans]
        pid = os.getpid()

        def run(p):
            return net.motions([p])

    u0 = _proc_usage(pid)
    times = []
    for _ in range(2):
        net.reset()
        for p in prepared:
            t = time.perf_counter()
            run(p)
            times.append(time.perf_counter() - t)
    u1 = _proc_usage(pid)
    second = sorted(times[len(prepared):])
    n = len(times)
    return {"ms_per_pair_median": 1e3 * second[len(second) // 2], "ms_per_pair_mean": 1e3 * sum(second) / len(second),
            "minor_faults_per_pair": (u1[0] - u0[0]) / n, "kernel_ms_per_pair": 1e3 * (u1[1] - u0[1]) / n,
            "user_ms_per_pair": 1e3 * (u1[2] - u0[2]) / n}  # fmt: skip


def case(data: Path, seq: str, frames: int, threads: int, keep: bool, worker: bool, weights: Path | None) -> dict:
    """:func:`child` in a fresh interpreter."""
    args = ["--child", "--data", str(data), "--sequence", seq, "--frames", str(frames), "--threads", str(threads),
            "--keep", "1" if keep else "0", *(["--worker"] if worker else []),
            *(["--weights", str(weights)] if weights else [])]  # fmt: skip
    out = subprocess.run([sys.executable, __file__, *args], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root")
    ap.add_argument("--sequence", default="52")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    ap.add_argument("--worker", action="store_true", help="also through NetworkWorker (eliot_kiss's process)")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each case, interleaved")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)  # one case (case())
    ap.add_argument("--keep", default="1", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.data, args.sequence, args.frames, args.threads, args.keep == "1", args.worker,
                               args.weights)))  # fmt: skip
        return
    cases = [(w, k) for w in ([False, True] if args.worker else [False]) for k in (True, False)]
    results: dict[str, list[dict]] = {}
    for _ in range(args.repeat):
        for worker, keep in cases:
            name = f"{'worker process' if worker else 'in process'}, keep_freed_memory {'on' if keep else 'off'}"
            r = case(args.data, args.sequence, args.frames, args.threads, keep, worker, args.weights)
            results.setdefault(name, []).append(r)
            print(f"{name}: {r['ms_per_pair_median']:.1f} ms a pair (median; mean {r['ms_per_pair_mean']:.1f}), "
                  f"{r['minor_faults_per_pair']:.0f} page faults, kernel {r['kernel_ms_per_pair']:.1f} ms, "
                  f"user {r['user_ms_per_pair']:.1f} ms a pair", flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
