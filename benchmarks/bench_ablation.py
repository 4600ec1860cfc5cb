"""Ablation of the CPU-trainable ELiOT at one equal training budget per row.

Rows (each trained with ``eliot train --config sim_cpu_flow`` plus the row's overrides, for
``--steps`` optimizer steps on ``--train-root``, then scored on held-out simulated drives
with :func:`eliot_lo.odometry.benchmark.run_benchmark`):

1. ``paper``: the paper's FPS-order pairing and regression head (model ``small``), equal
   loss weights;
2. ``+balance``: the same with ``w_r = 10`` and lr 2e-4 (the best regression recipe found);
3. ``+flow``: kNN flow embedding + weighted-Kabsch head (correspondence loss on);
4. ``+plane``: the point-to-plane head over the same correspondences;
5. ``+refine``: a second correspondence pass (the shipped ``small_flow``);
6. ``learned weighting``: ``+refine`` with homoscedastic loss weights instead of the fixed
   ``w_r = 10`` (the loss-balance choice, measured);
7. ``+ground budget``: ``+refine`` with at most 30 % of the point budget from the ground
   (``input.ground_share``; the structure share of the budget, ``benchmarks/bench_budget.py``).

The constant-motion baselines are printed next to them (benchmarks/bench_eliot_register.py).

Example (about 20 minutes per row on 2 CPU cores at ``--steps 1500``)::

    python3 benchmarks/bench_ablation.py --train-root data/sim_cpu_flow --data /tmp/heldout \\
        --out /tmp/ablation --steps 1500 --json ablation.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROWS = {
    "paper": ["model=small", "loss.w_r=1.0", "loss.w_corr=0.0"],
    "+balance": ["model=small", "loss.w_r=10.0", "optim.lr=2e-4"],
    "+flow": ["model.head.kind=kabsch", "model.irfe.refine_radius=null"],
    "+plane": ["model.irfe.refine_radius=null"],
    "+refine": [],
    "learned weighting": ["loss.weighting=learned"],
    "+ground budget": ["model.input.ground_share=0.3"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-root", type=Path, required=True)
    ap.add_argument("--data", type=Path, required=True, help="held-out root (bench_eliot_register.py layout)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--sequences", default="07,08,09,10")
    ap.add_argument("--threads", type=int, default=None,
                    help="trainer.threads of every row (default: the preset's)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    results = {}
    for row in args.rows.split(","):
        run = args.out / row.replace("+", "plus_").replace(" ", "_")
        over = ROWS[row] + [f"trainer.max_steps={args.steps}", f"val.every_n_steps={args.steps}"]
        if args.threads is not None:
            over.append(f"trainer.threads={args.threads}")
        t0 = time.perf_counter()
        if not (run / "model.safetensors").is_file():
            cmd = ["eliot", "train", "--config", "sim_cpu_flow", "--data", str(args.train_root),
                   "--out", str(run), *over]  # fmt: skip
            print("[train]", " ".join(cmd), file=sys.stderr)
            subprocess.run(cmd, check=True)
        minutes = (time.perf_counter() - t0) / 60
        table = run_benchmark(args.data, args.sequences, ["eliot"], flags=RunFlags(weights=run / "model.safetensors"),
                              progress=False)  # fmt: skip
        results[row] = {"train_minutes": minutes, "table": table.to_dict()}
        s = table.to_dict()["summary"]["eliot"]
        print(f"{row}: t_rel {s['t_rel']:.2f} % r_rel {s['r_rel']:.2f} deg/100 m, {s['ms_per_frame']:.1f} ms/frame, "
              f"trained {minutes:.1f} min")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=float))


if __name__ == "__main__":
    main()
