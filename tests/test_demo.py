"""`eliot demo`, the README's main command, end to end on a short simulated stretch."""

import json

import numpy as np

from eliot_lo.cli import main

from _helpers_cli import good_scans, one_line_error, run


def test_demo_writes_table_and_results(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--frames", "0:20", "--methods", "gicp", "--azimuth-bins", "256"]
    assert main(argv) == 0
    table = json.loads((out / "table.json").read_text())
    methods = ["gicp", "eliot", "eliot_gicp", "eliot_kiss"]  # the shipped weights add the learned methods
    assert table["methods"] == methods
    (sid,) = table["sequences"]  # the demo follows KITTI 07's ground truth (package data)
    assert sid == "07"
    for m in methods:
        seq = table["per_sequence"][m][sid]
        assert seq["frames"] == 20 and seq["skipped"] == 0
        assert np.isfinite(seq["ate_rmse"]) and np.isfinite(seq["ms_per_frame"])
    # frame-to-frame GICP on clean simulated scans: centimetre-level drift over 20 frames
    assert table["per_sequence"]["gicp"][sid]["ate_rmse"] < 0.5
    assert (out / "results" / "gicp" / sid / "poses_kitti.txt").is_file()
    overlay = sorted(p.name for p in (out / "plots").iterdir())
    assert overlay == ["07_errors.png", "07_path.png", "avg_errors.png"]
    assert (out / "plots" / "07_path.png").stat().st_size > 5000
    md = (out / "table.md").read_text().splitlines()
    header = [c.strip() for c in md[0].strip("|").split("|")]
    gicp_row = next([c.strip() for c in line.strip("|").split("|")] for line in md if line.startswith("| gicp "))
    # 20 frames have no 100 m segment: t_rel is "-", but the table still shows the ATE
    assert gicp_row[header.index("Avg t_rel")] == "-"
    assert float(gicp_row[header.index("ATE m")]) == round(table["per_sequence"]["gicp"][sid]["ate_rmse"], 3)
    # running it again replaces its own outputs
    assert main(argv) == 0
    assert "error" not in capsys.readouterr().err.lower()


def test_demo_labels_the_trajectory_it_follows(capsys, tmp_path, kitti_gt_root):
    out = tmp_path / "demo"
    rc, printed, err = run(capsys, "demo", "--out", out, "--frames", "0:12", "--methods", "gicp",
                           "--azimuth-bins", "256", "--no-learned", "--trajectory", "07")
    assert rc == 0, err
    table = json.loads((out / "table.json").read_text())
    assert table["sequences"] == ["07"] and table["methods"] == ["gicp"]
    assert (out / "results" / "gicp" / "07" / "poses_kitti.txt").is_file()
    assert (out / "data" / "sequences" / "07").is_dir() and not (out / "data" / "sequences" / "00").exists()
    assert "sequence 07 along trajectory 07" in printed and "results/METHOD/07/" in printed


def test_demo_help_and_frames_meaning(capsys, tmp_path):
    rc, out, _ = run(capsys, "demo", "--help")
    assert rc == 0
    text = " ".join(out.split())
    assert "adds 'eliot'" not in text and "--no-learned" in text and "shipped" in text
    assert "A:B" in text
    rc, _, err = run(capsys, "demo", "--out", tmp_path / "d", "--frames", "20")
    one_line_error(rc, err, "--frames: frame range '20' must look like A:B")
    folder = tmp_path / "scans"
    good_scans(folder, 6)
    rc, _, err = run(capsys, "odometry", folder, "-o", tmp_path / "r", "--frames", "2:5", "--no-progress")
    assert rc == 0, err
    rows = (tmp_path / "r" / "frames.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["2", "3", "4"]
    rc, _, err = run(capsys, "odometry", folder, "-o", tmp_path / "r2", "--frames", "5", "--no-progress")
    one_line_error(rc, err, "--frames: frame range '5' must look like A:B")
