"""Shared fixtures: the real KITTI ground truth and the ELiOT weights shipped with the package,
and small random data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="session")
def kitti_gt_root() -> Path:
    """The package's folder of real KITTI ground truth (poses/, times/, calib/ of 00-10)."""
    from eliot_lo.sim.trajectory import KITTI_GT_PACKAGE_DATA

    assert (KITTI_GT_PACKAGE_DATA / "poses" / "00.txt").is_file(), "KITTI ground truth missing from the package"
    return KITTI_GT_PACKAGE_DATA


@pytest.fixture(scope="session")
def shipped() -> Path:
    """The package's default weights; a missing file is a packaging failure, not a skip."""
    from eliot_lo.odometry.learned import shipped_weights

    path = shipped_weights()
    assert path is not None, "the shipped ELiOT weights are missing from the package"
    return path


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


@pytest.fixture(scope="session")
def weights(tmp_path_factory) -> Path:
    """A randomly initialised (seeded) ``tiny`` ELiOT saved as weights, for the learned
    methods' plumbing (``_helpers_odometry.tiny_weights``)."""
    from _helpers_odometry import tiny_weights

    return tiny_weights(tmp_path_factory.mktemp("w") / "tiny.safetensors")
