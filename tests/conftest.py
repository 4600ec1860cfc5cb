"""Shared fixtures: the real KITTI ground truth in ../shared/data, and small random data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
KITTI_GT = REPO.parent / "shared" / "data" / "kitti_odometry"


@pytest.fixture(scope="session")
def kitti_gt_root() -> Path:
    """Folder with the real KITTI ground truth (poses/, times/, calib/); skips when absent."""
    if not (KITTI_GT / "poses" / "00.txt").is_file():
        pytest.skip(f"real KITTI ground truth not found at {KITTI_GT}")
    return KITTI_GT


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True, scope="session")
def _single_torch_thread():
    """One intra-op (and one ray-casting) thread per test process: the suite runs a process
    per core, so CPU tests stay fast and repeatable on 2 cores."""
    from eliot_lo.sim.raycast import set_default_threads

    set_default_threads(1)
    try:
        import torch
    except ImportError:  # pragma: no cover
        yield
        set_default_threads(None)
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
    set_default_threads(None)
