"""CPU threads: the one rule for a thread count, and the one place that sets torch's.

A thread count (``--threads`` of every command, a method's or the trainer's thread setting)
means the same everywhere (:func:`resolve`): ``N >= 1`` is N threads, ``0`` every core this
process may run on (:func:`usable_cores`), ``None`` the job's default. Two jobs have their
own default, named here:

* odometry (every method of ``eliot odometry``, ``benchmark``, ``demo``):
  :data:`ODOMETRY_THREADS`, one thread per method. One method never oversubscribes the cores
  of a machine that runs other work (OpenMP threads that wait on a busy core stall the whole
  pair), and every method of a comparison gets the same CPU
  (``benchmarks/results/odometry_threads.md``);
* the simulator's ray casting (``eliot simulate``): :func:`raycast_threads`, every usable
  core up to :data:`MAX_RAYCAST_THREADS`; its output is the same bytes for any count.

torch's intra-op threads are set only by :func:`set_torch_threads` (what the learned
methods and the trainer call with their setting); :func:`restoring_torch_threads` puts
the caller's setting back when a command returns (the CLI may run inside a Python process,
e.g. the tests). numpy only: torch is imported only where it is already loaded or needed.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator

from eliot_lo.errors import EliotError

__all__ = [
    "MAX_RAYCAST_THREADS",
    "ODOMETRY_THREADS",
    "raycast_threads",
    "resolve",
    "restoring_torch_threads",
    "set_torch_threads",
    "usable_cores",
]

#: threads of an odometry method when none are asked for
ODOMETRY_THREADS = 1
#: most ray-casting threads when none are asked for
MAX_RAYCAST_THREADS = 8


def usable_cores() -> int:
    """The number of CPUs this process may run on (its affinity mask, else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def raycast_threads() -> int:
    """The ray-casting default: every usable core, at most :data:`MAX_RAYCAST_THREADS`."""
    return min(MAX_RAYCAST_THREADS, usable_cores())


def resolve(threads: int | None, default: int | Callable[[], int], *, what: str = "--threads") -> int:
    """A thread count -> threads: ``None`` the ``default`` (a count, or a function giving
    one), ``0`` every usable core, ``N >= 1`` N. :class:`EliotError` (naming ``what``) below 0."""
    if threads is None:
        return int(default() if callable(default) else default)
    if int(threads) < 0:
        raise EliotError(f"{what} must be >= 0, got {threads}")
    return usable_cores() if int(threads) == 0 else int(threads)


def set_torch_threads(threads: int | None) -> None:
    """Set torch's intra-op threads (``None``: leave torch's setting as it is)."""
    if threads is None:
        return
    import torch

    torch.set_num_threads(int(threads))


@contextlib.contextmanager
def restoring_torch_threads() -> Iterator[None]:
    """Put torch's thread setting back at the end of the block, as it was at its start
    (when torch is loaded by then; nothing to restore when it is not)."""
    before = sys.modules["torch"].get_num_threads() if "torch" in sys.modules else None
    try:
        yield
    finally:
        if before is not None:
            sys.modules["torch"].set_num_threads(before)
