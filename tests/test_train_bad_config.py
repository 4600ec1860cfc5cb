"""A training config file naming an unknown IRFE mode, head or loss weighting: one line
``eliot: error: FILE: ... FIELD ...`` and exit 2, before any data is read or any folder made."""

from __future__ import annotations

import re

import pytest

from eliot_lo.cli import main


@pytest.mark.parametrize(
    ("yaml_body", "field"),
    [
        ("model:\n  irfe:\n    mode: nearest\n", "model.irfe.mode"),
        ("model:\n  head:\n    kind: svd\n", "model.head.kind"),
        ("loss:\n  weighting: bogus\n", "loss.weighting"),
    ],
)
def test_unknown_mode_in_a_training_config_names_the_field(tmp_path, capsys, yaml_body, field):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("extends: sim_cpu_flow\n" + yaml_body)
    out = tmp_path / "run"
    rc = main(["train", "--config", str(cfg), "--data", str(tmp_path / "nowhere"), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("eliot: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    assert str(cfg) in err and field in err, err
    assert not out.exists()


def test_train_help_names_every_preset(capsys):
    from eliot_lo.train.config import PRESETS

    rc = main(["train", "--help"])
    out = " ".join(capsys.readouterr().out.replace("│", " ").split())
    assert rc == 0
    named = re.search(r"Preset \(([^)]*)\) or YAML file", out)
    assert named is not None, out
    assert named.group(1).split(", ") == list(PRESETS), named.group(1)
