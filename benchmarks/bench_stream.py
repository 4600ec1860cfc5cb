"""Where a streaming ELiOT frame spends its time: validate, prepare, encode, pair stage.

Runs the estimator's own steps (``as_scan``, ``EliotPredictor.prepare`` / ``encode`` /
``motion``) frame by frame over a KITTI-layout sequence, as ``eliot odometry`` does, and
prints the median and mean milliseconds of each stage and the frame rate they add up to.
``eliot benchmark --threads N`` gives the end-to-end figure (the mean over frames, the Hz
column); this script says which stage to make faster. ``--parts`` adds the mean
milliseconds a frame of the model's parts (:data:`PARTS`: the passes, heads, ball queries,
k-d tree queries ...), timed around their calls; parts nest (the coarse pass holds its
flow embedding and its head). Example::

    python3 benchmarks/bench_stream.py --data /tmp/heldout --sequence 09 --threads 2 \\
        --precision fp32 --precision bf16
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import importlib
import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

#: the model's parts ``--parts`` times: (module, attribute path, label)
PARTS = [
    ("eliot_lo.model.flow", "CoarseStage.forward", "coarse pass"),
    ("eliot_lo.model.flow", "RefineStage.forward", "refine pass"),
    ("eliot_lo.model.flow", "FlowEmbedding.forward", "flow embeddings (3 passes)"),
    ("eliot_lo.model.flow", "PlaneHead.forward", "plane heads"),
    ("eliot_lo.model.flow", "consensus", "coarse check"),
    ("eliot_lo.model.flow", "ball_query_multi", "flow ball queries"),
    ("eliot_lo.model.transformer", "TransformerEncoder.forward", "transformer"),
    ("eliot_lo.model.pointnet2", "SetAbstractionMSG.features_knn", "set abstraction"),
    ("eliot_lo.model.pointnet2", "SetAbstractionMSG.sample", "FPS"),
    ("eliot_lo.model.correspondence", "knn_query", "encoder k-d tree"),
    ("eliot_lo.model.correspondence", "local_normals", "normals"),
]


@contextlib.contextmanager
def timed_parts(totals: dict[str, float]) -> Iterator[None]:
    """Wrap every part of :data:`PARTS` with a timer adding its seconds to ``totals``."""
    undo = []
    for module, path, label in PARTS:
        owner = importlib.import_module(module)
        *outer, name = path.split(".")
        for attr in outer:
            owner = getattr(owner, attr)
        original = getattr(owner, name)

        def wrapper(*a, _f=original, _label=label, **k):
            t = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                totals[_label] += time.perf_counter() - t

        setattr(owner, name, wrapper)
        undo.append((owner, name, original))
    try:
        yield
    finally:
        for owner, name, original in reversed(undo):
            setattr(owner, name, original)


def run(data: Path, sequence: str, weights: Path | None, threads: int, precision: str, frames: int,
        parts: bool = False) -> dict:  # fmt: skip
    totals: dict[str, float] = collections.defaultdict(float)
    with timed_parts(totals) if parts else contextlib.nullcontext():
        out = _run(data, sequence, weights, threads, precision, frames, totals)
    if parts:
        out["parts_mean_ms"] = {k: 1e3 * v / out["frames_timed"] for k, v in totals.items()}
    return out


def _run(data: Path, sequence: str, weights: Path | None, threads: int, precision: str, frames: int,
         totals: dict[str, float]) -> dict:  # fmt: skip
    import torch

    from eliot_lo.io.kitti import KittiSequence
    from eliot_lo.odometry.base import as_scan
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor, shipped_weights

    torch.set_num_threads(threads)
    net = EliotPredictor(EliotConfig(weights=weights or shipped_weights(), precision=precision))
    seq = KittiSequence(data, sequence)
    n = min(frames, len(seq))
    stages: dict[str, list[float]] = {"validate": [], "prepare": [], "encode": [], "pair": []}
    ref = None
    for k in range(n):
        raw = seq[k]
        t0 = time.perf_counter()
        scan = as_scan(raw)
        t1 = time.perf_counter()
        prepared = net.prepare(scan)
        t2 = time.perf_counter()
        feat = net.encode([prepared])
        t3 = time.perf_counter()
        if ref is not None:
            net.motion(ref, feat)
        t4 = time.perf_counter()
        ref = feat
        if k >= 5:  # warm-up excluded
            for name, dt in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                stages[name].append(1e3 * dt)
        elif k == 4:
            totals.clear()
    total = np.sum([stages[s] for s in stages], axis=0)
    out = {s: {"median_ms": float(np.median(v)), "mean_ms": float(np.mean(v))} for s, v in stages.items()}
    out["total"] = {"median_ms": float(np.median(total)), "mean_ms": float(np.mean(total))}
    out["hz_from_mean"] = 1000.0 / out["total"]["mean_ms"]
    out["frames_timed"] = len(total)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="KITTI-layout root")
    ap.add_argument("--sequence", default="09")
    ap.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    ap.add_argument("--threads", type=int, nargs="+", default=[2])
    ap.add_argument("--precision", action="append", default=None, help="fp32 / bf16 / auto (repeatable)")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--parts", action="store_true", help="time the model's parts too (PARTS)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = {}
    for threads in args.threads:
        for prec in args.precision or ["fp32"]:
            r = run(args.data, args.sequence, args.weights, threads, prec, args.frames, args.parts)
            results[f"{threads}t-{prec}"] = r
            cells = "  ".join(f"{s} {r[s]['median_ms']:.1f}" for s in ("validate", "prepare", "encode", "pair"))
            print(f"{threads} thread(s), {prec}: median ms {cells}  total {r['total']['median_ms']:.1f} "
                  f"(mean {r['total']['mean_ms']:.1f}, {r['hz_from_mean']:.1f} Hz)")  # fmt: skip
            for label, ms in sorted(r.get("parts_mean_ms", {}).items(), key=lambda kv: -kv[1]):
                print(f"    {label:28s} {ms:6.1f} ms")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
