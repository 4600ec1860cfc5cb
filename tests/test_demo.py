"""`eliot demo`, the README's main command, end to end on a short simulated stretch."""

import json

import numpy as np

from eliot_lo.cli import main
from eliot_lo.odometry.learned import shipped_weights


def test_demo_writes_table_and_results(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--frames", "0:20", "--methods", "gicp", "--azimuth-bins", "256"]
    assert main(argv) == 0
    table = json.loads((out / "table.json").read_text())
    methods = ["gicp"] + (["eliot", "eliot_gicp", "eliot_kiss"] if shipped_weights() is not None else [])
    assert table["methods"] == methods
    (sid,) = table["sequences"]  # 07 when the KITTI ground truth is there, else 00 (a random drive)
    assert sid in ("07", "00")
    for m in methods:
        seq = table["per_sequence"][m][sid]
        assert seq["frames"] == 20 and seq["skipped"] == 0
        assert np.isfinite(seq["ate_rmse"]) and np.isfinite(seq["ms_per_frame"])
    # frame-to-frame GICP on clean simulated scans: centimetre-level drift over 20 frames
    assert table["per_sequence"]["gicp"][sid]["ate_rmse"] < 0.5
    assert (out / "results" / "gicp" / sid / "poses_kitti.txt").is_file()
    md = (out / "table.md").read_text().splitlines()
    header = [c.strip() for c in md[0].strip("|").split("|")]
    gicp_row = next([c.strip() for c in line.strip("|").split("|")] for line in md if line.startswith("| gicp "))
    # 20 frames have no 100 m segment: t_rel is "-", but the table still shows the ATE
    assert gicp_row[header.index("Avg t_rel")] == "-"
    assert float(gicp_row[header.index("ATE m")]) == round(table["per_sequence"]["gicp"][sid]["ate_rmse"], 3)
    # running it again replaces its own outputs
    assert main(argv) == 0
    assert "error" not in capsys.readouterr().err.lower()
