"""ELiOT weights as ``.safetensors`` with the model config in the file's metadata.

No pickle is involved either way: ``save_weights`` writes the state dict (parameters and
buffers, including the Fourier matrices and batch-norm statistics) and, in the metadata
key ``eliot_config``, the :class:`ModelConfig` as JSON; ``load_weights`` rebuilds the model
from that config and loads the tensors strictly. The file is written to a temporary name
and renamed, so a crash never leaves a half-written checkpoint.

Weights that would load and then crash inference are refused at load (:class:`EliotError`
naming the file): a tensor with NaN / Inf values, or a size setting of the config (any
integer: point budget, keypoints, queries, widths, neighbours) above :data:`MAX_SIZE`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from pydantic import ValidationError

from eliot_lo.errors import EliotError
from eliot_lo.io.atomic import current_umask
from eliot_lo.model.config import ModelConfig
from eliot_lo.model.eliot import ELiOT, build_model

__all__ = ["save_weights", "load_weights", "read_config", "FORMAT"]

FORMAT = "eliot-lo/weights-v1"
#: the largest integer setting a weights file may carry (points, keypoints, widths, ...):
#: 2**20, far above any preset (the kitti one's largest is 8192) and far below what
#: would try to allocate terabytes
MAX_SIZE = 2**20


def _oversized(value, where: str = ""):
    """``(setting, value)`` of the first integer in a config dump above :data:`MAX_SIZE`."""
    if isinstance(value, dict):
        items = ((f"{where}.{k}" if where else str(k), v) for k, v in value.items())
    elif isinstance(value, list):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(value))
    else:
        return (where, value) if isinstance(value, int) and not isinstance(value, bool) and value > MAX_SIZE else None
    return next((found for key, v in items if (found := _oversized(v, key)) is not None), None)


def save_weights(model: ELiOT, cfg: ModelConfig | None, path: str | Path) -> Path:
    """Write ``model``'s weights and ``cfg`` (default: ``model.config``) to ``path``."""
    from safetensors.torch import save_file

    cfg = cfg if cfg is not None else model.config
    if cfg is None:
        raise EliotError("save_weights needs the model's ModelConfig")
    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format": FORMAT, "eliot_config": cfg.model_dump_json()}
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_file(state, str(tmp), metadata=meta)
        os.chmod(tmp, 0o666 & ~current_umask())  # safetensors creates 0600 files
        os.replace(tmp, path)
    except Exception as exc:  # OSError, or safetensors' own error type for an unwritable file
        text = str(exc).strip()
        reason = getattr(exc, "strerror", None) or (text.splitlines()[0] if text else type(exc).__name__)
        raise EliotError(f"cannot write weights ({reason})", path=path) from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
    return path


def read_config(path: str | Path) -> ModelConfig:
    """The :class:`ModelConfig` stored in an ELiOT ``.safetensors`` file."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise EliotError("no such weights file", path=path)
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types for bad headers
        raise EliotError(f"not a safetensors file ({exc})", path=path) from None
    if "eliot_config" not in meta:
        raise EliotError("safetensors file has no ELiOT model config in its metadata", path=path)
    try:
        data = json.loads(meta["eliot_config"])
    except ValueError as exc:
        raise EliotError(f"model config in the metadata is not JSON ({exc})", path=path) from None
    try:
        cfg = ModelConfig.model_validate(data)
    except ValidationError as exc:
        msgs = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'config'}: {e['msg']}" for e in exc.errors()
        )
        raise EliotError(f"invalid model config in the metadata: {msgs}", path=path) from None
    big = _oversized(cfg.model_dump())
    if big is not None:
        raise EliotError(f"model config in the metadata: {big[0]} = {big[1]} is above {MAX_SIZE}", path=path)
    return cfg


def load_weights(path: str | Path, map_location: str | torch.device = "cpu") -> ELiOT:
    """Rebuild the ELiOT stored in ``path`` (eval mode, on ``map_location``)."""
    from safetensors.torch import load_file

    path = Path(path)
    cfg = read_config(path)
    state = load_file(str(path), device="cpu")
    model = build_model(cfg)
    state = model.upgrade_state(dict(state))
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [k for k in expected if k in state and state[k].shape != expected[k].shape]
    if missing or unexpected or wrong:
        parts = []
        if wrong:
            k = wrong[0]
            parts.append(
                f"{len(wrong)} shape mismatch(es), e.g. {k}: file {list(state[k].shape)} vs "
                f"config {list(expected[k].shape)}"
            )
        if missing:
            parts.append(f"{len(missing)} missing tensor(s), e.g. {missing[0]}")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected tensor(s), e.g. {unexpected[0]}")
        raise EliotError("weights do not match the model config: " + "; ".join(parts), path=path)
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise EliotError(f"{len(bad)} tensor(s) with NaN / Inf values, e.g. {bad[0]}", path=path)
    model.load_state_dict(state, strict=True)
    return model.to(map_location).eval()
