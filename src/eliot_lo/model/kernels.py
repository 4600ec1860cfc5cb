"""Compiled CPU loops for the few steps that no array library does in one call (numba, optional).

A ball query with the PointNet++ rule (the first ``k`` points *in index order* inside the
radius, not the nearest ones; :mod:`eliot_lo.model.sampling`) is a scan with an early stop
per centre. Array code must find every hit and sort them (the k-d tree path: a superset
search, a float32 re-test near the radius and a sort of all hits); a compiled loop computes
the float32 distances of one centre to every point (a loop the compiler vectorises), then
takes the first ``k`` below the radius and stops: 2.5 ms a pair against 7.5 ms for the k-d
tree path, for the shipped network's three correspondence passes (2560 centres in 1024
points, radii 6 / 3 / 1.5 m) on a 2-core AVX2 EPYC (``benchmarks/bench_kernels.py``).
The other kernels do what is a few dozen array operations of a few microseconds each in
numpy or torch in one loop: the pose fits of the plane heads, the PCA normals of the
keypoints, the gathers, max pool and soft match of a flow embedding on its packed hits
(:func:`flow_match`) and the voxel budget's crop and first point per cube
(:func:`voxel_first`).

The kernels are compiled by numba (``eliot-lo[fast]``) on first use and cached on disk
(numba's cache: next to this file, else the user's cache folder), so a process pays the
compilation once per machine (some 20 s) and a load of about a second after that. Without numba
(or with ``ELIOT_NO_JIT=1`` in the environment) :func:`enabled` is False and the callers
keep their array paths, which the tests hold equal to these kernels.

The ball query's distance is the float32 expression ``(dx*dx + dy*dy) + dz*dz`` of
:func:`eliot_lo.model.sampling.squared_distance` in that order, without fused multiply-adds
(compiled without fast-math), so it returns exactly the reference indices, and the voxel
budget's crop and cubes are those of the array path exactly. The flow embedding's scores and
softmax sums may be reassociated (vectorised), as a BLAS dot product's are: they equal the
torch path's up to float32 rounding.
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Callable

import numpy as np

__all__ = [
    "ball_query_first", "enabled", "flow_match", "pca_normals", "point_to_plane_step", "voxel_first", "warm_up",
    "weighted_horn",
]


#: why the kernels failed in this process (:func:`warm_up`), once they did
_failed: list[str] = []


def enabled() -> bool:
    """Whether the compiled kernels are used: numba importable and working, and
    ``ELIOT_NO_JIT`` unset."""
    return not _failed and _compiled() is not None


@functools.cache
def _compiled():
    """The module of compiled kernels, or None (see :func:`enabled`). numba present but
    unusable (a cache it cannot write anywhere, a numpy it does not support) gives a
    warning and the array paths, not an error: they compute the same."""
    if os.environ.get("ELIOT_NO_JIT"):
        return None
    try:
        from eliot_lo.model import _jit_kernels
    except ImportError:
        return None
    except Exception as exc:  # noqa: BLE001 - numba raises RuntimeError and others at decoration
        _warn(exc)
        return None
    return _jit_kernels


def _warn(exc: BaseException) -> None:
    warnings.warn(f"eliot-lo: the numba kernels are not usable ({type(exc).__name__}: {exc}); "
                  "the array paths run instead (same results, slower)", RuntimeWarning, stacklevel=3)  # fmt: skip


def ball_query_first(pts: np.ndarray, ctr: np.ndarray, radius: float, k: int) -> np.ndarray:
    """The ball query of centres ``ctr (M, 3)`` in points ``pts (N, 3)`` (float32) ->
    ``(M, k)`` int64: the first ``k`` point indices in index order with a squared float32
    distance strictly below ``float32(radius)**2``, a row with fewer hits padded with its
    first, a row with none all 0 (:func:`eliot_lo.model.sampling.ball_query_reference`).
    Only where :func:`enabled`."""
    r2 = np.float32(radius) * np.float32(radius)
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    ctr = np.ascontiguousarray(ctr, dtype=np.float32)
    counts, cand, _ = _kernel("ball_packed")(pts, ctr, r2, int(k))
    if len(cand) == 0:
        return np.zeros((len(ctr), int(k)), dtype=np.int64)
    slot = np.arange(int(k))
    pos = (np.cumsum(counts) - counts)[:, None] + np.where(slot < counts[:, None], slot, 0)
    return np.where(counts[:, None] > 0, cand[np.minimum(pos, len(cand) - 1)], 0)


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
    module = _compiled()
    if module is None:
        raise RuntimeError("the compiled kernels are not available (numba missing or ELIOT_NO_JIT set)")
    return getattr(module, name)


def flow_match(pts: np.ndarray, ctr: np.ndarray, radius: float, k: int, gpx: np.ndarray, fpx: np.ndarray,
               mlp: Callable[[np.ndarray], np.ndarray], score_e: Callable[[np.ndarray], np.ndarray],
               w: np.ndarray, bias: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """A flow embedding's inference for one scan pair, the hits packed by centre
    (:class:`eliot_lo.model.flow.FlowEmbedding` without autograd):

    the ball query of centres ``ctr (M, 3)`` in Q's points ``pts (N, 3)`` (the first ``k``
    hits in index order, no padding), the first layer ``relu(gpx[j] + fpx[i])`` of each
    hit, ``mlp`` (the further layers, a callable on ``(R, H)`` float32), the max pool per
    centre ``e``, the scores ``w . relu(h + score_e(e)_i) + bias`` and their softmax per
    centre, and the soft match ``q_hat_i = ctr_i + sum a (q_j - ctr_i)`` -> ``(e (M, H),
    q_hat (M, 3), valid (M,))`` float32 / bool; a centre without hits has ``e = 0``, ``q_hat =
    ctr_i`` and is not valid."""
    pts, ctr, gpx, fpx = (np.ascontiguousarray(a, dtype=np.float32) for a in (pts, ctr, gpx, fpx))
    r2 = np.float32(radius) * np.float32(radius)
    counts, cand, offs = _kernel("ball_packed")(pts, ctr, r2, int(k))
    x = np.ascontiguousarray(mlp(_kernel("flow_first_layer")(gpx, fpx, cand, counts)), dtype=np.float32)
    e = _kernel("segment_max")(x, counts)
    se = np.ascontiguousarray(score_e(e), dtype=np.float32)
    q_hat = _kernel("score_soft_match")(x, counts, se, np.ascontiguousarray(w, dtype=np.float32),
                                        np.float32(bias), offs, ctr)  # fmt: skip
    return e, q_hat, counts > 0


def pca_normals(xyz: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Normals and planarity ``(M, 4)`` float64 of centres from their neighbours
    ``xyz[idx]`` (``xyz (N, 3)``, ``idx (M, k)``), as
    :func:`eliot_lo.model.flow.local_normals` computes them (the PCA in float64; a normal's
    sign is arbitrary there too). Only where :func:`enabled`."""
    return _kernel("pca_normals")(np.ascontiguousarray(xyz), np.ascontiguousarray(idx, dtype=np.int64))


