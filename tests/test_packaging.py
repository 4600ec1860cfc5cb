"""The distribution: every file of the package's source tree goes into the wheel."""

from __future__ import annotations

import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "src" / "eliot_lo"


def _package_data() -> set[Path]:
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {p for pattern in setuptools["package-data"]["eliot_lo"] for p in PACKAGE.glob(pattern) if p.is_file()}


def test_every_file_the_package_reads_is_package_data():
    import eliot_lo
    from eliot_lo.odometry.learned import shipped_weights
    from eliot_lo.sim.trajectory import KITTI_GT_PACKAGE_DATA

    installed = Path(eliot_lo.__file__).parent  # the tree the tests import, this one or an install of it
    data = _package_data()
    weights = PACKAGE / Path(shipped_weights()).relative_to(installed)
    kitti = {PACKAGE / p.relative_to(installed) for p in KITTI_GT_PACKAGE_DATA.rglob("*") if p.is_file()}
    assert weights in data
    assert len(kitti) >= 2 * 11 + 2 and kitti <= data  # poses and times of 00-10, calibration, licence
    others = {p for p in PACKAGE.rglob("*") if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".py"}
    assert others - data == set()  # nothing in the source tree is left out of the wheel
