"""eliot_kiss: KISS-ICP whose registration starts from ELiOT's motion where the
constant-velocity prediction disagrees, refined by GICP against a map; its start rule, the
refinement, input contract and settings."""

from __future__ import annotations

import numpy as np
import pytest

from eliot_lo.core.geometry import axis_angle_to_matrix, inverse, make_se3
from eliot_lo.errors import EliotError
from eliot_lo.odometry import make_estimator

from _helpers_odometry import pose_error, tiny_weights
from _helpers_street import street_drive


@pytest.fixture(scope="module")
def drive():
    return street_drive(8)


def _network_says(est, poses, frames, offset=np.eye(4)):
    """Make the estimator's network predict the true motion between the registered frames
    ``frames`` (times ``offset``), keeping its reference features in step. The estimator
    must run its network in this process (``overlap`` 'thread' or 'off')."""
    assert est._process is None
    real = est.net.motions
    chain = iter(zip(frames[:-1], frames[1:]))

    def motions(prepared):
        out = []
        for T in real(prepared):
            if T is not None:
                a, b = next(chain)
                T = inverse(poses[a]) @ poses[b] @ offset
            out.append(T)
        return out

    est.net.motions = motions


def _run(est, scans, frames):
    for k in frames:
        est.register_frame(scans[k], 0.1 * k)
    return est.poses


def test_the_network_start_is_kept_where_constant_velocity_is_wrong(drive, weights):
    """Two scans dropped after frame 3: constant velocity predicts 0.8 m (KISS-ICP's count of
    scans: no time scaling), the car moved 2.4 m; the network (here: the true motion) is
    kept, or credited, for that frame, and the pose is right."""
    poses, scans = drive
    frames = [0, 1, 2, 3, 6, 7]
    for gate, kept in ((None, ("network", "both_network", "confirm_network")), (0.0, ("network", "both_network"))):
        options = {"time_scaled_prediction": False}
        if gate is not None:
            options.update(confirm_translation=gate, confirm_rotation=gate)
        est = make_estimator("eliot_kiss", weights=weights, overlap="thread", **options)
        _network_says(est, poses, frames)
        starts = []
        for k in frames:
            est.register_frame(scans[k], 0.1 * k)
            starts.append(est.last_result["start"])
        assert starts[4] in kept, (gate, starts)  # without the confirmation: a second registration
        for T, k in zip(est.poses, frames):
            t_err, r_err = pose_error(T, poses[k])
            assert t_err < 0.05 and r_err < 0.2, (k, t_err, r_err)
    D = inverse(est.last_result["T_cv"]) @ est.last_result["T_net"]  # the frame after the gap
    assert np.linalg.norm(D[:3, 3]) > 1.0  # constant velocity now repeats the 2.4 m gap


def test_the_constant_velocity_start_is_kept_where_the_network_is_wrong(drive, weights):
    """A network 2.5 m / 25 deg off on every pair: its start lands in another minimum (or
    the same one, credited to constant velocity); the trajectory stays right."""
    poses, scans = drive
    frames = list(range(6))
    est = make_estimator("eliot_kiss", weights=weights, overlap="thread")
    off = make_se3(axis_angle_to_matrix([0.0, 0.0, np.radians(25.0)]), [2.5, 0.0, 0.0])
    _network_says(est, poses, frames, off)
    starts = []
    for k in frames:
        est.register_frame(scans[k], 0.1 * k)
        starts.append(est.last_result["start"])
    assert all(s in ("constant_velocity", "both") for s in starts[2:]), starts
    for T, k in zip(est.poses, frames):
        t_err, r_err = pose_error(T, poses[k])
        assert t_err < 0.05 and r_err < 0.2, (k, t_err, r_err)


OFF = {"refine": {"enabled": False}}


def test_where_the_predictions_agree_it_is_kiss_icp(drive, weights):
    """A constant-velocity drive and a network that agrees: one start, KISS-ICP's own poses;
    start='constant_velocity' without the refinement is KISS-ICP on every frame (to
    rounding: KISS-ICP's TBB reduction need not sum in the same order from run to run)."""
    poses, scans = drive
    frames = list(range(6))
    kiss = _run(make_estimator("kiss_icp"), scans, frames)
    cv = _run(make_estimator("eliot_kiss", weights=weights, start="constant_velocity", kiss={"max_num_iterations": 500},
                             **OFF), scans, frames)
    np.testing.assert_allclose(np.stack(cv), np.stack(kiss), rtol=0, atol=1e-9)
    est = make_estimator("eliot_kiss", weights=weights, overlap="thread", **OFF)
    _network_says(est, kiss, frames)  # the network predicts KISS-ICP's motions
    starts = []
    for k in frames:
        est.register_frame(scans[k], 0.1 * k)
        starts.append(est.last_result["start"])
    assert starts[2:] == ["agree"] * 4, starts
    assert est.last_result.get("R_net") is None  # a single registration


