"""Shared pieces of the odometry tests: tiny ELiOT weights and a short simulated KITTI-layout
sequence (the drives of the test street are ``_helpers_street.street_drive``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


def pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``inv(A) @ B``: how far pose ``B`` is from ``A``."""
    from eliot_lo.core.geometry import inverse, rotation_angle

    E = inverse(A) @ B
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E)))


def tiny_weights(path: Path, **overrides) -> Path:
    """Save a randomly initialised ``tiny`` ELiOT (seeded) to ``path``."""
    import torch

    from eliot_lo.model import build_model
    from eliot_lo.model.config import load_model_config
    from eliot_lo.model.serialization import save_weights

    cfg = load_model_config("tiny", **overrides)
    torch.manual_seed(0)
    return save_weights(build_model(cfg), cfg, path)


#: the simulated stretch: KITTI 09 frames 1364-1441 (78 scans, 112 m of path, ~1.45 m a frame)
SIM_SEQUENCE, SIM_FRAMES = "09", "1364:1442"


@pytest.fixture(scope="session")
def sim_root(tmp_path_factory, kitti_gt_root):
    """A KITTI-layout root with sequence 09: the stretch above simulated (HDL-64, 512 azimuth
    bins) in an urban street all along (the stretch is shorter than the first zone, and the
    simulator's "fast driving is an open road" rule is off: this car drives ~14.5 m/s)."""
    from eliot_lo.sim import WorldConfig, load_trajectory, simulate_sequence

    root = tmp_path_factory.mktemp("sim")
    T, t = load_trajectory(SIM_SEQUENCE, frames=SIM_FRAMES)
    world = WorldConfig(first_zone="urban", highway_speed=None)
    simulate_sequence(root, SIM_SEQUENCE, T, t, azimuth_bins=512, seed=0, world=world)
    return root
