"""The scripts of ``benchmarks/``: each one imports and parses its options; the network
benchmark measures both network variants (on small scans)."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = sorted(BENCHMARKS.glob("*.py"))


def _run(monkeypatch, script: Path, *args: str) -> int:
    monkeypatch.setattr(sys, "argv", [str(script), *args])
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def test_there_are_benchmark_scripts():
    assert len(SCRIPTS) >= 10


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_every_benchmark_script_imports_and_parses_its_options(monkeypatch, capsys, script):
    assert _run(monkeypatch, script, "--help") == 0
    assert "usage" in capsys.readouterr().out.lower()


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_every_name_a_benchmark_script_imports_from_the_package_exists(script):
    """Also the imports inside functions, which --help does not reach."""
    import ast
    import importlib

    missing = []
    for node in ast.walk(ast.parse(script.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("eliot_lo"):
            module = importlib.import_module(node.module)
            for alias in node.names:
                if not hasattr(module, alias.name) and importlib.util.find_spec(f"{node.module}.{alias.name}") is None:
                    missing.append(f"{node.module}.{alias.name} (line {node.lineno})")
    assert not missing, missing


@pytest.mark.parametrize("preset", ["small_flow", "tiny"])
def test_the_network_benchmark_runs_every_variant(monkeypatch, preset):
    """``bench_model.py``'s measurements (size, FLOPs, latency, training step, streaming split)
    on small synthetic scans, for the correspondence variant and the paper's network."""
    from types import SimpleNamespace

    import numpy as np
    import torch

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import bench_model

    rng = np.random.default_rng(0)
    scans = [bench_model.synthetic_hdl64_scan(rng, np.array([x, 0.0, 0.0]), beams=16, azimuths=256) for x in (0, 1, 2)]
    args = SimpleNamespace(num_points=512, precision=["fp32"], repeat=1, skip_train=False, train_batch=1)
    res = bench_model.bench_preset(preset, args, torch.device("cpu"), scans, {"fp32": 1e9})
    assert res["train"]["pairs_per_s"] > 0 and res["streaming"][0]["frames"] == 2  # the first is warm-up


def test_compare_results_passes_equal_figures_and_catches_a_changed_one(monkeypatch, capsys, tmp_path):
    """Timings may differ (reported as ratios); any other figure that differs fails the run."""
    import json

    before, after = tmp_path / "before", tmp_path / "after"
    for d, ms, t_rel in ((before, 10.0, 1.25), (after, 12.0, 1.25)):
        d.mkdir()
        (d / "odometry.json").write_text(json.dumps(
            {"sequences": [{"sequence": "07", "t_rel": t_rel, "ms_per_frame": ms, "breakdown_ms": {"head": ms}}]}))
    script = BENCHMARKS / "compare_results.py"
    assert _run(monkeypatch, script, str(before), str(after)) == 0
    out = capsys.readouterr().out
    assert "figures: 2 equal" in out and "median 1.200" in out  # the sequence name and t_rel
    (after / "odometry.json").write_text(json.dumps({"sequences": [{"sequence": "07", "t_rel": 1.2500001, "ms_per_frame": 10.0}]}))
    assert _run(monkeypatch, script, str(before), str(after)) == 1
    assert "sequences[07].t_rel: 1.25 -> 1.2500001" in capsys.readouterr().out


def test_the_stream_benchmark_times_parts_that_exist_and_puts_them_back(monkeypatch):
    """``bench_stream.py --parts`` wraps every part it names and restores each afterwards."""
    import collections
    import importlib

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    bench = importlib.import_module("bench_stream")

    def resolve(module: str, path: str):
        owner = importlib.import_module(module)
        *outer, name = path.split(".")
        for attr in outer:
            owner = getattr(owner, attr)
        return getattr(owner, name)

    before = [resolve(m, p) for m, p, _ in bench.PARTS]
    totals = collections.defaultdict(float)
    with bench.timed_parts(totals):
        inside = [resolve(m, p) for m, p, _ in bench.PARTS]
        assert all(a is not b for a, b in zip(before, inside))
    assert [resolve(m, p) for m, p, _ in bench.PARTS] == before
