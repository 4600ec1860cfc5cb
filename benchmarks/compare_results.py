"""Two ``run_all.sh`` output folders side by side: every figure that is not a timing must be
equal to the last digit; every timing as the ratio after / before.

Reads each ``*.json`` of both folders (and the Markdown tables are left alone), flattens it
to dotted keys, and sorts each key by its name: a timing is a key any part of whose name
names a time, a rate or a resource (:data:`TIMING`: ``ms``, ``_s``, ``hz``, ``per_s``,
``rss``, ``gflops_achieved``, ...);
everything else (t_rel, r_rel, point counts, parameter counts, FLOPs, sizes) is a figure.

Prints one line per differing figure (none: ``figures: N equal``), then the timings'
ratios (median and range per file, and the keys outside ``--noise``), and exits 1 when a
figure differs or a file is in only one folder.

Example (the tree before a refactor and main)::

    benchmarks/run_all.sh /tmp/before   # in a checkout of the earlier commit
    benchmarks/run_all.sh /tmp/after
    python3 benchmarks/compare_results.py /tmp/before /tmp/after --markdown compare.md
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

#: a part of a key's name that names a time, a rate or a resource (matched as a word part)
TIMING = re.compile(
    r"(^|_)(ms|s|sec|secs|seconds|hz|fps|per_s|per_cpu_s|throughput|latency|time|rss|mb_s|"
    r"steps_per_s|samples_per_s|wall|cpu|user|sys|achieved|peak)($|_)"
)
#: keys that are the machine's, not the code's (thread counts, devices, dates, the command)
CONTEXT = re.compile(r"(^|_)(command|date|host|device|torch|python|platform|cpu_model)($|_)")


def flatten(obj, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            key = v.get("sequence") or v.get("preset") or v.get("name") if isinstance(v, dict) else None
            out.update(flatten(v, f"{prefix}[{key if isinstance(key, str) else i}]"))
    else:
        out[prefix] = obj
    return out


def is_timing(key: str) -> bool:
    """A key any part of which names a time, a rate or a resource (``breakdown_ms.head``)."""
    return any(TIMING.search(part) for part in re.sub(r"\[.*?\]", "", key).lower().split("."))


def is_context(key: str) -> bool:
    last = re.sub(r"\[.*?\]", "", key).rsplit(".", 1)[-1].lower()
    return bool(CONTEXT.search(last))


def compare(before: Path, after: Path, noise: float) -> tuple[list[str], bool]:
    lines: list[str] = []
    ok = True
    names = sorted({p.name for p in before.glob("*.json")} | {p.name for p in after.glob("*.json")})
    equal = 0
    for name in names:
        a, b = before / name, after / name
        if not (a.is_file() and b.is_file()):
            lines.append(f"- {name}: only in {'before' if a.is_file() else 'after'}")
            ok = False
            continue
        fa, fb = flatten(json.loads(a.read_text())), flatten(json.loads(b.read_text()))
        ratios: list[tuple[str, float]] = []
        for key in sorted(set(fa) | set(fb)):
            va, vb = fa.get(key), fb.get(key)
            if is_context(key):
                continue
            if is_timing(key):
                if isinstance(va, (int, float)) and isinstance(vb, (int, float)) and va and math.isfinite(va):
                    ratios.append((key, float(vb) / float(va)))
                continue
            if va == vb or (isinstance(va, float) and isinstance(vb, float) and math.isnan(va) and math.isnan(vb)):
                equal += 1
                continue
            lines.append(f"- {name} {key}: {va!r} -> {vb!r}")
            ok = False
        if ratios:
            rs = sorted(r for _, r in ratios)
            lines.append(f"- {name} timings (after / before): median {rs[len(rs) // 2]:.3f}, "
                         f"{rs[0]:.3f}-{rs[-1]:.3f} over {len(rs)}")  # fmt: skip
            for key, r in ratios:
                if abs(math.log(r)) > math.log(1.0 + noise):
                    lines.append(f"  - {key}: {r:.3f}")
    lines.insert(0, f"figures: {equal} equal" + ("" if ok else "; the differences:"))
    return lines, ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--noise", type=float, default=0.1, help="list timings whose ratio is outside 1 +- this")
    ap.add_argument("--markdown", type=Path, default=None)
    args = ap.parse_args()
    lines, ok = compare(args.before, args.after, args.noise)
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.markdown:
        args.markdown.write_text(text)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