def test_where_the_predictions_agree_the_refinement_alone_registers(drive, weights):
    """With the refinement on and a network that agrees with constant velocity, frames 2-5
    are registered by the refinement alone (no KISS-ICP registration: one call each for
    frames 0 and 1); the poses are those of agreed_registration='kiss_icp' within 5 mm and
    0.05 deg; a refinement refused on such a frame falls back to KISS-ICP's registration."""
    poses, scans = drive
    frames = list(range(6))
    runs = {}
    for mode in ("kiss_icp", "refinement"):
        est = make_estimator("eliot_kiss", weights=weights, overlap="thread", agreed_registration=mode)
        _network_says(est, poses, frames)
        aligns, align = [], est._align
        est._align = lambda *a: aligns.append(1) or align(*a)
        starts = []
        for k in frames:
            est.register_frame(scans[k], 0.1 * k)
            starts.append((est.last_result["start"], est.last_result.get("kiss_icp", True)))
        runs[mode] = (np.stack(est.poses), len(aligns), starts)
    assert runs["refinement"][2][2:] == [("agree", False)] * 4, runs["refinement"][2]
    assert runs["refinement"][1] == 2 and runs["kiss_icp"][1] == 6
    for a, b in zip(runs["refinement"][0], runs["kiss_icp"][0]):
        t, r = pose_error(a, b)
        assert t < 0.005 and r < 0.05, (t, r)
    est = make_estimator("eliot_kiss", weights=weights, overlap="thread", refine={"max_correction": 1e-9})
    _network_says(est, poses, frames)
    for k in frames:
        est.register_frame(scans[k], 0.1 * k)
        assert est.last_result.get("kiss_icp", True), k  # refused: KISS-ICP registered it


def test_the_refinement_lowers_the_rotation_error_of_kiss_icp(weights):
    """On a turning drive (1.7 deg a frame), GICP against the refinement's map lowers
    KISS-ICP's rotation error (0.012 deg at most here) on every frame after the first, by
    more than half, and keeps the translation within 1 cm; each result says it was refined."""
    poses, scans = street_drive(8, yaw=0.03)
    frames = list(range(len(scans)))
    errors = {}
    for name, options in (("off", OFF), ("on", {})):
        est = make_estimator("eliot_kiss", weights=weights, start="constant_velocity", **options)
        refined = []
        for k in frames:
            est.register_frame(scans[k], 0.1 * k)
            refined.append(est.last_result.get("refine", {}).get("refined"))
        errors[name] = np.array([pose_error(T, poses[k]) for T, k in zip(est.poses, frames)])[1:]
    assert refined == [False] + [True] * (len(frames) - 1), refined
    assert np.all(errors["on"][:, 1] < 0.5 * errors["off"][:, 1]), errors
    assert errors["on"][:, 0].max() < 0.01, errors


def test_a_refused_refinement_keeps_kiss_icp_s_pose(weights):
    """A refinement that moves the pose farther than max_correction is refused on every
    frame: the poses are those without the refinement."""
    poses, scans = street_drive(5, yaw=0.03)
    frames = list(range(len(scans)))
    off = _run(make_estimator("eliot_kiss", weights=weights, start="constant_velocity", **OFF), scans, frames)
    est = make_estimator("eliot_kiss", weights=weights, start="constant_velocity", refine={"max_correction": 1e-9})
    refused = _run(est, scans, frames)
    np.testing.assert_allclose(np.stack(refused), np.stack(off), rtol=0, atol=1e-9)
    info = est.last_result["refine"]
    assert info["refined"] is False and info["correction"][0] > 1e-9


def test_batched_equals_sequential(drive, weights):
    _, scans = drive
    frames = [scans[0], scans[1], None, scans[3], scans[4]]  # frame 2 unreadable
    seq = make_estimator("eliot_kiss", weights=weights)
    ref = [seq.skip_frame() if f is None else seq.register_frame(f) for f in frames]
    bat = make_estimator("eliot_kiss", weights=weights, batch_size=4)
    got = [o.pose for o in bat.register_many(frames[:2]) + bat.register_many(frames[2:])]
    np.testing.assert_allclose(np.stack(got), np.stack(ref), atol=1e-6)
    assert bat.skipped == [False, False, True, False, False]
    assert seq._process is not None and seq._process.alive  # the default: a worker process
    for overlap in (False, "thread"):  # the network on this thread, and on a worker thread
        inline = make_estimator("eliot_kiss", weights=weights, overlap=overlap)
        alone = [inline.skip_frame() if f is None else inline.register_frame(f) for f in frames]
        np.testing.assert_allclose(np.stack(alone), np.stack(ref), rtol=0, atol=1e-6)
    seq.reset()  # after a reset: the same run again
    again = [seq.skip_frame() if f is None else seq.register_frame(f) for f in frames]
    np.testing.assert_allclose(np.stack(again), np.stack(ref), rtol=0, atol=1e-9)


