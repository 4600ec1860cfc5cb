"""Benchmark of the ELiOT network: size, FLOPs, latency, training throughput, streaming rate.

For each preset (``kitti`` = Table I, ``tiny``):

* parameter count and FLOPs per pair (``torch.utils.flop_counter.FlopCounterMode``: matmuls,
  convolutions and attention; element-wise ops are not counted);
* forward latency at batch 1 (both scans encoded, ``torch.inference_mode``);
* training throughput (pairs/s: forward + dual-quaternion loss + backward + Adam step);
* achieved FLOP/s against this machine's measured matmul peak (a large ``torch.mm``);
* streaming: a sequence of synthetic 120k-point 64-beam scans, one ``prepare_scan`` +
  one ``encode`` + one ``forward_features`` (against the cached previous scan) per frame,
  with the time split into preprocess / point order / FPS / ball query / set-abstraction MLP
  / transformer (IRFE, encoder, decoder) / head; in float32 and with bfloat16 autocast for
  the pair stage (the pose MLP stays float32).

On a CUDA machine the same runs on the GPU (bf16 autocast). Example::

    python3 benchmarks/bench_model.py --presets kitti tiny --threads 2 --json out.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

from eliot_lo.model import build_model, load_model_config, pair_autocast
from eliot_lo.model.eliot import hash_order
from eliot_lo.model.losses import dual_quat_loss
from eliot_lo.model.preprocess import prepare_scan
from eliot_lo.model.sampling import ball_query_multi, farthest_point_sample, gather_points


# --------------------------------------------------------------------------- synthetic scans


def synthetic_hdl64_scan(
    rng: np.random.Generator, position: np.ndarray, beams: int = 64, azimuths: int = 1875
) -> np.ndarray:
    """A 64-beam-like scan ``(beams * azimuths, 4)``: ground, 40 poles, an enclosing wall.

    Elevations -24.8..+2 degrees (HDL-64E), every ray hits something, range noise 2 cm.
    """
    el = np.deg2rad(np.linspace(-24.8, 2.0, beams))[:, None]
    az = np.linspace(-np.pi, np.pi, azimuths, endpoint=False)[None, :]
    rays = np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el))
    d = np.stack(rays, -1)
    d = d.reshape(-1, 3)
    t = np.full(len(d), np.inf)
    down = d[:, 2] < -1e-6
    t[down] = -1.73 / d[down, 2]  # ground 1.73 m below the sensor
    o = position[:2]
    a = d[:, 0] ** 2 + d[:, 1] ** 2

    def cylinder(center: np.ndarray, radius: float, inside: bool) -> np.ndarray:
        oc = o - center
        b = 2 * (d[:, 0] * oc[0] + d[:, 1] * oc[1])
        c = oc @ oc - radius**2
        disc = b * b - 4 * a * c
        hit = np.full(len(d), np.inf)
        ok = disc >= 0
        root = np.sqrt(np.where(ok, disc, 0))
        tt = (-b + root) / (2 * a) if inside else (-b - root) / (2 * a)
        ok &= tt > 0
        hit[ok] = tt[ok]
        return hit

    t = np.minimum(t, cylinder(np.zeros(2), 60.0, inside=True))
    poles = np.random.default_rng(7).uniform(-40, 40, (40, 2))
    for p in poles:
        t = np.minimum(t, cylinder(p, 0.3, inside=False))
    t = t + rng.normal(0, 0.02, len(t))
    xyz = d * t[:, None]
    return np.c_[xyz, rng.uniform(0, 1, len(xyz))].astype(np.float32)


# --------------------------------------------------------------------------- helpers


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def timeit(fn, device: torch.device, repeat: int, warmup: int = 1) -> float:
    """Median seconds of ``fn()``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        sync(device)
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def matmul_peak(device: torch.device, dtype: torch.dtype, n: int = 2048) -> float:
    """Measured FLOP/s of an ``n x n`` by ``n x n`` ``torch.mm``."""
    a = torch.randn(n, n, device=device).to(dtype)
    b = torch.randn(n, n, device=device).to(dtype)
    s = timeit(lambda: torch.mm(a, b), device, repeat=5)
    return 2 * n**3 / s


def count_flops(fn) -> int:
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    # the math backend decomposes attention into counted matmuls (CPU flash is not counted)
    with sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def autocast(device: torch.device, precision: str):
    return pair_autocast(device, precision)


# --------------------------------------------------------------------------- stages


class Stopwatch:
    def __init__(self, device: torch.device):
        self.device = device
        self.totals: dict[str, float] = {}
        self._t = 0.0

    def start(self) -> None:
        sync(self.device)
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        sync(self.device)
        now = time.perf_counter()
        self.totals[name] = self.totals.get(name, 0.0) + now - self._t
        self._t = now


