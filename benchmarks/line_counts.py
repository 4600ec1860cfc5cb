"""Line counts (``wc -l``) of the run path's modules and of the owners split out of them,
at two commits.

    python benchmarks/line_counts.py [--base b9e8ec8] [--head HEAD] [--markdown OUT]

``--base`` defaults to b9e8ec8 (2026-12-13). A file that one commit does not have counts as
absent ("-"); a path that became a package (``core/metrics.py`` -> ``core/metrics/``) is
counted as the sum of its modules. The owners split out (:data:`NEW`) are listed after the
measured files (:data:`NAMED`), and the totals of ``src/`` and ``tests/`` close the table.
Reads git objects only (no checkout).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PKG = "src/eliot_lo/"

#: the measured files of the run path
NAMED = [
    "odometry/pipeline.py", "odometry/benchmark.py", "train/module.py", "odometry/learned.py",
    "odometry/registry.py", "odometry/classic.py", "cli/odometry.py", "cli/benchmark.py",
    "io/kitti.py", "io/tum.py", "cli/evaluate.py", "sim/trajectory.py", "model/config.py",
    "train/config.py", "train/data.py", "model/preprocess.py", "sim/world.py", "core/metrics",
]  # fmt: skip
TESTS = ["tests/test_sim.py", "tests/test_model.py", "tests/test_odometry.py"]
#: the owners split out of them
NEW = [
    "io/dataset.py", "io/text.py", "io/config.py", "odometry/results.py", "sim/route.py",
    "sim/ground.py", "sim/layout.py", "sim/templates.py", "sim/meshing.py", "sim/vehicles.py",
    "sim/surfaces.py", "tests/_helpers_street.py",
]  # fmt: skip


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True, text=True).stdout


def lines(commit: str, path: str) -> int | None:
    """Lines of ``path`` at ``commit`` (a folder: of its ``.py`` files), or None when absent."""
    listing = _git("ls-tree", "-r", "--name-only", commit, "--", path).split()
    files = [f for f in listing if f == path or (f.startswith(path.rstrip("/") + "/") and f.endswith(".py"))]
    if not files:
        return None
    return sum(_git("show", f"{commit}:{f}").count("\n") for f in files)


def resolve(commit: str, name: str) -> int | None:
    path = name if name.startswith("tests/") else PKG + name
    n = lines(commit, path)
    if n is None and name.endswith(".py"):  # became a package
        n = lines(commit, path[:-3])
    if n is None and not name.endswith(".py"):  # was a module
        n = lines(commit, path + ".py")
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="b9e8ec8")
    ap.add_argument("--head", default="HEAD")
    ap.add_argument("--markdown", type=Path, default=None)
    args = ap.parse_args(argv)
    base, head = (_git("rev-parse", "--short", c).strip() for c in (args.base, args.head))

    def cell(n: int | None) -> str:
        return "-" if n is None else str(n)

    out = [f"| file | {base} | {head} |", "|---|---:|---:|"]
    for group in (NAMED, TESTS, NEW):
        for name in group:
            out.append(f"| `{name}` | {cell(resolve(base, name))} | {cell(resolve(head, name))} |")
    for tree in ("src", "tests"):
        out.append(f"| all of `{tree}/` (.py) | {cell(lines(base, tree))} | {cell(lines(head, tree))} |")
    text = "\n".join(out) + "\n"
    print(text, end="")
    if args.markdown is not None:
        args.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