def _refusal(est, points):
    with pytest.raises(EliotError) as info:
        est.register_frame(points)
    return str(info.value)


def test_refuses_what_kiss_icp_and_eliot_refuse_with_their_messages(drive, weights, tmp_path):
    _, scans = drive
    bad = {
        "shape": np.zeros((10, 5), np.float32),
        "text": np.array([["a"] * 4] * 20),
        "no valid points": np.full((50, 4), np.nan, np.float32),
        "nine points": scans[0][:9],
        "absurd": np.vstack([scans[0], [[2e4, 0, 0, 0]]]).astype(np.float32),
    }
    kiss = make_estimator("kiss_icp")
    ours = make_estimator("eliot_kiss", weights=weights)
    for what, pts in bad.items():
        assert _refusal(ours, pts) == _refusal(kiss, pts), what
    cropped = tiny_weights(tmp_path / "crop.safetensors", input={"max_range": 100.0})
    far = scans[0].copy()
    far[:, 0] += 500.0  # a plausible scan, every point beyond the network's range crop
    eliot_says = _refusal(make_estimator("eliot", weights=cropped), far)
    assert "range crop" in eliot_says
    assert _refusal(make_estimator("eliot_kiss", weights=cropped), far) == eliot_says
    assert len(ours) == 0  # nothing recorded
    out = make_estimator("eliot_kiss", weights=cropped).register_many([scans[0], far, scans[2]])
    assert [o.status for o in out] == ["ok", "skipped", "ok"]


def test_weights_are_refused_before_the_first_frame(tmp_path, weights):
    from eliot_lo.model import build_model
    from eliot_lo.model.config import load_model_config
    from eliot_lo.model.serialization import save_weights

    with pytest.raises(EliotError, match="weights not found"):
        make_estimator("eliot_kiss", weights=tmp_path / "none.safetensors")
    with pytest.raises(EliotError, match="weights"):
        make_estimator("eliot_kiss")
    other = save_weights(build_model(load_model_config("tiny")), load_model_config("tiny", head={"pn": [64, 64, 256]}),
                         tmp_path / "other.safetensors")  # fmt: skip
    with pytest.raises(EliotError) as eliot:
        make_estimator("eliot", weights=other)
    with pytest.raises(EliotError) as ours:
        make_estimator("eliot_kiss", weights=other)
    assert str(ours.value) == str(eliot.value) and "do not match" in str(ours.value)


def test_config_round_trip(tmp_path, weights):
    from eliot_lo.odometry.kiss_prior import EliotKissConfig
    from eliot_lo.odometry.registry import load_method_options

    cfg = EliotKissConfig(weights=weights, kiss={"voxel_size": 0.5}, agree_translation=0.2, switch_margin=0.2)
    assert EliotKissConfig(**cfg.model_dump()) == cfg
    assert EliotKissConfig.model_validate_json(cfg.model_dump_json()) == cfg
    (tmp_path / "m.yaml").write_text(f"weights: {weights}\nkiss:\n  voxel_size: 0.5\nstart: network\n")
    est = make_estimator("eliot_kiss", **load_method_options(tmp_path / "m.yaml"))
    c = est.config()
    assert c["method"] == "eliot_kiss" and c["kiss"]["voxel_size"] == 0.5 and c["start"] == "network"
    assert c["agree_translation"] == 0.1 and c["switch_margin"] == 0.1 and c["num_points_resolved"] == 2048
    assert c["refine"]["enabled"] is True and c["refine"]["downsampling_resolution"] == 0.25
    for bad, field in [({"switch_margin": 1.0}, "switch_margin"), ({"kiss": {"voxels": 1}}, "voxels"),
                       ({"start": "both"}, "start"), ({"agree_rotation": -1}, "agree_rotation"),
                       ({"refine": {"voxel_resolution": 0}}, "voxel_resolution"), ({"refine": {"icp": 1}}, "icp"),
                       ({"confirm_translation": -0.1}, "confirm_translation"), ({"overlap": "gpu"}, "overlap"),
                       ({"batch_size": 0}, "batch_size")]:  # fmt: skip
        with pytest.raises(EliotError, match=field):
            make_estimator("eliot_kiss", weights=weights, **bad)


