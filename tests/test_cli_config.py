"""``eliot config METHOD``: every default setting as YAML that ``--config`` takes back."""

from __future__ import annotations

import pytest
import yaml

from eliot_lo.odometry.registry import METHOD_TABLE, METHODS, make_estimator, resolve

from _helpers_cli import one_line_error, run


@pytest.mark.parametrize("method", METHODS)
def test_config_prints_every_setting_and_resolves_back_to_the_same(method, capsys, tmp_path):
    rc, out, err = run(capsys, "config", method.upper())
    assert rc == 0, err
    assert out.startswith(f"# settings of method {method}: eliot odometry DATA --method {method} --config")
    printed = yaml.safe_load(out)
    default = resolve(method).config
    assert set(printed) == set(type(default).model_fields)  # every field, none invented
    (tmp_path / "m.yaml").write_text(out)
    back = resolve(method, tmp_path / "m.yaml").config
    fixed = {"registration": printed["registration"]} if "registration" in printed else {}
    assert back == default.model_copy(update=fixed)
    if not METHOD_TABLE[method].learned and method != "kiss_icp":
        # the method's name fixes its registration, and the file says the one it runs
        assert make_estimator(method, back).cfg.registration == printed["registration"]


def test_config_edited_value_is_used_and_unknown_method_is_one_line(capsys, tmp_path):
    rc, out, _ = run(capsys, "config", "icp_pt2pl")
    text = out.replace("max_iterations: 30", "max_iterations: 7")
    assert text != out
    (tmp_path / "m.yaml").write_text(text)
    assert resolve("icp_pt2pl", tmp_path / "m.yaml").config.max_iterations == 7
    rc, _, err = run(capsys, "config", "loam")
    one_line_error(rc, err, "unknown odometry method 'loam'")


def test_the_package_docstring_names_of_the_odometry_api_import():
    from eliot_lo.odometry import OdometryPipeline, run_benchmark
    from eliot_lo.odometry.benchmark import run_benchmark as rb
    from eliot_lo.odometry.pipeline import OdometryPipeline as op

    assert OdometryPipeline is op and run_benchmark is rb
