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

``--recipe sim_any`` ablates the any-sensor recipe instead (``eliot train --config sim_any``,
the sensor mount augmentation on from the first step), one choice per row, scored on the
held-out drives of ``benchmarks/bench_generalise.py`` (``--sequences``, default 10, 22, 52,
53, 54, 56) and on ``--pair``:

* ``sim_any``: the recipe as shipped (x, y, z input, voxel budget, coarse pass, every sensor);
* ``+intensity``: intensity as a fourth input feature (``input.in_features=1``);
* ``random budget``: 4096 points drawn at random (``input.budget=random``);
* ``no coarse pass``: ``irfe.coarse_radius=null``;
* ``HDL-64 data``: only the HDL-64 drives of the training data (00-06, 11, 12, 19, 20);
* ``no refine pass``: ``irfe.refine_radius=null`` (the per-pair precision of the last pass).

Examples (about 20 minutes per row on 2 CPU cores at ``--steps 1500``)::

    python3 benchmarks/bench_ablation.py --train-root data/sim_cpu_flow --data /tmp/heldout \\
        --out /tmp/ablation --steps 1500 --json ablation.json
    python3 benchmarks/bench_ablation.py --recipe sim_any --train-root /work/data/sim_any \\
        --data /work/data/heldout_any --pair tests/data/small_gicp_pair --out /tmp/ablation_any \\
        --steps 800 --json ablation_any.json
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
HDL64 = '["00","01","02","03","04","05","06","11","12","19","20"]'
ANY_ROWS = {
    "sim_any": [],
    "+intensity": ["model.input.in_features=1"],
    "random budget": ["model.input.budget=random"],
    "no coarse pass": ["model.irfe.coarse_radius=null"],
    "HDL-64 data": [f"data.train_sequences={HDL64}"],
    "no refine pass": ["model.irfe.refine_radius=null"],
}
RECIPES = {"sim_cpu_flow": (ROWS, "07,08,09,10"), "sim_any": (ANY_ROWS, "10,22,52,53,54,56")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-root", type=Path, required=True)
    ap.add_argument("--data", type=Path, required=True, help="held-out root (bench_eliot_register.py layout)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--recipe", choices=list(RECIPES), default="sim_cpu_flow")
    ap.add_argument("--rows", default=None, help="default: every row of the recipe")
    ap.add_argument("--sequences", default=None, help="default: the recipe's held-out drives")
    ap.add_argument("--pair", type=Path, default=None, help="two-scan folder with T_target_source.txt")
    ap.add_argument("--threads", type=int, default=None,
                    help="trainer.threads of every row (default: the preset's)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from eliot_lo.odometry.benchmark import run_benchmark
    from eliot_lo.odometry.registry import RunFlags

    rows, sequences = RECIPES[args.recipe]
    names = args.rows.split(",") if args.rows else list(rows)
    sequences = args.sequences or sequences
    if args.recipe == "sim_any":
        sys.path.insert(0, str(Path(__file__).parent))
        from bench_generalise import ensure, pair_errors

        for s in sequences.split(","):
            ensure(args.data, s, 300)
    results = {"command": " ".join(sys.argv)}
    for row in names:
        run = args.out / row.replace("+", "plus_").replace(" ", "_")
        over = rows[row] + [f"trainer.max_steps={args.steps}", f"val.every_n_steps={args.steps}"]
        if args.threads is not None:
            over.append(f"trainer.threads={args.threads}")
        t0 = time.perf_counter()
        if not (run / "model.safetensors").is_file():
            cmd = ["eliot", "train", "--config", args.recipe, "--data", str(args.train_root),
                   "--out", str(run), *over]  # fmt: skip
            print("[train]", " ".join(cmd), file=sys.stderr)
            subprocess.run(cmd, check=True)
        minutes = (time.perf_counter() - t0) / 60
        weights = run / "model.safetensors"
        table = run_benchmark(args.data, sequences, ["eliot"], flags=RunFlags(weights=weights, threads=1),
                              progress=False)  # fmt: skip
        results[row] = {"train_minutes": minutes, "table": table.to_dict()}
        s = table.to_dict()["summary"]["eliot"]
        line = (f"{row}: t_rel {s['t_rel']:.2f} % r_rel {s['r_rel']:.2f} deg/100 m, {s['ms_per_frame']:.1f} ms/frame, "
                f"trained {minutes:.1f} min")  # fmt: skip
        if args.pair is not None:
            results[row]["pair"] = e = pair_errors(args.pair, ["eliot"], weights)["eliot"]
            line += f"; pair {e['t_mm']:.1f} mm {e['r_deg']:.3f} deg"
        print(line, flush=True)
        print(table.to_markdown(), flush=True)
        if args.json:  # after every row: a long run keeps what it measured
            args.json.write_text(json.dumps(results, indent=2, default=float))


if __name__ == "__main__":
    main()
