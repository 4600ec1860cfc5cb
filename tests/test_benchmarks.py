"""The scripts of ``benchmarks/``: each one imports and parses its options (default suite);
the network benchmark runs every shipped preset, the correspondence variant included (slow)."""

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


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["small_flow", "tiny"])
def test_the_network_benchmark_runs_every_variant(monkeypatch, tmp_path, preset):
    out = tmp_path / "r.json"
    args = ["--presets", preset, "--frames", "2", "--repeat", "1", "--train-batch", "1", "--num-points", "512",
            "--precision", "fp32", "--threads", "1", "--json", str(out)]
    assert _run(monkeypatch, BENCHMARKS / "bench_model.py", *args) == 0
    assert out.is_file()