def voxel_first(xyz: np.ndarray, min_range: float | None, max_range: float | None,
                voxel_size: float) -> tuple[np.ndarray, np.ndarray, int]:  # fmt: skip
    """The range crop of :func:`eliot_lo.core.geometry.range_mask` (``squared=True``: the
    float32 squared range against the squared bounds, bounds included), the origin test
    and the first point of every cube of :func:`eliot_lo.model.preprocess.voxel_budget`,
    in one pass over a finite scan ``xyz (N, 3)`` -> ``(rows, keys, n_in_range)``: the rows
    of the kept first points in input order, their cube keys
    (:func:`eliot_lo.core.geometry.voxel_keys`) and how many points the crop kept. Only
    where :func:`enabled`."""
    xyz = np.ascontiguousarray(xyz, dtype=np.float32)
    lo2 = np.float32(0.0 if min_range is None else min_range * min_range)
    hi2 = np.float32(0.0 if max_range is None else max_range * max_range)
    rows, keys, n_in = _kernel("voxel_first")(xyz, lo2, hi2, min_range is not None, max_range is not None,
                                              float(voxel_size))  # fmt: skip
    return rows, keys, int(n_in)


@functools.cache
def warm_up() -> bool:
    """Load (or compile, the first time on a machine) every kernel with tiny inputs of the
    types the network passes, once per process -> :func:`enabled`. An estimator calls it
    when it is built, so its first frame does not pay numba's loading (about a second,
    or the compilation). A kernel that fails to compile turns the kernels off for the
    process, with a warning: the array paths compute the same."""
    if not enabled():
        return False
    try:
        _warm_up()
    except Exception as exc:  # noqa: BLE001 - a compilation that fails (numba, LLVM): the array paths
        _failed.append(str(exc))
        _warn(exc)
        return False
    return True


def _warm_up() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (16, 3)).astype(np.float32)
    ball_query_first(pts, pts[:4], 0.5, 4)
    h = np.ones((16, 8), np.float32)
    flow_match(pts, pts[:4], 0.5, 4, h, h[:4], lambda x: x, lambda e: e, np.ones(8, np.float32), 0.0)
    src = rng.normal(size=(1, 16, 3))
    w = np.ones((1, 16))
    T, _ = weighted_horn(src, src, w)
    point_to_plane_step(T, src, src, src, w, 0.05)
    pca_normals(pts, np.tile(np.arange(4), (4, 1)))
    voxel_first(pts, 0.1, 10.0, 0.3)
