"""The CPU presets (models ``small`` / ``small_flow``, training ``sim_cpu`` / ``sim_cpu_flow``)
and the default weights shipped with them."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import torch
import yaml

from eliot_lo.core.geometry import dual_quat_to_matrix, is_se3, make_se3
from eliot_lo.model.config import list_presets, load_model_config
from eliot_lo.model.eliot import build_model
from eliot_lo.model.preprocess import budget_options, prepare_scan
from eliot_lo.model.serialization import load_weights, read_config
from eliot_lo.train.config import load_experiment_config

SMALL = Path(str(resources.files("eliot_lo.model").joinpath("presets", "small.yaml")))
SIM_CPU = Path(str(resources.files("eliot_lo.train").joinpath("presets", "sim_cpu.yaml")))


def _small_ref() -> str | Path:
    """``small`` by name once model presets are discovered by file, else by path."""
    return "small" if "small" in list_presets() else SMALL


def test_small_preset_builds_and_gives_unit_dual_quaternions(rng):
    cfg = load_model_config(_small_ref())
    assert cfg.name == "small"
    assert cfg.set_abstraction.n_key <= cfg.input.num_points
    model = build_model(cfg).eval()
    cloud = torch.from_numpy(rng.uniform(-20, 20, (1024, 4)).astype(np.float32))
    moved = cloud.clone()
    moved[:, 0] += 0.5
    perm = torch.from_numpy(rng.permutation(1024))
    with torch.inference_mode():  # the same pair twice, the second with its points reordered
        dq = model(torch.stack([cloud, cloud[perm]]), torch.stack([moved, moved[perm]]))["dq"]
    assert dq.shape == (2, 8) and torch.isfinite(dq).all()
    torch.testing.assert_close(dq[:, :4].norm(dim=-1), torch.ones(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(dq[0], dq[1], atol=1e-5, rtol=0)


def test_sim_cpu_training_preset_validates_with_the_small_model():
    raw = yaml.safe_load(SIM_CPU.read_text())
    assert raw["model"] == "small"
    if "small" not in list_presets():  # until model presets are discovered by file name
        raw["model"] = str(SMALL)
    cfg = load_experiment_config(raw)
    assert cfg.model == load_model_config(SMALL)
    assert cfg.data.train_sequences == ["00", "01", "02", "03", "04", "05", "06"]
    assert cfg.data.val_sequences == ["07"]
    assert min(cfg.val.segment_lengths) <= 100.0  # 300 frames of 07 are ~200 m


def test_sim_cpu_flow_training_preset_validates_with_the_small_flow_model():
    cfg = load_experiment_config("sim_cpu_flow")
    assert cfg.model == load_model_config("small_flow")
    assert cfg.model.irfe.mode == "knn" and cfg.model.head.kind == "plane"
    assert cfg.loss.w_corr > 0 and "07" not in cfg.data.train_sequences


def test_shipped_weights_are_the_small_c2f_model_and_register_two_simulated_scans(shipped):
    from eliot_lo.sim import SequenceSimulator

    cfg = read_config(shipped)
    assert cfg == load_model_config("small_c2f")
    assert shipped.stat().st_size < 8 * 2**20
    model = load_weights(shipped)
    # 1 m straight ahead along +x
    T_world_lidar = np.stack([make_se3(t=[k * 1.0, 0.0, 0.0]) for k in range(2)])
    sim = SequenceSimulator(T_world_lidar, np.array([0.0, 0.1]), azimuth_bins=1024, seed=0)
    scans = [prepare_scan(sim.scan(k).points[:, :3], cfg.input.num_points, max_range=cfg.input.max_range,
                          min_range=cfg.input.min_range, **budget_options(cfg.input)) for k in range(2)]
    p, q = (torch.from_numpy(s[:, :3].copy())[None] for s in scans)
    with torch.inference_mode():
        dq = model(p, q)["dq"][0].double().numpy()
    T_p_q = dual_quat_to_matrix(dq)
    assert np.isfinite(T_p_q).all() and is_se3(T_p_q, atol=1e-5)
    t = T_p_q[:3, 3]
    assert abs(t[0] - 1.0) < 0.15 and abs(t[1]) < 0.15 and abs(t[2]) < 0.1, t


def test_the_eliot_method_runs_the_shipped_tensors_with_another_keypoint_count(shipped, tmp_path):
    """``keypoints``: the file's tensors in a network with that ``n_key`` (None: the file's
    own, the 1024 of ``small_c2f``); a count the config refuses is an error naming the file."""
    import pytest

    from eliot_lo.errors import EliotError
    from eliot_lo.odometry.learned import EliotConfig, EliotPredictor

    own = EliotPredictor(EliotConfig(weights=shipped))
    assert own.model.config.set_abstraction.n_key == read_config(shipped).set_abstraction.n_key == 1024
    fewer = EliotPredictor(EliotConfig(weights=shipped, keypoints=512))
    assert fewer.model.config.set_abstraction.n_key == 512 and fewer.model.sa.n_key == 512
    assert fewer.config()["model"]["set_abstraction"]["n_key"] == 512  # what results folders record
    a, b = own.model.state_dict(), fewer.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    rng = np.random.default_rng(0)
    scan = np.c_[rng.uniform(-20, 20, (6000, 2)), rng.uniform(-1.5, 2, 6000)]
    feat = fewer.encode([fewer.prepare(scan)])
    assert feat.xyz.shape[1] == 512
    with pytest.raises(EliotError) as err:
        EliotPredictor(EliotConfig(weights=shipped, keypoints=8))  # below the decoder queries
    assert str(shipped) in str(err.value) and "keypoints 8" in str(err.value)


def test_the_hybrids_run_the_network_at_the_trained_keypoint_count(shipped):
    """eliot_gicp and eliot_kiss take the network's motion only as their registration's start:
    their default is the 512 keypoints the shipped tensors were trained with (their measured
    figures), the eliot method's the file's own 1024."""
    from eliot_lo.odometry import default_settings, make_estimator

    assert default_settings("eliot")["keypoints"] is None
    assert default_settings("eliot_gicp")["keypoints"] == default_settings("eliot_kiss")["keypoints"] == 512
    est = make_estimator("eliot_gicp", weights=shipped)
    assert est.net.model.config.set_abstraction.n_key == 512
    assert make_estimator("eliot", weights=shipped).net.model.config.set_abstraction.n_key == 1024
