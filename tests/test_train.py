"""Training data path: config, augmentation algebra, pair dataset, cache, samplers."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from _helpers_train import make_sequence
from eliot_lo.core.geometry import (
    axis_angle_to_matrix,
    dual_quat_to_matrix,
    inverse,
    make_se3,
    transform_points,
)
from eliot_lo.errors import EliotError
from eliot_lo.io.factory import open_sequences
from eliot_lo.train.augment import (
    PairAugmenter, mirror_pair, perturb_p, perturb_q, point_noise, random_rigid_motion, remount_pair, yaw_pair,
)
from eliot_lo.train.config import AugmentConfig, OptimConfig, load_experiment_config
from eliot_lo.train.data import (
    EpochSampler,
    PairDataset,
    ResumableDataLoader,
    ScanCache,
    ScanPreprocessor,
    ShardSampler,
    build_datasets,
    collate_pairs,
)
from eliot_lo.train.module import lr_factor


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("kitti")
    make_sequence(r, "00", 12, seed=0, points_per_scan=1500)
    make_sequence(r, "01", 8, seed=1, points_per_scan=1500)
    return r


def _cfg(tmp_path, *extra):
    return load_experiment_config(
        "tiny", ["data.train_sequences=[0]", "data.val_sequences=[1]", "data.num_points=256",
                 f"data.cache_dir={tmp_path / 'cache'}", *extra]
    )


# --------------------------------------------------------------------------- config


def test_presets_load_and_resolve():
    kitti = load_experiment_config("kitti")
    assert kitti.data.train_sequences == ["00", "01", "02", "03", "04", "05", "06"]
    assert kitti.data.val_sequences == ["07", "08", "09", "10"]
    assert kitti.model.set_abstraction.n_key == 1024  # Table I
    assert kitti.num_points == kitti.model.input.num_points
    sim = load_experiment_config("sim")
    assert sim.name == "sim" and sim.data.val_sequences == kitti.data.val_sequences
    tiny = load_experiment_config("tiny")
    assert tiny.model.name == "tiny" and tiny.num_points == 1024


def test_overrides_and_model_section(tmp_path):
    cfg = load_experiment_config("tiny", ["optim.lr=3e-4", "data.frame_skips=[2,1,2]", "model.transformer.enc_layers=2"])
    assert cfg.optim.lr == 3e-4 and cfg.data.frame_skips == [1, 2]
    assert cfg.model.transformer.enc_layers == 2 and cfg.model.name == "tiny"
    f = tmp_path / "exp.yaml"
    f.write_text("extends: tiny\nname: mine\ntrainer: {batch_size: 2}\n")
    mine = load_experiment_config(f)
    assert mine.name == "mine" and mine.trainer.batch_size == 2 and mine.model.name == "tiny"
    assert load_experiment_config(mine.to_dict()).to_dict() == mine.to_dict()


@pytest.mark.parametrize(
    "text, needle",
    [("trainer: {batch_size: 0}\n", "trainer.batch_size"), ("data: [\n", "invalid YAML"),
     ("data: {bogus: 1}\n", "data.bogus")],
)
def test_bad_config_names_the_file(tmp_path, text, needle):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(EliotError) as err:
        load_experiment_config(f)
    assert str(f) in str(err.value) and needle in str(err.value)
    with pytest.raises(EliotError, match="not of the form"):
        load_experiment_config("tiny", ["optim.lr"])
    with pytest.raises(EliotError, match="invalid override 'trainer.batch_size=0'"):
        load_experiment_config("tiny", ["trainer.batch_size=0"])


def test_lr_schedule_warmup_then_cosine():
    o = OptimConfig(lr=1.0, warmup_steps=10, warmup_start_factor=0.1, min_lr_ratio=0.0)
    assert lr_factor(0, o, 110) == pytest.approx(0.1)
    assert lr_factor(5, o, 110) == pytest.approx(0.55)
    assert lr_factor(10, o, 110) == pytest.approx(1.0)
    assert lr_factor(60, o, 110) == pytest.approx(0.5)
    assert lr_factor(110, o, 110) == pytest.approx(0.0, abs=1e-12)
    assert lr_factor(500, o, 110) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- augmentation


def _pair(rng, n=200):
    T_p_q = make_se3(axis_angle_to_matrix(rng.normal(size=3) * 0.1), rng.normal(size=3))
    q = np.c_[rng.normal(size=(n, 3)) * 10, rng.uniform(size=n)].astype(np.float32)
    p = transform_points(T_p_q, q)  # the same world points seen from P
    return p, q, T_p_q


def test_perturbations_keep_label_consistent(rng):
    p, q, T = _pair(rng)
    T_pert = random_rigid_motion(rng, np.deg2rad(20), 2.0)
    q2, T2 = perturb_q(q, T, T_pert)
    np.testing.assert_allclose(T2, T @ inverse(T_pert))
    np.testing.assert_allclose(transform_points(T2, q2)[:, :3], p[:, :3], atol=1e-4)  # T_P_Q' q' = p
    p2, T3 = perturb_p(p, T, T_pert)
    np.testing.assert_allclose(transform_points(T3, q)[:, :3], p2[:, :3], atol=1e-4)
    p4, q4, T4 = yaw_pair(p, q, T, 1.2)
    np.testing.assert_allclose(transform_points(T4, q4)[:, :3], p4[:, :3], atol=1e-4)
    np.testing.assert_array_equal(q4[:, 3], q[:, 3])  # intensity kept
    # a wrong update (the inverse) would not match the points
    assert not np.allclose(transform_points(T @ T_pert, q2)[:, :3], p[:, :3], atol=1e-2)
    S = random_rigid_motion(rng, np.deg2rad(3), 0.6)  # another sensor mount
    p5, q5, T5 = remount_pair(p, q, T, S)
    np.testing.assert_allclose(transform_points(T5, q5)[:, :3], p5[:, :3], atol=1e-4)
    assert not np.allclose(T5, T, atol=1e-3)


def test_mirror_is_a_proper_motion_of_the_mirrored_pair(rng):
    p, q, T = _pair(rng)
    p6, q6, T6 = mirror_pair(p, q, T)
    np.testing.assert_allclose(transform_points(T6, q6)[:, :3], p6[:, :3], atol=1e-4)
    np.testing.assert_allclose(np.linalg.det(T6[:3, :3]), 1.0, atol=1e-9)  # a rotation, not a reflection
    np.testing.assert_array_equal(p6[:, [0, 2, 3]], p[:, [0, 2, 3]])
    np.testing.assert_array_equal(p6[:, 1], -p[:, 1])
    # a left turn becomes a right turn of the same size; forward motion is kept
    yaw = lambda M: np.arctan2(M[1, 0], M[0, 0])  # noqa: E731
    assert yaw(T6) == pytest.approx(-yaw(T)) and T6[0, 3] == pytest.approx(T[0, 3])
    assert T6[1, 3] == pytest.approx(-T[1, 3])
    cfg = AugmentConfig(point_noise_std=0.0, perturb_prob=0.0, mirror_prob=1.0)
    a = PairAugmenter(cfg)(p, q, T, np.random.default_rng(0))
    np.testing.assert_allclose(a[2], T6)


def test_augmenter_consistent_and_seeded(rng):
    p, q, T = _pair(rng)
    cfg = AugmentConfig(point_noise_std=0.0, perturb_prob=1.0, perturb_cloud="either", yaw_prob=1.0)
    aug = PairAugmenter(cfg)
    for seed in range(6):
        p2, q2, T2 = aug(p, q, T, np.random.default_rng(seed))
        np.testing.assert_allclose(transform_points(T2, q2)[:, :3], p2[:, :3], atol=1e-3)
    a = aug(p, q, T, np.random.default_rng((0, 3, 7)))
    b = aug(p, q, T, np.random.default_rng((0, 3, 7)))
    np.testing.assert_array_equal(a[1], b[1])
    noisy = point_noise(p, 0.05, 0.08, np.random.default_rng(0))
    d = noisy[:, :3] - p[:, :3]
    assert 0.03 < d.std() < 0.06 and np.abs(d).max() <= 0.08 + 1e-6


# --------------------------------------------------------------------------- dataset


def test_pair_labels_and_skips(root, tmp_path):
    seqs = open_sequences(root, ["00"])
    poses = seqs[0].gt_poses
    ds = PairDataset(seqs, 256, frame_skips=(1, 3), cache_dir=tmp_path / "c")
    assert len(ds) == 11 + 9
    item = ds[0]
    assert item["points_p"].shape == (256, 4) and item["points_p"].dtype == np.float32
    kp, kq = item["frame_p"], item["frame_q"]
    np.testing.assert_allclose(item["T_p_q"], inverse(poses[kp]) @ poses[kq], atol=1e-12)
    np.testing.assert_allclose(dual_quat_to_matrix(item["dq_gt"].astype(np.float64)), item["T_p_q"], atol=1e-5)
    assert sorted({int(b - a) for _, a, b in ds.pairs}) == [1, 3]
    # the label maps Q's points onto P's: the synthetic scans sample the same world points,
    # so with the right label many land exactly on a point of P, with a wrong one none do
    from scipy.spatial import cKDTree

    tree = cKDTree(ds.cache.load(seqs[0], kp)[:, :3])
    q = ds.cache.load(seqs[0], kq)
    hit = lambda T: np.mean(tree.query(transform_points(T, q)[:, :3])[0] < 1e-3)  # noqa: E731
    assert hit(ds.label(0)) > 0.03  # ~1500 of the ~25k world points in range per scan
    assert hit(inverse(ds.label(0))) < 0.003 and hit(ds.label(0) @ make_se3(t=[0.2, 0, 0])) < 0.003


def test_items_reproducible_per_epoch_and_index(root, tmp_path):
    cfg = _cfg(tmp_path, "augment.perturb_prob=1.0")
    train, val = build_datasets(cfg, root)
    a, b, c = train[(2, 5)], train[(2, 5)], train[(3, 5)]
    np.testing.assert_array_equal(a["points_q"], b["points_q"])
    np.testing.assert_array_equal(a["T_p_q"], b["T_p_q"])
    assert not np.array_equal(a["T_p_q"], c["T_p_q"])
    assert not np.allclose(a["T_p_q"], train.label(5))  # augmented
    v1, v2 = val[3], val[3]
    np.testing.assert_array_equal(v1["points_p"], v2["points_p"])
    np.testing.assert_allclose(v1["T_p_q"], val.label(3))  # validation: no augmentation


def test_preprocessing_crop_and_subsampling():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-30, 30, size=(5000, 3)), rng.uniform(size=5000)].astype(np.float32)
    pts[0, 0] = np.nan
    out = ScanPreprocessor(min_range=2.0, max_range=20.0)(pts)
    r = np.linalg.norm(out[:, :3], axis=1)
    assert np.all(np.isfinite(out)) and r.min() >= 2.0 and r.max() <= 20.0
    vox = ScanPreprocessor(subsample="voxel", voxel_size=5.0)(pts)
    keys = np.floor(vox[:, :3] / 5.0)
    assert len(np.unique(keys, axis=0)) == len(vox) < len(pts)
    assert set(map(tuple, vox.tolist())) <= set(map(tuple, pts[1:].tolist()))  # measured points
    sys_ = ScanPreprocessor(subsample="systematic", systematic_stride=3)(pts)
    np.testing.assert_array_equal(sys_, pts[1:][::3])


def test_cache_keyed_by_file_and_settings(root, tmp_path):
    seq = open_sequences(root, ["00"])[0]
    path = seq.scan_path(0)
    a = ScanCache(ScanPreprocessor(max_range=10.0), tmp_path / "c")
    b = ScanCache(ScanPreprocessor(max_range=20.0), tmp_path / "c")
    entry = a.entry(path)
    assert entry != b.entry(path)
    first = a.load(seq, 0)
    assert entry.is_file()
    np.testing.assert_array_equal(np.load(entry), first)
    np.save(entry, first[:5])  # a hit reads the cache, not the scan
    assert len(a.load(seq, 0)) == 5
    copy = tmp_path / "copy.bin"
    copy.write_bytes(path.read_bytes())
    e1 = a.entry(copy)
    with copy.open("ab") as fh:
        fh.write(np.zeros(4, np.float32).tobytes())  # changed file: new key, never stale
    assert a.entry(copy) != e1


def test_missing_root_and_sequences_are_clear_errors(root, tmp_path):
    with pytest.raises(EliotError, match="data root not found"):
        build_datasets(_cfg(tmp_path), tmp_path / "nope")
    with pytest.raises(EliotError, match="training sequence 05 not found"):
        build_datasets(_cfg(tmp_path, "data.train_sequences=[0,5]"), root)
    (root / "sequences" / "09" / "velodyne").mkdir(parents=True)
    with pytest.raises(EliotError, match="validation sequence 09 has 0 scans"):
        build_datasets(_cfg(tmp_path, "data.val_sequences=[9]"), root)


def test_corrupt_scan_is_reported_and_skipped(tmp_path, caplog):
    r = make_sequence(tmp_path / "k", "00", 10, seed=3, points_per_scan=800)
    bad = r / "sequences" / "00" / "velodyne" / "000004.bin"
    bad.write_bytes(bad.read_bytes()[:-6])  # size no longer a multiple of 16
    ds = PairDataset(open_sequences(r, ["00"]), 128, cache_dir=None)
    loader = torch.utils.data.DataLoader(ds, batch_size=3, collate_fn=collate_pairs)
    with caplog.at_level(logging.WARNING, logger="eliot_lo.train"):
        batches = list(loader)
    assert [len(b["index"]) for b in batches] == [3, 3, 3]  # the epoch goes on, batches stay full
    used = {(int(a), int(b)) for x in batches for a, b in zip(x["frame_p"], x["frame_q"])}
    assert all(4 not in pair for pair in used)
    assert str(bad) in caplog.text and "skipping" in caplog.text


# --------------------------------------------------------------------------- samplers


def test_epoch_sampler_shards_and_reshuffles():
    s0 = EpochSampler(11, seed=1, rank=0, world_size=2)
    s1 = EpochSampler(11, seed=1, rank=1, world_size=2)
    a, b = [i for _, i in s0], [i for _, i in s1]
    assert len(a) == len(b) == 6 and set(a) | set(b) == set(range(11))
    s0.set_epoch(1)
    assert [i for _, i in s0] != a and all(e == 1 for e, _ in s0)
    s0.resume(1, 4)
    assert [i for _, i in s0] == list(s0.indices(1)[4:])
    assert len([i for _, i in s0]) == 6  # the skip applies once
    s0.resume(0, 4)  # a resume point of another epoch is dropped
    assert len([i for _, i in s0]) == 6
    assert list(ShardSampler(5, rank=1, world_size=2)) == [1, 3]


def test_loader_state_resumes_mid_epoch(root, tmp_path):
    ds = PairDataset(open_sequences(root, ["00"]), 64, cache_dir=tmp_path / "c")
    full = ResumableDataLoader(ds, EpochSampler(len(ds), seed=4), 2, collate_fn=collate_pairs)
    full.sampler.set_epoch(3)
    order = [b["index"].tolist() for b in full]
    fresh = ResumableDataLoader(ds, EpochSampler(len(ds), seed=4), 2, collate_fn=collate_pairs)
    # Lightning's order on resume: load the state, create the iterator, then set the epoch
    fresh.load_state_dict({"epoch": 3, "consumed_batches": 2, "seed": 4, "num_samples": len(ds)})
    it = iter(fresh)
    fresh.sampler.set_epoch(3)
    assert [b["index"].tolist() for b in it] == order[2:]
    assert [b["index"].tolist() for b in fresh] == order  # the next pass is a full epoch


# --------------------------------------------------------------------------- review fixes


def test_unknown_section_override_is_blamed_on_the_override(tmp_path):
    with pytest.raises(EliotError, match=r"invalid override 'foo.bar=1'") as err:
        load_experiment_config("tiny", ["foo.bar=1"])
    assert "tiny.yaml" not in str(err.value)
    # a field inside a section given as a whole by the override
    with pytest.raises(EliotError, match=r"invalid override 'trainer=\{batch_size: 0\}'"):
        load_experiment_config("tiny", ["trainer={batch_size: 0}"])


def test_extends_of_a_missing_config_names_the_extending_file(tmp_path):
    f = tmp_path / "child.yaml"
    f.write_text("extends: nope\nname: x\n")
    with pytest.raises(EliotError, match="extends: 'nope'") as err:
        load_experiment_config(f)
    assert str(err.value).startswith(str(f.resolve()))


def test_damaged_cache_entries_are_misses(root, tmp_path, caplog):
    seq = open_sequences(root, ["00"])[0]
    path = seq.scan_path(0)
    cache = ScanCache(ScanPreprocessor(), tmp_path / "c")
    good = cache.load(seq, 0)
    entry = cache.entry(path)
    for damage in (b"", entry.read_bytes()[:100]):  # empty, truncated (EOFError / ValueError)
        entry.write_bytes(damage)
        with caplog.at_level(logging.WARNING, logger="eliot_lo.train"):
            np.testing.assert_array_equal(cache.load(seq, 0), good)
        np.testing.assert_array_equal(np.load(entry), good)  # rewritten
    np.save(entry, good[:, :3].astype(np.float64))  # wrong shape and dtype
    np.testing.assert_array_equal(cache.load(seq, 0), good)
    assert "damaged cache entry" in caplog.text and "not (M, 4) float32" in caplog.text


def test_cache_write_failure_keeps_the_scan(root, tmp_path, caplog):
    seq = open_sequences(root, ["00"])[0]
    path = seq.scan_path(0)
    blocker = tmp_path / "cache_is_a_file"
    blocker.write_text("")
    cache = ScanCache(ScanPreprocessor(), blocker)  # every write fails (as on a full disk)
    with caplog.at_level(logging.WARNING, logger="eliot_lo.train"):
        a, b = cache.load(seq, 0), cache.load(seq, 0)
    np.testing.assert_array_equal(a, ScanPreprocessor()(np.fromfile(path, np.float32).reshape(-1, 4)))
    np.testing.assert_array_equal(a, b)
    assert caplog.text.count("cannot write the scan cache") == 1  # warned once
    ds = PairDataset(open_sequences(root, ["00"]), 64, cache_dir=blocker)
    assert ds[0]["index"] == 0 and not ds._bad  # no scan skipped


def test_cache_key_includes_ctime(root, tmp_path, monkeypatch):
    import os

    path = open_sequences(root, ["00"])[0].scan_path(0)
    cache = ScanCache(ScanPreprocessor(), tmp_path / "c")
    k1 = cache.key(path)
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size and mtime, new ctime
    assert os.stat(path).st_ctime_ns != st.st_ctime_ns or pytest.skip("ctime did not change")
    assert cache.key(path) != k1


def test_validation_keeps_unreadable_pairs_in_place(tmp_path, caplog):
    r = make_sequence(tmp_path / "k", "00", 8, seed=3, points_per_scan=800)
    bad = r / "sequences" / "00" / "velodyne" / "000003.bin"
    bad.write_bytes(bad.read_bytes()[:-6])
    ds = PairDataset(open_sequences(r, ["00"]), 64, cache_dir=None, substitute=False)
    with caplog.at_level(logging.WARNING, logger="eliot_lo.train"):
        items = [ds[i] for i in range(len(ds))]
    assert [it["index"] for it in items] == list(range(len(ds)))  # never an index twice
    assert [it["valid"] for it in items] == [True, True, False, False, True, True, True]
    assert str(bad) in caplog.text
    batch = collate_pairs(items)
    assert batch["valid"].dtype == torch.bool


def test_missing_validation_motions_use_constant_velocity(tmp_path):
    from eliot_lo.train.module import evaluate_relative_motions, fill_missing_motions

    r = make_sequence(tmp_path / "k", "00", 8, seed=3, points_per_scan=300)
    ds = PairDataset(open_sequences(r, ["00"]), 64, cache_dir=None, substitute=False)
    T = np.stack([ds.label(i) for i in range(len(ds))])
    valid = np.array([False, True, True, False, False, True, True])
    filled = fill_missing_motions(ds, T, valid)
    np.testing.assert_array_equal(filled[0], np.eye(4))  # first pair: identity
    np.testing.assert_array_equal(filled[3], T[2])  # the previous predicted motion
    np.testing.assert_array_equal(filled[4], T[2])
    np.testing.assert_array_equal(filled[valid], T[valid])
    full = evaluate_relative_motions(ds, T, lengths=[2.0], step_size=1)
    gaps = evaluate_relative_motions(ds, T, lengths=[2.0], step_size=1, valid=valid)
    assert full.pooled.t_rel < 1e-6 < gaps.pooled.t_rel


def test_loader_state_refuses_a_changed_batch_size(root, tmp_path, caplog):
    ds = PairDataset(open_sequences(root, ["00"]), 64, cache_dir=tmp_path / "c")
    a = ResumableDataLoader(ds, EpochSampler(len(ds), seed=4), 2, collate_fn=collate_pairs)
    a.consumed_batches = 2
    state = a.state_dict()
    assert state["batch_size"] == 2
    b = ResumableDataLoader(ds, EpochSampler(len(ds), seed=4), 3, collate_fn=collate_pairs)
    with caplog.at_level(logging.WARNING, logger="eliot_lo.train"):
        b.load_state_dict(state)
    assert "batch_size changed" in caplog.text and b.consumed_batches == 0
    assert len([x for x in b]) == len(ds) // 3  # a full epoch, not a misplaced resume


def test_data_section_is_folded_into_the_model_input():
    cfg = load_experiment_config("tiny", ["data.num_points=1024", "data.max_range=50", "data.min_range=2"])
    inp = cfg.inference_model_config().input
    assert (inp.num_points, inp.min_range, inp.max_range) == (1024, 2.0, 50.0)
    assert cfg.model.input == load_experiment_config("tiny").model.input  # the config itself is untouched
    plain = load_experiment_config("tiny", ["data.num_points=null", "data.max_range=null"])  # nothing to fold
    assert plain.inference_model_config() == plain.model