def encode_timed(model, points: torch.Tensor, sw: Stopwatch):
    """``model.encode`` split into stages (same operations, in the same order); the
    correspondence variant (``irfe.mode: knn``) is timed as one ``encode`` stage."""
    from eliot_lo.model.eliot import CorrespondenceELiOT, ScanFeatures

    if isinstance(model, CorrespondenceELiOT):
        out = model.encode(points)
        sw.lap("encode")
        return out
    sa = model.sa
    points = model._check_points(points)
    order = hash_order(points) if model.point_order == "hash" else None
    if order is not None:
        points = gather_points(points, order)
    xyz = points[..., :3].contiguous()
    feats = points[..., 3:].contiguous() if sa.in_features else None
    sw.lap("point order")
    fps_idx = farthest_point_sample(xyz, sa.n_key, sa.backend).to(xyz.device)
    sw.lap("fps")
    centers = gather_points(xyz, fps_idx)
    groups = ball_query_multi(xyz, centers, sa.radii, sa.nsamples, sa.backend)
    groups = [g.to(xyz.device) for g in groups]
    sw.lap("ball query")
    new_xyz, new_feats = sa.group_features(xyz, feats, fps_idx, groups)
    index = fps_idx if order is None else order.gather(1, fps_idx)
    out = ScanFeatures(xyz=new_xyz, features=new_feats, pos=model.irfe_pos(new_xyz), index=index)
    sw.lap("sa mlp")
    return out


def pair_timed(model, feat_p, feat_q, sw: Stopwatch) -> torch.Tensor:
    """``model.forward_features`` split into transformer and head (the correspondence
    variant, which has no decoder: one ``pair`` stage)."""
    from eliot_lo.model.eliot import CorrespondenceELiOT

    if isinstance(model, CorrespondenceELiOT):
        dq = model.forward_features(feat_p, feat_q)["dq"]
        sw.lap("pair")
        return dq
    s = torch.cat([feat_p.pos, feat_q.pos, feat_p.features, feat_q.features], dim=-1)
    memory = model.enc_to_dec(model.encoder(model.irfe_proj(s)))
    q_xyz = feat_q.xyz[:, : model.n_query]
    query_pos = model.query_proj(model.dec_pos(q_xyz))
    memory_pos = model.dec_pos(feat_p.xyz) if model.memory_pos else None
    tgt = query_pos if model.dec_init == "query" else torch.zeros_like(query_pos)
    out, _ = model.decoder(tgt, memory, query_pos, memory_pos)
    sw.lap("transformer")
    dq, _ = model.head(out)
    sw.lap("head")
    return dq


def streaming(model, cfg, scans: list[np.ndarray], device: torch.device, precision: str) -> dict:
    """Frames per second of the cached sequential path, and where the time goes."""
    sw = Stopwatch(device)
    rng = np.random.default_rng(0)
    inp = cfg.input
    prev = None
    dqs, n_pairs = [], 0
    frame_times = []
    for k, scan in enumerate(scans):
        if k == 1:  # frame 0 (and the first pair) are warm-up
            sw.totals.clear()
            frame_times.clear()
        t0 = time.perf_counter()
        sw.start()
        pts = prepare_scan(
            scan, inp.num_points, max_range=inp.max_range, min_range=inp.min_range, generator=rng
        )
        pts = torch.from_numpy(pts).to(device)[None]
        sw.lap("preprocess")
        feat = encode_timed(model, pts, sw)
        if prev is not None:
            with autocast(device, precision):
                dq = pair_timed(model, prev, feat, sw)
            dqs.append(dq)
            n_pairs += 1
            if k == 1:  # check the split path against the real one once
                with autocast(device, precision):
                    ref = model.forward_features(prev, feat)["dq"]
                assert torch.allclose(ref, dq, atol=1e-4), "timed path != forward_features"
        prev = feat
        sync(device)
        frame_times.append(time.perf_counter() - t0)
    total = sum(frame_times)
    frames = len(frame_times)
    return {
        "precision": precision,
        "frames": frames,
        "hz": frames / total,
        "ms_per_frame": 1000 * total / frames,
        "hz_median_frame": 1.0 / statistics.median(frame_times),  # robust to a busy machine
        "breakdown_ms": {k: 1000 * v / frames for k, v in sw.totals.items()},
    }


