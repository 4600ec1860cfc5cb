"""The ELiOT network (PyTorch), its typed config and presets.

Typical use::

    from eliot_lo.model import build_model, load_model_config
    cfg = load_model_config("kitti")          # Table I; "tiny" for CPU demos
    model = build_model(cfg).eval()
    out = model(points_p, points_q)            # [B, N, 4] each -> out["dq"] [B, 8] = T_P_Q
"""

from eliot_lo.model.config import ModelConfig, load_model_config
from eliot_lo.model.eliot import (
    CorrespondenceELiOT,
    ELiOT,
    PairNetwork,
    ScanFeatures,
    build_model,
    pair_autocast,
    with_keypoints,
)

__all__ = [
    "CorrespondenceELiOT",
    "ELiOT",
    "PairNetwork",
    "ModelConfig",
    "ScanFeatures",
    "build_model",
    "with_keypoints",
    "load_model_config",
    "pair_autocast",
]
