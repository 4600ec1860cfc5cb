"""Scan preprocessing before the network: finite filter, range crop, fixed point budget.

The network sees exactly ``num_points`` points per scan (``ModelConfig.input.num_points``),
which makes batches dense and bounds the cost of FPS on 120k-point scans.
"""

from __future__ import annotations

import numpy as np
import torch

from eliot_lo.core.geometry import range_mask
from eliot_lo.errors import EliotError

__all__ = ["budget_options", "prepare_scan"]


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
       there are fewer, and ground points fill what is left).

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
    finite = np.isfinite(arr)
    # the row-wise test is slow on (N, 4); most scans are entirely finite
    keep = np.ones(len(arr), dtype=bool) if finite.all() else finite.all(axis=1)
    n_finite = int(keep.sum())
    if min_range is not None or max_range is not None:
        keep &= range_mask(arr[:, :3].astype(np.float32, copy=False), min_range, max_range, squared=True)
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        why = "all are NaN/Inf" if n_finite == 0 else "none within the range crop"
        raise EliotError(f"empty scan after preprocessing ({len(arr)} points in, {why})")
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


def budget_options(inp) -> dict:
    """:func:`prepare_scan`'s budget settings from a model's ``InputConfig`` (ground share)."""
    return {"ground_share": inp.ground_share, "ground_z": inp.ground_z}
