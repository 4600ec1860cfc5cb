"""Scan preprocessing before the network: finite filter, range crop, fixed point budget.

The network sees exactly ``num_points`` points per scan (``ModelConfig.input.num_points``),
which makes batches dense and bounds the cost of FPS on 120k-point scans. Two budgets
(``InputConfig.budget``):

* ``random``: ``num_points`` of the scan's points drawn at random (a seeded draw). The
  budget then follows the sensor's density: near-range ground rings dominate, and a
  128-beam scan is sampled differently from a 16-beam one.
* ``voxel``: the first point of every occupied cube of ``voxel_size`` metres (KISS-ICP's
  voxel grid), then ``num_points`` of the cubes chosen by a hash of their integer grid
  coordinates (a pseudo-random, spatially uniform subset that is a function of the scan
  alone). The density is per surface area, whatever the beam count, azimuth resolution or
  range; the same scan gives the same points on every run (no seed); and the budget is
  idempotent (a budgeted scan budgets to itself), so training caches it.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from eliot_lo.core.geometry import range_mask, voxel_keys
from eliot_lo.errors import EliotError
from eliot_lo.model import kernels

__all__ = ["budget_options", "prepare_scan", "voxel_budget"]

#: odd 64-bit mixing constants of the voxel hash (splitmix64's finaliser)
_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


def prepare_scan(
    points: np.ndarray | torch.Tensor,
    num_points: int,
    *,
    max_range: float | None = None,
    min_range: float | None = None,
    seed: int | None = None,
    generator: np.random.Generator | None = None,
    ground_share: float | None = None,
    ground_z: float = -1.2,
    budget: str = "random",
    voxel_size: float = 0.3,
    finite: bool = False,
) -> np.ndarray | torch.Tensor:
    """A scan ``(N, 3 | 4+)`` -> ``(num_points, 4)`` float32 (numpy in, numpy out; torch in,
    torch out on the same device).

    1. rows with NaN / Inf in any used column are dropped;
    2. points with Euclidean range ``< min_range`` or ``> max_range`` are dropped;
    3. fixed budget: ``num_points`` distinct points drawn at random when there are enough;
       otherwise all points are kept and the rest is drawn with replacement. The drawn
       points keep the scan's own order (for KITTI files: the sensor's beam / azimuth
       order), which ``input.point_order = "as_given"`` relies on: FPS then starts at a
       sensor-fixed place in every scan, so the FPS orders of consecutive scans roughly
       correspond, as they do in the pointnet2 lineage that feeds raw scans. With
       ``ground_share`` (``InputConfig.ground_share``) at most that share of the budget comes
       from points with ``z < ground_z``; the points above fill the rest (all of them when
       there are fewer, and ground points fill what is left). With ``budget="voxel"`` the
       budget is :func:`voxel_budget` instead (no draw: ``seed``, ``generator`` and
       ``ground_share`` are not used).

    ``finite=True``: the caller guarantees that every value is finite (a scan validated by
    :func:`eliot_lo.odometry.base.as_scan`); step 1 is skipped.

    A 3-column input gets a zero intensity column; extra columns beyond 4 are dropped.
    The draw uses ``generator``, else ``np.random.default_rng(seed)``. Raises
    :class:`EliotError` for a malformed array, an empty scan (0 points), or when no point is
    left after steps 1-2 (the message says whether all were NaN/Inf or cropped).
    """
    is_torch = isinstance(points, torch.Tensor)
    device = points.device if is_torch else None
    arr = points.detach().cpu().numpy() if is_torch else np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise EliotError(f"a scan must be an (N, 4) array of x, y, z, intensity; got {arr.shape}")
    if num_points < 1:
        raise EliotError(f"num_points must be >= 1, got {num_points}")
    if len(arr) == 0:
        raise EliotError("empty scan (0 points)")
    arr = arr[:, :4]
    if not np.issubdtype(arr.dtype, np.floating):
        arr = arr.astype(np.float32)
    if finite:
        keep = np.ones(len(arr), dtype=bool)
    else:
        ok = np.isfinite(arr)
        # the row-wise test is slow on (N, 4); most scans are entirely finite
        keep = np.ones(len(arr), dtype=bool) if ok.all() else ok.all(axis=1)
    n_finite = int(keep.sum())
    if budget == "voxel" and arr.dtype == np.float32 and n_finite == len(arr) and kernels.enabled():  # one pass
        rows, key, n_in = kernels.voxel_first(arr[:, :3], min_range, max_range, voxel_size)
        if n_in == 0:
            raise EliotError(_emptied(len(arr), n_finite))
        _check_voxel_size(voxel_size)
        if len(rows) == 0:
            raise EliotError(ALL_AT_ORIGIN)
        out = _budget_rows(arr, rows, key, num_points)
        return torch.from_numpy(out).to(device) if is_torch else out
    if min_range is not None or max_range is not None:
        keep &= range_mask(arr[:, :3].astype(np.float32, copy=False), min_range, max_range, squared=True)
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        raise EliotError(_emptied(len(arr), n_finite))
    if budget == "voxel":
        out = voxel_budget(arr[idx], num_points, voxel_size)
        return torch.from_numpy(out).to(device) if is_torch else out
    if budget != "random":
        raise EliotError(f"unknown point budget {budget!r} ('random' or 'voxel')")
    rng = generator if generator is not None else np.random.default_rng(seed)
    if len(idx) >= num_points and ground_share is not None:
        low = arr[idx, 2] < ground_z
        ground, above = idx[low], idx[~low]
        n_above = min(len(above), num_points - min(len(ground), int(round(ground_share * num_points))))
        pick = [above[rng.choice(len(above), n_above, replace=False)],
                ground[rng.choice(len(ground), num_points - n_above, replace=False)]]  # fmt: skip
        idx = np.sort(np.concatenate(pick))
    elif len(idx) >= num_points:
        idx = idx[np.sort(rng.choice(len(idx), num_points, replace=False))]
    else:
        idx = np.concatenate([idx, idx[rng.integers(0, len(idx), num_points - len(idx))]])
    out = np.zeros((num_points, 4), dtype=np.float32)
    out[:, : arr.shape[1]] = arr[idx]
    if is_torch:
        return torch.from_numpy(out).to(device)
    return out


def voxel_budget(points: np.ndarray, num_points: int, voxel_size: float) -> np.ndarray:
    """``(N, 3 | 4)`` finite points -> ``(num_points, 4)`` float32: one point per occupied
    cube of ``voxel_size`` metres (see the module docstring).

    Each point falls in the cube ``floor(xyz / voxel_size)`` (float64, as KISS-ICP's
    ``PointToVoxel``), and each occupied cube keeps its first point in the input's order
    (KISS-ICP's ``VoxelDownsample``: measured points, not means, and for a scan in its
    sensor order, the same points every run). With more cubes than ``num_points``, the
    ``num_points`` cubes of the smallest hash of their grid coordinates are kept; with fewer,
    all are kept and repeated in order to fill the budget. Rows are sorted by cube. Points
    at exactly (0, 0, 0) are left out: drivers that keep every beam and column of an
    organised cloud write it for a missing return.
    A ``(N, 3)`` input (no intensity: zeros) takes KISS-ICP's C++ voxel grid when the
    ``kiss_icp`` package is installed (~4x faster, the same points).
    """
    _check_voxel_size(voxel_size)
    at_origin = np.einsum("ij,ij->i", points[:, :3], points[:, :3]) == 0  # flat, not row-wise
    if at_origin.any():  # (0, 0, 0): the no-return marker of organised clouds
        points = points[~at_origin]
        if len(points) == 0:
            raise EliotError(ALL_AT_ORIGIN)
    grid = _kiss_voxel_grid() if points.shape[1] == 3 else None
    if grid is not None:
        xyz = grid(np.ascontiguousarray(points, dtype=np.float64), float(voxel_size))
        rows, key = None, voxel_keys(xyz, voxel_size)
    else:
        keys = voxel_keys(points[:, :3].astype(np.float64), voxel_size)
        order = np.argsort(keys, kind="stable")
        ks = keys[order]
        first = np.flatnonzero(np.concatenate([[True], ks[1:] != ks[:-1]]))
        rows, key = order[first], ks[first]  # the first point of each cube, and its key
    if rows is None:
        out = np.zeros((num_points, 4), dtype=np.float32)
        out[:, :3] = xyz[_pick(key, num_points)]
        return out
    return _budget_rows(points, rows, key, num_points)


ALL_AT_ORIGIN = "empty scan after preprocessing (every point at the origin: no returns)"


def _emptied(n_in: int, n_finite: int) -> str:
    """The message for a scan of ``n_in`` points that the finite filter and the crop emptied."""
    why = "all are NaN/Inf" if n_finite == 0 else "none within the range crop"
    return f"empty scan after preprocessing ({n_in} points in, {why})"


def _check_voxel_size(voxel_size: float) -> None:
    if voxel_size <= 0:
        raise EliotError(f"voxel_size must be > 0, got {voxel_size}")


def _pick(key: np.ndarray, num_points: int) -> np.ndarray:
    """Which of the occupied cubes ``key`` fill the budget, in key order (see
    :func:`voxel_budget`) -> ``(num_points,)`` positions into ``key``."""
    if len(key) > num_points:
        pick = np.argpartition(_mix64(key), num_points - 1)[:num_points]
    else:
        pick = np.arange(len(key))
    pick = pick[np.argsort(key[pick])]
    if len(pick) < num_points:
        pick = pick[np.arange(num_points) % len(pick)]
    return pick


def _budget_rows(points: np.ndarray, rows: np.ndarray, key: np.ndarray, num_points: int) -> np.ndarray:
    """The budget of the first points ``points[rows]`` of the cubes ``key`` -> ``(num_points, 4)``."""
    out = np.zeros((num_points, 4), dtype=np.float32)
    out[:, : min(4, points.shape[1])] = points[rows[_pick(key, num_points)], :4]
    return out


def _mix64(key: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijective, well-mixed uint64 hash of each key."""
    h = key.astype(np.uint64)
    with np.errstate(over="ignore"):
        h = (h ^ (h >> np.uint64(30))) * _M1
        h = (h ^ (h >> np.uint64(27))) * _M2
        return h ^ (h >> np.uint64(31))


@functools.cache
def _kiss_voxel_grid():
    """``(xyz (N, 3) float64, voxel_size) -> first points (M, 3)`` by KISS-ICP's C++ voxel
    grid, or None without the ``kiss_icp`` package."""
    try:
        from kiss_icp.pybind import kiss_icp_pybind as kp
    except ImportError:  # pragma: no cover - kiss_icp is in the default install
        return None

    def grid(xyz: np.ndarray, voxel_size: float) -> np.ndarray:
        return np.asarray(kp._voxel_down_sample(kp._Vector3dVector(xyz), voxel_size))

    return grid


def budget_options(inp) -> dict:
    """:func:`prepare_scan`'s budget settings from a model's ``InputConfig``."""
    return {"ground_share": inp.ground_share, "ground_z": inp.ground_z, "budget": inp.budget,
            "voxel_size": inp.voxel_size}
