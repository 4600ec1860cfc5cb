"""eliot_lo.odometry.registry: the method table and the one rule that resolves a run's settings."""

from __future__ import annotations

import pytest
import yaml

from eliot_lo.errors import EliotError
from eliot_lo.odometry.classic import ClassicConfig, KissICPConfig
from eliot_lo.odometry.learned import EliotGicpConfig
from eliot_lo.odometry.registry import RunFlags, make_estimator, resolve, resolve_many



def test_threads_reach_every_thread_setting_of_the_method(tmp_path):
    name, cfg = resolve("KISS-ICP")
    assert name == "kiss_icp" and isinstance(cfg, KissICPConfig) and cfg.max_num_threads == 1
    (tmp_path / "two.yaml").write_text("num_threads: 2\nmax_range: 40\n")
    assert resolve("gicp", tmp_path / "two.yaml").config.num_threads == 2  # the file over the default
    cfg = resolve("gicp", tmp_path / "two.yaml", RunFlags(threads=3)).config  # the flag over the file
    assert (cfg.num_threads, cfg.max_range) == (3, 40)
    assert isinstance(cfg, ClassicConfig) and cfg.registration == "GICP"


def test_learned_settings_flags_and_shipped_weights(tmp_path, weights):
    from eliot_lo.odometry.learned import shipped_weights

    (tmp_path / "hybrid.yaml").write_text("batch_size: 2\ngicp: {max_range: 30}\n")
    name, cfg = resolve("eliot-gicp", tmp_path / "hybrid.yaml", RunFlags(weights=weights, device="cpu", threads=2))
    assert name == "eliot_gicp" and isinstance(cfg, EliotGicpConfig)
    assert (cfg.weights, cfg.device, cfg.batch_size, cfg.num_threads) == (weights, "cpu", 2, 2)
    assert (cfg.gicp.num_threads, cfg.gicp.max_range) == (2, 30)  # the nested section keeps its settings
    assert resolve("eliot", {}, RunFlags(batch_size=4)).config.weights == shipped_weights()
    assert resolve("gicp", {}, RunFlags(batch_size=4)).config == ClassicConfig(num_threads=1)  # no batched mode
    with pytest.raises(EliotError, match=r"^--weights / --device are for the learned methods .* not gicp$"):
        resolve("gicp", {}, RunFlags(device="cpu"))
    with pytest.raises(EliotError, match=r"^method eliot: batch_size: Input should be greater than or equal to 1$"):
        resolve("eliot", {}, RunFlags(batch_size=0))


def test_resolve_many_gives_learned_flags_to_learned_methods_only(weights):
    out = resolve_many(["gicp", "ELIOT"], {"Eliot": {"seed": 3}, "gicp": {"max_range": 50}},
                       RunFlags(weights=weights, device="cpu", threads=2))
    assert list(out) == ["gicp", "eliot"]
    assert (out["gicp"].max_range, out["gicp"].num_threads) == (50, 2)
    assert (out["eliot"].seed, out["eliot"].weights, out["eliot"].num_threads) == (3, weights, 2)


def test_a_results_config_replays_its_run(tmp_path, weights):
    """The config.yaml of a results folder is a settings file: the same method, the same settings."""
    from eliot_lo.odometry.pipeline import OdometryPipeline
    from eliot_lo.odometry.results import read_results

    from _helpers_street import street_drive

    _, scans = street_drive(3)
    scans = [s[::4].copy() for s in scans]
    for method, flags in (("gicp", RunFlags(threads=2)), ("eliot_gicp", RunFlags(weights=weights, device="cpu"))):
        name, cfg = resolve(method, {"max_range": 60} if method == "gicp" else {"seed": 4}, flags)
        out = tmp_path / method
        OdometryPipeline(scans, make_estimator(name, cfg), out, progress=False, plots=False).run()
        again = resolve(None, out / "config.yaml")
        assert again == (name, cfg), method
        assert yaml.safe_load((out / "config.yaml").read_text())["method"]["method"] == name
        folder = read_results(out)  # the typed reader of the same folder
        assert (folder.run.method, folder.first_frame, folder.kitti_frame, folder.sequence) == (name, 0, "lidar", method)
    with pytest.raises(EliotError, match=r"config file is a run of method gicp, not kiss_icp"):
        resolve("kiss_icp", tmp_path / "gicp" / "config.yaml")


def test_one_method_table():
    from eliot_lo.odometry.registry import LEARNED_METHODS, METHOD_TABLE, METHODS, make_estimator, method_name

    assert METHODS == tuple(METHOD_TABLE) and LEARNED_METHODS == ("eliot", "eliot_gicp", "eliot_kiss")
    assert method_name(" Eliot-GICP ") == "eliot_gicp" and method_name("KISS-ICP") == "kiss_icp"
    for name in ("icp_pt2pt", "icp_pt2pl", "gicp"):
        est = make_estimator(name.upper())
        assert est.name == name and est.cfg.registration == {"icp_pt2pt": "ICP", "icp_pt2pl": "PLANE_ICP"}.get(name, "GICP")
