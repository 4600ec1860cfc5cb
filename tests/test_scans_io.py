"""Scan folders: PCD (ascii / binary) and PLY readers, natural order, timestamps."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from eliot_lo.errors import EliotError
from eliot_lo.io.kitti import write_velodyne_bin
from eliot_lo.io.scans import ScanFolder, read_pcd, read_ply, read_scan, write_pcd, write_ply


@pytest.fixture
def cloud(rng) -> np.ndarray:
    pts = rng.normal(scale=10.0, size=(257, 4)).astype(np.float32)
    pts[:, 3] = rng.uniform(0, 1, len(pts))
    return pts


@pytest.mark.parametrize("binary", [True, False])
def test_pcd_round_trip(tmp_path, cloud, binary):
    path = write_pcd(tmp_path / "a.pcd", cloud, binary=binary)
    back = read_pcd(path)
    assert back.dtype == np.float32 and back.shape == cloud.shape
    np.testing.assert_allclose(back, cloud, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, cloud, binary):
    path = write_ply(tmp_path / "a.ply", cloud, binary=binary)
    np.testing.assert_allclose(read_ply(path), cloud, rtol=1e-6, atol=1e-6)


def test_pcd_binary_with_padding_mixed_types_and_alias(tmp_path, rng):
    """A PCL-style file: x y z float32, a padding field, ring uint16, 'i' as intensity in float64."""
    n = 50
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "<f4"), ("ring", "<u2"), ("i", "<f8")])
    arr = np.zeros(n, dtype=dt)
    for c in "xyz":
        arr[c] = rng.normal(size=n)
    arr["ring"] = np.arange(n)
    arr["i"] = rng.uniform(0, 255, n)
    header = (
        "VERSION .7\nFIELDS x y z _ ring i\nSIZE 4 4 4 4 2 8\nTYPE F F F F U F\nCOUNT 1 1 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    (tmp_path / "p.pcd").write_bytes(header.encode() + arr.tobytes())
    from eliot_lo.io.dataset import unit_intensity

    pts = read_pcd(tmp_path / "p.pcd")
    np.testing.assert_allclose(pts[:, 0], arr["x"])
    np.testing.assert_allclose(pts[:, 3], arr["i"], rtol=1e-6)  # as stored
    assert ScanFolder(tmp_path).intensity_scale == 255.0  # a float field: from its values
    assert ScanFolder(tmp_path, intensity_scale=100.0).intensity_scale == 100.0  # the user's
    np.testing.assert_allclose(unit_intensity(pts, 255.0)[:, 3], arr["i"] / 255, rtol=1e-6)


def test_pcd_without_intensity_and_ply_big_endian_with_faces(tmp_path):
    (tmp_path / "a.pcd").write_text(
        "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n"
    )
    with pytest.warns(UserWarning, match="no intensity field"):
        np.testing.assert_array_equal(read_pcd(tmp_path / "a.pcd"), [[1, 2, 3, 0], [4, 5, 6, 0]])
    v = np.array([(1.0, 2.0, 3.0, 7), (4.0, 5.0, 6.0, 9)], dtype=[("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("intensity", ">u1")])
    header = (
        "ply\nformat binary_big_endian 1.0\ncomment test\nelement vertex 2\nproperty double x\nproperty double y\n"
        "property double z\nproperty uchar intensity\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    faces = np.array([3], ">u1").tobytes() + np.array([0, 1, 1], ">i4").tobytes()
    (tmp_path / "m.ply").write_bytes(header.encode() + v.tobytes() + faces)
    np.testing.assert_array_equal(read_ply(tmp_path / "m.ply"), [[1, 2, 3, 7], [4, 5, 6, 9]])


@pytest.mark.parametrize(
    "text, match",
    [
        ("FIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n", "no field"),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nPOINTS 1\nDATA binary_compressed\n",
         "binary_compressed data truncated: no sizes"),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nPOINTS 1\nDATA binary_compressed\n"
         "\x09\x00\x00\x00\x08\x00\x00\x00\x07abcdefgh", "binary_compressed data holds 8 bytes, the header says 12"),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nPOINTS 1\nDATA binary_compressed\n"
         "\x0d\x00\x00\x00\x0c\x00\x00\x00\x0babcdefgh", "binary_compressed data truncated: 9 bytes, 13 expected"),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nPOINTS 4\nDATA binary\n\x00\x00", "truncated"),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nPOINTS 2\nDATA ascii\n1 2 3\n", "header says"),
        ("FIELDS x y z\nSIZE 4 4 4\n", "no DATA"),
    ],
)
def test_bad_pcd_names_the_file(tmp_path, text, match):
    path = tmp_path / "bad.pcd"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(EliotError, match=match) as info:
        read_pcd(path)
    assert str(path) in str(info.value)


def test_bad_ply_and_unknown_suffix(tmp_path):
    (tmp_path / "x.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    with pytest.raises(EliotError, match="no field"):
        read_ply(tmp_path / "x.ply")
    (tmp_path / "y.ply").write_text("not a ply")
    with pytest.raises(EliotError, match="magic"):
        read_ply(tmp_path / "y.ply")
    with pytest.raises(EliotError, match="unknown scan format"):
        read_scan(tmp_path / "z.xyz")


def test_folder_natural_order_and_formats(tmp_path, cloud):
    for k in (10, 2, 1):
        write_velodyne_bin(tmp_path / f"{k}.bin", cloud + k)
    folder = ScanFolder(tmp_path)
    assert [p.name for p in folder.files] == ["1.bin", "2.bin", "10.bin"]
    np.testing.assert_allclose(folder[2], cloud + 10)
    # stems 1, 2, 10 are numbers but not timestamps of a 10 Hz clock: used as seconds
    np.testing.assert_allclose(folder.timestamps, [1.0, 2.0, 10.0])
    assert ScanFolder(tmp_path, timestamps="index", rate_hz=20).timestamps.tolist() == [0.0, 0.05, 0.1]


def test_folder_timestamps_rules(tmp_path, cloud):
    idx = tmp_path / "idx"
    for k in range(3):
        write_pcd(idx / f"{k:06d}.pcd", cloud)
    assert ScanFolder(idx).timestamps.tolist() == [0.0, 0.1, 0.2]  # frame indices -> 10 Hz
    ns = tmp_path / "ns"
    for t in (1_700_000_000_000_000_000, 1_700_000_000_100_000_000):
        write_ply(ns / f"{t}.ply", cloud)
    np.testing.assert_allclose(ScanFolder(ns).timestamps, [1.7e9, 1.7e9 + 0.1])
    (idx / "times.txt").write_text("5.0\n5.5\n6.0\n")
    assert ScanFolder(idx).timestamps.tolist() == [5.0, 5.5, 6.0]
    named = tmp_path / "named"
    write_pcd(named / "scan_a.pcd", cloud)
    with pytest.raises(EliotError, match="not a timestamp"):
        ScanFolder(named, timestamps="names").timestamps
    (tmp_path / "empty").mkdir()
    with pytest.raises(EliotError, match="no scans"):
        ScanFolder(tmp_path / "empty")
    with pytest.raises(EliotError, match="not found"):
        ScanFolder(tmp_path / "missing")


@pytest.mark.parametrize("name", ["scalar_intensity", "scalar_Intensity", "Intensity", "reflectivity"])
def test_ply_intensity_under_other_common_names(tmp_path, name):
    """CloudCompare writes the intensity of a PLY as ``scalar_Intensity`` (or
    ``scalar_intensity``); it used to be read as 0 without a word."""
    v = np.array([(1.0, 2.0, 3.0, 0.25), (4.0, 5.0, 6.0, 0.75)],
                 dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), (name, "<f4")])
    header = (
        "ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        f"property float z\nproperty float {name}\nend_header\n"
    )
    (tmp_path / "c.ply").write_bytes(header.encode() + v.tobytes())
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a known name: no warning
        np.testing.assert_array_equal(read_ply(tmp_path / "c.ply")[:, 3], [0.25, 0.75])


def test_scan_folder_without_intensity_warns_once_naming_fields(tmp_path):
    for k in range(3):
        v = np.array([(k, 2.0, 3.0, 5.0)] * 4, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("curvature", "<f4")])
        header = (
            "ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
            "property float z\nproperty float curvature\nend_header\n"
        )
        (tmp_path / f"{k}.ply").write_bytes(header.encode() + v.tobytes())
    folder = ScanFolder(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")  # Python's own filter: once per message
        scans = [folder[k] for k in range(3)]
    assert all((s[:, 3] == 0).all() for s in scans)
    texts = [str(w.message) for w in caught]
    assert len(texts) == 1, texts
    assert f"PLY scans in {tmp_path}: no intensity field (fields: x, y, z, curvature)" in texts[0]


# ------------------------------------------------------------------ intensity scale


def _pcd(path, types: str, sizes: str, rows: np.ndarray) -> None:
    n = len(rows)
    header = (f"FIELDS x y z intensity\nSIZE {sizes}\nTYPE {types}\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
              f"POINTS {n}\nDATA binary\n")
    path.write_bytes(header.encode() + rows.tobytes())


@pytest.mark.parametrize(
    ("code", "size", "scale"), [("u1", 1, 255.0), ("u2", 2, 65535.0), ("i2", 2, 32767.0), ("u4", 4, 4294967295.0)]
)
def test_integer_intensity_fields_are_full_scale_at_their_type_maximum(tmp_path, code, size, scale):
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<" + code)])
    rows = np.zeros(3, dt)
    rows["intensity"] = [0, 1, 2]
    _pcd(tmp_path / "a.pcd", f"F F F {code[0].upper()}", f"4 4 4 {size}", rows)
    folder = ScanFolder(tmp_path, intensity_scale=7.0)  # a given scale is for float fields only
    assert folder.intensity_scale == scale
    np.testing.assert_array_equal(folder[0][:, 3], [0, 1, 2])  # as stored


@pytest.mark.parametrize(("top", "scale"), [(0.9, 1.0), (1.0, 1.0), (200.0, 255.0), (4000.0, 65535.0), (1e6, None)])
def test_float_intensity_scale_is_decided_from_the_first_readable_scan(tmp_path, top, scale):
    (tmp_path / "0.pcd").write_text("garbage")  # unreadable: the next scan decides
    write_pcd(tmp_path / "1.pcd", np.array([[1, 2, 3, top], [1, 2, 3, 0]], np.float32))
    assert ScanFolder(tmp_path).intensity_scale == scale


def test_bin_folders_are_full_scale_at_one_and_no_intensity_field_is_unknown(tmp_path):
    write_velodyne_bin(tmp_path / "b" / "0.bin", np.ones((3, 4), np.float32) * 50)
    assert ScanFolder(tmp_path / "b").intensity_scale == 1.0
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "a.pcd").write_text("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n")
    assert ScanFolder(tmp_path / "c").intensity_scale is None


def test_unit_intensity_maps_by_the_scale_with_the_rule_for_bad_values():
    from eliot_lo.io.dataset import unit_intensity

    pts = np.array([[1, 2, 3, 127.5], [1, 2, 3, np.nan], [1, 2, 3, -4], [1, 2, 3, 300], [np.nan, 2, 3, 300]], np.float32)
    out = unit_intensity(pts, 255.0)
    np.testing.assert_allclose(out[:4, 3], [0.5, 0.0, 0.0, 1.0])
    assert out[4, 3] == 300  # a row with a NaN coordinate is left to the code that drops it
    np.testing.assert_array_equal(out[:, :3], pts[:, :3])
    assert pts[0, 3] == 127.5 and out is not pts  # a copy
    for bad in (None, 0.0, -1.0, float("nan")):
        with pytest.raises(EliotError, match="intensity scale"):
            unit_intensity(pts, bad)


# ------------------------------------------------------------------ malformed files


_GOOD_PCD = "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n"


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        (_GOOD_PCD.replace("COUNT 1 1 1 1", "COUNT 1 1 1 0") + "1 2 3\n4 5 6\n", "COUNT 1 1 1 0"),
        (_GOOD_PCD.replace("COUNT 1 1 1 1", "COUNT 3 1 1 1") + "1 1 1 2 3 4\n1 1 1 5 6 7\n", "'x' has 3 values per point"),
        (_GOOD_PCD.replace("POINTS 2", "POINTS -1"), "negative size"),
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nproperty float y\n"
         "property float z\nend_header\n1 2 3 4\n", "duplicate property 'x'"),
        ("ply\nformat ascii 1.0\nelement vertex -1\nproperty float x\nproperty float y\nproperty float z\n"
         "end_header\n", "negative count -1"),
    ],
)
def test_malformed_scans_are_one_error_naming_the_file(tmp_path, text, reason):
    path = tmp_path / ("a.ply" if text.startswith("ply") else "a.pcd")
    path.write_text(text)
    with pytest.raises(EliotError, match=reason) as info:
        read_scan(path)
    assert info.value.path == path


def test_a_malformed_scan_in_a_run_is_skipped_with_its_reason(tmp_path, capsys):
    from eliot_lo.cli import main

    from _helpers_street import street_drive

    _, scans = street_drive(5)
    for k, s in enumerate(scans):
        write_pcd(tmp_path / "scans" / f"{k}.pcd", s[::8])
    (tmp_path / "scans" / "2.pcd").write_text(_GOOD_PCD.replace("COUNT 1 1 1 1", "COUNT 1 1 1 0") + "1 2 3\n")
    rc = main(["odometry", str(tmp_path / "scans"), "-m", "icp_pt2pt", "-o", str(tmp_path / "res"), "--no-progress", "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "frame 2 skipped" in err and "COUNT 1 1 1 0" in err and "Traceback" not in err
    assert "skipped" in (tmp_path / "res" / "frames.csv").read_text().splitlines()[3]


def test_dangling_links_and_loops_keep_their_frame_index_and_are_reported(tmp_path):
    write_velodyne_bin(tmp_path / "000000.bin", np.ones((3, 4), np.float32))
    (tmp_path / "000001.bin").symlink_to(tmp_path / "gone.bin")
    (tmp_path / "000002.bin").symlink_to(tmp_path / "000002.bin")
    write_velodyne_bin(tmp_path / "000003.bin", np.ones((3, 4), np.float32))
    folder = ScanFolder(tmp_path)
    assert len(folder) == 4
    for k in (1, 2):
        with pytest.raises(EliotError, match="dangling symlink or a symlink loop"):
            folder[k]


def test_a_file_name_that_is_no_finite_timestamp_fails_when_the_folder_opens(tmp_path):
    for name in ("1.5", "1e400"):
        write_velodyne_bin(tmp_path / f"{name}.bin", np.ones((3, 4), np.float32))
    with pytest.raises(EliotError, match="not a finite timestamp") as info:
        ScanFolder(tmp_path)
    assert info.value.path == tmp_path / "1e400.bin"


def test_binary_compressed_pcd_folder_reads_like_the_bin_scans(tmp_path, monkeypatch):
    from eliot_lo.io.kitti import write_velodyne_bin
    from eliot_lo.io.scans import ScanFolder, lzf_decompress, write_pcd

    rng = np.random.default_rng(3)
    scans = [rng.normal(scale=20.0, size=(500, 4)).astype(np.float32) for _ in range(2)]
    (tmp_path / "pcd").mkdir()
    (tmp_path / "bin").mkdir()
    for k, s in enumerate(scans):
        write_pcd(tmp_path / "pcd" / f"{k}.pcd", s, compressed=True, times=np.linspace(-0.05, 0.05, len(s)))
        write_velodyne_bin(tmp_path / "bin" / f"{k}.bin", s)
    assert b"DATA binary_compressed" in (tmp_path / "pcd" / "0.pcd").read_bytes()
    pcd, binary = ScanFolder(tmp_path / "pcd"), ScanFolder(tmp_path / "bin")
    for k in range(2):
        np.testing.assert_array_equal(pcd[k], binary[k])
    points, times = pcd.scan_with_times(1)
    np.testing.assert_allclose(times, np.linspace(-0.05, 0.05, 500))
    assert binary.scan_with_times(1)[1] is None
    # the decoder without the lzf module: literal runs and (overlapping) back references
    monkeypatch.setitem(__import__("sys").modules, "lzf", None)
    packed = bytes([2]) + b"abc" + bytes([(4 << 5) | 0, 2])  # "abc", then 6 bytes from 3 back
    assert lzf_decompress(packed, 9) == b"abcabcabc"
    with pytest.raises(EliotError, match="damaged"):
        lzf_decompress(packed[:-1], 9, tmp_path / "x.pcd")
    raw = (tmp_path / "pcd" / "0.pcd").read_bytes()
    (tmp_path / "pcd" / "0.pcd").write_bytes(raw[:-10])
    with pytest.raises(EliotError, match="truncated") as info:
        pcd[0]
    assert "0.pcd" in str(info.value)


def test_point_time_offsets_units_and_clocks():
    from eliot_lo.io.dataset import point_time_offsets

    ns = np.array([0, 50_000_000, 100_000_000], dtype=np.uint32)  # Ouster t: ns from the stamp
    np.testing.assert_allclose(point_time_offsets(ns, 12.0), [0.0, 0.05, 0.1])
    absolute = 1.7e9 + np.array([0.0, 0.05, 0.1])  # Hesai: absolute seconds
    np.testing.assert_allclose(point_time_offsets(absolute, 1.7e9 + 0.05), [-0.05, 0.0, 0.05], atol=1e-6)
    np.testing.assert_allclose(point_time_offsets(absolute, 3.0), [-0.05, 0.0, 0.05], atol=1e-6)  # other clock
    with pytest.raises(EliotError, match="not finite"):
        point_time_offsets(np.array([0.0, np.nan]), 0.0)