def test_every_command_gives_both_parts_their_threads(tmp_path):
    from eliot_lo.odometry.registry import RunFlags, resolve

    weights = tiny_weights(tmp_path / "tiny.safetensors")
    _, cfg = resolve("eliot_kiss", None, RunFlags(weights=weights, threads=2))
    assert cfg.num_threads == 2 and cfg.kiss.max_num_threads == 2 and cfg.refine.num_threads == 2
    (tmp_path / "k.yaml").write_text("kiss: {max_num_threads: 1}\n")
    _, kept = resolve("eliot_kiss", tmp_path / "k.yaml", RunFlags(weights=weights))
    assert kept.kiss.max_num_threads == 1  # without the flag the file's count stays


def test_the_constant_velocity_prediction_follows_the_timestamps_over_a_dropped_scan(drive, weights):
    """A constant-velocity drive with frame 3 missing: with its timestamps, the prediction
    for frame 4 spans the two frames' motion and the one for frame 5 one frame's again (each
    within 5 cm of the truth, a frame being 0.8 m); KISS-ICP's count of scans (time_scaled_prediction
    false) is a frame short at frame 4 and a frame long at frame 5."""
    poses, scans = drive
    frames = [0, 1, 2, 4, 5]

    def predictions(**options):
        est = make_estimator("eliot_kiss", weights=weights, start="constant_velocity", **OFF, **options)
        out = {}
        for k in frames:
            est.register_frame(scans[k], 0.1 * k)
            out[k] = est.last_result["T_cv"]
        return out

    scaled, counted = predictions(), predictions(time_scaled_prediction=False)
    step = np.linalg.norm(poses[1][:3, 3] - poses[0][:3, 3])
    for k in (4, 5):
        assert pose_error(scaled[k], poses[k])[0] < 0.05, (k, pose_error(scaled[k], poses[k]))
        assert abs(pose_error(counted[k], poses[k])[0] - step) < 0.05, (k, pose_error(counted[k], poses[k]))
    np.testing.assert_allclose(scaled[2], counted[2], rtol=0, atol=1e-12)  # even gaps: KISS-ICP's own


def test_time_scaling_needs_timestamps(drive, weights):
    """Without timestamps the prediction is KISS-ICP's count of scans."""
    poses, scans = drive
    est = make_estimator("eliot_kiss", weights=weights, start="constant_velocity", **OFF)
    for k in (0, 1, 2, 4):
        est.register_frame(scans[k])
    assert abs(pose_error(est.last_result["T_cv"], poses[4])[0] - np.linalg.norm(poses[1][:3, 3] - poses[0][:3, 3])) < 0.05


def test_on_the_real_pair_it_is_no_worse_than_kiss_icp(shipped):
    """The real HDL-32 pair of ``tests/data/small_gicp_pair``, with the shipped weights: the
    refinement would turn KISS-ICP's pose 0.3 deg away from it and from the reference, and
    align the scan with the previous one worse; ``check_previous`` refuses it, so
    eliot_kiss is within 1e-9 of kiss_icp's pose. Without the check the refined pose is kept."""
    from pathlib import Path

    from eliot_lo.core.geometry import rotation_angle
    from eliot_lo.io.scans import ScanFolder

    scans = ScanFolder(Path(__file__).parent / "data" / "small_gicp_pair")
    ref = np.loadtxt(Path(__file__).parent / "data" / "small_gicp_pair" / "T_target_source.txt")
    results = {}
    for name, method, options in (("kiss", "kiss_icp", {}), ("checked", "eliot_kiss", {}),
                                  ("unchecked", "eliot_kiss", {"refine": {"check_previous": False}})):  # fmt: skip
        est = make_estimator(method, **({"weights": shipped, **options} if method == "eliot_kiss" else {}))
        est.register_frame(scans[0])
        results[name] = est.register_frame(scans[1])
        if name == "checked":
            info = est.last_result["refine"]
            assert info["refined"] is False and info["previous"]["refined"] > 1.02 * info["previous"]["kiss_icp"]
    np.testing.assert_allclose(results["checked"], results["kiss"], rtol=0, atol=1e-9)
    turned = np.degrees(rotation_angle((inverse(results["kiss"]) @ results["unchecked"])[:3, :3]))
    assert turned > 0.2, turned
    assert np.degrees(rotation_angle((inverse(ref) @ results["checked"])[:3, :3])) < 0.05
