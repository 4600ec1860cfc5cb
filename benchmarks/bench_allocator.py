"""The network's CPU time per pair with and without ``keep_freed_memory`` (glibc's thresholds).

Each case runs in a fresh interpreter, as ``eliot_kiss``'s worker process does, so that
nothing a previous case allocated moves glibc's adaptive thresholds
(:mod:`eliot_lo.allocator`): it prepares ``--frames`` scans of a KITTI-layout sequence,
then times ``EliotPredictor.motions`` one scan at a time (encode + the pair stage against the
cached reference) for two passes over them, and reports the second pass's milliseconds per
pair, and for both passes the minor page faults and the kernel and user CPU seconds
(``resource.getrusage``). Cases: ``keep_freed_memory`` on (the default) and off, and with
``--worker`` the same two through :class:`~eliot_lo.odometry.worker.NetworkWorker` (the
figures of its process from ``/proc``). Example::

    python3 benchmarks/bench_allocator.py --data /work/data/heldout_kiss --sequence 52 \\
        --frames 100 --threads 1 --worker --json out.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from eliot_lo.io.kitti import KittiSequence
from eliot_lo.odometry.base import as_scan
from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

data, seq, frames, threads, keep, worker = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "1", sys.argv[6] == "1"
weights = sys.argv[7] if sys.argv[7] != "-" else shipped_weights()
ds = KittiSequence(Path(data), seq)
scans = [as_scan(ds[k]) for k in range(min(frames, len(ds)))]
cfg = EliotConfig(weights=weights, num_threads=threads, keep_freed_memory=keep, precision="fp32")
if worker:  # the scans prepared by a predictor that never runs the network
    from eliot_lo.odometry.worker import NetworkWorker
    prep = EliotPredictor(cfg.model_copy(update={"keep_freed_memory": False}))
    prepared = [prep.prepare(s) for s in scans]
    net = NetworkWorker(cfg, threads=threads)
    pid = net._process.pid
    run = lambda p: net.submit([p]).result()
    reset = net.reset
    def usage():
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        import os
        tck = os.sysconf("SC_CLK_TCK")
        return int(stat[7]), int(stat[12]) / tck, int(stat[11]) / tck  # minflt, stime, utime
else:
    net = EliotPredictor(cfg)
    prepared = [net.prepare(s) for s in scans]
    run = lambda p: net.motions([p])
    reset = net.reset
    def usage():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_minflt, r.ru_stime, r.ru_utime
u0 = usage()
times = []
for rep in range(2):
    reset()
    for p in prepared:
        t = time.perf_counter(); run(p); times.append(time.perf_counter() - t)
u1 = usage()
second = sorted(times[len(prepared):])
n = 2 * len(prepared)
print(json.dumps({"ms_per_pair_median": 1e3 * second[len(second) // 2],
                  "ms_per_pair_mean": 1e3 * sum(second) / len(second),
                  "minor_faults_per_pair": (u1[0] - u0[0]) / n, "kernel_ms_per_pair": 1e3 * (u1[1] - u0[1]) / n,
                  "user_ms_per_pair": 1e3 * (u1[2] - u0[2]) / n}))
"""


def case(data: Path, seq: str, frames: int, threads: int, keep: bool, worker: bool, weights: Path | None) -> dict:
    args = [str(data), seq, str(frames), str(threads), "1" if keep else "0", "1" if worker else "0",
            str(weights) if weights else "-"]  # fmt: skip
    out = subprocess.run([sys.executable, "-c", CHILD, *args], check=True, capture_output=True, text=True)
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
    args = ap.parse_args()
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
