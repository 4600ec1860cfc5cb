"""Training runs: resume after a crash / SIGKILL, NaN stop, 2-process DDP, learning, export."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from lightning.pytorch.callbacks import Callback

from _helpers_train import make_sequence
from eliot_lo.cli import main
from eliot_lo.errors import EliotError
from eliot_lo.train.config import load_experiment_config
from eliot_lo.train.data import EpochSampler, build_datasets
from eliot_lo.train.module import evaluate_relative_motions, lr_factor
from eliot_lo.train.trainer import train

FAST = [
    "data.num_points=256", "trainer.batch_size=4", "trainer.progress_bar=false",
    "trainer.log_every_n_steps=1", "val.every_n_steps=1000", "trainer.checkpoint_every_n_steps=3",
    "optim.warmup_steps=4", "augment.perturb_prob=0.5", "model.transformer.enc_dropout=0.1",
]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("kitti")
    make_sequence(r, "00", 20, seed=0, points_per_scan=1200)
    make_sequence(r, "01", 20, seed=1, points_per_scan=1200)
    return r


def _cfg(tmp_path, *extra):
    return load_experiment_config("tiny", [*FAST, f"data.cache_dir={tmp_path.parent / 'cache'}", *extra])


class Recorder(Callback):
    """(global step, lr, pair indices) of every training batch."""

    def __init__(self):
        self.rows = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.rows.append((trainer.global_step, trainer.optimizers[0].param_groups[0]["lr"], batch["index"].tolist()))


class StopAt(Callback):
    def __init__(self, step):
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step >= self.step:
            trainer.should_stop = True


class Crash(RuntimeError):
    pass


class CrashAt(Callback):
    def __init__(self, step):
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            raise Crash(f"crash at step {self.step}")


def _ckpt(path):
    return torch.load(path, map_location="cpu", weights_only=False)


def test_resume_after_crash_repeats_the_uninterrupted_run(root, tmp_path):
    cfg = _cfg(tmp_path, "trainer.max_steps=10")  # 19 pairs / 4 = 4 batches an epoch
    ref = Recorder()
    train(cfg, root, tmp_path / "a", callbacks=[ref], export=False)

    first = Recorder()
    with pytest.raises(Crash):  # dies during step 7, after the checkpoint of step 6
        train(cfg, root, tmp_path / "b", callbacks=[first, CrashAt(6)], export=False)
    assert _ckpt(tmp_path / "b/checkpoints/last.ckpt")["global_step"] == 6
    with pytest.raises(EliotError, match="--resume"):
        train(cfg, root, tmp_path / "b", export=False)
    with pytest.raises(EliotError, match="configured model differs"):
        train(_cfg(tmp_path, "trainer.max_steps=10", "model.transformer.enc_layers=2"), root, tmp_path / "b",
              resume=True, export=False)
    second = Recorder()
    result = train(cfg, root, tmp_path / "b", resume=True, callbacks=[second], export=False)

    assert result.global_step == 10
    assert [r[0] for r in second.rows] == [6, 7, 8, 9]
    assert first.rows[:6] == ref.rows[:6]
    assert second.rows == ref.rows[6:]  # same step, lr and batches (mid-epoch: epoch 1, batch 2)
    assert ref.rows[6][1] != ref.rows[5][1]  # the lr does change from step to step
    a, b = _ckpt(tmp_path / "a/checkpoints/last.ckpt"), _ckpt(tmp_path / "b/checkpoints/last.ckpt")
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k  # bit-identical weights


def test_best_checkpoint_after_a_kill_and_resume_is_the_uninterrupted_runs(root, tmp_path, monkeypatch):
    """Validation at steps 3, 6, 9 scores 10.7, 32.5, 40.0 (forced); a run killed at step 4
    (after step 3's checkpoint and validation) and resumed keeps step 3 as the best."""
    from eliot_lo.train.module import EliotLightningModule

    scores = {3: 10.7, 6: 32.5, 9: 40.0}

    def on_validation_epoch_end(self):
        if not self.trainer.sanity_checking:
            self.log("val/t_rel", scores[self.trainer.global_step])

    monkeypatch.setattr(EliotLightningModule, "on_validation_epoch_end", on_validation_epoch_end)
    cfg = _cfg(tmp_path, "trainer.max_steps=9", "val.every_n_steps=3", "val.sanity_steps=0")
    with pytest.raises(Crash):
        train(cfg, root, tmp_path / "b", callbacks=[CrashAt(4)], export=False)
    result = train(cfg, root, tmp_path / "b", resume=True)
    best = _ckpt(result.best_checkpoint)
    assert best["global_step"] == 3
    state = next(v for k, v in best["callbacks"].items() if "val/t_rel" in k)
    assert float(state["best_model_score"]) == pytest.approx(10.7)
    import json

    info = json.loads((tmp_path / "b" / "model.json").read_text())  # the exported weights are step 3's
    assert info["global_step"] == 3 and info["metrics"]["val/t_rel"] == pytest.approx(10.7)


def test_nan_loss_stops_and_keeps_last_good_checkpoint(root, tmp_path, monkeypatch):
    import eliot_lo.model.losses as losses

    real = losses.dual_quat_loss
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 5:  # the 5th training step
            out = dict(out, loss=out["loss"] * float("nan"))
        return out

    monkeypatch.setattr(losses, "dual_quat_loss", poisoned)
    with pytest.raises(EliotError, match="non-finite training loss .* step 4.*last good checkpoint"):
        train(_cfg(tmp_path, "trainer.max_steps=8"), root, tmp_path / "run")
    ckpt = _ckpt(tmp_path / "run/checkpoints/last.ckpt")
    assert ckpt["global_step"] == 3
    assert all(torch.isfinite(v).all() for v in ckpt["state_dict"].values() if v.is_floating_point())
    assert not (tmp_path / "run/model.safetensors").exists()


def test_checkpoint_io_is_atomic_and_refuses_nan(tmp_path):
    from eliot_lo.train.trainer import AtomicCheckpointIO

    io = AtomicCheckpointIO()
    path = tmp_path / "c" / "last.ckpt"
    io.save_checkpoint({"state_dict": {"w": torch.ones(3)}, "global_step": 1}, path)
    io.save_checkpoint({"state_dict": {"w": torch.tensor([1.0, float("nan")])}, "global_step": 2}, path)
    assert _ckpt(path)["global_step"] == 1 and io.refused == [str(path)]
    assert [p.name for p in path.parent.iterdir()] == ["last.ckpt"]  # no temporary left behind


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "eliot_lo", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def test_ddp_two_cpu_processes(root, tmp_path):
    out = tmp_path / "ddp"
    proc = _cli("train", "--config", "tiny", "--data", str(root), "--out", str(out), *FAST,
                f"data.cache_dir={tmp_path / 'cache'}", "trainer.accelerator=cpu", "trainer.devices=2",
                "trainer.strategy=ddp", "trainer.max_steps=4", "val.every_n_steps=2",
                "val.segment_lengths=[5,10]", "val.step_size=1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "GLOBAL_RANK: 1, MEMBER: 2/2" in proc.stderr and "gloo" in proc.stderr
    ckpt = _ckpt(out / "checkpoints/last.ckpt")
    assert ckpt["global_step"] == 4
    # each rank took half of the epoch's pairs: 19 pairs -> 10 a rank -> 2 batches of 4
    assert ckpt["loops"]["fit_loop"]["state_dict"]["combined_loader"][0]["consumed_batches"] == 2
    csv = (out / "logs/csv/run0/metrics.csv").read_text().splitlines()
    header = csv[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in csv[1:]]
    t_rel = [float(r["val/t_rel"]) for r in rows if r.get("val/t_rel")]
    assert len(t_rel) == 2 and all(np.isfinite(t_rel))
    assert (out / "model.safetensors").is_file() and (out / "checkpoints/best.ckpt").is_file()


def test_sigkill_then_resume_continues_step_and_data_order(root, tmp_path):
    out = tmp_path / "killed"
    args = ["train", "--config", "tiny", "--data", str(root), "--out", str(out), *FAST,
            f"data.cache_dir={tmp_path.parent / 'cache'}", "trainer.max_steps=500"]
    log = (tmp_path / "stderr.txt").open("wb")  # a file, not a pipe: a full pipe would block the child
    proc = subprocess.Popen([sys.executable, "-m", "eliot_lo", *args], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=log)
    last = out / "checkpoints/last.ckpt"
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if last.is_file() and _ckpt(last)["global_step"] >= 3:
                break
            time.sleep(0.2)
        assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()[-2000:]
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        log.close()
    assert proc.returncode == -signal.SIGKILL
    step = _ckpt(last)["global_step"]  # loads: the kill never leaves a half-written file
    cfg = _cfg(tmp_path, "trainer.max_steps=500")  # the killed run's config
    rec = Recorder()
    train(cfg, root, out, resume=True, callbacks=[rec, StopAt(step + 2)], export=False)
    assert [r[0] for r in rec.rows] == [step, step + 1]
    for s, lr, _ in rec.rows:
        assert lr == pytest.approx(cfg.optim.lr * lr_factor(s, cfg.optim, cfg.trainer.max_steps))
    # the batches the uninterrupted run would take next, from the sampler's own order
    train_ds, _ = build_datasets(cfg, root)
    sampler = EpochSampler(len(train_ds), seed=cfg.trainer.seed)
    bs = cfg.trainer.batch_size
    per_epoch = len(sampler) // bs
    for s, _, idx in rec.rows:
        epoch, pos = divmod(s, per_epoch)
        assert idx == sampler.indices(epoch)[pos * bs : (pos + 1) * bs].tolist()


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    """Two 30-frame ray-cast sequences (HDL-64, 512 azimuth bins) on random drives."""
    r = tmp_path_factory.mktemp("sim")
    make_sequence(r, "00", 30, seed=0, simulated=True, azimuth_bins=512)
    make_sequence(r, "01", 30, seed=1, simulated=True, azimuth_bins=512)
    return r


def _learn(sim_root, tmp_path, steps, *extra):
    cfg = _cfg(tmp_path, f"trainer.max_steps={steps}", f"val.every_n_steps={steps}", "val.step_size=1",
               "val.segment_lengths=[5,10,20]", "optim.lr=2e-3", "augment.perturb_prob=0.0", *extra)
    result = train(cfg, sim_root, tmp_path / "learn")
    _, val = build_datasets(cfg, sim_root)
    identity = evaluate_relative_motions(val, np.tile(np.eye(4), (len(val), 1, 1)),
                                         lengths=cfg.val.segment_lengths, step_size=1)
    assert identity.pooled.t_rel > 80.0  # standing still: the whole path is the error
    return result, identity


def _mean_motion(dataset):
    """The constant-mean-motion baseline: the mean training label (mean translation,
    chordal mean rotation) applied at every pair."""
    from eliot_lo.core.geometry import make_se3, orthonormalize

    labels = np.stack([dataset.label(i) for i in range(len(dataset))])
    return make_se3(orthonormalize(labels[:, :3, :3].mean(axis=0)), labels[:, :3, 3].mean(axis=0))


def test_tiny_training_beats_identity_motion(sim_root, tmp_path, capsys):
    """Trained on simulated 00, validated on simulated 01 (another drive).

    Asserted: the chained predictions beat standing still (identity) by half, and they are
    finite. Reported, not asserted: the constant-mean-motion baseline (the mean training
    label chained along the validation drive). A CPU-sized model in 20 steps may learn only
    the motion prior (about the mean forward step) before it reads the motion from the scans,
    so beating the mean-motion baseline is not something this budget can promise on every
    torch build (here it does: 9.1 % against 17.4 %, identity 104.8 %); the slow test below
    trains longer on more drives.
    """
    result, identity = _learn(sim_root, tmp_path, 20)
    t_rel = result.metrics["val/t_rel"]
    cfg = load_experiment_config(tmp_path / "learn" / "config.yaml")
    train_ds, val = build_datasets(cfg, sim_root)
    mean = evaluate_relative_motions(val, np.tile(_mean_motion(train_ds), (len(val), 1, 1)),
                                     lengths=cfg.val.segment_lengths, step_size=1)
    with capsys.disabled():
        print(f"\nval t_rel: trained {t_rel:.2f} %, identity {identity.pooled.t_rel:.2f} %, "
              f"mean motion {mean.pooled.t_rel:.2f} %")
    assert t_rel < 0.5 * identity.pooled.t_rel, (t_rel, identity.pooled.t_rel)
    # the exported weights reproduce the trained network without unpickling
    from eliot_lo.model.serialization import load_weights

    model = load_weights(result.weights)
    state = _ckpt(result.best_checkpoint)["state_dict"]
    for k, v in model.state_dict().items():
        assert torch.equal(v, state[f"model.{k}"]), k
    item = val[0]
    with torch.no_grad():
        out = model(torch.from_numpy(item["points_p"])[None], torch.from_numpy(item["points_q"])[None])
    assert np.isfinite(t_rel) and torch.isfinite(out["dq"]).all()


@pytest.mark.slow
def test_tiny_training_on_several_drives(tmp_path):
    """200 steps on four simulated drives of different speeds, validated on a fifth."""
    import json

    root = tmp_path / "sim5"
    for i, seed in enumerate([0, 2, 4, 5, 1]):
        make_sequence(root, f"{i:02d}", 40, seed=seed, simulated=True, azimuth_bins=512)
    cfg = _cfg(tmp_path, "trainer.max_steps=200", "val.every_n_steps=50", "val.step_size=1",
               "val.segment_lengths=[5,10,20]", "data.num_points=512", "trainer.batch_size=8",
               "data.train_sequences=[0,1,2,3]", "data.val_sequences=[4]", "optim.warmup_steps=10",
               "augment.perturb_max_translation=0.3", "augment.perturb_max_rotation_deg=1")
    result = train(cfg, root, tmp_path / "run")
    _, val = build_datasets(cfg, root)
    identity = evaluate_relative_motions(val, np.tile(np.eye(4), (len(val), 1, 1)),
                                         lengths=cfg.val.segment_lengths, step_size=1)
    best = json.loads(result.weights.with_suffix(".json").read_text())["metrics"]["val/t_rel"]
    assert best <= result.metrics["val/t_rel"] + 1e-6  # best.ckpt is the lowest validation t_rel
    assert best < 0.35 * identity.pooled.t_rel, (best, identity.pooled.t_rel)


def test_export_cli(root, tmp_path, capsys):
    train(_cfg(tmp_path, "trainer.max_steps=3", "data.max_range=30"), root, tmp_path / "run", export=False)
    ckpt = tmp_path / "run/checkpoints/last.ckpt"
    dest = tmp_path / "w" / "model.safetensors"
    assert main(["export", str(ckpt), "--out", str(dest)]) == 0
    from eliot_lo.model.serialization import read_config

    assert read_config(dest).name == "tiny" and dest.with_suffix(".json").is_file()
    # the exported config describes the training input (inference prepares scans from it)
    inp = read_config(dest).input
    assert (inp.num_points, inp.max_range) == (256, 30.0)
    # --keypoints: the same tensors, run with another keypoint count (the .json says the trained one)
    import json

    from eliot_lo.model.serialization import load_weights

    more = tmp_path / "w" / "more.safetensors"
    trained = read_config(dest).set_abstraction.n_key
    assert main(["export", str(ckpt), "--out", str(more), "--keypoints", str(2 * trained)]) == 0
    assert read_config(more).set_abstraction.n_key == 2 * trained
    assert json.loads(more.with_suffix(".json").read_text())["trained_keypoints"] == trained
    a, b = load_weights(dest).state_dict(), load_weights(more).state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    few = tmp_path / "w" / "few.safetensors"
    capsys.readouterr()
    assert main(["export", str(ckpt), "--out", str(few), "--keypoints", "1"]) == 2  # below the decoder's queries
    err = capsys.readouterr().err
    assert "keypoints 1" in err and str(ckpt) in err and not few.exists() and not few.with_suffix(".json").exists()
    # unwritable / wrong-kind outputs: one-line errors before any work
    capsys.readouterr()
    assert main(["export", str(ckpt), "-o", "/proc/x.safetensors"]) == 2
    assert main(["export", str(ckpt), "-o", str(tmp_path / "w")]) == 2
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(["train", "--config", "tiny", "--data", str(root), "--out", str(afile)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "/proc/x.safetensors" in err and "is a folder" in err
    assert "exists and is not a folder" in err
    assert main(["export", str(tmp_path / "missing.ckpt"), "--out", str(dest)]) == 2
    assert main(["train", "--config", "tiny", "--data", str(tmp_path / "nowhere")]) == 2


def test_train_shows_steps_of_the_run_and_none_of_the_libraries_notes(root, tmp_path, capfd):
    """A step-limited run resumed mid-epoch: one bar of optimizer steps (no ``Epoch 1/-2``,
    no ``9/5``), no Lightning tips, device listings or deprecation warnings."""
    args = ["train", "--config", "tiny", "--data", str(root), "--out", str(tmp_path / "run"), *FAST,
            f"data.cache_dir={tmp_path.parent / 'cache'}", "trainer.progress_bar=true"]
    assert main([*args, "trainer.max_steps=3"]) == 0
    assert main([*args, "--resume", "trainer.max_steps=5"]) == 0
    out, err = capfd.readouterr()
    assert "steps" in out and "5/5" in out and "3/3" in out, out
    assert "Epoch" not in out and "/-" not in out, out
    for note in ("Tip", "GPU available", "deprecated", "Deprecat", "exists and is not empty"):
        assert note not in out + err, (note, out + err)


def test_nan_on_a_checkpoint_step_keeps_the_previous_checkpoint(root, tmp_path, monkeypatch):
    """checkpoint_every_n_steps=3: the NaN batch is the 6th, whose optimizer step would
    bring global_step to 6, a checkpoint step. last.ckpt must stay the step-3 save."""
    import eliot_lo.model.losses as losses

    real = losses.dual_quat_loss
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 6:
            out = dict(out, loss=out["loss"] * float("nan"))
        return out

    monkeypatch.setattr(losses, "dual_quat_loss", poisoned)
    with pytest.raises(EliotError, match="non-finite training loss .* step 5.*last good checkpoint"):
        train(_cfg(tmp_path, "trainer.max_steps=9"), root, tmp_path / "run")
    ckpt = _ckpt(tmp_path / "run/checkpoints/last.ckpt")
    assert ckpt["global_step"] == 3
    assert ckpt["lr_schedulers"][0]["last_epoch"] == 3
    assert ckpt["loops"]["fit_loop"]["state_dict"]["combined_loader"][0]["consumed_batches"] == 3
    assert not (tmp_path / "run/checkpoints/best.ckpt").exists()


def test_corrupt_validation_scan_does_not_stop_training(tmp_path, caplog):
    import logging

    r = tmp_path / "k"
    make_sequence(r, "00", 10, seed=0, points_per_scan=1000)
    make_sequence(r, "01", 8, seed=1, points_per_scan=1000)
    bad = r / "sequences" / "01" / "velodyne" / "000003.bin"
    bad.write_bytes(bad.read_bytes()[:-6])
    cfg = _cfg(tmp_path, "trainer.max_steps=2", "val.every_n_steps=2", "val.segment_lengths=[5]",
               "val.step_size=1", "data.cache=false")
    with caplog.at_level(logging.WARNING, logger="eliot_lo.train"):
        result = train(cfg, r, tmp_path / "run", export=False)
    assert result.global_step == 2 and np.isfinite(result.metrics["val/t_rel"])
    assert result.metrics["val/missing_pairs"] == 2.0  # pairs (2, 3) and (3, 4)
    assert str(bad) in caplog.text and "constant-velocity fallback" in caplog.text


def test_float64_label_travels_as_float32(root, tmp_path):
    from eliot_lo.train.trainer import PairDataModule

    cfg = _cfg(tmp_path)
    data = PairDataModule(cfg, *build_datasets(cfg, root))
    batch = {"points_p": torch.zeros(1, 4, 4), "T_p_q": torch.eye(4, dtype=torch.float64)[None]}
    out = data.on_before_batch_transfer(batch, 0)
    assert set(out) == {"points_p", "T_p_q"} and out["T_p_q"].dtype == torch.float32


def test_save_weights_write_error_names_the_file(tmp_path):
    from eliot_lo.model import build_model
    from eliot_lo.model.serialization import save_weights

    cfg = _cfg(tmp_path).model
    with pytest.raises(EliotError, match="cannot write weights") as err:
        save_weights(build_model(cfg), cfg, "/proc/x.safetensors")
    assert "/proc/x.safetensors" in str(err.value)


def test_fine_tuning_starts_from_the_given_weights_and_refuses_another_model(root, tmp_path):
    first = train(_cfg(tmp_path, "trainer.max_steps=2"), root, tmp_path / "a")
    from eliot_lo.model.serialization import load_weights

    start = load_weights(first.weights).state_dict()

    class FirstWeights(Callback):
        def on_train_start(self, trainer, pl_module):
            self.state = {k: v.clone() for k, v in pl_module.model.state_dict().items()}

    seen = FirstWeights()
    train(_cfg(tmp_path, "trainer.max_steps=1", f"trainer.init_weights={first.weights}"), root,
          tmp_path / "b", callbacks=[seen], export=False)
    assert all(torch.equal(seen.state[k], v) for k, v in start.items())
    fresh = FirstWeights()
    train(_cfg(tmp_path, "trainer.max_steps=1"), root, tmp_path / "c", callbacks=[fresh], export=False)
    assert not all(torch.equal(fresh.state[k], v) for k, v in start.items())
    # weights of another input contract (another point budget) are refused before any work
    with pytest.raises(EliotError, match="another model") as err:
        train(_cfg(tmp_path, "data.num_points=128", f"trainer.init_weights={first.weights}"), root, tmp_path / "d")
    assert str(first.weights) in str(err.value) and not (tmp_path / "d").exists()
