"""Compiled CPU loops for the few steps that no array library does in one call (numba, optional).

A ball query with the PointNet++ rule (the first ``k`` points *in index order* inside the
radius, not the nearest ones; :mod:`eliot_lo.model.sampling`) is a scan with an early stop
per centre. Array code must find every hit and sort them (the k-d tree path: a superset
search, a float32 re-test near the radius and a sort of all hits); a compiled loop computes
the float32 distances of one centre to every point (a loop the compiler vectorises), then
takes the first ``k`` below the radius and stops. For the shipped network's three
correspondence passes (2560 centres in 1024 points, radii 6 / 3 / 1.5 m) that is
1.8 ms a pair against 6.5 ms for the k-d tree path on a 2-core AVX2 EPYC
(``benchmarks/bench_kernels.py``).

The kernels are compiled by numba (``eliot-lo[fast]``) on first use and cached on disk
(numba's cache: next to this file, else the user's cache folder), so a process pays the
compilation once per machine and a load of about half a second after that. Without numba
(or with ``ELIOT_NO_JIT=1`` in the environment) :func:`enabled` is False and the callers
keep their array paths, which the tests hold equal to these kernels.

The distance is the float32 expression ``(dx*dx + dy*dy) + dz*dz`` of
:func:`eliot_lo.model.sampling.squared_distance` in that order, without fused multiply-adds
(numba compiles without fast-math), so the kernels return exactly the reference indices.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable

import numpy as np

__all__ = ["ball_query_first", "enabled", "point_to_plane_step", "weighted_horn"]


def enabled() -> bool:
    """Whether the compiled kernels are used: numba importable and ``ELIOT_NO_JIT`` unset."""
    return _compiled() is not None


@functools.cache
def _compiled() -> dict[str, Callable] | None:
    if os.environ.get("ELIOT_NO_JIT"):
        return None
    try:
        from eliot_lo.model import _jit_kernels
    except ImportError:
        return None
    return {"ball_first": _jit_kernels.ball_first, "horn": _jit_kernels.horn, "plane_step": _jit_kernels.plane_step}


def ball_query_first(pts: np.ndarray, ctr: np.ndarray, radius: float, k: int) -> np.ndarray:
    """The ball query of centres ``ctr (M, 3)`` in points ``pts (N, 3)`` (float32) ->
    ``(M, k)`` int64: the first ``k`` point indices in index order with a squared float32
    distance strictly below ``float32(radius)**2``, a row with fewer hits padded with its
    first, a row with none all 0 (:func:`eliot_lo.model.sampling.ball_query_reference`).
    Only where :func:`enabled`."""
    r2 = np.float32(radius) * np.float32(radius)
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    ctr = np.ascontiguousarray(ctr, dtype=np.float32)
    return _kernel("ball_first")(pts, ctr, r2, int(k))


def weighted_horn(src: np.ndarray, dst: np.ndarray, w: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """:func:`eliot_lo.core.fit.weighted_horn` compiled (float64; ``(B, M, 3)``, ``(B, M)``):
    one pass over the correspondences per sum instead of an array per term. Only where
    :func:`enabled`."""
    from eliot_lo.core.fit import HORN_MAP

    return _kernel("horn")(*_f64(src, dst, w), float(eps), HORN_MAP)


def point_to_plane_step(T: np.ndarray, src: np.ndarray, dst: np.ndarray, normals: np.ndarray, w: np.ndarray,
                        point_weight: float) -> np.ndarray:  # fmt: skip
    """:func:`eliot_lo.core.fit.point_to_plane_step` compiled (float64). Only where
    :func:`enabled`."""
    return _kernel("plane_step")(*_f64(T, src, dst, normals, w), float(point_weight))


def _f64(*arrays: np.ndarray) -> list[np.ndarray]:
    return [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]


def _kernel(name: str) -> Callable:
    kernels = _compiled()
    if kernels is None:
        raise RuntimeError("the compiled kernels are not available (numba missing or ELIOT_NO_JIT set)")
    return kernels[name]
