"""The one config loader (eliot_lo.io.config: files, presets, ``extends:``) and the one range
crop (eliot_lo.core.geometry.range_mask)."""

from __future__ import annotations

import numpy as np
import pytest

from eliot_lo.core.geometry import range_mask
from eliot_lo.errors import EliotError
from eliot_lo.io.config import deep_merge
from eliot_lo.model.config import ModelConfig, load_model_config
from eliot_lo.odometry.registry import load_method_options
from eliot_lo.train.config import load_experiment_config

# small_pc.yaml as written out in full before it was `extends: small`
SMALL_PC_FULL = """
name: small_pc
seed: 0
input: {num_points: 4096, max_range: 30.0, point_order: hash}
set_abstraction:
  {n_key: 512, radii: [1.0, 2.0], nsample: [16, 16], mlp: [[16, 16, 32], [16, 16, 32]], q_centres: p_keypoints}
pos_encoding: {kind: nerf, bounds_min: [-30.0, -30.0, -5.0], bounds_max: [30.0, 30.0, 5.0]}
transformer:
  {enc_layers: 1, enc_dim: 96, enc_heads: 4, enc_ffn: 192, enc_dropout: 0.0,
   dec_layers: 1, dec_dim: 96, dec_heads: 4, dec_ffn: 192, dec_dropout: 0.0, dec_n_query: 256}
head: {pn: [96, 128, 256], fc: [256, 128, 64, 8]}
"""


def test_small_pc_extends_small_and_is_unchanged(tmp_path):
    full = tmp_path / "small_pc_full.yaml"
    full.write_text(SMALL_PC_FULL)
    assert load_model_config("small_pc") == load_model_config(full)
    assert load_model_config("small_pc").set_abstraction.q_centres == "p_keypoints"


def test_model_config_extends_a_preset_and_a_relative_file(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("extends: tiny\nname: base\nset_abstraction: {n_key: 64}\n")
    (tmp_path / "sub").mkdir()
    child = tmp_path / "sub" / "child.yaml"
    child.write_text("extends: ../base.yaml\nname: child\ntransformer: {dec_n_query: 32}\n")
    cfg = load_model_config(child)
    tiny = load_model_config("tiny")
    assert cfg.name == "child" and cfg.set_abstraction.n_key == 64 and cfg.transformer.dec_n_query == 32
    assert cfg.set_abstraction.radii == tiny.set_abstraction.radii  # merged, not replaced
    assert cfg.transformer.enc_dim == tiny.transformer.enc_dim and cfg.head == tiny.head
    # a training config's model section accepts the file too
    exp = load_experiment_config("tiny", [f"model={child}"])
    assert exp.model == cfg


@pytest.mark.parametrize("loader", [load_model_config, load_experiment_config, load_method_options])
def test_extends_cycle_is_a_one_line_error_naming_the_file(tmp_path, loader):
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("extends: b.yaml\nname: a\n")
    b.write_text("extends: a.yaml\n")
    with pytest.raises(EliotError, match="circular 'extends'") as err:
        loader(a)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(str(a.resolve()))


def test_extends_errors_name_the_extending_file_and_line(tmp_path):
    child = tmp_path / "child.yaml"
    child.write_text("extends: nope.yaml\nname: x\n")
    with pytest.raises(EliotError, match=r"extends: 'nope.yaml': model config not found") as err:
        load_model_config(child)
    assert str(err.value).startswith(str(child))
    child.write_text("extends: parent.yaml\n")
    bad_parents = {"name: p\ninput: {num_points: [\n": r"parent\.yaml:\d+: invalid YAML",
                   "- 1\n": r"parent\.yaml: a model config must be a mapping"}
    for text, needle in bad_parents.items():
        (tmp_path / "parent.yaml").write_text(text)
        with pytest.raises(EliotError, match=needle):
            load_model_config(child)


def test_method_options_extend_a_file(tmp_path):
    (tmp_path / "base.json").write_text('{"gicp": {"num_threads": 2, "max_range": 50}}')
    child = tmp_path / "child.yaml"
    child.write_text("extends: base.json\ngicp: {max_range: 40}\n")
    assert load_method_options(child) == {"gicp": {"num_threads": 2, "max_range": 40}}
    with pytest.raises(EliotError, match="config file not found"):
        load_method_options(tmp_path / "none.yaml")


def test_model_overrides_still_merge_into_sections():
    cfg = load_model_config("tiny", input={"num_points": 512})
    assert cfg.input.num_points == 512 and cfg.input.point_order == "hash"
    assert load_model_config(cfg) == cfg and isinstance(cfg, ModelConfig)


def test_deep_merge_restart_and_no_mutation():
    base = {"a": {"x": 1, "y": [1, 2]}, "m": {"preset": "tiny", "k": 1}}
    out = deep_merge(base, {"a": {"y": [3]}, "m": {"preset": "small"}}, restart="preset")
    assert out == {"a": {"x": 1, "y": [3]}, "m": {"preset": "small"}}
    assert base == {"a": {"x": 1, "y": [1, 2]}, "m": {"preset": "tiny", "k": 1}}
    assert deep_merge(base, {"m": {"preset": "small"}})["m"] == {"preset": "small", "k": 1}


@pytest.mark.parametrize("squared", [False, True])
def test_range_mask_keeps_both_bounds(squared):
    xyz = np.array([[0.5, 0, 0], [1, 0, 0], [0, 3, 4], [0, 0, 10], [10.5, 0, 0], [np.nan, 0, 0]])
    for dtype in (np.float32, np.float64):
        pts = xyz.astype(dtype)
        keep = range_mask(pts, 1.0, 10.0, squared=squared)
        assert keep.tolist() == [False, True, True, True, False, False]
        assert range_mask(pts, None, 10.0, squared=squared).tolist() == [True, True, True, True, False, False]
        assert range_mask(pts, 1.0, None, squared=squared).tolist() == [False, True, True, True, True, False]
        assert range_mask(pts, squared=squared).all()  # no bound: nothing dropped, NaN too
        assert range_mask(pts[:0], 1.0, 10.0, squared=squared).shape == (0,)


def test_the_three_crops_agree_with_range_mask(rng):
    from eliot_lo.model.preprocess import prepare_scan
    from eliot_lo.odometry.classic import crop_range
    from eliot_lo.train.data import ScanPreprocessor

    pts = rng.normal(0, 15, (2000, 4)).astype(np.float32)
    keep = range_mask(pts[:, :3], 2.0, 20.0)
    np.testing.assert_array_equal(crop_range(pts, 2.0, 20.0), pts[keep])
    np.testing.assert_array_equal(ScanPreprocessor(2.0, 20.0)(pts), pts[keep])
    kept = pts[range_mask(pts[:, :3], 2.0, 20.0, squared=True)]
    np.testing.assert_array_equal(prepare_scan(pts, len(kept), min_range=2.0, max_range=20.0), kept)
    assert crop_range(pts) is pts  # no crop: the array itself