def bench_preset(name: str, args, device: torch.device, scans, peaks: dict) -> dict:
    cfg = load_model_config(name)
    if args.num_points:
        cfg = load_model_config(cfg, input={"num_points": args.num_points})
    torch.manual_seed(0)
    model = build_model(cfg).to(device)
    n_params = sum(p.numel() for p in model.parameters())
    N = cfg.input.num_points
    pair = [torch.from_numpy(prepare_scan(scans[i], N, seed=i)).to(device)[None] for i in (0, 1)]
    model.eval()
    with torch.inference_mode():
        flops = count_flops(lambda: model(*pair))
        enc_flops = count_flops(lambda: model.encode(pair[0]))
    res: dict = {"preset": name, "params": n_params, "num_points": N, "gflop_per_pair": flops / 1e9,
                 "gflop_encode_per_scan": enc_flops / 1e9}  # fmt: skip
    res["latency_b1"] = {}
    for precision in args.precision:
        with torch.inference_mode(), autocast(device, precision):
            s = timeit(lambda: model(*pair), device, repeat=args.repeat)
        peak = peaks[precision]
        res["latency_b1"][precision] = {
            "ms": 1000 * s,
            "gflops_achieved": flops / s / 1e9,
            "fraction_of_mm_peak": flops / s / peak,
        }
    if not args.skip_train:
        B = args.train_batch
        def batch(offset: int) -> torch.Tensor:
            clouds = [prepare_scan(scans[(i + offset) % len(scans)], N, seed=i) for i in range(B)]
            return torch.from_numpy(np.stack(clouds)).to(device)

        batch_p, batch_q = batch(0), batch(1)
        dq_gt = torch.zeros(B, 8, device=device)
        dq_gt[:, 0] = 1.0
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        model.train()
        train_precision = "fp32" if device.type == "cpu" else "bf16"

        def step():
            with autocast(device, train_precision):
                out = model(batch_p, batch_q)
            loss = dual_quat_loss(out.get("dq_raw", out["dq"]), dq_gt)["loss"]  # the flow variant: its pose
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        train_flops = count_flops(step)
        s = timeit(step, device, repeat=max(2, args.repeat // 2))
        res["train"] = {
            "batch": B,
            "pairs_per_s": B / s,
            "gflop_per_step": train_flops / 1e9,
            "gflops_achieved": train_flops / s / 1e9,
            "fraction_of_mm_peak": train_flops / s / peaks[train_precision],
        }
        model.eval()
    res["streaming"] = []
    with torch.inference_mode():
        for precision in args.precision:
            res["streaming"].append(streaming(model, cfg, scans, device, precision))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["kitti", "tiny"])
    ap.add_argument("--device", default="auto", help="cpu, cuda or auto")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (CPU)")
    ap.add_argument("--frames", type=int, default=12, help="streaming frames (first is warm-up)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--train-batch", type=int, default=4)
    ap.add_argument("--num-points", type=int, default=None, help="override input.num_points")
    ap.add_argument("--precision", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()

    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else
                          ("cpu" if args.device == "auto" else args.device))  # fmt: skip
    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    positions = [np.array([1.0 * k, 0.1 * k, 0.0]) for k in range(args.frames)]
    scans = [synthetic_hdl64_scan(rng, pos) for pos in positions]
    peaks = {p: matmul_peak(device, dt) for p, dt in (("fp32", torch.float32), ("bf16", torch.bfloat16))}
    out = {
        "device": (
            torch.cuda.get_device_name() if device.type == "cuda" else platform.processor() or "cpu"
        ),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "scan_points": len(scans[0]),
        "mm_peak_gflops": {k: v / 1e9 for k, v in peaks.items()},
        "presets": [bench_preset(name, args, device, scans, peaks) for name in args.presets],
    }
    print(f"device {out['device']}  torch {out['torch']}  threads {out['threads']}  "
          f"scan {out['scan_points']} points  mm peak: "
          + ", ".join(f"{k} {v:.0f} GFLOP/s" for k, v in out["mm_peak_gflops"].items()))
    for r in out["presets"]:
        print(f"\n[{r['preset']}] params {r['params']:,}  input {r['num_points']} points  "
              f"{r['gflop_per_pair']:.2f} GFLOP/pair "
              f"(encode {r['gflop_encode_per_scan']:.3f} per scan)")
        for p, v in r["latency_b1"].items():
            print(f"  forward b=1 {p}: {v['ms']:.1f} ms  {v['gflops_achieved']:.1f} GFLOP/s "
                  f"({100 * v['fraction_of_mm_peak']:.0f}% of mm peak)")  # fmt: skip
        if "train" in r:
            t = r["train"]
            print(f"  train b={t['batch']}: {t['pairs_per_s']:.2f} pairs/s  "
                  f"{t['gflops_achieved']:.1f} GFLOP/s "
                  f"({100 * t['fraction_of_mm_peak']:.0f}% of mm peak)")  # fmt: skip
        for s in r["streaming"]:
            parts = "  ".join(f"{k} {v:.1f}" for k, v in s["breakdown_ms"].items())
            print(f"  streaming {s['precision']}: {s['hz']:.1f} Hz "
                  f"({s['ms_per_frame']:.1f} ms/frame; median frame {s['hz_median_frame']:.1f} Hz)"
                  f" | mean ms: {parts}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
