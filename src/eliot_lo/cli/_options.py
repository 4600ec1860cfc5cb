"""Options shared by the ``eliot`` commands that run odometry: ``--threads`` and ``--frames``.

Threads. Every method gets ``--threads`` CPU threads: torch's intra-op threads for ELiOT,
``num_threads`` of small_gicp (ICP, GICP, the hybrid's refinement) and ``max_num_threads``
of KISS-ICP. The default is 1: one method never oversubscribes the cores of a machine that
runs other work (OpenMP threads that wait on a busy core stall the whole pair), and every
method of a comparison gets the same CPU. Measured on the project's 2-core machine while a
training job used both cores: ELiOT (shipped small weights, simulated 07, 60 frames) ran at
229.6 ms/frame with torch's default (2 threads) and 54.7 ms/frame with 1.
``--threads 0`` takes every core this process may run on. A thread count in a method's
``--config`` file wins over the default, ``--threads`` given on the command line over both.
torch's setting is restored when the command returns (the CLI may run inside a Python
process, e.g. the tests).

Frames. ``--frames A:B`` means the same everywhere (``eliot simulate``, ``demo``,
``odometry``): frames A to B-1 of the sequence, either side may be left out (``100:``,
``:50``); it is parsed by :func:`eliot_lo.sim.trajectory.parse_frames`. ``--max-frames N``
is the count ``0:N``.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any

from eliot_lo.errors import EliotError

__all__ = ["DEFAULT_THREADS", "frame_range", "method_thread_options", "resolve_threads", "torch_threads", "usable_cores"]

DEFAULT_THREADS = 1
THREADS_HELP = "CPU threads per method (torch, small_gicp, KISS-ICP); 0: all cores. Default 1: never oversubscribes."
FRAMES_HELP = "Frame range A:B (B exclusive; either side may be left out), as in eliot simulate."


def usable_cores() -> int:
    """The number of CPUs this process may run on (its affinity mask, else the CPU count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def resolve_threads(threads: int | None) -> int:
    """``--threads`` -> a thread count (``None``: the default 1, ``0``: all usable cores)."""
    if threads is None:
        return DEFAULT_THREADS
    if threads < 0:
        raise EliotError(f"--threads must be >= 0, got {threads}")
    return usable_cores() if threads == 0 else int(threads)


def method_thread_options(method: str, threads: int, options: dict[str, Any], *, override: bool) -> dict[str, Any]:
    """``options`` of ``method`` with its thread settings; ``override``: replace ones already set."""
    out = dict(options)
    key = "max_num_threads" if method == "kiss_icp" else "num_threads"
    if override or key not in out:
        out[key] = threads
    # the hybrids' registration has its own setting
    for hybrid, section, setting in (("eliot_gicp", "gicp", "num_threads"), ("eliot_kiss", "kiss", "max_num_threads")):
        if method == hybrid:
            sub = dict(out.get(section) or {})
            if override or setting not in sub:
                sub[setting] = threads
            out[section] = sub
    return out


@contextlib.contextmanager
def torch_threads(threads: int, *, needed: bool) -> Iterator[None]:
    """torch's intra-op threads set to ``threads`` for the block (when torch is ``needed`` or
    already imported; importing it only for this would cost a second), then restored."""
    if not needed and "torch" not in sys.modules:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def frame_range(text: str | None, num_frames: int | None) -> range | None:
    """``--frames A:B`` -> ``range`` within ``[0, num_frames)`` (``None`` passes)."""
    if text is None:
        return None
    from eliot_lo.sim.trajectory import parse_frames

    try:
        return parse_frames(text, num_frames, what="data")
    except EliotError as exc:
        raise EliotError(f"--frames: {exc.reason}") from None
